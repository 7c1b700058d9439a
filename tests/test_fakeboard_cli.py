"""The fake board as a user drives it: events (parsed, scheduled, typed on stdin), the robot, the true
trajectory in the recordings' time base, and a clean exit that leaves nothing behind.

The board model and the event grammar are tested without a pty; the rest through the real CLI in a
subprocess (``floorloc fake-board``) and a FrameReader on its port, with TMPDIR pointed at the test's
own folder so that what the board leaves there can be listed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc.bench.fakeboard import (
    ACTIONS,
    DIR_PREFIX,
    BoardModel,
    EventError,
    EventParser,
    FakeBoard,
    Scene,
)
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.io.protocol import COUNT_MAX, COUNT_MIN
from floorloc.robot import GRAVITY

REAL = str(EXAMPLES / "paper_real.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
TIMEOUT = 10.0  # [s] the most any single wait may take before a test fails


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(REAL))


@pytest.fixture
def parser(floor):
    return EventParser(floor.cfg.sensor_ids, floor)


# ----------------------------------------------------------------------------- the grammar


def test_every_action_parses(parser, floor):
    events = parser.parse_list(
        "0.5 mass 2 at c3; 1 mass 0.25 at 0.3, 0.2; 2 clear; 3 robot drive; 4 robot still; 5 robot still 0.3,0.3,1.5;"
        " 6 robot none; 7 corrupt; 8 corrupt 3; 9 truncate 2; 10 reset; 11 reset noboot; 12 unplug; 13 unplug 1.5;"
        " 14 replug; 15 replug reset; 16 stick 2; 17 stick c4; 18 saturate 1; 19 saturate c2 low; 20 release 1;"
        " 21 flood 100; 22 garbage 50; 23 STOP; mass 1 at c1"
    )
    got = [(e.time, e.action, e.args) for e in events]
    x3, y3 = floor.cfg.sensors[2].position
    assert got[:2] == [(0.5, "mass", (2.0, x3, y3, "c3")), (1.0, "mass", (0.25, 0.3, 0.2, None))]
    assert got[2:5] == [(2.0, "clear", ()), (3.0, "robot", ("drive", None)), (4.0, "robot", ("still", None))]
    assert got[5][:2] == (5.0, "robot") and got[5][2][0] == "still"
    assert np.array_equal(got[5][2][1], [0.3, 0.3, 1.5])
    assert got[6:] == [
        (6.0, "robot", ("none", None)),
        (7.0, "corrupt", (1,)),
        (8.0, "corrupt", (3,)),
        (9.0, "truncate", (2,)),
        (10.0, "reset", (True,)),
        (11.0, "reset", (False,)),
        (12.0, "unplug", (None,)),
        (13.0, "unplug", (1.5,)),
        (14.0, "replug", (False,)),
        (15.0, "replug", (True,)),
        (16.0, "stick", (2,)),
        (17.0, "stick", (3,)),
        (18.0, "saturate", (1, True)),
        (19.0, "saturate", (1, False)),
        (20.0, "release", (1,)),
        (21.0, "flood", (100,)),
        (22.0, "garbage", (50,)),
        (23.0, "stop", ()),
        (None, "mass", (1.0, 0.05, 0.05, "c1")),
    ]
    assert {e.action for e in events} == set(ACTIONS)
    assert events[1].text == "1 mass 0.25 at 0.3, 0.2"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("2 mas 2 at c1", "unknown action 'mas'"),
        ("2 mass two at c1", "KG must be a number (got 'two')"),
        ("2 mass 0 at c1", "KG must be > 0"),
        ("2 mass 2 on c1", "expected 'at'"),
        ("2 mass 2 at c9", "no sensor 'c9' (the floor has c1, c2, c3, c4)"),
        ("2 mass 2 at 0.7,0.1", "(0.7, 0.1) is off the plate [0, 0.6] x [0, 0.6]"),
        ("-1 clear", "T must be >= 0"),
        ("2", "no action after the time"),
        ("2 robot fly", "expected 'robot drive', 'robot still [X,Y,THETA]' or 'robot none' (got 'fly')"),
        ("2 robot still 0.01,0.3,0", "robot.wheels[2] is at"),
        ("2 robot still 0.3,0.3", "expected X,Y,THETA, 3 numbers separated by commas"),
        ("2 corrupt 0", "N must be a whole number >= 1 (got '0')"),
        ("2 flood", "expected a number of frames N"),
        ("2 stick 4", "no channel '4': channels are 0..3 or a sensor id"),
        ("2 saturate 1 high", "unexpected 'high' after saturate"),
        ("2 unplug soon", "SECONDS must be a number (got 'soon')"),
        ("2 clear now", "unexpected 'now' after clear"),
    ],
)
def test_a_bad_event_is_one_line_naming_it_and_its_place(parser, text, problem):
    with pytest.raises(EventError) as err:
        parser.parse_list(f"1 clear; {text}; 3 clear")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"--events event 2: {text!r}: ")
    assert problem in message


def test_an_events_file_with_comments_and_its_line_numbers(parser, tmp_path):
    path = tmp_path / "events.txt"
    path.write_text("# calibration\n1 mass 2 at c1   # over the first cell\n\n3 clear; 4 robot drive\n")
    events = parser.parse_file(path)
    assert [(e.time, e.action) for e in events] == [(1.0, "mass"), (3.0, "clear"), (4.0, "robot")]
    path.write_text("1 clear\n# fine\n2 robot still 0.3,0.3\n")
    with pytest.raises(EventError, match=rf"^{path}:3: '2 robot still 0.3,0.3': expected X,Y,THETA"):
        parser.parse_file(path)
    with pytest.raises(EventError, match="no such file"):
        parser.parse_file(tmp_path / "missing.txt")


def test_the_robot_needs_a_run_to_drive(floor):
    with pytest.raises(EventError, match="cannot drive"):
        EventParser(floor.cfg.sensor_ids, floor, can_drive=False).parse("robot drive", "stdin line 1")


# ----------------------------------------------------------------------------- the model, no pty


def test_the_board_model_without_a_pty():
    model = BoardModel(lambda t: np.array([1.0, 2.0, 0.0]), rng=np.random.default_rng(4), n_channels=3)
    fresh, counts = model.convert(0.0)
    assert not fresh.any() and not counts.any()  # before any conversion: 0, stale
    fresh, counts = model.convert(0.05)  # 80-92 SPS: every channel has converted by 50 ms
    assert fresh.all()
    assert np.array_equal(counts, np.rint(model.offsets + model.gains * [1.0, 2.0, 0.0]))
    model.place_mass("s3", 0.5)
    model.stick(0)
    model.saturate(1, high=False)
    fresh, counts = model.convert(0.1)
    assert counts[2] == np.rint(model.offsets[2] + model.gains[2] * 0.5 * GRAVITY)
    assert counts[1] == COUNT_MIN and fresh.all()
    stuck = counts[0]
    model.clear()
    fresh, counts = model.convert(0.11)  # 10 ms later: channel 2 may not have converted again
    assert counts[0] == stuck and counts[1] == COUNT_MIN
    model.release(1)
    model.saturate(0)
    assert model.convert(0.2)[1][0] == COUNT_MAX
    assert model.convert(0.25)[1][2] == np.rint(model.offsets[2])
    with pytest.raises(FloorlocError, match="no channel 3"):
        model.stick(3)


def test_the_scene_drives_parks_and_leaves(floor):
    from floorloc.sim import simulate

    rng = np.random.default_rng(3)
    run = simulate(floor, "figure8", 10.0, rng=rng)
    scene = Scene(floor, run, robot="drive", rng=rng)
    assert np.array_equal(scene.newtons(0.0), run.readings[0]) and np.array_equal(scene.pose(0.5), run.truth[10])
    span = run.t[-1] + 0.05
    assert np.array_equal(scene.pose(span + 0.5), run.truth[10])  # it loops
    scene.set_robot("still", 2.0)  # parks where it stands
    assert np.array_equal(scene.pose(5.0), run.truth[40])
    weight = floor.robot.loads.sum()
    assert scene.newtons(5.0).sum() == pytest.approx(weight, abs=0.05)
    scene.set_robot("drive", 3.0)  # from the run's start again
    assert np.array_equal(scene.pose(3.0), run.truth[0]) and np.array_equal(scene.pose(3.25), run.truth[5])
    scene.set_robot("none", 4.0)
    assert scene.pose(4.0) is None
    assert np.all(np.abs(scene.newtons(4.0)) < 6 * floor.noise_std)
    scene.set_robot("still", 5.0)  # from off the floor: to the still pose, the plate's centre
    assert np.array_equal(scene.pose(5.0), [0.3, 0.3, 0.0])
    with pytest.raises(FloorlocError, match="cannot drive"):
        Scene(floor, None, robot="drive", rng=rng)


def test_frames_sent_with_no_reader_are_lost_not_queued():
    with FakeBoard(None, n_channels=2, rng=np.random.default_rng(1), speed=25.0) as board:
        from floorloc.io.serial import FrameReader

        deadline = time.monotonic() + TIMEOUT
        while board.frames_made < 20:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        with FrameReader(board.port, frame_timeout=TIMEOUT) as reader:
            first = reader.read_frame(timeout=TIMEOUT)
        lost = [h for h in board.sent() if h.fault == "no reader"]
        assert len(lost) >= 20 and first.seq > lost[-1].seq - 5
        assert first.seq >= 20  # the reader saw the board's present, not a backlog from its boot


def test_a_tare_failure_names_its_channel_from_0():
    from floorloc.io.serial import BoardError, FrameReader

    board = FakeBoard(None, n_channels=4, rng=np.random.default_rng(2), speed=10.0)
    board.model.rates[2], board.model.phases[2] = 1e-6, 1e6  # [Hz], [s]: channel 2 never converts
    with board, FrameReader(board.port, frame_timeout=TIMEOUT) as reader:
        assert reader.read_frame(timeout=TIMEOUT) is not None
        with pytest.raises(BoardError, match=r"the board says: tare failed: channel 2 no data$"):
            reader.tare(timeout=TIMEOUT)


def test_a_scene_names_the_channels_and_is_not_drawn_from_before_a_frame(floor):
    rng = np.random.default_rng(5)
    scene = Scene(floor, None, robot="none", rng=rng)
    state = rng.bit_generator.state
    model = BoardModel(scene, rng=np.random.default_rng(6))
    assert model.sensor_ids == list(floor.cfg.sensor_ids) and model.n_channels == len(floor.cfg.sensors)
    assert rng.bit_generator.state == state
    with pytest.raises(FloorlocError, match="n_channels 2 but the source names"):
        BoardModel(scene, rng=np.random.default_rng(6), n_channels=2)


# ----------------------------------------------------------------------------- through the CLI


class Board:
    """``floorloc fake-board`` in a subprocess with its own TMPDIR; ``port`` once it has printed it."""

    def __init__(self, tmp_path, *args, stdin=subprocess.PIPE):
        self.tmp = tmp_path / "tmp"
        self.tmp.mkdir(exist_ok=True)
        env = {**os.environ, "TMPDIR": str(self.tmp)}
        self.proc = subprocess.Popen(
            [*CLI, "fake-board", *map(str, args)],
            stdin=stdin,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.port = self.proc.stdout.readline().strip()
        assert self.port, self.proc.communicate(timeout=TIMEOUT)[1]

    def type(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def apply(self, line: str) -> None:
        """Type an event and wait until the board says it applied it."""
        self.type(line)
        deadline = time.monotonic() + TIMEOUT
        while not (said := self.proc.stderr.readline()).rstrip().endswith(f"{line}: done"):
            assert said and time.monotonic() < deadline, f"the board did not apply {line!r}"

    def finish(self) -> tuple[int, str]:
        """Wait for it to end: (exit status, stderr).  The bound is three waits: its exit joins the board's
        thread (up to one wait) and, on a loaded machine, a fresh clone's first runs compile as they start."""
        try:
            _, err = self.proc.communicate(timeout=3 * TIMEOUT)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode, err

    def leftovers(self) -> list[str]:
        return sorted(p.name for p in self.tmp.iterdir() if p.name.startswith(DIR_PREFIX))


def reader_for(port, **kw):
    from floorloc.io.serial import FrameReader

    kw.setdefault("frame_timeout", TIMEOUT)
    return FrameReader(port, reconnect_interval=0.05, reconnect_timeout=TIMEOUT, **kw)


def frames_until(reader, done):
    """Frames in order until ``done(frames so far)``; None from the reader ends them too."""
    out = []
    deadline = time.monotonic() + 3 * TIMEOUT
    while not done(out):
        assert time.monotonic() < deadline, "the expected frames did not come"
        frame = reader.read_frame(timeout=TIMEOUT)
        if frame is None:
            break
        out.append(frame)
    return out


def until_exit(reader, proc):
    """Frames until the board's process has ended."""
    out = []
    deadline = time.monotonic() + 3 * TIMEOUT
    while proc.poll() is None:
        assert time.monotonic() < deadline, "the board did not stop"
        frame = reader.read_frame(timeout=0.1)
        if frame is not None:
            out.append(frame)
    return out


def newtons(cal, frames):
    return np.array([cal.to_newtons(f.counts) for f in frames]).reshape(-1, len(cal.sensor_ids))


def test_scheduled_events_through_the_cli(tmp_path):
    from floorloc.bench.calibration import load_calibration

    cfg = load_config(REAL)
    # Board time; the first event 2 s of host time after the start (speed 2), so that a reader starved on a busy
    # machine still opens before it (the waits below are failure bounds only, never the board's pace).
    events = "4 mass 2 at c1; 6 corrupt 2; 7 unplug 1; 9.5 stop"
    board = Board(tmp_path, REAL, "--robot", "none", "--speed", 2, "--seed", 3, "--calibration-out",
                  tmp_path / "cal.toml", "--events", events)  # fmt: skip
    cal = load_calibration(tmp_path / "cal.toml", cfg)
    with reader_for(board.port) as reader:
        frames = frames_until(reader, lambda out: out and out[-1].board_ms >= 9000)  # after the replug
        stats = reader.stats
        until_exit(reader, board.proc)
    rc, err = board.finish()
    assert rc == 0, err
    assert "Traceback" not in err and "t = 9.500 s: 9.5 stop: done" in err
    ms = np.array([f.board_ms for f in frames])
    assert ms[0] < 3500, "the reader opened after the first event"
    z = newtons(cal, frames)
    before, after = z[(ms > ms[0] + 100) & (ms < 4000)], z[(ms >= 4100) & (ms < 7000)]
    assert len(before) > 10 and len(after) > 10
    assert np.all(np.abs(before) < 0.05)
    # 2 kg over c1 (channel 0), 5 cm in from the corner of a free plate on four cells: most on c1, all in all its weight.
    assert after[:, 0].mean() > 0.9 * 2 * GRAVITY
    assert after.sum(axis=1).mean() == pytest.approx(2 * GRAVITY, abs=0.05)
    assert stats.corrupted == 2 and stats.reconnects == 1 and stats.resets == 0
    assert board.leftovers() == []


def test_a_bad_event_is_one_error_line_and_leaves_nothing(tmp_path):
    gt, cal = tmp_path / "gt.tum", tmp_path / "cal.toml"
    res = subprocess.run(
        [*CLI, "fake-board", REAL, "--events", "1 clear; 2 mass 2 at c9", "--groundtruth-out", gt,
         "--calibration-out", cal],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.splitlines() == [
        "error: --events event 2: '2 mass 2 at c9': no sensor 'c9' (the floor has c1, c2, c3, c4)"
    ]
    assert not gt.exists() and not cal.exists()
    events = tmp_path / "events.txt"
    events.write_text("1 clear\n2 flod 3\n")
    res = subprocess.run([*CLI, "fake-board", REAL, "--events-file", events], capture_output=True, text=True,
                         timeout=60, stdin=subprocess.DEVNULL)  # fmt: skip
    assert res.returncode == 1 and len(res.stderr.splitlines()) == 1
    assert res.stderr.startswith(f"error: {events}:2: '2 flod 3': unknown action 'flod'")
    res = subprocess.run([*CLI, "fake-board", REAL, "--empty", "--robot", "drive"], capture_output=True, text=True,
                         timeout=60, stdin=subprocess.DEVNULL)  # fmt: skip
    assert res.returncode == 1 and res.stderr.splitlines() == ["error: --empty is --robot none, not --robot drive"]


def test_typed_events_park_and_drive_the_robot(tmp_path):
    from floorloc.bench.calibration import load_calibration

    cfg = load_config(REAL)
    board = Board(tmp_path, REAL, "--robot", "still", "--still-pose", "0.2,0.3,0.5", "--speed", 4,
                  "--calibration-out", tmp_path / "cal.toml")  # fmt: skip
    cal = load_calibration(tmp_path / "cal.toml", cfg)
    weight = 1.0 * GRAVITY
    with reader_for(board.port) as reader:
        still = newtons(cal, frames_until(reader, lambda out: len(out) >= 40)[1:])
        board.type("robot drive")
        board.type("mass 2 at c9")  # a typo: one error line, and the board carries on
        moving = newtons(cal, frames_until(reader, lambda out: len(out) >= 120))
        board.type("robot none")
        gone = frames_until(reader, lambda out: len(out) >= 2 and newtons(cal, out[-2:]).sum() < 0.2 * weight)
        empty = newtons(cal, frames_until(reader, lambda out: len(out) >= 20))
        board.type("stop")
        until_exit(reader, board.proc)
    rc, err = board.finish()
    assert rc == 0, err
    # Parked: the robot's weight, constant to the cells' noise (4.9 mN); driving: the load moves between cells.
    assert still.sum(axis=1) == pytest.approx(np.full(len(still), weight), abs=0.05)
    assert np.all(np.ptp(still, axis=0) < 0.1)
    assert np.all(np.ptp(moving[-60:], axis=0) > 0.5)
    assert gone and np.all(np.abs(empty) < 0.05)
    assert "error: stdin line 2: 'mass 2 at c9': no sensor 'c9'" in err
    assert "robot drive: done" in err and "robot none: done" in err and "stop: done" in err


def test_groundtruth_in_the_recordings_time_base(tmp_path):
    from floorloc.bench.acquisition import BoardClock
    from floorloc.io.recordings import read_tum

    gt, truth = tmp_path / "gt.tum", tmp_path / "truth"
    board = Board(tmp_path, REAL, "--robot", "drive", "--speed", 1, "--groundtruth-out", gt, "--truth-out", truth)

    def complete_lines():
        text = gt.read_text()
        return [ln for ln in text.split("\n")[:-1] if ln and not ln.startswith("#")]

    clock = BoardClock()
    with reader_for(board.port) as reader:
        frames = frames_until(reader, lambda out: len(out) >= 30)
        times = [clock.update(f)[0] for f in frames]
        n_then = len(complete_lines())
        more = frames_until(reader, lambda out: len(out) >= 10)
        n_later = len(complete_lines())
        board.type("robot none")
        deadline = time.monotonic() + TIMEOUT
        while True:  # until the lines stop: then 10 more frames write none
            n_off = len(complete_lines())
            frames_until(reader, lambda out: len(out) >= 3)
            if len(complete_lines()) == n_off:
                break
            assert time.monotonic() < deadline
        frames_until(reader, lambda out: len(out) >= 10)
        n_after = len(complete_lines())
        board.type("stop")
        until_exit(reader, board.proc)
    rc, err = board.finish()
    assert rc == 0, err
    assert 30 <= n_then < n_later and n_after == n_off  # appended as it runs; nothing while the robot is away
    t_gt, poses = read_tum(gt)
    assert np.all(np.diff(t_gt) > 0)
    # One line per frame from the board's boot (no reset here): line k is frame seq k.
    seqs = np.array([f.seq for f in frames])
    assert np.max(np.abs(t_gt[seqs] - np.array(times))) < 0.02
    assert abs(t_gt[0] - time.time()) < 120  # Unix seconds, not board seconds
    assert np.all(np.abs(np.diff(t_gt[:n_then]) - 0.05) < 1e-6)
    # The poses are the simulated run's (its t = board time since the robot began to drive).
    t_run, run_poses = read_tum(truth / "groundtruth.tum")
    assert np.allclose(poses[:n_then], run_poses[:n_then]) and np.ptp(poses[:n_then, 0]) > 0.01
    assert len(more) == 10


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_it_cleanly_and_leaves_nothing_in_tmp(tmp_path, signum):
    board = Board(tmp_path, REAL, "--empty", "--speed", 4, stdin=subprocess.DEVNULL)
    assert os.path.islink(board.port) and board.leftovers()
    with reader_for(board.port) as reader:
        time.sleep(0.5)  # stdin at its end already: the board streams on
        assert len(frames_until(reader, lambda out: len(out) >= 20)) == 20
    board.proc.send_signal(signum)
    rc, err = board.finish()
    assert rc == 0 and "Traceback" not in err, err
    assert board.leftovers() == [] and not os.path.lexists(board.port)


def test_calibrate_walked_through_its_prompts(tmp_path):
    """docs/hardware.md's calibration, rehearsed: each prompt of `floorloc calibrate` answered on the board."""
    import re
    import select

    from floorloc.bench.calibration import load_calibration

    cfg = load_config(REAL)
    board = Board(tmp_path, REAL, "--robot", "none", "--speed", 4, "--calibration-out", tmp_path / "true.toml")
    calibrate = subprocess.Popen(
        [*CLI, "calibrate", "--port", board.port, "--config", REAL, "--mass", "2", "--out", tmp_path / "cal.toml"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    out, seen, prompts = b"", 0, []
    deadline = time.monotonic() + 6 * TIMEOUT
    try:
        while calibrate.poll() is None:
            assert time.monotonic() < deadline, out.decode()
            if not select.select([calibrate.stdout], [], [], 0.1)[0]:
                continue
            out += os.read(calibrate.stdout.fileno(), 4096)
            while (m := re.compile(rb"press Enter[^.]*\.").search(out, seen)) is not None:
                prompt = out[seen : m.end()].decode().strip().splitlines()[-1]
                seen = m.end()
                prompts.append(prompt)
                board.apply("clear")
                if m := re.search(r"over sensor (\S+) at", prompt):
                    board.apply(f"mass 2 at {m.group(1)}")
                calibrate.stdin.write(b"\n")
                calibrate.stdin.flush()
        out += calibrate.stdout.read()
        assert calibrate.wait(TIMEOUT) == 0, calibrate.stderr.read().decode()
    finally:
        if calibrate.poll() is None:
            calibrate.kill()
            calibrate.wait()
        calibrate.stdout.close()
        calibrate.stderr.close()
        calibrate.stdin.close()
        board.type("stop")
    rc, err = board.finish()
    assert rc == 0, err
    assert len(prompts) == 6 and "Place 2000 g over sensor c1 at (0.05, 0.05) m" in prompts[1]
    cal, true = load_calibration(tmp_path / "cal.toml", cfg), load_calibration(tmp_path / "true.toml", cfg)
    assert np.array_equal(cal.channels, true.channels)
    assert cal.scales == pytest.approx(true.scales, rel=5e-3)
    assert cal.offsets == pytest.approx(true.offsets, abs=300)
