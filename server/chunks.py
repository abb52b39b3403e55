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

**Quantised channels** (codec :data:`CODEC` = ``q64-lz4``, from this version on; blocks of the first codec
``d64-shuffle-lz4`` still decode). A real rig's channels are quantised before the store sees them: pressures
are ADC counts through an affine transfer, the tracker's numbers come as fixed decimals on the wire and are
held between its frames, references and flags take few values. Per channel and block the encoder picks one
of three lossless modes (the first byte of the channel's part), on a look at the block's first samples:

- ``0`` **float**: the steps above (smooth or noisy float64);
- ``1`` **decimal** (the ALP idea): an exponent ``e`` such that ``round(x * 10**e) / 10**e`` gives ``x``
  bit for bit for most values; the integers, deltas, byte shuffle, LZ4; the values it does not give (and
  every non-finite one) are exceptions, stored verbatim with their positions;
- ``2`` **dictionary**: values that repeat (ADC counts, held tracker frames): the sorted distinct bit
  patterns (steps above) and each value's index in them (deltas, shuffle), both with zstd level 1.

A mode other than float is kept only when it is smaller than float. Every mode gives back the bit patterns
(NaN payloads, +-inf, -0.0) exactly; the encoder checks the decimal mode's reconstruction value by value.

A block's blob is the channels' encoded arrays one after the other; ``sizes`` (stored with it) gives
each one's length, so a read of some channels decodes only those. Every encoded array is checked on
decoding (blosc2's header: its length and the decoded size), so a damaged block is an error, never data.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["CODEC", "CODEC_V1", "CODECS", "BLOCK_ROWS", "BlockError", "encode_block", "decode_channel", "decode_part",
           "codec_lib"]

#: The codec id stored with every new block (a later codec gets a new id; reads dispatch on it).
CODEC = "q64-lz4"
#: The first codec (float mode only, no mode byte): blocks written before ``q64-lz4`` carry it.
CODEC_V1 = "d64-shuffle-lz4"
#: The codecs this version decodes.
CODECS = (CODEC_V1, CODEC)
#: Modes of a ``q64-lz4`` channel (its first byte).
FLOAT, DECIMAL, DICT = 0, 1, 2
#: The encoder looks at this many first samples of a channel to pick its mode.
PROBE = 2048
#: Decimal mode: exponents tried, and the share of the probe that must come back exact.
MAX_EXPONENT = 12
DECIMAL_SHARE = 0.9
#: Dictionary mode is tried when at least this share of the probe's samples repeat the one before (held
#: tracker frames, a command that switches, ADC counts: 13 % of a 60 s emulator run's pressures), and kept
#: when the block has at most 65535 distinct values.
DICT_REPEATS = 0.05
#: A channel whose float mode takes fewer bytes a sample than this is kept so (the other modes are not tried).
SMALL_ENOUGH = 0.5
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

        # encode and decode without the GIL: the store's writer thread encodes while the producer runs (a
        # 100-row chunk costs the producer 24-25 us against 31-34 us with the GIL held: bench/README.md)
        blosc2.set_releasegil(True)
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


def _lz4(a: np.ndarray, zstd: bool = False) -> bytes:
    """Byte shuffle and LZ4 level 5 (``zstd``: zstd level 1, whose entropy coding halves a noisy index stream)."""
    b2 = codec_lib()
    codec, level = (b2.Codec.ZSTD, 1) if zstd else (b2.Codec.LZ4, 5)
    return b2.compress2(np.ascontiguousarray(a), typesize=a.dtype.itemsize, clevel=level, codec=codec,
                        filters=[b2.Filter.SHUFFLE], nthreads=1)


def _int_delta(d: np.ndarray) -> np.ndarray:
    out = np.empty_like(d)
    if d.size:
        out[0] = d[0]
        np.subtract(d[1:], d[:-1], out=out[1:])
    return out


_U32 = struct.Struct("<I")


_EXPONENTS = 10.0 ** np.arange(MAX_EXPONENT + 1)


def _decimal_exponent(probe: np.ndarray) -> int | None:
    """The smallest exponent that gives back most of ``probe`` bit for bit, or None (16 values looked at first,
    for every exponent at once)."""
    fin = probe[np.isfinite(probe)]
    if fin.size < DECIMAL_SHARE * probe.size:
        return None
    head = fin[:16]
    with np.errstate(over="ignore", invalid="ignore"):
        hits = np.count_nonzero(np.rint(head * _EXPONENTS[:, None]) / _EXPONENTS[:, None] == head, axis=1)
    for e in np.flatnonzero(hits >= 0.75 * head.size).tolist():  # a looser look: 16 values may hold exceptions
        s = _EXPONENTS[e]
        d = np.rint(fin * s)
        if np.abs(d).max() >= 2.0 ** 53:
            return None
        if np.count_nonzero((d / s).view(np.uint64) == fin.view(np.uint64)) >= DECIMAL_SHARE * probe.size:
            return int(e)
    return None


def _encode_decimal(column: np.ndarray, e: int) -> bytes | None:
    s = 10.0 ** e
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.rint(column * s)
        ok = np.isfinite(d) & (np.abs(d) < 2.0 ** 53)
        d = np.where(ok, d, 0.0) + 0.0  # + 0.0: -0.0 becomes the integer 0's +0.0 (then -0.0 is an exception)
        ok &= (d / s).view(np.uint64) == column.view(np.uint64)
    exc = np.flatnonzero(~ok).astype(np.uint32)
    if exc.size > column.size // 4:
        return None
    di = d.astype(np.int64)
    if exc.size:  # an exception holds the integer before it: no jump in the deltas
        keep = np.where(ok, np.arange(di.size), 0)
        np.maximum.accumulate(keep, out=keep)
        di = di[keep]
        if not ok[0]:
            di[: int(np.argmax(ok)) if ok.any() else di.size] = 0
    ints = _lz4(_int_delta(di).view(np.uint64))
    raw = column.view(np.uint64)[exc]
    return b"".join([bytes([DECIMAL, e]), _U32.pack(len(ints)), _U32.pack(exc.size), ints,
                     exc.tobytes(), raw.tobytes()])


def _encode_dict(column: np.ndarray) -> bytes | None:
    u = np.ascontiguousarray(column).view(np.uint64)
    values, index = np.unique(u, return_inverse=True)
    if values.size > 65_535:
        return None
    head = _lz4(_delta(values.view(np.float64)), zstd=True)
    idx = _lz4(_int_delta(index.astype(np.uint16)), zstd=True)
    return b"".join([bytes([DICT]), _U32.pack(values.size), _U32.pack(len(head)), head, idx])


def encode_channel(column: np.ndarray) -> bytes:
    """One channel of a block in the ``q64-lz4`` codec (its mode byte first)."""
    best = bytes([FLOAT]) + _lz4(_delta(column))
    probe = np.asarray(column[:PROBE], dtype=np.float64)
    if probe.size < 16 or len(best) < column.size * SMALL_ENOUGH:  # constants, held values, smooth channels
        return best
    others = []
    if np.count_nonzero(probe[1:] == probe[:-1]) >= DICT_REPEATS * probe.size:
        others.append(_encode_dict(column))
    e = _decimal_exponent(probe)
    if e is not None:
        others.append(_encode_decimal(np.ascontiguousarray(column, dtype=np.float64), e))
    for other in others:
        if other is not None and len(other) < len(best):
            best = other
    return best


def encode_block(data: np.ndarray) -> tuple[bytes, list[int]]:
    """Encode a ``(rows, channels)`` float64 block (codec :data:`CODEC`): ``(blob, sizes)``, one part a channel."""
    codec_lib()
    data = np.asarray(data, dtype=np.float64)
    parts = [encode_channel(data[:, j]) for j in range(data.shape[1])]
    return b"".join(parts), [len(p) for p in parts]


def encode_block_v1(data: np.ndarray) -> tuple[bytes, list[int]]:
    """Encode a block in the first codec (:data:`CODEC_V1`, float mode only): for tests and benchmarks."""
    b2 = codec_lib()
    data = np.asarray(data, dtype=np.float64)
    parts = [b2.compress2(_delta(data[:, j]), typesize=8, clevel=5, codec=b2.Codec.LZ4,
                          filters=[b2.Filter.SHUFFLE], nthreads=1) for j in range(data.shape[1])]
    return b"".join(parts), [len(p) for p in parts]


def _unlz4(part: memoryview, out: np.ndarray) -> None:
    """Decode one blosc2 buffer into ``out`` (contiguous), checking its sizes; BlockError otherwise."""
    b2 = codec_lib()
    try:
        info = b2.get_cbuffer_sizes(part)
        if info[0] != out.nbytes or info[1] != len(part):
            raise BlockError(f"a channel decodes to {info[0]} bytes, not {out.nbytes}")
        b2.decompress2(part, dst=out, nthreads=1)  # one channel of a block: 512 KB at most, no pool of its own
    except BlockError:
        raise
    except Exception as exc:  # blosc2 reports a damaged buffer as RuntimeError/ValueError
        raise BlockError(f"a channel does not decode: {exc}") from None


def _u32(part: memoryview, at: int) -> int:
    if at + 4 > len(part):
        raise BlockError("a channel's header is truncated")
    return _U32.unpack_from(part, at)[0]


def decode_channel(blob: bytes | memoryview, sizes: Sequence[int], index: int, rows: int,
                   out: np.ndarray | None = None, codec: str = CODEC) -> np.ndarray:
    """Channel ``index`` of a block of ``rows`` samples as float64 (into ``out`` if given, a 1-D view).

    :class:`BlockError` if the block is of an unknown codec or does not decode to ``rows`` values.
    """
    if not 0 <= index < len(sizes) or sum(sizes) != len(blob):
        raise BlockError(f"block sizes {list(sizes)} do not match its {len(blob)} bytes")
    lo = sum(sizes[:index])
    return decode_part(memoryview(blob)[lo:lo + sizes[index]], rows, out, codec)


def decode_part(part: bytes | memoryview, rows: int, out: np.ndarray | None = None, codec: str = CODEC) -> np.ndarray:
    """One channel's encoded bytes (its part of a block's blob) as ``rows`` float64 values (into ``out``)."""
    if codec not in CODECS:
        raise BlockError(f"unknown block codec {codec!r}")
    part = memoryview(part)
    codec_lib()
    if out is None:
        out = np.empty(rows, dtype=np.float64)
    u = out.view(np.uint64)
    if not u.flags.c_contiguous or u.size != rows:
        raise BlockError("the output of a channel must be a contiguous array of the block's rows")
    if codec == CODEC_V1:
        _unlz4(part, u)
        np.cumsum(u, out=u)
        return out
    if len(part) < 1:
        raise BlockError("a channel's part is empty")
    mode = part[0]
    if mode == FLOAT:
        _unlz4(part[1:], u)
        np.cumsum(u, out=u)
    elif mode == DECIMAL:
        if len(part) < 2:
            raise BlockError("a channel's header is truncated")
        e, nints, nexc = part[1], _u32(part, 2), _u32(part, 6)
        if e > MAX_EXPONENT or 10 + nints + 12 * nexc != len(part):
            raise BlockError("a decimal channel's sizes do not match its bytes")
        _unlz4(part[10:10 + nints], u)
        np.cumsum(u, out=u)
        np.divide(u.view(np.int64), 10.0 ** e, out=out)
        if nexc:
            at = 10 + nints
            pos = np.frombuffer(part[at:at + 4 * nexc], dtype=np.uint32)
            if pos.max() >= rows:
                raise BlockError("a decimal channel's exception lies outside the block")
            u[pos] = np.frombuffer(part[at + 4 * nexc:], dtype=np.uint64)
    elif mode == DICT:
        nvals, nhead = _u32(part, 1), _u32(part, 5)
        if not 0 < nvals <= 65_535 or 9 + nhead > len(part):
            raise BlockError("a dictionary channel's sizes do not match its bytes")
        values = np.empty(nvals, dtype=np.uint64)
        _unlz4(part[9:9 + nhead], values)
        np.cumsum(values, out=values)
        idx = np.empty(rows, dtype=np.uint16)
        _unlz4(part[9 + nhead:], idx)
        np.cumsum(idx, dtype=np.uint16, out=idx)
        if rows and int(idx.max()) >= nvals:
            raise BlockError("a dictionary channel's index lies outside its values")
        np.take(values, idx, out=u)
    else:
        raise BlockError(f"unknown channel mode {mode}")
    return out
