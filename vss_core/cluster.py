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

__all__ = ["ClusterError", "check_workers_see", "connect", "describe"]


def _probe(path: str, token: str) -> dict:
    """On a worker: what it sees at ``path`` (a probe file the client wrote)."""
    import os
    import socket

    try:
        with open(path) as fh:
            seen = fh.read()
    except OSError as err:
        seen = f"<{type(err).__name__}: {err.strerror or err}>"
    return {"host": socket.gethostname(), "cwd": os.getcwd(), "seen": seen == token,
            "what": seen[:80]}


def check_workers_see(client, corpus) -> None:
    """Check that every worker sees ``corpus`` at the same path as this client.

    The client writes a probe file with a random token in the corpus folder (or, for a
    corpus not created yet, the folder that will hold it) and every worker must read
    the same token there, before any task runs.

    Raises
    ------
    ClusterError
        Naming each worker that does not see it, and its working directory.
    """
    import os
    import uuid
    from pathlib import Path

    corpus = Path(corpus)
    if not corpus.is_absolute():
        raise ClusterError(f"corpus path {corpus} is relative; on a cluster every path must "
                           "be absolute (workers run in other working directories)")
    where = corpus if corpus.is_dir() else corpus.parent
    token = uuid.uuid4().hex
    probe = where / f".vss-probe-{token[:12]}"
    try:
        probe.write_text(token)
    except OSError as err:
        raise ClusterError(f"{probe}: cannot write the probe file that checks the workers see "
                           f"the corpus ({err.strerror or err})") from None
    try:
        seen = client.run(_probe, str(probe), token)
    finally:
        try:
            os.unlink(probe)
        except OSError:
            pass
    blind = {w: r for w, r in seen.items() if not r["seen"]}
    if blind:
        lines = [f"  {w} on {r['host']} (working directory {r['cwd']}): read {r['what']!r}"
                 for w, r in blind.items()]
        raise ClusterError(f"{len(blind)} of {len(seen)} dask worker(s) do not see the corpus "
                           f"folder {where} that this machine sees:\n" + "\n".join(lines)
                           + "\nexpected the corpus on a file system shared by this machine "
                           "and every worker, at the same absolute path")


@contextlib.contextmanager
def connect(address: str | None, *, timeout: float = 20.0,
            min_workers: int = 1, corpus=None) -> Iterator[object]:
    """Run the enclosed vss work on the cluster at ``address`` (or locally if None).

    Parameters
    ----------
    address : str or None
        Scheduler address, e.g. ``"tcp://10.0.0.5:8786"``; None or ``""``: local.
    timeout : float
        Seconds to wait for the scheduler and for ``min_workers`` workers.
    min_workers : int
    corpus : path-like, optional
        The corpus the work reads and writes: every worker must see it at the same
        absolute path (:func:`check_workers_see`) before anything runs.

    Yields
    ------
    distributed.Client or None

    Raises
    ------
    ClusterError
        The scheduler is unreachable, has no workers within ``timeout``, or a worker
        does not see ``corpus``.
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
        if corpus is not None:
            check_workers_see(client, corpus)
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
