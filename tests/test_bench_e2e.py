"""The bench with no hardware: a simulated board on a pseudo-terminal -> record and live through pyserial
-> the recording localized -> evaluated against the simulator's truth."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import EXAMPLES

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]


def floorloc(*args, timeout=120):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    # 4x real time: 80 frames a second of board time 50 ms apart.
    proc = subprocess.Popen(
        [
            *CLI,
            "fake-board",
            SIM,
            "--duration",
            "120",
            "--speed",
            "4",
            "--seed",
            "5",
            "--calibration-out",
            str(d / "cal.toml"),
            "--truth-out",
            str(d / "truth"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    port = proc.stdout.readline().strip()
    assert port, proc.stderr.read()
    yield d, port
    proc.terminate()
    proc.wait(timeout=10)


def on_the_board(command, board, *args):
    """`floorloc COMMAND` (record or live) on the fake board with its perfect calibration, then ARGS."""
    d, port = board
    return floorloc(command, "--port", port, "--config", SIM, "--calibration", d / "cal.toml", *args)


def test_record_then_localize_reaches_the_simulated_accuracy(board):
    d, port = board
    res = on_the_board("record", board, "--out", d / "rec", "--max-frames", 320)
    assert res.returncode == 0, res.stderr
    assert "320 frames kept" in res.stderr and "corrupted" not in res.stderr
    lines = (d / "rec" / "frames.csv").read_text().splitlines()
    assert len(lines) == 321 and lines[0].endswith(
        ",seq,board_ms,status," + ",".join([f"raw_s{i}" for i in range(1, 10)] + [f"t_s{i}" for i in range(1, 10)])
    )

    res = floorloc("localize", SIM, d / "rec" / "frames.csv", "--out", d / "est.tum", "--seed", 1)
    assert res.returncode == 0, res.stderr
    # The recording's clock is the host's; the truth's is the board's (board_ms).
    data = np.loadtxt(d / "rec" / "frames.csv", delimiter=",", skiprows=1)
    header = lines[0].split(",")
    offset = float(np.median(data[:, header.index("board_ms")] / 1000 - data[:, 0]))
    res = floorloc(
        "evaluate",
        "--gt",
        d / "truth" / "groundtruth.tum",
        "--est",
        d / "est.tum",
        "--offset",
        repr(offset),
        "--max-dt",
        "0.02",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["n"] >= 300
    assert s["time_to_converge"] is not None and s["time_to_converge"] <= 3.0
    # The simulator reaches ~0.23 mm without controls; allow for quantization and host-time jitter.
    assert s["position_rmse_converged"] < 0.6e-3 and s["heading_rmse_converged"] < np.deg2rad(2)


def test_live_streams_a_pose_per_frame(board):
    d, port = board
    res = on_the_board(
        "live",
        board,
        "--out",
        d / "live.tum",
        "--max-frames",
        60,
        "--particles",
        3000,
    )
    assert res.returncode == 0, res.stderr
    poses = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(poses) == 60
    assert set(poses[0]) >= {"t", "x", "y", "theta", "std_xy", "std_theta", "latency", "skipped"}
    assert all(0 <= p["x"] <= 1.2 and 0 <= p["y"] <= 1.2 for p in poses)
    tum = [ln for ln in (d / "live.tum").read_text().splitlines() if ln and not ln.startswith("#")]
    assert len(tum) == 60
    assert "live:" in res.stderr and "frames" in res.stderr
    # Skipping is counted, never silent: the poses' skipped frames are the reader's.
    stats = next(ln for ln in res.stderr.splitlines() if ln.startswith("live: 60 poses; the reader saw"))
    frames = int(re.search(r"saw (\d+) frames", stats).group(1))
    skipped = int(m.group(1)) if (m := re.search(r"(\d+) skipped", stats)) else 0
    assert sum(p["skipped"] for p in poses) == skipped and frames >= 60 + skipped


def test_a_recording_through_faults_keeps_every_good_frame(tmp_path):
    # Corrupted bytes, a truncated line, a reset and an unplug while recording: every frame the reader
    # accepted is in frames.csv, flagged, and the file replays.
    from floorloc.bench.acquisition import record, recording_columns
    from floorloc.bench.calibration import Calibration
    from floorloc.bench.fakeboard import FakeBoard
    from floorloc.config import load_config
    from floorloc.floor import Floor
    from floorloc.io.decoder import Status
    from floorloc.io.recordings import read_frames
    from floorloc.io.serial import FrameReader

    cfg = load_config(SIM)
    floor = Floor(cfg)
    board = FakeBoard(
        lambda t: np.full(9, 10.9),
        rng=np.random.default_rng(2),
        n_channels=9,
        sensor_ids=cfg.sensor_ids,
        speed=20.0,
        noise_std=0.02,
    )
    truth = board.calibration()["sensors"]
    cal = Calibration(
        tuple(cfg.sensor_ids),
        np.arange(9),
        np.array([truth[s]["offset"] for s in cfg.sensor_ids]),
        np.array([truth[s]["scale"] for s in cfg.sensor_ids]),
    )
    faults = {40: lambda: board.corrupt(2), 80: lambda: board.truncate(1), 120: board.reset, 160: board.unplug}
    with board, FrameReader(board.port, reconnect_interval=0.05) as reader:

        def on_frame(k, frame):
            if k in faults:
                faults[k]()
            if k == 160:
                import threading

                threading.Timer(0.3, board.replug).start()

        summary = record(reader, floor, cal, tmp_path, max_frames=260, on_frame=on_frame)
        stats = reader.stats
    assert summary["frames_kept"] == 260
    assert stats.corrupted >= 3 and stats.resets >= 1 and stats.reconnects == 1
    rec = read_frames(
        tmp_path / "frames.csv", sensor_ids=cfg.sensor_ids, extra_columns=recording_columns(cfg.sensor_ids)
    )
    assert len(rec.t) == 260 and np.all(np.diff(rec.t) > 0)
    status = rec.extra["status"].astype(int)
    for flag in (Status.CORRUPTED, Status.RESET, Status.GAP):
        assert np.any(status & int(flag)), flag
    fresh = (status & int(Status.STALE)) == 0  # at boot a channel repeats 0 until its first conversion: flagged
    assert fresh.sum() >= 255
    assert rec.readings[fresh] == pytest.approx(np.full((fresh.sum(), 9), 10.9), abs=0.2)
