"""Hostile inputs and hostile places to write, the files' side: devices and binary content as inputs, numbers
Python reads but a recording does not, times no clock gives, a full disk under a recording, and the config's
file reported before a usage error.  Every refusal is one line naming the file (and line and column), exit 1.

Device nodes are made here (os.mknod, as root), never the machine's /dev; a full disk is a ``full`` device
(1,7), a file-size limit (RLIMIT_FSIZE, which fails a write as a full disk does) or a write made to fail."""

from __future__ import annotations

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
