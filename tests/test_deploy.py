"""End to end through the operator's commands: `deploy/serve --detach` starts a real
Prefect server (loopback, SQLite under a temporary PREFECT_HOME), a process work pool,
the deployments of deploy/prefect.yaml and a worker; `prefect deployment run` then
builds a corpus from a small synthetic inbox and synthesises from it.  A worker killed
mid-build leaves the served version intact, and the next run resumes and publishes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from conftest import staged_inbox

from vss_core.corpus.store import corpus_lock
from vss_core.corpus.versions import current_version, list_versions, version_attrs

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sh(cmd: str, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", f". deploy/env.sh && {cmd}"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("served")
    staged, inbox = staged_inbox(root, seed=7)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_", "VSS_"))}
    env |= {"PREFECT_HOME": str(root / "prefect"), "VSS_PREFECT_PORT": str(_free_port()),
            "VSS_CAPTURES": str(inbox), "VSS_CORPUS": str(root / "corpus.zarr"),
            "VSS_CHECK_INTERVAL": "3600", "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    try:
        res = subprocess.run([str(ROOT / "deploy" / "serve"), "--detach"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stdout + res.stderr
        # our own fresh server, not one that happened to answer on the port
        assert "starting the Prefect server" in res.stdout, res.stdout
        yield root, staged, inbox, env
    finally:
        subprocess.run([str(ROOT / "deploy" / "serve"), "stop"], cwd=ROOT, env=env, timeout=60)


def test_deployment_runs_build_then_synthesis(served):
    root, staged, inbox, env = served
    corpus = root / "corpus.zarr"
    res = _sh("prefect deployment run build-corpus/default --watch --watch-timeout 600", env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Completed" in res.stdout, res.stdout
    assert current_version(corpus) == "v0001"
    out = root / "synth"
    res = _sh("prefect deployment run synthesize/on-demand -p text='\"we sat on the mat\"' "
              f"-p out='\"{out}\"' --watch --watch-timeout 300", env)
    assert res.returncode == 0 and "Completed" in res.stdout, res.stdout + res.stderr
    assert (out / "manifest.csv").is_file() and (out / "preview.mp4").is_file()
    assert json.loads((out / "synthesis.json").read_text())["version"] == "v0001"


def _pids(env) -> list[int]:
    return [int(x) for x in Path(env["PREFECT_HOME"], "pids").read_text().split()]


def _flow_run_pids(env) -> list[int]:
    """Processes of flow runs started by this test's worker (their environment names the
    flow run and this test's PREFECT_HOME)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            environ = (d / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(e.startswith(b"PREFECT__FLOW_RUN_ID=") for e in environ) and \
                f"PREFECT_HOME={env['PREFECT_HOME']}".encode() in environ:
            out.append(int(d.name))
    return out


def test_killed_worker_leaves_the_version_serving_and_the_next_run_resumes(served):
    root, staged, inbox, env = served
    corpus = root / "corpus.zarr"
    if current_version(corpus) != "v0001":
        pytest.skip("needs the corpus of the previous test")
    before = list_versions(corpus)
    shutil.copytree(staged / "rig-s002", inbox / "rig-s002")
    res = _sh("prefect deployment run build-corpus/default --param full=true", env)
    assert res.returncode == 0, res.stdout + res.stderr
    staging = corpus / ".vss-build" / "next"
    deadline = time.monotonic() + 300
    # kill once the similarity stage is complete and the build has moved on
    while not (staging / "similarity" / "zarr.json").exists() or \
            "consolidated_metadata" not in (staging / "similarity" / "zarr.json").read_text():
        assert time.monotonic() < deadline, "the build never finished its first stage"
        time.sleep(0.005)
    worker = _pids(env)[-1]
    runs = _flow_run_pids(env)
    assert runs, "no flow-run process found"
    os.killpg(worker, signal.SIGKILL)  # the worker, and the flow run it started (a
    for pid in runs:                   # session of its own: the worker's group misses it)
        os.kill(pid, signal.SIGKILL)
    time.sleep(1)
    assert current_version(corpus) == "v0001" and list_versions(corpus) == before
    with corpus_lock(corpus):  # nobody writes any more: the kill reached the build
        pass
    # a new worker; the next run resumes the interrupted build and publishes
    env2 = dict(env)
    res = subprocess.run([str(ROOT / "deploy" / "serve"), "--detach"], cwd=ROOT, env=env2,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    # the killed run was left RUNNING on the server; the new worker's start crashed it
    assert "is gone; marked Crashed" in res.stdout, res.stdout + res.stderr
    res = _sh("prefect deployment run build-corpus/default --param full=true --watch "
              "--watch-timeout 600", env)
    assert res.returncode == 0 and "Completed" in res.stdout, res.stdout + res.stderr
    assert current_version(corpus) == "v0002"
    # the finished stage was kept, not redone
    assert version_attrs(corpus)["stages"]["similarity"] == "resumed"


def test_overlapping_build_runs_are_cancelled_not_interleaved(served):
    """The build deployment runs one at a time: a second run started while the first is
    running is cancelled (collision strategy CANCEL_NEW); the first publishes.  The first
    is kept running by holding the corpus lock (its build task retries a held lock)."""
    import re

    root, staged, inbox, env = served
    corpus = root / "corpus.zarr"
    before = current_version(corpus)
    if before is None:
        pytest.skip("needs the corpus of the previous tests")
    res = _sh("prefect deployment inspect build-corpus/default", env)
    assert "'limit': 1" in res.stdout and "CANCEL_NEW" in res.stdout, res.stdout
    with corpus_lock(corpus):
        # other parameters: a real build (nothing new with the same ones is "unchanged")
        first = _sh("prefect deployment run build-corpus/default --param n_components=4", env)
        assert first.returncode == 0, first.stdout + first.stderr
        run_id = re.search(r"UUID: ([0-9a-f-]{36})", first.stdout).group(1)
        deadline = time.monotonic() + 180
        while "RUNNING" not in _sh(f"prefect flow-run inspect {run_id}", env).stdout:
            assert time.monotonic() < deadline, "the first run never started"
            time.sleep(1)
        second = _sh("prefect deployment run build-corpus/default --watch "
                     "--watch-timeout 300", env)
        assert "Cancelled" in second.stdout, second.stdout + second.stderr
        assert current_version(corpus) == before  # nothing interleaved
    deadline = time.monotonic() + 600
    while current_version(corpus) == before:  # the lock is free: the first run publishes
        assert time.monotonic() < deadline, "the first run never published"
        time.sleep(0.5)
