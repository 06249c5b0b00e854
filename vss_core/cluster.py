"""Where dask runs: the local machine, or an existing dask.distributed cluster.

Every parallel step of vss goes through :func:`vss_core.compute.run_tasks`, which
uses the active ``distributed.Client`` when there is one.  :func:`connect` makes one
active for a block of work, from a scheduler address (``tcp://host:8786``) -- a
cluster started by ``dask scheduler`` / ``dask worker``, dask-jobqueue,
dask-kubernetes or anything else that gives an address -- or does nothing when the
address is empty, so the same code runs locally.  The workers must be able to import
``vss_core`` and to read (and, for ingest and build, write) the corpus path: a
shared file system.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from .errors import ClusterError

__all__ = ["ClusterError", "connect", "describe"]


@contextlib.contextmanager
def connect(address: str | None, *, timeout: float = 20.0,
            min_workers: int = 1) -> Iterator[object]:
    """Run the enclosed vss work on the cluster at ``address`` (or locally if None).

    Parameters
    ----------
    address : str or None
        Scheduler address, e.g. ``"tcp://10.0.0.5:8786"``; None or ``""``: local.
    timeout : float
        Seconds to wait for the scheduler and for ``min_workers`` workers.
    min_workers : int

    Yields
    ------
    distributed.Client or None

    Raises
    ------
    ClusterError
        The scheduler is unreachable, or has no workers within ``timeout``.
    """
    if not address:
        yield None
        return
    from distributed import Client

    try:
        client = Client(address, timeout=timeout, set_as_default=True)
    except (OSError, TimeoutError) as err:
        raise ClusterError(f"cannot reach the dask scheduler at {address!r} within "
                           f"{timeout:g} s ({type(err).__name__}: {err}); expected a running "
                           "'dask scheduler' (tcp://HOST:PORT)") from None
    try:
        try:
            client.wait_for_workers(min_workers, timeout=timeout)
        except (TimeoutError, OSError) as err:
            raise ClusterError(f"the dask scheduler at {address!r} has "
                               f"{len(client.scheduler_info()['workers'])} worker(s) after "
                               f"{timeout:g} s; expected at least {min_workers} "
                               f"({type(err).__name__})") from None
        yield client
    finally:
        client.close()


def describe(client) -> str:
    """One line about where work runs."""
    if client is None:
        from .compute import local_workers
        return f"local machine ({local_workers()} threads)"
    workers = client.scheduler_info()["workers"]
    threads = sum(w.get("nthreads", 0) for w in workers.values())
    return f"dask cluster {client.scheduler.address} ({len(workers)} workers, {threads} threads)"
