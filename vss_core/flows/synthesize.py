"""Prefect flow ``synthesize``: a talking face for a phone file, a recording or text, on demand.

Orchestration only: the version is resolved, the target made (phone file; audio with
its transcript aligned; audio alone recognised; text spoken by eSpeak NG and aligned,
or dictionary durations with ``tts=False``) and the audio checked
(``vss_core.synthesis.targets.prepare_target``), and ``vss_core.synthesis.output.synthesize`` writes the frames, manifest, preview and contact
sheet from one complete corpus version (the current one when the run starts, or the
one named), so a rebuild running meanwhile never mixes versions into one output.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_link_artifact, create_markdown_artifact

from vss_core.flows.retry import retry_transient
from vss_core.progress import ProgressReporter

__all__ = ["synthesize"]


@task
def prepare(corpus: str, version: str | None, phones: str | None, text: str | None,
            phone_set: str, audio: str | None, transcript: str | None, tts: bool,
            dictionary: str | None, tts_dir: str) -> tuple:
    """Version, target, checked audio and provenance
    (``vss_core.synthesis.targets.prepare_target``)."""
    from vss_core.synthesis.targets import prepare_target

    return prepare_target(corpus, version=version, phones=phones, text=text,
                          transcript=transcript, phone_set=phone_set, audio=audio, tts=tts,
                          dictionary=dictionary, tts_dir=tts_dir)


@task(retries=1, retry_delay_seconds=5, retry_condition_fn=retry_transient)
def write_synthesis(corpus: str, target, out: str, audio: str | None, method: str,
                    version: str, seed: int, overwrite: bool, target_info: dict) -> dict:
    """Write the synthesis (``vss_core.synthesis.output.synthesize``)."""
    from vss_core.synthesis.output import synthesize as run

    res = run(corpus, target, out, audio=audio, method=method, version=version, seed=seed,
              overwrite=overwrite, progress=ProgressReporter(logger=get_run_logger()),
              target_info=target_info)
    return {"out": str(res.out), "n_frames": res.n_frames, "duration": res.duration,
            "files": {k: str(v) for k, v in res.files.items()}, "seconds": res.seconds,
            "joins": int(sum(r["jump"] for r in res.plan.rows)),
            "substitutions": [list(s) for s in res.substitutions]}


@flow(name="synthesize", log_prints=True)
def synthesize(corpus: str, out: str, phones: str | None = None, text: str | None = None,
               audio: str | None = None, transcript: str | None = None, tts: bool = True,
               dictionary: str | None = None, method: str = "viterbi",
               version: str | None = None, phone_set: str = "arpabet", seed: int = 0,
               overwrite: bool = False, viewer_registry: str | None = None) -> dict:
    """Synthesise ``phones`` (a .TextGrid/.lab file), ``audio`` (with its ``transcript``
    aligned, or alone: phones recognised) or ``text`` (spoken by eSpeak NG and aligned;
    ``tts=False``: dictionary durations) from ``corpus`` into ``out``: frames/<n>.exr,
    manifest.csv, preview.mp4, contact_sheet.png, synthesis.json.

    Parameters
    ----------
    corpus, out : str
    phones, text : str, optional
        At most one; without either, ``audio`` leads.
    audio : str, optional
        WAV of any rate and channels, muxed into the preview (with ``phones`` only that).
    transcript : str, optional
        What ``audio`` says.
    tts : bool
        With ``text``: speak it (default) or use dictionary durations.
    dictionary : str, optional
        User pronunciations file (``WORD PH1 PH2 ...``, ARPAbet).
    method : {"viterbi", "paper", "greedy", "random"}
    version : str, optional
        Corpus version (default: the current one when the run starts).
    phone_set : {"arpabet", "ipa"}
    seed : int
    overwrite : bool
    viewer_registry : str, optional
        Folder of the running viewers' records (default
        ``vss_core.viewer.registry.default_registry()``): when a ``vss view`` of ``out``
        is running, the artifact links to it.
    """
    import tempfile

    from vss_core.corpus.versions import lease_version
    from vss_core.viewer.registry import default_registry, viewer_url

    log = get_run_logger()
    # the lease: no cleanup removes the version meanwhile
    with lease_version(corpus, version) as version, \
            tempfile.TemporaryDirectory(prefix="vss-tts-") as tts_dir:
        version, target, info, prov = prepare(corpus, version, phones, text, phone_set, audio,
                                              transcript, tts, dictionary, tts_dir)
        log.info("reading corpus %s version %s; target %s (%d phones), labels %s", corpus,
                 version, target.source, len(target), prov["labels"])
        if prov["labels"] == "recognised":
            log.warning("labels were RECOGNISED from the audio alone (%s), not aligned to a "
                        "transcript; pass transcript= for aligned labels", prov["recogniser"])
        res = write_synthesis(corpus, target, out, info["path"] if info else None, method,
                              version, seed, overwrite, prov)
    for pos, want, used in res["substitutions"]:
        log.warning("target phone %s /%s/ not in the corpus: used /%s/", pos, want, used)
    key = "synthesis-" + "".join(c if c.isalnum() else "-" for c in Path(out).name).lower()
    lines = [f"**{res['n_frames']} frames** ({res['duration']:.2f} s) from `{corpus}` "
             f"version {version}, method {method}, labels {prov['labels']}, "
             f"{res['joins']} joins, "
             f"{res['seconds']['total']:.1f} s.", "", "| output | path |", "|---|---|"]
    lines += [f"| {k} | `{v}` |" for k, v in res["files"].items()]
    viewer = viewer_url(viewer_registry or default_registry(), res["out"])
    lines += ["", f"Viewer: [{viewer}]({viewer})" if viewer else
              f"View it in 3D: `vss view {res['out']}`"]
    create_markdown_artifact(key=key, markdown="\n".join(lines),
                             description=f"vss synthesis into {out}")
    for name, path in res["files"].items():
        create_link_artifact(link=Path(path).resolve().as_uri(), link_text=name,
                             description=f"synthesis {name}")
    if viewer:
        create_link_artifact(key=f"{key}-viewer", link=viewer, link_text="viewer",
                             description=f"the running vss viewer of {out}")
        log.info("a viewer shows it at %s", viewer)
    log.info("outputs in %s", res["out"])
    return res
