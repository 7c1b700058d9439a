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
FRAMES = 80  # poses live prints (4 s of frames it takes; more of the board's when it skips some)
STOP_AFTER = 30  # the robot stops sending once this many estimates have come back
PARTICLES = 2000
#: [s] the board's run: live joins it whenever it has started (how soon is the host's pace: 23 s on 2 cores
#: with a load of 10), and the run must not loop back to its start under live.
DURATION = 120
#: [s of board time] how far ahead of the board's clock (its ground-truth file) the robot sends each command:
#: every frame's command is there before the board makes the frame, however slowly the host runs live.
LEAD = 1.0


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


class BoardClock:
    """The fake board's own clock, read from the ground-truth TUM file it appends a line to per frame:
    ``epoch`` (the Unix stamp of its frame 0) and ``now()``, the board time [s] of its newest frame (None
    before the first)."""

    def __init__(self, path):
        self.path, self._offset, self._last, self.epoch = path, 0, None, None

    def now(self) -> float | None:
        if self.path.exists():
            with open(self.path, "rb") as fh:
                fh.seek(self._offset)
                new = fh.read()
            lines = new.split(b"\n")[:-1]  # whole lines only: the board may be writing the next one
            self._offset += sum(len(ln) + 1 for ln in lines)
            stamps = [float(ln.split()[0]) for ln in lines if ln and not ln.startswith(b"#")]
            if stamps:
                self.epoch = stamps[0] if self.epoch is None else self.epoch
                self._last = stamps[-1] - self.epoch
        return self._last


def test_live_takes_commands_over_udp_and_every_estimate_goes_out(tmp_path):
    from floorloc.hx711 import FRAME_PERIOD
    from floorloc.localization import FIRST_STRETCH

    with_mcap = all(importlib.util.find_spec(m) for m in ("foxglove", "mcap"))  # the [test] extra
    board = subprocess.Popen(
        [*CLI, "fake-board", SIM, "--duration", str(DURATION), "--seed", "4", "--no-stdin-events"]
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

    clock = BoardClock(tmp_path / "gt.tum")

    def robot():
        """The robot's commands, stamped in the recordings' time (the board's frame 0 + board time), each sent
        LEAD ahead of the board's own clock (not the host's)."""
        t_u, u = read_controls(tmp_path / "truth" / "controls.csv")
        while clock.now() is None and not done.is_set():
            time.sleep(0.01)
        epoch = clock.epoch - t_u[0]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for g in GARBAGE:
                s.sendto(g, ("127.0.0.1", controls_port))
            for t, (v, w) in zip(t_u, u):
                while not done.is_set() and len(published) < STOP_AFTER and clock.now() < t - t_u[0] - LEAD:
                    time.sleep(0.005)
                if len(published) >= STOP_AFTER or done.is_set():
                    return
                s.sendto(json.dumps({"t": epoch + t, "v": v, "omega": w}).encode(), ("127.0.0.1", controls_port))
                last_sent[0] = t - t_u[0]

    async def tab(url):
        got = []
        async with connect(url) as ws:
            try:
                while True:
                    m = await asyncio.wait_for(ws.recv(), 60)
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
        out, err = live.communicate(timeout=120)
    finally:
        done.set()
        board.terminate()
        board.wait(timeout=10)
        for th in threads:
            th.join(timeout=5)
        listener.setblocking(False)  # what live sent before it ended is in the socket's buffer: take it all
        while True:
            try:
                published.append(json.loads(listener.recv(65_507)))
            except BlockingIOError:
                break
        listener.close()
    assert live.returncode == 0, err
    poses = [json.loads(ln) for ln in out.splitlines()]
    assert len(poses) == FRAMES
    modes = [p["controls"] for p in poses]
    t_est = np.array([p["t"] for p in poses])
    # Which of the board's frames live took (it skips to the newest when it falls behind), on the board's clock.
    seq = np.array([p["seq"] for p in poses])
    skipped = np.array([p["skipped"] for p in poses])
    assert np.all(np.diff(seq) == 1 + skipped[1:]), "seq and skipped disagree"
    board_t = seq * FRAME_PERIOD
    t_u, u_run = read_controls(tmp_path / "truth" / "controls.csv")
    assert board_t[-1] < DURATION - 1, f"live began at {board_t[0]:.1f} s of the board's {DURATION} s run"
    # Each command went out LEAD before its frame was made: the frames up to the last one sent drive the filter,
    # those past it (by STALE and a frame) do not.  The modes are what live says it ran.
    known, stopped = board_t <= last_sent[0], board_t > last_sent[0] + STALE + FRAME_PERIOD
    assert known.sum() >= STOP_AFTER and stopped.sum() >= 10, (known.sum(), stopped.sum(), skipped.sum())
    assert all(m == "known" for m, k in zip(modes, known) if k)  # the commands drive the filter ...
    assert all(m == "none" for m, k in zip(modes, stopped) if k)  # ... till they stop
    assert modes == sorted(modes, key=lambda m: m != "known")  # known, then none: one switch
    assert f", {len(GARBAGE)} malformed datagrams ignored" in err
    # Every estimate out over UDP, as printed, with its covariance and the mode.
    assert len(published) == FRAMES and [m["t"] for m in published] == [p["t"] for p in poses]
    assert all(len(m["cov"]) == 3 and m["status"]["controls"] == p["controls"] for m, p in zip(published, poses))
    # ... and to the view's tab (connected before the first pose: the first second is warm-up), none dropped.
    assert [h["k"] for h in frames] == list(range(FRAMES)) and [h["t"] for h in frames] == list(t_est)
    assert frames[0]["reset"] and frames[-1]["status"]["mode"] == "live" and frames[-1]["n"] == PARTICLES
    assert [h["status"]["controls"] for h in frames] == modes and frames[-1]["status"]["malformed"] == len(GARBAGE)
    # As accurate in known mode as offline localize given the same frames with the same commands: the board's
    # frame k is the run's row k; live's warm-up (the first second, read in order) is the frames just before
    # its first pose's.  Both scored against the run's truth on the frames live posed in known mode.
    cfg = load_config(SIM)
    rec = read_frames(tmp_path / "truth" / "frames.csv", sensor_ids=cfg.sensor_ids)
    _, p_true = read_tum(tmp_path / "truth" / "groundtruth.tum")
    warm_up = int(round(FIRST_STRETCH / FRAME_PERIOD)) + 1
    first = seq[0] - skipped[0] - warm_up
    rows = np.concatenate([np.arange(first, first + warm_up), seq[known]])
    off = localize(
        Floor(cfg),
        rec.t[rows],
        rec.readings[rows],
        controls_for_frames(rec.t[rows], t_u, u_run),
        seed=0,
        options=Options(particles=PARTICLES),
    )
    est = np.array([[p["x"], p["y"]] for p in poses])[known]
    live_err = np.hypot(*(est - p_true[seq[known], :2]).T)
    off_err = np.hypot(*(off.poses[warm_up:, :2] - p_true[seq[known], :2]).T)
    live_rmse, off_rmse = (float(np.sqrt(np.mean(e**2))) for e in (live_err, off_err))
    live_median, off_median = float(np.median(live_err)), float(np.median(off_err))
    print(
        f"live known-controls median error {live_median * 1e3:.3f} mm (RMSE {live_rmse * 1e3:.3f}), offline "
        f"{off_median * 1e3:.3f} mm ({off_rmse * 1e3:.3f}) on the same {known.sum()} frames (board "
        f"{board_t[0]:.2f}-{board_t[-1]:.2f} s, {skipped.sum()} skipped, {skipped[0]} before the first pose)"
    )
    # The median: a long skip (a host that stalled live) costs both filters the same few poses, by chance
    # more to one than to the other.
    assert live_median < 1.5 * off_median + 0.1e-3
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
