"""Prefect flow ``synthesize``: a talking face for a phone file or text, on demand.

Orchestration only: the version is resolved, the target read and the audio checked
(``vss_core.synthesis.targets.prepare_target``), and ``vss_core.synthesis.output.synthesize`` writes the frames, manifest, preview and contact
sheet from one complete corpus version (the current one when the run starts, or the
one named), so a rebuild running meanwhile never mixes versions into one output.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_link_artifact, create_markdown_artifact

from flows.retry import retry_transient
from vss_core.progress import ProgressReporter

__all__ = ["synthesize"]


@task
def prepare(corpus: str, version: str | None, phones: str | None, text: str | None,
            phone_set: str, audio: str | None) -> tuple:
    """Version, target and checked audio (``vss_core.synthesis.targets.prepare_target``)."""
    from vss_core.synthesis.targets import prepare_target

    return prepare_target(corpus, version=version, phones=phones, text=text,
                          phone_set=phone_set, audio=audio)


@task(retries=1, retry_delay_seconds=5, retry_condition_fn=retry_transient)
def write_synthesis(corpus: str, target, out: str, audio: str | None, method: str,
                    version: str, seed: int, overwrite: bool) -> dict:
    """Write the synthesis (``vss_core.synthesis.output.synthesize``)."""
    from vss_core.synthesis.output import synthesize as run

    res = run(corpus, target, out, audio=audio, method=method, version=version, seed=seed,
              overwrite=overwrite, progress=ProgressReporter(logger=get_run_logger()))
    return {"out": str(res.out), "n_frames": res.n_frames, "duration": res.duration,
            "files": {k: str(v) for k, v in res.files.items()}, "seconds": res.seconds,
            "joins": int(sum(r["jump"] for r in res.plan.rows)),
            "substitutions": [list(s) for s in res.substitutions]}


@flow(name="synthesize", log_prints=True)
def synthesize(corpus: str, out: str, phones: str | None = None, text: str | None = None,
               audio: str | None = None, method: str = "viterbi", version: str | None = None,
               phone_set: str = "arpabet", seed: int = 0, overwrite: bool = False) -> dict:
    """Synthesise ``phones`` (a .TextGrid/.lab file) or ``text`` from ``corpus`` into
    ``out``: frames/<n>.exr, manifest.csv, preview.mp4, contact_sheet.png.

    Parameters
    ----------
    corpus, out : str
    phones, text : str, optional
        Exactly one.
    audio : str, optional
        WAV muxed into the preview.
    method : {"viterbi", "greedy", "random"}
    version : str, optional
        Corpus version (default: the current one when the run starts).
    phone_set : {"arpabet", "ipa"}
    seed : int
    overwrite : bool
    """
    from vss_core.corpus.versions import lease_version

    log = get_run_logger()
    with lease_version(corpus, version) as version:  # no cleanup removes it meanwhile
        version, target, _ = prepare(corpus, version, phones, text, phone_set, audio)
        log.info("reading corpus %s version %s; target %s (%d phones)", corpus, version,
                 target.source, len(target))
        res = write_synthesis(corpus, target, out, audio, method, version, seed, overwrite)
    for pos, want, used in res["substitutions"]:
        log.warning("target phone %s /%s/ not in the corpus: used /%s/", pos, want, used)
    key = "synthesis-" + "".join(c if c.isalnum() else "-" for c in Path(out).name).lower()
    lines = [f"**{res['n_frames']} frames** ({res['duration']:.2f} s) from `{corpus}` "
             f"version {version}, method {method}, {res['joins']} joins, "
             f"{res['seconds']['total']:.1f} s.", "", "| output | path |", "|---|---|"]
    lines += [f"| {k} | `{v}` |" for k, v in res["files"].items()]
    create_markdown_artifact(key=key, markdown="\n".join(lines),
                             description=f"vss synthesis into {out}")
    for name, path in res["files"].items():
        create_link_artifact(link=Path(path).resolve().as_uri(), link_text=name,
                             description=f"synthesis {name}")
    log.info("outputs in %s", res["out"])
    return res
