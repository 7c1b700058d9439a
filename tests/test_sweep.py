"""Sweeps: the same tasks give the same rows in this process, on a local pool and on a real Dask cluster (a
``dask scheduler`` and two ``dask worker`` processes on loopback); a restart skips what is done; Ctrl-C (or
SIGTERM, or the parent killed) leaves no worker running and only whole rows, and the rerun completes it."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import ROOT, require

from floorloc import sweep
from floorloc.cli import cli

SPEC = """configs = ["paper_sim.toml"]
scenarios = ["white"]
methods = ["pf", "cop"]
particles = [300]
seeds = [0, {stop}]
duration = 1.0
"""
#: Tasks slow enough that a sweep killed when the first row is written finds most of them still to run (the
#: Ctrl-C tests hold all but the first at a gate: ``sweep_gate``).
SLOW = """configs = ["paper_sim.toml"]
methods = ["pf"]
particles = [1000]
seeds = 8
duration = 2.0
"""
#: The command line in a child process (this checkout's floorloc), and the same with its tasks at a gate.
FLOORLOC = [sys.executable, "-c", "from floorloc.cli import main; main()"]
GATED = [sys.executable, "-c", "import sweep_gate; sweep_gate.install(); from floorloc.cli import main; main()"]
#: A bound on any wait of these tests [s], so that a broken stop fails instead of hanging the suite.
DEADLINE = 120.0


def _spec(tmp_path, stop: int):
    path = tmp_path / f"spec{stop}.toml"
    path.write_text(SPEC.format(stop=stop))
    return sweep.load_spec(path)


def _figures(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _env(cache: Path, gate: Path | None = None) -> dict:
    """A child's environment: this checkout's floorloc, the influence fields in ``cache``, and the tasks of
    a GATED sweep held while the file ``gate`` exists (``sweep_gate``, imported from this folder)."""
    env = {"PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests")]), "FLOORLOC_CACHE_DIR": str(cache)}
    return os.environ | env | ({"FLOORLOC_TEST_GATE": str(gate)} if gate else {})


@contextlib.contextmanager
def _closed(gate: Path):
    """The gate closed while the block runs: the first task goes through, the others wait.  Opened after it
    (a failing test too), so that no held task is left waiting."""
    gate.write_text("")
    try:
        yield
    finally:
        gate.unlink(missing_ok=True)
        Path(f"{gate}.first").unlink(missing_ok=True)


def _wait(what, until, proc=None):
    """Poll until() is true; fail (never hang) after DEADLINE s or when proc ended first."""
    end = time.monotonic() + DEADLINE
    while not until():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the sweep ended (status {proc.returncode}) before {what}")
        if time.monotonic() > end:
            pytest.fail(f"no {what} within {DEADLINE:.0f} s")
        time.sleep(0.02)


def _rows_written(out: Path) -> int:
    path = out / sweep.RESULTS
    return max(0, len(path.read_bytes().splitlines()) - 1) if path.exists() else 0


def _assert_whole_rows(out: Path) -> list[str]:
    """Every line of results.csv is a whole row (or the header), ends in a newline; -> the task keys."""
    data = (out / sweep.RESULTS).read_text()
    assert data.endswith("\n")
    lines = data.splitlines()
    assert lines[0] == ",".join(sweep.TASK_COLUMNS + sweep.RESULT_COLUMNS)
    width = len(sweep.TASK_COLUMNS + sweep.RESULT_COLUMNS)
    assert all(len(line.split(",")) == width for line in lines[1:])  # no field of a row holds a comma
    return [line.split(",", 1)[0] for line in lines[1:]]


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("local")
    tasks = _spec(tmp, 2)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
        rows, ran = sweep.run_sweep(tasks, tmp / "out", workers=1)
    return tmp, tasks, rows, ran


def _stop(proc: subprocess.Popen) -> None:
    """End proc's process group: SIGTERM, then SIGKILL."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="module")
def scheduler(local):
    """A real ``dask scheduler`` and two ``dask worker`` processes on loopback, stopped after the module
    (a failing test too): -> the scheduler's address.  They share the in-process rows' influence field."""
    require("distributed", "the sweep's Dask executor (pip install floorloc[dask])")
    from distributed import Client

    tmp = local[0]
    dask = str(Path(sys.executable).parent / "dask")
    env, info = _env(tmp / "cache", gate=tmp / "gate"), tmp / "scheduler.json"
    started = []
    try:
        log = open(tmp / "dask.log", "wb")  # noqa: SIM115 (closed below)
        args = {"env": env, "stdout": log, "stderr": subprocess.STDOUT, "start_new_session": True}
        started.append(
            subprocess.Popen(
                [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", info],
                **args,
            )
        )
        for _ in range(2):
            started.append(
                subprocess.Popen(
                    [dask, "worker", "--scheduler-file", info, "--host", "127.0.0.1", "--nthreads", "1"]
                    + ["--no-nanny", "--no-dashboard"],
                    **args,
                )
            )
        _wait("scheduler file", lambda: info.exists() and info.stat().st_size > 0)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        with Client(address, timeout=30, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=DEADLINE)
        yield address
    finally:
        for p in reversed(started):
            _stop(p)
        log.close()


def _scheduler_tasks(address: str) -> list[str]:
    from distributed import Client

    with Client(address, timeout=30, set_as_default=False) as client:
        return client.run_on_scheduler(lambda dask_scheduler: [str(k) for k in dask_scheduler.tasks])


def test_a_sweep_on_a_real_dask_cluster_gives_the_local_rows(local, scheduler, tmp_path):
    tmp, tasks, rows, ran = local
    assert ran == 4 and [r["task"] for r in rows] == [t.key for t in tasks]
    spec = tmp / "spec2.toml"
    res = subprocess.run(
        [*FLOORLOC, "sweep", spec, "--out", tmp_path / "out", "--scheduler", scheduler],
        env=_env(tmp / "cache"),
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert (
        res.stdout.splitlines()[0]
        == f"4 tasks, 4 to run on the Dask scheduler {scheduler}, 0 already in {tmp_path / 'out' / sweep.RESULTS}"
    )
    dask_rows = sweep.finished_rows(tmp_path / "out")
    assert _figures(dask_rows[t.key] for t in tasks) == _figures(rows)  # exactly, to the last bit
    pooled_dask, pooled_local = sweep.pooled(tasks, [dask_rows[t.key] for t in tasks]), sweep.pooled(tasks, rows)
    for group in pooled_local:
        for m, fig in pooled_local[group].items():
            assert {k: v for k, v in pooled_dask[group][m].items() if k != "seconds_per_run"} == {
                k: v for k, v in fig.items() if k != "seconds_per_run"
            }


def test_a_sweep_on_a_local_pool_gives_the_in_process_rows(local, tmp_path, monkeypatch):
    tmp, tasks, rows, _ = local
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))  # the spawned workers' field: the same file
    pool_rows, ran = sweep.run_sweep(_spec(tmp_path, 2), tmp_path / "out", workers=2)
    assert ran == 4 and _figures(pool_rows) == _figures(rows)
    assert not (tmp_path / "out" / sweep.LOCK).exists()  # the lock is gone with the sweep


def test_a_restarted_sweep_runs_only_the_tasks_not_done(local):
    tmp, tasks, rows, _ = local
    more = _spec(tmp, 3)
    seen, groups = [], []
    all_rows, ran = sweep.run_sweep(
        more,
        tmp / "out",
        workers=1,
        progress=lambda d, n: seen.append((d, n)),
        group_done=lambda g, k: groups.append((g, k)),
    )
    assert ran == 2 and seen[0] == (4, 6) and seen[-1] == (6, 6)
    assert groups == [("white on paper_sim.toml, figure8, 1 s, 300 particles", 2)]  # the 2 tasks run now
    assert _figures(all_rows[:2]) == _figures(rows[:2])  # seed 0 and 1 of pf, read back from results.csv
    lines = (tmp / "out" / sweep.RESULTS).read_text().splitlines()
    assert len(lines) == 1 + 6 and lines[0].startswith("task,config,")
    figures = sweep.pooled(more, all_rows)
    (group,) = figures
    assert figures[group]["pf"]["runs"] == 3 and figures[group]["cop"]["runs"] == 3


def test_a_row_cut_mid_write_is_dropped_and_its_task_run_again(local, tmp_path, monkeypatch, caplog):
    tmp, tasks, rows, _ = local
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
    out = tmp_path / "out"
    out.mkdir()
    whole = (tmp / "out" / sweep.RESULTS).read_bytes().splitlines(keepends=True)[:5]  # header + the 4 rows
    (out / sweep.RESULTS).write_bytes(b"".join(whole)[:-30])  # the last row cut 30 bytes before its end
    assert set(sweep.finished_rows(out)) == {t.key for t in tasks[:3]}  # a cut row is not a row
    with caplog.at_level(logging.WARNING, "floorloc"):
        again, ran = sweep.run_sweep(tasks, out, workers=1)
    said = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert ran == 1 and said == [
        f"{out / sweep.RESULTS}: its last line was cut short ({len(whole[-1]) - 30} bytes with no newline after "
        "them: a write that did not finish): dropped before appending"
    ]
    assert _assert_whole_rows(out) == [t.key for t in tasks]  # each once, the cut one run again and whole
    assert _figures(again) == _figures(rows)


def test_a_cut_header_is_dropped_and_written_whole(local, tmp_path, monkeypatch):
    tmp, tasks, _, _ = local
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
    out = tmp_path / "out"
    out.mkdir()
    (out / sweep.RESULTS).write_text(",".join(sweep.TASK_COLUMNS)[:20])  # a sweep stopped writing its header
    _, ran = sweep.run_sweep(tasks[3:], out, workers=1)
    assert ran == 1 and _assert_whole_rows(out) == [tasks[3].key]


def test_a_workers_warning_names_its_task(local, tmp_path, monkeypatch, caplog):
    from floorloc.evaluation import scoring

    tmp, tasks, _, _ = local
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
    real = scoring.score_seed

    def warns(scenario, seed, *args, **kw):
        if seed == 1:
            logging.getLogger("floorloc.filters.particle").warning("all particle weights are zero")
        return real(scenario, seed, *args, **kw)

    monkeypatch.setattr(scoring, "score_seed", warns)
    with caplog.at_level(logging.WARNING, "floorloc"):
        sweep.run_sweep(tasks[:2], tmp_path / "out", workers=1)
    said = [r.getMessage() for r in caplog.records if r.name == "floorloc.sweep"]
    assert said == [f"task {tasks[1].key}: all particle weights are zero"]


def test_the_sweep_shows_a_progress_bar_and_a_line_per_group(local, tmp_path, monkeypatch):
    tmp = local[0]
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(tmp / "cache"))
    monkeypatch.setenv("FORCE_COLOR", "1")  # rich draws its bar as on a terminal
    res = CliRunner().invoke(cli, ["sweep", str(tmp / "spec2.toml"), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "4/4" in res.stderr and "tasks/s" in res.stderr  # done / total, the rate (and the time left)
    assert "done: white on paper_sim.toml, figure8, 1 s, 300 particles (4 tasks)" in res.stderr
    assert res.stdout.startswith("4 tasks, 4 to run on 1 local worker, 0 already in")


def test_a_group_of_one_task_is_one_task(local, tmp_path, monkeypatch):
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(local[0] / "cache"))
    (tmp_path / "one.toml").write_text('methods = ["cop"]\nseeds = 1\nduration = 1.0\n')
    res = CliRunner().invoke(cli, ["sweep", str(tmp_path / "one.toml"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert res.stderr == "done: white on paper_sim.toml, figure8, 1 s, config's particles (1 task)\n"


def _start(tmp: Path, spec: str, out: Path, *args: str, gate: Path | None = None) -> subprocess.Popen:
    """The sweep CLI in its own process group, stdout to a file (as a user's log), its tasks held at ``gate``
    if given: -> the process."""
    path = tmp / "slow.toml"
    path.write_text(spec)
    with open(tmp / "stdout.txt", "wb") as stdout, open(tmp / "stderr.txt", "wb") as stderr:
        return subprocess.Popen(
            [*(FLOORLOC if gate is None else GATED), "sweep", str(path), "--out", str(out), *args],
            env=_env(tmp / "cache", gate),
            stdout=stdout,
            stderr=stderr,
            start_new_session=True,
        )


def _alive(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _resume_runs_the_rest(tmp: Path, out: Path, before: list[str], **where) -> None:
    """The same sweep again (here, on ``where``: workers=1 or client=...) runs each task not done, once."""
    tasks = sweep.load_spec(tmp / "slow.toml")
    _, ran = sweep.run_sweep(tasks, out, **where)
    keys = _assert_whole_rows(out)
    assert ran == 8 - len(before) and keys[: len(before)] == before
    assert sorted(keys) == sorted({t.key for t in tasks})  # each task exactly once


def test_ctrl_c_stops_the_pool_and_every_worker_and_the_rerun_completes(local, tmp_path, monkeypatch):
    require("psutil", "finds the sweep's worker processes")
    import psutil

    tmp_cache = local[0] / "cache"
    (tmp_path / "cache").symlink_to(tmp_cache)
    out = tmp_path / "out"
    with _closed(tmp_path / "gate"):  # one task ends; the signal finds the 7 others running or waiting
        proc = _start(tmp_path, SLOW, out, "--workers", "2", gate=tmp_path / "gate")
        try:
            _wait("first line on stdout", lambda: (tmp_path / "stdout.txt").read_text().endswith("\n"), proc)
            assert (
                tmp_path / "stdout.txt"
            ).read_text() == f"8 tasks, 8 to run on 2 local workers, 0 already in {out / sweep.RESULTS}\n"
            _wait("first row", lambda: _rows_written(out) >= 1, proc)
            workers = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
            assert len(workers) >= 2
            os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to the whole group
            proc.wait(DEADLINE)
        finally:
            _stop(proc)
    assert proc.returncode == 130
    err = (tmp_path / "stderr.txt").read_text().splitlines()
    assert (
        len(err) == 1
        and err[0].startswith("error: stopped: ")
        and err[0].endswith("run the same command again to run the rest")
    )
    _wait("workers to end", lambda: not any(_alive(p) for p in workers))
    before = _assert_whole_rows(out)
    assert len(before) == 1 and not (out / sweep.LOCK).exists()
    monkeypatch.setenv("FLOORLOC_CACHE_DIR", str(local[0] / "cache"))
    _resume_runs_the_rest(tmp_path, out, before, workers=1)


def test_a_killed_sweep_leaves_no_worker_behind_and_the_rerun_completes(local, tmp_path):
    require("psutil", "finds the sweep's worker processes")
    import psutil

    (tmp_path / "cache").symlink_to(local[0] / "cache")
    out = tmp_path / "out"
    proc = _start(tmp_path, SLOW, out, "--workers", "2")
    try:
        _wait("first row", lambda: _rows_written(out) >= 1, proc)
        workers = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
        os.kill(proc.pid, signal.SIGKILL)  # no chance to clean up: the workers must notice by themselves
        proc.wait(DEADLINE)
        _wait("orphaned workers to end", lambda: not any(_alive(p) for p in workers))
    finally:
        _stop(proc)
    _assert_whole_rows(out)
    with sweep.locked(out):  # the kernel released the lock with the process: a rerun may go on
        pass


def test_ctrl_c_on_dask_cancels_the_futures_and_the_rerun_completes(local, scheduler, tmp_path, monkeypatch):
    (tmp_path / "cache").symlink_to(local[0] / "cache")
    out = tmp_path / "out"
    with _closed(local[0] / "gate"):  # the Dask workers' gate: one task ends, the others wait
        proc = _start(tmp_path, SLOW, out, "--scheduler", scheduler, gate=local[0] / "gate")
        try:
            _wait("first row", lambda: _rows_written(out) >= 1, proc)
            proc.send_signal(signal.SIGINT)
            proc.wait(DEADLINE)
        finally:
            _stop(proc)
    assert proc.returncode == 130
    err = (tmp_path / "stderr.txt").read_text().splitlines()
    assert len(err) == 1 and err[0].startswith("error: stopped: "), err
    _wait("the scheduler to drop the sweep's tasks", lambda: not _scheduler_tasks(scheduler))
    before = _assert_whole_rows(out)
    assert len(before) == 1
    client = sweep.connect(scheduler)
    try:
        _resume_runs_the_rest(tmp_path, out, before, client=client)
    finally:
        client.close()
