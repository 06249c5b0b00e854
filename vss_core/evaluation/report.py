"""Plain-text summaries of a corpus, for the terminal and for build reports."""

from __future__ import annotations

import os
from collections import Counter

import numpy as np

from ..capture.phones import inventory

__all__ = ["corpus_summary", "store_bytes", "build_markdown", "pose_line"]


def store_bytes(path) -> int:
    """Bytes on disk of every file under ``path`` (files that a running build or
    ingest removes meanwhile are not counted; its folders may vanish mid-walk)."""
    total = 0
    for dirpath, _, filenames in os.walk(path):  # os.walk skips folders that vanish
        for f in filenames:
            try:
                total += os.stat(os.path.join(dirpath, f)).st_size
            except FileNotFoundError:
                pass
    return total


def corpus_summary(ds, path=None) -> str:
    """A few lines describing a corpus dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        As returned by :func:`vss_core.corpus.store.open_corpus`.
    path : path-like, optional
        Store location, for the size on disk.

    Returns
    -------
    str
    """
    a = ds.attrs
    n = int(ds.sizes["frame"])
    fps = a["fps"]
    inv = inventory()
    phones = [str(p) for p in ds["interval_phone"].values]
    counts = Counter(phones)
    classes = Counter(inv.merge_class(p) for p in phones)
    missing = [c for c in inv.merge_classes if c not in classes]
    lines = [
        f"corpus {path or ''}".rstrip(),
        f"  sessions   {len(a['sessions'])}",
        f"  frames     {n} ({n / fps:.1f} s at {fps:g} fps)",
        f"  depth      {tuple(a['depth_shape'])} float32 mm; texture "
        f"{tuple(a['texture_shape'])}x3 {ds.texture.dtype}",
        f"  chunks     {a['ingest_params']['frames_per_chunk']} frames, codec "
        f"{a['ingest_params']['codec']}",
        f"  intervals  {len(phones)} phone intervals, {len(counts)} phones, "
        f"{len(classes)} of {len(inv.merge_classes)} unit classes",
    ]
    if path is not None:
        lines.append(f"  on disk    {store_bytes(path) / 1e6:.1f} MB")
    common = ", ".join(f"{p} {c}" for p, c in counts.most_common(12))
    lines.append(f"  commonest  {common}")
    if missing:
        lines.append(f"  no units   {' '.join(missing)}")
    durations = (ds["interval_end"].values - ds["interval_start"].values)[
        np.asarray(phones, dtype=object) != "sil"]
    if durations.size:
        lines.append(f"  phone dur  median {1000 * np.median(durations):.0f} ms, "
                     f"min {1000 * durations.min():.0f} ms (speech only)")
    return "\n".join(lines)


def pose_line(summary: dict) -> str:
    """One sentence on the head motion a build removed (from the pose stage's summary)."""
    if not summary.get("enabled", False):
        return summary.get("note", "head stabilisation off: frames used as captured")
    m, st = summary["motion_mm"], summary["step_mm"]
    if summary.get("still"):
        return (f"no head motion found (pose spread {summary['motion_ratio']:.2f} times the "
                f"fit's frame-to-frame noise): frames used as captured; "
                f"{summary['n_invalid']} frame(s) without a pose")
    return (f"head motion removed: median {m['median']:.2f} mm, max {m['max']:.2f} mm from the "
            f"reference pose (rotation median {summary['rotation_deg']['median']:.2f} deg, max "
            f"{summary['rotation_deg']['max']:.2f} deg); frame to frame median "
            f"{st['median']:.3f} mm; fit residual {summary['residual_mm']:.2f} mm; "
            f"{summary['n_invalid']} frame(s) without a pose")


def build_markdown(rep, pose: dict, sim: dict, tr: dict, gr: dict) -> str:
    """The Markdown build report.

    Parameters
    ----------
    rep : vss_core.build.BuildReport
    pose, sim, tr, gr : dict
        Attributes of the version's ``pose``, ``similarity``, ``transitions`` and
        ``graph`` groups.
    """
    f = rep.figures
    drift = "-" if rep.drift is None else f"{rep.drift:.3f}"
    lines = [f"# Build report: {rep.corpus}", "",
             f"{f['frames']} frames in {f['sessions']} sessions.", "",
             f"Version **{rep.version}**, mode **{rep.mode}** ({rep.reason}); "
             f"{rep.frames_added} frames added since the previous version; metric (basis "
             f"and sigma) fit in {rep.metric_from} on {sim.get('n_fit_frames', '?')} frames; "
             f"drift {drift} (refit above "
             f"{sim['params'].get('incremental', {}).get('drift_threshold', '-')}); "
             f"{rep.seconds.get('total', 0):.1f} s in all.", "",
             "| stage | result | seconds |", "|---|---|---|"]
    pictures = "kept" if rep.mode == "unchanged" else "drawn"
    lines += [f"| {s} | {rep.stages.get(s, pictures if s == 'pictures' else '-')}"
              + (f" (built in {rep.built[s]})" if s in rep.built else "")
              + f" | {rep.seconds.get(s, 0):.1f} |" for s in ("pose", "similarity", "transitions",
                                                              "graph", "pictures")]
    summ = pose.get("summary", {})
    lines += ["", f"Head pose: {pose_line(summ)}."]
    if summ.get("invalid"):
        lines.append("Frames without a pose (excluded from the fit and from the units "
                     "selection may use): " + ", ".join(f"{s}:{f}" for s, f in summ["invalid"])
                     + (" ..." if summ["n_invalid"] > len(summ["invalid"]) else "") + ".")
    pp = sim["params"]["pca"]
    lines += ["", f"Similarity basis: {sim['n_components']} components explain "
              f"{100 * sim['explained']:.1f} % of the weighted variance of the frames it was "
              f"fit on (depth and texture weighted {pp['depth_weight']:g} : "
              f"{pp['texture_weight']:g}).", "",
              "| component | share of weighted variance |", "|---|---|"]
    total = sum(w for m, w in (("depth", pp["depth_weight"]), ("texture", pp["texture_weight"]))
                if sim["modality_scale"][m] > 0)
    lines += [f"| {i + 1} | {100 * v / total:.2f} % |"
              for i, v in enumerate(sim["component_variance"])]
    lines += ["", "| block | share of weighted variance | explained by its own components |",
              "|---|---|---|"]
    for name, b in sim["blocks"].items():
        share = sim["modality_scale"][name.split("/")[0]] * b["total_variance"] / total
        lines.append(f"| {name} | {100 * share:.2f} % | {100 * b['explained_within_block']:.1f} % |")
    lines += ["", f"Transitions: sigma = {tr['sigma']:.4g} (half the mean distance "
              f"{tr['mean_distance']:.4g}).", ""]
    c = gr["counts"]
    lines += [f"Unit graph: {c['units']} units, {c['ordered_pairs']} ordered pairs.", "",
              "| step | edges | removed |", "|---|---|---|",
              f"| best stitch > 0 | {c['edges']} | |",
              f"| threshold P >= {gr['params']['graph']['min_prob']:g} | {c['after_threshold']} "
              f"| {c['edges'] - c['after_threshold']} |",
              f"| phonotactics | {c['after_phonotactics']} | "
              f"{c['after_threshold'] - c['after_phonotactics']} |",
              f"| a unit to itself | {c['after_self']} | "
              f"{c['after_phonotactics'] - c['after_self']} |",
              f"| of which playing on | {c['play_on']} | |", ""]
    return "\n".join(lines)
