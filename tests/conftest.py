"""Shared fixtures: small generated capture sessions written with the real formats."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from vss_core.exr import write_depth, write_texture
from vss_core.labels import write_htk_lab, write_textgrid

DEPTH = (12, 10)
TEXTURE = (16, 14)


def default_timings(n_frames: int, fps: float):
    """Phone timings covering n_frames: sil, then HH AH L OW repeated, then sil."""
    dur = n_frames / fps
    phones = ["h", "ʌ", "l", "əʊ", "w", "ɜː", "l", "d"]
    edges = np.linspace(0.1 * dur, 0.9 * dur, len(phones) + 1)
    t = [(0.0, float(edges[0]), "sil")]
    t += [(float(a), float(b), p) for a, b, p in zip(edges[:-1], edges[1:], phones)]
    t.append((float(edges[-1]), dur, "sil"))
    return t


def make_session(root: Path, name: str, n_frames: int = 10, fps: float = 25.0, *,
                 seed: int = 0, depth_shape=DEPTH, texture_shape=TEXTURE, label_format="TextGrid",
                 phone_set="arpabet", timings=None, half_depth=False, float_texture=False):
    """Write a capture session of random frames; returns (folder, depth, texture)."""
    rng = np.random.default_rng(seed)
    folder = root / name
    (folder / "depth").mkdir(parents=True)
    (folder / "texture").mkdir()
    (folder / "session.json").write_text(json.dumps({"fps": fps, "speaker": "test",
                                                     "phone_set": phone_set}))
    depth = (500 + 50 * rng.random((n_frames, *depth_shape))).astype(np.float32)
    depth[:, 0, :3] = np.nan
    if half_depth:
        depth = depth.astype(np.float16).astype(np.float32)
    texture = rng.random((n_frames, *texture_shape, 3)).astype(np.float32)
    if not float_texture:
        texture = texture.astype(np.float16)
    for n in range(n_frames):
        write_depth(folder / "depth" / f"{n:04d}.exr", depth[n], half=half_depth)
        write_texture(folder / "texture" / f"{n:04d}.exr", texture[n], half=not float_texture)
    timings = default_timings(n_frames, fps) if timings is None else timings
    if label_format == "TextGrid":
        write_textgrid(folder / "phones.TextGrid", timings, phone_set, duration=n_frames / fps)
    else:
        write_htk_lab(folder / "phones.lab", timings, phone_set)
    return folder, depth, texture


def tree_digest(path: Path) -> dict[str, str]:
    """sha256 of every file under path (relative path -> digest)."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture
def session_factory(tmp_path):
    root = tmp_path / "captures"
    root.mkdir()

    def factory(name, **kw):
        return make_session(root, name, **kw)

    factory.root = root
    return factory
