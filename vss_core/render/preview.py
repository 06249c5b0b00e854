"""Pictures of corpus frames: shaded depth surfaces and textures on a contact sheet."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["shade_depth", "to_display", "contact_sheet"]


def shade_depth(depth: np.ndarray, light=(-0.4, -0.5, 1.0)) -> np.ndarray:
    """Lambert-shade a depth map as seen from the camera.

    Parameters
    ----------
    depth : (H, W) float
        Millimetres from the camera, NaN where there is no surface.
    light : (3,) float
        Direction towards the light (x right, y down, z towards the camera).

    Returns
    -------
    (H, W) float32
        Brightness in 0..1, NaN where there is no surface.
    """
    d = np.asarray(depth, dtype=np.float32)
    fill = np.where(np.isfinite(d), d, np.nanmax(d) if np.isfinite(d).any() else 0.0)
    gy, gx = np.gradient(fill)
    # surface z = -depth (towards the camera); normal ~ (dz/dx, dz/dy, -1) flipped
    n = np.stack([gx, gy, -np.ones_like(gx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    ldir = np.asarray(light, dtype=np.float32)
    ldir = ldir / np.linalg.norm(ldir)
    shade = np.clip(-(n @ ldir), 0.0, 1.0) * 0.85 + 0.15
    shade[~np.isfinite(d)] = np.nan
    return shade.astype(np.float32)


def to_display(texture: np.ndarray) -> np.ndarray:
    """Linear RGB (TH, TW, 3) -> sRGB-encoded float32 in 0..1 for display."""
    t = np.clip(np.asarray(texture, dtype=np.float32), 0.0, 1.0)
    return np.where(t <= 0.0031308, 12.92 * t, 1.055 * np.power(t, 1 / 2.4) - 0.055)


def contact_sheet(ds, out, n: int = 8, frames=None) -> Path:
    """Write a PNG of ``n`` frames: shaded depth above texture, labelled.

    Parameters
    ----------
    ds : xarray.Dataset
        A corpus (see :func:`vss_core.corpus.store.open_corpus`).
    out : path-like
        PNG file to write.
    n : int
        Frames to show (evenly spaced over the non-silent frames).
    frames : sequence of int, optional
        Explicit frame indices instead.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    total = int(ds.sizes["frame"])
    if frames is None:
        phones = ds["phone"].values
        speech = np.flatnonzero(phones != "sil")
        pool = speech if speech.size >= n else np.arange(total)
        frames = pool[np.linspace(0, pool.size - 1, min(n, pool.size)).round().astype(int)]
    frames = [int(f) for f in frames]
    cmap = matplotlib.colormaps["gray"].with_extremes(bad=(0.15, 0.2, 0.35))
    fig, axes = plt.subplots(2, len(frames), figsize=(2.2 * len(frames), 4.8), squeeze=False)
    for col, f in enumerate(frames):
        d = ds["depth"][f].values
        t = ds["texture"][f].values
        axes[0, col].imshow(shade_depth(d), cmap=cmap, vmin=0, vmax=1)
        axes[1, col].imshow(to_display(t))
        s = ds["session"].values[f]
        axes[0, col].set_title(f"/{ds['phone'].values[f]}/  {s}:{int(ds['source_frame'][f])}",
                               fontsize=8)
        for ax in axes[:, col]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("depth (shaded)")
    axes[1, 0].set_ylabel("texture")
    fig.suptitle(f"corpus frames ({total} frames, {len(ds.attrs['sessions'])} sessions)",
                 fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
