"""The same build on an existing dask.distributed cluster: a real `dask scheduler` and two
`dask worker` processes started from the command line on loopback, reached through
`vss_core.cluster.connect(address)` as a deployment or `vss build --scheduler` does."""

from __future__ import annotations

import contextlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vss_core.build import build
from vss_core.cluster import ClusterError, connect
from vss_core.compute import run_tasks
from vss_core.corpus.versions import current_version
from vss_core.params import BuildParams, PCAParams, TransitionParams, WaveletParams

distributed = pytest.importorskip("distributed")

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=5),
                     transitions=TransitionParams(block=32))


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Address of a scheduler with two single-threaded worker processes, each started in
    a working directory of its own (not the test's)."""
    import os

    from conftest import LoopbackCluster

    import vss_core

    # tasks defined here; and the vss_core this test imports (not another checkout's
    # installed one), so that workers and client run the same code
    here, code = Path(__file__).parent, Path(vss_core.__file__).parent.parent
    env = {"PYTHONPATH": os.pathsep.join([str(here), str(code)])}
    with LoopbackCluster(tmp_path_factory.mktemp("cluster"), 2, env=env) as c:
        with connect(c.address, timeout=60, min_workers=2) as client:
            assert len(client.scheduler_info()["workers"]) == 2
        yield c.address


def _pid(_):
    import os
    return os.getpid()


def _square(x):
    return x * x


def _fails(x):
    if x == 2:
        raise ValueError("task 2 failed")
    return x


def test_run_tasks_on_cluster(cluster):
    import os

    with connect(cluster):
        _run_tasks_checks()
        pids = set(run_tasks(_pid, [(i,) for i in range(6)], [1] * 6, stage="pid"))
    assert os.getpid() not in pids  # the work ran in the worker processes
    assert run_tasks(_pid, [(0,)], [1], stage="pid") == [os.getpid()]  # local again


def _run_tasks_checks():
    assert run_tasks(_square, [(i,) for i in range(5)], [1] * 5, stage="sq") == [0, 1, 4, 9, 16]
    # the same stage name again must not reuse the previous call's results
    assert run_tasks(_square, [(i,) for i in range(5, 8)], [1] * 3, stage="sq") == [25, 36, 49]
    got = {}
    run_tasks(_square, [(i,) for i in range(4)], [1] * 4, stage="sq",
              combine=lambda i, r: got.__setitem__(i, r))
    assert got == {0: 0, 1: 1, 2: 4, 3: 9}
    with pytest.raises(ValueError, match="task 2 failed"):
        run_tasks(_fails, [(i,) for i in range(4)], [1] * 4, stage="f")


PICKLED = {"n": 0}


class Counted:
    """A large argument that counts how often the client pickles it."""

    def __init__(self, n):
        self.data = np.arange(n, dtype=np.float64)

    def __getstate__(self):
        PICKLED["n"] += 1
        return {"data": self.data}

    def __setstate__(self, state):
        self.data = state["data"]


try:
    from dask.sizeof import sizeof as _sizeof

    @_sizeof.register(Counted)
    def _sizeof_counted(o):
        return int(o.data.nbytes)
except ImportError:  # pragma: no cover
    pass


def _dot(big, i):
    return float(big.data[i])


def _part(i):
    return {"a": (np.full(3, float(i)), float(i * i)), "b": (np.eye(2) * i, 1.0)}


def _sum_parts(a, b):
    return {k: tuple(x + y for x, y in zip(a[k], b[k])) for k in a}


def _part_fails(i):
    if i == 5:
        raise ValueError("part 5 failed")
    return _part(i)


def test_a_shared_argument_travels_to_the_workers_once_not_with_every_task(cluster):
    from vss_core.compute import SHARE_BYTES

    big = Counted(SHARE_BYTES // 8 + 1000)  # just over the sharing size
    with connect(cluster):
        PICKLED["n"] = 0
        got = run_tasks(_dot, [(big, i) for i in range(12)], [1] * 12, stage="dot")
        shared = PICKLED["n"]
        small = Counted(16)
        PICKLED["n"] = 0
        run_tasks(_dot, [(small, i) for i in range(12)], [1] * 12, stage="dot")
        per_task = PICKLED["n"]
    assert got == [float(i) for i in range(12)]
    assert 1 <= shared <= 2  # once (or once per worker), not 12 times
    assert per_task >= 12  # a small argument still travels with each task


def test_tree_reduction_on_the_workers_equals_the_local_sum(cluster):
    want = {"a": (np.full(3, 45.0), 285.0), "b": (np.eye(2) * 45, 10.0)}
    for where in ("local", "cluster"):
        calls = []

        def combine(i, r, calls=calls):
            calls.append((i, r))

        if where == "cluster":
            with connect(cluster):
                run_tasks(_part, [(i,) for i in range(10)], [1] * 10, stage="part",
                          combine=combine, tree=_sum_parts)
            assert len(calls) == 1  # only the total came back
            total = calls[0][1]
        else:
            run_tasks(_part, [(i,) for i in range(10)], [1] * 10, stage="part",
                      combine=combine, tree=_sum_parts)
            assert len(calls) == 10
            total = {"a": [np.zeros(3), 0.0], "b": [np.zeros((2, 2)), 0.0]}
            for _, r in calls:
                for k in r:
                    total[k] = [x + y for x, y in zip(total[k], r[k])]
        for k in want:
            np.testing.assert_array_equal(total[k][0], want[k][0])
            assert total[k][1] == want[k][1]
    with connect(cluster), pytest.raises(ValueError, match="part 5 failed"):
        run_tasks(_part_fails, [(i,) for i in range(8)], [1] * 8, stage="part",
                  combine=lambda i, r: None, tree=_sum_parts)


# values whose float sum depends on its order (issue 27: sums of results taken in the
# order tasks finish made builds differ in the last bits)
_VALUES = np.random.default_rng(7).standard_normal(12) * 10.0 ** np.arange(-6, 6)[::-1]


def _late_part(i):
    import time
    time.sleep(0.04 * (len(_VALUES) - i))  # the first tasks finish last
    v = float(_VALUES[i])
    return {"a": (np.array([v, -v / 3]), v)}


def test_cluster_sums_are_in_task_order_whatever_order_tasks_finish(cluster):
    n = len(_VALUES)
    want = np.zeros(2), 0.0  # the local sum: combine adds into zeros, in task order
    for i in range(n):
        v = float(_VALUES[i])
        want = want[0] + np.array([v, -v / 3]), want[1] + v
    assert sum(_VALUES[::-1]) != sum(_VALUES)  # the order matters for these values
    for where, tree in (("cluster", _sum_parts), ("cluster", None), ("local", _sum_parts)):
        order, acc = [], [np.zeros(2), 0.0]

        def combine(i, r, order=order, acc=acc):
            order.append(i)
            acc[0] = acc[0] + r["a"][0]
            acc[1] = acc[1] + r["a"][1]

        with connect(cluster) if where == "cluster" else contextlib.nullcontext():
            run_tasks(_late_part, [(i,) for i in range(n)], [1] * n, stage="late",
                      combine=combine, tree=tree, num_workers=2)
        # in task order (a tree's total comes back once, as combine(0, total))
        assert order == ([0] if tree and where == "cluster" else list(range(n))), where
        assert acc[0].tobytes() == want[0].tobytes() and acc[1] == want[1], where  # same bits


def test_build_on_cluster_equals_local(tmp_path, lowrank_corpus, cluster):
    local, remote = tmp_path / "local", tmp_path / "remote"
    shutil.copytree(lowrank_corpus[0], local)
    shutil.copytree(lowrank_corpus[0], remote)
    build(local, PARAMS, num_workers=2)  # the local threaded scheduler
    with connect(cluster) as client, distributed.get_task_stream(client) as ts:
        build(remote, PARAMS)  # every dask computation on the cluster
    workers = {t["worker"] for t in ts.data}
    assert len(ts.data) > 10 and len(workers) == 2, workers  # it really ran there
    # the same bytes in every array of every stage: one BLAS thread in every task and
    # every sum in task order, on the workers as here (issue 27)
    from test_determinism import assert_same_bytes, stage_arrays
    assert_same_bytes(stage_arrays(remote), stage_arrays(local))


def test_graph_rows_come_back_from_the_workers_at_six_bytes_a_pair(tmp_path, lowrank_corpus,
                                                                  cluster):
    """The graph stage's tasks, run on the cluster on the P of a real build: what each
    sends back is the float32 weights and a byte per stitch end (not 8-byte frames)."""
    import zarr

    from vss_core.corpus.versions import open_stage
    from vss_core.graph.edges import _rows_task
    from vss_core.graph.store import read_units

    corpus = tmp_path / "c"
    shutil.copytree(lowrank_corpus[0], corpus)
    build(corpus, PARAMS, num_workers=2)
    v = current_version(corpus)
    units = read_units(open_stage(corpus, "graph", v))
    p_arr = zarr.open_array(str(corpus / "versions" / v / "transitions" / "P"), mode="r")
    n = len(units)
    blocks = [list(range(i, min(i + 4, n))) for i in range(0, n, 4)]
    got = []
    with connect(cluster) as client, distributed.get_task_stream(client) as ts:
        run_tasks(_rows_task, [(p_arr, units, us, 2) for us in blocks], [len(b) for b in blocks],
                  stage="graph", combine=lambda i, r: got.append(r))
    assert {t["worker"] for t in ts.data}, "nothing ran on the workers"
    assert len(got) == len(blocks) and n > 4
    for us, (prob, a, b) in got:
        assert prob.dtype == np.float32 and a.dtype == b.dtype == np.int8
        assert prob.nbytes + a.nbytes + b.nbytes == 6 * len(us) * n


def test_incremental_build_on_cluster_equals_local(tmp_path, lowrank_corpus, cluster):
    from conftest import LowRankSource, write_sources

    local, remote = tmp_path / "local", tmp_path / "remote"
    for path in (local, remote):
        shutil.copytree(lowrank_corpus[0], path)
        build(path, PARAMS, num_workers=2)
        write_sources(path, [LowRankSource("c", 25, 7)])
    rep = build(local, PARAMS, num_workers=2)
    with connect(cluster):
        rep_remote = build(remote, PARAMS)  # projection, new P chunks and graph rows remotely
    assert rep.mode == rep_remote.mode == "incremental"
    assert rep_remote.stages == {"pose": "incremental", "similarity": "incremental", "transitions": "incremental",
                                 "graph": "incremental"}
    for group, var in (("similarity", "projections"), ("transitions", "P"), ("graph", "prob")):
        a = xr.open_zarr(local, group=f"versions/{current_version(local)}/{group}")[var].values
        b = xr.open_zarr(remote, group=f"versions/{current_version(remote)}/{group}")[var].values
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=group)


def test_vss_ingest_and_build_scheduler_option_run_on_the_cluster(tmp_path, cluster):
    from typer.testing import CliRunner

    from vss_core.cli import app
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    caps, path = tmp_path / "caps", tmp_path / "c.zarr"
    write_capture_set(caps, n_sessions=2, sentences_per_session=1, seed=2,
                      params=RigParams(depth_shape=(40, 40), texture_shape=(64, 64)))
    runner = CliRunner()
    res = runner.invoke(app, ["ingest", str(caps), "--corpus", str(path), "--scheduler", cluster])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["build", "--corpus", str(path), "--components", "5",
                              "--scheduler", cluster])
    assert res.exit_code == 0, res.output
    assert f"dask cluster {cluster} (2 workers, 2 threads)" in res.output
    assert current_version(path) == "v0001"


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    with pytest.raises(ClusterError, match="cannot reach the dask scheduler at 'tcp://127.0.0.1:9'"):
        with connect("tcp://127.0.0.1:9", timeout=2):
            pass


def test_relative_corpus_paths_land_in_the_corpus_not_the_workers_directory(
        tmp_path, cluster, monkeypatch):
    """`vss ingest CAPS --corpus c3.zarr --scheduler ...` from some directory, with the
    workers started elsewhere: every chunk goes into ./c3.zarr, none into a worker's
    directory, and the corpus reads back equal to a local ingest."""
    from typer.testing import CliRunner

    from vss_core.cli import app
    from vss_core.corpus.ingest import ingest
    from vss_core.corpus.store import open_corpus
    from vss_core.corpus.verify import verify
    from vss_core.rig.capture import write_capture_set
    from vss_core.rig.params import RigParams

    caps = tmp_path / "caps"
    write_capture_set(caps, n_sessions=1, sentences_per_session=1, seed=4,
                      params=RigParams(depth_shape=(40, 40), texture_shape=(64, 64)))
    ingest(caps, tmp_path / "local.zarr", num_workers=2)
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    res = CliRunner().invoke(app, ["ingest", "../caps", "--corpus", "c3.zarr",
                                   "--scheduler", cluster])
    assert res.exit_code == 0, res.output
    got, want = open_corpus(here / "c3.zarr"), open_corpus(tmp_path / "local.zarr")
    np.testing.assert_array_equal(got.texture.values, want.texture.values)
    np.testing.assert_array_equal(got.depth.values, want.depth.values)
    assert verify(here / "c3.zarr").ok
    res = CliRunner().invoke(app, ["build", "--corpus", "c3.zarr", "--components", "5",
                                   "--scheduler", cluster])
    assert res.exit_code == 0, res.output


def test_a_worker_that_does_not_see_the_corpus_is_refused_before_any_task(tmp_path):
    """One worker with its own view of the file system (a private tmpfs over the corpus's
    folder): connect() names it, before anything is written."""
    from conftest import LoopbackCluster, can_unshare_mounts

    if not can_unshare_mounts():
        pytest.skip("needs a private mount namespace (unshare -m as root)")
    shared = tmp_path / "shared"
    shared.mkdir()
    corpus = shared / "c.zarr"
    wrap = ["unshare", "-m", "--propagation", "private", "sh", "-c",
            f'mount -t tmpfs none "{shared}" && exec "$0" "$@"']
    with LoopbackCluster(tmp_path / "blind", 1, wrap=wrap) as c:
        with pytest.raises(ClusterError, match=rf"(?s)1 of 1 dask worker\(s\) do not see the "
                           rf"corpus folder {shared}.*working directory .*worker-0"):
            with connect(c.address, timeout=30, corpus=corpus):
                pass
    assert not corpus.exists()
    with pytest.raises(ClusterError, match="is relative"):
        from vss_core.cluster import check_workers_see
        check_workers_see(None, Path("c.zarr"))
