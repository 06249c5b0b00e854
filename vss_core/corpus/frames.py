"""Reading corpus frames in playback order: one zarr chunk at a time, or only the
frames wanted from a chunk (:meth:`FrameFetcher.read_frames`)."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from ..errors import CorpusIntegrityError
from .blocks import Unsupported, decode_range
from .store import open_verified

__all__ = ["FrameFetcher"]


class FrameFetcher:
    """Read corpus frames in playback order, one zarr chunk at a time.

    Consecutive output frames mostly come from the same chunk; a few recent chunks
    are kept, so memory is bounded by ``cache`` chunks whatever the corpus size.

    Parameters
    ----------
    corpus : path-like
    cache : int
        Chunks kept.
    """

    def __init__(self, corpus, cache: int = 3):
        root = open_verified(corpus)  # missing or damaged chunks raise, never read as zeros
        self.depth, self.texture = root["depth"], root["texture"]
        self.chunk = int(self.depth.chunks[0])
        self._cache: OrderedDict = OrderedDict()
        self._size = cache
        self._partial = {name: _blosc_only(arr) and int(arr.chunks[0]) == self.chunk
                         for name, arr in (("depth", self.depth), ("texture", self.texture))}

    def __call__(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(H, W) float32`` and texture ``(TH, TW, 3)`` of corpus frame ``f``."""
        c = int(f) // self.chunk
        if c not in self._cache:
            self._cache[c] = self.read_chunk(c)
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        self._cache.move_to_end(c)
        d, t = self._cache[c]
        k = int(f) - c * self.chunk
        return d[k], t[k]

    def read_chunk(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(n, H, W) float32`` and texture ``(n, TH, TW, 3)`` of frame chunk ``c``
        (frames ``c * chunk`` on), read now (not cached; safe from several threads)."""
        lo = int(c) * self.chunk
        hi = min(lo + self.chunk, self.depth.shape[0])
        return self.depth[lo:hi], self.texture[lo:hi]

    def read_frames(self, c: int, offsets) -> tuple[np.ndarray, np.ndarray]:
        """Depth ``(k, H, W) float32`` and texture ``(k, TH, TW, 3)`` of the frames
        ``c * chunk + offsets`` of chunk ``c``, read now (safe from several threads).

        A Blosc chunk is mapped into memory and CRC-checked whole, but only the blocks
        that hold these frames are decoded (:mod:`vss_core.corpus.blocks`); a chunk of
        another codec is decoded whole.
        """
        ks = [int(k) for k in offsets]
        lo = int(c) * self.chunk
        n = min(self.chunk, self.depth.shape[0] - lo)
        if any(k < 0 or k >= n for k in ks):
            raise IndexError(f"read_frames: offsets {ks} of chunk {c}; it holds {n} frames")
        return (self._frames("depth", self.depth, int(c), ks),
                self._frames("texture", self.texture, int(c), ks))

    def _frames(self, name: str, arr, c: int, ks: list) -> np.ndarray:
        lo = c * self.chunk
        if not self._partial[name]:
            return arr[lo:lo + self.chunk][ks]
        from zarr.core.buffer import default_buffer_prototype

        key = f"{arr.store_path.path}/{arr.metadata.encode_chunk_key((c,) + (0,) * (arr.ndim - 1))}"
        store = arr.store_path.store
        buf = store.get_mapped(key) if hasattr(store, "get_mapped") else \
            store.get_sync(key, prototype=default_buffer_prototype())
        shape = tuple(arr.shape[1:])
        out = np.empty((len(ks), *shape), arr.dtype)
        if buf is None:  # never written (the integrity manifest says so): fill value
            out[...] = arr.metadata.fill_value
            return out
        raw = buf.as_numpy_array()
        step = int(np.prod(shape)) * arr.dtype.itemsize
        disk = arr.dtype.newbyteorder("<")
        where = f"{store.root}/{key}"
        try:
            for i, k in enumerate(ks):
                out[i] = decode_range(raw, k * step, (k + 1) * step, name=where
                                      ).view(disk).reshape(shape)
        except Unsupported:
            return arr[lo:lo + self.chunk][ks]
        except CorpusIntegrityError as err:
            raise CorpusIntegrityError(f"{err}; run 'vss verify' and re-ingest the sessions "
                                       "it names") from None
        except ValueError as err:  # a chunk shorter than its frames (not in the manifest)
            raise CorpusIntegrityError(f"{where}: {err}; expected {self.chunk} frames of "
                                       f"{step} bytes; run 'vss verify'") from None
        return out


def _blosc_only(arr) -> bool:
    """Whether ``arr``'s chunks are exactly little-endian bytes compressed by Blosc (the
    layout :func:`vss_core.corpus.blocks.decode_range` reads in parts)."""
    from zarr.codecs import BloscCodec, BytesCodec

    codecs = tuple(arr.metadata.codecs) if hasattr(arr.metadata, "codecs") else ()
    return (len(codecs) == 2 and isinstance(codecs[0], BytesCodec)
            and str(getattr(codecs[0].endian, "value", codecs[0].endian)) in ("little", "None")
            and isinstance(codecs[1], BloscCodec)
            and tuple(arr.chunks[1:]) == tuple(arr.shape[1:]))
