"""Monte-Carlo sweeps: every combination of a spec's configs, trajectories, scenarios, methods, particle
counts and seeds is one task, run on a local process pool or on a Dask distributed cluster.

A task is a pure function of its description (``Task``: the validated floor travels with it, no file is
read where it runs): one simulated run scored by ``evaluation.scoring.score_seed``.  Results are appended
to ``results.csv``, one row per task, flushed as each task ends, so a stopped sweep loses only its running
tasks; a restarted one skips the tasks whose rows are there.  The pooled figures (``pool_runs``) are taken
in the spec's task order, so they do not depend on where or in which order the tasks ran.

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

import csv
import itertools
import os
import time
from collections.abc import Callable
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
#: How long to wait for a Dask scheduler [s].
CONNECT_TIMEOUT = 3.0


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
    for an unknown key or value, a config that does not load, or a sweep of nothing."""
    from floorloc.config import read_toml

    path = Path(path)
    data = read_toml(path)
    if "sweep" in data:
        if set(data) != {"sweep"} or not isinstance(data["sweep"], list):
            extra = sorted(set(data) - {"sweep"})
            raise FloorlocError(f"{path}: with [[sweep]] tables nothing else may be at the top (got {extra})")
        groups = [(f"sweep[{i}].", g) for i, g in enumerate(data["sweep"])]
    else:
        groups = [("", data)]
    tasks: dict[str, Task] = {}
    configs: dict[str, object] = {}
    for where, g in groups:
        for t in _group_tasks(path, where, g, configs):
            tasks.setdefault(t.key, t)
    if not tasks:
        raise FloorlocError(f"{path}: the sweep has no tasks")
    return list(tasks.values())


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
            raise FloorlocError(f"{path}: {where}{key}: expected a non-empty list (got {v!r})")
        for x in v:
            if allowed is not None and x not in allowed:
                raise FloorlocError(f"{path}: {where}{key}: unknown {x!r} (expected one of {', '.join(allowed)})")
        return v

    cfgs = names("configs", None if "configs" in g else ["paper_sim.toml"], None)
    trajectories = names("trajectories", ["figure8"], [k for k in TRAJECTORIES if k != "waypoints"])
    scenarios = names("scenarios", ["white"], SCENARIOS)
    methods = names("methods", ["pf"], METHODS)
    particles = g.get("particles", [None])
    particles = [particles] if isinstance(particles, int) else particles
    if not isinstance(particles, list) or not all(p is None or (type(p) is int and p >= 2) for p in particles):
        raise FloorlocError(f"{path}: {where}particles: expected a list of counts >= 2 (got {particles!r})")
    seeds = g.get("seeds", 1)
    if type(seeds) is int and seeds >= 1:
        seeds = range(seeds)
    elif isinstance(seeds, list) and len(seeds) == 2 and all(type(s) is int and s >= 0 for s in seeds):
        seeds = range(*seeds)
    else:
        raise FloorlocError(f"{path}: {where}seeds: expected a count or [first, stop] (got {seeds!r})")
    duration = g.get("duration", 10.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not duration > 0:
        raise FloorlocError(f"{path}: {where}duration: expected seconds > 0 (got {duration!r})")
    for name in cfgs:
        if name not in configs:
            configs[name] = _load_floor(path, where, name)
    out = []
    for c, tr, sc, m, p, s in itertools.product(cfgs, trajectories, scenarios, methods, particles, seeds):
        if m == "dead-reckoning" and sc == "no-controls":
            continue  # nothing to reckon from
        out.append(Task(c, tr, sc, m, p, float(duration), int(s), configs[c]))
    return out


def _load_floor(path: Path, where: str, name: str):
    from floorloc.config import load_config
    from floorloc.errors import ConfigError

    local = path.parent / name
    if not local.exists():
        from floorloc.evaluation.scoring import _shipped

        shipped = _shipped(name)
        if not shipped.exists():
            raise FloorlocError(f"{path}: {where}configs: no file {name!r} beside the spec nor a shipped example")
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


def finished_rows(out_dir: str | os.PathLike) -> dict[str, dict]:
    """The rows of ``out_dir/results.csv`` by task key (typed as ``run_task`` returns them); {} if none."""
    path = Path(out_dir) / RESULTS
    if not path.exists():
        return {}
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != TASK_COLUMNS + RESULT_COLUMNS:
            raise FloorlocError(f"{path}: not a sweep's results (its columns differ); give another --out")
        return {r["task"]: _typed(r) for r in reader if r.get("seconds") not in (None, "")}


def _typed(r: dict) -> dict:
    out = {}
    for k, v in r.items():
        if v == "" or v is None:
            out[k] = None
        elif k in ("converged", "back"):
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


def connect(address: str):
    """A dask.distributed Client of the scheduler at ``address``; FloorlocError (one line) if dask is not
    installed or the scheduler cannot be reached within CONNECT_TIMEOUT."""
    try:
        from distributed import Client
    except ImportError:
        raise FloorlocError(f'--scheduler {address}: needs dask, pip install "floorloc[dask]"') from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise FloorlocError(f"--scheduler {address}: cannot reach the scheduler ({why[:160]})") from None


def run_sweep(
    tasks: list[Task],
    out_dir: str | os.PathLike,
    workers: int = 1,
    client=None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], int]:
    """Run the tasks not yet in ``out_dir/results.csv`` and append their rows as each ends.

    workers: local processes (1: in this process); client: a dask.distributed Client (``connect``) to run
    them on instead.  progress(done, total) after each task.  -> (every task's row in task order, how many
    ran now).  ``out_dir`` is made if missing.
    """
    from floorloc.io.files import open_append

    done = finished_rows(out_dir)
    pending = [t for t in tasks if t.key not in done]
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    path = Path(out_dir) / RESULTS
    new = not path.exists() or path.stat().st_size == 0
    report = progress or (lambda d, n: None)
    total, count = len(tasks), len(tasks) - len(pending)
    report(count, total)
    with open_append(path, sync_every=0.0) as log:
        if new:
            log.write(",".join(TASK_COLUMNS + RESULT_COLUMNS) + "\n")
        for row in _results(pending, workers, client):
            log.write(_csv_line([_text(row[k]) for k in TASK_COLUMNS + RESULT_COLUMNS]))
            log.flush()
            done[row["task"]] = row
            count += 1
            report(count, total)
    return [done[t.key] for t in tasks], len(pending)


def _csv_line(values: list[str]) -> str:
    import io

    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def _results(pending: list[Task], workers: int, client):
    """Rows of the pending tasks as they end: in this process, on a process pool, or on a Dask cluster."""
    if not pending:
        return
    if client is not None:
        from distributed import as_completed

        futures = [client.submit(run_task, t, key=f"floorloc-{t.key}-{time.time_ns()}") for t in pending]
        for fut in as_completed(futures):
            yield fut.result()
        return
    if workers <= 1:
        for t in pending:
            yield run_task(t)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(run_task, t) for t in pending]
        for fut in as_completed(futures):
            yield fut.result()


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
