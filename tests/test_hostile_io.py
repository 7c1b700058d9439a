"""Hostile inputs and hostile places to write, the files' side: devices and binary content as inputs, numbers
Python reads but a recording does not, times no clock gives, a full disk under a recording, and the config's
file reported before a usage error.  Every refusal is one line naming the file (and line and column), exit 1.

Device nodes are made here (os.mknod, as root), never the machine's /dev; a full disk is a ``full`` device
(1,7), a file-size limit (RLIMIT_FSIZE, which fails a write as a full disk does) or a write made to fail."""

from __future__ import annotations

import errno
import json
import os
import stat
import subprocess
import sys
import textwrap
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli
from floorloc.errors import RecordingError
from floorloc.io.recordings import read_controls, read_frames, read_mass, read_tum

SIM = str(EXAMPLES / "paper_sim.toml")
SENSORS = [f"s{i}" for i in range(1, 10)]
ROOT_ONLY = pytest.mark.skipif(os.geteuid() != 0, reason="making device nodes (os.mknod) needs root")


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def assert_one_line(res, code: int, *parts: str) -> str:
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    lines = res.stderr.splitlines()
    assert res.exit_code == code, res.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for part in parts:
        assert part in lines[0], lines[0]
    assert "Traceback" not in res.output
    return lines[0]


def frames_csv(path: Path, t, value: str = "1.0") -> Path:
    """A frames.csv of the example floor's nine sensors, one row per time in t (each written as given)."""
    rows = [",".join(["t", *SENSORS])] + [",".join([str(ti), *[value] * len(SENSORS)]) for ti in t]
    path.write_text("\n".join(rows) + "\n")
    return path


def make_device(path: Path, major: int, minor: int) -> Path:
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(major, minor))
    return path


# ----------------------------------------------------------------------------- inputs that are not text files

# Run in a child process with its address space capped: a reader that read /dev/zero until memory ran out
# fails there with a MemoryError (or the time limit) instead of taking the machine down.
_DEVICE_READERS = textwrap.dedent(
    """
    import json, resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
    from click.testing import CliRunner
    from floorloc.bench.camera.references import load_references
    from floorloc.bench.fakeboard.events import EventParser
    from floorloc.cli import cli
    from floorloc.config import load_config
    from floorloc.design.layout import read_candidates
    from floorloc.io import recordings as r

    sim, out = sys.argv[1], sys.argv[2]
    got = {}
    for dev in sys.argv[3:]:
        readers = {
            "config": lambda: load_config(dev),
            "frames": lambda: r.read_frames(dev),
            "tum": lambda: r.read_tum(dev),
            "controls": lambda: r.read_controls(dev),
            "mass": lambda: r.read_mass(dev),
            "waypoints": lambda: r.read_waypoints(dev),
            "references": lambda: load_references(dev),
            "events": lambda: EventParser(["s1"]).parse_file(dev),
            "candidates": lambda: read_candidates(dev, (1.0, 1.0)),
        }
        for name, read in readers.items():
            try:
                read()
                got[f"{dev} {name}"] = "read"
            except Exception as exc:
                got[f"{dev} {name}"] = f"{type(exc).__name__}: {exc}"
        for name, args in {
            "floor": ["floor", dev, "--load", "0.5,0.5,10"],
            "localize": ["localize", sim, dev, "--method", "cop", "--out", out],
            "evaluate": ["evaluate", "--gt", dev, "--est", dev],
        }.items():
            res = CliRunner().invoke(cli, args)
            got[f"{dev} cli {name}"] = [res.exit_code, res.stderr]
    print(json.dumps(got))
    """
)


@ROOT_ONLY
def test_a_character_device_is_refused_by_every_reader_without_reading_it(tmp_path):
    zero = make_device(tmp_path / "zero", 1, 5)
    urandom = make_device(tmp_path / "urandom", 1, 9)
    res = subprocess.run(
        [sys.executable, "-c", _DEVICE_READERS, SIM, str(tmp_path / "est.tum"), str(zero), str(urandom)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    got = json.loads(res.stdout)
    assert len(got) == 2 * 12
    for key, value in got.items():
        dev = key.split()[0]
        if " cli " in key:
            code, stderr = value
            assert code == 1 and stderr.count("\n") == 1, (key, value)
            assert stderr.startswith(f"error: {dev}: is a character device, expected "), (key, value)
        else:
            assert f"{dev}: is a character device, expected " in value and "\n" not in value, (key, value)
            assert value.split(":")[0] in (
                "ConfigError",
                "RecordingError",
                "GroundTruthError",
                "EventError",
                "FloorlocError",
            ), (key, value)
    assert stat.S_ISCHR(zero.lstat().st_mode) and not (tmp_path / "est.tum").exists()


@pytest.mark.parametrize(
    "content, problem",
    [
        (b"t,s1\n0.0,1.0\n\x00\x00\x00\x00", "not text (a NUL byte at byte 13)"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not text (a NUL byte at byte 8)"),
        (b"t,s1\n0.0,1.0\n\xff\xfe\x80", "not UTF-8 text (byte 13 is 0xff)"),
        (b"t,s1\n0.0,1.0\n\xc3", "not UTF-8 text (it ends inside a character)"),
    ],
)
def test_binary_content_is_refused_naming_its_first_byte(tmp_path, content, problem):
    path = tmp_path / "frames.csv"
    path.write_bytes(content)
    with pytest.raises(RecordingError) as err:
        read_frames(path)
    assert str(err.value) == f"{path}: {problem}, expected a CSV file"
    res = invoke("floor", path, "--load", "0.5,0.5,10")
    assert_one_line(res, 1, f"{path}: {problem}, expected a TOML file")
    res = invoke("evaluate", "--gt", path, "--est", path)
    assert_one_line(res, 1, f"{path}: {problem}, expected a TUM trajectory")


def test_a_fifo_of_endless_binary_is_refused_at_its_first_chunk(tmp_path):
    """A FIFO is a fine input (a shell's <(...)); one that never ends is read only until it is not text."""
    fifo = tmp_path / "frames.csv"
    os.mkfifo(fifo)
    sent = {"bytes": 0}
    block = np.random.default_rng(5).integers(0, 256, 1 << 16, dtype=np.uint8).tobytes()

    def writer():
        try:
            with open(fifo, "wb") as fh:
                while sent["bytes"] < 256 << 20:  # the old reader took all of it, then failed on the decoding
                    fh.write(block)
                    sent["bytes"] += len(block)
        except BrokenPipeError:  # the reader stopped reading: what the fix does
            pass

    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    with pytest.raises(RecordingError) as err:
        read_frames(fifo)
    thread.join(timeout=60)
    assert str(err.value).startswith(f"{fifo}: not text (a NUL byte at byte ")
    assert sent["bytes"] <= 4 << 20  # one chunk of 1 MiB read, and what the pipe held


def test_text_inputs_still_read_through_a_fifo_and_with_a_bom(tmp_path):
    from floorloc.io.files import read_text

    path = tmp_path / "frames.csv"
    path.write_bytes(b"\xef\xbb\xbft,s1\n0.0,1.5\n0.05,2.5\n")
    assert read_frames(path).readings[:, 0].tolist() == [1.5, 2.5]
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    big = "t,s1\n" + "".join(f"{k * 0.05!r},{k}.0\n" for k in range(60_000))  # more than one chunk
    thread = threading.Thread(target=lambda: fifo.write_text(big), daemon=True)
    thread.start()
    assert read_text(fifo) == big
    thread.join(timeout=30)


# ----------------------------------------------------------------------------- numbers


@pytest.mark.parametrize(
    "cell",
    ["1_000", "\u0661\u0662\u0663", "\uff11\uff12", "12\u00a0", "\u20031", "\u0967.5", "1_0e3"],
    ids=["underscore", "arabic-indic", "full-width", "nbsp", "em-space", "devanagari", "underscore-exp"],
)
def test_numbers_float_reads_but_a_recording_does_not_are_refused(tmp_path, cell):
    assert float(cell) is not None  # Python's float takes each of them
    path = tmp_path / "frames.csv"
    path.write_text(f"t,s1,s2\n0.0,1.0,2.0\n0.05,{cell},2.0\n", encoding="utf-8")
    with pytest.raises(RecordingError) as err:
        read_frames(path)
    message = str(err.value)
    assert message.startswith(f"{path}:3: column 's1': not a number (") and "ASCII decimal" in message
    tum = tmp_path / "est.tum"
    tum.write_text(f"0.0 {cell} 0 0 0 0 0 1\n", encoding="utf-8")
    with pytest.raises(RecordingError) as err:
        read_tum(tum)
    assert str(err.value).startswith(f"{tum}:1: column 'tx': not a number (")


def test_ascii_numbers_in_every_notation_still_read(tmp_path):
    path = tmp_path / "frames.csv"
    path.write_text("t,s1,s2,s3,s4\n0,1e-3,-0.5,.5,5.\n0.05, +2 ,\t3\t,1E+2,-7e0\n")
    rec = read_frames(path)
    assert rec.readings.tolist() == [[1e-3, -0.5, 0.5, 5.0], [2.0, 3.0, 100.0, -7.0]]
    path.write_text("t,s1\n0,1\n0.05,inf\n")
    with pytest.raises(RecordingError, match=r"frames.csv:3: infinite value in column 's1'"):
        read_frames(path)


# ----------------------------------------------------------------------------- times no clock gives


@pytest.mark.parametrize(
    "times, line, shown",
    [
        (["1e308", "1e308"], 2, "1e+308"),
        (["-1e308", "0.0"], 2, "-1e+308"),
        (["0.0", "1e290"], 3, "1e+290"),  # a gap of 1e290 s
        (["1.7e18", "1.70000000005e18"], 2, "1.7e+18"),  # nanoseconds since the epoch, taken for seconds
    ],
)
def test_non_physical_times_are_refused_naming_file_line_and_column(tmp_path, times, line, shown):
    path = frames_csv(tmp_path / "frames.csv", times)
    with pytest.raises(RecordingError) as err:
        read_frames(path, SENSORS)
    assert str(err.value).startswith(f"{path}:{line}: column 't': {shown} s is not a physical time (at most 1e+10 s")
    tum = tmp_path / "gt.tum"
    tum.write_text("".join(f"{t} 0.5 0.5 0 0 0 0 1\n" for t in times))
    with pytest.raises(RecordingError, match=rf"gt.tum:{line - 1}: column 'timestamp': .* not a physical time"):
        read_tum(tum)
    controls = tmp_path / "controls.csv"
    controls.write_text("t,v,omega\n" + "".join(f"{t},0,0\n" for t in times))
    with pytest.raises(RecordingError, match=rf"controls.csv:{line}: column 't': .* not a physical time"):
        read_controls(controls)
    mass = tmp_path / "mass_r1.csv"
    mass.write_text("t,mass\n" + "".join(f"{t},10\n" for t in times))
    with pytest.raises(RecordingError, match=rf"mass_r1.csv:{line}: column 't': .* not a physical time"):
        read_mass(mass)


def test_epoch_times_and_long_gaps_within_the_bound_still_read(tmp_path):
    from floorloc.io.recordings import MAX_TIME

    t = ["1734567890.0", "1734567890.05", "1734654290.05", str(MAX_TIME)]  # a day's gap: two sessions in one file
    assert read_frames(frames_csv(tmp_path / "frames.csv", t), SENSORS).t.tolist() == [float(v) for v in t]


@pytest.mark.parametrize("method", ["ekf", "pf"])
def test_a_recording_at_t_1e308_is_one_line_and_no_numpy_warning(tmp_path, method):
    path = frames_csv(tmp_path / "frames.csv", [repr(-1e308 + k * 1e306) for k in range(40)], value="10.9")
    with warnings.catch_warnings(record=True) as caught, np.errstate(all="warn"):
        warnings.simplefilter("always")
        res = invoke("localize", SIM, path, "--method", method, "--particles", "200", "--out", tmp_path / "e.tum")
    assert_one_line(res, 1, f"{path}:2: column 't': -1e+308 s is not a physical time")
    assert [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)] == []
    assert not (tmp_path / "e.tum").exists()


# ----------------------------------------------------------------------------- the config


def test_an_absurd_plate_size_is_one_line_naming_the_key(tmp_path):
    text = (EXAMPLES / "paper_sim.toml").read_text()
    config = tmp_path / "big.toml"
    config.write_text(text.replace("size = [1.2, 1.2]", "size = [1e300, 1.2]", 1))
    assert config.read_text() != text
    res = invoke("floor", config, "--load", "0.5,0.5,10")
    line = assert_one_line(res, 1, f"{config}: plate.size: each side must be at most 1000 m")
    assert "same point" not in line


@pytest.mark.parametrize(
    "args",
    [
        ["floor", "{c}"],  # the command's own check: a --load or a --pose
        ["floor", "{c}", "--load", "1,2"],  # a bad option value
        ["floor", "--load", "1,2", "{c}"],  # ... given before CONFIG
        ["localize", "{c}", "frames.csv"],  # click's missing --out
        ["record", "{c}", "--out", "rec"],  # click's missing --port
        ["map", "{c}", "--resolution", "-1"],
    ],
)
def test_a_missing_config_is_named_before_a_usage_error(tmp_path, args):
    config = tmp_path / "nonexist.toml"
    res = invoke(*[a.format(c=config) for a in args])
    assert_one_line(res, 1, f"{config}: no such file")
    (tmp_path / "dir.toml").mkdir()
    res = invoke(*[a.format(c=tmp_path / "dir.toml") for a in args])
    assert_one_line(res, 1, f"{tmp_path / 'dir.toml'}: is a directory, expected a TOML file")
    res = invoke(*[a.format(c=SIM) for a in args])  # a config that exists: the usage error, as before
    assert res.exit_code == 2 and res.stderr.startswith("error: ") and "Traceback" not in res.output


# ----------------------------------------------------------------------------- a full disk under a log


def test_a_log_whose_last_line_was_cut_is_cut_back_before_appending(tmp_path, caplog):
    from floorloc.io.files import open_append

    path = tmp_path / "frames.csv"
    path.write_bytes(b"t,s1\n0.0,1.0\n0.05,2.")  # a write that did not finish
    with caplog.at_level("WARNING"), open_append(path, RecordingError) as log:
        log.write("0.1,3.0\n")
    assert path.read_bytes() == b"t,s1\n0.0,1.0\n0.1,3.0\n"
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert warned == [
        f"{path}: its last line was cut short (7 bytes with no newline after them: a write that did not finish): "
        "dropped before appending"
    ]
    path.write_bytes(b"t,s")  # nothing whole at all
    with open_append(path) as log:
        assert log.size == 0
        log.write("t,s1\n")
    assert path.read_bytes() == b"t,s1\n"


def test_a_write_that_fills_the_disk_names_the_file_and_leaves_no_cut_line(tmp_path, monkeypatch):
    from floorloc.io import files

    path = tmp_path / "live.tum"
    real_write = os.write

    def full_after_a_part(fd, data):  # the disk fills part-way through the second line
        if os.fstat(fd).st_size + len(data) > 40:
            if os.fstat(fd).st_size < 40:
                return real_write(fd, bytes(data[: 40 - os.fstat(fd).st_size]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    log = files.open_append(path, RecordingError)
    log.write("1.0 0.1 0.2 0 0 0 0 1\n")
    monkeypatch.setattr(files.os, "write", full_after_a_part)
    with pytest.raises(RecordingError) as err:
        log.write("2.0 0.1 0.2 0 0 0 0 1\n")
    log.close()
    assert str(err.value) == f"{path}: cannot write (No space left on device)"
    assert path.read_text() == "1.0 0.1 0.2 0 0 0 0 1\n"


@ROOT_ONLY
def test_a_log_on_a_full_device_names_it_once(tmp_path):
    from floorloc.io.files import open_append

    full = make_device(tmp_path / "full", 1, 7)
    log = open_append(full, RecordingError)
    with pytest.raises(RecordingError) as err:
        log.write("a line\n")
    log.close()  # nothing buffered: closing raises nothing more
    assert str(err.value) == f"{full}: cannot write (No space left on device)"
    assert stat.S_ISCHR(full.lstat().st_mode)


def _board_and_calibration(tmp_path):
    """An empty floor's fake board and its true calibration, saved as cal.toml.  In real time: a board sped up
    runs its clock ahead of the host's, and a second record into the same folder would start earlier."""
    from floorloc.bench.calibration import Calibration
    from floorloc.bench.fakeboard import FakeBoard
    from floorloc.config import load_config
    from floorloc.floor import Floor

    cfg = load_config(SIM)
    fl = Floor(cfg)
    board = FakeBoard(
        None,
        rng=np.random.default_rng(7),
        n_channels=9,
        sensor_ids=fl.sensor_ids,
        speed=1.0,
        floor=fl,
        noise_std=fl.noise_std,
    )
    truth = board.calibration()["sensors"]
    cal = Calibration(
        tuple(cfg.sensor_ids),
        *(np.array([truth[s][k] for s in cfg.sensor_ids]) for k in ("channel", "offset", "scale")),
    )
    cal.save(tmp_path / "cal.toml")
    return board


def test_record_into_a_recording_with_a_cut_row_keeps_it_readable(tmp_path, caplog):
    from floorloc.bench.acquisition import recording_columns

    rec = tmp_path / "rec"
    board = _board_and_calibration(tmp_path)
    common = ["record", SIM, "--port", board.port, "--calibration", tmp_path / "cal.toml", "--out", rec]
    with board:
        assert invoke(*common, "--max-frames", "4").exit_code == 0
        frames = rec / "frames.csv"
        whole = frames.read_bytes()
        frames.write_bytes(whole + whole.splitlines(keepends=True)[-1][:17])  # a row cut by a full disk
        with caplog.at_level("WARNING"):
            res = invoke(*common, "--max-frames", "3")
    assert res.exit_code == 0, res.output
    said = [r.getMessage() for r in caplog.records if "cut short" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith(f"{frames}: its last line was cut short (17 bytes")
    got = read_frames(frames, SENSORS, recording_columns(SENSORS))
    assert len(got.t) == 7 and frames.read_bytes().startswith(whole)


# Run in a child process: RLIMIT_FSIZE fails a write past the limit (EFBIG) as a full disk fails it (ENOSPC),
# part of a line first, without a full disk.  The board runs in the child's own thread.
_RECORD_UNTIL_FULL = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    from click.testing import CliRunner
    from floorloc.bench.fakeboard import FakeBoard
    from floorloc.cli import cli
    from floorloc.floor import Floor
    from floorloc.config import load_config

    sim, cal, rec, limit = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    fl = Floor(load_config(sim))
    fl.field
    board = FakeBoard(None, rng=np.random.default_rng(7), n_channels=9, sensor_ids=fl.sensor_ids, speed=1.0,
                      floor=fl, noise_std=fl.noise_std)
    args = ["record", sim, "--port", board.port, "--calibration", cal, "--out", rec]
    with board:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        full = CliRunner().invoke(cli, [*args, "--max-frames", "400"])
        resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        with open(rec + "/frames.csv", "rb") as fh:
            kept = fh.read()
        more = CliRunner().invoke(cli, [*args, "--max-frames", "3"])
    print(full.exit_code, more.exit_code, len(kept), kept.endswith(b"\\n"))
    print(full.stderr + more.stderr, end="")
    """
)


def test_record_on_a_full_disk_names_the_file_and_the_next_record_appends_whole_rows(tmp_path):
    from floorloc.bench.acquisition import recording_columns

    _board_and_calibration(tmp_path)
    rec = tmp_path / "rec"
    res = subprocess.run(
        [sys.executable, "-c", _RECORD_UNTIL_FULL, SIM, str(tmp_path / "cal.toml"), str(rec), "12000"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    codes, *stderr = res.stdout.splitlines()
    full, more, kept, whole = codes.split()
    assert (full, more, whole) == ("1", "0", "True") and int(kept) <= 12000, res.stdout + res.stderr[-2000:]
    errors = [line for line in stderr if line.startswith("error: ")]
    assert errors == [f"error: {rec / 'frames.csv'}: cannot write (File too large)"]
    assert not any("cut short" in line for line in stderr)  # the full disk left no cut row to drop
    frames = rec / "frames.csv"
    got = read_frames(frames, SENSORS, recording_columns(SENSORS))  # the whole recording reads
    assert len(got.t) == len(frames.read_text().splitlines()) - 1 > 3 and frames.stat().st_size > int(kept)


def test_fake_board_groundtruth_on_a_full_disk_is_one_line(tmp_path):
    from floorloc.config import load_config
    from floorloc.floor import Floor

    _ = Floor(load_config(SIM)).field  # into this test's cache: the child loads it, writes no cache file
    gt = tmp_path / "gt.tum"
    res = subprocess.run(
        [sys.executable, "-c", "from floorloc.cli import main; main()", "fake-board", SIM, "--speed", "20"]
        + ["--groundtruth-out", str(gt)],
        preexec_fn=lambda: __import__("resource").setrlimit(__import__("resource").RLIMIT_FSIZE, (8192, -1)),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 1, res.stderr
    assert res.stderr == f"error: {gt}: cannot write (File too large)\n"
    assert gt.read_bytes().endswith(b"\n") and len(read_tum(gt)[0]) > 10


# ----------------------------------------------------------------------------- outputs written as one piece


def _tracks(tmp_path) -> tuple[Path, Path]:
    t = (np.arange(40) * 0.05).tolist()
    lines = [f"{ti!r} {0.3 + 0.01 * k!r} 0.5 0 0 0 0 1\n" for k, ti in enumerate(t)]
    (tmp_path / "gt.tum").write_text("".join(lines))
    (tmp_path / "est.tum").write_text("".join(line.replace(" 0.5 ", " 0.501 ") for line in lines))
    return tmp_path / "gt.tum", tmp_path / "est.tum"


def _disk_full_on_fsync(monkeypatch):
    """Every fsync fails as on a full disk (a file system that allocates late says so there)."""
    from floorloc.io import files

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files.os, "fsync", full)


def test_evaluate_plot_on_a_full_disk_leaves_no_folder(tmp_path, monkeypatch):
    gt, est = _tracks(tmp_path)
    _disk_full_on_fsync(monkeypatch)
    res = invoke("evaluate", "--gt", gt, "--est", est, "--plot", tmp_path / "plots")
    assert_one_line(res, 1, f"{tmp_path / 'plots'}: cannot write (No space left on device)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.tum", "gt.tum"]


@ROOT_ONLY
def test_evaluate_plot_with_a_full_device_in_the_folder_writes_neither_figure(tmp_path):
    gt, est = _tracks(tmp_path)
    plots = tmp_path / "plots"
    plots.mkdir()
    make_device(plots / "errors.png", 1, 7)
    res = invoke("evaluate", "--gt", gt, "--est", est, "--plot", plots)
    assert_one_line(res, 1, f"{plots / 'errors.png'}: cannot write (No space left on device)")
    assert sorted(p.name for p in plots.iterdir()) == ["errors.png"]


MAP = ["--resolution", "0.3", "--headings", "2"]


@ROOT_ONLY
def test_map_json_on_a_full_device_leaves_no_png(tmp_path):
    full = make_device(tmp_path / "grids.json", 1, 7)
    res = invoke("map", SIM, *MAP, "--plot", tmp_path / "maps.png", "--json", full)
    assert_one_line(res, 1, f"{full}: cannot write (No space left on device)")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["grids.json"]


def test_map_writes_json_without_a_plot(tmp_path):
    res = invoke("map", SIM, *MAP, "--json", tmp_path / "grids.json")
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "grids.json").read_text())
    assert doc["units"]["position"] == "m" and len(doc["position_bound_mean"]) == len(doc["y"]) > 1
    assert f"grids written to {tmp_path / 'grids.json'}" in res.stdout.replace("\n", "")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "cache") == ["grids.json"]
