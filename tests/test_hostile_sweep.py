"""``floorloc sweep`` against hostile specs, results files, folders and schedulers: one line on stderr, the
documented exit status, no traceback, nothing made or changed on disk."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import ROOT
from test_hostile import assert_one_line, invoke, listing

from floorloc import sweep

HEADER = ",".join(sweep.TASK_COLUMNS + sweep.RESULT_COLUMNS) + "\n"
TINY = 'methods = ["cop"]\nseeds = 2\nduration = 0.5\n'

#: name: (spec text, the line's message).  Each is refused before anything is made.
SPECS = {
    "a config that is not a name": ("configs = [123]\n", "s.toml: configs: expected names (strings), got 123"),
    "a method that is not a name": ('methods = [["pf"]]\n', 's.toml: methods: expected names (strings), got ["pf"]'),
    "an unknown method": ('methods = ["pff"]\n', 's.toml: methods: unknown "pff" (expected one of'),
    "a sweep of numbers": ("sweep = [5]\n", "s.toml: sweep[0]: expected a [[sweep]] table (got 5)"),
    "a sweep of a list": ("sweep = [[]]\n", "s.toml: sweep[0]: expected a [[sweep]] table (got [])"),
    "a sweep of nothing": ("sweep = []\n", "s.toml: sweep: expected [[sweep]] tables (got [])"),
    "an empty spec": ("", "s.toml: the spec is empty (give at least one of configs,"),
    "an empty [[sweep]] table": ("[[sweep]]\n", "s.toml: sweep[0]: an empty table (give at least one of configs,"),
    "an endless duration": ("duration = inf\n", "s.toml: duration: inf s at 20 Hz is more than the 1,000,000 frames"),
    "a NaN duration": ("duration = nan\n", "s.toml: duration: expected seconds > 0 (got nan)"),
    "a duration under a frame": ("duration = 0.01\n", "s.toml: duration: 0.01 s at 20 Hz is less than one frame"),
    "a fractional particle count": ("particles = [1e11]\n", "s.toml: particles: expected a list of counts >= 2"),
    "a particle count of true": (
        "particles = [true]\n",
        "s.toml: particles: expected a list of counts >= 2 (got [true])",
    ),
    "a cloud too large": (
        "particles = [100000000000]\n",
        "s.toml: particles: 100,000,000,000 particles need about",
    ),
    "a cloud too large in a later table": (
        '[[sweep]]\nmethods = ["cop"]\n[[sweep]]\nmethods = ["pf-paper"]\nparticles = 100000000000\n',
        "s.toml: sweep[1].particles: 100,000,000,000 particles need about",
    ),
    "no seeds": ("seeds = [3, 3]\n", "s.toml: seeds: [first, stop] has no seed (got [3, 3])"),
}


@pytest.mark.parametrize("case", list(SPECS))
def test_a_bad_spec_is_one_line_and_makes_nothing(case, tmp_path):
    text, message = SPECS[case]
    (tmp_path / "s.toml").write_text(text)
    before = listing(tmp_path)
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert_one_line(res, 1, message)
    assert listing(tmp_path) == before and "--particles" not in res.stderr  # no option the user never gave


#: name: (results.csv's bytes, the line's message).  The folder is left as it was.
RESULTS = {
    "foreign columns": (b"a,b,c\n1,2,3\n", "results.csv: not a sweep's results (its columns differ)"),
    "binary": (bytes(range(256)) * 4, "results.csv: not text (a NUL byte at byte 0), expected a sweep's results"),
    "not UTF-8": (
        HEADER.encode() + b"\xff\xfe,x\n",
        f"results.csv: not UTF-8 text (byte {len(HEADER)} is 0xff), expected a sweep's results; give another --out",
    ),
    "a cut foreign line": (b"a,b,c", "results.csv: not a sweep's results (its columns differ)"),  # not dropped
    "a short row": (HEADER.encode() + b"k,paper_sim.toml,figure8\n", "results.csv:2: 3 fields, expected 19"),
    "a row of words": (
        HEADER.encode() + b"k,c,t,s,m,many,d,s" + b",x" * 11 + b"\n",
        "results.csv:2: not a sweep's row (invalid literal for int()",
    ),
}


@pytest.mark.parametrize("case", list(RESULTS))
def test_a_foreign_results_file_is_one_line_and_left_alone(case, tmp_path):
    data, message = RESULTS[case]
    (tmp_path / "s.toml").write_text(TINY)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / sweep.RESULTS).write_bytes(data)
    before = listing(tmp_path)
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert_one_line(res, 1, message)
    assert listing(tmp_path) == before and (tmp_path / "out" / sweep.RESULTS).read_bytes() == data


def test_a_large_foreign_results_file_is_refused_from_its_first_line(tmp_path):
    (tmp_path / "s.toml").write_text(TINY)
    (tmp_path / "out").mkdir()
    path = tmp_path / "out" / sweep.RESULTS
    path.write_bytes(b"a,b,c\n" + b"1,2,3\n" * 1000)
    os.truncate(path, 1 << 28)  # 256 MiB, the rest a hole of NUL bytes: read whole, it is refused as binary
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert_one_line(res, 1, "results.csv: not a sweep's results (its columns differ); give another --out")
    assert path.stat().st_size == 1 << 28


def test_a_fifo_as_results_file_is_refused_not_read(tmp_path):
    (tmp_path / "s.toml").write_text(TINY)
    (tmp_path / "out").mkdir()
    os.mkfifo(tmp_path / "out" / sweep.RESULTS)  # reading it would wait for a writer forever
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out")
    assert_one_line(res, 1, "results.csv: not a regular file (a sweep reads its results back)")


def test_a_second_sweep_into_a_folder_in_use_is_refused(tmp_path):
    (tmp_path / "s.toml").write_text(TINY)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / sweep.RESULTS).write_text(HEADER)
    with sweep.locked(tmp_path / "out"):  # as a sweep running in another process holds it
        res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out", "--workers", "1")
        assert_one_line(res, 1, f"another sweep is writing into this folder (process {os.getpid()})")
        assert res.stdout == ""  # the plan line is not printed before the lock is taken
        assert (tmp_path / "out" / sweep.RESULTS).read_text() == HEADER  # no task run, none twice
    assert not (tmp_path / "out" / sweep.LOCK).exists()


@pytest.mark.parametrize(
    "address, message",
    [
        ("tls://127.0.0.1:8786", "tls:// needs certificates, which floorloc does not pass"),
        ("udp://127.0.0.1:8786", "udp:// is not a scheme floorloc connects with"),
        ("tcp://[::1", "not HOST:PORT"),
        ("tcp://127.0.0.1", "expected tcp://HOST:PORT"),
    ],
)
def test_a_scheduler_address_floorloc_cannot_use_is_a_usage_error(address, message, tmp_path):
    (tmp_path / "s.toml").write_text(TINY)
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out", "--scheduler", address)
    assert_one_line(res, 2, message)
    assert not (tmp_path / "out").exists()


def test_an_unreachable_scheduler_is_one_line_and_nothing_after_it(tmp_path):
    (tmp_path / "s.toml").write_text(TINY)
    res = subprocess.run(
        [sys.executable, "-c", "from floorloc.cli import main; main()", "sweep", tmp_path / "s.toml"]
        + ["--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9"],
        env=os.environ | {"PYTHONPATH": str(ROOT / "src")},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 1
    # the whole of stderr, to the process's end: no "Exception ignored in Client.__del__" after the line
    assert res.stderr.splitlines() == [res.stderr.strip()] and res.stderr.startswith(
        "error: --scheduler tcp://127.0.0.1:9: cannot reach the scheduler"
    )
    assert not (tmp_path / "out").exists()


def test_more_workers_than_tasks_start_one_a_task(tmp_path, monkeypatch):
    started = []

    def pool(pending, workers):  # the pool, recorded: its tasks run here
        started.append(workers)
        return map(sweep.run_logged, pending)

    monkeypatch.setattr(sweep, "_on_pool", pool)
    (tmp_path / "s.toml").write_text(TINY)
    res = invoke("sweep", tmp_path / "s.toml", "--out", tmp_path / "out", "--workers", "64")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith(
        f"2 tasks, 2 to run on 2 local workers, 0 already in {tmp_path / 'out' / 'results.csv'}\n"
    )
    assert started == [2] and len((tmp_path / "out" / sweep.RESULTS).read_text().splitlines()) == 1 + 2
