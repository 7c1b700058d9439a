"""Monte-Carlo sweeps: every combination of a spec's configs, trajectories, scenarios, methods, particle
counts and seeds is one task, run on a local process pool or on a Dask distributed cluster.

A task is a pure function of its description (``Task``: the validated floor travels with it, no file is
read where it runs): one simulated run scored by ``evaluation.scoring.score_seed``.  Results are appended
to ``results.csv``, one row per task, flushed as each task ends, so a stopped sweep loses only its running
tasks; a restarted one skips the tasks whose rows are there.  The pooled figures (``pool_runs``) are taken
in the spec's task order, so they do not depend on where or in which order the tasks ran.

Every task is checked when the spec is read (its names, its duration, its particle cloud's memory), so a
refused spec leaves nothing behind.  One sweep at a time writes into a folder (``LOCK``, an fcntl lock), and
a cut last row (a sweep killed mid-write) is dropped before rows are appended.  Stopped with Ctrl-C
(KeyboardInterrupt), a sweep cancels what is pending and ends its local workers before the exception goes
on; a worker also ends when its parent does.  A warning a task logs comes back with its row and is logged
again here (``floorloc.sweep``) with the task's key.

A spec is a TOML file with the keys of ``SPEC_KEYS`` at the top level (one product), or ``[[sweep]]``
tables of them (the union of their products)::

    configs = ["paper_sim.toml"]        # relative to the spec's folder, else a shipped example
    trajectories = ["figure8"]          # floorloc.sim.TRAJECTORIES but waypoints
    scenarios = ["white", "kidnap"]     # evaluation.SCENARIOS
    methods = ["pf", "ekf"]             # localization.METHODS (dead-reckoning needs controls)
    particles = [10000]                 # optional: the config's [filter]
    seeds = [0, 100]                    # range(0, 100); or a count
    duration = 10.0                     # s
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import logging
import math
import os
import signal
import stat
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from floorloc.errors import FloorlocError

#: What a spec (or one of its [[sweep]] tables) may say.
SPEC_KEYS = ("configs", "trajectories", "scenarios", "methods", "particles", "seeds", "duration")
#: The columns of results.csv: the task, then ``score_run``'s figures and the method's wall time [s].
TASK_COLUMNS = ("task", "config", "trajectory", "scenario", "method", "particles", "duration", "seed")
RESULT_COLUMNS = (
    "converged",
    "time_to_converge",
    "n",
    "sq_position",
    "n_after",
    "sq_position_after",
    "sq_bound_after",
    "sq_heading_after",
    "time_back",
    "back",
    "seconds",
)
RESULTS = "results.csv"
TABLE = "table.txt"
#: The lock file of a folder being swept into (held with fcntl.flock while a sweep runs; removed after).
LOCK = ".sweep.lock"
#: The scheduler address schemes ``connect`` takes (tls:// would need certificates, which it does not pass).
SCHEMES = ("tcp",)
#: How long to wait for a Dask scheduler [s].
CONNECT_TIMEOUT = 3.0
#: How often a local worker looks whether its parent still runs [s].
PARENT_POLL = 0.5

log = logging.getLogger("floorloc.sweep")


@dataclass(frozen=True)
class Task:
    """One run: where (config label and its validated floor), how (trajectory, scenario, method, particles,
    duration [s]) and the seed."""

    config: str
    trajectory: str
    scenario: str
    method: str
    particles: int | None
    duration: float
    seed: int
    floor: object = field(compare=False, repr=False)

    @property
    def key(self) -> str:
        """The task's identity in results.csv."""
        p = "config" if self.particles is None else self.particles
        return f"{self.config}|{self.trajectory}|{self.scenario}|{self.method}|{p}|{self.duration:g}|{self.seed}"

    @property
    def group(self) -> str:
        """The label its pooled figures go under (everything but method and seed)."""
        p = "config's particles" if self.particles is None else f"{self.particles} particles"
        return f"{self.scenario} on {self.config}, {self.trajectory}, {self.duration:g} s, {p}"


def load_spec(path: str | os.PathLike) -> list[Task]:
    """The tasks of a sweep spec, in order, each once.  FloorlocError (one line naming the file and the key)
    for an unknown key or value, an empty spec or table, a config that does not load, a duration no run can
    have or a particle cloud that does not fit in memory: every task is checked before any runs."""
    from floorloc.config import read_toml

    path = Path(path)
    data = read_toml(path)
    if not data:
        raise FloorlocError(f"{path}: the spec is empty (give at least one of {', '.join(SPEC_KEYS)})")
    if "sweep" in data:
        if set(data) != {"sweep"}:
            extra = sorted(set(data) - {"sweep"})
            raise FloorlocError(f"{path}: with [[sweep]] tables nothing else may be at the top (got {extra})")
        if not isinstance(data["sweep"], list) or not data["sweep"]:
            raise FloorlocError(f"{path}: sweep: expected [[sweep]] tables (got {_shown(data['sweep'])})")
        groups = [(f"sweep[{i}].", g) for i, g in enumerate(data["sweep"])]
    else:
        groups = [("", data)]
    tasks: dict[str, Task] = {}
    configs: dict[str, object] = {}
    for where, g in groups:
        if not isinstance(g, dict):
            raise FloorlocError(f"{path}: {where[:-1]}: expected a [[sweep]] table (got {_shown(g)})")
        if not g:
            raise FloorlocError(f"{path}: {where[:-1]}: an empty table (give at least one of {', '.join(SPEC_KEYS)})")
        for t in _group_tasks(path, where, g, configs):
            tasks.setdefault(t.key, t)
    if not tasks:
        raise FloorlocError(f"{path}: the sweep has no tasks")
    return list(tasks.values())


def _shown(v) -> str:
    """A value of the spec as a message quotes it: in TOML, as it could be written (``[true]``, ``"pf"``),
    cut to 60 characters."""
    text = _toml(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _toml(v) -> str:
    """``v`` (a value tomllib read) as an inline TOML value: tomli_w writes each scalar and key, arrays and
    tables are written on one line (tomli_w would spread them over several)."""
    import tomli_w

    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        keys = [tomli_w.dumps({k: 0}).rpartition(" = ")[0] for k in v]  # quoted where not bare
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in zip(keys, v.values())) + "}"
    return tomli_w.dumps({"v": v}).partition(" = ")[2].rstrip("\n")


def _group_tasks(path: Path, where: str, g: dict, configs: dict) -> list[Task]:
    from floorloc.evaluation import SCENARIOS
    from floorloc.localization import METHODS
    from floorloc.sim import TRAJECTORIES

    for key in g:
        if key not in SPEC_KEYS:
            raise FloorlocError(f"{path}: {where}{key}: unknown key (expected one of {', '.join(SPEC_KEYS)})")

    def names(key, default, allowed):
        v = g.get(key, default)
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not v:
            raise FloorlocError(f"{path}: {where}{key}: expected a non-empty list of names (got {_shown(v)})")
        for x in v:
            if not isinstance(x, str) or not x:
                raise FloorlocError(f"{path}: {where}{key}: expected names (strings), got {_shown(x)}")
            if allowed is not None and x not in allowed:
                raise FloorlocError(f"{path}: {where}{key}: unknown {_shown(x)} (expected one of {', '.join(allowed)})")
        return v

    cfgs = names("configs", None if "configs" in g else ["paper_sim.toml"], None)
    trajectories = names("trajectories", ["figure8"], [k for k in TRAJECTORIES if k != "waypoints"])
    scenarios = names("scenarios", ["white"], SCENARIOS)
    methods = names("methods", ["pf"], METHODS)
    particles = g.get("particles", [None])
    particles = [particles] if type(particles) is int else particles
    counts = isinstance(particles, list) and particles and all(type(p) is int and p >= 2 for p in particles)
    if particles != [None] and not counts:  # [None]: not given, the config's
        raise FloorlocError(f"{path}: {where}particles: expected a list of counts >= 2 (got {_shown(particles)})")
    seeds = g.get("seeds", 1)
    if type(seeds) is int and seeds >= 1:
        seeds = range(seeds)
    elif isinstance(seeds, list) and len(seeds) == 2 and all(type(s) is int and s >= 0 for s in seeds):
        seeds = range(*seeds)
    else:
        raise FloorlocError(f"{path}: {where}seeds: expected a count or [first, stop] (got {_shown(seeds)})")
    if not seeds:
        raise FloorlocError(f"{path}: {where}seeds: [first, stop] has no seed (got [{seeds.start}, {seeds.stop}])")
    duration = g.get("duration", 10.0)
    _check_duration(path, where, duration)
    for name in cfgs:
        if name not in configs:
            configs[name] = _load_floor(path, where, name)
    out = []
    for c, tr, sc, m, p, s in itertools.product(cfgs, trajectories, scenarios, methods, particles, seeds):
        if m == "dead-reckoning" and sc == "no-controls":
            continue  # nothing to reckon from
        out.append(Task(c, tr, sc, m, p, float(duration), int(s), configs[c]))
    for t in {(t.config, t.particles, t.method, t.scenario): t for t in out}.values():
        _check_particles(path, where, t)
    return out


def _check_duration(path: Path, where: str, duration) -> None:
    """FloorlocError unless ``duration`` [s] is a run's length at the table's frame rate."""
    from floorloc.evaluation.scoring import TABLE_RATE
    from floorloc.sim.trajectories import MAX_FRAMES

    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not duration > 0:
        raise FloorlocError(f"{path}: {where}duration: expected seconds > 0 (got {_shown(duration)})")
    frames = duration * TABLE_RATE + 1
    if not math.isfinite(duration) or not frames <= MAX_FRAMES:
        raise FloorlocError(
            f"{path}: {where}duration: {duration:g} s at {TABLE_RATE:g} Hz is more than the {MAX_FRAMES:,} frames of "
            "one run"
        )
    if round(frames) < 2:
        raise FloorlocError(f"{path}: {where}duration: {duration:g} s at {TABLE_RATE:g} Hz is less than one frame")


def _check_particles(path: Path, where: str, task: Task) -> None:
    """FloorlocError when the task's particle filter would not fit in this machine's memory."""
    from floorloc import memory
    from floorloc.filters.models import ConstantVelocityMotion, ControlledMotion

    if task.method not in ("pf", "pf-paper"):
        return
    n = task.particles if task.particles is not None else task.floor.filter.particles
    dim = (ConstantVelocityMotion if task.scenario == "no-controls" else ControlledMotion).state_dim
    need = memory.particle_filter_bytes(n, dim, task.method == "pf")
    avail = memory.exceeds_memory(need)
    if avail is None:
        return
    key = f"{where}particles" if task.particles is not None else f"{where}configs: {task.config}'s filter.particles"
    raise FloorlocError(
        f"{path}: {key}: {n:,} particles need about {memory.format_bytes(need)}, {memory.machine_has(need, avail)}"
    )


def _load_floor(path: Path, where: str, name: str):
    from floorloc.config import load_config
    from floorloc.errors import ConfigError

    local = path.parent / name
    if not local.exists():
        from floorloc.evaluation.scoring import _shipped

        shipped = _shipped(name)
        if not shipped.exists():
            raise FloorlocError(f"{path}: {where}configs: no file {_toml(name)} beside the spec nor a shipped example")
        local = shipped
    try:
        cfg = load_config(local)
    except ConfigError as exc:
        raise FloorlocError(f"{path}: {where}configs: {str(exc).splitlines()[0]}") from None
    if cfg.motion is None or cfg.robot is None:
        raise FloorlocError(f"{path}: {where}configs: {name} has no [robot] or [motion], which a run needs")
    return cfg


def run_task(task: Task) -> dict:
    """One task's row of results.csv (TASK_COLUMNS + RESULT_COLUMNS, plain values; None where empty)."""
    from floorloc.evaluation.scoring import score_seed

    rows = score_seed(
        task.scenario, task.seed, (task.method,), task.duration, task.particles, task.floor, task.trajectory
    )
    row = rows[task.method]
    head = {
        "task": task.key,
        "config": task.config,
        "trajectory": task.trajectory,
        "scenario": task.scenario,
        "method": task.method,
        "particles": task.particles,
        "duration": task.duration,
        "seed": task.seed,
    }
    return head | {k: row.get(k) for k in RESULT_COLUMNS}


class _Caught(logging.Handler):
    """Keeps the floorloc warnings logged by one thread (a Dask worker may run several tasks at once)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.thread, self.messages = threading.get_ident(), []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread == self.thread:
            self.messages.append(record.getMessage())


def run_logged(task: Task) -> tuple[dict, list[str]]:
    """``run_task``, and the warnings it logged (floorloc's loggers) or raised (``warnings``), in order."""
    caught, logger = _Caught(), logging.getLogger("floorloc")
    logger.addHandler(caught)
    try:
        with warnings.catch_warnings(record=True) as raised:
            warnings.simplefilter("default")
            row = run_task(task)
    finally:
        logger.removeHandler(caught)
    return row, caught.messages + [str(w.message) for w in raised]


def finished_rows(out_dir: str | os.PathLike) -> dict[str, dict]:
    """The rows of ``out_dir/results.csv`` by task key (typed as ``run_task`` returns them); {} if none.

    A last line without its newline (cut by a stop mid-write) is not a row.  FloorlocError (one line naming
    the file, and the line where it is one) when results.csv is not a regular file, not text, or not a
    sweep's: other columns (told from its first bytes: a large foreign file is not read whole), a row of
    another length, a value that is not of its column's type."""
    from floorloc.io.files import read_text

    path = Path(out_dir) / RESULTS
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return {}
    if not stat.S_ISREG(st.st_mode):  # a FIFO would be read_text's, but reading it would wait for a writer
        raise FloorlocError(f"{path}: not a regular file (a sweep reads its results back); give another --out")

    def refused(message: str) -> FloorlocError:
        return FloorlocError(f"{message}; give another --out")

    columns = TASK_COLUMNS + RESULT_COLUMNS
    header = ",".join(columns)
    head = read_text(path, refused, "a sweep's results", limit=len(header) + len("\ufeff\r\n".encode()))
    first, newline, _ = head.partition("\n")
    if not (first.rstrip("\r") == header if newline else header.startswith(first)):  # no newline: a cut header
        raise refused(f"{path}: not a sweep's results (its columns differ)")
    lines = read_text(path, refused, "a sweep's results").splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()  # cut short: not a row (``open_append`` drops it before a sweep appends)
    done = {}
    for lineno, values in enumerate(csv.reader(lines[1:]), start=2):
        if len(values) != len(columns):
            raise refused(f"{path}:{lineno}: {len(values)} fields, expected {len(columns)}")
        try:
            row = _typed(dict(zip(columns, values)))
        except ValueError as exc:
            raise refused(f"{path}:{lineno}: not a sweep's row ({exc})") from None
        if row["seconds"] is not None:
            done[row["task"]] = row
    return done


def _typed(r: dict) -> dict:
    out = {}
    for k, v in r.items():
        if v == "" or v is None:
            out[k] = None
        elif k in ("converged", "back"):
            if v not in ("True", "False"):
                raise ValueError(f"{k} {v!r} is not True or False")
            out[k] = v == "True"
        elif k in ("n", "n_after", "seed", "particles"):
            out[k] = int(v)
        elif k in ("task", "config", "trajectory", "scenario", "method"):
            out[k] = v
        else:
            out[k] = float(v)
    return out


def _text(v) -> str:
    return "" if v is None else repr(v) if isinstance(v, float) else str(v)


def check_scheduler(address: str) -> str:
    """The address of a Dask scheduler as ``connect`` takes it (``tcp://HOST:PORT`` or ``HOST:PORT``);
    ValueError (one line, the reason) for another scheme or no port."""
    from urllib.parse import urlsplit

    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme == "tls":
        raise ValueError("tls:// needs certificates, which floorloc does not pass; use tcp:// (over an SSH tunnel)")
    if scheme not in SCHEMES:
        raise ValueError(f"{scheme}:// is not a scheme floorloc connects with (expected tcp://HOST:PORT)")
    try:
        parts = urlsplit(f"tcp://{rest}")
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"not HOST:PORT ({exc})") from None
    if not parts.hostname or port is None or parts.path or parts.query or parts.fragment:
        raise ValueError("expected tcp://HOST:PORT")
    return f"tcp://{rest}"


def connect(address: str):
    """A dask.distributed Client of the scheduler at ``address`` (``check_scheduler``'s); FloorlocError (one
    line) if dask is not installed, the address is not one, or the scheduler cannot be reached within
    CONNECT_TIMEOUT.  A failed connection leaves nothing to close (no client lingers past the error)."""
    try:
        from distributed import Client
    except ImportError:
        raise FloorlocError(f'--scheduler {address}: needs dask, pip install "floorloc[dask]"') from None
    try:
        check_scheduler(address)
    except ValueError as exc:
        raise FloorlocError(f"--scheduler {address}: {exc}") from None

    class _Client(Client):
        def __init__(self, *args, **kw):
            try:
                super().__init__(*args, **kw)
            except BaseException:
                # Not connected: nothing to close; its __del__ would wait 2 timeouts, then print a traceback
                self.status = "closed"
                with contextlib.suppress(Exception):
                    self._loop_runner.stop()
                raise

    try:
        return _Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError, MemoryError, RuntimeError) as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise FloorlocError(f"--scheduler {address}: cannot reach the scheduler ({why[:160]})") from None


@contextlib.contextmanager
def locked(out_dir: str | os.PathLike) -> Iterator[None]:
    """Hold ``out_dir/LOCK`` (fcntl.flock) while the block runs: one sweep at a time writes into a folder.
    FloorlocError (one line) at once when another process holds it.  The lock file is removed after."""
    import fcntl

    path = Path(out_dir) / LOCK
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise FloorlocError(f"{path}: cannot make the sweep's lock file ({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            os.close(fd)
            by = f" (process {holder})" if holder.isdigit() else ""
            raise FloorlocError(
                f"{out_dir}: another sweep is writing into this folder{by}; wait for it to end or give another --out"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:  # its last holder removed it as we opened it: take a new one
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)


def run_sweep(
    tasks: list[Task],
    out_dir: str | os.PathLike,
    workers: int = 1,
    client=None,
    progress: Callable[[int, int], None] | None = None,
    group_done: Callable[[str, int], None] | None = None,
    plan: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], int]:
    """Run the tasks not yet in ``out_dir/results.csv`` and append their rows as each ends.

    workers: local processes (1: in this process; never more than there are tasks to run); client: a
    dask.distributed Client (``connect``) to run them on instead.  plan(to_run, workers) once the folder is
    locked and results.csv read, before anything runs: how many tasks are not done, on how many local
    processes (at least 1).  progress(done, total) once before the first task and after each;
    group_done(label, tasks) when the last task of a group (``Task.group``) ends.  -> (every task's row in
    task order, how many ran now).  ``out_dir`` is made if missing and ``locked`` while the sweep runs (a
    sweep already there is refused before any callback); a cut last line of results.csv is dropped
    (``open_append``) and its task run again.  KeyboardInterrupt (or any error) cancels the pending tasks
    and ends the local workers before it goes on; every row written is whole.
    """
    from floorloc.io.files import open_append

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    path = Path(out_dir) / RESULTS
    with locked(out_dir):
        done = finished_rows(out_dir)
        pending = [t for t in tasks if t.key not in done]
        workers = max(1, min(workers, len(pending)))
        if plan is not None:
            plan(len(pending), workers)
        report = progress or (lambda d, n: None)
        total, count = len(tasks), len(tasks) - len(pending)
        left: dict[str, int] = {}
        for t in pending:
            left[t.group] = left.get(t.group, 0) + 1
        size = dict(left)
        by_key = {t.key: t for t in pending}
        report(count, total)
        with open_append(path, sync_every=0.0) as out:  # a cut last line dropped, with a warning
            if out.size == 0:
                out.write(",".join(TASK_COLUMNS + RESULT_COLUMNS) + "\n")
            for row, messages in _results(pending, workers, client):
                for m in messages:
                    log.warning("task %s: %s", row["task"], m)
                out.write(_csv_line([_text(row[k]) for k in TASK_COLUMNS + RESULT_COLUMNS]))
                done[row["task"]] = row
                count += 1
                report(count, total)
                group = by_key[row["task"]].group
                left[group] -= 1
                if not left[group] and group_done is not None:
                    group_done(group, size[group])
    return [done[t.key] for t in tasks], len(pending)


def _csv_line(values: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def _results(pending: list[Task], workers: int, client):
    """(row, warnings) of the pending tasks as they end: in this process, on a process pool, or on a Dask
    cluster.  Closed early (an error, KeyboardInterrupt), it cancels what has not ended."""
    if not pending:
        return
    if client is not None:
        yield from _on_dask(pending, client)
    elif workers <= 1:
        for t in pending:
            yield run_logged(t)
    else:
        yield from _on_pool(pending, workers)


def _on_dask(pending: list[Task], client):
    from distributed import as_completed

    stamp = time.time_ns()
    futures = [client.submit(run_logged, t, key=f"floorloc-{t.key}-{stamp}", pure=False) for t in pending]
    try:
        for fut in as_completed(futures, loop=client.loop):
            try:
                result = fut.result()
            except FloorlocError:
                raise
            except Exception as exc:  # the cluster's (a worker's other environment, a lost worker): one line
                why = " ".join(str(exc).split())[:200] or type(exc).__name__
                raise FloorlocError(f"a task failed on the Dask cluster ({type(exc).__name__}: {why})") from None
            yield result
    finally:
        with contextlib.suppress(Exception):
            client.cancel([f for f in futures if not f.done()], force=True)


def _on_pool(pending: list[Task], workers: int):
    """On ``workers`` spawned processes (not forked: the parent may run threads, a progress bar's, Dask's)
    that ignore SIGINT (the parent stops them) and end when the parent does."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_start, initargs=(os.getpid(),))
    futures: dict = {}
    try:
        with _sigint_ignored():  # a Ctrl-C while they start up reaches no worker (they inherit the ignore)
            futures = {pool.submit(run_logged, t): t for t in pending}
        for fut in as_completed(futures):
            try:
                result = fut.result()
            except BrokenProcessPool:
                raise FloorlocError(
                    "a local worker process ended unexpectedly (killed, or out of memory?); the same command again "
                    "runs the tasks not done"
                ) from None
            yield result
    except BaseException:
        for fut in futures:
            fut.cancel()
        # the running tasks too: end the workers (Python 3.14 has pool.terminate_workers() for this)
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _worker_start(parent: int) -> None:
    """A local worker: SIGINT is its parent's to handle; it exits when its parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="floorloc-parent-watch", daemon=True).start()


def pooled(tasks: list[Task], rows: list[dict]) -> dict[str, dict[str, dict]]:
    """{group label: {method: ``pool_runs``'s figures}} of the rows (in task order)."""
    from floorloc.evaluation.scoring import pool_runs

    groups: dict[str, dict[str, list[dict]]] = {}
    for t, r in zip(tasks, rows):
        score = {k: r[k] for k in RESULT_COLUMNS if r[k] is not None or k in ("time_to_converge", "time_back")}
        if t.scenario != "kidnap":
            score.pop("time_back", None)
            score.pop("back", None)
        groups.setdefault(t.group, {}).setdefault(t.method, []).append(score)
    return {g: {m: pool_runs(runs) for m, runs in ms.items()} for g, ms in groups.items()}


def table_text(figures: dict[str, dict[str, dict]]) -> str:
    """``pooled``'s figures as one ``accuracy_table`` per group."""
    from floorloc.evaluation import accuracy_table

    return "\n\n".join(f"== {g}\n{accuracy_table(f)}" for g, f in figures.items()) + "\n"
