"""The firmware's host unit tests (hardware/firmware/test): compiled with g++ and run here.

They check the portable C++ core against the same ``hardware/protocol_vectors.txt`` that
tests/test_protocol.py reads, and the device logic on a fake board. g++ is required (CI's Debian
image has it): a missing compiler fails this test instead of skipping it.
"""

from __future__ import annotations

import random
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from cobs import cobs

from softpneu import hardware
from softpneu.hardware import protocol as P

FIRMWARE = hardware.FIRMWARE
FLAGS = ["-std=c++17", "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-Wshadow"]
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
#: Extra warnings the embedded core (not the test harness) must pass, with exceptions and RTTI off.
CORE_FLAGS = ["-Wconversion", "-Wpedantic", "-fno-exceptions", "-fno-rtti"]


def _gxx() -> str:
    gxx = shutil.which("g++")
    assert gxx, "g++ is required for the firmware host tests (apt-get install g++)"
    return gxx


def _sanitizers_work(gxx: str, tmp: Path) -> bool:
    src = tmp / "probe.cpp"
    src.write_text("int main() { return 0; }\n")
    r = subprocess.run([gxx, *SANITIZE, str(src), "-o", str(tmp / "probe")], capture_output=True)
    return r.returncode == 0 and subprocess.run([str(tmp / "probe")]).returncode == 0


def _vector_count() -> int:
    return sum(1 for ln in P.VECTORS.read_text().splitlines() if ln.strip() and not ln.startswith("#"))


def test_core_compiles_as_embedded_code(tmp_path):
    gxx = _gxx()
    for src in sorted((FIRMWARE / "core").glob("*.cpp")):
        r = subprocess.run([gxx, *FLAGS, *CORE_FLAGS, "-c", str(src), "-o", str(tmp_path / (src.stem + ".o"))],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    # no heap, no mbed, no exceptions in the portable core
    text = "\n".join(re.sub(r"//.*", "", p.read_text()) for p in (FIRMWARE / "core").iterdir())
    assert not re.search(r"\bnew\b|\bmalloc\b|#include\s*[<\"]mbed|\bthrow\b|<string>|<vector>|<map>", text)


@pytest.fixture(scope="module")
def fwtest(tmp_path_factory) -> Path:
    """The host test program, compiled once (with ASan and UBSan where they run)."""
    gxx = _gxx()
    tmp = tmp_path_factory.mktemp("fw")
    flags = FLAGS + (SANITIZE if _sanitizers_work(gxx, tmp) else [])
    exe = tmp / "fwtest"
    sources = [str(p) for p in sorted((FIRMWARE / "core").glob("*.cpp"))] + [str(FIRMWARE / "test" / "test_main.cpp")]
    r = subprocess.run([gxx, *flags, *sources, "-o", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


def test_firmware_host_tests_pass(fwtest):
    run = subprocess.run([str(fwtest), str(P.VECTORS)], capture_output=True, text=True, timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    vec = re.search(r"vectors: (\d+) passed, (\d+) failed", out)
    dev = re.search(r"device: (\d+) checks passed, (\d+) failed", out)
    assert vec and dev, out
    assert (int(vec[1]), int(vec[2])) == (_vector_count(), 0), out  # every vector of the shared file
    assert int(dev[1]) >= 60 and int(dev[2]) == 0, out
    assert "FAIL" not in out


def _expected(msg: P.Message) -> str:
    """A decoded message in the vector file's expected-decode syntax."""
    if isinstance(msg, P.Hello):
        return f"HELLO seq={msg.seq} protocol={msg.protocol}"
    if isinstance(msg, P.Arm | P.Disarm | P.ClearFault):
        return f"{msg.TYPE.name} seq={msg.seq}"
    if isinstance(msg, P.Command):
        return f"COMMAND seq={msg.seq} servo={','.join(map(str, msg.servo_us))}"
    if isinstance(msg, P.Info):
        return (f"INFO seq={msg.seq} protocol={msg.protocol} firmware={msg.firmware_version} "
                f"board={msg.board_id:#010x} watchdog_ms={msg.watchdog_ms} channels={msg.channels} "
                f"servo_min={msg.servo_min_us} servo_max={msg.servo_max_us} hard_limit={msg.hard_limit_counts}")
    if isinstance(msg, P.State):
        return (f"STATE seq={msg.seq} t_us={msg.t_us} flags={msg.flags:#06x} rx_errors={msg.rx_errors} "
                f"pressure={','.join(map(str, msg.pressure_counts))} servo={','.join(map(str, msg.servo_us))}")
    assert isinstance(msg, P.NackMsg)
    return f"NACK seq={msg.seq} reason={msg.reason}"


def _random_message(rng: random.Random) -> P.Message:
    seq = rng.randrange(65536)
    n = rng.randint(1, P.MAX_CHANNELS)
    u16 = lambda: rng.choice([0, 1, 255, 256, 65535, rng.randrange(65536)])  # noqa: E731 - zero bytes matter
    kind = rng.randrange(8)
    if kind == 0:
        return P.Hello(seq, rng.randrange(256))
    if kind in (1, 2, 3):
        return (P.Arm, P.Disarm, P.ClearFault)[kind - 1](seq)
    if kind == 4:
        return P.Command(seq, tuple(u16() for _ in range(n)))
    if kind == 5:
        return P.Info(seq, rng.randrange(256), (rng.randrange(256), rng.randrange(256), rng.randrange(256)),
                      rng.randrange(2**32), u16(), rng.randrange(256), u16(), u16(), u16())
    if kind == 6:
        return P.State(seq, rng.choice([0, rng.randrange(2**32)]), u16(), u16(), tuple(u16() for _ in range(n)),
                       tuple(u16() for _ in range(n)))
    return P.NackMsg(seq, rng.randrange(256))


def test_core_decodes_random_and_mutated_frames_as_python_does(fwtest, tmp_path):
    """Differential check: thousands of frames, the expected decode written by hardware/protocol.py."""
    rng = random.Random(20261213)
    lines = []
    while len(lines) < 4000:
        frame = bytearray(P.encode(_random_message(rng))[:-1])
        how = rng.randrange(6)
        if how == 5:  # a CRC-intact frame with a wrong type, length or channel count
            payload = bytearray(cobs.decode(bytes(frame))[:-2])
            what = rng.randrange(3)
            if what == 0:
                payload[0] = rng.randrange(256)
            elif what == 1:
                del payload[rng.randrange(3, len(payload) + 1):]
                payload += bytes(rng.randrange(256) for _ in range(rng.randrange(3)))
            elif len(payload) > 3:
                payload[3 if payload[0] == P.MsgType.COMMAND else min(11, len(payload) - 1)] = rng.randrange(7)
            frame = bytearray(cobs.encode(bytes(payload) + P.crc16(bytes(payload)).to_bytes(2, "little")))
        elif how == 1:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif how == 2:
            del frame[rng.randrange(len(frame)):]
        elif how == 3:
            frame.insert(rng.randrange(len(frame) + 1), rng.randrange(1, 256))
        elif how == 4:
            frame = bytearray(rng.randrange(1, 256) for _ in range(rng.randint(1, 40)))
        if not frame or 0 in frame:
            continue  # a zero byte would split the frame on the wire: not one vector
        try:
            expected = _expected(P.decode(bytes(frame)))
        except P.FrameError as e:
            expected = f"ERROR {e.reason}"
        wire = bytes(frame) + bytes(1)  # the delimiter
        lines.append(f"gen{len(lines)} | {wire.hex(' ')} | {expected}")
    path = tmp_path / "generated_vectors.txt"
    path.write_text("\n".join(lines) + "\n")
    kinds = {" ".join(ln.split("|")[2].split()[:2]) if "ERROR" in ln else ln.split("|")[2].split()[0] for ln in lines}
    assert {"HELLO", "COMMAND", "INFO", "STATE", "NACK"} <= kinds
    assert {f"ERROR {r}" for r in ("cobs", "crc", "length", "type", "value")} <= kinds
    run = subprocess.run([str(fwtest), "--vectors-only", str(path)], capture_output=True, text=True, timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[:3000]
    assert "vectors: 4000 passed, 0 failed" in out


def _script(rng: random.Random, steps: int) -> list[str]:
    """A random session: polls with pressures around the limit and the rails, valid and broken frames."""
    t = rng.randrange(2**32 - 10_000_000, 2**32)  # starts near the u32 wrap of the clock
    lines = [f"start {t} 2000 2000"]
    seq = 0
    for _ in range(steps):
        t = (t + rng.choice([100, 1000, 5000, 20_000, 60_000, 150_000])) % 2**32
        if rng.random() < 0.4:
            # mostly harmless readings, sometimes at the limit, above it or at a rail
            c = [rng.choice([2000] * 30 + [20000] * 6 + [39999, 40000, 45000, 0, 65535, rng.randrange(65536)])
                 for _ in range(2)]
            lines.append(f"poll {t} {c[0]} {c[1]}")
            continue
        seq = (seq + 1) % 65536
        kind = rng.randrange(10)
        if kind == 9:  # an ARM with a body: CRC intact, wrong length
            payload = bytes([P.MsgType.ARM]) + seq.to_bytes(2, "little") + b"\x01"
            wire = cobs.encode(payload + P.crc16(payload).to_bytes(2, "little")) + b"\x00"
            lines.append(f"rx {t} {wire.hex(' ')}")
            continue
        us = lambda: rng.choice([749, 750, 1500, 2250, 2251, rng.randrange(65536)])  # noqa: E731
        msg = [P.Hello(seq, rng.choice([1, 1, 2])), P.Arm(seq), P.Arm(seq), P.Disarm(seq), P.ClearFault(seq),
               P.Command(seq, (us(), us())), P.Command(seq, (us(), us())),
               P.Command(seq, tuple(us() for _ in range(rng.choice([1, 3])))), P.NackMsg(seq, 1)][kind]
        frame = bytearray(P.encode(msg))
        if rng.random() < 0.15:
            frame[rng.randrange(len(frame) - 1)] ^= 1 << rng.randrange(8)
            if 0 in frame[:-1]:
                continue
        lines.append(f"rx {t} {frame.hex(' ')}")
    return lines


def _replay_in_python(lines: list[str]) -> list[str]:
    from softpneu.hardware.emulator import DeviceLogic

    _, t0, c0, c1 = lines[0].split()
    d = DeviceLogic(2, hard_limit_counts=40000)
    d.boot(int(t0))
    d.poll(int(t0), [int(c0), int(c1)])
    out = [f"flags={d.flags:#06x}"]
    for ln in lines[1:]:
        word, t, *rest = ln.split()
        if word == "poll":
            d.poll(int(t), [int(v) for v in rest])
            out.append(f"flags={d.flags:#06x}")
            continue
        frame = bytes.fromhex("".join(rest))
        answer, _ = d.handle(frame[:-1], int(t))
        out.append(answer.hex(" ") if answer else "-")
    return out


def test_device_logic_matches_the_emulators_step_for_step(fwtest, tmp_path):
    """Differential check of the two mirrors: the C++ Device and the emulator's DeviceLogic."""
    rng = random.Random(5)
    seen: set[str] = set()
    for k in range(5):
        lines = _script(rng, 600)
        path = tmp_path / f"script{k}.txt"
        path.write_text("\n".join(lines) + "\n")
        run = subprocess.run([str(fwtest), "--device-script", str(path)], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        got = run.stdout.splitlines()
        want = _replay_in_python(lines)
        assert len(got) == len(want) == len(lines)
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert g == w, f"script {k} step {i} ({lines[i]}): C++ {g} != Python {w}"
        for w in want:
            if w.startswith("flags"):
                seen |= {f.name for f in P.Flag if int(w[6:], 16) & f}
            elif w != "-":
                m = P.decode(bytes.fromhex(w)[:-1])
                seen.add(P.Nack(m.reason).name if isinstance(m, P.NackMsg) else type(m).__name__)
    # the scripts reach every state and every answer the device can give
    assert {"ARMED", "WATCHDOG", "OVERPRESSURE", "BOOT", "SENSOR_FAULT", "Info", "State"} <= seen
    assert {n.name for n in P.Nack} <= seen, seen
