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


def test_zip_files_are_written_at_the_fast_level_and_read_as_any_zip(tmp_path):
    """ZIP at zlib level 1 (the module sets OpenEXR's process-wide default, which its
    Python API cannot): the level is in effect -- the same smooth frame written at
    OpenEXR's default level 4 is smaller -- and both files hold the same pixels."""
    import ctypes

    import OpenEXR

    from vss_core.capture import exr

    assert exr.ZIP_LEVEL_SET and exr.ZIP_LEVEL == 1
    level = ctypes.c_int(-9)
    ctypes.CDLL(OpenEXR.__file__).exr_get_default_zip_compression_level(ctypes.byref(level))
    assert level.value == exr.ZIP_LEVEL
    yy, xx = np.mgrid[0:128, 0:160] / 40.0
    texture = np.stack([np.sin(xx + yy), np.cos(xx * yy / 3), 0.5 + 0.0 * xx], -1) \
        .astype(np.float16)
    depth = (600 + 10 * np.sin(yy[::2, ::2] * 3)).astype(np.float32)
    sizes = {}
    try:
        for lv in (4, exr.ZIP_LEVEL):
            assert exr._set_zip_level(lv)
            path = tmp_path / f"level{lv}.exr"
            write_frame(path, depth, texture, compression="zip")
            sizes[lv] = path.stat().st_size
            d, t = read_frame(path, np.float16)
            np.testing.assert_array_equal(d, depth)
            np.testing.assert_array_equal(t, texture)
    finally:
        exr._set_zip_level(exr.ZIP_LEVEL)
    assert sizes[exr.ZIP_LEVEL] > sizes[4], sizes


def test_half_planes_is_numpys_cast_bit_for_bit():
    """The compiled float32 -> float16 conversion against numpy's cast (the oracle):
    random bit patterns of every kind (normal, subnormal, overflow, inf, NaN payloads)
    and every rounding case at every exponent around half's range."""
    from vss_core.capture.exr import half_planes

    rng = np.random.default_rng(0)
    patterns = [rng.integers(0, 2 ** 32, size=3 * 200_000, dtype=np.uint64)]
    exps = np.arange(0x30000000, 0x48100000, 0x00100000, dtype=np.uint64)
    mants = np.array([0, 1, 0x7FF, 0x800, 0xFFF, 0x1000, 0x1001, 0x2000, 0x3000, 0x3FFF,
                      0x7FEFFF, 0x7FF000, 0x7FFFFF], dtype=np.uint64)
    edge = (exps[:, None] | mants[None, :]).ravel()
    patterns += [edge, edge | 0x80000000, np.array([0x7F800000, 0xFF800000, 0x7FC00000,
                                                    0x7F800001, 0, 0x80000000], np.uint64)]
    bits = np.concatenate(patterns).astype(np.uint32)
    bits = np.resize(bits, (len(bits) + 2) // 3 * 3)
    x = bits.view(np.float32).reshape(-1, 1, 3)  # (N, 1, 3): above the kernel's size
    with np.errstate(all="ignore"):
        want = np.moveaxis(x.astype(np.float16), -1, 0)
    got = half_planes(x)
    assert got.shape == want.shape and got.flags.c_contiguous
    np.testing.assert_array_equal(got.view(np.uint16), want.view(np.uint16))
    small = rng.random((5, 7, 3)).astype(np.float32)  # numpy's own cast below the size
    np.testing.assert_array_equal(half_planes(small), np.moveaxis(small.astype(np.float16),
                                                                  -1, 0))
