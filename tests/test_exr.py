"""Synthesised EXR frames: every lossless compression round-trips bit for bit and is
what an independent reader (OpenEXR's own ``exrheader``, OpenImageIO's ``oiiotool``)
sees and decodes."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from vss_core.capture.exr import FRAME_COMPRESSIONS, read_frame, write_frame

_NAMES = {"none": "none", "rle": "run-length encoding", "zips": "zip, individual scanlines",
          "zip": "zip, multi-scanline blocks", "piz": "piz"}


def _frame(seed: int = 0):
    rng = np.random.default_rng(seed)
    depth = (600 + 20 * rng.random((40, 50))).astype(np.float32)
    depth[:3, :7] = np.nan  # holes stay holes
    texture = rng.random((64, 80, 3)).astype(np.float16)
    return depth, texture


@pytest.mark.parametrize("name", sorted(FRAME_COMPRESSIONS))
def test_every_frame_compression_round_trips_exactly(tmp_path, name):
    depth, texture = _frame()
    path = tmp_path / f"{name}.exr"
    write_frame(path, depth, texture, compression=name)
    d, t = read_frame(path, np.float16)
    np.testing.assert_array_equal(d, depth)  # NaN where NaN, all else bit-equal
    np.testing.assert_array_equal(t, texture)


@pytest.mark.skipif(shutil.which("exrheader") is None or shutil.which("oiiotool") is None,
                    reason="exrheader/oiiotool (Debian openexr, openimageio-tools) missing")
@pytest.mark.parametrize("name", sorted(FRAME_COMPRESSIONS))
def test_independent_readers_see_the_compression_and_the_pixels(tmp_path, name):
    depth, texture = _frame(1)
    path = tmp_path / f"{name}.exr"
    write_frame(path, depth, texture, compression=name)
    head = subprocess.run(["exrheader", str(path)], capture_output=True, text=True, check=True)
    found = re.findall(r"compression \(type compression\): (.+)", head.stdout)
    assert found == [_NAMES[name]] * 2, head.stdout  # both parts
    stats = subprocess.run(["oiiotool", "-a", "--stats", str(path)], capture_output=True,
                           text=True, check=True).stdout
    parts = stats.split(" subimage  1:")
    assert len(parts) == 2, stats
    nums = [[float(v) for v in re.search(rf"Stats {k}: ([\d. ]+)\(float\)", part)
             .group(1).split()] for part in parts for k in ("Min", "Max", "Avg")]
    want = [[np.nanmin(depth)], [np.nanmax(depth)], [np.nanmean(depth, dtype=np.float64)]]
    tex = texture.astype(np.float64).reshape(-1, 3)
    want += [list(tex.min(axis=0)), list(tex.max(axis=0)), list(tex.mean(axis=0))]
    for got, exp in zip(nums, want):
        np.testing.assert_allclose(got, exp, rtol=1e-5, atol=1e-6)
    assert re.search(r"NanCount: (\d+)", parts[0]).group(1) == str(int(np.isnan(depth).sum()))


def test_an_unknown_compression_is_refused_with_the_choices(tmp_path):
    depth, texture = _frame()
    with pytest.raises(ValueError, match=r"'lzw'.*\['none', 'piz', 'rle', 'zip', 'zips'\]"):
        write_frame(tmp_path / "x.exr", depth, texture, compression="lzw")
