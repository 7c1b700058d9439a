"""The command line against hostile input and hostile places to write: every failure is exactly one line on
stderr, ``error: ...``, the documented exit status, no traceback, and nothing left on disk."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli

SIM = str(EXAMPLES / "paper_sim.toml")
LINUX_PROC = sys.platform.startswith("linux") and os.path.isdir("/proc/self/fd")
needs_proc = pytest.mark.skipif(not LINUX_PROC, reason="needs Linux /proc (a folder even root cannot write)")
BOARD = [SIM, "--port", "/nonexistent/floorloc-port"]  # never opened: the output is checked first


def _calibrated(command, t, out):
    """COMMAND (record or live) on BOARD with a calibration file that is never read, writing to OUT."""
    return [command, *BOARD, "--calibration", t / "file", "--out", out]


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def listing(root: Path) -> dict[str, tuple]:
    """Every path under root, its kind and (for files) size: what a failed command must leave as it was.

    The influence-field cache (``cache/``, where conftest points FLOORLOC_CACHE_DIR) is not an output: a
    command that builds a floor's field before refusing may keep it there."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.relative_to(root).parts[0] == "cache":
            continue
        st = p.lstat()
        out[str(p.relative_to(root))] = (stat.S_IFMT(st.st_mode), st.st_size if stat.S_ISREG(st.st_mode) else 0)
    return out


def assert_one_line(res, code: int, message: str) -> None:
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = res.stderr.splitlines()
    assert res.exit_code == code, res.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert message in lines[0], lines[0]
    assert "Traceback" not in res.output


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "run"
    res = invoke("simulate", SIM, "--trajectory", "circle", "--duration", "2", "--seed", "3", "--out", out)
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture
def place(tmp_path, request):
    """A folder with hostile things in it; ``readonly`` is a folder we cannot write (skipped as root)."""
    (tmp_path / "file").write_text("just a file\n")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    request.addfinalizer(lambda: ro.chmod(0o755))
    return tmp_path


def _readonly(tmp: Path) -> Path:
    ro = tmp / "ro"
    if os.access(ro, os.W_OK):
        pytest.skip("running as root: permission bits do not stop root (the /proc and under-a-file cases cover it)")
    return ro


# ----------------------------------------------------------------------------- where the outputs go
#
# Each case: (command line from (tmp, recording), exit status, a part of the one line).  tmp has `file` (a
# regular file) and `ro` (read-only); the command must fail before any work and leave tmp as it was.


def _bad_gt(tmp):
    return tmp / "file"  # not read: the --plot check comes first


def _plot_dir_with_a_directory_in_it(tmp):
    (tmp / "plots" / "trajectory.png").mkdir(parents=True)
    return tmp / "plots"


def _demo_dir_with_a_directory_in_it(tmp):
    (tmp / "demo" / "run" / "frames.csv").mkdir(parents=True)
    return tmp / "demo"


def _record_dir_with_a_directory_in_it(tmp):
    (tmp / "rec" / "frames.csv").mkdir(parents=True)
    return tmp / "rec"


def _sim_dir_with_a_directory_in_it(tmp):
    (tmp / "sim" / "groundtruth.tum").mkdir(parents=True)
    return tmp / "sim"


OUTPUT_CASES = {
    # evaluate --plot DIR
    "evaluate --plot read-only": (
        lambda t, r: ["evaluate", "--gt", _bad_gt(t), "--est", _bad_gt(t), "--plot", _readonly(t) / "p"],
        "is not writable",
    ),
    "evaluate --plot under a file": (
        lambda t, r: ["evaluate", "--gt", _bad_gt(t), "--est", _bad_gt(t), "--plot", t / "file" / "p"],
        "file is not a folder",
    ),
    "evaluate --plot in /proc": (
        lambda t, r: ["evaluate", "--gt", _bad_gt(t), "--est", _bad_gt(t), "--plot", "/proc/floorloc-test/p"],
        "folder /proc is not writable",
    ),
    "evaluate --plot trajectory.png a directory": (
        lambda t, r: [
            "evaluate",
            "--gt",
            _bad_gt(t),
            "--est",
            _bad_gt(t),
            "--plot",
            _plot_dir_with_a_directory_in_it(t),
        ],
        "trajectory.png is a directory, expected a file",
    ),
    # demo --out DIR
    "demo --out read-only": (lambda t, r: ["demo", "--out", _readonly(t) / "d"], "is not writable"),
    "demo --out under a file": (lambda t, r: ["demo", "--out", t / "file" / "d"], "file is not a folder"),
    "demo --out in /proc": (lambda t, r: ["demo", "--out", "/proc/floorloc-test"], "folder /proc is not writable"),
    "demo run/frames.csv a directory": (
        lambda t, r: ["demo", SIM, "--out", _demo_dir_with_a_directory_in_it(t)],
        "frames.csv is a directory, expected a file",
    ),
    # record --out DIR
    "record --out read-only": (
        lambda t, r: _calibrated("record", t, _readonly(t) / "r"),
        "is not writable",
    ),
    "record --out under a file": (
        lambda t, r: _calibrated("record", t, t / "file" / "r"),
        "file is not a folder",
    ),
    "record --out in /proc": (
        lambda t, r: _calibrated("record", t, "/proc/floorloc-test"),
        "folder /proc is not writable",
    ),
    "record frames.csv a directory": (
        lambda t, r: _calibrated("record", t, _record_dir_with_a_directory_in_it(t)),
        "frames.csv is a directory, expected a file",
    ),
    # live --out FILE
    "live --out read-only": (
        lambda t, r: _calibrated("live", t, _readonly(t) / "x.tum"),
        "is not writable",
    ),
    "live --out missing folder": (
        lambda t, r: _calibrated("live", t, t / "no" / "x.tum"),
        "does not exist",
    ),
    "live --out in /proc": (
        lambda t, r: _calibrated("live", t, "/proc/x.tum"),
        "folder /proc is not writable",
    ),
    # calibrate --out FILE
    "calibrate --out read-only": (
        lambda t, r: ["calibrate", *BOARD, "--mass", "1", "--out", _readonly(t) / "cal.toml"],
        "is not writable",
    ),
    "calibrate --out missing folder": (
        lambda t, r: ["calibrate", *BOARD, "--mass", "1", "--out", t / "no" / "cal.toml"],
        "does not exist",
    ),
    "calibrate --out under a file": (
        lambda t, r: ["calibrate", *BOARD, "--mass", "1", "--out", t / "file" / "cal.toml"],
        "file is not a folder",
    ),
    # localize --out FILE: checked before the filter runs
    "localize --out read-only": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", _readonly(t) / "est.tum"],
        "is not writable",
    ),
    "localize --out missing folder": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", t / "no" / "est.tum"],
        "does not exist",
    ),
    "localize --out in /proc": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", "/proc/est.tum"],
        "folder /proc is not writable",
    ),
    # --mcap FILE (localize, replay, live): checked before anything is read or bound
    "localize --mcap read-only": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", t / "e.tum", "--mcap", _readonly(t) / "r.mcap"],
        "is not writable",
    ),
    "localize --mcap in /proc": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", t / "e.tum", "--mcap", "/proc/r.mcap"],
        "folder /proc is not writable",
    ),
    "replay --mcap read-only": (lambda t, r: ["replay", SIM, r, "--mcap", _readonly(t) / "r.mcap"], "is not writable"),
    "replay --mcap in /proc": (
        lambda t, r: ["replay", SIM, r, "--mcap", "/proc/r.mcap"],
        "folder /proc is not writable",
    ),
    "live --mcap in /proc": (
        lambda t, r: [*_calibrated("live", t, t / "x.tum"), "--mcap", "/proc/r.mcap"],
        "folder /proc is not writable",
    ),
    # simulate --out DIR, floor --plot FILE
    "simulate --out under a file": (lambda t, r: ["simulate", SIM, "--out", t / "file" / "s"], "file is not a folder"),
    "simulate groundtruth.tum a directory": (
        lambda t, r: ["simulate", SIM, "--out", _sim_dir_with_a_directory_in_it(t)],
        "groundtruth.tum is a directory, expected a file",
    ),
    "floor --plot missing folder": (
        lambda t, r: ["floor", SIM, "--load", "0.5,0.5,1", "--plot", t / "no" / "s.png"],
        "does not exist",
    ),
    "floor --plot in /proc": (
        lambda t, r: ["floor", SIM, "--load", "0.5,0.5,1", "--plot", "/proc/s.png"],
        "folder /proc is not writable",
    ),
}


@pytest.mark.parametrize("case", list(OUTPUT_CASES))
def test_an_output_that_cannot_be_written_is_one_line_before_any_work(case, place, recording):
    if "/proc" in case and not LINUX_PROC:
        pytest.skip("needs Linux /proc (a folder even root cannot write)")
    make, message = OUTPUT_CASES[case]
    args = make(place, recording)
    before = listing(place)
    res = invoke(*args)
    assert_one_line(res, 1, message)
    assert res.stdout == ""
    assert listing(place) == before


def test_demo_writes_nothing_when_one_of_its_outputs_is_a_directory(tmp_path):
    # Before: four PNGs were drawn, then write_run failed on run/frames.csv.
    out = tmp_path / "demo"
    (out / "errors.png").mkdir(parents=True)
    res = invoke("demo", SIM, "--out", out, "--duration", "1")
    assert_one_line(res, 1, f"--out {out}: {out / 'errors.png'} is a directory, expected a file")
    assert sorted(p.name for p in out.iterdir()) == ["errors.png"] and not any((out / "errors.png").iterdir())


# ----------------------------------------------------------------------------- links, FIFOs, /dev/stdout


def test_localize_into_a_symlink_writes_through(recording, tmp_path):
    tmp_path = tmp_path / "out"  # beside the influence-field cache
    tmp_path.mkdir()
    target = tmp_path / "kept.tum"
    target.write_text("old\n")
    link = tmp_path / "est.tum"
    link.symlink_to("kept.tum")
    res = invoke("localize", SIM, recording / "frames.csv", "--method", "cop", "--out", link)
    assert res.exit_code == 0, res.output
    assert link.is_symlink() and target.read_text().startswith("# floorloc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.tum", "kept.tum"]


def test_floor_plot_into_a_symlink_writes_through(tmp_path):
    target = tmp_path / "stress.png"
    link = tmp_path / "latest.png"
    link.symlink_to("stress.png")
    res = invoke("floor", SIM, "--load", "0.5,0.5,10", "--plot", link)
    assert res.exit_code == 0, res.output
    assert link.is_symlink() and target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_into_a_linked_folder(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to("real")
    res = invoke("simulate", SIM, "--duration", "1", "--out", tmp_path / "link")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "link").is_symlink()
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["controls.csv", "frames.csv", "groundtruth.tum"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_localize_into_a_fifo_streams(recording, tmp_path):
    fifo = tmp_path / "poses"
    os.mkfifo(fifo)
    got = {}

    def reader():
        with open(fifo, "rb") as fh:
            got["data"] = fh.read()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    res = invoke("localize", SIM, recording / "frames.csv", "--method", "cop", "--out", fifo)
    thread.join(timeout=30)
    assert res.exit_code == 0, res.output
    assert stat.S_ISFIFO(fifo.lstat().st_mode) and got["data"].startswith(b"# floorloc")


@needs_proc
@pytest.mark.parametrize("dev", ["/dev/stdout", "link"])
def test_localize_to_dev_stdout_streams_and_keeps_the_messages(recording, tmp_path, dev):
    from floorloc.io.files import _plan

    # Asserted before running: a regression fails here instead of renaming a file over /dev/stdout.
    assert _plan(Path("/dev/stdout"))[0] == "fd"
    if dev == "link":
        (tmp_path / "link").symlink_to("/proc/self/fd/1")
        dev = tmp_path / "link"
    out = tmp_path / "redirected.txt"
    with open(out, "w") as fh:  # a redirection to a file: the poses and the summary share its offset
        res = subprocess.run(
            [sys.executable, "-c", "from floorloc.cli import main; main()", "localize", SIM]
            + [str(recording / "frames.csv"), "--method", "cop", "--out", str(dev)],
            stdout=fh,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
        )
    assert res.returncode == 0, res.stderr
    lines = out.read_text().splitlines()
    assert lines[0].startswith("# floorloc") and lines[-1].startswith("cop: ")
    assert len(lines) == 2 + len((recording / "frames.csv").read_text().splitlines()) - 1 + 1
    assert os.path.islink("/dev/stdout")


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="no /dev/null")
def test_localize_to_dev_null(recording):
    from floorloc.io.files import _plan

    assert _plan(Path("/dev/null")) == ("stream", "/dev/null")
    res = invoke("localize", SIM, recording / "frames.csv", "--method", "cop", "--out", "/dev/null")
    assert res.exit_code == 0, res.output
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


# ----------------------------------------------------------------------------- bad input, bad usage


def _config_with(tmp, old, new):
    path = tmp / "floor.toml"
    path.write_text(Path(SIM).read_text().replace(old, new, 1))
    return path


def _frames_with(tmp, recording, transform):
    path = tmp / "frames.csv"
    lines = (recording / "frames.csv").read_text().splitlines()
    path.write_text("\n".join(transform(lines)) + "\n")
    return path


def _tum_with(tmp, text):
    path = tmp / "bad.tum"
    path.write_text(text)
    return path


INPUT_CASES = {
    "config: unknown key": (
        lambda t, r: ["floor", _config_with(t, "[plate]", "[plate]\nbogus = 1"), "--load", "0.5,0.5,1"],
        1,
        "plate.bogus: unknown key (got 1)",
    ),
    "config: negative stiffness": (
        lambda t, r: ["floor", _config_with(t, "stiffness = 2e6", "stiffness = -2"), "--load", "0.5,0.5,1"],
        1,
        "sensors[0].stiffness: must be > 0 (got -2)",
    ),
    "config: missing file": (lambda t, r: ["floor", t / "nope.toml", "--load", "0,0,1"], 1, "nope.toml: no such file"),
    "frames: not a number": (
        lambda t, r: [
            "localize",
            SIM,
            _frames_with(t, r, lambda ls: ls[:3] + [ls[3].rsplit(",", 1)[0] + ",abc"] + ls[4:]),
            "--out",
            t / "est.tum",
        ],
        1,
        ":4: column 's9': not a number ('abc')",
    ),
    "frames: missing column": (
        lambda t, r: [
            "localize",
            SIM,
            _frames_with(t, r, lambda ls: [ls[0].replace(",s9", "")] + [x.rsplit(",", 1)[0] for x in ls[1:]]),
            "--out",
            t / "est.tum",
        ],
        1,
        "missing 's9'",
    ),
    "frames: t not increasing": (
        lambda t, r: [
            "localize",
            SIM,
            _frames_with(t, r, lambda ls: ls[:3] + ["0.0" + ls[3][ls[3].index(",") :]] + ls[4:]),
            "--out",
            t / "est.tum",
        ],
        1,
        ":4: t not increasing",
    ),
    "frames: header only": (
        lambda t, r: ["localize", SIM, _frames_with(t, r, lambda ls: ls[:1]), "--out", t / "est.tum"],
        1,
        "frames.csv: no frames after the header",
    ),
    "frames: missing file": (
        lambda t, r: ["localize", SIM, t / "nope.csv", "--out", t / "est.tum"],
        1,
        "nope.csv: no such file",
    ),
    "tum: wrong column count": (
        lambda t, r: ["evaluate", "--gt", _tum_with(t, "0.0 1 2 3\n"), "--est", r / "groundtruth.tum"],
        1,
        "bad.tum:1: 4 values, expected 8",
    ),
    "tum: a position of 1e308 m": (
        lambda t, r: ["evaluate", "--gt", _tum_with(t, "0.0 1e308 0 0 0 0 0 1\n"), "--est", r / "groundtruth.tum"],
        1,
        "bad.tum:1: position (1e+308, 0) m is not on any floor",
    ),
    "tum: missing file": (
        lambda t, r: ["evaluate", "--gt", t / "nope.tum", "--est", r / "groundtruth.tum"],
        1,
        "nope.tum: no such file",
    ),
    "usage: bad option value": (
        lambda t, r: ["simulate", SIM, "--duration", "-1", "--out", t / "s"],
        2,
        "Invalid value for '--duration'",
    ),
    "usage: missing option": (lambda t, r: ["simulate", SIM], 2, "Missing option '--out'"),
    "usage: malformed triple": (lambda t, r: ["floor", SIM, "--load", "0.5,0.5"], 2, "expected X,Y,NEWTONS"),
    "usage: unknown command": (lambda t, r: ["nope"], 2, "No such command 'nope'"),
    "usage: unknown option": (lambda t, r: ["bench", "--bogus"], 2, "No such option"),
    "usage: --out a folder for a file": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--out", t],
        2,
        "is a directory",
    ),
    "usage: demo config twice": (lambda t, r: ["demo", SIM, "--config", SIM], 2, "give the config once"),
    # found by a hostile pass: each was a traceback, a destroyed input or garbage accepted
    "usage: negative seed": (lambda t, r: ["simulate", SIM, "--seed", "-1", "--out", t / "s"], 2, "--seed"),
    "usage: nan option": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--resample-threshold", "nan", "--out", t / "e.tum"],
        2,
        "'nan' is not a finite number",
    ),
    "usage: infinite noise": (
        lambda t, r: ["localize", SIM, r / "frames.csv", "--velocity-noise", "inf", "--out", t / "e.tum"],
        2,
        "'inf' is not a finite number",
    ),
    "simulate: a duration too long for a float": (
        lambda t, r: ["simulate", SIM, "--duration", "1e308", "--out", t / "s"],
        1,
        "at most 1,000,000 in one run",
    ),
    "config: a robot of 1e308 kg": (
        lambda t, r: ["floor", _config_with(t, "mass = 10.0", "mass = 1e308"), "--pose", "0.6,0.6,0"],
        1,
        "robot.mass: must be <= 100000 (got 1e+308)",
    ),
    "config: panels not whole numbers": (
        lambda t, r: ["floor", _raised_with(t, "panels = [3, 3]", "panels = [true, 3]"), "--pose", "0.9,0.9,0"],
        1,
        "floor.panels[0]: must be a whole number (got True)",
    ),
    "config: no panels, one line": (
        lambda t, r: ["floor", _raised_with(t, "panels = [3, 3]", "panels = [0, 3]"), "--pose", "0.9,0.9,0"],
        1,
        "floor.panels: both counts must be >= 1 (got [0, 3])",
    ),
    "config: too many panels": (
        lambda t, r: ["floor", _raised_with(t, "panels = [3, 3]", "panels = [1000, 1000]"), "--pose", "0.9,0.9,0"],
        1,
        "at most 1,000,000 panel corners",
    ),
    "demo: a floor cop cannot run on, refused before simulating": (
        lambda t, r: ["demo", _stress_floor(t), "--out", t / "demo"],
        1,
        "cop needs at least three load cells",
    ),
    "groundtruth: a tag above the camera, refused before the video": (
        lambda t, r: [
            "groundtruth",
            t / "video.mkv",
            "--tag-id",
            "7",
            "--references",
            _refs(t),
            "--tag-height",
            "2",
            "--camera-height",
            "1",
            "--out",
            t / "gt.tum",
        ],
        1,
        "tag_height 2 m must be below the camera (1 m above the floor)",
    ),
    "replay: a non-loopback --host without --allow-remote": (
        lambda t, r: ["replay", SIM, r, "--view", "--host", "0.0.0.0"],
        2,
        "--host 0.0.0.0: not a loopback address; add --allow-remote",
    ),
    "live: a non-loopback --host without --allow-remote": (
        lambda t, r: [*_calibrated("live", t, t / "x.tum"), "--view", "--host", "192.168.1.4"],
        2,
        "--host 192.168.1.4: not a loopback address; add --allow-remote",
    ),
    "live: --controls not a UDP address": (
        lambda t, r: [*_calibrated("live", t, t / "x.tum"), "--controls", "tcp://127.0.0.1:9870"],
        2,
        "'--controls': tcp://127.0.0.1:9870: expected udp://HOST:PORT",
    ),
    "replay: nowhere to show it": (lambda t, r: ["replay", SIM, r], 2, "replay: give --view, --foxglove or --mcap"),
    "robots: two with one id": (
        lambda t, r: ["simulate", _two_robots_with(t, 'id = "r2"', 'id = "r1"'), "--out", t / "s"],
        1,
        "robots[1].id: 'r1' used twice (robots[0])",
    ),
    "robots: a payload range with min > max": (
        lambda t, r: [
            "simulate",
            _two_robots_with(t, "payload = [0.0, 10.0]", "payload = [10.0, 2.0]"),
            "--out",
            t / "s",
        ],
        1,
        "robots[1].payload: min 10 kg is above max 2 kg",
    ),
    "robots: a --controls id that is no robot": (
        lambda t, r: [
            "localize",
            EXAMPLES / "two_robots.toml",
            r / "frames.csv",
            "--controls",
            f"r9={r / 'controls.csv'}",
            "--out",
            t / "est",
        ],
        1,
        "--controls r9=",
    ),
    "robots: overlapping start poses": (
        lambda t, r: [
            "simulate",
            EXAMPLES / "two_robots.toml",
            "--trajectory",
            f"r1=waypoints:{_waypoints(t, 'a.csv', '0.5,0.5', '1.2,0.5')}",
            "--trajectory",
            f"r2=waypoints:{_waypoints(t, 'b.csv', '0.6,0.5', '0.6,1.2')}",
            "--out",
            t / "s",
        ],
        1,
        "robots 'r1' and 'r2': start poses overlap",
    ),
    "fake-board: an event too large": (
        lambda t, r: ["fake-board", SIM, "--robot", "none", "--events", "1 garbage 1000000000000"],
        1,
        "N must be at most 1,000,000",
    ),
    "design: a candidate off the floor": (
        lambda t, r: [
            "design",
            SIM,
            "--sensors",
            "4",
            "--candidates",
            _text(t / "c.txt", "0.5, 0.5\n1.5 0.2\n"),
            "--out",
            t / "layout.toml",
        ],  # fmt: skip
        1,
        "c.txt:2: (1.5, 0.2) is off the floor [0, 1.2] x [0, 1.2]",
    ),
    "design: more sensors than candidates": (
        lambda t, r: ["design", SIM, "--sensors", "12", "--candidates", "grid:0.6", "--out", t / "layout.toml"],
        1,
        "--sensors 12: more than the 9 candidates",
    ),
    "sweep: an unknown key": (
        lambda t, r: ["sweep", _text(t / "s.toml", "seeds = 2\nsedes = 3\n"), "--out", t / "sweep"],
        1,
        "s.toml: sedes: unknown key (expected one of configs, trajectories,",
    ),
    "sweep: an unreachable scheduler": (
        lambda t, r: [
            "sweep",
            _text(t / "s.toml", "seeds = 1\n"),
            "--out",
            t / "sweep",
            "--scheduler",
            "tcp://127.0.0.1:9",
        ],  # fmt: skip
        1,
        "--scheduler tcp://127.0.0.1:9: ",
    ),
}


def _text(path: Path, text: str) -> Path:
    """path, written with text."""
    path.write_text(text)
    return path


def _two_robots_with(tmp: Path, old: str, new: str) -> Path:
    """The shipped two-robot floor with one line changed."""
    text = (EXAMPLES / "two_robots.toml").read_text()
    assert old in text
    path = tmp / "two.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _waypoints(tmp: Path, name: str, *points: str) -> Path:
    path = tmp / name
    path.write_text("x,y\n" + "".join(f"{p}\n" for p in points))
    return path


def _stress_floor(tmp: Path) -> Path:
    """The paper's floor with its load cells turned into stress sensors on simply supported edges."""
    import re

    text = re.sub(
        r'kind = "load_cell"\nposition = (\[[^\]]*\])\nstiffness = [^\n]*\n',
        r'kind = "stress"\nposition = \1\ncomponent = "xx"\n',
        Path(SIM).read_text(),
    ).replace('edges = "free"', 'edges = "simply_supported"', 1)
    path = tmp / "stress.toml"
    path.write_text(text)
    return path


def _refs(tmp: Path) -> Path:
    """Four reference tags at a square's corners (the video is never opened)."""
    path = tmp / "refs.toml"
    path.write_text(
        "".join(
            f"[[reference]]\ntag_id = {i}\nposition = [{x}, {y}]\n"
            for i, (x, y) in enumerate([(0, 0), (1, 0), (1, 1), (0, 1)], start=1)
        )
    )
    return path


def _raised_with(tmp: Path, old: str, new: str) -> Path:
    """The shipped raised floor with one line changed."""
    text = (EXAMPLES / "raised_floor.toml").read_text()
    assert old in text
    path = tmp / "raised.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("case", list(INPUT_CASES))
def test_bad_input_is_one_line(case, tmp_path, recording):
    make, code, message = INPUT_CASES[case]
    args = make(tmp_path, recording)
    before = listing(tmp_path)
    res = invoke(*args)
    assert_one_line(res, code, message)
    assert listing(tmp_path) == before


def test_garbage_datagrams_are_counted_never_fatal():
    import socket
    import time

    from floorloc.io.udp import ControlReceiver

    rx = ControlReceiver("127.0.0.1", 0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for junk in (b"\x00\xff" * 300, b"{", b'{"t": "x"}', b'{"t": 1, "v": 0, "omega": Infinity}', b"null"):
                s.sendto(junk, ("127.0.0.1", rx.port))
            s.sendto(b'{"t": 5.0, "v": 0.1, "omega": 0.0}', ("127.0.0.1", rx.port))
            deadline = time.monotonic() + 5
            while rx.received + rx.malformed < 6 and time.monotonic() < deadline:
                time.sleep(0.01)
        assert (rx.malformed, rx.received) == (5, 1) and rx.command_at(5.0) == (0.1, 0.0)
    finally:
        rx.close()


@pytest.mark.parametrize("option", ["--port", "--foxglove-port"])
def test_a_port_in_use_is_one_line_before_the_floor_is_built(option, tmp_path, recording):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        view = ["--view"] if option == "--port" else ["--foxglove"]
        before = listing(tmp_path)
        res = invoke("replay", SIM, recording, *view, option, port, "--mcap", tmp_path / "r.mcap")
    assert_one_line(res, 1, f"cannot serve on 127.0.0.1:{port}")
    assert listing(tmp_path) == before and not (tmp_path / "cache").exists()


@pytest.mark.parametrize(
    "args",
    [
        lambda t, r: ["localize", SIM, t / "frames.csv", "--out", t / "frames.csv"],
        lambda t, r: ["localize", SIM, t / "frames.csv", "--out", t / "floor.toml"],
        lambda t, r: ["floor", t / "floor.toml", "--pose", "0.6,0.6,0", "--plot", t / "floor.toml"],
    ],
    ids=["localize --out FRAMES", "localize --out CONFIG", "floor --plot CONFIG"],
)
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(args, tmp_path, recording):
    (tmp_path / "frames.csv").write_bytes((recording / "frames.csv").read_bytes())
    (tmp_path / "floor.toml").write_text(Path(SIM).read_text())
    argv = [
        str(a).replace(str(tmp_path / "floor.toml"), str(tmp_path / "floor.toml")) for a in args(tmp_path, recording)
    ]
    argv = [str(tmp_path / "floor.toml") if a == SIM else a for a in argv]
    before = {p: (tmp_path / p).read_bytes() for p in ("frames.csv", "floor.toml")}
    assert_one_line(invoke(*argv), 1, "which this command reads; give another file")
    assert {p: (tmp_path / p).read_bytes() for p in before} == before


@pytest.mark.parametrize(
    "exc, message",
    [
        (PermissionError(13, "Permission denied", "/some/where.toml"), "error: /some/where.toml: Permission denied"),
        (MemoryError(), "error: out of memory"),
    ],
    ids=["OSError", "MemoryError"],
)
def test_what_escapes_the_checks_is_still_one_line(monkeypatch, exc, message):
    import floorloc.cli.floor

    def boom(*args, **kwargs):
        raise exc

    monkeypatch.setattr(floorloc.cli.floor, "load_config", boom)
    res = invoke("floor", SIM, "--load", "0.5,0.5,1")
    assert_one_line(res, 1, message)


def test_the_console_script_prints_one_line_for_a_usage_error(tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", "from floorloc.cli import main; main()", "simulate", SIM, "--rate", "fast"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr.splitlines() == ["error: Invalid value for '--rate': 'fast' is not a valid float range."]


def test_every_option_of_the_analysis_commands_has_help():
    for name in ("floor", "simulate", "demo", "localize", "bench"):
        for param in cli.commands[name].params:
            if param.param_type_name == "option" and not param.hidden:
                assert param.help, f"{name} {param.opts[0]} has no help"


def test_demo_takes_its_config_as_an_argument_and_still_as_the_old_option(tmp_path):
    bad = _config_with(tmp_path, "[motion]", "[filter]\nparticles = 1\n\n[motion]")
    for args in ([bad], ["--config", bad]):
        res = invoke("demo", *args, "--out", tmp_path / "d", "--duration", "1")
        assert_one_line(res, 1, "filter.particles: must be >= 2 (got 1)")
        assert not (tmp_path / "d").exists()
