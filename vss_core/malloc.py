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
    chunks through, held 370-480 MiB for 1,865 frames, more than for fewer frames.
    With one arena the same ingest holds about 230 MiB and runs as fast
    (``bench/bench_ingest.py --parts rss``); a 2,000-frame build peaked at 1.8 GiB
    instead of 2.2 GiB in the same time, a cold synthesis at 450 MiB instead of 500.
    Call it before starting threads: arenas already made stay.  It changes the whole
    process, so the CLI calls it for its ingest, build and synthesize commands, and
    ``deploy/env.sh`` sets ``MALLOC_ARENA_MAX=1`` for the flow runs; library functions
    never do.

    Returns
    -------
    bool
        Whether it took effect (False where the C library has no ``mallopt``: not glibc).
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False
    m_arena_max = -8  # M_ARENA_MAX in glibc's malloc.h
    return bool(mallopt(ctypes.c_int(m_arena_max), ctypes.c_int(1)))
