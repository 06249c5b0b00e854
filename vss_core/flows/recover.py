"""Flow runs left RUNNING by a killed worker: found and marked crashed at worker start.

A process worker starts each flow run as a process of its own (its own session), and
records the process id on the run (``infrastructure_pid``).  When the worker and the
run's process are killed (``kill -9``, a lost machine), the Prefect server still lists
the run as RUNNING: nothing reports its end.  The build deployment runs one at a time
(concurrency limit 1, new runs cancelled while one runs), so that stale run would cancel
every later build.  ``deploy/serve`` calls :func:`crash_orphaned_runs` before it starts
a worker: a RUNNING or PENDING run of the pool whose recorded process is not alive on
this machine is set to Crashed, which ends it and frees its slot.  The corpus itself
needs nothing: its lock and journal recover the interrupted build on the next run.

    python -m vss_core.flows.recover --pool vss-local
"""

from __future__ import annotations

import argparse
import asyncio
import os

__all__ = ["crash_orphaned_runs", "process_alive"]


def process_alive(pid: int) -> bool:
    """Whether a process with this id exists on this machine (any owner)."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _pid(infrastructure_pid: str | None) -> int | None:
    """The process id of a run's ``infrastructure_pid`` (``"1234"`` or ``"host:1234"``)."""
    if not infrastructure_pid:
        return None
    tail = str(infrastructure_pid).rsplit(":", 1)[-1]
    return int(tail) if tail.isdigit() else None


async def _crash(pool: str) -> list[dict]:
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        FlowRunFilter,
        FlowRunFilterState,
        FlowRunFilterStateType,
        WorkPoolFilter,
        WorkPoolFilterName,
    )
    from prefect.client.schemas.objects import StateType
    from prefect.states import Crashed

    out = []
    async with get_client() as client:
        runs = await client.read_flow_runs(
            flow_run_filter=FlowRunFilter(state=FlowRunFilterState(
                type=FlowRunFilterStateType(any_=[StateType.RUNNING, StateType.PENDING]))),
            work_pool_filter=WorkPoolFilter(name=WorkPoolFilterName(any_=[pool])))
        for run in runs:
            pid = _pid(run.infrastructure_pid)
            if pid is None or process_alive(pid):
                continue
            msg = (f"its process (pid {pid}) is gone: the worker that ran it was killed; "
                   "marked crashed when a worker started again (the next build resumes "
                   "what it finished)")
            await client.set_flow_run_state(run.id, Crashed(message=msg))
            out.append({"id": str(run.id), "name": run.name, "pid": pid})
    return out


def crash_orphaned_runs(pool: str) -> list[dict]:
    """Mark the pool's RUNNING / PENDING flow runs whose process is gone as Crashed.

    Parameters
    ----------
    pool : str
        Work pool name.

    Returns
    -------
    list of dict
        ``{"id", "name", "pid"}`` of every run marked crashed.
    """
    return asyncio.run(_crash(pool))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pool", required=True)
    args = ap.parse_args(argv)
    for r in crash_orphaned_runs(args.pool):
        print(f"flow run {r['name']} ({r['id']}): its process {r['pid']} is gone; "
              "marked Crashed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
