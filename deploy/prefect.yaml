# vss deployments.  Deploy from the repository root (deploy/serve does all of this):
#   prefect deploy --prefect-file deploy/prefect.yaml --all
# Values in {{ $VAR }} come from the environment at deploy time (deploy/env.sh sets
# defaults): VSS_ROOT (the checkout), VSS_POOL (process work pool), VSS_CAPTURES (the
# captures inbox), VSS_CORPUS (the corpus store), VSS_CHECK_INTERVAL (seconds between
# inbox checks), VSS_SCHEDULER (dask scheduler address, empty: this machine).
name: vss
prefect-version: 3.0.0

build: null
push: null
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $VSS_ROOT }}"

deployments:
  - name: default
    entrypoint: flows/build_corpus.py:build_corpus
    description: >-
      Check the captures inbox, ingest new sessions and publish a new corpus version
      (incremental when the similarity metric still fits the new frames).
    tags: [vss, build]
    parameters:
      captures: "{{ $VSS_CAPTURES }}"
      corpus: "{{ $VSS_CORPUS }}"
      scheduler: "{{ $VSS_SCHEDULER }}"
    work_pool:
      name: "{{ $VSS_POOL }}"
    # one build at a time: a run that starts while another builds is cancelled (the
    # running build publishes; the next scheduled check picks up what arrived since)
    concurrency_limit:
      limit: 1
      collision_strategy: CANCEL_NEW
    schedules:
      - interval: 600  # seconds; deploy/serve applies VSS_CHECK_INTERVAL
        active: true

  - name: on-demand
    entrypoint: flows/synthesize.py:synthesize
    description: >-
      Synthesise a phone file (.TextGrid/.lab), a recording (audio, with or without
      its transcript) or text (spoken by eSpeak NG) from a corpus version: EXR
      frames, manifest.csv, preview.mp4 and a contact sheet in OUT.
    tags: [vss, synthesis]
    parameters:
      corpus: "{{ $VSS_CORPUS }}"
    work_pool:
      name: "{{ $VSS_POOL }}"
