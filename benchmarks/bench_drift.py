"""How far the pf drifts over a long realistic run without re-taring, with and without the bias state.

    python benchmarks/bench_drift.py [--minutes 60] [--particles 2000] [--seed 0] [--window 5] [--drift both]
    python benchmarks/bench_drift.py --short 10 --seeds 5 [--particles 2000]

A --minutes realistic recording of examples/paper_sim.toml's figure-8 (HX711 zero drift and creep at the
model's values, ``floorloc.hx711.HX711Model``: drift 3e-4 of full scale after 5 min, a random walk), each
channel at its own sample time, localized by pf with --particles: the position RMSE over the first and the
last --window minutes, for pf as it is (--drift off) and with each channel's zero drift as a state
(--drift on, ``floorloc.filters.bias``), or both.  --short S: instead, the cost of the bias state on short runs:
--seeds realistic (--white: white-noise) S-second runs, the position RMSE (after 1 s) with it off and on.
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
    ap.add_argument("--drift", choices=("off", "on", "both"), default="both")
    ap.add_argument("--short", type=float, default=None, help="seconds: the short-run cost instead of the soak")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--white", action="store_true", help="--short: white-noise runs instead of realistic ones")
    args = ap.parse_args()
    floor = Floor(load_config(ROOT / "examples" / "paper_sim.toml"))
    if args.short is not None:
        print(json.dumps(short_runs(floor, args), indent=1))
        return
    t0 = time.perf_counter()
    run = simulate(floor, "figure8", 60 * args.minutes, rng=np.random.default_rng(args.seed), realistic=True)
    report = {"minutes": args.minutes, "particles": args.particles, "seed": args.seed}
    report["simulate_s"] = round(time.perf_counter() - t0, 1)
    for drift in {"off": [False], "on": [True], "both": [False, True]}[args.drift]:
        t1 = time.perf_counter()
        traj = localize(
            floor,
            run.t,
            run.readings,
            run.controls,
            method="pf",
            seed=args.seed + 10_000,
            options=Options(particles=args.particles, latency=0.0, drift=drift),
            sample_times=run.sample_times,
        )
        err = position_errors(run.truth, traj.poses)
        w = 60 * args.window
        first = (run.t >= 3.0) & (run.t < w)  # after convergence (within 3 s)
        last = run.t >= run.t[-1] - w
        r = {
            "rmse_first_window_mm": 1e3 * float(np.sqrt(np.mean(err[first] ** 2))),
            "rmse_last_window_mm": 1e3 * float(np.sqrt(np.mean(err[last] ** 2))),
            "max_error_mm": 1e3 * float(err[run.t >= 3.0].max()),
            "localize_s": round(time.perf_counter() - t1, 1),
        }
        r["last_over_first"] = r["rmse_last_window_mm"] / r["rmse_first_window_mm"]
        report["drift_on" if drift else "drift_off"] = r
        print(json.dumps(report, indent=1), flush=True)


def short_runs(floor: Floor, args) -> dict:
    """The position RMSE [mm] (after 1 s) of --seeds realistic --short-second runs, bias state off and on."""
    out = {"seconds": args.short, "particles": args.particles, "seeds": args.seeds, "realistic": not args.white}
    out.update(off_mm=[], on_mm=[])
    for seed in range(args.seeds):
        run = simulate(floor, "figure8", args.short, rng=np.random.default_rng(seed), realistic=not args.white)
        keep = run.t >= 1.0
        for drift in (False, True):
            traj = localize(
                floor,
                run.t,
                run.readings,
                run.controls,
                method="pf",
                seed=seed + 10_000,
                options=Options(particles=args.particles, latency=0.0, drift=drift),
                sample_times=run.sample_times,
            )
            err = position_errors(run.truth, traj.poses)[keep]
            out["on_mm" if drift else "off_mm"].append(round(1e3 * float(np.sqrt(np.mean(err**2))), 4))
    out["mean_off_mm"] = float(np.mean(out["off_mm"]))
    out["mean_on_mm"] = float(np.mean(out["on_mm"]))
    out["on_over_off"] = out["mean_on_mm"] / out["mean_off_mm"]
    return out


if __name__ == "__main__":
    main()
