"""The serial reader against the simulated board, through a real pseudo-terminal and pyserial (no mocks).

The board runs 25x real time (a 50 ms frame every 2 ms).  Exact counts are asserted where the design
guarantees them (every corrupted line is one corrupted message and one dropped frame; a flood loses
nothing); timings only with wide margins.
"""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from floorloc.bench.fakeboard import FakeBoard
from floorloc.errors import FloorlocError
from floorloc.io.decoder import STUCK_FRAMES, Status
from floorloc.io.protocol import COUNT_MAX, COUNT_MIN, encode_frame
from floorloc.io.serial import BoardError, FrameReader
from floorloc.robot import GRAVITY

N = 4
LOAD = np.array([10.0, 20.0, 5.0, 0.0])  # [N]
NOISE = 0.02  # [N]: a 20 kg cell on an HX711 at 80 SPS, about 260 counts
SPEED = 25.0
TIMEOUT = 10.0  # [s] the most any single wait may take before a test fails


@pytest.fixture
def board():
    fake = FakeBoard(lambda t: LOAD, rng=np.random.default_rng(7), speed=SPEED, noise_std=NOISE)
    yield fake
    fake.close()


@pytest.fixture
def reader(board):
    with FrameReader(board.port, frame_timeout=TIMEOUT, reconnect_timeout=TIMEOUT) as r:
        yield r


def read(reader, n):
    out = []
    for _ in range(n):
        frame = reader.read_frame(timeout=TIMEOUT)
        assert frame is not None, f"no frame within {TIMEOUT} s"
        out.append(frame)
    return out


def read_queued(reader):
    """The frames the reader has already received (so its stats cover exactly what was returned)."""
    out = []
    while reader.queued:
        out.append(reader.read_frame(timeout=0))
    return out


def read_while(reader, keep_going):
    """Frames in order while ``keep_going(frames so far)``: wait for an effect, not for a frame count
    (how many frames are in flight when a fault is switched depends on the machine's load)."""
    out = []
    deadline = time.monotonic() + TIMEOUT
    while keep_going(out):
        assert time.monotonic() < deadline, "the expected frames did not come"
        out.extend(read(reader, 1))
    return out


def read_until(reader, seq):
    """Frames in order until one with seq >= ``seq``."""
    return read_while(reader, lambda out: not out or out[-1].seq < seq)


def trailing(frames, test):
    """How many of the last frames pass ``test``."""
    n = 0
    for f in reversed(frames):
        if not test(f):
            break
        n += 1
    return n


def good_history(board, start, stop):
    return [h for h in board.sent() if h.fault is None and start <= h.seq <= stop]


def assert_matches_history(frames, board):
    """Every frame the board sent intact between the first and last received is there, in order, exact."""
    sent = good_history(board, frames[0].seq, frames[-1].seq)
    assert [f.seq for f in frames] == [h.seq for h in sent]
    for f, h in zip(frames, sent):
        assert f.board_ms == h.ms
        assert tuple(f.counts) == h.counts
        assert tuple(f.fresh) == h.fresh


def test_every_frame_in_order(board, reader):
    board.start()
    frames = read(reader, 300)
    assert [f.seq for f in frames] == list(range(300))
    assert_matches_history(frames, board)
    s = reader.stats
    assert s.frames == 300 + reader.queued
    assert (s.corrupted, s.dropped, s.resets, s.reconnects, s.garbage_bytes, s.skipped) == (0, 0, 0, 0, 0, 0)
    # Only frame 0, before any conversion, is stale (80-92 SPS, 50 ms frames: every later frame is fresh).
    assert s.stale_channels == N and frames[0].status == Status.STALE and not frames[0].fresh.any()
    assert all(f.status == Status.OK for f in frames[1:])
    assert reader.boot is not None and reader.boot.n_channels == N and reader.n_channels == N
    # The board's clock: one frame period apart; the host's: monotonic.
    assert np.all(np.diff([f.board_ms for f in frames]) == 50)
    assert np.all(np.diff([f.host_time for f in frames]) >= 0)
    # Counts are offset + gain × load, to the noise.
    counts = np.array([f.counts for f in frames[1:]], dtype=float)
    expected = board.offsets + board.gains * LOAD
    assert np.all(np.abs(counts.mean(axis=0) - expected) < 5 * NOISE * board.gains / np.sqrt(len(counts)))
    assert not any(f.stuck.any() or f.saturated.any() for f in frames)


def test_corrupted_bytes_are_counted_and_good_frames_kept(board, reader):
    board.start()
    read(reader, 50)
    board.corrupt(5)
    frames = read_while(reader, lambda out: reader.stats.corrupted < 5 or len(out) < 50)
    s = reader.stats
    assert s.corrupted == 5 and s.dropped == 5 and s.garbage_bytes == 0
    assert sum(s.corrupt_reasons.values()) == 5 and "5 corrupted (" in s.summary()
    assert sum(h.fault == "corrupted" for h in board.sent()) == 5
    assert_matches_history(frames, board)
    marked = [f for f in frames if f.status & Status.CORRUPTED]
    assert len(marked) == 1 and marked[0].status & Status.DROPPED and marked[0].dropped == 5


def test_truncated_lines_are_counted_and_the_next_frame_kept(board, reader):
    board.start()
    read(reader, 50)
    board.truncate(3)
    frames = read_while(reader, lambda out: reader.stats.corrupted < 3 or len(out) < 50)
    s = reader.stats
    assert s.corrupted == 3 and s.dropped == 3 and s.garbage_bytes == 0
    assert_matches_history(frames, board)
    assert sum(f.dropped for f in frames) == 3


def test_garbage_is_counted_and_skipped(board, reader):
    board.start()
    read(reader, 20)
    board.send_raw(b"bootloader noise\r\n" + b"xy" + encode_frame(99, 0, 1, [1, 2, 3, 4])[:-6] + b"0000\r\n")
    frames = read_until(reader, 60)
    s = reader.stats
    assert s.garbage_bytes == len(b"bootloader noise") + 2
    assert s.corrupted == 1 and s.corrupt_reasons == {"bad CRC": 1}
    assert_matches_history(frames, board)
    board.send_raw(b"z" * 1000)  # no line end for a long while: the reader resynchronizes
    after = read(reader, 50)
    assert after[-1].seq - after[0].seq < 60 and reader.stats.garbage_bytes > 1000
    board.send_raw(np.random.default_rng(5).bytes(5000))  # line noise: counted, and frames carry on
    after = read(reader, 50)
    assert all(b.seq > a.seq for a, b in zip(after, after[1:])) and after[-1].seq - after[0].seq < 60
    assert reader.stats.resets == 0 and reader.stats.frames > 150


@pytest.mark.parametrize("boot_line", [True, False])
def test_board_reset_mid_stream(board, reader, boot_line):
    board.start()
    read(reader, 60)
    board.reset(boot_line=boot_line)
    frames = read_while(reader, lambda out: not out or not out[-1].status & Status.RESET)
    frames += read(reader, 60)
    restart = [i for i, f in enumerate(frames) if f.status & Status.RESET]
    assert len(restart) == 1
    i = restart[0]
    assert frames[i].seq == 0 and frames[i].board_ms == 0
    assert [f.seq for f in frames[i:]] == list(range(len(frames) - i))
    s = reader.stats
    assert s.resets == 1 and s.dropped == 0 and s.corrupted == 0


def test_unplug_and_replug(board, reader):
    board.start()
    before = read(reader, 100)
    board.unplug()
    timer = threading.Timer(0.8, board.replug)
    timer.start()
    try:
        after = read(reader, 150)
    finally:
        timer.join()
    frames = before + after
    seqs = [f.seq for f in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    s = reader.stats
    assert s.reconnects == 1 and s.resets == 0
    gaps = reader.gaps
    assert len(gaps) == 1 and 0.5 < gaps[0].duration < TIMEOUT
    marked = [f for f in frames if f.status & Status.GAP]
    assert len(marked) == 1 and marked[0].status & Status.DROPPED
    # Frames made while unplugged (and in flight) are counted as dropped: none unaccounted for.
    assert len(frames) + sum(f.dropped for f in frames) == frames[-1].seq + 1
    assert s.dropped >= sum(h.fault == "unplugged" for h in board.sent() if h.seq <= frames[-1].seq)
    after_gap = frames[frames.index(marked[0]) :]
    assert_matches_history(after_gap, board)


def test_unplug_of_a_usb_powered_board_is_a_reset(board, reader):
    board.start()
    read(reader, 50)
    board.unplug()
    time.sleep(0.3)
    board.replug(reset=True)
    frames = read(reader, 50)
    s = reader.stats
    assert s.reconnects == 1 and s.resets == 1
    marked = [f for f in frames if f.status & (Status.GAP | Status.RESET)]
    assert len(marked) == 1 and marked[0].status & Status.GAP and marked[0].status & Status.RESET


def test_stuck_channel(board, reader):
    board.start()
    frames = read(reader, 30)
    board.stick(2)
    frames += read_while(reader, lambda out: trailing(out, lambda f: f.stuck[2]) < 30)
    board.release(2)
    frames += read_while(reader, lambda out: trailing(out, lambda f: not f.stuck[2]) < 30)
    frames += read_queued(reader)
    # The reader's rule, recomputed: stuck once one fresh, unsaturated count has come STUCK_FRAMES times in a row.
    run, value, expected = 0, 0, []
    for f in frames:
        if f.fresh[2]:
            run = 0 if f.saturated[2] else run + 1 if f.counts[2] == value else 1
            value = f.counts[2]
        expected.append(run >= STUCK_FRAMES)
    got = [bool(f.stuck[2]) for f in frames]
    assert got == expected
    first = got.index(True)
    block = got[first:].index(False)
    assert first >= 30 + STUCK_FRAMES - 2 and block >= 30 and not any(got[first + block :])
    assert not any(f.stuck[[0, 1, 3]].any() for f in frames)
    s = reader.stats
    assert s.stuck_events == 1 and s.stuck_channels == sum(got)
    assert all(bool(f.status & Status.STUCK) == f.stuck.any() for f in frames)


def test_saturated_channel(board, reader):
    board.start()
    read(reader, 20)
    board.saturate(1)
    board.place_mass(3, 1000.0)  # 9.8 kN on a 12,950 counts/N cell: far past the upper rail
    frames = read_while(reader, lambda out: trailing(out, lambda f: f.saturated[1] and f.saturated[3]) < 20)
    board.release(1)
    board.clear()
    frames += read_while(reader, lambda out: trailing(out, lambda f: not f.saturated.any()) < 20)
    frames += read_queued(reader)
    at_rails = [(f.seq, c) for f in frames for c in range(N) if f.counts[c] in (COUNT_MAX, COUNT_MIN)]
    assert at_rails and {c for _, c in at_rails} == {1, 3}
    assert reader.stats.saturated_channels == sum(int(f.saturated.sum()) for f in frames) == len(at_rails)
    assert all(bool(f.status & Status.SATURATED) == f.saturated.any() for f in frames)
    assert reader.stats.stuck_events == 0  # a channel held at its rail is saturated, not stuck
    assert frames[-1].counts[3] < COUNT_MAX


def test_flood_faster_than_the_consumer(board, reader):
    """With keep_up the slow consumer skips (counted) instead of falling behind; nothing is lost."""
    board.start()
    read(reader, 10)
    board.flood(3000)
    time.sleep(0.001)
    board.corrupt(1)  # somewhere in the flood: its flags must reach the consumer through the skipping
    returned = []
    deadline = time.monotonic() + 3 * TIMEOUT
    while True:
        assert time.monotonic() < deadline
        flooding = board.flooding or board.pending_bytes > 0
        frame = reader.latest(timeout=TIMEOUT)
        assert frame is not None
        returned.append(frame)
        if not flooding and frame.seq >= board.seq - 3:  # caught up with the board once the flood is over
            break
        time.sleep(0.01)  # a consumer that can take 100 frames a second
    s = reader.stats
    assert s.dropped == 1 and s.corrupted == 1
    assert sum(f.dropped for f in returned) == 1
    assert [bool(f.status & Status.CORRUPTED) for f in returned].count(True) == 1
    assert s.frames == 10 + len(returned) + s.skipped
    assert s.skipped > 1500 and len(returned) < 1000
    assert sum(f.skipped for f in returned) == s.skipped
    assert all(bool(f.status & Status.SKIPPED) == (f.skipped > 0) for f in returned)
    seqs = [f.seq for f in returned]
    assert all(b > a for a, b in zip(seqs, seqs[1:]))
    # Caught up: one more call returns a frame within a few of the board's latest.
    frame = reader.latest(timeout=TIMEOUT)
    assert frame.seq >= board.seq - 3


def test_flood_in_order_keeps_every_frame(board, reader):
    board.start()
    read(reader, 10)
    board.flood(1000)
    frames = read_until(reader, 1100)
    assert [f.seq for f in frames] == list(range(10, frames[-1].seq + 1))
    assert reader.stats.dropped == 0 and reader.stats.skipped == 0


def test_identify_tare_and_commands(board, reader):
    board.start()
    read(reader, 5)
    ident = reader.identify()
    assert (ident.name, ident.version, ident.n_channels, ident.sps) == ("floorloc-fake", 2, N, 80)
    offsets = reader.tare()
    # The mean of ~20 fresh conversions: offset + gain × load to well within 6 standard errors.
    assert offsets.shape == (N,) and offsets.dtype == np.int64
    expected = board.offsets + board.gains * LOAD
    assert np.all(np.abs(offsets - expected) < 6 * NOISE * board.gains / np.sqrt(15))
    # Frames kept coming during both commands and were all kept.
    frames = read(reader, 100)
    assert frames[0].seq == 5 and [f.seq for f in frames] == list(range(5, 105))
    assert reader.stats.dropped == 0

    reader.send_command("STOP")
    reader.send_command("FOO")
    deadline = time.monotonic() + TIMEOUT
    while reader.stats.board_errors == 0:
        assert time.monotonic() < deadline
        reader.read_frame(timeout=0.05)
    assert reader.board_errors[-1][1] == "unknown command FOO"
    # The board answers in order (ack STOP, then the error): every frame sent before STOP is already queued.
    while reader.read_frame(timeout=0) is not None:
        pass
    assert not board.streaming
    last = board.seq
    reader.send_command("START")
    frames = read(reader, 20)
    assert frames[0].seq == last and reader.stats.dropped == 0


def test_tare_with_exact_offsets():
    """No noise, no load: the tare is each channel's offset, rounded."""
    with (
        FakeBoard(None, n_channels=3, rng=np.random.default_rng(3), speed=SPEED) as board,
        FrameReader(board.port, frame_timeout=TIMEOUT) as reader,
    ):
        assert np.array_equal(reader.tare(), np.rint(board.offsets).astype(np.int64))
        board.place_mass("s2", 1.5)
        counts = reader.tare()
        assert counts[1] == np.rint(board.offsets[1] + board.gains[1] * 1.5 * GRAVITY)
        cal = board.calibration()["sensors"]
        assert list(cal) == ["s1", "s2", "s3"] and cal["s2"]["channel"] == 1
        assert cal["s2"]["offset"] == board.offsets[1] and cal["s2"]["scale"] == board.gains[1]


def test_run_source_and_stop():
    """A simulated run drives the channels (held after it ends); stop() ends frames() cleanly."""
    t = np.arange(5) * 0.05
    readings = np.outer(np.arange(5), [1.0, 2.0])  # [N]
    run = SimpleNamespace(t=t, readings=readings, sensor_ids=("a", "b"))
    board = FakeBoard(run, rng=np.random.default_rng(1), speed=SPEED)
    try:
        with FrameReader(board.port, frame_timeout=TIMEOUT) as reader:
            board.start()
            got = []
            for frame in reader.frames():
                got.append(frame)
                if len(got) == 10:
                    reader.stop()
            assert len(got) == 10 and reader.read_frame(timeout=1) is None
            assert list(reader.frames()) == []
    finally:
        board.close()
    assert [f.seq for f in got] == list(range(10))
    counts = np.array([f.counts for f in got[1:]], dtype=float)
    newtons = (counts - board.offsets) / board.gains
    # Each conversion reads the run at the middle of its period, which the frame's ages (protocol 2) place.
    middle = np.array([f.sample_ms for f in got[1:]]) / 1000.0 - 0.5 / board.model.rates
    near = [readings[np.clip(np.searchsorted(t, middle + d, side="right") - 1, 0, 4), [0, 1]] for d in (-1e-3, 1e-3)]
    assert np.all((np.abs(newtons - near[0]) < 1e-3) | (np.abs(newtons - near[1]) < 1e-3))  # ages are whole ms
    assert list(board.calibration()["sensors"]) == ["a", "b"]


def test_wrong_channel_count_is_counted(board):
    with FrameReader(board.port, n_channels=3, frame_timeout=TIMEOUT) as reader:
        board.start()
        deadline = time.monotonic() + TIMEOUT
        while reader.stats.corrupted <= 10:  # lines, however slowly the host lets the board make them
            assert time.monotonic() < deadline, reader.stats
            assert reader.read_frame(timeout=0.05) is None
        s = reader.stats
        assert s.frames == 0 and s.corrupted > 10 and set(s.corrupt_reasons) == {"channel count changed"}


def test_max_frames_and_errors(board):
    with pytest.raises(BoardError, match="cannot open"):
        FrameReader(board.port + ".missing").open()
    with FrameReader(board.port, frame_timeout=0.5) as reader:
        board.start()
        assert len(list(reader.frames(max_frames=7))) == 7
        assert len(list(reader.frames(max_frames=3, keep_up=True))) == 3
        reader.send_command("STOP")
        with pytest.raises(BoardError, match="no frame"):
            while True:
                reader.read_frame()
        assert isinstance(BoardError("x"), FloorlocError)
    with pytest.raises(ValueError):
        FrameReader(board.port).send_command("id")


def test_a_stuck_channel_is_named_from_0(board, reader, caplog):
    board.start()
    read(reader, 5)
    board.stick(2)
    with caplog.at_level("WARNING", logger="floorloc.io.serial"):
        read_while(reader, lambda out: not any(f.stuck[2] for f in out))
    assert [r.getMessage().split(": ", 1)[1] for r in caplog.records] == ["channel 2 stuck at one count"]


def test_a_backlog_on_the_port_is_dropped_and_counted_as_such():
    """Frames that queued up on a port held open but not read (calibrate while a mass is placed) are dropped, every
    one of them, however slowly the host reads them; the frames after follow in order."""
    # 10x real time: the 60 frames of the backlog (3.8 kB) are made in 0.3 s, and the pty (about 20 kB) takes
    # them and more: the board makes at most a second's worth (200 frames) at once after a stall of the host.
    with (
        FakeBoard(lambda t: LOAD, rng=np.random.default_rng(7), speed=10.0, noise_std=NOISE) as board,
        FrameReader(board.port, frame_timeout=TIMEOUT) as reader,
    ):
        first = read(reader, 5)
        deadline = time.monotonic() + TIMEOUT
        while True:  # the reader does not read meanwhile
            waiting = board.seq
            if waiting > first[-1].seq + 60 and board.pending_bytes == 0:
                break  # the frames after first[-1] up to waiting - 1 are on the port, readable at once (and more are to come)
            assert time.monotonic() < deadline, "the backlog did not reach the port"
            time.sleep(0.001)
        frame = reader.skip_backlog(timeout=TIMEOUT)
        s = reader.stats
        assert frame is not None and frame.seq >= waiting - 1  # every frame waiting when it was called: dropped
        after = first[-1].seq  # the last frame read before
        assert s.backlog == frame.seq - after - 1 >= waiting - after - 2 and s.skipped == 0 and s.dropped == 0
        later = read(reader, 20)
    assert [f.seq for f in later] == list(range(frame.seq + 1, frame.seq + 21))
    assert reader.stats.backlog == s.backlog and reader.stats.skipped == 0 and "backlog" in s.summary()


def test_no_backlog_is_no_backlog(board, reader):
    """A reader that has taken every frame sent: the next one is current, and nothing is dropped."""
    board.start()
    deadline = time.monotonic() + TIMEOUT
    while board.seq < 5:
        assert time.monotonic() < deadline, "the board sent nothing"
        time.sleep(0.01)
    reader.send_command("STOP")
    while board.streaming:
        assert time.monotonic() < deadline, "the board did not stop"
        time.sleep(0.01)
    last = board.seq - 1  # the last frame the board sent
    read_until(reader, last - 1)  # every frame but the last taken: it alone is on the port (or queued)
    frame = reader.skip_backlog(timeout=TIMEOUT)
    assert frame is not None and frame.seq == last and reader.stats.backlog == 0
    reader.send_command("START")
    assert [f.seq for f in read(reader, 5)] == list(range(last + 1, last + 6)) and reader.stats.backlog == 0
