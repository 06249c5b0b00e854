"""The process's memory allocator: glibc's malloc arenas, shared by every thread.

Kept apart from :mod:`vss_core.compute` so that a command can set it up first thing
without importing dask.
"""

from __future__ import annotations

__all__ = ["one_malloc_arena"]


def one_malloc_arena() -> bool:
    """Have every thread this process starts from now on allocate from glibc's main
    malloc arena (``mallopt(M_ARENA_MAX, 1)``, what ``MALLOC_ARENA_MAX=1`` does).

    glibc gives each thread an arena of its own, and each arena keeps its high-water
    mark: an ingest's decode threads and zarr's codec threads, each passing 25 MB
    chunks through, peaked at 405-482 MiB for 1,865 frames, more than for fewer
    frames.  With one arena the same ingest peaked at 265-300 MiB, flat with the
    frames, in about the same time (12.30 against 12.17 s by the medians of three
    alternating runs; ``bench/bench_ingest.py --parts rss`` measures the memory); a
    2,000-frame build peaked at 1.8 GiB instead of 2.2 GiB in the same time, a cold
    synthesis at 447-459 MiB instead of 489-512.  Call it before starting threads:
    arenas already made stay.  It changes the whole process, so the CLI calls it for
    the commands that ingest, build or synthesize, and ``deploy/env.sh`` sets
    ``MALLOC_ARENA_MAX=1`` for the flow runs; library functions never do.

    Returns
    -------
    bool
        Whether it took effect (False where the C library has no ``mallopt``: not glibc).
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):  # pragma: no cover - not glibc
        return False  # (no mallopt: macOS; CDLL(None) itself is a TypeError on Windows)
    m_arena_max = -8  # M_ARENA_MAX in glibc's malloc.h
    return bool(mallopt(ctypes.c_int(m_arena_max), ctypes.c_int(1)))
