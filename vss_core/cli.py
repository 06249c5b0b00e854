"""The ``vss`` command line.

Sub-commands build the configuration from their options and call :mod:`vss_core`;
no logic lives here beyond argument handling, progress display and exit codes.
"""

from __future__ import annotations

import functools
import logging
import math
import sys
import time
from pathlib import Path

import typer

from .errors import CorpusVersionError, IngestError, VSSError, storage_error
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


_ONE_ARENA = {"ingest", "build", "synthesize", "demo"}
"""Commands whose threads share one malloc arena (:func:`vss_core.malloc.one_malloc_arena`):
about as fast, with less peak memory (ingest 37 %, build 18 %, synthesis 9 %)."""


def _command(name: str | None = None):
    """``app.command`` with the function's docstring as unwrapped help text, and no
    Python traceback for an operational fault: a file system that refuses (no space,
    read-only, permissions, I/O error) or a vss error becomes one message naming the
    file, what happened and what to do."""
    def register(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            if (name or fn.__name__) in _ONE_ARENA:
                from .malloc import one_malloc_arena

                one_malloc_arena()  # before any thread starts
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
    accept_unlabelled_speech: bool = typer.Option(
        False, "--accept-unlabelled-speech", help="Take sessions whose audio.wav speaks "
        "where their labels give silence (refused by default), storing those frames as "
        "silence."),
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
                            replace=replace or (),
                            accept_unlabelled_speech=accept_unlabelled_speech)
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


@_command("import-meshes")
def import_meshes(
    src: Path = typer.Argument(..., help="Folder of meshes (per-frame OBJ/PLY, or a template "
                               "mesh + (T, V, 3) .npy), audio.wav and phones.TextGrid / "
                               ".lab or transcript.txt."),
    out: Path = typer.Argument(..., help="Capture session folder to write (must not exist)."),
    fps: float = typer.Option(None, help="Frames per second of the meshes, where "
                              "SRC/session.json gives none."),
    template: Path = typer.Option(None, help="Mesh in the canonical head frame: the first "
                                  "frame is fitted to it rigidly (and for a .npy, its "
                                  "topology)."),
    registered: bool = typer.Option(False, "--registered", help="Per-frame files share one "
                                    "topology: interpolate vertices instead of taking the "
                                    "nearest frame."),
    units: str = typer.Option("auto", help="Mesh units: auto, mm, cm or m."),
    keep_position: bool = typer.Option(False, "--keep-position", help="Keep the meshes' "
                                       "position (origin on the optical axis at --depth-mm) "
                                       "instead of centring the first frame."),
    depth_mm: float = typer.Option(550.0, help="Camera distance of the face's nearest point "
                                   "(or, with --keep-position, of the mesh origin), mm."),
    out_fps: float = typer.Option(25.0, help="Frame rate of the session (the corpus rate)."),
    depth_size: int = typer.Option(200, help="Depth map rows and columns."),
    texture_size: int = typer.Option(512, help="Texture rows and columns."),
    field: float = typer.Option(200.0, help="Field of view of both maps, mm."),
    workers: int = typer.Option(None, help="Threads reading meshes and writing EXR files "
                                "(default: all CPUs)."),
    check_unused: bool = typer.Option(True, "--check-unused/--used-only", help="Also read "
                                      "the source frames that retiming skips and refuse a "
                                      "damaged one; --used-only reads only those used."),
):
    """Turn a mesh sequence with its audio and labels into a capture session for 'vss ingest'.

    The meshes are placed in a canonical head frame (the first frame centred, or fitted
    to --template), retimed to --out-fps (registered meshes interpolated, scans by
    nearest frame; labels and audio keep their times) and rendered along the optical
    axis into depth (mm) and texture EXR frames.  Untextured meshes get a shaded texture,
    flagged in session.json: the build weighs texture at 0.  Nothing is left at OUT if
    the import fails."""
    from .capture.meshimport import MeshImportParams
    from .capture.meshimport import import_meshes as run_import

    try:
        params = MeshImportParams(fps_out=out_fps, depth_shape=(depth_size, depth_size),
                                  texture_shape=(texture_size, texture_size),
                                  field_mm=(field, field), units=units,
                                  placement="keep" if keep_position else "centre",
                                  depth_mm=depth_mm)
    except ValueError as err:
        _fail(err, 2)
    rep = run_import(_abs(src), _abs(out), fps=fps, template=_abs(template),
                     registered=registered, params=params, progress=_progress(),
                     num_workers=_workers(workers), check_unused=check_unused)
    for r in _reporters:
        r.close()
    how = "interpolated" if rep.kind == "registered" else "nearest frame"
    typer.echo(f"imported {rep.n_source} {rep.kind} mesh frames at {rep.source_fps:g} fps "
               f"({rep.units}) as {rep.n_frames} frames at {rep.fps:g} fps ({how}) into "
               f"{rep.out} in {rep.seconds:.1f} s ({rep.frames_per_second:.1f} frames/s)")
    if rep.n_unused:
        typer.echo(f"{rep.n_unused} source frame(s) no output frame uses: "
                   + ("read and checked" if rep.unused_checked else
                      "not read (--used-only): damage there would go unnoticed"))
    if not rep.textured:
        typer.secho("note: the meshes have no texture: the session's texture is shaded grey "
                    "(session.json \"texture\": \"shaded\"), and 'vss build' weighs texture "
                    "at 0 for a corpus holding it", fg=typer.colors.YELLOW, err=True)
    fit = rep.transform.get("fit_rms_mm")
    if fit is not None:
        typer.echo(f"first frame fitted to the template: RMS {fit:.2f} mm")
    typer.echo(f"next: vss ingest {Path(rep.out).parent} --corpus <corpus>")


@_command()
def verify(
    corpus: Path = typer.Option(..., help="Corpus store."),
    version: str = typer.Option("all", help="Version to check: an id, 'all' or 'none'."),
    frames: bool = typer.Option(True, help="Check the frame arrays."),
    adopt: bool = typer.Option(False, help="First record checksums for what has none (a "
                               "corpus made by an older vss), trusting the files as they are."),
):
    """Check that every committed chunk file of the corpus exists, with the size and
    CRC-32C recorded when it was written (frames and versions).

    Exits 1 and lists every missing or damaged file (array, chunk, frames and session)
    if any is.  --adopt first records manifests for a corpus made before vss kept them
    (only on a corpus known to be good: it trusts the files as they are now)."""
    from .corpus.verify import adopt as run_adopt
    from .corpus.verify import verify as run_verify

    t0 = time.perf_counter()
    if adopt:
        try:
            done = run_adopt(_abs(corpus))
        except VSSError as err:
            _fail(err)
        typer.echo("recorded checksums for: " + (", ".join(done) if done else "nothing (all "
                                                  "had manifests)"))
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
    stabilise: bool = typer.Option(True, help="Remove the rigid head motion (head pose per "
                                   "frame) before the metric; --no-stabilise uses the frames "
                                   "as captured."),
    context_weight: float = typer.Option(None, help="Weight of the phonetic-context target "
                                         "cost in selection (given: that cost at that "
                                         "weight; default: the target cost and its weight "
                                         "are chosen on the tuning split)."),
    target_cost: str = typer.Option(None, help="Force the target cost: context or "
                                    "trajectory (its weight still tuned unless given)."),
    trajectory_weight: float = typer.Option(None, help="Weight of the trajectory target "
                                            "cost (default: tuned)."),
    workers: int = typer.Option(None, help="Parallel threads (default: all CPUs)."),
    scheduler: str = typer.Option(None, help="Address of a dask.distributed scheduler "
                                  "(tcp://HOST:PORT) to run on instead of this machine."),
):
    """Build the similarity metric and the unit graph as a new corpus version.

    Head pose per frame (the rigid motion is removed, so the metric compares mouths, not
    head positions), Haar wavelets, 3x3x3 median on the finest level, hierarchical streaming PCA, the
    blockwise transition matrix, and the unit graph.  The version is published
    atomically (versions/<id>, pointer versions/CURRENT); readers keep the previous one
    until then, and a killed build resumes its finished stages on the next run.

    New sessions are added incrementally on the kept metric unless --full or the drift
    says otherwise; unchanged stages are linked, and with nothing new nothing is
    published.  Pictures and a report go to <corpus>.report/.
    """
    from .build import build as run_build
    from .cluster import connect, describe
    from .evaluation.report import pose_line
    from .params import BuildParams, IncrementalParams, PCAParams, PoseParams, SelectionParams

    try:
        params = BuildParams(pose=PoseParams(enabled=stabilise),
                             selection=SelectionParams(context_weight=context_weight,
                                                       target_cost=target_cost,
                                                       trajectory_weight=trajectory_weight),
                             pca=PCAParams(n_components=components, depth_weight=depth_weight,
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
    for v, why in rep.removed.items():
        typer.secho(f"warning: removed damaged version {v}: {why}", fg=typer.colors.YELLOW,
                    err=True)
    drift = "" if rep.drift is None else f", drift {rep.drift:.3f}"
    typer.echo(f"version {rep.version}: {rep.mode} ({rep.reason}); {rep.frames_added} frames "
               f"added{drift}")
    for stage, what in rep.stages.items():
        typer.echo(f"{stage:12s} {what:11s} {rep.seconds[stage]:7.1f} s")
    typer.echo(pose_line(rep.figures.get("pose", {})))
    if "texture" in rep.figures:
        typer.secho(f"note: {rep.figures['texture']['note']}", fg=typer.colors.YELLOW, err=True)
    if "context_weight" in rep.figures:
        sel = rep.figures.get("selection", {})
        typer.echo(f"selection: {sel.get('target_cost', 'context')} target cost (context "
                   f"weight {rep.figures['context_weight']:g}, trajectory weight "
                   f"{sel.get('trajectory_weight', 1.0):g}; {sel.get('chosen', 'default')})")
    typer.echo(f"basis: {rep.figures['n_components']} components explain "
               f"{100 * rep.figures['explained']:.1f} % of the weighted variance")
    c = rep.figures["graph"]
    typer.echo(f"graph: {c['units']} units, {c['after_self']} edges after pruning "
               f"(of {c['ordered_pairs']} ordered pairs)")
    typer.echo("pictures: " + ", ".join(str(p) for p in rep.pictures))
    for w in rep.warnings:
        typer.secho(f"warning: {w}", fg=typer.colors.YELLOW, err=True)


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
        try:
            v = version_attrs(corpus, cur)
        except VSSError as err:
            _fail(err)
        drift = "" if v.get("drift") is None else f", drift {v['drift']:.3f}"
        typer.echo(f"  version    {cur} (current): {v['mode']} build of {v['n_frames']} frames "
                   f"in {len(v['sessions'])} sessions at {v['created']}; metric fit in "
                   f"{v['metric']['version']}{drift}")
        for name in list_versions(corpus):
            try:
                a = version_attrs(corpus, name)
            except CorpusVersionError:
                continue  # collected by a build meanwhile
            typer.echo(f"  versions   {name}{' *' if name == cur else '  '} {a['mode']:11s} "
                       f"{a['n_frames']:7d} frames  {a['created']}")
    from .corpus.verify import check_present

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


_LABELS_SAID = {
    "file": "labels from {file}",
    "aligned": "labels aligned to the transcript by {aligner}",
    "recognised": "labels RECOGNISED from the audio alone by {recogniser}, not aligned to a "
                  "transcript (expect wrong phones; give --transcript for aligned labels)",
    "tts": "speech generated by {tts[engine]} ({tts[voice]}), phone times from its own "
           "phoneme events",
    "tts+aligned": "speech generated by {tts[engine]} ({tts[voice]}) and aligned by {aligner}",
    "dictionary": "dictionary pronunciations with the corpus's mean phone durations (no audio)",
}


@_command()
def synthesize(
    corpus: Path = typer.Option(..., help="A built corpus ('vss build')."),
    out: Path = typer.Option(..., help="Output folder (must not exist or be empty, unless "
                             "--overwrite; never inside the corpus)."),
    phones: Path = typer.Option(None, help="Target phones with timings: .TextGrid (tier "
                                "'phones') or HTK .lab."),
    audio: Path = typer.Option(None, help="A recording (WAV, any sample rate and channels). "
                               "With --transcript/--transcript-file its words are aligned to "
                               "it; alone, its phones are recognised; with --phones it is "
                               "only muxed into the preview."),
    transcript: str = typer.Option(None, help="What --audio says (aligned to it)."),
    transcript_file: Path = typer.Option(None, help="A UTF-8 file holding what --audio says."),
    text: str = typer.Option(None, help="What the face should say: spoken by eSpeak NG, "
                             "phone times from its own phoneme events (the preview has that "
                             "sound; with --no-tts the same timings without sound)."),
    no_tts: bool = typer.Option(False, "--no-tts", help="With --text: eSpeak NG's phone "
                                "timings without keeping its audio (a silent preview)."),
    dictionary: Path = typer.Option(None, help="Your pronunciations, used before CMUdict: "
                                    "'WORD PH1 PH2 ...' per line, ARPAbet."),
    phone_set: str = typer.Option("arpabet", help="Spelling of --phones: arpabet or ipa."),
    method: str = typer.Option("viterbi", help="Unit selection: viterbi (joins + phonetic "
                               "context), paper (the paper's transition-only Viterbi), greedy "
                               "(longest-match tiles) or random."),
    version: str = typer.Option(None, help="Corpus version (default: the current one)."),
    seed: int = typer.Option(0, help="Seed of the head motion (and of --method random)."),
    head_motion: float = typer.Option(3.0, help="Largest head rotation of --head-pose noise, "
                                      "degrees."),
    head_pose: str = typer.Option("noise", help="Head motion of the preview: noise (the "
                                  "paper's small random rotations), captured (a smooth head "
                                  "track of the capture) or none."),
    stabilise: bool = typer.Option(True, help="Play the frames with the captured head motion "
                                   "removed (--no-stabilise: as captured; joins then show the "
                                   "capture's head jumping)."),
    leave_out: str = typer.Option(None, help="A leave-one-out resynthesis: never use this "
                                  "session's units, and record the session as the captured "
                                  "reference (vss view shows it side by side)."),
    overwrite: bool = typer.Option(False, help="Replace an existing output folder."),
    frames: bool = typer.Option(True, help="Write frames/<n>.exr."),
    exr_compression: str = typer.Option("zip", help="Lossless EXR compression of the frames: "
                                        "zip (smallest), zips, piz, rle or none (fastest)."),
    preview: bool = typer.Option(True, help="Render preview.mp4 and contact_sheet.png."),
):
    """Synthesise a talking face from a built corpus, for a phone file, a recording or text.

    Three ways to say what the face says: --audio with --transcript (forced alignment;
    the preview has that audio), --audio alone (phones recognised, reported as such), or
    --text (eSpeak NG speaks it; the phones are timed by its own phoneme events;
    --no-tts keeps those timings and drops the sound).  --phones FILE gives the phones and timings directly.

    Writes frames/<n>.exr (depth Z + RGB of each played-back frame, head-stabilised),
    manifest.csv (which captured frame every output frame shows), preview.mp4 (3D render
    with a head motion of its own and the audio), contact_sheet.png and synthesis.json
    (what was chosen, how the labels were made, what the frames hold and which head
    motion the preview has)."""
    import tempfile

    from .corpus.versions import lease_version
    from .params import RenderParams
    from .synthesis.output import synthesize as run_synthesize
    from .synthesis.targets import prepare_target

    corpus = _abs(corpus)
    try:
        source = None
        if transcript_file is not None:
            if transcript is not None:
                raise ValueError("give --transcript or --transcript-file, not both")
            try:
                transcript = transcript_file.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as err:
                raise ValueError(f"{transcript_file}: cannot read the transcript ({err}); "
                                 "expected a UTF-8 text file") from None
            source = str(transcript_file)
        if no_tts and text is None:
            raise ValueError("--no-tts only applies to --text")
        # the lease: no cleanup removes the version meanwhile
        with lease_version(corpus, version) as version, \
                tempfile.TemporaryDirectory(prefix="vss-tts-") as tts_dir:
            t_target = time.perf_counter()
            version, target, info, prov = prepare_target(
                corpus, version=version, phones=phones, text=text, transcript=transcript,
                transcript_source=source, phone_set=phone_set, audio=audio, tts=True,
                keep_audio=not no_tts, dictionary=dictionary, tts_dir=tts_dir)
            prov["seconds"] = round(time.perf_counter() - t_target, 4)  # labels, imports in
            typer.echo(f"target: {len(target)} phones, {target.last_end:.2f} s "
                       f"({target.source}); corpus version {version}")
            said = _LABELS_SAID[prov["labels"]].format(**prov)
            if prov["labels"] == "recognised":
                typer.secho(f"note: {said}", fg=typer.colors.YELLOW, err=True)
                if prov.get("recognition") == "words":
                    typer.echo("recognised words (correct them and give them as "
                               f"--transcript): {' '.join(prov['recognised_words'])}")
                else:
                    typer.secho("note: no words recognised"
                                + (f" ({prov['recognition_note']})"
                                   if prov.get("recognition_note") else "")
                                + "; phones from the phone loop", fg=typer.colors.YELLOW,
                                err=True)
            typer.echo(f"labels: {said}")
            res = run_synthesize(corpus, target, out, audio=info["path"] if info else None,
                                 method=method, version=version,
                                 render=RenderParams(head_motion_deg=head_motion), seed=seed,
                                 stabilise=stabilise, head_pose=head_pose,
                                 overwrite=overwrite, frames=frames, preview=preview,
                                 progress=_progress(), target_info=prov,
                                 exclude_sessions=(leave_out,) if leave_out else (),
                                 reference=leave_out, exr_compression=exr_compression)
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


labels_app = typer.Typer(help="A session's stored phone labels.", no_args_is_help=True)
app.add_typer(labels_app, name="labels")


@labels_app.command("export", help=_paragraphs("""Write a session's stored labels as a Praat
    TextGrid (tier 'phones'), e.g. to correct aligned labels by hand.

    Labels made by forced alignment at ingest are flagged as such in 'vss info'; drop
    the corrected file into the session folder as phones.TextGrid."""))
def labels_export(
    corpus: Path = typer.Option(..., help="Corpus store."),
    session: str = typer.Option(..., help="Session name (its capture folder's name)."),
    out: Path = typer.Option(None, help="TextGrid to write (default: ./<session>.TextGrid)."),
    overwrite: bool = typer.Option(False, help="Replace an existing file."),
):
    from .corpus.labels import export_labels

    out = out or Path(f"{session}.TextGrid")
    try:
        rec = export_labels(corpus, session, out, overwrite=overwrite)
    except VSSError as err:
        _fail(err)
    how = rec.get("labels_source", "file")
    extra = f" by {rec['aligner']}" if rec.get("aligner") else ""
    typer.echo(f"wrote {rec['n_intervals']} intervals of session {session!r} ({how}{extra}) "
               f"to {out}")


@_command()
def evaluate(
    corpus: Path = typer.Option(..., help="A built corpus."),
    k: int = typer.Option(40, help="Test sentences to resynthesise (at most; evenly "
                          "spread over the test split)."),
    out: Path = typer.Option(None, help="Folder for evaluation.md/.json/.png "
                             "(default: <corpus>.report)."),
    version: str = typer.Option(None, help="Corpus version (default: the current one)."),
    min_pause: float = typer.Option(0.25, help="Shortest silence (s) between sentences."),
    seed: int = typer.Option(0, help="Seed of the random baseline."),
    random_seeds: int = typer.Option(3, help="Repetitions of the random baseline, averaged."),
    methods: str = typer.Option("viterbi,context,trajectory,trajectory-only,paper,greedy,"
                                "random", help="Comma-separated "
                                "selection methods to compare."),
    test_every: int = typer.Option(None, help="Every Nth session (or sentence) is test "
                                   "(default: the split the build tuned on, else 3)."),
):
    """Held-out resynthesis of the test split: the default selection vs the context and
    trajectory costs, the paper's Viterbi, greedy tiles and random units, scored as a
    viewer sees them.  Every figure is test-only.

    The corpus is split by session into tuning and test parts (the split the build chose
    selection's weights on).  Each test sentence is synthesised from the tuning part alone
    with its own phone timings and compared frame by frame with the capture: the per-
    utterance ratio to random with a bootstrap 95 % interval and the paired difference to
    greedy; the true mouth state on
    the synthetic rig (its ground_truth.csv) as a ratio to random selection, the mouth
    region's texture and depth error in head-stabilised frames, the head jump at joins
    (mm and preview pixels, beside the capture's own frame-to-frame head motion), joins
    per second and their cost."""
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
                               seed=seed, random_seeds=random_seeds, test_every=test_every,
                               methods=tuple(m.strip() for m in methods.split(",") if m.strip()),
                               progress=_progress())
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
    import tempfile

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
        with tempfile.TemporaryDirectory(prefix="vss-tts-") as tts_dir:
            version, target, info, prov = prepare_target(corpus, version=rep.version,
                                                         text=text, tts_dir=tts_dir)
            res = run_synthesize(corpus, target, synth_out, version=version, overwrite=True,
                                 audio=info["path"], progress=show, target_info=prov)
        typer.echo(f"      {res.n_frames} frames ({res.duration:.2f} s) in "
                   f"{res.seconds['total']:.1f} s")
        typer.echo("[6/6] held-out evaluation (test split only): default vs context, "
                   "trajectory, paper, greedy and random")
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


@_command()
def view(
    out: Path = typer.Argument(None, help="Synthesis folder to show (written by "
                               "'vss synthesize')."),
    corpus: Path = typer.Option(None, help="Browse this corpus instead: sessions, sentences "
                                "and units, with their own audio."),
    version: str = typer.Option(None, help="Corpus version for --corpus (default: the "
                                "current one)."),
    port: int = typer.Option(0, help="Port on 127.0.0.1 (0: a free one)."),
    dictionary: Path = typer.Option(None, help="With --corpus: your pronunciations for "
                                    "'Say:', used before CMUdict ('WORD PH1 PH2 ...' per "
                                    "line, ARPAbet)."),
    open_browser: bool = typer.Option(None, "--open/--no-open", help="Open a browser on the "
                                      "page (default: only where there is a display)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log every request."),
    cache_mb: float = typer.Option(256, help="Memory for encoded frames, MiB (1.3 MiB a "
                                   "frame of the rig; a side-by-side reference needs as many "
                                   "again): a clip that fits replays without decoding a "
                                   "frame."),
    buffer_mb: float = typer.Option(512, help="Memory for the frames the page loads ahead "
                                    "of its playhead, MiB (half of it while a reference "
                                    "is shown side by side): a play that fits starts once its frames "
                                    "are loaded and fetches nothing while it plays; a "
                                    "longer one streams."),
):
    """Serve a web viewer of a synthesis folder (or --corpus DIR) on 127.0.0.1 and print its URL.

    The page draws the textured 3D surface with WebGL (three.js, served by vss): free
    orbit, presets, play / loop / step / speed with the audio driving the frame shown, a
    timeline of target phones, unit boundaries and joins, head motion and display
    toggles.  Frames stream on demand: the page loads those ahead of the playhead
    (--buffer-mb), and a play that fits starts once they are loaded.  With --corpus the
    page also speaks: text typed after 'Say:' is spoken by eSpeak NG (or given
    dictionary durations), planned by the version shown -- loaded once, at start -- and
    played as soon as its frames are loaded.  Runs until Ctrl-C."""
    import os

    from .viewer import default_registry, make_app, serve

    if (out is None) == (corpus is None):
        _fail(ValueError("give a synthesis folder OUT, or --corpus DIR (not both)"), 2)
    if version is not None and corpus is None:
        _fail(ValueError("--version needs --corpus"), 2)
    if dictionary is not None and corpus is None:
        _fail(ValueError("--dictionary needs --corpus (it is for 'Say:')"), 2)
    if not (math.isfinite(cache_mb) and cache_mb > 0):
        _fail(ValueError(f"--cache-mb is {cache_mb}; expected a finite size in MiB > 0"), 2)
    if not (math.isfinite(buffer_mb) and buffer_mb > 0):
        _fail(ValueError(f"--buffer-mb is {buffer_mb}; expected a finite size in MiB > 0"), 2)
    try:
        if dictionary is not None:
            from .speech.text import Lexicon

            Lexicon.from_file(dictionary)  # a bad file fails now, not on the first 'Say:'
        app_ = make_app(out, corpus=corpus, version=version, dictionary=dictionary,
                        cache_mb=cache_mb, buffer_mb=buffer_mb)
    except VSSError as err:
        _fail(err)
    if open_browser is None:
        open_browser = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
                            or sys.platform in ("darwin", "win32"))

    def ready(url: str):
        typer.echo(f"vss viewer of {app_.target} ({app_.kind}) at {url}  (Ctrl-C stops it)")
        if open_browser:
            import webbrowser

            webbrowser.open(url)

    try:
        serve(app_, port=port, registry=default_registry(), ready=ready, verbose=verbose)
    except VSSError as err:
        _fail(err)


def main():  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover - python -m vss_core.cli
    app()
