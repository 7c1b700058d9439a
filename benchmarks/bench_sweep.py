"""Speed-up of a sweep on 2 local workers over 1, and the rows in-process, on the pool and on Dask.

    python benchmarks/bench_sweep.py [--spec benchmarks/accuracy.toml] [--seeds 4] [--dask] [--json out.json]
    taskset -c 0,1 python benchmarks/bench_sweep.py ...     # pin to two cores (on a quiet machine)

The spec's tasks whose seed is below --seeds (the whole spec: --seeds 100) are run three or four times into
fresh folders with ``floorloc.sweep.run_sweep``, as ``floorloc sweep`` does: in this process (1 worker),
on a pool of 2 spawned workers, and with --dask on a ``distributed.LocalCluster`` of 2 worker processes of
one thread.  Before the clock starts the floor's influence field is built and one task is run, so that
every run reads the same cached field and compiled code.  Wall times include starting the pool or the
cluster.  The rows are compared without their ``seconds`` column: they must be equal to the last bit.

The figures depend on what else the machine runs: the script prints the load average before and after,
and the CPU time of this process and its children (on a full machine 2 workers get no more CPU than 1).
Linux shares the CPU between sessions (autogroups) before processes, so on a machine shared with other
sessions' jobs the figures of record were taken in a session of its own at a raised priority:

    setsid bash -c 'echo -15 > /proc/self/autogroup; exec taskset -c 0,1 python benchmarks/bench_sweep.py --seeds 4'
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

from floorloc import sweep

ROOT = Path(__file__).resolve().parents[1]


def _figures(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _cpu() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(label, tasks, out, **where):
    t0, c0 = time.perf_counter(), _cpu()
    rows, ran = sweep.run_sweep(tasks, out, **where)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    assert ran == len(tasks)
    print(f"{label:<28} {wall:8.1f} s wall  {cpu:8.1f} s CPU (this process and its ended children)")
    return rows, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", type=Path, default=ROOT / "benchmarks" / "accuracy.toml")
    ap.add_argument("--seeds", type=int, default=4, help="the tasks of the first SEEDS seeds of each table")
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster of 2 worker processes")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    tasks = [t for t in sweep.load_spec(args.spec) if t.seed < args.seeds]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"{args.spec.name}: {len(tasks)} tasks (seeds < {args.seeds}), {cores} cores for this process")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="floorloc-bench-sweep-") as tmp:
        tmp = Path(tmp)
        os.environ["FLOORLOC_CACHE_DIR"] = str(tmp / "cache")  # one field for all (the workers inherit it)
        sweep.run_sweep(tasks[:1], tmp / "warm", workers=1)  # builds the field, compiles the filters
        one, t1 = _timed("in this process (1 worker)", tasks, tmp / "one", workers=1)
        two, t2 = _timed("local pool of 2 workers", tasks, tmp / "two", workers=2)
        report = {"tasks": len(tasks), "cores": cores, "one_worker_s": t1, "two_workers_s": t2, "speedup": t1 / t2}
        equal = {"pool": _figures(two) == _figures(one)}
        if args.dask:
            from distributed import Client, LocalCluster

            t0 = time.perf_counter()
            with (
                LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
                Client(cluster, set_as_default=False) as client,
            ):
                on_dask, _ = _timed("Dask, 2 worker processes", tasks, tmp / "dask", client=client)
            report["dask_s"] = time.perf_counter() - t0
            equal["dask"] = _figures(on_dask) == _figures(one)
    load1 = os.getloadavg()
    report |= {"rows_equal": equal, "load_before": load0[0], "load_after": load1[0]}
    print(f"speed-up of 2 workers over 1: {t1 / t2:.2f}x")
    print("rows equal to the in-process ones: " + ", ".join(f"{k} {v}" for k, v in equal.items()))
    print(f"load average (1 min): {load0[0]:.2f} before, {load1[0]:.2f} after")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if not all(equal.values()):
        raise SystemExit("rows differ")


if __name__ == "__main__":
    main()
