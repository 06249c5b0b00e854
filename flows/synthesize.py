"""Prefect flow ``synthesize``: a talking face for a phone file or text, on demand.

Orchestration only: the target is read (``vss_core.targets``), the audio checked,
and ``vss_core.output.synthesize`` writes the frames, manifest, preview and contact
sheet from one complete corpus version (the current one when the run starts, or the
one named), so a rebuild running meanwhile never mixes versions into one output.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_link_artifact, create_markdown_artifact

from flows.progress import LogProgress

__all__ = ["synthesize"]


@task
def resolve_version(corpus: str, version: str | None) -> dict:
    """The corpus version to read (``vss_core.versions.version_attrs``)."""
    from vss_core.versions import current_version, version_attrs

    v = version or current_version(corpus)
    snap = version_attrs(corpus, v)
    return {"version": v, "n_intervals": snap["n_intervals"], "fps": snap["fps"],
            "sessions": snap["sessions"]}


@task
def load_target(corpus: str, phones: str | None, text: str | None, phone_set: str,
                n_intervals: int):
    """The target phones (``vss_core.targets``)."""
    from vss_core.targets import phone_durations, read_target, text_target

    if (phones is None) == (text is None):
        raise ValueError("give exactly one of phones (a .TextGrid/.lab path) and text")
    if phones is not None:
        return read_target(phones, phone_set)
    return text_target(text, phone_durations(corpus, n_intervals))


@task
def check_audio(audio: str, target, snap: dict) -> dict:
    """The audio against the target and the corpus (``vss_core.targets.check_audio``)."""
    from vss_core.targets import check_audio as check
    from vss_core.targets import expected_sample_rate

    return check(audio, target, expected_sample_rate(snap["sessions"]), snap["fps"])


@task(retries=1, retry_delay_seconds=5)
def write_synthesis(corpus: str, target, out: str, audio: str | None, method: str,
                    version: str, seed: int, overwrite: bool) -> dict:
    """Write the synthesis (``vss_core.output.synthesize``)."""
    from vss_core.output import synthesize as run

    res = run(corpus, target, out, audio=audio, method=method, version=version, seed=seed,
              overwrite=overwrite, progress=LogProgress(get_run_logger()))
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
    log = get_run_logger()
    snap = resolve_version(corpus, version)
    log.info("reading corpus %s version %s", corpus, snap["version"])
    target = load_target(corpus, phones, text, phone_set, snap["n_intervals"])
    if audio:
        check_audio(audio, target, snap)
    res = write_synthesis(corpus, target, out, audio, method, snap["version"], seed, overwrite)
    for pos, want, used in res["substitutions"]:
        log.warning("target phone %s /%s/ not in the corpus: used /%s/", pos, want, used)
    key = "synthesis-" + "".join(c if c.isalnum() else "-" for c in Path(out).name).lower()
    lines = [f"**{res['n_frames']} frames** ({res['duration']:.2f} s) from `{corpus}` "
             f"version {snap['version']}, method {method}, {res['joins']} joins, "
             f"{res['seconds']['total']:.1f} s.", "", "| output | path |", "|---|---|"]
    lines += [f"| {k} | `{v}` |" for k, v in res["files"].items()]
    create_markdown_artifact(key=key, markdown="\n".join(lines),
                             description=f"vss synthesis into {out}")
    for name, path in res["files"].items():
        create_link_artifact(link=Path(path).resolve().as_uri(), link_text=name,
                             description=f"synthesis {name}")
    log.info("outputs in %s", res["out"])
    return res
