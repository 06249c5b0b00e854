"""What a build did: :class:`BuildReport`, its figures, pictures and Markdown report.

Every build writes pictures (explained variance, the transition matrix, the head pose)
and ``build_report.md`` to ``<corpus>.report/``, each written aside and renamed into
place.  They are drawn after the version is published: a file-system fault then is a
warning of the report (the version serves), never a failed build.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..corpus import versions as vs
from ..corpus.layout import open_group
from ..corpus.store import report_dir
from ..evaluation.report import build_markdown
from ..params import PCAParams

__all__ = ["BuildReport", "figures", "draw_pictures", "write_report"]

log = logging.getLogger(__name__)


@dataclass
class BuildReport:
    """What a build did.

    Attributes
    ----------
    mode : {"full", "incremental", "unchanged"}
    version : str
        The version published (or, when unchanged, the current one).
    stages : dict
        Per stage ``"built"``, ``"incremental"`` (extended), ``"unchanged"``
        (hard-linked from the current version) or ``"resumed"`` (finished by an
        interrupted build).
    seconds : dict
        Per stage (and ``"pictures"``, ``"total"``).
    drift : float or None
        The new frames' drift against the kept basis (None when nothing was projected).
    frames_added : int
        Frames the corpus gained since the previous version.
    metric_from : str or None
        Version the metric was fit in.
    reason : str
        Why this mode.
    warnings : list of str
        What went wrong after the version was published (a full disk while drawing the
        pictures or writing the report): the version serves; the report is incomplete.
    removed : dict
        Versions that failed verification and were removed before a forced build
        (id -> first problem).
    """

    corpus: str
    mode: str = ""
    version: str | None = None
    stages: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    pictures: list = field(default_factory=list)
    report: str = ""
    built: dict = field(default_factory=dict)
    drift: float | None = None
    frames_added: int = 0
    metric_from: str | None = None
    reason: str = ""
    warnings: list = field(default_factory=list)
    removed: dict = field(default_factory=dict)


def figures(attrs: dict, pose: dict, sim: dict, tr: dict, gr: dict, drift) -> dict:
    """The build's headline figures from the corpus's and the stages' attributes."""
    summary = {k: v for k, v in pose.get("summary", {}).items() if k != "sessions"}
    return {"frames": attrs["n_frames"], "sessions": len(attrs["sessions"]), "pose": summary,
            "graph": gr["counts"], "explained": sim["explained"],
            "n_components": sim["n_components"], "sigma": tr["sigma"], "drift": drift}


def draw_pictures(corpus: Path, report: BuildReport, where: Path) -> tuple[dict, ...]:
    """Draw the build's pictures (unless unchanged and present); the stages' attributes.

    Parameters
    ----------
    corpus : Path
    report : BuildReport
        Gets the pictures' paths, their seconds and any warning.
    where : Path
        The version folder whose stages are drawn.

    Returns
    -------
    tuple of dict
        The attributes of the ``pose``, ``similarity``, ``transitions`` and ``graph``
        groups.
    """
    pose_g = open_group(where / "pose")
    sim_attrs = dict(open_group(where / "similarity").attrs)
    tr_g = open_group(where / "transitions")
    gr_attrs = dict(open_group(where / "graph").attrs)
    t0 = time.perf_counter()
    out_dir = report_dir(corpus)
    pics = {"variance": out_dir / "explained_variance.png",
            "transitions": out_dir / "transitions.png", "pose": out_dir / "head_pose.png"}
    report.pictures = list(pics.values())
    snap = vs.version_attrs(corpus, report.version)
    if report.mode != "unchanged" or not all(p.exists() for p in report.pictures):
        from ..evaluation.pictures import explained_variance_png, pose_png, transitions_png

        tmp = {k: p.with_name(f".{p.name}.tmp.png") for k, p in pics.items()}
        try:  # each picture drawn aside, then renamed: never half-written
            out_dir.mkdir(parents=True, exist_ok=True)
            explained_variance_png(sim_attrs, PCAParams.from_dict(sim_attrs["params"]["pca"]),
                                   tmp["variance"])
            transitions_png(tr_g["thumbnail"][:], tr_g["thumbnail"].attrs["frames_per_pixel"],
                            snap["sessions"], tmp["transitions"])
            pose_png(pose_g["translation"][:], pose_g["rotation"][:], pose_g["valid"][:],
                     snap["sessions"], dict(pose_g.attrs), float(snap["fps"]), tmp["pose"])
            for k, p in pics.items():
                tmp[k].replace(p)
        except OSError as err:
            report.warnings.append(_after_publish(err, "drawing the build's pictures", out_dir))
        finally:
            for p in tmp.values():
                p.unlink(missing_ok=True)
    report.seconds["pictures"] = time.perf_counter() - t0
    return dict(pose_g.attrs), sim_attrs, dict(tr_g.attrs), gr_attrs


def write_report(corpus: Path, report: BuildReport, pose: dict, sim: dict, tr: dict,
                 gr: dict) -> None:
    """Write ``report.report`` (the Markdown report of the stages' attributes ``pose``,
    ``sim``, ``tr``, ``gr``) to ``<corpus>.report/build_report.md``, aside then renamed;
    a file-system fault is a warning of ``report``."""
    report.report = build_markdown(report, pose, sim, tr, gr)
    out = report_dir(corpus) / "build_report.md"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(".build_report.md.tmp")
        tmp.write_text(report.report)
        tmp.replace(out)
    except OSError as err:
        out.with_name(".build_report.md.tmp").unlink(missing_ok=True)
        report.warnings.append(_after_publish(err, "writing the build report", out.parent))


def _after_publish(err: OSError, doing: str, where: Path) -> str:
    """The warning for a file-system fault after the version was published."""
    from ..errors import storage_error

    msg = str(storage_error(err, doing, where)).replace(
        "Nothing committed was changed.", "The version is published and serves; only the "
        "report is incomplete (the next 'vss build' draws it again).")
    log.warning("%s", msg)
    return msg
