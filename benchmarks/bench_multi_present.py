"""Two robots, one lifted off mid-run: the multi-robot filter against the joint PCRB of robots that leave the
floor (``evaluation.multi.joint_pcrb(..., present=...)``).

    nice -n 10 python benchmarks/bench_multi_present.py [--seeds 5] [--particles 1000] [--lift 6]

bench_multi.py's two-robot run (benchmarks/configs/raised_floor_4x3.toml, random waypoints in each robot's half,
crossing to the seam, known controls, no prior, white noise, 20 Hz), 10 s, with r2 lifted off at --lift s: the
readings carry r2 only before.  r1's error after convergence over all frames, r2's over its frames on the floor,
each pooled over seeds over the pooled joint bound (with r2 present until its lift-off), and r1's over the
frames before and after the lift-off.
"""

# ruff: noqa: E402 (the thread variables are set before numpy and numba load)
from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse

import numpy as np
from bench_multi import CONFIGS, DT, drive

from floorloc.config import load_config
from floorloc.evaluation import CONVERGED_HOLD, converged_mask, convergence_index
from floorloc.evaluation.multi import joint_pcrb
from floorloc.evaluation.pcrb import position_bound
from floorloc.filters.multi import RobotSpec, expected_readings, localize_many
from floorloc.floor import Floor
from floorloc.localization import Options
from floorloc.robot import wrap_angle


def run(seed: int, particles: int, lift: float, duration: float = 10.0) -> dict:
    cfg = load_config(CONFIGS / "raised_floor_4x3.toml")
    floor = Floor(cfg)
    rng = np.random.default_rng(seed)
    specs = [RobotSpec.from_model(floor.robot, "r1"), RobotSpec.from_model(floor.robot, "r2")]
    halves, seam = {"r1": (0.3, 1.0), "r2": (1.4, 2.1)}, {"r1": (0.85, 1.0), "r2": (1.4, 1.55)}
    truth, ctrl = {}, {}
    for s, speed in zip(specs, (0.1, 0.08)):
        lo, hi = halves[s.id]
        pts = [[rng.uniform(lo, hi), rng.uniform(0.3, 1.5)] for _ in range(5)]
        pts[2] = [rng.uniform(*seam[s.id]), rng.uniform(0.4, 1.4)]
        t, truth[s.id], ctrl[s.id] = drive(cfg, pts, duration, speed, rng)
    on = t < lift - 1e-9
    gone = {"r1": truth["r1"], "r2": np.where(on[:, None], truth["r2"], np.nan)}
    z = expected_readings(floor, specs[:1], {"r1": truth["r1"]})
    z[on] += expected_readings(floor, specs[1:], {"r2": truth["r2"][on]})
    z = z + rng.standard_normal(z.shape) * floor.noise_std
    res = localize_many(floor, specs, t, z, ctrl, Options(particles=particles), np.random.default_rng(seed + 10**6))
    bound = joint_pcrb(floor, specs, gone, ctrl, Options(), DT, present={"r2": on})
    out = {}
    for s in specs:
        frames = on if s.id == "r2" else np.ones(len(t), bool)
        e = np.hypot(*(res[s.id].poses[frames, :2] - truth[s.id][frames, :2]).T)
        h = wrap_angle(res[s.id].poses[frames, 2] - truth[s.id][frames, 2])
        b = position_bound(bound.pose[s.id][frames])
        k = convergence_index(t[frames], converged_mask(e, h), CONVERGED_HOLD)
        if k is None:
            out[s.id] = None
            continue
        after = np.arange(len(e)) >= k
        before_lift = after & on[frames]
        out[s.id] = {
            "sq_err": float(np.sum(e[after] ** 2)),
            "sq_bound": float(np.sum(b[after] ** 2)),
            "sq_err_before": float(np.sum(e[before_lift] ** 2)),
            "sq_bound_before": float(np.sum(b[before_lift] ** 2)),
            "sq_err_after_lift": float(np.sum(e[after & ~on[frames]] ** 2)),
            "sq_bound_after_lift": float(np.sum(b[after & ~on[frames]] ** 2)),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--lift", type=float, default=6.0, help="r2 lifted off at this time [s]")
    args = ap.parse_args()
    rows = [run(seed, args.particles, args.lift) for seed in range(args.seeds)]
    for rid in ("r1", "r2"):
        ok = [r[rid] for r in rows if r[rid] is not None]
        print(f"{rid}: converged {len(ok)}/{len(rows)}", end="")

        def ratio(key, rows=ok):
            sb = sum(r[f"sq_bound{key}"] for r in rows)
            return np.sqrt(sum(r[f"sq_err{key}"] for r in rows) / sb) if sb else float("nan")

        print(f"; RMSE after convergence / joint PCRB {ratio(''):.3f}", end="")
        if rid == "r1":
            print(f" (before r2's lift-off {ratio('_before'):.3f}, after {ratio('_after_lift'):.3f})", end="")
        print()


if __name__ == "__main__":
    main()
