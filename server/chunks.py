"""The columnar block codec of the run store: a block of consecutive samples, each channel one blob.

A channel's float64 values are encoded losslessly, bit for bit (NaN payloads, +-inf and the sign of
zero included), in three steps:

1. **delta**: the values' 64-bit patterns as unsigned integers, each minus the one before (modulo
   2**64; the first is kept). A smooth signal's neighbours share their sign, exponent and top
   mantissa bits, so the high bytes of the differences are zeros; a constant channel is all zeros;
2. **byte shuffle** (blosc2's SIMD shuffle): byte 0 of every value, then byte 1, ...: the zero
   high bytes become long runs;
3. **LZ4** at level 5 (blosc2).

Decoding runs the steps backwards (LZ4, unshuffle, a cumulative sum modulo 2**64).

Why this codec (measured on this machine on the Fig. 2-5 runs, 12 channels: ``bench/README.md``):
LZ4 with the delta and shuffle stores 27.4 B a sample, encodes 4.3 M and decodes 7.8 M samples/s on
one core; zstd level 1 on the same filters stores 24.7 B but encodes 2.2 M and decodes 4.1 M samples/s,
too slow for the goals (2 M samples/s ingest through the writer, 600 k samples read in 60 ms). Without
the delta, zstd stores 32 B (over the 30 B goal). blosc2's own DELTA filter (an XOR against the
block's first value) stores 29.6 B; the subtraction from the previous value does better. Shuffling the
bytes in numpy instead of blosc2 costs more than the compression itself.

A block's blob is the channels' encoded arrays one after the other; ``sizes`` (stored with it) gives
each one's length, so a read of some channels decodes only those. Every encoded array is checked on
decoding (blosc2's header: its length and the decoded size), so a damaged block is an error, never data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["CODEC", "BLOCK_ROWS", "BlockError", "encode_block", "decode_channel", "codec_lib"]

#: The codec id stored with every block (a later codec gets a new id; reads dispatch on it).
CODEC = "d64-shuffle-lz4"
#: A block holds at most this many consecutive samples (512 KB a channel before compression).
BLOCK_ROWS = 65_536

_blosc2: Any = None


class BlockError(ValueError):
    """A stored block does not decode (damaged or of an unknown codec)."""


def codec_lib() -> Any:
    """The blosc2 module, imported on first use (its import takes a second or more)."""
    global _blosc2
    if _blosc2 is None:
        import blosc2

        _blosc2 = blosc2
    return _blosc2


def _delta(column: np.ndarray) -> np.ndarray:
    column = np.asarray(column, dtype=np.float64)
    u = column.view(np.uint64)  # a column of a row-major block: strided, read in place
    out = np.empty(u.shape, dtype=np.uint64)
    if u.size:
        out[0] = u[0]
        np.subtract(u[1:], u[:-1], out=out[1:])
    return out


def encode_block(data: np.ndarray) -> tuple[bytes, list[int]]:
    """Encode a ``(rows, channels)`` float64 block: ``(blob, sizes)``, one encoded array per channel."""
    b2 = codec_lib()
    data = np.asarray(data, dtype=np.float64)
    parts = []
    for j in range(data.shape[1]):
        parts.append(b2.compress2(_delta(data[:, j]), typesize=8, clevel=5, codec=b2.Codec.LZ4,
                                  filters=[b2.Filter.SHUFFLE], nthreads=1))
    return b"".join(parts), [len(p) for p in parts]


def decode_channel(blob: bytes | memoryview, sizes: Sequence[int], index: int, rows: int,
                   out: np.ndarray | None = None, codec: str = CODEC) -> np.ndarray:
    """Channel ``index`` of a block of ``rows`` samples as float64 (into ``out`` if given, a 1-D view).

    :class:`BlockError` if the block is of an unknown codec or does not decode to ``rows`` values.
    """
    if codec != CODEC:
        raise BlockError(f"unknown block codec {codec!r}")
    if not 0 <= index < len(sizes) or sum(sizes) != len(blob):
        raise BlockError(f"block sizes {list(sizes)} do not match its {len(blob)} bytes")
    lo = sum(sizes[:index])
    part = memoryview(blob)[lo:lo + sizes[index]]
    b2 = codec_lib()
    if out is None:
        out = np.empty(rows, dtype=np.float64)
    u = out.view(np.uint64)
    if not u.flags.c_contiguous or u.size != rows:
        raise BlockError("the output of a channel must be a contiguous array of the block's rows")
    try:
        info = b2.get_cbuffer_sizes(part)
        if info[0] != rows * 8 or info[1] != len(part):
            raise BlockError(f"a channel decodes to {info[0]} bytes, not {rows * 8}")
        b2.decompress2(part, dst=u)
    except BlockError:
        raise
    except Exception as exc:  # blosc2 reports a damaged buffer as RuntimeError/ValueError
        raise BlockError(f"a channel does not decode: {exc}") from None
    np.cumsum(u, out=u)
    return out
