"""The q64-lz4 codec: quantised channels (a rig's ADC counts, fixed decimals, held tracker frames) stored in
their decimal or dictionary mode, bit for bit; blocks of the first codec still decode."""

from __future__ import annotations

import numpy as np
import pytest

from softpneu.server import chunks


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _channels(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Channels of ``n`` samples shaped like a rig's (made for at least 64, cut to ``n``)."""
    want, n = n, max(n, 64)
    rng = np.random.default_rng(seed)
    counts = np.clip(np.round(20000 + np.cumsum(rng.normal(0, 0.3, n)) + rng.normal(0, 2, n)), 0, 65535)  # ADC counts
    held = np.repeat(rng.normal(size=n // 25 + 1), 25)[:n]
    dec = np.round(np.cumsum(rng.normal(0, 1.0, n)), 4)  # a tracker's fixed decimals: few repeats
    special = dec.copy()
    special[[3, 50, 51]] = np.nan, np.inf, -np.inf
    special[7] = -0.0
    special.view(np.uint64)[9] = np.uint64(0x7FF8_0000_DEAD_BEEF)  # a NaN with a payload
    special[11] = 5e-324
    special[13] = 0.1 + 0.2  # not a 4-decimal number: an exception
    out = dict(pressure=1.01325 + (counts - 2000) / 30000.0, tracker=held, decimals=dec, special=special,
               noise=rng.normal(size=n), time=np.arange(n) * 1e-3, constant=np.full(n, 0.3))
    return {k: np.ascontiguousarray(v[:want]) for k, v in out.items()}


@pytest.mark.parametrize("n", [1, 17, 3000, 20000])
def test_every_mode_gives_back_the_bit_patterns(n):
    ch = _channels(n, seed=n)
    data = np.column_stack(list(ch.values()))
    blob, sizes = chunks.encode_block(data)
    for j, name in enumerate(ch):
        got = chunks.decode_channel(blob, sizes, j, n, codec=chunks.CODEC)
        np.testing.assert_array_equal(_bits(got), _bits(data[:, j]), err_msg=name)


def test_quantised_channels_take_their_mode_and_store_smaller_than_the_float_mode():
    n = 20000
    ch = _channels(n)
    modes = {name: chunks.encode_channel(x)[0] for name, x in ch.items()}
    assert modes["pressure"] == chunks.DICT and modes["tracker"] == chunks.DICT
    assert modes["decimals"] == chunks.DECIMAL and modes["special"] == chunks.DECIMAL  # its 7 exceptions verbatim
    assert modes["noise"] == chunks.FLOAT
    for name in ("pressure", "tracker", "decimals", "special"):
        v1 = len(chunks.encode_block_v1(ch[name][:, None])[0])
        assert len(chunks.encode_channel(ch[name])) < 0.8 * v1, name


def test_blocks_of_the_first_codec_still_decode():
    data = np.column_stack(list(_channels(5000, seed=3).values()))
    blob, sizes = chunks.encode_block_v1(data)
    for j in range(data.shape[1]):
        got = chunks.decode_channel(blob, sizes, j, 5000, codec=chunks.CODEC_V1)
        np.testing.assert_array_equal(_bits(got), _bits(data[:, j]))


@pytest.mark.parametrize("name", ["pressure", "decimals", "noise"])
def test_a_damaged_channel_of_any_mode_is_an_error_never_data(name):
    x = _channels(4000, seed=5)[name]
    part = chunks.encode_channel(x)
    for bad in (part[:-7], part[:5], bytes([9]) + part[1:], part[:1] + b"\xff\xff\xff\xff" + part[5:]):
        with pytest.raises(chunks.BlockError):
            chunks.decode_channel(bad, [len(bad)], 0, 4000)
    with pytest.raises(chunks.BlockError):
        chunks.decode_channel(part, [len(part)], 0, 3999)
