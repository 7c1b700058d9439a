"""The test of record of the bench path: docs/hardware.md walked exactly as written, through the command line.

The guide is the script.  Its ``sh`` blocks are run in order, each line a command in a subprocess (``floorloc``
as this interpreter's ``floorloc.cli``, ``python`` as this interpreter), in a fresh working directory that
holds the checkout's ``examples/`` and ``tests/``; ``PORT`` becomes the fake board's first line, and nothing
else is substituted (``evaluate`` gets ``--json`` added, to read its figures).  ``floorloc fake-board`` runs in
the background, as in a terminal of its own: the lines of ``fake-board`` blocks are typed on its stdin.  The
test plays the person at calibrate's prompts from the guide's table (*when calibrate says* ... *type in the
fake board's terminal*): it reads each prompt from calibrate's stdout, types the row's events on the board,
waits for the board to say each is done, then presses Enter.

What it checks: every step exits 0 and every file a step writes is read by a later one; calibrate's scales are
the fake board's to 1 %; record's newtons are its counts through cal.toml, and its clock the board's truth's;
localize's poses are frames.csv's frames; live printed one JSON pose per frame; the camera track matches the
board's truth; ``evaluate --align`` finds the camera clock's offset (the video's t = 0 is a known Unix time,
``REHEARSAL_CAMERA_START`` after the recording's first frame) within 20 ms; and the recording's estimate comes
back within a bound of the board's own truth, and of the camera's, after it converged.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import shlex
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, require
from synthetic_camera import REHEARSAL_CAMERA_START

import floorloc

require("cv2", "the walk films the robot with a synthetic camera (pip install '.[camera]')")
require("serial", "the walk talks to the fake board through pyserial")

GUIDE = ROOT / "docs" / "hardware.md"
CLI = [sys.executable, "-c", "from floorloc.cli import main; main()"]
#: How long one step may take [s]: far more than it needs (the whole walk takes 35-55 s on 2 loaded cores).
STEP_TIMEOUT = 120.0

# Measured over 8 walks (2 shared cores, load 3-6): the recording's position RMSE after convergence 0.33-0.36 mm
# against the board's truth and 0.28-0.78 mm against the camera (whose offset came within 0.05-7 ms: 7 ms at
# 0.1 m/s is 0.7 mm), its heading RMSE 3.5-6.9 degrees (a 10 cm x 9 cm robot with its mass at its centre
# loads four cells almost alike at any heading); the camera track 0.05-0.18 mm from the truth it films.
POSITION_RMSE_BOUND = 1.0e-3  # m, against the board's truth
CAMERA_RMSE_BOUND = 1.5e-3  # m, against the camera
HEADING_RMSE_BOUND = math.radians(15)
OFFSET_TOLERANCE = 0.020  # s, the issue's
CAMERA_BOUND = 0.5e-3  # m: the camera track against the truth it was rendered from
SCALE_TOLERANCE = 0.01
#: [s]: a recording's frames against the board's truth stamps of them: one constant (the transport delay of the
#: frame record anchored its clock at, 1-4 ms, more on a loaded host) to this, for all but a few frames
CLOCK_SPREAD = 0.001
#: [s]: that constant stays within evaluate's default --max-dt, which the guide's `evaluate --gt truth.tum` uses
CLOCK_LIMIT = 0.010


# ----------------------------------------------------------------------------- reading the guide


def guide_blocks(text: str) -> list[tuple[str, list[str]]]:
    """The guide's fenced blocks of the walk, in order: (kind, lines), kind "sh" or "fake-board"; blank lines
    and ``#`` comments dropped."""
    blocks = []
    for m in re.finditer(r"^```([\w-]*)[^\n]*\n(.*?)^```\s*$", text, re.M | re.S):
        kind = m.group(1)
        if kind in ("sh", "fake-board"):
            lines = [ln.strip() for ln in m.group(2).splitlines()]
            blocks.append((kind, [ln for ln in lines if ln and not ln.startswith("#")]))
    return blocks


def person_table(text: str) -> list[tuple[str, list[str]]]:
    """The guide's calibration table: (what calibrate's prompt starts with, the fake-board lines to type)."""
    rows, inside = [], False
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.lstrip().startswith("|") else None
        if cells is None:
            inside = False
            continue
        if cells[0].lower().startswith("when calibrate says"):
            inside = True
            continue
        if inside and not set(cells[0]) <= set("-: "):
            prompt = re.fullmatch(r"\*(.+?)\*.*", cells[0])
            assert prompt, f"{GUIDE.name}: a row of the calibration table without an *italic* prompt: {line}"
            rows.append((prompt.group(1).strip(), re.findall(r"`([^`]+)`", cells[1])))
    return rows


# ----------------------------------------------------------------------------- the person at the terminals


class Lines:
    """A pipe's lines, read in a thread: ``wait(pattern)`` for the next one that matches, after the last."""

    def __init__(self, pipe):
        self.lines: list[str] = []
        self._seen = 0
        self._new = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(pipe,), daemon=True)
        self._thread.start()

    def _read(self, pipe):
        for line in pipe:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()
        with self._new:
            self.lines.append(None)  # end of the pipe
            self._new.notify_all()

    def wait(self, pattern: str, timeout: float = STEP_TIMEOUT) -> str:
        deadline = time.monotonic() + timeout
        with self._new:
            while True:
                while self._seen < len(self.lines):
                    line = self.lines[self._seen]
                    self._seen += 1
                    assert line is not None, f"the pipe ended before a line matching {pattern!r}"
                    if re.search(pattern, line):
                        return line
                left = deadline - time.monotonic()
                assert left > 0, f"no line matching {pattern!r} within {timeout:g} s: {self.lines[-5:]}"
                self._new.wait(left)

    def text(self) -> str:
        self._thread.join(timeout=10)
        return "\n".join(line for line in self.lines if line is not None)


class FakeBoardTerminal:
    """`floorloc fake-board` as in a terminal of its own: its port, lines typed on its stdin, its answers."""

    def __init__(self, argv: list[str], cwd: Path, env: dict):
        self.proc = subprocess.Popen(
            argv, cwd=cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self.port = self.proc.stdout.readline().strip()
        self.err = Lines(self.proc.stderr)
        assert self.port, f"the fake board printed no port: {self.err.text()}"

    def type(self, line: str) -> None:
        """Type a line and wait until the board says it has applied it."""
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        if line.split()[0] != "stop":
            said = self.err.wait(r"^(fake-board: .*: done|error: .*)$")
            assert said.endswith(f"{' '.join(line.split())}: done"), said

    def close(self) -> int:
        """Exit status; a board still running (the walk failed before its `stop`) is ended with SIGTERM."""
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc.stdin.close()
        self.proc.stdout.close()
        return self.proc.returncode


def run_calibrate(argv, cwd, env, board: FakeBoardTerminal, table) -> tuple[str, str, list[str]]:
    """calibrate with the person at its prompts: each prompt (it ends without a newline) answered by the next
    row of the guide's table.  -> (stdout, stderr, the prompts)."""
    proc = subprocess.Popen(
        argv, cwd=cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    err = Lines(proc.stderr)
    out, seen, prompts = b"", 0, []
    deadline = time.monotonic() + STEP_TIMEOUT
    try:
        while True:
            assert time.monotonic() < deadline, f"calibrate is stuck: {out.decode()}"
            if not select.select([proc.stdout], [], [], 0.1)[0]:
                if proc.poll() is not None:
                    break
                continue
            chunk = os.read(proc.stdout.fileno(), 4096)
            if not chunk:
                break
            out += chunk
            while (m := re.compile(rb"press Enter[^\n]*?\. ?$", re.M).search(out, seen)) is not None:
                prompt = out[seen : m.end()].decode().strip().splitlines()[-1]
                seen = m.end()
                assert len(prompts) < len(table), f"a prompt the guide's table does not answer: {prompt!r}"
                starts, events = table[len(prompts)]
                assert prompt.startswith(starts), f"calibrate says {prompt!r}; the guide's table expects {starts!r}"
                prompts.append(prompt)
                for event in events:
                    board.type(event)
                proc.stdin.write(b"\n")
                proc.stdin.flush()
        proc.wait(timeout=STEP_TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdin.close()
        proc.stdout.close()
    assert proc.returncode == 0, f"calibrate exited {proc.returncode}: {err.text()}\n{out.decode()}"
    return out.decode(), err.text(), prompts


# ----------------------------------------------------------------------------- files written and read

#: Per command: the options that name a file (or, for record, a folder) it writes; every other argument that
#: names an existing file is read.
WRITES = {
    "fake-board": ("--calibration-out", "--groundtruth-out"),
    "calibrate": ("--out",),
    "record": ("--out",),
    "localize": ("--out",),
    "live": ("--out",),
    "synthetic_camera.py": ("--out", "--references"),
    "groundtruth": ("--out",),
    "evaluate": ("--plot",),
}
#: What the walk writes for the person, not for a later step (the test reads them itself).
FOR_THE_PERSON = {"true-cal.toml", "run1/plots"}


def step_name(words: list[str]) -> str:
    return Path(words[1]).name if words[0] == "python" else words[1]


def written_and_read(words: list[str], cwd: Path) -> tuple[set[str], set[str]]:
    """(paths the command writes, paths it reads), relative to cwd: a record folder stands for its frames.csv."""
    name = step_name(words)
    writes, reads = set(), set()
    for k, word in enumerate(words[2:], start=2):
        if words[k - 1] in WRITES.get(name, ()):
            writes.add(f"{word}/frames.csv" if name == "record" else word)
        elif not word.startswith("-") and (cwd / word).is_file() and not word.startswith(("examples/", "tests/")):
            reads.add(word)
    return writes, reads


# ----------------------------------------------------------------------------- the walk


def test_the_bench_path_walked_as_the_guide_says(tmp_path):
    from floorloc.bench.calibration import load_calibration
    from floorloc.config import load_config
    from floorloc.evaluation import associate
    from floorloc.evaluation.alignment import sample_track
    from floorloc.io import read_tum
    from floorloc.robot import wrap_angle

    text = GUIDE.read_text(encoding="utf-8")
    blocks, table = guide_blocks(text), person_table(text)
    assert table and blocks, f"{GUIDE.name}: no command blocks or no calibration table"
    cwd = tmp_path / "bench"
    cwd.mkdir()
    for name in ("examples", "tests"):
        (cwd / name).symlink_to(ROOT / name, target_is_directory=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(floorloc.__file__).resolve().parents[1]), *filter(None, [env.get("PYTHONPATH")])]
    )
    env.pop("COLUMNS", None)

    board: FakeBoardTerminal | None = None
    results: dict[str, list] = {}  # step -> [(argv, stdout, stderr), ...]
    written: dict[str, str] = {}  # path -> the step that wrote it
    read: dict[str, list[str]] = {}  # path -> the steps that read it
    took: list[str] = []  # each step's wall time, for the report
    wall = time.monotonic()
    try:
        for kind, lines in blocks:
            for line in lines:
                if kind == "fake-board":
                    assert board is not None, f"{line!r}: typed into a fake board the guide has not started"
                    board.type(line)
                    continue
                began = time.monotonic()
                words = shlex.split(line)
                assert words[0] in ("floorloc", "python"), f"{line!r}: the walk runs floorloc and python only"
                name = step_name(words)
                if "PORT" in words:
                    assert board is not None, f"{line!r}: PORT before the fake board is started"
                    words = [board.port if w == "PORT" else w for w in words]
                writes, reads = written_and_read(words, cwd)
                for path in reads:
                    read.setdefault(path, []).append(name)
                argv = [*CLI, *words[1:]] if words[0] == "floorloc" else [sys.executable, *words[1:]]
                if name == "fake-board":
                    board = FakeBoardTerminal(argv, cwd, env)
                    out = err = ""
                elif name == "calibrate":
                    out, err, prompts = run_calibrate(argv, cwd, env, board, table)
                    assert len(prompts) == len(table), f"calibrate asked {len(prompts)} of the table's {len(table)}"
                else:
                    if name == "evaluate":
                        argv.append("--json")
                    res = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=STEP_TIMEOUT)
                    assert res.returncode == 0, f"{line}\nexited {res.returncode}: {res.stderr}"
                    assert "Traceback" not in res.stderr, res.stderr
                    out, err = res.stdout, res.stderr
                for path in writes:
                    written[path] = name
                results.setdefault(name, []).append((words, out, err))
                took.append(f"{name} {time.monotonic() - began:.1f} s")
        assert board is not None and board.proc.wait(timeout=10) == 0, "the guide's `stop` did not end the board"
    finally:
        rc = board.close() if board is not None else 0
    wall = time.monotonic() - wall
    board_err = board.err.text()
    assert rc == 0 and "Traceback" not in board_err and "error:" not in board_err, board_err

    # Every step the issue names ran; every file a step wrote is read by a later one (or is the person's).
    for name in ("fake-board", "calibrate", "record", "localize", "live", "groundtruth", "evaluate"):
        assert name in results, f"{GUIDE.name} has no `floorloc {name}` in its walk"
    for path, by in written.items():
        assert (cwd / path).exists(), f"{by} did not write {path}"
        assert path in FOR_THE_PERSON or read.get(path), f"{path}, written by {by}, is read by no later step"
    assert {"record", "live"} <= set(read["cal.toml"]) and read["run1/frames.csv"][0] == "localize"
    assert "evaluate" in read["run1/est.tum"] and read["gt.tum"] == ["evaluate"]

    cfg = load_config(ROOT / "examples" / "paper_real.toml")

    # calibrate: the board's own scales to 1 %, and the channels it is wired to.
    cal, true = load_calibration(cwd / "cal.toml", cfg), load_calibration(cwd / "true-cal.toml", cfg)
    assert np.array_equal(cal.channels, true.channels)
    assert cal.scales == pytest.approx(true.scales, rel=SCALE_TOLERANCE)
    calibrate_out = results["calibrate"][0][1]
    assert "calibration written to cal.toml" in calibrate_out and "floor fit:" in calibrate_out

    # record: 200 frames whose newtons are their counts through cal.toml; localize: a pose per frame.
    header = (cwd / "run1/frames.csv").read_text().splitlines()[0].split(",")
    frames = np.loadtxt(cwd / "run1/frames.csv", delimiter=",", skiprows=1)
    max_frames = int(_option(results["record"][0][0], "--max-frames"))
    assert len(frames) == max_frames
    ids = cfg.sensor_ids
    newtons = frames[:, [header.index(s) for s in ids]]
    raw = frames[:, [header.index(f"raw_{s}") for s in ids]]
    assert newtons == pytest.approx((raw - cal.offsets) / cal.scales, rel=1e-9, abs=1e-9)
    t_est, est = read_tum(cwd / "run1/est.tum")
    assert np.array_equal(t_est, frames[:, 0])

    # live: one JSON pose per frame, the same poses in live.tum.
    words, out, _ = results["live"][0]
    poses = [json.loads(line) for line in out.splitlines()]
    assert len(poses) == int(_option(words, "--max-frames"))
    assert all({"t", "x", "y", "theta", "std_xy", "std_theta"} <= set(p) for p in poses)
    t_live, live = read_tum(cwd / "live.tum")
    assert np.allclose(t_live, [p["t"] for p in poses], rtol=0, atol=1e-6)

    # The camera: its track is the board's truth (the video's t = 0 at the recording's first frame).
    t_truth, truth = read_tum(cwd / "truth.tum")
    t_gt, gt = read_tum(cwd / "gt.tum")
    start = float(frames[0, 0]) + REHEARSAL_CAMERA_START  # Unix time of the video's t = 0
    assert t_gt[0] == pytest.approx(0.0, abs=1e-6) and len(t_gt) >= 0.9 * 10 * (frames[-1, 0] - start)
    at, ok = sample_track(t_truth, truth, t_gt + start)
    camera_error = np.hypot(*(at[ok, :2] - gt[ok, :2]).T)
    assert ok.mean() > 0.9 and np.sqrt(np.mean(camera_error**2)) < CAMERA_BOUND

    # At --speed 1 the board's truth is on the recording's clock: the same frame, later by one transport delay
    # (how long depends on the host's pace; that it is one constant does not).
    k = np.clip(np.searchsorted(t_truth, t_est), 1, len(t_truth) - 1)
    near = np.where(np.abs(t_est - t_truth[k - 1]) < np.abs(t_truth[k] - t_est), t_truth[k - 1], t_truth[k])
    lag = t_est - near
    assert np.mean(np.abs(lag - np.median(lag)) < CLOCK_SPREAD) > 0.95, np.percentile(lag, [0, 50, 90, 100])
    assert -CLOCK_SPREAD < np.median(lag) < CLOCK_LIMIT, np.percentile(lag, [0, 50, 90, 100])

    # evaluate --align: the est clock + offset = the camera clock, i.e. offset = -start.
    figures = {}
    for words, out, _ in results["evaluate"]:
        figures[(_option(words, "--gt"), _option(words, "--est"))] = json.loads(out)
    camera = figures[("gt.tum", "run1/est.tum")]
    assert abs(camera["time_offset"] + start) < OFFSET_TOLERANCE, camera["time_offset"] + start
    assert camera["align_peak"] is not None and camera["align_peak"] > 0.5
    board_truth = figures[("truth.tum", "run1/est.tum")]
    for s, bound in ((camera, CAMERA_RMSE_BOUND), (board_truth, POSITION_RMSE_BOUND)):
        assert s["time_to_converge"] is not None and s["position_rmse_converged"] < bound
        assert s["heading_rmse_converged"] < HEADING_RMSE_BOUND
    # The same figure from the files, independently of evaluate: the estimate against the board's truth.
    i_truth, i_est = associate(t_truth, t_est, max_dt=0.01)
    conv = t_est[i_est] >= t_est[0] + board_truth["time_to_converge"]
    position = np.hypot(*(truth[i_truth, :2] - est[i_est, :2]).T)[conv]
    heading = wrap_angle(truth[i_truth, 2] - est[i_est, 2])[conv]
    assert np.sqrt(np.mean(position**2)) == pytest.approx(board_truth["position_rmse_converged"], rel=0.05)
    assert np.sqrt(np.mean(heading**2)) < HEADING_RMSE_BOUND
    live_truth = figures[("truth.tum", "live.tum")]
    assert live_truth["n"] >= 0.9 * len(poses) and live_truth["position_median"] < POSITION_RMSE_BOUND
    print(
        f"walk {wall:.1f} s ({', '.join(took)}); recording RMSE after convergence {board_truth['position_rmse_converged'] * 1e3:.3f} mm, "
        f"heading {math.degrees(board_truth['heading_rmse_converged']):.3f} deg (board truth); "
        f"{camera['position_rmse_converged'] * 1e3:.3f} mm (camera); offset error "
        f"{(camera['time_offset'] + start) * 1e3:.2f} ms, peak {camera['align_peak']:.3f} (second {camera['align_second_peak']}); live median "
        f"{live_truth['position_median'] * 1e3:.3f} mm; clock lag median {np.median(lag) * 1e3:.2f} ms max "
        f"{lag.max() * 1e3:.2f} ms; camera vs truth {np.sqrt(np.mean(camera_error**2)) * 1e3:.3f} mm"
    )


def _option(words: list[str], name: str) -> str:
    return words[words.index(name) + 1]
