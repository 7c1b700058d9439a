"""Two robots, one lifted off or put down mid-run: the multi-robot filter by id (``localize_many``) against the
joint PCRB of robots that enter and leave the floor (``evaluation.multi.joint_pcrb(..., present=...)``).

    nice -n 10 python benchmarks/bench_multi_present.py [--seeds 5] [--particles 1000] [--case both]
        [--lift 6] [--put 4]

bench_multi.py's two-robot run (benchmarks/configs/raised_floor_4x3.toml, random waypoints in each robot's half,
crossing to the seam, known controls, no prior, white noise, 20 Hz), 10 s, with r2 lifted off at --lift s
(``--case lift``: the readings carry r2 only before) or put down at --put s (``--case put``: only from then; its
controls cover only its frames on the floor, NaN before).  Each robot's error after convergence over its frames
on the floor, pooled over seeds, over the pooled joint bound; r1's over the frames before and after r2's event;
and the event's latency: the frames from the lift-off to the last frame of r2's track (0: it ends on r2's last
frame on the floor) and r2's poses while it is away, or the frames from the put-down to r2's first pose.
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


def scenario(seed: int, case: str, at: float, duration: float = 10.0):
    """The run: (floor, specs, t (T,) [s], truth id -> (T, 3), controls id -> (T, 2) (r2's NaN while away),
    readings (T, S) [N], on (T,) bool: r2 on the floor)."""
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
    on = t < at - 1e-9 if case == "lift" else t >= at - 1e-9
    z = expected_readings(floor, specs[:1], {"r1": truth["r1"]})
    z[on] += expected_readings(floor, specs[1:], {"r2": truth["r2"][on]})
    z = z + rng.standard_normal(z.shape) * floor.noise_std
    ctrl["r2"] = np.where(on[:, None], ctrl["r2"], np.nan)
    return floor, specs, t, truth, ctrl, z, on


def on_frames(t: np.ndarray, res) -> np.ndarray:
    """A track's poses (T, 3) spread over the run's frames t (T,): NaN where it has none."""
    out = np.full((len(t), 3), np.nan)
    out[np.searchsorted(t, res.t)] = res.poses
    return out


def run(seed: int, particles: int, case: str, at: float) -> dict:
    floor, specs, t, truth, ctrl, z, on = scenario(seed, case, at)
    res = localize_many(floor, specs, t, z, ctrl, Options(particles=particles), np.random.default_rng(seed + 10**6))
    gone = {"r1": truth["r1"], "r2": np.where(on[:, None], truth["r2"], np.nan)}
    bound = joint_pcrb(floor, specs, gone, ctrl, Options(), DT, present={"r2": on})
    est = {s.id: on_frames(t, res[s.id]) for s in specs}
    tracked = np.isfinite(est["r2"][:, 0])
    if case == "lift":
        k_off = int(np.argmin(on))  # r2's first frame away
        latency = int(np.flatnonzero(tracked)[-1]) - (k_off - 1) if tracked.any() else None
    else:
        latency = int(np.flatnonzero(tracked)[0]) - int(np.argmax(on)) if tracked.any() else None
    out = {"latency": latency, "away_poses": int(np.sum(tracked & ~on))}
    for s in specs:
        frames = on if s.id == "r2" else np.ones(len(t), bool)
        e = np.hypot(*(est[s.id][frames, :2] - truth[s.id][frames, :2]).T)
        h = wrap_angle(est[s.id][frames, 2] - truth[s.id][frames, 2])
        b = position_bound(bound.pose[s.id][frames])
        k = convergence_index(t[frames], converged_mask(np.nan_to_num(e, nan=np.inf), np.nan_to_num(h, nan=np.pi)),
                              CONVERGED_HOLD)  # fmt: skip
        if k is None:
            out[s.id] = None
            continue
        after = np.arange(len(e)) >= k
        before = after & (on[frames] if case == "lift" else ~on[frames])
        out[s.id] = {
            "untracked": int(np.sum(after & ~np.isfinite(e))),  # frames after convergence without a pose
            "sq_err": float(np.nansum(e[after] ** 2)),
            "sq_bound": float(np.sum(b[after] ** 2)),
            "sq_err_before": float(np.nansum(e[before] ** 2)),
            "sq_bound_before": float(np.sum(b[before] ** 2)),
            "sq_err_after_event": float(np.nansum(e[after & ~before] ** 2)),
            "sq_bound_after_event": float(np.sum(b[after & ~before] ** 2)),
        }
    return out


def report(case: str, at: float, rows: list[dict]) -> None:
    event = "lift-off" if case == "lift" else "put-down"
    print(f"r2 {'lifted off' if case == 'lift' else 'put down'} at {at:g} s, {len(rows)} seeds:")
    for rid in ("r1", "r2"):
        ok = [r[rid] for r in rows if r[rid] is not None]
        print(f"  {rid}: converged {len(ok)}/{len(rows)}", end="")

        def ratio(key, rows=ok):
            sb = sum(r[f"sq_bound{key}"] for r in rows)
            return np.sqrt(sum(r[f"sq_err{key}"] for r in rows) / sb) if sb else float("nan")

        print(f"; RMSE after convergence / joint PCRB {ratio(''):.3f}", end="")
        if rid == "r1":
            print(f" (before r2's {event} {ratio('_before'):.3f}, after {ratio('_after_event'):.3f})", end="")
        print(f"; frames after convergence without a pose {sum(r['untracked'] for r in ok)}")
    lat = [r["latency"] for r in rows]
    what = "frames from r2's last frame on the floor to its track's last pose" if case == "lift" else (
        "frames from the put-down to r2's first pose")  # fmt: skip
    print(f"  {what}: {lat}; r2's poses while away: {sum(r['away_poses'] for r in rows)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--case", choices=("lift", "put", "both"), default="both")
    ap.add_argument("--lift", type=float, default=6.0, help="r2 lifted off at this time [s] (--case lift)")
    ap.add_argument("--put", type=float, default=4.0, help="r2 put down at this time [s] (--case put)")
    args = ap.parse_args()
    for case in ("lift", "put") if args.case == "both" else (args.case,):
        at = args.lift if case == "lift" else args.put
        report(case, at, [run(seed, args.particles, case, at) for seed in range(args.seeds)])


if __name__ == "__main__":
    main()
