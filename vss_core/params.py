"""Frozen parameter objects, validated at construction.

Each has ``to_dict()`` (stored in zarr attributes so every artefact says how it was
made) and ``from_dict()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

__all__ = ["IngestParams"]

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
        Chosen by ``bench/bench_ingest.py --chunks`` (see README).
    texture_dtype : {"float16", "float32"}
        Stored texture precision.  float16 holds HALF EXR input exactly and halves
        the store; FLOAT input is rounded to the nearest half.
    codec : {"zstd", "blosc-lz4", "none"}
        Compression of frame chunks.
    clevel : int
        Compression level of the codec.
    """

    frames_per_chunk: int = 8
    texture_dtype: str = "float16"
    codec: str = "zstd"
    clevel: int = 1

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
