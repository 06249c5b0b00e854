"""Reading corpus frames in playback order, one zarr chunk at a time."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .integrity import open_verified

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
