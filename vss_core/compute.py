"""Running dask work with progress, locally or on a dask.distributed cluster.

All parallel work of vss goes through :func:`run_tasks`: a list of
``dask.delayed`` objects whose results are small (statistics, not arrays).  When a
``distributed.Client`` is active (``distributed.default_client()`` succeeds), the
tasks run on its cluster; otherwise on the local threaded scheduler.

**Same input, same bits.**  A task computes with one BLAS thread
(:func:`one_blas_thread`): OpenBLAS splits a product among its threads by rows, and
the rows at the seams come out different in the last bits with 1 and with 2 threads
(a span's ``(64, 1024) @ (1024, 20)`` float32 product: 22 of its 64 rows).  Results that are summed are summed in
task order, never in the order tasks finish: locally ``combine`` sees them in order; on
a cluster ``combine`` is called in task order too, and a ``tree`` sum is a chain in task
order on the workers (``((r0 + r1) + r2) + ...``), the same sum as the local one.  So a
build's arrays are equal byte for byte run to run, with any number of workers, under
any load, locally or on a cluster (``tests/test_determinism.py``).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator, Sequence

import dask

from .progress import Progress

__all__ = ["run_tasks", "local_workers", "one_blas_thread", "peak_rss_mib"]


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


_blas_lock = threading.Lock()
_blas_holders = 0
_blas_saved: dict = {}  # library path -> (threadpoolctl controller, its count before)


def _set_blas_threads(lib, n: int) -> None:
    # threadpoolctl >= 3.6 lets only one "controlling" thread set OpenBLAS's count (the
    # others' calls do nothing); this lock-guarded, counted setter is the only one here
    getattr(lib, "_real_set_num_threads", lib.set_num_threads)(n)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """While any thread of the process is inside, its BLAS libraries use one thread.

    The count is process-wide (OpenBLAS with pthreads): the first holder sets it to 1,
    the last one to leave restores what the first found; holders may nest and overlap
    from any threads.  Every task of :func:`run_tasks` holds it (dask supplies the
    parallelism; more BLAS threads would oversubscribe the cores), and so does a build
    as a whole, so that its bits do not depend on the cores of the machine either.

    ``threadpoolctl.threadpool_limits`` cannot do this per task: only one thread's call
    takes effect, and the first task to leave restores the count under the others
    still computing -- the cause of builds that differed in the last bits, 1 in 8
    (issue 27).  A BLAS whose count is per thread (OpenMP) is set to 1 in each holder's
    thread (and given back in the last one's only).
    """
    global _blas_holders
    from threadpoolctl import ThreadpoolController

    with _blas_lock:
        # scanned each time: a library loaded since (scipy's OpenBLAS) is covered too
        for lib in ThreadpoolController().select(user_api="blas").lib_controllers:
            n = lib.get_num_threads()
            _blas_saved.setdefault(lib.filepath, (lib, n))
            if n is not None and n != 1:
                _set_blas_threads(lib, 1)
        _blas_holders += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_holders -= 1
            if _blas_holders == 0:
                for lib, n in _blas_saved.values():
                    if n is not None:
                        _set_blas_threads(lib, n)
                _blas_saved.clear()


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
        with one_blas_thread():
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
        with one_blas_thread():  # dask supplies the parallelism; and see the module notes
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
        ``combine(i, result)`` is called for each result in task order (``i`` = 0, 1,
        ...), whatever order the tasks finish in, and the result is then dropped (use
        it to reduce large partial sums without holding all of them; a float sum in
        task order is the same bits every run).  Locally the tasks then run in waves
        of twice the worker count, so at most that many results exist at once; on a
        cluster a result that finishes early waits on its worker for the ones before.
    tree : callable, optional
        With ``combine``: ``tree(a, b)`` sums two results.  On a cluster the results
        are then summed on the workers, in task order (``tree(tree(r0, r1), r2)``...),
        and only the total comes back, passed once as ``combine(0, total)``; locally
        ``combine`` sees every result as without it.  For a ``combine`` that adds
        into zeros (``acc += r``) both give the same bits.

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
                # a chain of sums on the workers in task order, never in the order the
                # tasks finish (a float sum's bits depend on its order); only the
                # total comes back
                acc, nxt, finished = None, 0, set()
                for fut in as_completed(futures):
                    i = index[fut.key]
                    finished.add(i)
                    while nxt in finished:
                        leaf = futures[nxt]
                        if acc is None:
                            acc = leaf
                        else:
                            s = client.submit(_tree_step, tree, acc, leaf,
                                              key=f"{name}-sum-{nxt}", pure=False)
                            live.append(s)
                            acc.release()
                            leaf.release()
                            acc = s
                        nxt += 1
                    done += weights[i]
                    if progress:
                        progress(Progress(stage, done, total, time.perf_counter() - t0))
                if acc is not None:
                    r = acc.result()
                    acc.release()
                    if isinstance(r, _Failed):
                        failed = r
                    else:
                        combine(0, r)
            else:
                # results are taken in task order (combine's sums are then the same
                # every run); one that finishes early waits on its worker
                nxt, finished = 0, set()
                for fut in as_completed(futures):
                    i = index[fut.key]
                    finished.add(i)
                    while nxt in finished:
                        f = futures[nxt]
                        r = f.result()
                        if isinstance(r, _Failed):
                            failed = failed or r
                        elif combine is not None:
                            if failed is None:
                                combine(nxt, r)
                        else:
                            results[nxt] = r
                        f.release()
                        nxt += 1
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
        # held here too, so that the count stays 1 between one task and the next
        with one_blas_thread(), _Report():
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
