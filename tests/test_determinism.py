"""Builds are bit-reproducible (issue 27, item 6): every array of every stage of a version
is the same bytes run to run -- full and incremental, with 1 and 2 workers, whatever order
the tasks finish in, beside a CPU-bound process.

The cause of the builds that differed (1 in 8, in 12 projection rows): OpenBLAS splits
a product among its threads by rows, and the rows at the seams get other bits with 1
and with 2 threads.  Every task was meant to compute on one BLAS thread, but
``threadpoolctl.threadpool_limits`` in each task thread did not hold that: only one
thread's limit takes effect, and when that task ended it restored 2 threads under
another task still computing.  :func:`vss_core.compute.one_blas_thread` holds one thread
while any task runs.  The last two tests replay the interleaving that broke it, with the
guard of before (the bits change) and with the fix (they do not).
"""

from __future__ import annotations

import random
import shutil
import subprocess
import sys
import threading
import time
from contextlib import nullcontext

import numpy as np
import pytest
import zarr
from conftest import LowRankSource, write_sources

import vss_core.compute as compute
from vss_core.build import build
from vss_core.corpus.versions import current_version, version_path
from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams
from vss_core.similarity import pca

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=6),
                     transitions=TransitionParams(block=32))
# large enough that OpenBLAS splits the products of a span among threads (64 x 64
# texture: 1,024 coefficients per group; a span's product is ~1 M multiply-adds)
SIZE = {"depth_shape": (32, 32), "texture_shape": (64, 64)}


def stage_arrays(corpus, version=None) -> dict:
    """Every array of every stage of a version: path -> (dtype, shape, bytes)."""
    root = zarr.open_group(str(version_path(corpus, version or current_version(corpus))),
                           mode="r")
    out = {}

    def walk(group, prefix):
        for name, arr in group.arrays():
            a = np.ascontiguousarray(arr[...])
            out[prefix + name] = (str(a.dtype), a.shape, a.tobytes())
        for name, sub in group.groups():
            walk(sub, f"{prefix}{name}/")

    walk(root, "")
    return out


def assert_same_bytes(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    differ = [k for k in a if a[k] != b[k]]
    assert not differ, f"arrays that differ: {differ}"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """Two sessions (70 + 50 frames) of 32x32 depth and 64x64 texture."""
    path = tmp_path_factory.mktemp("det") / "corpus"
    write_sources(path, [LowRankSource("a", 70, 1, **SIZE), LowRankSource("b", 50, 2, **SIZE)])
    return path


@pytest.fixture(scope="module")
def reference(source, tmp_path_factory):
    """The arrays of a full build with one worker, and of an incremental build (session c
    appended) after it."""
    c = tmp_path_factory.mktemp("det-ref") / "corpus"
    shutil.copytree(source, c)
    assert build(c, PARAMS, num_workers=1).mode == "full"
    full = stage_arrays(c)
    write_sources(c, [LowRankSource("c", 40, 3, **SIZE)])
    assert build(c, PARAMS, num_workers=1).mode == "incremental"
    return full, stage_arrays(c)


def _blas_libs() -> list:
    from threadpoolctl import ThreadpoolController
    libs = ThreadpoolController().select(user_api="blas").lib_controllers
    if not libs:
        pytest.skip("no BLAS library that threadpoolctl knows")
    return libs


def _counts() -> set:
    """The thread counts of the BLAS libraries loaded (numpy's, scipy's, ...)."""
    return {lib.get_num_threads() for lib in _blas_libs()}


def _set_all(n: int) -> None:
    for lib in _blas_libs():
        compute._set_blas_threads(lib, n)


@pytest.fixture
def two_blas_threads():
    """The process's BLAS on 2 threads (as a fresh process on 2 cores starts), restored."""
    before = [(lib, lib.get_num_threads()) for lib in _blas_libs()]
    _set_all(2)
    if _counts() != {2}:
        for lib, n in before:
            compute._set_blas_threads(lib, n)
        pytest.skip("this BLAS cannot use 2 threads here")
    yield
    for lib, n in before:
        compute._set_blas_threads(lib, n)


def _shuffle(monkeypatch, seed: int) -> None:
    """Every task waits 0-20 ms (seeded) before it computes: tasks finish in another order."""
    rng, lock, guarded = random.Random(seed), threading.Lock(), compute._guarded

    def shuffled(func, stop, *args):
        with lock:
            delay = rng.random() * 0.02

        def late(*a):
            time.sleep(delay)
            return func(*a)

        return guarded(late, stop, *args)

    monkeypatch.setattr(compute, "_guarded", shuffled)


def _build_copy(source, where, num_workers, *, then=None):
    shutil.copytree(source, where)
    assert build(where, PARAMS, num_workers=num_workers).mode == "full"
    full = stage_arrays(where)
    if then is None:
        return full
    write_sources(where, [LowRankSource("c", 40, 3, **SIZE)])
    assert build(where, PARAMS, num_workers=then).mode == "incremental"
    return full, stage_arrays(where)


def test_builds_are_the_same_bytes_with_1_and_2_workers_in_any_order_under_load(
        source, reference, tmp_path, monkeypatch, two_blas_threads):
    ref_full, ref_incr = reference
    _shuffle(monkeypatch, 1)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])  # a busy core
    try:
        full, incr = _build_copy(source, tmp_path / "a", 2, then=2)
    finally:
        hog.kill()
        hog.wait()
    assert_same_bytes(full, ref_full)
    assert_same_bytes(incr, ref_incr)
    _shuffle(monkeypatch, 2)  # twice with 2 workers, tasks in yet another order
    assert_same_bytes(_build_copy(source, tmp_path / "b", 2), ref_full)
    assert _counts() == {2}  # the caller's count is given back


def test_blas_bits_depend_on_the_thread_count(two_blas_threads):
    """The cause: a span's product on 1 and on 2 OpenBLAS threads (rows at the seams)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal((64, 1024), dtype=np.float32)
    v = rng.standard_normal((1024, 20), dtype=np.float32)
    two = x @ v
    _set_all(1)
    one = x @ v
    rows = np.flatnonzero((one != two).any(axis=1))
    if not len(rows):
        pytest.skip("this BLAS gives the same bits on 1 and 2 threads")
    assert 0 < len(rows) < 64  # a few rows, not all: the seams between the threads' parts


def _old_guarded(func, stop, *args):
    """``vss_core.compute._guarded`` before the fix: a per-task ``threadpool_limits``."""
    from threadpoolctl import threadpool_limits

    if stop is not None and stop.is_set():
        return None
    if len(args) == 1 and isinstance(args[0], compute._Packed):
        args = args[0].args
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args)
    except Exception as exc:
        if stop is not None:
            stop.set()
        return compute._Failed(exc)


class _Interleave:
    """The order of two tasks that broke the old guard, forced: the first two tasks of
    the first PCA pass as A and B -- A enters its BLAS limit, B enters its own, A
    computes and leaves, then B computes.  Every other task runs alone (so no other
    overlap changes the count first)."""

    def __init__(self, guarded):
        self.guarded, self.lock, self.n = guarded, threading.Lock(), 0
        self.a_in, self.b_in, self.a_out, self.b_out = (threading.Event() for _ in range(4))
        self.b_threads = None  # BLAS threads B computed with

    def __call__(self, func, stop, *args):
        with self.lock:
            role = self.n if func is pca._pass_task else 2
            self.n += func is pca._pass_task
        if role == 0:
            def a(*x):
                self.a_in.set()
                self.b_in.wait(10)
                return func(*x)

            try:
                return self.guarded(a, stop, *args)
            finally:
                self.a_out.set()
        if role == 1:
            def b(*x):
                self.b_in.set()
                self.a_out.wait(10)
                self.b_threads = _counts()
                return func(*x)

            self.a_in.wait(10)
            try:
                return self.guarded(b, stop, *args)
            finally:
                self.b_out.set()
        if func is pca._pass_task:
            self.b_out.wait(10)
        with self.lock:
            return self.guarded(func, stop, *args)


@pytest.mark.parametrize("guard", ["before the fix", "one_blas_thread"])
def test_the_interleaving_that_changed_the_bits(guard, source, reference, tmp_path,
                                                monkeypatch, two_blas_threads):
    """The old failure, reproduced on purpose: under the old per-task limit task B computes
    on 2 BLAS threads and the build's arrays change; with the fix the same interleaving
    gives the reference bytes."""
    if guard == "before the fix":
        monkeypatch.setattr(compute, "one_blas_thread", nullcontext)  # no caller's hold
        inter = _Interleave(_old_guarded)
    else:
        inter = _Interleave(compute._guarded)
    monkeypatch.setattr(compute, "_guarded", inter)
    full = _build_copy(source, tmp_path / "c", 2)
    assert inter.n >= 2 and inter.b_out.is_set()  # the interleaving happened
    if guard == "before the fix":
        assert inter.b_threads == {2}  # B computed on the 2 threads A restored
        differ = [k for k in full if full[k] != reference[0][k]]
        assert "similarity/projections" in differ, differ  # and the bits changed
    else:
        assert inter.b_threads == {1}
        assert_same_bytes(full, reference[0])


def test_one_blas_thread_holds_across_overlapping_holders(two_blas_threads):
    """Holders in two threads, the first leaving while the second computes: the count
    stays 1 until the last leaves, and the count before is given back (the old guard
    gave the second 2 threads and left the process on 1)."""
    seen = {}
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def first():
        with compute.one_blas_thread():
            a_in.set()
            b_in.wait(10)
            seen["first"] = _counts()
        a_out.set()

    def second():
        a_in.wait(10)
        with compute.one_blas_thread():
            b_in.set()
            a_out.wait(10)
            seen["second"] = _counts()

    threads = [threading.Thread(target=second), threading.Thread(target=first)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen == {"first": {1}, "second": {1}}
    assert _counts() == {2}
