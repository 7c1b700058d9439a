"""How far the pf drifts over a long realistic run without re-taring (no per-channel bias state yet).

    python benchmarks/bench_drift.py [--minutes 60] [--particles 2000] [--seed 0] [--window 5]

A --minutes realistic recording of examples/paper_sim.toml's figure-8 (HX711 zero drift and creep at the
model's values, ``floorloc.hx711.HX711Model``: drift 3e-4 of full scale after 5 min, a random walk), each
channel at its own sample time, localized by pf with --particles: the position RMSE over the first and the
last --window minutes, and the drift of the channels' zeros at the end [N].
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from floorloc.config import load_config
from floorloc.evaluation import position_errors
from floorloc.floor import Floor
from floorloc.localization import Options, localize
from floorloc.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=float, default=5.0)
    args = ap.parse_args()
    floor = Floor(load_config(ROOT / "examples" / "paper_sim.toml"))
    t0 = time.perf_counter()
    run = simulate(floor, "figure8", 60 * args.minutes, rng=np.random.default_rng(args.seed), realistic=True)
    t1 = time.perf_counter()
    traj = localize(
        floor,
        run.t,
        run.readings,
        run.controls,
        method="pf",
        seed=args.seed + 10_000,
        options=Options(particles=args.particles, latency=0.0),
        sample_times=run.sample_times,
    )
    t2 = time.perf_counter()
    err = position_errors(run.truth, traj.poses)
    w = 60 * args.window
    first = (run.t >= 3.0) & (run.t < w)  # after convergence (within 3 s)
    last = run.t >= run.t[-1] - w
    report = {
        "minutes": args.minutes,
        "particles": args.particles,
        "seed": args.seed,
        "rmse_first_window_mm": 1e3 * float(np.sqrt(np.mean(err[first] ** 2))),
        "rmse_last_window_mm": 1e3 * float(np.sqrt(np.mean(err[last] ** 2))),
        "max_error_mm": 1e3 * float(err[run.t >= 3.0].max()),
        "simulate_s": round(t1 - t0, 1),
        "localize_s": round(t2 - t1, 1),
    }
    report["last_over_first"] = report["rmse_last_window_mm"] / report["rmse_first_window_mm"]
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
