"""Decoding a byte range of a Blosc-compressed zarr chunk without decoding the chunk.

A corpus stores 16 frames per zarr chunk, compressed with Blosc (LZ4, byte shuffle).
Synthesis plays a few frames of each chunk it touches, and decoding whole chunks was
most of its reading time.  A Blosc buffer is a sequence of independently compressed
*blocks* (256 KiB for the texture, so one 512x512 RGB float16 frame is six blocks): the
frames wanted are decoded from their blocks alone.

The Blosc format (version 2, as c-blosc 1.x writes it)::

    header   16 bytes: version, versionlz, flags, typesize, nbytes, blocksize, cbytes
                       (uint8 x 4, then little-endian uint32 x 3)
    bstarts  int32 per block: where each block starts in the buffer
    block    per *stream* (``typesize`` streams when the block is split, else one):
             int32 compressed size, then the LZ4 data (stored raw when the size
             equals the stream's length); the streams concatenated are the block,
             byte-shuffled when flags bit 0 is set

Flags bit 1 marks a buffer stored uncompressed after the header; bit 4 a buffer whose
blocks are not split; the last block (when ``nbytes`` is not a multiple of the block
size) is never split.  Anything else (another compressor, bit-shuffle, a format from
another Blosc version) raises :class:`Unsupported`, and the caller decodes the chunk
whole; a buffer that does not decode to the sizes its header promises raises
:class:`~vss_core.errors.CorpusIntegrityError`.  Chunks are CRC-checked before they
get here (:class:`vss_core.corpus.integrity.VerifiedStore`).
"""

from __future__ import annotations

import numpy as np

from ..errors import CorpusIntegrityError

__all__ = ["Unsupported", "decode_range"]

_HEADER = 16
_VERSION = 2
_SHUFFLE, _MEMCPYED, _BITSHUFFLE, _RESERVED, _DONT_SPLIT = 0x01, 0x02, 0x04, 0x08, 0x10
_LZ4 = 1  # the compressor enumeration in flags bits 5-7
_MAX_SPLITS, _MIN_BUFFERSIZE = 16, 128


class Unsupported(Exception):
    """A Blosc buffer this module does not decode in parts (decode it whole)."""


def _u32(buf: np.ndarray, at: int) -> int:
    return int(buf[at:at + 4].view("<u4")[0])


def _block(buf: np.ndarray, j: int, size: int, split: bool, typesize: int,
           shuffled: bool, name: str) -> np.ndarray:
    """Block ``j`` (``size`` bytes once decoded) of the buffer, as uint8."""
    import lz4.block

    at = _u32(buf, _HEADER + 4 * j)
    streams = typesize if split else 1
    length = size // streams
    parts = []
    for _ in range(streams):
        if at + 4 > len(buf):
            raise CorpusIntegrityError(f"{name}: Blosc block {j} runs past the buffer")
        cbytes = _u32(buf, at)
        at += 4
        if at + cbytes > len(buf):
            raise CorpusIntegrityError(f"{name}: Blosc block {j} runs past the buffer")
        data = buf[at:at + cbytes]
        if cbytes == length:
            parts.append(data)
        else:
            try:
                out = lz4.block.decompress(data.tobytes(), uncompressed_size=length)
            except lz4.block.LZ4BlockError as err:
                raise CorpusIntegrityError(f"{name}: Blosc block {j} does not decode "
                                           f"({err})") from None
            if len(out) != length:
                raise CorpusIntegrityError(f"{name}: Blosc block {j} decodes to {len(out)} "
                                           f"bytes; expected {length}")
            parts.append(np.frombuffer(out, np.uint8))
        at += cbytes
    block = parts[0] if streams == 1 else np.concatenate(parts)
    if shuffled and typesize > 1:
        n = size // typesize  # whole elements; trailing bytes are stored as they are
        out = np.empty(size, np.uint8)
        planes = out[:n * typesize].reshape(n, typesize)
        for b in range(typesize):  # byte b of every element (8x faster than a transpose)
            planes[:, b] = block[b * n:(b + 1) * n]
        out[n * typesize:] = block[n * typesize:]
        return out
    return block


def decode_range(buf, start: int, stop: int, *, name: str = "chunk") -> np.ndarray:
    """Bytes ``start:stop`` of the decoded buffer, decoding only the blocks that hold them.

    Parameters
    ----------
    buf : bytes-like or (n,) uint8
        One Blosc buffer (a zarr chunk compressed by ``BloscCodec``).
    start, stop : int
        Byte range of the decoded data, ``0 <= start <= stop <= nbytes``.
    name : str
        What the buffer is (a chunk file), for error messages.

    Returns
    -------
    (stop - start,) uint8

    Raises
    ------
    Unsupported
        A buffer of another compressor, bit-shuffled or of another format version.
    CorpusIntegrityError
        A buffer whose blocks do not decode to the sizes its header gives.
    """
    buf = np.frombuffer(buf, np.uint8) if not isinstance(buf, np.ndarray) else buf
    if len(buf) < _HEADER:
        raise CorpusIntegrityError(f"{name}: {len(buf)} bytes is shorter than a Blosc header")
    version, flags, typesize = int(buf[0]), int(buf[2]), int(buf[3])
    nbytes, blocksize, cbytes = _u32(buf, 4), _u32(buf, 8), _u32(buf, 12)
    if version != _VERSION or flags & (_BITSHUFFLE | _RESERVED) or (
            not flags & _MEMCPYED and flags >> 5 != _LZ4):
        raise Unsupported(f"{name}: Blosc version {version}, flags {flags:#04x}")
    if cbytes != len(buf):
        raise CorpusIntegrityError(f"{name}: Blosc header says {cbytes} bytes; the buffer "
                                   f"has {len(buf)}")
    if not 0 <= start <= stop <= nbytes:
        raise ValueError(f"decode_range: bytes {start}:{stop} of a {nbytes}-byte buffer")
    if flags & _MEMCPYED:
        if cbytes != nbytes + _HEADER:
            raise CorpusIntegrityError(f"{name}: uncompressed Blosc buffer of {cbytes} bytes "
                                       f"holds {nbytes}")
        return buf[_HEADER + start:_HEADER + stop]
    if blocksize <= 0 or typesize <= 0:
        raise CorpusIntegrityError(f"{name}: Blosc block size {blocksize}, type size "
                                   f"{typesize}")
    nblocks = -(-nbytes // blocksize)
    if _HEADER + 4 * nblocks > len(buf):
        raise CorpusIntegrityError(f"{name}: Blosc buffer too short for its {nblocks} blocks")
    if start == stop:
        return np.empty(0, np.uint8)
    first, last = start // blocksize, (stop - 1) // blocksize
    pieces = []
    for j in range(first, last + 1):
        size = min(blocksize, nbytes - j * blocksize)
        leftover = size < blocksize
        split = (not flags & _DONT_SPLIT and typesize <= _MAX_SPLITS
                 and blocksize // typesize >= _MIN_BUFFERSIZE and not leftover)
        pieces.append(_block(buf, j, size, split, typesize, bool(flags & _SHUFFLE), name))
    whole = pieces[0] if len(pieces) == 1 else np.concatenate(pieces)
    lo = start - first * blocksize
    return whole[lo:lo + (stop - start)]
