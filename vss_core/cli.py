"""The ``vss`` command line.

Sub-commands build the configuration from their options and call :mod:`vss_core`;
no logic lives here beyond argument handling, progress display and exit codes.
"""

from __future__ import annotations

import functools
import logging
import sys
import time
from pathlib import Path

import typer

from .errors import IngestError, VSSError, storage_error
from .progress import ProgressReporter

__all__ = ["app", "main"]

DEMO_TEXT = "Thank you for the warm welcome, my friends. Shall we begin?"

app = typer.Typer(
    help="vss: visual speech synthesis from captured 3D video (Edge & Hilton).\n\n"
    "Typical use: 'vss synth-captures' (or your own captures) -> 'vss ingest' -> "
    "'vss build' -> 'vss info'.  'vss demo' runs the whole job on the built-in synthetic "
    "captures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _paragraphs(doc: str | None) -> str:
    """A docstring as help text: paragraphs kept, their hard line breaks removed, so the
    terminal (rich, through typer) wraps them to its own width."""
    import inspect

    paras = inspect.cleandoc(doc or "").split("\n\n")
    return "\n\n".join(" ".join(line.strip() for line in p.splitlines()) for p in paras)


def _command(name: str | None = None):
    """``app.command`` with the function's docstring as unwrapped help text, and no
    Python traceback for an operational fault: a file system that refuses (no space,
    read-only, permissions, I/O error) or a vss error becomes one message naming the
    file, what happened and what to do."""
    def register(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except VSSError as err:
                _fail(err)
            except OSError as err:
                _fail(storage_error(err, f"running 'vss {name or fn.__name__}'",
                                    kwargs.get("corpus") or kwargs.get("out")))
        return app.command(name, help=_paragraphs(fn.__doc__))(run)
    return register


def _workers(n: int | None) -> int | None:
    if n is not None and n < 1:
        _fail(ValueError(f"--workers is {n}; expected a number of threads >= 1"), 2)
    return n


def _abs(path: Path | None) -> Path | None:
    """An absolute path (dask workers may run in another working directory)."""
    return None if path is None else Path(path).expanduser().absolute()


_reporters: list = []


def _progress() -> ProgressReporter:
    """The progress display of this command (closed before an error is printed)."""
    _reporters.append(ProgressReporter())
    return _reporters[-1]


def _setup_logging(verbose: bool):
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _fail(err: Exception, code: int = 1):
    for r in _reporters:
        r.close()
    typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


@_command("synth-captures")
def synth_captures(
    out: Path = typer.Argument(None, help="Captures folder to write EXR sessions into."),
    sessions: int = typer.Option(4, help="Number of capture sessions."),
    sentences: int = typer.Option(5, help="Sentences per session."),
    seed: int = typer.Option(0, help="Seed: speaker identity and everything said."),
    small: bool = typer.Option(False, help="Small frames (50x50 depth, 128x128 texture) "
                               "instead of the rig's 200x200 + 512x512."),
    phone_set: str = typer.Option("arpabet", help="Label spelling: arpabet or ipa."),
    labels: str = typer.Option("TextGrid", help="Label file format: TextGrid or lab."),
    audio: bool = typer.Option(True, help="Write audio.wav."),
    corpus: Path = typer.Option(None, help="Direct mode: write frames straight into this "
                                "NEW corpus store instead of EXR files."),
    frames: int = typer.Option(18000, help="Direct mode: total frames to write."),
    workers: int = typer.Option(None, help="Parallel render threads (default: all CPUs)."),
):
    """Generate synthetic talking-face captures: a procedural 3D face saying English sentences.

    EXR mode (OUT given) writes the capture-session format with phone labels, audio and
    a ground_truth.csv of mouth parameters per frame.  Direct mode (--corpus) writes
    --frames frames straight into a corpus store, for full-scale benchmarks.
    """
    from .rig.capture import write_capture_set, write_direct_corpus
    from .rig.params import RigParams

    params = RigParams(depth_shape=(50, 50), texture_shape=(128, 128)) if small else RigParams()
    show = _progress()
    try:
        if corpus is not None:
            t0 = time.perf_counter()
            info = write_direct_corpus(corpus, frames, seed=seed, params=params,
                                       progress=show, num_workers=workers)
            dt = time.perf_counter() - t0
            typer.echo(f"wrote {info['n_frames']} frames in {len(info['sessions'])} sessions to "
                       f"{corpus} ({info['bytes'] / 1e9:.2f} GB) in {dt:.1f} s "
                       f"({info['n_frames'] / dt:.1f} frames/s)")
        elif out is not None:
            folders = write_capture_set(out, n_sessions=sessions,
                                        sentences_per_session=sentences, seed=seed,
                                        params=params, phone_set=phone_set, label_format=labels,
                                        audio=audio, progress=show, num_workers=workers)
            typer.echo(f"wrote {len(folders)} capture sessions to {out}")
        else:
            _fail(ValueError("give a captures folder OUT, or --corpus DIR for direct mode"), 2)
    except (VSSError, FileExistsError, ValueError) as err:
        _fail(err)


@_command()
def ingest(
    captures: Path = typer.Argument(..., help="Folder of capture sessions (or one session)."),
    corpus: Path = typer.Option(..., help="Corpus store to create or append to."),
    frames_per_chunk: int = typer.Option(None, help="Frames per zarr chunk (new corpus only)."),
    workers: int = typer.Option(None, help="Parallel decode threads (default: all CPUs)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log each session's "
                                 "progress and rejections as they happen."),
    scheduler: str = typer.Option(None, help="Address of a dask.distributed scheduler "
                                  "(tcp://HOST:PORT) to run on instead of this machine."),
    replace: list[str] = typer.Option(None, "--replace", help="Re-ingest this session from "
                                      "its files although the corpus holds it (repeatable)."),
):
    """Append every capture session the corpus does not hold yet (idempotent).

    Each session lands whole or not at all; bad sessions are reported with the file and
    what was expected, and the command exits 1 if any was rejected.  A session already
    ingested whose labels changed (a corrected phones.TextGrid) gets its labels replaced,
    frames kept; one whose frames changed is left as ingested unless named with
    --replace."""
    from .cluster import connect
    from .corpus.ingest import ingest as run_ingest
    from .params import IngestParams

    _setup_logging(verbose)
    params = IngestParams(**({"frames_per_chunk": frames_per_chunk} if frames_per_chunk else {}))
    captures, corpus = _abs(captures), _abs(corpus)
    with connect(scheduler, corpus=corpus):
        report = run_ingest(captures, corpus, params, progress=_progress(),
                            num_workers=_workers(workers), raise_on_failure=False,
                            replace=replace or ())
    for r in _reporters:
        r.close()
    for name in report.changed:
        typer.secho(f"warning: session {name!r}: its frames changed since it was ingested; "
                    f"left as ingested (re-ingest with --replace {name})",
                    fg=typer.colors.YELLOW, err=True)
    where = f"corpus: {corpus}" if (corpus / "zarr.json").exists() else "no corpus written"
    extra = "".join(f"; {len(v)} {k}" for k, v in (("relabelled", report.relabelled),
                                                      ("replaced", report.replaced)) if v)
    typer.echo(f"ingested {len(report.added)} session(s), {report.frames_added} frames "
               f"({report.fps:.1f} frames/s); {len(report.skipped)} already in the corpus"
               f"{extra}; {where}")
    for name in report.relabelled:
        typer.echo(f"  labels of {name!r} replaced (frames kept); the next build uses them")
    if report.stopped is not None:
        _fail(report.stopped)
    if report.failed:
        _fail(IngestError(report.failed))


@_command()
def verify(
    corpus: Path = typer.Option(..., help="Corpus store."),
    version: str = typer.Option("all", help="Version to check: an id, 'all' or 'none'."),
    frames: bool = typer.Option(True, help="Check the frame arrays."),
):
    """Check that every committed chunk file of the corpus exists, with the size and
    CRC-32C recorded when it was written (frames and versions).

    Exits 1 and lists every missing or damaged file (array, chunk, frames and session)
    if any is."""
    from .corpus.integrity import verify as run_verify

    t0 = time.perf_counter()
    rep = run_verify(_abs(corpus), version, frames=frames)
    for line in rep.problems:
        typer.secho(f"damaged: {line}", fg=typer.colors.RED, err=True)
    typer.echo(f"checked {rep.checked} chunk files in {time.perf_counter() - t0:.1f} s: "
               + ("all intact" if rep.ok else f"{len(rep.problems)} missing or damaged"))
    if not rep.ok:
        if rep.damaged_sessions:
            typer.echo("damaged sessions: " + ", ".join(sorted(rep.damaged_sessions))
                       + " (restore a good copy, or 'vss ingest CAPTURES --corpus ... "
                       "--replace SESSION')")
        if rep.damaged_versions:
            typer.echo("damaged versions: " + ", ".join(sorted(rep.damaged_versions))
                       + " ('vss build --force' publishes a new one)")
        raise typer.Exit(1)


@_command()
def remove(
    sessions: list[str] = typer.Argument(..., help="Session names (as 'vss info' lists)."),
    corpus: Path = typer.Option(..., help="Corpus store."),
):
    """Take sessions out of a corpus (their frames are compacted away).

    Later sessions' frames move down to close the gap, so every version built on frames
    that moved is retired; the next 'vss build' publishes a version without the removed
    sessions."""
    from .corpus.edit import remove_sessions

    rep = remove_sessions(_abs(corpus), sessions)
    retired = ", ".join(rep["versions_retired"]) or "none"
    typer.echo(f"removed {len(rep['removed'])} session(s), {rep['frames_removed']} frames; "
               f"{rep['n_frames']} frames left; versions retired: {retired}")
    typer.echo("run 'vss build' to publish a version without them")


@_command()
def build(
    corpus: Path = typer.Option(..., help="Corpus store made by 'vss ingest'."),
    components: int = typer.Option(10, help="Components of the similarity basis."),
    depth_weight: float = typer.Option(1.0, help="Share of the metric given to geometry."),
    texture_weight: float = typer.Option(1.0, help="Share of the metric given to texture."),
    power_iterations: int = typer.Option(0, help="Extra covariance passes of the randomized "
                                         "PCA (one read of the frames each)."),
    force: bool = typer.Option(False, help="Recompute every stage from scratch."),
    full: bool = typer.Option(False, "--full", help="Refit the metric (basis and sigma) "
                              "instead of adding new sessions incrementally."),
    drift_threshold: float = typer.Option(2.0, help="Refit when the new frames' drift "
                                          "against the kept basis exceeds this."),
    workers: int = typer.Option(None, help="Parallel threads (default: all CPUs)."),
    scheduler: str = typer.Option(None, help="Address of a dask.distributed scheduler "
                                  "(tcp://HOST:PORT) to run on instead of this machine."),
):
    """Build the similarity metric and the unit graph as a new corpus version.

    Haar wavelets, 3x3x3 median on the finest level, hierarchical streaming PCA, the
    blockwise transition matrix, and the unit graph.  The version is published
    atomically (versions/<id>, pointer versions/CURRENT); readers keep the previous one
    until then, and a killed build resumes its finished stages on the next run.

    New sessions are added incrementally on the kept metric unless --full or the drift
    says otherwise; unchanged stages are linked, and with nothing new nothing is
    published.  Pictures and a report go to <corpus>.report/.
    """
    from .build import build as run_build
    from .cluster import connect, describe
    from .params import BuildParams, IncrementalParams, PCAParams

    try:
        params = BuildParams(pca=PCAParams(n_components=components, depth_weight=depth_weight,
                                           texture_weight=texture_weight,
                                           power_iterations=power_iterations),
                             incremental=IncrementalParams(drift_threshold=drift_threshold))
        corpus = _abs(corpus)
        with connect(scheduler, corpus=corpus) as client:
            typer.echo(f"dask runs on the {describe(client)}")
            rep = run_build(corpus, params, force=force, full=full,
                            progress=_progress(), num_workers=_workers(workers))
    except (VSSError, ValueError) as err:
        _fail(err)
    drift = "" if rep.drift is None else f", drift {rep.drift:.3f}"
    typer.echo(f"version {rep.version}: {rep.mode} ({rep.reason}); {rep.frames_added} frames "
               f"added{drift}")
    for stage, what in rep.stages.items():
        typer.echo(f"{stage:12s} {what:11s} {rep.seconds[stage]:7.1f} s")
    typer.echo(f"basis: {rep.figures['n_components']} components explain "
               f"{100 * rep.figures['explained']:.1f} % of the weighted variance")
    c = rep.figures["graph"]
    typer.echo(f"graph: {c['units']} units, {c['after_within_state']} edges after pruning "
               f"(of {c['ordered_pairs']} ordered pairs)")
    typer.echo("pictures: " + ", ".join(str(p) for p in rep.pictures))


@_command()
def info(
    corpus: Path = typer.Option(..., help="Corpus store."),
    preview: Path = typer.Option(None, help="Also write a contact-sheet PNG of the corpus."),
):
    """Summarise a corpus: sessions, frames, duration, phones, size on disk, and its built
    versions (the current one marked *)."""
    from .corpus.store import open_corpus
    from .corpus.versions import current_version, list_versions, pointer_problem, version_attrs
    from .evaluation.report import corpus_summary

    try:
        ds = open_corpus(corpus)
    except VSSError as err:
        _fail(err)
    typer.echo(corpus_summary(ds, corpus))
    cur = current_version(corpus)
    problem = pointer_problem(corpus)
    if problem:
        typer.secho(f"warning: {problem}; serving the newest version {cur} ('vss build' "
                    "rewrites the pointer)", fg=typer.colors.YELLOW, err=True)
    if cur is None:
        typer.echo("  built      nothing yet (run vss build)")
    else:
        v = version_attrs(corpus, cur)
        drift = "" if v.get("drift") is None else f", drift {v['drift']:.3f}"
        typer.echo(f"  version    {cur} (current): {v['mode']} build of {v['n_frames']} frames "
                   f"in {len(v['sessions'])} sessions at {v['created']}; metric fit in "
                   f"{v['metric']['version']}{drift}")
        for name in list_versions(corpus):
            a = version_attrs(corpus, name)
            typer.echo(f"  versions   {name}{' *' if name == cur else '  '} {a['mode']:11s} "
                       f"{a['n_frames']:7d} frames  {a['created']}")
    from .corpus.integrity import check_present

    rep = check_present(corpus, "all")
    if not rep.ok:
        for line in rep.problems[:20]:
            typer.secho(f"damaged: {line}", fg=typer.colors.RED, err=True)
        _fail(VSSError(f"{corpus}: {len(rep.problems)} chunk file(s) missing or of the wrong "
                       f"size; 'vss verify --corpus {corpus}' lists them and says what to do"))
    if preview is not None:
        from .render.preview import contact_sheet
        contact_sheet(ds, preview)
        typer.echo(f"contact sheet: {preview}")


@_command()
def synthesize(
    corpus: Path = typer.Option(..., help="A built corpus ('vss build')."),
    out: Path = typer.Option(..., help="Output folder (must not exist or be empty, unless "
                             "--overwrite; never inside the corpus)."),
    phones: Path = typer.Option(None, help="Target phones with timings: .TextGrid (tier "
                                "'phones') or HTK .lab."),
    text: str = typer.Option(None, help="Target as English text instead: CMUdict "
                             "pronunciations, durations from the corpus."),
    audio: Path = typer.Option(None, help="WAV to mux into the preview (the corpus's "
                               "sample rate; at least as long as the phones)."),
    phone_set: str = typer.Option("arpabet", help="Spelling of --phones: arpabet or ipa."),
    method: str = typer.Option("viterbi", help="Unit selection: viterbi, greedy or random."),
    version: str = typer.Option(None, help="Corpus version (default: the current one)."),
    seed: int = typer.Option(0, help="Seed of the head motion (and of --method random)."),
    head_motion: float = typer.Option(3.0, help="Largest head rotation, degrees (0: none)."),
    overwrite: bool = typer.Option(False, help="Replace an existing output folder."),
    frames: bool = typer.Option(True, help="Write frames/<n>.exr."),
    preview: bool = typer.Option(True, help="Render preview.mp4 and contact_sheet.png."),
):
    """Synthesise a talking face for a phone sequence (or text) from a built corpus.

    Writes frames/<n>.exr (depth Z + RGB of each played-back frame), manifest.csv
    (which captured frame every output frame shows), preview.mp4 (3D render with head
    motion and the audio) and contact_sheet.png."""
    from .corpus.versions import lease_version
    from .params import RenderParams
    from .synthesis.output import synthesize as run_synthesize
    from .synthesis.targets import prepare_target

    corpus = _abs(corpus)
    try:
        with lease_version(corpus, version) as version:  # no cleanup removes it meanwhile
            version, target, _ = prepare_target(corpus, version=version, phones=phones,
                                                text=text, phone_set=phone_set, audio=audio)
            typer.echo(f"target: {len(target)} phones, {target.last_end:.2f} s "
                       f"({target.source}); corpus version {version}")
            res = run_synthesize(corpus, target, out, audio=audio, method=method,
                                 version=version,
                                 render=RenderParams(head_motion_deg=head_motion), seed=seed,
                                 overwrite=overwrite, frames=frames, preview=preview,
                                 progress=_progress())
    except (VSSError, ValueError) as err:
        _fail(err)
    for pos, want, used in res.substitutions:
        typer.secho(f"warning: target phone {pos} /{want}/ is not in the corpus; used the "
                    f"nearest viseme class /{used}/", fg=typer.colors.YELLOW, err=True)
    joins = sum(r["jump"] for r in res.plan.rows)
    typer.echo(f"{res.n_frames} frames ({res.duration:.2f} s), {len(res.plan.path)} units, "
               f"{joins} joins, in {res.seconds['total']:.1f} s "
               f"({res.duration / res.seconds['total']:.2f}x real time)")
    typer.echo(f"outputs in {res.out}:")
    for name, path in res.files.items():
        typer.echo(f"  {name:14s} {path}")


@_command()
def evaluate(
    corpus: Path = typer.Option(..., help="A built corpus."),
    k: int = typer.Option(12, help="Captured sentences to leave out and resynthesise."),
    out: Path = typer.Option(None, help="Folder for evaluation.md/.json/.png "
                             "(default: <corpus>.report)."),
    version: str = typer.Option(None, help="Corpus version (default: the current one)."),
    min_pause: float = typer.Option(0.25, help="Shortest silence (s) between sentences."),
    seed: int = typer.Option(0, help="Seed of the random baseline."),
):
    """Leave-one-sentence-out resynthesis: Viterbi vs greedy tiles vs random units.

    Each of K captured sentences is synthesised from the rest of the corpus with its own
    phone timings and compared frame by frame with the capture (similarity-space error,
    mouth texture RMSE, depth RMSE, joins per second, mean join cost)."""
    from .corpus.paths import inside
    from .corpus.versions import lease_version
    from .evaluation.evaluate import evaluate as run_evaluate
    from .evaluation.evaluate import markdown

    corpus = _abs(corpus)
    if out is not None and inside(out, corpus):
        _fail(VSSError(f"--out {out} is inside the corpus {corpus} (perhaps through another "
                       "name for it); expected a folder outside it"))
    try:
        with lease_version(corpus, version) as version:
            res = run_evaluate(corpus, k=k, out=out, version=version, min_pause_s=min_pause,
                               seed=seed, progress=_progress())
    except (VSSError, ValueError) as err:
        _fail(err)
    typer.echo(markdown(res))
    typer.echo("written: " + ", ".join(res["files"].values()))


@_command()
def demo(
    workdir: Path = typer.Option(Path("work/demo"), help="Where captures and corpus go."),
    sessions: int = typer.Option(4, help="Synthetic capture sessions."),
    sentences: int = typer.Option(5, help="Sentences per session."),
    seed: int = typer.Option(0),
    text: str = typer.Option(DEMO_TEXT, help="What the synthesised face says."),
):
    """The main job on the built-in synthetic captures (re-running reuses what is there).

    Generates a capture set, ingests it, builds the similarity metric and the unit graph,
    synthesises an utterance (EXR frames, manifest, 3D preview video) and evaluates
    Viterbi selection against the baselines."""
    from .build import build as run_build
    from .corpus.ingest import ingest as run_ingest
    from .corpus.store import open_corpus
    from .evaluation.evaluate import evaluate as run_evaluate
    from .evaluation.evaluate import markdown
    from .evaluation.report import corpus_summary
    from .render.preview import contact_sheet
    from .rig.capture import write_capture_set
    from .synthesis.output import synthesize as run_synthesize
    from .synthesis.targets import prepare_target

    captures, corpus = workdir / "captures", workdir / "corpus.zarr"
    synth_out, eval_out = workdir / "synthesis", workdir / "evaluation"
    show = _progress()
    t0 = time.perf_counter()
    try:
        if captures.exists() and any(captures.iterdir()):
            typer.echo(f"[1/6] captures exist in {captures}; reusing them")
        else:
            typer.echo(f"[1/6] rendering {sessions} synthetic capture sessions -> {captures}")
            write_capture_set(captures, n_sessions=sessions, sentences_per_session=sentences,
                              seed=seed, progress=show)
        typer.echo(f"[2/6] ingesting -> {corpus}")
        report = run_ingest(captures, corpus, progress=show)
        typer.echo(f"      {len(report.added)} new session(s), {report.frames_added} frames "
                   f"({report.fps:.1f} frames/s), {len(report.skipped)} already ingested")
        typer.echo("[3/6] building the similarity metric and the unit graph")
        rep = run_build(corpus, progress=show)
        for stage, what in rep.stages.items():
            typer.echo(f"      {stage:12s} {what:11s} {rep.seconds[stage]:7.1f} s")
        typer.echo(f"      version {rep.version} ({rep.mode}); basis: "
                   f"{rep.figures['n_components']} components explain "
                   f"{100 * rep.figures['explained']:.1f} % of the weighted variance")
        ds = open_corpus(corpus)
        sheet = workdir / "corpus_contact_sheet.png"
        typer.echo("[4/6] summary and contact sheet")
        contact_sheet(ds, sheet)
        typer.echo(corpus_summary(ds, corpus))
        typer.echo(f"[5/6] synthesising {text!r} -> {synth_out}")
        version, target, _ = prepare_target(corpus, version=rep.version, text=text)
        res = run_synthesize(corpus, target, synth_out, version=version, overwrite=True,
                             progress=show)
        typer.echo(f"      {res.n_frames} frames ({res.duration:.2f} s) in "
                   f"{res.seconds['total']:.1f} s")
        typer.echo("[6/6] leave-one-sentence-out evaluation: viterbi vs greedy vs random")
        ev = run_evaluate(corpus, k=8, out=eval_out, progress=show)
        typer.echo(markdown(ev))
    except (VSSError, FileExistsError) as err:
        _fail(err)
    pics = "\n".join(f"  picture        {p}" for p in rep.pictures)
    typer.echo(f"\ndone in {time.perf_counter() - t0:.1f} s.  Outputs:\n"
               f"  captures       {captures}\n  corpus         {corpus}  "
               f"(version {rep.version}; xarray.open_zarr('{corpus}'))\n"
               f"  contact sheet  {sheet}\n{pics}\n"
               f"  build report   {rep.pictures[0].parent / 'build_report.md'}\n"
               f"  synthesis      {synth_out}/  (preview.mp4, contact_sheet.png, "
               f"manifest.csv, frames/*.exr)\n"
               f"  evaluation     {ev['files']['markdown']}  (+ .json, .png)")


def main():  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover - python -m vss_core.cli
    app()
