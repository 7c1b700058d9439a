"""Accuracy over many seeds of the paper scenario, every method on the same runs.

    python benchmarks/bench_accuracy.py [--seeds 100] [--scenario white|realistic|kidnap|no-controls|all]
                                        [--workers 2] [--json results.json] [--config FLOOR.toml]
                                        [--methods pf,ekf] [--no-sample-times]

Scenario: examples/paper_sim.toml (or --config: benchmarks/configs/raised_floor_4x3.toml is a 4 x 3-panel
raised floor whose figure-8 crosses seams and passes 4 cm from a panel corner), a figure-8 at 0.1 m/s
for --duration seconds at 20 Hz, uniform start (no initial pose given to any filter), known controls
unless 'no-controls'.  The scenarios, the convergence rule and the pooling are the library's
(``floorloc.evaluation``: ``SCENARIOS``, ``score_run``, ``pool_runs``, ``run_scenario``,
``accuracy_table``); this script only runs them.

* white: white sensor noise at the config's noise_std, for which the PCRB is exact;
* realistic: HX711 recordings (drift, quantization, spikes, unsynchronized channels) with each channel's
  sample time, which the filters use, against the PCRB of that model (``filters.asynchronous``); with
  --no-sample-times the filters are told only the readings' mean latency (1/86 s), as before;
* kidnap: white noise, the robot carried 0.3 m at half time; "back" = position < 5 mm and
  heading < 5 deg again (held 0.5 s) within 3 s of the kidnap;
* no-controls: white noise, no controls.csv (the velocities are in the filter's state).

Converged = position error < 5 mm and heading error < 5 deg, held 0.5 s, within 3 s of motion.
RMSE after convergence is pooled over the seeds that converged, and divided by the PCRB pooled the
same way (the root of the mean bound variance over the same samples).  --json writes the figures
in SI units (m, rad, s), keyed by scenario and method.
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

from floorloc.evaluation import SCENARIOS, accuracy_table, run_scenario  # noqa: E402
from floorloc.localization import METHODS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--scenario", default="all", choices=[*SCENARIOS, "all"])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--particles", type=int, default=None, help="default: the config's [filter]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--config", type=Path, default=ROOT / "examples" / "paper_sim.toml", help="the floor file")
    ap.add_argument("--methods", help="comma-separated methods (default: every method the scenario scores)")
    ap.add_argument("--no-sample-times", action="store_true", help="realistic: one latency for every channel")
    args = ap.parse_args()
    scenarios = SCENARIOS if args.scenario == "all" else (args.scenario,)
    report = {}
    for scenario in scenarios:
        methods = METHODS if scenario in ("white", "realistic") else ("pf", "pf-paper")
        if args.methods:
            methods = tuple(m for m in args.methods.split(",") if m in methods)
        t0 = time.perf_counter()
        with ProcessPoolExecutor(args.workers) as pool:
            figures = run_scenario(
                scenario,
                methods,
                range(args.seeds),
                args.duration,
                args.particles,
                args.config,
                mapper=pool.map,
                sample_times=not args.no_sample_times,
            )
        report[scenario] = figures
        print(f"\n== {scenario} on {args.config.name}: {args.seeds} seeds, {time.perf_counter() - t0:.0f} s")
        print(accuracy_table(figures))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
