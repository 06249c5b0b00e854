"""Progress of long stages: what a stage reports, and the one way vss shows it.

Long work (ingest, the PCA passes, transitions, the graph, synthesis) reports a
:class:`Progress` after every finished task.  :class:`ProgressReporter` shows those
reports: on a terminal as a live progress bar per stage (``rich``), otherwise
(logs, CI, a Prefect run) as one line when a stage starts, when it ends and every
``interval`` seconds in between -- to a stream, or to a logger such as Prefect's run
logger.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

__all__ = ["Progress", "ProgressReporter"]


@dataclass
class Progress:
    """Progress of a long stage, handed to a callback after every finished task.

    Attributes
    ----------
    stage : str
    done, total : int
        Units (frames) finished and planned.
    elapsed : float
        Seconds since the stage started.
    """

    stage: str
    done: int
    total: int
    elapsed: float

    @property
    def rate(self) -> float:
        """Units per second so far."""
        return self.done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def fraction(self) -> float:
        return self.done / self.total if self.total else 1.0

    def __str__(self) -> str:
        return (f"{self.stage}: {self.done}/{self.total} ({100 * self.fraction:5.1f} %) "
                f"{self.rate:8.1f}/s, {self.elapsed:6.1f} s")


class ProgressReporter:
    """Show :class:`Progress` reports (a callable taking one).

    Parameters
    ----------
    logger : logging.Logger-like, optional
        Log lines with ``logger.info`` (e.g. Prefect's run logger) instead of writing
        to ``stream``.
    stream : file-like, optional
        Where to write (default ``sys.stderr``); on a terminal a live bar per stage.
    interval : float
        Seconds between lines of one stage (line mode).

    Use as a context manager (or call :meth:`close`) so that a live bar interrupted
    mid-stage leaves the terminal clean.
    """

    def __init__(self, *, logger=None, stream=None, interval: float = 5.0):
        self.logger = logger
        self.stream = stream or sys.stderr
        self.interval = interval
        self.live = logger is None and getattr(self.stream, "isatty", lambda: False)()
        self._last = 0.0
        self._stage = None
        self._bar = None  # (rich Progress, task id) of the stage in progress

    def __call__(self, p: Progress) -> None:
        if self.live:
            self._show_bar(p)
            return
        now = time.monotonic()
        if p.stage != self._stage or p.done >= p.total or now - self._last >= self.interval:
            if self.logger is not None:
                self.logger.info("%s", p)
            else:
                self.stream.write(f"{p}\n")
                self.stream.flush()
            self._last = now
        self._stage = p.stage

    def _show_bar(self, p: Progress) -> None:
        if self._stage != p.stage:
            self.close()
            self._stage = p.stage
        if self._bar is None:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as Bar

            bar = Bar(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[rate]:>9.1f}/s"), TimeElapsedColumn(),
                      TimeRemainingColumn(), console=Console(file=self.stream),
                      transient=False)
            bar.start()
            self._bar = (bar, bar.add_task(p.stage, total=p.total, rate=0.0))
        bar, task = self._bar
        bar.update(task, completed=p.done, total=p.total, rate=p.rate)
        if p.done >= p.total:
            self.close()

    def close(self) -> None:
        """End the live bar of the stage in progress, if any."""
        if self._bar is not None:
            self._bar[0].stop()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
