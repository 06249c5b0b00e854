"""Progress of long vss stages in the Prefect run log (fraction done, rate)."""

from __future__ import annotations

import time

from vss_core.compute import Progress

__all__ = ["LogProgress"]


class LogProgress:
    """A :class:`vss_core.compute.Progress` callback that logs to the Prefect run
    logger: the first and last update of each stage and one line every ``interval``
    seconds in between."""

    def __init__(self, logger, interval: float = 5.0):
        self.logger = logger
        self.interval = interval
        self._last = 0.0
        self._stage = None

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        if p.stage != self._stage or p.done >= p.total or now - self._last >= self.interval:
            self.logger.info("%s: %d/%d (%.1f %%), %.1f frames/s, %.1f s", p.stage, p.done,
                             p.total, 100 * p.fraction, p.rate, p.elapsed)
            self._last = now
            self._stage = p.stage
