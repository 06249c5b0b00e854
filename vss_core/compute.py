"""Running dask work with progress, locally or on a dask.distributed cluster.

All parallel work of vss goes through :func:`run_tasks`: a list of
``dask.delayed`` objects whose results are small (statistics, not arrays).  When a
``distributed.Client`` is active (``distributed.default_client()`` succeeds), the
tasks run on its cluster; otherwise on the local threaded scheduler.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

import dask
from threadpoolctl import threadpool_limits

from .progress import Progress

__all__ = ["run_tasks", "local_workers", "peak_rss_mib"]


def peak_rss_mib() -> float:
    """This process's peak resident memory in MiB (``VmHWM``; unlike ``ru_maxrss`` it
    is not inherited from a parent across fork + exec)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:  # pragma: no cover - not Linux
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def local_workers() -> int:
    """Worker threads for the local scheduler: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _client():
    try:
        from distributed import default_client
        return default_client()
    except (ImportError, ValueError):
        return None


class _Failed:
    """A task's exception, carried back as a result so that no task is abandoned."""

    def __init__(self, exc: BaseException):
        self.exc = exc


def _tree_step(tree, a, b):
    """One step of a reduction on the workers; a failure wins."""
    if isinstance(a, _Failed):
        return a
    if isinstance(b, _Failed):
        return b
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return tree(a, b)
    except Exception as exc:
        return _Failed(exc)


class _Shared:
    """One argument shared by many tasks, sent to every worker once (``scatter``) and
    unwrapped by the task: the cluster path's way of not shipping a PCA basis with
    every task."""

    def __init__(self, value):
        self.value = value


class _Packed:
    """A local task's arguments in one object that dask does not look into.

    ``dask.delayed`` walks every list, tuple, dict and dataclass it is called with, for
    dask collections inside; a capture session's 3,730 frame paths, walked for each of
    its 117 ingest tasks, cost 2.3 s of graph building that competed with the tasks."""

    __slots__ = ("args",)

    def __init__(self, args: tuple):
        self.args = args


SHARE_BYTES = 1 << 20
"""An argument object this large (``dask.sizeof``) that several tasks share is
scattered to the workers once instead of travelling with every task."""


def _share(client, args: Sequence[tuple]) -> list[tuple]:
    """``args`` with every large object that more than one task shares replaced by the
    future of one broadcast copy of it."""
    from dask.sizeof import sizeof

    seen: dict[int, list] = {}
    for a in args:
        for v in a:
            if not isinstance(v, (int, float, str, bool, type(None))):
                seen.setdefault(id(v), [v, 0])[1] += 1
    futures = {}
    for key, (v, count) in seen.items():
        if count > 1 and sizeof(v) >= SHARE_BYTES:
            futures[key] = client.scatter(_Shared(v), broadcast=True, hash=False)
    return [tuple(futures.get(id(v), v) for v in a) for a in args]


def _guarded(func, stop, *args):
    if stop is not None and stop.is_set():
        return None
    if len(args) == 1 and isinstance(args[0], _Packed):
        args = args[0].args
    args = tuple(v.value if isinstance(v, _Shared) else v for v in args)
    try:
        with threadpool_limits(limits=1, user_api="blas"):  # dask supplies the parallelism
            return func(*args)
    except Exception as exc:  # returned, raised by run_tasks once all tasks are done
        if stop is not None:
            stop.set()
        return _Failed(exc)


def run_tasks(func: Callable, args: Sequence[tuple], weights: Sequence[int], *, stage: str,
              progress: Callable[[Progress], None] | None = None,
              num_workers: int | None = None,
              combine: Callable[[int, object], None] | None = None,
              tree: Callable[[object, object], object] | None = None) -> list:
    """Run ``func(*a)`` for every ``a`` in ``args`` in parallel with dask, reporting progress.

    No task is still running when this returns or raises: after a failure the
    remaining tasks are skipped (local scheduler) or allowed to finish (distributed),
    and then the first failure is raised.  Callers can therefore undo a failed
    stage's writes safely.

    Parameters
    ----------
    func : callable
        Returns something small (statistics, not arrays).
    args : sequence of tuple
        Arguments of each task.
    weights : sequence of int
        Units (e.g. frames) each task accounts for in the progress report.
    stage : str
        Name shown in progress reports (and in dask task keys).
    progress : callable, optional
        Called with a :class:`Progress` after each finished task.
    num_workers : int, optional
        Threads of the local scheduler (default: the usable CPUs).
    combine : callable, optional
        ``combine(i, result)`` is called for each result as it arrives and the
        result is then dropped (use it to reduce large partial sums without
        holding all of them).  Locally the tasks then run in waves of twice the
        worker count, so at most that many results exist at once.
    tree : callable, optional
        With ``combine``: ``tree(a, b)`` sums two results (associatively).  On a
        cluster the results are then summed pairwise on the workers as they arrive (a
        tree reduction) and only the total comes back, passed once as
        ``combine(0, total)``; locally ``combine`` sees every result as without it.

    Large arguments that several tasks share (the same object, at least
    :data:`SHARE_BYTES`) are sent to a cluster's workers once, not with every task.

    Returns
    -------
    list
        The tasks' results, in order (``None`` for each when ``combine`` is given).
    """
    import threading
    import uuid
    from concurrent.futures import ThreadPoolExecutor

    if num_workers is not None and (isinstance(num_workers, bool) or num_workers < 1):
        raise ValueError(f"num_workers is {num_workers!r}; expected a number of threads >= 1")
    total = int(sum(weights))
    t0 = time.perf_counter()
    client = _client()
    # unique keys: a repeated stage name must never reuse another call's results
    name = f"{stage.replace(' ', '-')}-{uuid.uuid4().hex[:8]}"
    if client is not None:
        from distributed import as_completed, wait
        if tree is not None and combine is None:
            raise ValueError("run_tasks: tree needs combine (it receives the total)")
        shipped = _share(client, args)
        futures = [client.submit(_guarded, func, None, *a, key=f"{name}-{i}", pure=False)
                   for i, a in enumerate(shipped)]
        index = {f.key: i for i, f in enumerate(futures)}
        done = 0
        results = [None] * len(futures)
        failed = None
        live = list(futures)  # what to cancel and wait for on an interrupt
        try:
            if tree is not None:
                # leaves and partial sums both arrive here; two finished ones become a
                # sum on the workers, so only the total ever comes back
                ac, ready, steps = as_completed(futures), [], 0
                for fut in ac:
                    if fut.key in index:
                        done += weights[index[fut.key]]
                        if progress:
                            progress(Progress(stage, done, total, time.perf_counter() - t0))
                    ready.append(fut)
                    if len(ready) == 2:
                        a, b = ready
                        ready = []
                        steps += 1
                        s = client.submit(_tree_step, tree, a, b, key=f"{name}-sum-{steps}",
                                          pure=False)
                        live.append(s)
                        ac.add(s)
                        a.release()
                        b.release()
                if ready:
                    r = ready[0].result()
                    ready[0].release()
                    if isinstance(r, _Failed):
                        failed = r
                    else:
                        combine(0, r)
            else:
                for fut in as_completed(futures):
                    i = index[fut.key]
                    r = fut.result()
                    if isinstance(r, _Failed):
                        failed = failed or r
                    elif combine is not None:
                        if failed is None:
                            combine(i, r)
                    else:
                        results[i] = r
                    fut.release()
                    done += weights[i]
                    if progress and failed is None:
                        progress(Progress(stage, done, total, time.perf_counter() - t0))
        except BaseException:
            # stop what has not started and wait for what runs, so that nothing of this
            # stage writes after the caller starts undoing it
            client.cancel(live)
            try:
                wait(live)
            except Exception:  # cancelled futures report themselves so; the cause is ours
                pass
            raise
        if failed is not None:
            raise failed.exc
        return results
    if combine is not None:
        wave = 2 * (num_workers or local_workers())
        done = 0
        for w0 in range(0, len(args), wave):
            part = run_tasks(func, args[w0:w0 + wave], weights[w0:w0 + wave], stage=stage,
                             num_workers=num_workers)
            for j, r in enumerate(part):
                combine(w0 + j, r)
                done += weights[w0 + j]
            del part
            if progress:
                progress(Progress(stage, done, total, time.perf_counter() - t0))
        return [None] * len(args)

    from dask.callbacks import Callback

    stop = threading.Event()
    task = dask.delayed(_guarded, pure=False)
    tasks = [task(func, stop, _Packed(tuple(a)), dask_key_name=f"{name}-{i}")
             for i, a in enumerate(args)]
    keys = {t.key: w for t, w in zip(tasks, weights)}
    state = {"done": 0}

    class _Report(Callback):
        def _posttask(self, key, result, dsk, st, worker_id):
            w = keys.get(key)
            # a failed task, and those skipped or finished after a failure, are not
            # progress: the stage never shows 100 % before it raises
            if w is not None and not stop.is_set() and not isinstance(result, _Failed):
                state["done"] += w
                if progress:
                    progress(Progress(stage, state["done"], total, time.perf_counter() - t0))

    workers = num_workers or local_workers()
    pool = ThreadPoolExecutor(workers)
    try:
        with _Report():
            results = list(dask.compute(*tasks, scheduler="threads", pool=pool,
                                        num_workers=workers))
    except BaseException:
        # an interrupt or a failing progress callback: tasks not yet started return at
        # once, running ones finish; none writes after we return
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    for r in results:
        if isinstance(r, _Failed):
            raise r.exc
    return results
