"""Prefect flow ``build-corpus``: captures inbox -> ingest new sessions -> build a version.

Orchestration only: each task wraps one :mod:`vss_core` call and passes paths and
small metadata.  ``vss_core.build.build`` runs the stages (similarity, transitions,
graph) with their own fingerprints -- unchanged stages are not recomputed, new
sessions are added incrementally -- and publishes the corpus version atomically.
The Prefect task cache adds one more skip: a build whose corpus fingerprint,
parameters and current version are those of a cached run returns that run's result.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_link_artifact, create_markdown_artifact

from vss_core.flows.retry import retry_transient
from vss_core.progress import ProgressReporter

__all__ = ["build_corpus"]


@task(retries=2, retry_delay_seconds=5, retry_condition_fn=retry_transient)
def discover(captures: str) -> list[str]:
    """Session folders in the inbox (``vss_core.capture.session.discover_sessions``)."""
    from vss_core.capture.session import discover_sessions

    return [p.name for p in discover_sessions(captures)]


@task(retries=3, retry_delay_seconds=[10, 30, 60], retry_condition_fn=retry_transient)
def ingest_new(captures: str, corpus: str) -> dict:
    """Append the sessions the corpus lacks (``vss_core.corpus.ingest.ingest``)."""
    from vss_core.corpus.ingest import ingest

    rep = ingest(captures, corpus, progress=ProgressReporter(logger=get_run_logger()),
                 raise_on_failure=False)
    return {"added": rep.added, "skipped": rep.skipped, "changed": rep.changed,
            "failed": {k: str(v) for k, v in rep.failed.items()},
            "frames_added": rep.frames_added, "fps": rep.fps}


def _build_key(context, parameters) -> str:
    """Cache key: the corpus's frames, the build parameters and the version serving
    (its id and creation time, so a corpus deleted and rebuilt at the same path never
    matches an old entry)."""
    from vss_core.build import corpus_fingerprint
    from vss_core.corpus.store import read_corpus_attrs
    from vss_core.corpus.versions import current_version, version_attrs
    from vss_core.params import BuildParams

    corpus = parameters["corpus"]
    if not Path(corpus, "zarr.json").exists() or current_version(corpus) is None:
        return None  # nothing published yet: nothing a cached result could stand for
    attrs = read_corpus_attrs(corpus)
    serving = current_version(corpus)
    key = json.dumps([corpus_fingerprint(attrs), serving, version_attrs(corpus, serving)["created"],
                      str(Path(corpus).resolve()), parameters["full"],
                      BuildParams.from_dict(parameters["params"]).to_dict()], sort_keys=True)
    return "build-" + hashlib.sha256(key.encode()).hexdigest()


@task(retries=3, retry_delay_seconds=[10, 30, 60], retry_condition_fn=retry_transient,
      cache_key_fn=_build_key, persist_result=True)
def build_version(corpus: str, params: dict, full: bool) -> dict:
    """Build and publish a corpus version (``vss_core.build.build``)."""
    from vss_core.build import build
    from vss_core.params import BuildParams

    rep = build(corpus, BuildParams.from_dict(params), full=full,
                progress=ProgressReporter(logger=get_run_logger()))
    return {"version": rep.version, "mode": rep.mode, "reason": rep.reason,
            "stages": rep.stages, "seconds": rep.seconds, "figures": rep.figures,
            "drift": rep.drift, "frames_added": rep.frames_added, "report": rep.report,
            "pictures": [str(p) for p in rep.pictures]}


@task
def serving_version(corpus: str) -> str | None:
    """The version readers see now (``vss_core.corpus.versions.current_version``)."""
    from vss_core.corpus.versions import current_version

    return current_version(corpus) if Path(corpus, "zarr.json").exists() else None


@task
def publish_artifacts(corpus: str, ingested: dict, built: dict) -> None:
    """The build report and its pictures as Prefect artifacts."""
    key = "build-" + "".join(c if c.isalnum() else "-" for c in Path(corpus).name).lower()
    head = [f"**Corpus** `{corpus}`, version **{built['version']}** ({built['mode']}: "
            f"{built['reason']}).", "",
            f"Ingest: {len(ingested['added'])} new session(s) ({ingested['frames_added']} "
            f"frames), {len(ingested['skipped'])} already in the corpus, "
            f"{len(ingested['failed'])} rejected.", ""]
    head += [f"- rejected `{k}`: {v}" for k, v in ingested["failed"].items()]
    pics = [f"- {Path(p).name}: `{p}`" for p in built["pictures"]]
    create_markdown_artifact(key=key, markdown="\n".join(head + ["", built["report"], "",
                                                                 "Pictures:", *pics]),
                             description=f"vss build report, {built['version']}")
    for p in built["pictures"]:
        create_link_artifact(link=Path(p).resolve().as_uri(), link_text=Path(p).name,
                             description=f"{built['version']}: {Path(p).name}")


@flow(name="build-corpus", log_prints=True)
def build_corpus(captures: str, corpus: str, full: bool = False, scheduler: str | None = None,
                 n_components: int = 10, depth_weight: float = 1.0,
                 texture_weight: float = 1.0, drift_threshold: float = 2.0) -> dict:
    """Ingest new capture sessions from ``captures`` into ``corpus`` and publish a new
    corpus version (incremental when the metric still fits, else a full rebuild).

    Parameters
    ----------
    captures : str
        The captures inbox (a folder of session folders).
    corpus : str
        The corpus store (created on first run).
    full : bool
        Refit the similarity basis (a full rebuild) even if the new frames fit it.
    scheduler : str, optional
        Address of an existing dask.distributed scheduler to run every dask
        computation on (default: this machine).
    n_components, depth_weight, texture_weight
        Similarity basis parameters.
    drift_threshold : float
        Refit the basis (full rebuild) when the new frames' drift exceeds this
        (``vss_core.params.IncrementalParams``).
    """
    from vss_core.cluster import connect, describe
    from vss_core.errors import CaptureFormatError
    from vss_core.params import BuildParams, IncrementalParams, PCAParams

    log = get_run_logger()
    captures, corpus = str(Path(captures).absolute()), str(Path(corpus).absolute())
    params = BuildParams(pca=PCAParams(n_components=n_components, depth_weight=depth_weight,
                                       texture_weight=texture_weight),
                         incremental=IncrementalParams(drift_threshold=drift_threshold)).to_dict()
    names = discover(captures)  # a missing inbox fails here, naming the path
    before = serving_version(corpus)
    log.info("%d session folder(s) in %s", len(names), captures)
    if not names and before is None:
        log.info("nothing new: the inbox %s is empty and there is no corpus yet", captures)
        return {"corpus": corpus, "version": None, "mode": "unchanged", "added": [],
                "failed": {}}
    with connect(scheduler, corpus=corpus) as client:
        log.info("dask runs on the %s", describe(client))
        ingested = ingest_new(captures, corpus)
        for name, err in ingested["failed"].items():
            log.warning("session %s rejected: %s", name, err)
        if not Path(corpus, "zarr.json").exists():
            raise CaptureFormatError(f"no corpus at {corpus}: none of the {len(names)} "
                                     f"session(s) in {captures} could be ingested")
        built = build_version(corpus, params, full)
    if not ingested["added"] and built["version"] == before:
        log.info("nothing new: %d session(s) already in the corpus; version %s still serves",
                 len(ingested["skipped"]), built["version"])
    else:
        drift = "" if built["drift"] is None else f", drift {built['drift']:.2f}"
        log.info("published version %s (%s: %s%s)", built["version"], built["mode"],
                 built["reason"], drift)
        publish_artifacts(corpus, ingested, built)
    return {"corpus": corpus, "version": built["version"],
            "mode": built["mode"] if built["version"] != before else "unchanged",
            "added": ingested["added"], "failed": ingested["failed"]}
