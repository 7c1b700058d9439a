"""``live`` on the fake board with everything around it: the robot's commands in over UDP (``--controls``), every
estimate out over UDP (``--publish``), the browser view's stream (``--view``, read by a websocket client) and an
MCAP file (``--mcap``).  Known-controls mode engages when commands come, is as accurate as offline ``localize``
with the same commands, and flips back (the poses say so) when they stop; garbage datagrams are counted, never
fatal; the view's tab gets every estimate."""

from __future__ import annotations

import asyncio
import importlib.util
import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import EXAMPLES
from websockets.asyncio.client import connect

from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.io.recordings import read_controls, read_frames, read_tum
from floorloc.io.udp import STALE, ControlReceiver, parse_udp
from floorloc.localization import Options, controls_for_frames, localize
from floorloc.view.encode import decode_frame

SIM = str(EXAMPLES / "paper_sim.toml")
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
GARBAGE = [
    b"\xff\xfe\x00",
    b"not json",
    b'{"t": 1, "v": "fast", "omega": 0}',
    b"[1, 2, 3]",
    b'{"t": NaN, "v": 0, "omega": 0}',
]
FRAMES = 80  # poses live prints (4 s)
STOP_AFTER = 40  # the robot stops sending once this many estimates have come back
PARTICLES = 2000


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_urls_and_malformed_commands():
    assert parse_udp("udp://127.0.0.1:9870", "--controls") == ("127.0.0.1", 9870)
    for bad in ("tcp://127.0.0.1:1", "udp://127.0.0.1", "udp://:5", "udp://h:99999", "127.0.0.1:5"):
        with pytest.raises(FloorlocError, match=r"^--controls .*: expected udp://HOST:PORT"):
            parse_udp(bad, "--controls")
    rx = ControlReceiver("127.0.0.1", 0)
    try:
        for g in GARBAGE:
            rx.feed(g)
        rx.feed(b'{"t": 10.0, "v": 0.1, "omega": 0.2}\n{"t": 10.05, "v": 0.2, "omega": 0.3}')
        assert (rx.received, rx.malformed) == (2, len(GARBAGE))
        assert rx.command_at(10.06) == (0.2, 0.3) and rx.command_at(10.02) == (0.1, 0.2)
        assert rx.command_at(9.9) is None and rx.command_at(10.05 + STALE + 0.01) is None
        with pytest.raises(FloorlocError, match=rf"^--controls udp://127.0.0.1:{rx.port}: cannot listen \(in use\)$"):
            ControlReceiver("127.0.0.1", rx.port)
    finally:
        rx.close()


def test_live_takes_commands_over_udp_and_every_estimate_goes_out(tmp_path):
    with_mcap = all(importlib.util.find_spec(m) for m in ("foxglove", "mcap"))  # the [test] extra
    board = subprocess.Popen(
        [*CLI, "fake-board", SIM, "--duration", "8", "--seed", "4", "--no-stdin-events"]
        + ["--calibration-out", tmp_path / "cal.toml", "--truth-out", tmp_path / "truth"]
        + ["--groundtruth-out", tmp_path / "gt.tum"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    publish_port = free_udp_port()
    controls_port = None
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", publish_port))
    listener.settimeout(0.5)
    published: list[dict] = []
    done = threading.Event()
    last_sent = [np.inf]  # board time [s] of the last command sent

    def listen():
        while not done.is_set():
            try:
                published.append(json.loads(listener.recv(65_507)))
            except TimeoutError:
                continue

    def robot():
        """The robot's commands, stamped in the recordings' time (the board's first frame + board time)."""
        t_u, u = read_controls(tmp_path / "truth" / "controls.csv")
        while not (tmp_path / "gt.tum").exists() or len(read_tum(tmp_path / "gt.tum")[0]) == 0:
            time.sleep(0.01)
        epoch = read_tum(tmp_path / "gt.tum")[0][0] - t_u[0]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for g in GARBAGE:
                s.sendto(g, ("127.0.0.1", controls_port))
            for t, (v, w) in zip(t_u, u):
                if len(published) >= STOP_AFTER or done.is_set():
                    return
                while time.time() < epoch + t - 0.1:  # sent a little ahead of the frame it drives
                    time.sleep(0.005)
                s.sendto(json.dumps({"t": epoch + t, "v": v, "omega": w}).encode(), ("127.0.0.1", controls_port))
                last_sent[0] = t

    async def tab(url):
        got = []
        async with connect(url) as ws:
            try:
                while True:
                    m = await asyncio.wait_for(ws.recv(), 20)
                    if isinstance(m, bytes):
                        got.append(decode_frame(m)[0])
            except Exception:  # the server closes when live ends
                pass
        return got

    threads = [threading.Thread(target=f, daemon=True) for f in (listen, robot)]
    try:
        port = board.stdout.readline().strip()
        assert port, board.stderr.read()
        live = subprocess.Popen(
            [*CLI, "live", SIM, "--port", port, "--calibration", tmp_path / "cal.toml", "--particles", str(PARTICLES)]
            + ["--max-frames", str(FRAMES), "--controls", "udp://127.0.0.1:0"]
            + ["--publish", f"udp://127.0.0.1:{publish_port}", "--view", "--view-port", "0"]
            + (["--mcap", tmp_path / "live.mcap"] if with_mcap else []),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = live.stderr.readline()
        assert line.startswith("controls: listening on udp://127.0.0.1:"), line + live.stderr.read()
        controls_port = int(line.rsplit(":", 1)[1])
        line = live.stderr.readline()
        assert line.startswith("view: http://127.0.0.1:"), line
        for th in threads:
            th.start()
        frames = asyncio.run(tab(line.split()[1].replace("http", "ws") + "ws"))
        out, err = live.communicate(timeout=60)
        time.sleep(0.2)
    finally:
        done.set()
        board.terminate()
        board.wait(timeout=10)
        for th in threads:
            th.join(timeout=5)
        listener.close()
    assert live.returncode == 0, err
    poses = [json.loads(ln) for ln in out.splitlines()]
    assert len(poses) == FRAMES
    modes = [p["controls"] for p in poses]
    t_gt, gt = read_tum(tmp_path / "gt.tum")
    t_est = np.array([p["t"] for p in poses])
    board_t = t_est - t_gt[0]
    known, stopped = board_t < last_sent[0] - 0.05, board_t > last_sent[0] + STALE + 0.05
    assert known.sum() >= 30 and stopped.sum() >= 20, (known.sum(), stopped.sum())
    assert all(m == "known" for m, k in zip(modes, known) if k)  # the commands drive the filter ...
    assert all(m == "none" for m, k in zip(modes, stopped) if k)  # ... till they stop
    assert f", {len(GARBAGE)} malformed datagrams ignored" in err
    # Every estimate out over UDP, as printed, with its covariance and the mode.
    assert len(published) == FRAMES and [m["t"] for m in published] == [p["t"] for p in poses]
    assert all(len(m["cov"]) == 3 and m["status"]["controls"] == p["controls"] for m, p in zip(published, poses))
    # ... and to the view's tab (connected before the first pose: the first second is warm-up), none dropped.
    assert [h["k"] for h in frames] == list(range(FRAMES)) and [h["t"] for h in frames] == list(t_est)
    assert frames[0]["reset"] and frames[-1]["status"]["mode"] == "live" and frames[-1]["n"] == PARTICLES
    assert [h["status"]["controls"] for h in frames] == modes and frames[-1]["status"]["malformed"] == len(GARBAGE)
    # As accurate in known mode as offline localize with the same commands over the same stretch.
    est = np.array([[p["x"], p["y"]] for p in poses])
    true_xy = np.column_stack([np.interp(t_est, t_gt, gt[:, 0]), np.interp(t_est, t_gt, gt[:, 1])])
    live_rmse = float(np.sqrt(np.mean(np.sum((est[known] - true_xy[known]) ** 2, axis=1))))
    cfg = load_config(SIM)
    rec = read_frames(tmp_path / "truth" / "frames.csv", sensor_ids=cfg.sensor_ids)
    n = int(np.searchsorted(rec.t, board_t[known][-1], side="right"))
    u = controls_for_frames(rec.t[:n], *read_controls(tmp_path / "truth" / "controls.csv"))
    off = localize(Floor(cfg), rec.t[:n], rec.readings[:n], u, seed=0, options=Options(particles=PARTICLES))
    t_true, p_true = read_tum(tmp_path / "truth" / "groundtruth.tum")
    span = off.t >= board_t[known][0]
    off_rmse = float(np.sqrt(np.mean(np.sum((off.poses[span, :2] - p_true[:n][span, :2]) ** 2, axis=1))))
    print(f"live known-controls RMSE {live_rmse * 1e3:.3f} mm, offline {off_rmse * 1e3:.3f} mm")
    assert live_rmse < 1.5 * off_rmse + 0.1e-3
    if with_mcap:  # the same estimates in the file, with the board's raw counts
        from mcap.reader import make_reader

        with open(tmp_path / "live.mcap", "rb") as fh:
            counts = {ch.topic: 0 for ch in make_reader(fh).get_summary().channels.values()}
            fh.seek(0)
            for _, ch, _ in make_reader(fh).iter_messages():
                counts[ch.topic] += 1
        assert counts["/floorloc/estimate"] == counts["/floorloc/raw"] == counts["/floorloc/status"] == FRAMES


def test_switching_estimator_is_localize_with_controls_then_keeps_its_cloud_without():
    from floorloc.bench.controls import KNOWN, NONE, SwitchingEstimator
    from floorloc.evaluation import frame_intervals
    from floorloc.sim import simulate

    floor = Floor(load_config(SIM))
    run = simulate(floor, "figure8", 3.0, rng=np.random.default_rng(6))
    options = Options(particles=800)
    offline = localize(floor, run.t, run.readings, run.controls, seed=5, options=options)
    est = SwitchingEstimator("pf", floor, options, np.random.default_rng(5))
    half = len(run.t) // 2
    poses, modes = [], []
    for k, dt in enumerate(frame_intervals(run.t)):
        e = est.step(run.controls[k] if k < half else None, run.readings[k], float(dt))
        poses.append(e.mean[:3])
        modes.append(est.mode)
        assert e.mean.shape == (5,) and e.cov.shape == (5, 5)
    poses = np.array(poses)
    assert modes == [KNOWN] * half + [NONE] * (len(run.t) - half) and est.switches == 1
    assert np.allclose(poses[:half], offline.poses[:half], atol=1e-12)  # known mode is localize with controls
    err = np.hypot(*(poses[half:, :2] - run.truth[half:, :2]).T)
    assert err.max() < 2e-3  # the cloud carried over: no re-initialization, no jump
