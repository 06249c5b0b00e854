"""Frozen parameter objects, validated at construction.

Each has ``to_dict()`` (stored in zarr attributes so every artefact says how it was
made) and ``from_dict()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

__all__ = ["IngestParams", "WaveletParams", "PCAParams", "TransitionParams", "GraphParams"]

_CODECS = ("zstd", "blosc-lz4", "none")


class _Params:
    def to_dict(self) -> dict:
        """JSON-serialisable dict of the fields (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict):
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown parameter(s) {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True)
class IngestParams(_Params):
    """How frames are laid out in the corpus store.

    Attributes
    ----------
    frames_per_chunk : int
        Frames per zarr chunk along the frame axis (a chunk spans whole frames).
        16 measured best for both ingest and read throughput
        (``bench/bench_ingest.py --parts chunks``, see README).
    texture_dtype : {"float16", "float32"}
        Stored texture precision.  float16 holds HALF EXR input exactly and halves
        the store; FLOAT input is rounded to the nearest half.
    codec : {"zstd", "blosc-lz4", "none"}
        Compression of frame chunks.  Blosc LZ4 with byte shuffle gave the smallest
        store and reads twice as fast as zstd (the build reads the frames several
        times).
    clevel : int
        Compression level of the codec.
    """

    frames_per_chunk: int = 16
    texture_dtype: str = "float16"
    codec: str = "blosc-lz4"
    clevel: int = 5

    def __post_init__(self):
        if not isinstance(self.frames_per_chunk, int) or self.frames_per_chunk < 1:
            raise ValueError(f"frames_per_chunk is {self.frames_per_chunk!r}; expected an "
                             "integer >= 1")
        if self.texture_dtype not in ("float16", "float32"):
            raise ValueError(f"texture_dtype is {self.texture_dtype!r}; expected 'float16' or "
                             "'float32'")
        if self.codec not in _CODECS:
            raise ValueError(f"codec is {self.codec!r}; expected one of {_CODECS}")
        if not isinstance(self.clevel, int) or not 0 <= self.clevel <= 22:
            raise ValueError(f"clevel is {self.clevel!r}; expected an integer 0..22")


@dataclass(frozen=True)
class WaveletParams(_Params):
    """The wavelet decomposition and denoising of every frame.

    Attributes
    ----------
    depth_levels, texture_levels : int or None
        Haar levels (``None``: as many as the size allows without padding; 200x200
        depth allows 3).  Texture defaults to 6 levels (512 -> 8x8 approximation):
        the coarser levels 7..9 hold 1..16 coefficients per channel and add nothing
        a PCA of the 8x8 approximation does not see.
    median_levels : int
        How many of the finest levels get the 3x3x3 median filter (the paper: the
        highest-frequency level only).
    """

    depth_levels: int | None = None
    texture_levels: int | None = 6
    median_levels: int = 1

    def __post_init__(self):
        for name in ("depth_levels", "texture_levels"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 0):
                raise ValueError(f"{name} is {v!r}; expected None or an integer >= 0")
        if not isinstance(self.median_levels, int) or self.median_levels < 0:
            raise ValueError(f"median_levels is {self.median_levels!r}; expected an integer >= 0")


@dataclass(frozen=True)
class PCAParams(_Params):
    """Hierarchical streaming PCA and the global choice of the similarity basis.

    Attributes
    ----------
    n_components : int
        Components of the similarity basis chosen across all levels (paper: 10).
    per_level : int
        Components kept per level (and modality) before the global choice.
    oversample : int
        Extra random directions of the randomized SVD.
    power_iterations : int
        Extra covariance products of the randomized subspace iteration (one pass
        over the frames each); 0 already weighs the spectrum by S^2.
    depth_weight, texture_weight : float
        Share of the similarity each modality gets.  Each modality's coefficients are
        scaled so that its total variance equals its weight: geometry (mm) and texture
        (0..1) have no common unit, so by default (1, 1) each contributes half of the
        variance, whatever the units.
    seed : int
        Seed of the random test matrices.
    """

    n_components: int = 10
    per_level: int = 10
    oversample: int = 10
    power_iterations: int = 0
    depth_weight: float = 1.0
    texture_weight: float = 1.0
    seed: int = 0

    def __post_init__(self):
        for name in ("n_components", "per_level"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} is {v!r}; expected an integer >= 1")
        for name in ("oversample", "power_iterations", "seed"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} is {v!r}; expected an integer >= 0")
        for name in ("depth_weight", "texture_weight"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or v < 0:
                raise ValueError(f"{name} is {v!r}; expected a number >= 0")
        if self.depth_weight + self.texture_weight <= 0:
            raise ValueError("depth_weight + texture_weight must be > 0")


@dataclass(frozen=True)
class TransitionParams(_Params):
    """The frame-to-frame transition matrix.

    Attributes
    ----------
    sigma_scale : float
        sigma = sigma_scale x mean pairwise distance (paper: half, 0.5).
    diagonal_taps : tuple of float
        Weights of the diagonal filter over frame offsets -1, 0, +1 (the paper's
        3-frame window; binomial by default).  Taps that would leave a session are
        dropped and the rest renormalised.
    block : int
        Rows and columns per block (and zarr chunk) of the F x F matrix.
    """

    sigma_scale: float = 0.5
    diagonal_taps: tuple = (0.25, 0.5, 0.25)
    block: int = 2048

    def __post_init__(self):
        if not self.sigma_scale > 0:
            raise ValueError(f"sigma_scale is {self.sigma_scale!r}; expected > 0")
        taps = tuple(float(t) for t in self.diagonal_taps)
        if len(taps) % 2 != 1 or any(t < 0 for t in taps) or sum(taps) <= 0:
            raise ValueError(f"diagonal_taps is {self.diagonal_taps!r}; expected an odd number "
                             "of non-negative weights")
        object.__setattr__(self, "diagonal_taps", taps)
        if not isinstance(self.block, int) or self.block < 16:
            raise ValueError(f"block is {self.block!r}; expected an integer >= 16")


@dataclass(frozen=True)
class GraphParams(_Params):
    """The dynamic-phoneme unit graph.

    Attributes
    ----------
    min_prob : float
        Edges whose best stitch has a lower transition probability are pruned
        (playing on, P = 1, is always kept).  With sigma = half the mean distance,
        P = 0.1 is a distance of 1.15 times the mean.
    phonotactic : bool
        Prune edges between classes that never follow each other in English, as
        observed in the CMU dictionary (within words, and any word-final class
        before any word-initial class); silence may precede or follow anything.
    within_state : bool
        Prune edges between two units of the same class (except playing on).
    block_units : int
        Units whose rows of the transition matrix are read per task.
    """

    min_prob: float = 0.1
    phonotactic: bool = True
    within_state: bool = True
    block_units: int = 64

    def __post_init__(self):
        if not 0.0 <= self.min_prob < 1.0:
            raise ValueError(f"min_prob is {self.min_prob!r}; expected 0 <= min_prob < 1")
        if not isinstance(self.block_units, int) or self.block_units < 1:
            raise ValueError(f"block_units is {self.block_units!r}; expected an integer >= 1")
