"""Wire protocol (hardware/protocol.py): framing, CRC, every message, the shared test vectors."""

from __future__ import annotations

import binascii
import random

import pytest

from softpneu.hardware import protocol as p


def _parse_expected(text: str) -> tuple[str, dict[str, str]]:
    kind, *fields = text.split()
    if kind == "ERROR":
        return kind, {"reason": fields[0]}
    return kind, dict(f.split("=", 1) for f in fields)


def _vectors() -> list[tuple[str, bytes, str]]:
    out = []
    for line in p.VECTORS.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, frame, expected = (s.strip() for s in line.split("|"))
        out.append((name, bytes.fromhex(frame), expected))
    return out


def _ints(s: str) -> tuple[int, ...]:
    return tuple(int(v) for v in s.split(","))


def _message_for(kind: str, f: dict[str, str]) -> p.Message:
    seq = int(f["seq"])
    if kind == "HELLO":
        return p.Hello(seq, int(f["protocol"]))
    if kind in ("ARM", "DISARM", "CLEAR_FAULT"):
        return {"ARM": p.Arm, "DISARM": p.Disarm, "CLEAR_FAULT": p.ClearFault}[kind](seq)
    if kind == "COMMAND":
        return p.Command(seq, _ints(f["servo"]))
    if kind == "INFO":
        return p.Info(seq, int(f["protocol"]), _ints(f["firmware"].replace(".", ",")), int(f["board"], 16),
                      int(f["watchdog_ms"]), int(f["channels"]), int(f["servo_min"]), int(f["servo_max"]),
                      int(f["hard_limit"]))
    if kind == "STATE":
        return p.State(seq, int(f["t_us"]), int(f["flags"], 16), int(f["rx_errors"]), _ints(f["pressure"]),
                       _ints(f["servo"]))
    if kind == "NACK":
        return p.NackMsg(seq, int(f["reason"]))
    raise AssertionError(kind)


VECTORS = _vectors()


def test_vector_file_covers_every_message_type_and_reject_reason():
    kinds = {_parse_expected(e)[0] for _, _, e in VECTORS}
    assert {t.name for t in p.MsgType} <= kinds
    reasons = {_parse_expected(e)[1]["reason"] for _, _, e in VECTORS if e.startswith("ERROR")}
    assert reasons == {"cobs", "crc", "length", "type", "value"}


@pytest.mark.parametrize(("name", "frame", "expected"), VECTORS, ids=[v[0] for v in VECTORS])
def test_vector_decodes_as_recorded_and_valid_ones_encode_byte_for_byte(name, frame, expected):
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    kind, fields = _parse_expected(expected)
    if kind == "ERROR":
        with pytest.raises(p.FrameError) as e:
            p.decode(frame[:-1])
        assert e.value.reason == fields["reason"]
        return
    msg = _message_for(kind, fields)
    assert p.decode(frame[:-1]) == msg
    assert p.encode(msg) == frame


def test_crc_is_ccitt_false():
    # The catalogue check value of CRC-16/CCITT-FALSE.
    assert p.crc16(b"123456789") == 0x29B1 == binascii.crc_hqx(b"123456789", 0xFFFF)


def test_every_single_bit_flip_is_rejected():
    frame = p.encode(p.State(7, 123456, p.Flag.ARMED, 0, (12000, 30500, 9), (1500, 750, 2250)))
    body = frame[:-1]
    for i in range(len(body)):
        for b in range(8):
            bad = bytearray(body)
            bad[i] ^= 1 << b
            if 0 in bad:
                # a flipped bit that makes a zero splits the frame: the decoder sees two short frames
                msgs = p.Decoder().feed(bytes(bad) + b"\x00")
                assert msgs == []
                continue
            with pytest.raises(p.FrameError):
                p.decode(bytes(bad))


def test_decoder_resynchronises_after_noise_and_counts_rejects():
    rng = random.Random(3)
    good = [p.Command(i, (1000 + i, 1500, 2000)) for i in range(50)]
    stream = bytearray()
    for i, m in enumerate(good):
        stream += p.encode(m)
        if i % 5 == 2:
            stream += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 30))) + b"\x00"
    d = p.Decoder()
    out = []
    # fed in random chunk sizes, as a serial port delivers them
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 17)
        out += d.feed(bytes(stream[i:i + n]))
        i += n
    assert out == good
    assert d.frames == 50
    assert d.rejected == 10
    assert sum(d.errors[r] for r in ("cobs", "crc", "length", "type", "value", "overflow")) == 10


def test_decoder_discards_an_endless_line_without_delimiter():
    d = p.Decoder()
    assert d.feed(b"\x07" * 1000) == []
    assert len(d._buf) < p.MAX_FRAME
    msg = p.Arm(5)
    assert d.feed(b"\x00" + p.encode(msg)) == [msg]
    assert d.errors["overflow"] == 1


def test_encode_refuses_out_of_range_fields():
    with pytest.raises(ValueError, match="servo_us"):
        p.encode(p.Command(1, (70000,)))
    with pytest.raises(ValueError, match="channels"):
        p.encode(p.Command(1, ()))
    with pytest.raises(ValueError, match="seq"):
        p.encode(p.Arm(-1))


def test_flags_are_named():
    assert p.describe_flags(p.Flag.ARMED | p.Flag.OVERPRESSURE) == "ARMED|OVERPRESSURE"
    assert p.describe_flags(0) == "-"
