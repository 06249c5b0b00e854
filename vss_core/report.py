"""Plain-text summaries of a corpus, for the terminal and for build reports."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from .phones import inventory

__all__ = ["corpus_summary", "store_bytes"]


def store_bytes(path) -> int:
    """Bytes on disk of every file under ``path``."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def corpus_summary(ds, path=None) -> str:
    """A few lines describing a corpus dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        As returned by :func:`vss_core.corpus.open_corpus`.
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
