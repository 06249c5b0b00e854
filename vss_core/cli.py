"""The ``vss`` command line.

Sub-commands build the configuration from their options and call :mod:`vss_core`;
no logic lives here beyond argument handling, progress display and exit codes.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import typer

from .compute import Progress
from .errors import IngestError, VSSError

__all__ = ["app", "main"]

app = typer.Typer(
    help="vss: visual speech synthesis from captured 3D video (Edge & Hilton).\n\n"
    "Typical use: 'vss synth-captures' (or your own captures) -> 'vss ingest' -> "
    "'vss build' -> 'vss info'.  'vss demo' runs the whole job on the built-in synthetic "
    "captures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


class ProgressPrinter:
    """Prints :class:`Progress` to stderr: one self-overwriting line on a terminal,
    a line every ``interval`` seconds otherwise (logs, CI)."""

    def __init__(self, interval: float = 5.0, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.interval = interval
        self._last = 0.0
        self._stage = None

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        finished = p.done >= p.total
        if self.tty:
            end = "\n" if finished else ""
            self.stream.write(f"\r{p}" + end)
            self.stream.flush()
        elif finished or p.stage != self._stage or now - self._last >= self.interval:
            self.stream.write(f"{p}\n")
            self.stream.flush()
            self._last = now
        self._stage = p.stage


def _setup_logging(verbose: bool):
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _fail(err: Exception, code: int = 1):
    typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


@app.command("synth-captures")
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
    from .rig_capture import write_capture_set, write_direct_corpus
    from .rig_speech import RigParams

    params = RigParams(depth_shape=(50, 50), texture_shape=(128, 128)) if small else RigParams()
    show = ProgressPrinter()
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


@app.command()
def ingest(
    captures: Path = typer.Argument(..., help="Folder of capture sessions (or one session)."),
    corpus: Path = typer.Option(..., help="Corpus store to create or append to."),
    frames_per_chunk: int = typer.Option(None, help="Frames per zarr chunk (new corpus only)."),
    workers: int = typer.Option(None, help="Parallel decode threads (default: all CPUs)."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log each session's "
                                 "progress and rejections as they happen."),
):
    """Append every capture session the corpus does not hold yet (idempotent).

    Each session lands whole or not at all; bad sessions are reported with the file and
    what was expected, and the command exits 1 if any was rejected."""
    from .ingest import ingest as run_ingest
    from .params import IngestParams

    _setup_logging(verbose)
    params = IngestParams(**({"frames_per_chunk": frames_per_chunk} if frames_per_chunk else {}))
    try:
        report = run_ingest(captures, corpus, params, progress=ProgressPrinter(),
                            num_workers=workers, raise_on_failure=False)
    except VSSError as err:
        _fail(err)
    for name in report.changed:
        typer.secho(f"warning: session {name!r} changed since it was ingested; left as ingested",
                    fg=typer.colors.YELLOW, err=True)
    where = f"corpus: {corpus}" if (corpus / "zarr.json").exists() else "no corpus written"
    typer.echo(f"ingested {len(report.added)} session(s), {report.frames_added} frames "
               f"({report.fps:.1f} frames/s); {len(report.skipped)} already in the corpus; "
               f"{where}")
    if report.failed:
        _fail(IngestError(report.failed))


@app.command()
def build(
    corpus: Path = typer.Option(..., help="Corpus store made by 'vss ingest'."),
    components: int = typer.Option(10, help="Components of the similarity basis."),
    depth_weight: float = typer.Option(1.0, help="Share of the metric given to geometry."),
    texture_weight: float = typer.Option(1.0, help="Share of the metric given to texture."),
    power_iterations: int = typer.Option(0, help="Extra covariance passes of the randomized "
                                         "PCA (one read of the frames each)."),
    force: bool = typer.Option(False, help="Recompute stages even if unchanged."),
    workers: int = typer.Option(None, help="Parallel threads (default: all CPUs)."),
):
    """Build the similarity metric and the unit graph (unchanged stages are skipped).

    Haar wavelets, 3x3x3 median on the finest level, hierarchical streaming PCA, the
    blockwise transition matrix, and the unit graph.

    Unchanged stages are skipped; pictures and a report go to <corpus>.report/.
    """
    from .build import BuildParams
    from .build import build as run_build
    from .params import PCAParams

    params = BuildParams(pca=PCAParams(n_components=components, depth_weight=depth_weight,
                                       texture_weight=texture_weight,
                                       power_iterations=power_iterations))
    try:
        rep = run_build(corpus, params, force=force, progress=ProgressPrinter(),
                        num_workers=workers)
    except VSSError as err:
        _fail(err)
    for stage, what in rep.stages.items():
        typer.echo(f"{stage:12s} {what:9s} {rep.seconds[stage]:7.1f} s")
    typer.echo(f"basis: {rep.figures['n_components']} components explain "
               f"{100 * rep.figures['explained']:.1f} % of the weighted variance")
    c = rep.figures["graph"]
    typer.echo(f"graph: {c['units']} units, {c['after_within_state']} edges after pruning "
               f"(of {c['ordered_pairs']} ordered pairs)")
    typer.echo("pictures: " + ", ".join(str(p) for p in rep.pictures))


@app.command()
def info(
    corpus: Path = typer.Option(..., help="Corpus store."),
    preview: Path = typer.Option(None, help="Also write a contact-sheet PNG of the corpus."),
):
    """Summarise a corpus: sessions, frames, duration, phones, size on disk."""
    from .corpus import open_corpus
    from .report import corpus_summary

    try:
        ds = open_corpus(corpus)
    except VSSError as err:
        _fail(err)
    typer.echo(corpus_summary(ds, corpus))
    built = [s for s in ("similarity", "transitions", "graph") if (corpus / s / "zarr.json").exists()]
    typer.echo(f"  built      {', '.join(built) if built else 'nothing yet (run vss build)'}")
    if preview is not None:
        from .preview import contact_sheet
        contact_sheet(ds, preview)
        typer.echo(f"contact sheet: {preview}")


@app.command()
def demo(
    workdir: Path = typer.Option(Path("work/demo"), help="Where captures and corpus go."),
    sessions: int = typer.Option(4, help="Synthetic capture sessions."),
    sentences: int = typer.Option(5, help="Sentences per session."),
    seed: int = typer.Option(0),
):
    """The main job on the built-in synthetic captures (re-running reuses what is there).

    Generates a capture set, ingests it, builds the similarity metric and the unit graph,
    and draws the pictures."""
    from .build import build as run_build
    from .corpus import open_corpus
    from .ingest import ingest as run_ingest
    from .preview import contact_sheet
    from .report import corpus_summary
    from .rig_capture import write_capture_set

    captures, corpus = workdir / "captures", workdir / "corpus.zarr"
    show = ProgressPrinter()
    t0 = time.perf_counter()
    try:
        if captures.exists() and any(captures.iterdir()):
            typer.echo(f"[1/4] captures exist in {captures}; reusing them")
        else:
            typer.echo(f"[1/4] rendering {sessions} synthetic capture sessions -> {captures}")
            write_capture_set(captures, n_sessions=sessions, sentences_per_session=sentences,
                              seed=seed, progress=show)
        typer.echo(f"[2/4] ingesting -> {corpus}")
        report = run_ingest(captures, corpus, progress=show)
        typer.echo(f"      {len(report.added)} new session(s), {report.frames_added} frames "
                   f"({report.fps:.1f} frames/s), {len(report.skipped)} already ingested")
        typer.echo("[3/4] building the similarity metric")
        rep = run_build(corpus, progress=show)
        for stage, what in rep.stages.items():
            typer.echo(f"      {stage:12s} {what:9s} {rep.seconds[stage]:7.1f} s")
        typer.echo(f"      basis: {rep.figures['n_components']} components explain "
                   f"{100 * rep.figures['explained']:.1f} % of the weighted variance")
        ds = open_corpus(corpus)
        sheet = workdir / "corpus_contact_sheet.png"
        typer.echo("[4/4] summary and contact sheet")
        contact_sheet(ds, sheet)
        typer.echo(corpus_summary(ds, corpus))
    except (VSSError, FileExistsError) as err:
        _fail(err)
    pics = "\n".join(f"  picture        {p}" for p in rep.pictures)
    typer.echo(f"\ndone in {time.perf_counter() - t0:.1f} s.  Outputs:\n"
               f"  captures       {captures}\n  corpus         {corpus}  "
               f"(xarray.open_zarr('{corpus}'))\n  contact sheet  {sheet}\n{pics}\n"
               f"  build report   {rep.pictures[0].parent / 'build_report.md'}")


def main():  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover - python -m vss_core.cli
    app()
