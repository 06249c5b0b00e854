"""Partial decoding of Blosc chunks against numcodecs' whole decode, damaged buffers,
and frame reads against zarr's own on real corpora (Blosc and another codec)."""

from __future__ import annotations

import numpy as np
import pytest
from numcodecs import Blosc

from vss_core.corpus.blocks import Unsupported, decode_range
from vss_core.corpus.frames import FrameFetcher
from vss_core.errors import CorpusIntegrityError
from vss_core.params import IngestParams
from vss_core.rig.capture import write_direct_corpus
from vss_core.rig.params import RigParams


def _contents(kind: str, n: int, dtype: str, rng) -> np.ndarray:
    if kind == "noise":
        return rng.random(n).astype(dtype)
    if kind == "zeros":
        return np.zeros(n, dtype)
    return np.cumsum(rng.random(n) * 1e-3).astype(dtype) if dtype != "u1" else \
        (np.arange(n) // 7).astype(dtype)


@pytest.mark.parametrize("dtype", ["<f2", "<f4", "u1", "<f8"])
@pytest.mark.parametrize("shuffle", [Blosc.NOSHUFFLE, Blosc.SHUFFLE])
@pytest.mark.parametrize("clevel,blocksize", [(0, 0), (1, 0), (5, 0), (9, 0), (5, 1 << 14)])
def test_ranges_equal_numcodecs_whole_decode(dtype, shuffle, clevel, blocksize):
    rng = np.random.default_rng(7)
    for n in (3, 100, 70_001, 3 * 65_536 + 17):  # with and without a leftover block
        for kind in ("noise", "zeros", "smooth"):
            a = _contents(kind, n, dtype, rng)
            enc = Blosc("lz4", clevel, shuffle, blocksize).encode(a)
            whole = np.frombuffer(Blosc().decode(enc), np.uint8)
            size = len(whole)
            assert size == a.nbytes
            cuts = [(0, size), (size // 3, size // 2), (size - 1, size), (1, 1)]
            cuts += [tuple(sorted(rng.integers(0, size + 1, 2))) for _ in range(6)]
            for lo, hi in cuts:
                got = decode_range(enc, int(lo), int(hi))
                np.testing.assert_array_equal(got, whole[lo:hi])


def test_other_codecs_are_unsupported_and_damage_is_an_integrity_error():
    a = np.cumsum(np.random.default_rng(0).random(200_000)).astype("<f4")
    for codec in (Blosc("zstd", 5, Blosc.SHUFFLE), Blosc("lz4", 5, Blosc.BITSHUFFLE)):
        with pytest.raises(Unsupported):
            decode_range(codec.encode(a), 0, 16)
    good = bytearray(Blosc("lz4", 5, Blosc.SHUFFLE).encode(a))
    with pytest.raises(CorpusIntegrityError, match="chunk.bin: Blosc header says"):
        decode_range(bytes(good[:-100]), 0, 16, name="chunk.bin")
    with pytest.raises(CorpusIntegrityError, match="shorter than a Blosc header"):
        decode_range(bytes(good[:10]), 0, 4)
    bad = bytearray(good)
    start = int(np.frombuffer(bytes(bad[16:20]), "<u4")[0])
    bad[start:start + 4] = (10**8).to_bytes(4, "little")  # a stream size past the end
    with pytest.raises(CorpusIntegrityError, match="runs past the buffer"):
        decode_range(bytes(bad), 0, 16)
    packed = bytearray(Blosc("lz4", 5, Blosc.SHUFFLE).encode(np.zeros(200_000, "<f4")))
    start = int(np.frombuffer(bytes(packed[16:20]), "<u4")[0])
    assert int(np.frombuffer(bytes(packed[start:start + 4]), "<u4")[0]) < 1000  # compressed
    packed[start + 4:start + 12] = b"\xff" * 8  # the LZ4 data itself: literals past the end
    with pytest.raises(CorpusIntegrityError, match="Blosc block 0"):
        decode_range(bytes(packed), 0, 16)
    with pytest.raises(ValueError, match="bytes 0:999999999"):
        decode_range(bytes(good), 0, 999_999_999)


@pytest.mark.parametrize("codec", ["blosc-lz4", "zstd"])
def test_read_frames_equals_zarr_on_a_corpus(tmp_path, codec):
    """40 frames in chunks of 16 (the last one partial): every chunk, frames in any
    order and repeated, equal the rows zarr decodes."""
    path = tmp_path / "c.zarr"
    write_direct_corpus(path, 40, seed=2, params=RigParams(depth_shape=(50, 50),
                                                          texture_shape=(64, 64)),
                        sentences_per_session=2, num_workers=1,
                        ingest_params=IngestParams(codec=codec))
    f = FrameFetcher(path)
    assert f._partial["texture"] is (codec == "blosc-lz4")
    for c, offsets in ((0, [0, 15, 3, 3]), (1, [7]), (2, [7, 0, 5])):
        d, t = f.read_chunk(c)
        d2, t2 = f.read_frames(c, offsets)
        assert d2.dtype == d.dtype and t2.dtype == t.dtype
        np.testing.assert_array_equal(d2, d[offsets])
        np.testing.assert_array_equal(t2, t[offsets])
    with pytest.raises(IndexError, match="chunk 2; it holds 8 frames"):
        f.read_frames(2, [8])


def test_read_frames_checks_the_whole_chunk_it_maps(tmp_path):
    """A byte flipped anywhere in a chunk file (its size unchanged) is damage, even in
    frames not asked for: the mapped chunk is CRC-checked whole before any decoding."""
    path = tmp_path / "c.zarr"
    write_direct_corpus(path, 20, seed=4, params=RigParams(depth_shape=(50, 50),
                                                          texture_shape=(64, 64)),
                        sentences_per_session=2, num_workers=1)
    chunk = path / "texture" / "c" / "0" / "0" / "0" / "0"
    data = bytearray(chunk.read_bytes())
    data[-5] ^= 0xFF  # in the last frame's blocks
    chunk.write_bytes(bytes(data))
    with pytest.raises(CorpusIntegrityError, match=r"texture/c/0/0/0/0: chunk file is damaged"):
        FrameFetcher(path).read_frames(0, [0])
