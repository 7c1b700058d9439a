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

pytest.importorskip("serial")

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]


def floorloc(*args, timeout=120):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    d = tmp_path_factory.mktemp("bench")
    # 4x real time: 80 frames a second of board time 50 ms apart.
    proc = subprocess.Popen([*CLI, "fake-board", SIM, "--duration", "120", "--speed", "4", "--seed", "5",
                             "--calibration-out", str(d / "cal.toml"), "--truth-out", str(d / "truth")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    port = proc.stdout.readline().strip()
    assert port, proc.stderr.read()
    yield d, port
    proc.terminate()
    proc.wait(timeout=10)


def test_record_then_localize_reaches_the_simulated_accuracy(board):
    d, port = board
    res = floorloc("record", "--port", port, "--config", SIM, "--calibration", d / "cal.toml", "--out", d / "rec",
                   "--max-frames", 320)
    assert res.returncode == 0, res.stderr
    assert "320 frames kept" in res.stderr and "corrupted" not in res.stderr
    lines = (d / "rec" / "frames.csv").read_text().splitlines()
    assert len(lines) == 321 and lines[0].endswith(",seq,board_ms,status," + ",".join(f"raw_s{i}" for i in range(1, 10)))

    res = floorloc("localize", SIM, d / "rec" / "frames.csv", "--out", d / "est.tum", "--seed", 1)
    assert res.returncode == 0, res.stderr
    # The recording's clock is the host's; the truth's is the board's (board_ms).
    data = np.loadtxt(d / "rec" / "frames.csv", delimiter=",", skiprows=1)
    header = lines[0].split(",")
    offset = float(np.median(data[:, header.index("board_ms")] / 1000 - data[:, 0]))
    res = floorloc("evaluate", "--gt", d / "truth" / "groundtruth.tum", "--est", d / "est.tum", "--offset", repr(offset),
                   "--max-dt", "0.02", "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)
    assert s["n"] >= 300
    assert s["time_to_converge"] is not None and s["time_to_converge"] <= 3.0
    # The simulator reaches ~0.23 mm without controls; allow for quantization and host-time jitter.
    assert s["position_rmse_converged"] < 0.6e-3 and s["heading_rmse_converged"] < np.deg2rad(2)


def test_live_streams_a_pose_per_frame(board):
    d, port = board
    res = floorloc("live", "--port", port, "--config", SIM, "--calibration", d / "cal.toml", "--out", d / "live.tum",
                   "--max-frames", 60, "--particles", 3000)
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
