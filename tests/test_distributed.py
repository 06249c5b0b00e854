"""The same build on a dask.distributed cluster (two worker processes on loopback)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import xarray as xr

from vss_core.build import BuildParams, build
from vss_core.compute import run_tasks
from vss_core.params import PCAParams, TransitionParams, WaveletParams

distributed = pytest.importorskip("distributed")

PARAMS = BuildParams(wavelet=WaveletParams(texture_levels=None), pca=PCAParams(n_components=5),
                     transitions=TransitionParams(block=32))


@pytest.fixture(scope="module")
def cluster():
    cl = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None)
    yield cl
    cl.close()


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

    with distributed.Client(cluster):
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


def test_build_on_cluster_equals_local(tmp_path, lowrank_corpus, cluster):
    local, remote = tmp_path / "local", tmp_path / "remote"
    shutil.copytree(lowrank_corpus[0], local)
    shutil.copytree(lowrank_corpus[0], remote)
    build(local, PARAMS, num_workers=2)  # the local threaded scheduler
    with distributed.Client(cluster):
        build(remote, PARAMS)  # every dask computation on the cluster
    for group, var in (("similarity", "projections"), ("transitions", "P"), ("graph", "prob")):
        a = xr.open_zarr(local, group=group)[var].values
        b = xr.open_zarr(remote, group=group)[var].values
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=group)
