"""Build pictures: head pose over time, explained variance per level and cumulative,
transition-matrix heatmap."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["explained_variance_png", "transitions_png", "pose_png"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def explained_variance_png(sim_attrs: dict, pca_params, out) -> Path:
    """Two panels: each block's share of the weighted variance and how much of it its
    top components explain; the cumulative explained variance of the global basis.

    Parameters
    ----------
    sim_attrs : dict
        Attributes of the ``similarity`` group.
    pca_params : PCAParams
    out : path-like

    Returns
    -------
    Path
    """
    plt = _plt()
    blocks = sim_attrs["blocks"]
    scale = sim_attrs["modality_scale"]
    total_w = sum(w for m, w in (("depth", pca_params.depth_weight),
                                 ("texture", pca_params.texture_weight)) if scale[m] > 0)
    names = list(blocks)
    share = [scale[n.split("/")[0]] * blocks[n]["total_variance"] / total_w for n in names]
    within = [blocks[n]["explained_within_block"] for n in names]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.4))
    x = np.arange(len(names))
    colors = ["tab:blue" if n.startswith("depth") else "tab:orange" for n in names]
    ax1.bar(x, share, color=colors, alpha=0.35, label="share of total weighted variance")
    ax1.bar(x, np.array(share) * np.array(within), color=colors,
            label=f"explained by the block's top {pca_params.per_level}")
    ax1.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    ax1.set_ylabel("fraction of weighted variance")
    ax1.set_title("per level (blue: depth, orange: texture)")
    from matplotlib.patches import Patch
    ax1.legend(handles=[Patch(color="tab:blue", label="depth: explained by its top components"),
                        Patch(color="tab:orange", label="texture: explained by its top components"),
                        Patch(color="gray", alpha=0.35, label="light: share of total weighted variance")],
               fontsize=8)
    # cumulative over the global PCA of the stacked block scores
    total_w = sum(w for m, w in (("depth", pca_params.depth_weight),
                                 ("texture", pca_params.texture_weight)) if scale[m] > 0)
    cum = np.cumsum(sim_attrs["global_variance"]) / total_w
    k = sim_attrs["n_components"]
    ax2.plot(np.arange(1, len(cum) + 1), cum, marker=".", color="k")
    ax2.axvline(k, color="tab:green", ls="--", label=f"basis: {k} components, "
                f"{100 * sim_attrs['explained']:.1f} %")
    ax2.axhline(0.95, color="tab:red", ls=":", label="95 %")
    ax2.set_xscale("log")
    ax2.set_ylim(0, 1.02)
    ax2.set_xlabel("global components (across all levels)")
    ax2.set_ylabel("cumulative explained variance")
    ax2.set_title("global PCA of the per-level scores")
    ax2.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def transitions_png(thumb: np.ndarray, pool: int, sessions, out) -> Path:
    """Heatmap of the (mean-pooled) transition matrix with session boundaries.

    Parameters
    ----------
    thumb : (t, t) float32
        Mean-pooled P, ``pool`` frames per pixel.
    pool : int
    sessions : list of dict
    out : path-like

    Returns
    -------
    Path
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6.6))
    n = thumb.shape[0] * pool
    im = ax.imshow(thumb, cmap="magma", vmin=0, vmax=max(float(thumb.max()), 1e-6),
                   extent=(0, n, n, 0), interpolation="nearest")
    for s in sessions[1:]:
        ax.axhline(s["frame_start"], color="c", lw=0.9, alpha=0.8)
        ax.axvline(s["frame_start"], color="c", lw=0.9, alpha=0.8)
    ax.set_xlabel("to frame b")
    ax.set_ylabel("from frame a")
    ax.set_title(f"P(a -> b), {pool} frame(s) per pixel, cyan: session boundaries",
                 fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, label="mean transition probability")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def pose_png(translation: np.ndarray, rotation: np.ndarray, valid: np.ndarray, sessions,
             attrs: dict, fps: float, out) -> Path:
    """Head pose over time, session by session: translation (mm) and rotation (degrees)
    from the reference pose, frames without a pose marked.

    Parameters
    ----------
    translation, rotation : (F, 3) float
    valid : (F,) bool
    sessions : list of dict
    attrs : dict
        Attributes of the ``pose`` group (``enabled``, ``summary``).
    fps : float
    out : path-like
    """
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(12, 5.6), sharex=True)
    n = len(translation)
    t = np.arange(n) / fps
    colours = ("tab:red", "tab:green", "tab:blue")
    for j, name in enumerate("xyz"):
        ax1.plot(t, translation[:, j], lw=0.8, color=colours[j], label=name)
    for j, name in enumerate(("yaw", "pitch", "roll")):
        ax2.plot(t, rotation[:, j], lw=0.8, color=colours[j], label=name)
    for s in sessions[1:]:
        for ax in (ax1, ax2):
            ax.axvline(s["frame_start"] / fps, color="0.6", lw=0.6, ls=":")
    bad = np.flatnonzero(~np.asarray(valid, bool))
    if len(bad):
        ax1.plot(t[bad], translation[bad, 0], "kx", ms=5, label="no pose")
    summary = attrs.get("summary", {})
    if attrs.get("enabled", False) and "motion_mm" in summary:
        m, st = summary["motion_mm"], summary["step_mm"]
        title = (f"head motion removed: median {m['median']:.2f} mm, max {m['max']:.2f} mm "
                 f"(rigid points' mean displacement); frame to frame median {st['median']:.3f}"
                 f" mm; {summary['n_invalid']} frame(s) without a pose")
    else:
        title = "head stabilisation off: frames used as captured"
    ax1.set_title(title, fontsize=9)
    ax1.set_ylabel("translation (mm)")
    ax2.set_ylabel("rotation (degrees)")
    ax2.set_xlabel("corpus time (s); dotted: session boundaries")
    ax1.legend(fontsize=8, ncol=4, loc="upper right")
    ax2.legend(fontsize=8, ncol=3, loc="upper right")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out
