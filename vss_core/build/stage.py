"""Running one stage of a build into the staging folder: reuse, resume or compute.

A stage is a zarr group of the version being built (``<corpus>/.vss-build/next/<stage>``).
:func:`run_stage` links it from the current version when its fingerprint is unchanged,
keeps it when an interrupted build finished it, and otherwise removes what is there,
calls the stage's ``compute`` and stamps the result with its fingerprint
(:func:`vss_core.corpus.versions.finish_stage`, written last: a stage is complete once
its consolidated metadata holds its fingerprint).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import zarr

from ..corpus import durable
from ..corpus import versions as vs
from ..corpus.layout import open_group

if TYPE_CHECKING:
    from .plan import BuildPlan
    from .report import BuildReport

__all__ = ["reuse_stage", "run_stage"]


def reuse_stage(plan: BuildPlan, stage: str, report: BuildReport) -> str | None:
    """Link the current version's stage, or keep a finished one from staging.

    Returns
    -------
    {"unchanged", "resumed"} or None
        None: the stage must be computed.
    """
    if plan.force:
        return None
    dst = plan.staging / stage
    if plan.current_attrs is not None and \
            plan.current_attrs["fingerprints"][stage] == plan.fingerprints[stage]:
        shutil.rmtree(dst, ignore_errors=True)
        vs.link_tree(plan.current_path / stage, dst)
        cur = open_group(dst).attrs
        if "build_seconds" in cur:
            report.built[stage] = f"{cur['build_seconds']:.1f} s at {cur.get('built_at', '?')}"
        return "unchanged"
    if vs.stage_complete(dst, plan.fingerprints[stage]):
        return "resumed"
    return None


def run_stage(plan: BuildPlan, stage: str, report: BuildReport,
              compute: Callable[[Path], str]) -> zarr.Group:
    """Reuse, resume or compute one stage into the staging folder, and stamp it.

    Parameters
    ----------
    plan : BuildPlan
    stage : str
        One of :data:`vss_core.corpus.versions.STAGES`.
    report : BuildReport
        Gets the stage's status and seconds.
    compute : callable
        ``compute(path) -> status``: writes the stage's group at ``path`` (which does
        not exist) and says ``"built"`` or ``"incremental"``.

    Returns
    -------
    zarr.Group
        The finished stage, read-only.
    """
    t0 = time.perf_counter()
    durable.step(f"stage {stage}")
    status = reuse_stage(plan, stage, report)
    if status is None:
        path = plan.staging / stage
        shutil.rmtree(path, ignore_errors=True)
        status = compute(path)
        durable.step(f"computed {stage}")
        vs.finish_stage(path, {
            "stage": stage, "fingerprint": plan.fingerprints[stage],
            "params": plan.params.to_dict(), "n_frames": plan.attrs["n_frames"],
            "mode": plan.mode, "build_seconds": time.perf_counter() - t0,
            "built_at": time.strftime("%Y-%m-%d %H:%M:%S")})
    report.stages[stage] = status
    report.seconds[stage] = time.perf_counter() - t0
    return open_group(plan.staging / stage)
