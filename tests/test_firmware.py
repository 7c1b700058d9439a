"""The firmware itself: built for the Uno with avr-gcc, run on an emulated ATmega328P (simavr) with simulated
HX711 chips on its pins, and read through the project's real serial reader on a pseudo-terminal; and its
logic compiled natively against mocked Arduino calls (firmware/test/).

The emulated board runs its own clock (16 MHz of simulated cycles) as fast as the host allows (about twice
real time here); every assertion about time is on the board's clock.  The same things are asserted as the
fake board's tests assert (tests/test_serial.py): boot line, frames in order, cadence, CRC, fresh masks,
commands, errors, a reset mid-stream.  Missing tools skip these tests (they fail under CI=true).
"""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, require_tools

from floorloc.io.decoder import FrameDecoder, Status
from floorloc.io.protocol import COUNT_MAX, COUNT_MIN, AckMsg, BootMsg, IdentMsg, TareMsg
from floorloc.io.serial import FrameReader

FIRMWARE = ROOT / "firmware"
CORE = "/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h"
SIMAVR = "/usr/include/simavr/sim_avr.h"
INSTALL = "sudo apt-get install gcc-avr avr-libc arduino-core-avr simavr libsimavr-dev"
TIMEOUT = 30.0  # [s] of host time: the most any single wait may take before a test fails (a bound, not a pace)
STOPPED_MS = 600  # [ms] of board time the commands test keeps the board stopped
N = 4
IMAGE = f"floorloc_hx711-{N}ch"  # the Makefile names each channel count's image by its count
FLASH_MAX, RAM_MAX = 32256, 2048

require_tools(INSTALL, "make", "cc", "g++", "avr-gcc", "avr-g++", "avr-objcopy", "avr-size", CORE, SIMAVR)

# Four chips on the sketch's pins, each on its own clock; chip 2 saturated; chip 3 stops at 1 s.
SPS = np.array([80, 84.5, 88, 91.7])
PHASE_MS = np.array([3, 7, 1, 11])
CHIPS = "".join(f"chip {c} dout {2 + 2 * c} sck {3 + 2 * c} sps {SPS[c]} phase {PHASE_MS[c]}\n" for c in range(4))
LEVELS = {0: (100000, 50), 1: (-200000, 50), 2: (9000000, 0), 3: (-70000, 20)}  # (counts, noise)
STOP_AT = 1.0  # [s] board time when chip 3 stops


def script(stop=True) -> str:
    lines = [CHIPS] + [f"0 {c} level {level} {noise}" for c, (level, noise) in LEVELS.items()]
    if stop:
        lines.append(f"{STOP_AT} 3 stop")
    return "\n".join(lines) + "\n"


_SIZE = re.compile(r"(\d+) channels: flash (\d+) of 32256 bytes \(([\d.]+)%\), RAM (\d+) of 2048 bytes \(([\d.]+)%\)")


def make(build: Path, *args: str) -> str:
    done = subprocess.run(
        ["make", "-s", "-C", str(FIRMWARE), f"BUILD={build}", *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, f"make {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The firmware (4 channels) and both harnesses, built into a temporary folder -> (folder, make's output)."""
    build = tmp_path_factory.mktemp("firmware-build")
    out = make(build)
    make(build, "simavr-harness", "host-test")
    return build, out


class Uno:
    """The emulated Uno (firmware/test/uno_hx711.c) running the built firmware; ``port`` is its UART's pty."""

    def __init__(self, build: Path, tmp_path: Path, text: str):
        path = tmp_path / "load.txt"
        path.write_text(text)
        self.proc = subprocess.Popen(
            [str(build / "uno_hx711"), str(build / f"{IMAGE}.elf"), str(path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for line in self.proc.stdout:
            if line.startswith("pty "):
                self.port = line.split()[1]
                break
        else:
            raise AssertionError(f"the harness gave no pty: {self.proc.stderr.read()}")

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def stats(self) -> tuple[int, dict[int, tuple[int, ...]]]:
        """-> (board ms, {chip: (conversions, reads, missed, bad reads, power-downs)})."""
        self.send("stats")
        line = self.proc.stdout.readline().split()
        assert line[0] == "stats", line
        chips = {int(k[4:]): tuple(int(x) for x in v.split("/")) for k, v in (f.split("=") for f in line[2:])}
        return int(line[1].split("=")[1]), chips

    def close(self) -> None:
        if self.proc.poll() is None:
            self.send("quit")
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            f.close()


@pytest.fixture
def uno(built, tmp_path, request):
    board = Uno(built[0], tmp_path, getattr(request, "param", script()))
    yield board
    board.close()


@pytest.fixture
def reader(uno):
    with FrameReader(uno.port, frame_timeout=TIMEOUT, reconnect_timeout=TIMEOUT) as r:
        uno.send("go")  # the board boots now, after the port is open: its B line is not lost
        yield r


def since_conversion(sample_ms, sps, phase_ms):
    """(..., N) ms from each chip's nearest conversion end (phase + k / sps, its own clock) to its sample time:
    the read's delay, less millis()' lag (an AVR's millis() steps by 1 or 2 every 1.024 ms)."""
    period = 1000.0 / sps
    return (sample_ms - phase_ms + period / 2) % period - period / 2


def read(reader, n):
    out = []
    for _ in range(n):
        frame = reader.read_frame(timeout=TIMEOUT)
        assert frame is not None, f"no frame within {TIMEOUT} s"
        out.append(frame)
    return out


def test_firmware_builds_for_the_uno_within_its_limits(built):
    m = _SIZE.search(built[1])
    assert m, built[1]
    channels, flash, flash_pct, ram, ram_pct = int(m[1]), int(m[2]), float(m[3]), int(m[4]), float(m[5])
    assert channels == N and flash <= 0.75 * FLASH_MAX and ram <= 0.75 * RAM_MAX
    assert abs(flash_pct - 100 * flash / FLASH_MAX) < 0.06 and abs(ram_pct - 100 * ram / RAM_MAX) < 0.06
    image = {ext: (built[0] / f"{IMAGE}.{ext}").read_bytes() for ext in ("elf", "hex")}
    assert image["hex"].startswith(b":") and f"image: {built[0] / IMAGE}.hex" in built[1]
    # 16 channels into the same folder: an image of its own, the 4-channel one (the one to flash) untouched.
    out16 = make(built[0], "CHANNELS=16")
    m16 = _SIZE.search(out16)
    assert m16 and int(m16[1]) == 16 and f"image: {built[0]}/floorloc_hx711-16ch.hex" in out16
    assert {ext: (built[0] / f"{IMAGE}.{ext}").read_bytes() for ext in ("elf", "hex")} == image
    assert (built[0] / "floorloc_hx711-16ch.hex").read_bytes() != image["hex"]
    # 12 more channels: 12 x (4 + 1 + 4 + 1 + 4 + 1) bytes of state and buffers, the tare sums included.
    assert int(m16[4]) > ram and int(m16[4]) <= RAM_MAX and int(m16[2]) <= FLASH_MAX


def test_firmware_streams_frames_on_the_emulated_uno(uno, reader):
    frames = read(reader, 60)  # 3 s on the board's clock
    assert reader.boot == BootMsg(2, N, 80) and reader.n_channels == N
    assert [f.seq for f in frames] == list(range(60))
    s = reader.stats
    assert (s.corrupted, s.dropped, s.resets, s.garbage_bytes, s.duplicates) == (0, 0, 0, 0, 0)
    # Cadence: millis() at each frame, 50 ms apart; the loop may stamp one a millisecond late, never drifts.
    ms = np.array([f.board_ms for f in frames])
    assert np.all(np.abs(ms - 50 * (np.arange(60) + 1)) <= 1)
    # Fresh masks: every chip converts at 80-92 SPS, so every frame is fresh until chip 3 stops.
    stop_ms = 1000 * STOP_AT
    for f in frames:
        if f.board_ms < stop_ms:
            assert f.fresh.all(), (f.seq, f.fresh)
        elif f.board_ms > stop_ms + 50:
            assert f.fresh[:3].all() and not f.fresh[3], (f.seq, f.fresh)
    counts = np.array([f.counts for f in frames])
    for c, (level, noise) in LEVELS.items():
        assert np.all(np.abs(counts[:, c] - min(level, COUNT_MAX)) <= noise), c  # sign-extended, exact bits
    assert np.all(counts[:, 2] == COUNT_MAX) and all(f.saturated[2] and f.status & Status.SATURATED for f in frames)
    assert len(set(counts[:, 0])) > 10  # live values, not one repeated
    after = counts[ms > stop_ms + 50, 3]
    assert np.all(after == after[0])  # a stopped chip repeats its last value, stale
    # Protocol 2: each channel's sample time (ms - age) is when the firmware read that chip's conversion,
    # within 2 ms of the conversion's end on the chip's own clock; a stopped chip's age grows.
    assert all(f.ages is not None for f in frames) and reader.stats.bad_ages == 0
    running = np.array([f.sample_ms for f in frames[1:] if f.board_ms < stop_ms])
    delay = since_conversion(running, SPS, PHASE_MS)
    assert np.all(np.abs(delay) <= 2.5), (delay.min(axis=0), delay.max(axis=0))
    assert np.all(np.array([f.ages[:3] for f in frames]) <= 50)  # fresh: newer than the previous frame
    stopped = np.array([f.ages[3] for f in frames if f.board_ms > stop_ms + 50])
    assert np.all(np.diff(stopped) >= 49) and stopped[-1] > 1900
    # The channel-timeout error, once, half a second after chip 3's last conversion.
    assert [text for _, text in reader.board_errors] == ["channel 3 timeout"]
    at = reader.board_errors[0][0]
    assert frames[28].host_time <= at <= frames[31].host_time  # frames at 1450 and 1600 ms
    # The chips saw the HX711 protocol kept: every conversion of a running chip read, 25 pulses each, no
    # SCK high long enough (60 us) to power a chip down.
    board_ms, chips = uno.stats()
    assert board_ms >= 3000
    for c, (conversions, reads, missed, bad, powerdowns) in chips.items():
        assert (missed, bad, powerdowns) == (0, 0, 0), c
        assert reads == conversions and conversions > 0.95 * (STOP_AT if c == 3 else board_ms / 1000) * 80


@pytest.mark.parametrize("uno", [script(stop=False)], indirect=True)
def test_firmware_commands_and_reset_on_the_emulated_uno(uno, reader):
    read(reader, 5)
    assert reader.identify(timeout=TIMEOUT, resend=TIMEOUT) == IdentMsg("floorloc-hx711", 2, N, 80)
    offsets = reader.tare(timeout=TIMEOUT)
    assert offsets.shape == (N,) and offsets.dtype == np.int64
    for c, (level, noise) in LEVELS.items():
        assert abs(offsets[c] - min(level, COUNT_MAX)) <= noise / 4  # ~80 conversions averaged
    frames = read(reader, 5)
    assert reader.stats.dropped == 0 and all(b.seq == a.seq + 1 for a, b in zip(frames, frames[1:]))

    reader.send_command("STOP")
    reader.send_command("FOO")
    last = frames[-1]
    deadline = time.monotonic() + TIMEOUT
    while reader.stats.board_errors == 0:
        assert time.monotonic() < deadline, f"no answer to FOO within {TIMEOUT} s"
        last = reader.read_frame(timeout=0.05) or last
    assert [t for _, t in reader.board_errors] == ["unknown command FOO"]
    # The board answers in order (ack STOP, then the error): every frame sent before STOP is already queued.
    while (f := reader.read_frame(timeout=0)) is not None:
        last = f
    acks = [m.command for m in reader._replies if isinstance(m, AckMsg)]
    assert acks[-2:] == ["TARE", "STOP"]
    # Stopped for STOPPED_MS of the board's own clock (the emulator's cycle count), however fast the host runs it.
    stopped_at, _ = uno.stats()
    while (now := uno.stats()[0]) < stopped_at + STOPPED_MS:
        assert time.monotonic() < deadline + TIMEOUT, f"the board's clock stood at {now} ms"
        time.sleep(0.01)
    assert reader.latest(timeout=0) is None and reader.stats.board_errors == 1  # nothing came while stopped
    reader.send_command("START")
    resumed = read(reader, 5)
    assert resumed[0].seq == last.seq + 1 and reader.stats.dropped == 0  # seq did not advance while stopped
    assert resumed[0].board_ms - last.board_ms >= STOPPED_MS  # millis() ran on meanwhile

    uno.send("reset")  # the ATmega328P resets mid-stream: B line, seq and millis() from 0
    frames = []
    while not frames or not frames[-1].status & Status.RESET:
        frames += read(reader, 1)
    frames += read(reader, 20)
    restart = [i for i, f in enumerate(frames) if f.status & Status.RESET]
    assert len(restart) == 1
    i = restart[0]
    assert frames[i].seq == 0 and abs(frames[i].board_ms - 50) <= 1
    assert [f.seq for f in frames[i:]] == list(range(len(frames) - i))
    s = reader.stats
    assert s.resets == 1 and s.dropped == 0 and s.corrupted == 0 and reader.boot == BootMsg(2, N, 80)
    _, chips = uno.stats()
    assert all(v[2:] == (0, 0, 0) for v in chips.values())  # across the reset too: no power-down, no bad read


# ---------------------------------------------------------------- the sketch's logic, natively


def host_run(built, *args: str) -> tuple[FrameDecoder, dict[int, dict[str, float]]]:
    done = subprocess.run([str(built[0] / "host_sketch"), *args], capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr
    decoder = FrameDecoder("host")
    decoder.feed(done.stdout, 0.0)
    chips = {}
    for line in done.stderr.decode().splitlines():
        words = line.split()
        chips[int(words[1])] = {k: float(v) for k, v in zip(words[2::2], words[3::2])}
    return decoder, chips


def test_firmware_logic_on_the_host_with_mocked_arduino_calls(built):
    """test/host_sketch.cpp: chip c's k-th conversion is BASE[c] + (k % 5) * STEP[c]; chip 3 stops at 500 ms."""
    base, step = [100000, -200000, 8388607, -5000], [3, -2, 0, 1]
    sps, phase_ms = np.array([80, 84, 88, 92]), np.array([3, 7, 1, 11])
    decoder, chips = host_run(
        built, "3020", "--stop", "3@500", "--cmd", "300:ID", "--cmd", "400:TARE", "--cmd", "2000:X"
    )
    frames = list(decoder.frames)
    assert decoder.boot == BootMsg(2, N, 80) and decoder.ident == IdentMsg("floorloc-hx711", 2, N, 80)
    assert [f.seq for f in frames] == list(range(60)) and [f.board_ms for f in frames] == [
        50 * (k + 1) for k in range(60)
    ]
    assert decoder.stats.corrupted == 0 and decoder.stats.garbage_bytes == 0
    counts = np.array([f.counts for f in frames])
    for c in range(N):
        assert set(counts[:, c]) <= {base[c] + k * step[c] for k in range(5)}, c  # exact bits, sign-extended
    assert counts.min() > COUNT_MIN and np.all(counts[:, 2] == COUNT_MAX)
    assert all(f.fresh[:3].all() for f in frames) and not any(f.fresh[3] for f in frames if f.board_ms > 520)
    sample = np.array([f.sample_ms for f in frames])[:, :3]
    delay = since_conversion(sample, sps[:3], phase_ms[:3])
    assert np.all((delay >= -1) & (delay <= 1))  # read within a ms of its end (the mock's millis() floors)
    last_conversion = phase_ms[3] + np.floor((500 - phase_ms[3]) * sps[3] / 1000) * 1000 / sps[3]
    assert decoder.stats.bad_ages == 0 and 0 <= frames[-1].ages[3] - (3000 - last_conversion) <= 1.5
    tare = [m for m in decoder.replies if isinstance(m, TareMsg)]
    assert len(tare) == 1
    # TARE at 400 ms: channel 3 stopped at 500 ms, so its mean is over its conversions until then.
    for c in range(3):
        assert base[c] + min(0, 4 * step[c]) <= tare[0].offsets[c] <= base[c] + max(0, 4 * step[c])
    assert tare[0].offsets[2] == COUNT_MAX
    assert [t for _, t in decoder.board_errors] == ["channel 3 timeout", "unknown command X"]
    for c, s in chips.items():
        assert s["missed"] == 0 and s["bad"] == 0 and s["reads"] == s["conversions"] > 0, c
        assert s["high_with_interrupts"] == 0 and s["max_high_us"] < 60, c  # never powers a chip down


def test_firmware_tare_without_data_and_long_commands_on_the_host(built):
    too_long = "A" * 70
    decoder, _ = host_run(built, "1700", "--stop", "1@0", "--cmd", "600:TARE", "--cmd", f"700:{too_long}")
    errors = [t for _, t in decoder.board_errors]
    assert errors == ["channel 1 timeout", "command too long", "tare failed: channel 1 no data"]
    assert not any(isinstance(m, TareMsg) for m in decoder.replies)
    assert all(not f.fresh[1] for f in decoder.frames)
