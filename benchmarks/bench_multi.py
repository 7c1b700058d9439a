"""Several robots on one floor (filters.multi): accuracy against the joint PCRB, payload steps, births and
deaths, and the cost of a step against the number of robots.

    nice -n 10 python benchmarks/bench_multi.py [--part two|auto|scale|all] [--seeds 100] [--auto-seeds 20]
                                                [--particles 2000] [--json results.json]

* two: two robots on the 4 x 3-panel floor (benchmarks/configs/raised_floor_4x3.toml, a load cell in every
  pedestal), known controls, no prior (``localize_many`` finds both); r1 10 kg known, r2 10 kg with an
  unknown payload in [0, 10] kg that picks up 4 kg at 6 s and puts it down at 12 s; 16 s at 20 Hz, white
  noise.  Each robot drives random waypoints in its own half (r1 x <= 1.0 m, r2 x >= 1.4 m, so their
  footprints never meet), crossing to the seam x = 1.2 m where both load the pedestals between their panels.
  Converged: the accuracy table's rule (5 mm, 5 deg, held 0.5 s, within 3 s).  RMSE after convergence,
  pooled over seeds, over the pooled joint PCRB (``evaluation.multi.joint_pcrb``: both robots' poses and r2's
  mass), and the same over the frames where both robots read > COUPLE_SIGMAS sigma on a common pedestal.
  Payload: the delay until the mass estimate has moved half the step; the mass error 1 s after each step
  over its bound (the joint PCRB's, with the information restarted at the step); the position RMSE in the
  second before and after each step.
* auto: three robots of the config's type, no controls, ``localize_auto``; each drives random waypoints in
  its third of the floor (x in [0.25, 0.6], [1.0, 1.4], [1.8, 2.15] m: centres >= 0.4 m apart) and is put down
  and lifted off at random times over 60 s.  Mean OSPA (cutoff 0.1 m, order 2) outside the 1 s after each
  event; identity switches; how long after each put-down a track is within 5 mm of the robot, after each
  lift-off until the track count is right again.
* scale: 1-10 robots far apart on a 10.2 m x 6 m raised floor (benchmarks/configs/raised_floor_10x6.toml,
  198 pedestal cells), --particles per robot, known controls, the tracks started on the truth: the mean time
  of one full ``MultiRobotFilter.step`` (propagate, update, resample every robot) on one core.
"""

# ruff: noqa: E402 (the thread variables are set before numpy and numba load)
from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse
import json
import time
from pathlib import Path

import numpy as np

from floorloc.config import load_config
from floorloc.evaluation import CONVERGE_WITHIN, CONVERGED_HOLD, converged_mask, convergence_index
from floorloc.evaluation.multi import identity_switches, joint_pcrb, ospa_series, positions_at
from floorloc.evaluation.pcrb import position_bound
from floorloc.filters.multi import (
    COUPLE_SIGMAS,
    MultiRobotFilter,
    RobotSpec,
    expected_readings,
    localize_auto,
    localize_many,
)
from floorloc.floor import Floor
from floorloc.localization import Options, motion_model
from floorloc.robot import wrap_angle
from floorloc.sim.controller import follow_reference
from floorloc.sim.trajectories import reference_trajectory

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "benchmarks" / "configs"
RATE = 20.0
DT = 1.0 / RATE


def drive(cfg, waypoints, duration, speed, rng):
    """Truth (T, 3) and controls (T, 2) of the robot tracking waypoints (the simulator's controller, eqs 18-20
    noise from the config's [motion])."""
    ref = reference_trajectory("waypoints", cfg, duration, RATE, waypoints=np.asarray(waypoints), speed=speed)
    noise = rng.standard_normal((len(ref.t), 3)) * [
        cfg.motion.velocity_noise,
        cfg.motion.velocity_noise,
        cfg.motion.yaw_rate_noise,
    ]
    truth, _, controls = follow_reference(ref, noise, DT, speed, max_speed=0.5, max_yaw_rate=2.0, rng=rng)
    truth[:, 2] = wrap_angle(truth[:, 2])
    return ref.t, truth, controls


def sharing(floor, specs, truth, masses) -> np.ndarray:
    """(T,) bool: some sensor reads more than COUPLE_SIGMAS sigma from each of the two robots."""
    sig = floor.noise_std
    loud = [np.abs(expected_readings(floor, [s], {s.id: truth[s.id]}, {s.id: masses[s.id]})) > COUPLE_SIGMAS * sig
            for s in specs]  # fmt: skip
    return (loud[0] & loud[1]).any(axis=1)


# ---------------------------------------------------------------------- two robots


def two_robots(seed: int, particles: int) -> dict:
    cfg = load_config(CONFIGS / "raised_floor_4x3.toml")
    floor = Floor(cfg)
    rng = np.random.default_rng(seed)
    specs = [RobotSpec.from_model(floor.robot, "r1"), RobotSpec.from_model(floor.robot, "r2", payload=(0.0, 10.0))]
    duration = 16.0
    halves = {"r1": (0.3, 1.0), "r2": (1.4, 2.1)}
    seam = {"r1": (0.85, 1.0), "r2": (1.4, 1.55)}
    truth, ctrl = {}, {}
    for s, speed in zip(specs, (0.1, 0.08)):
        lo, hi = halves[s.id]
        pts = [[rng.uniform(lo, hi), rng.uniform(0.3, 1.5)] for _ in range(6)]
        pts[2] = [rng.uniform(*seam[s.id]), rng.uniform(0.4, 1.4)]
        pts[4] = [rng.uniform(*seam[s.id]), rng.uniform(0.4, 1.4)]
        t, truth[s.id], ctrl[s.id] = drive(cfg, pts, duration, speed, rng)
    steps = (6.0, 12.0)
    m2 = np.where((t >= steps[0]) & (t < steps[1]), 14.0, 10.0)
    masses = {"r1": np.full(len(t), specs[0].mass), "r2": m2 * specs[1].mass / 10.0}
    z = expected_readings(floor, specs, truth, masses)
    z = z + rng.standard_normal(z.shape) * floor.noise_std
    t0 = time.perf_counter()
    res = localize_many(floor, specs, t, z, ctrl, Options(particles=particles), np.random.default_rng(seed + 10**6))
    seconds = time.perf_counter() - t0
    step_frames = [int(np.searchsorted(t, s - 1e-9)) for s in steps]
    bound = joint_pcrb(floor, specs, truth, ctrl, Options(), DT, masses=masses, mass_changes={"r2": step_frames})
    share = sharing(floor, specs, truth, masses)
    out = {"seed": seed, "seconds": seconds, "frames": len(t), "sharing_frames": int(share.sum())}
    for s in specs:
        e = np.hypot(*(res[s.id].poses[:, :2] - truth[s.id][:, :2]).T)
        h = wrap_angle(res[s.id].poses[:, 2] - truth[s.id][:, 2])
        k = convergence_index(t, converged_mask(e, h), CONVERGED_HOLD)
        b = position_bound(bound.pose[s.id])
        r = {"converged": bool(k is not None and t[k] <= CONVERGE_WITHIN)}
        if r["converged"]:
            after = t >= t[k]
            r.update(
                sq_err=float(np.sum(e[after] ** 2)),
                sq_bound=float(np.sum(b[after] ** 2)),
                n=int(after.sum()),
                sq_err_shared=float(np.sum(e[after & share] ** 2)),
                sq_bound_shared=float(np.sum(b[after & share] ** 2)),
                n_shared=int((after & share).sum()),
            )
        out[s.id] = r
    m, sd = res["r2"].mass, res["r2"].mass_std
    payload = []
    for sf, before, after_m in zip(step_frames, (10.0, 14.0), (14.0, 10.0)):
        moved = np.flatnonzero(np.abs(m[sf:] - before) > 0.5 * abs(after_m - before))
        k1 = sf + int(RATE)
        e = np.hypot(*(res["r2"].poses[:, :2] - truth["r2"][:, :2]).T)
        payload.append(
            {
                "delay": float(t[sf + moved[0]] - t[sf]) if moved.size else None,
                "error_1s": float(m[k1] - after_m),
                "std_1s": float(sd[k1]),
                "bound_1s": float(np.sqrt(bound.mass_var["r2"][k1])),
                "pos_rms_before": float(np.sqrt(np.mean(e[sf - int(RATE) : sf] ** 2))),
                "pos_rms_after": float(np.sqrt(np.mean(e[sf : sf + int(RATE)] ** 2))),
            }
        )
    out["payload"] = payload
    return out


def summarize_two(runs: list[dict]) -> dict:
    out = {"seeds": len(runs), "sharing_fraction": float(np.mean([r["sharing_frames"] / r["frames"] for r in runs]))}
    for rid in ("r1", "r2"):
        rs = [r[rid] for r in runs]
        conv = [x for x in rs if x["converged"]]
        out[rid] = {"converged": len(conv)}
        if conv:
            out[rid]["rmse_mm"] = 1e3 * float(np.sqrt(sum(x["sq_err"] for x in conv) / sum(x["n"] for x in conv)))
            out[rid]["pcrb_mm"] = 1e3 * float(np.sqrt(sum(x["sq_bound"] for x in conv) / sum(x["n"] for x in conv)))
            out[rid]["rmse_over_pcrb"] = out[rid]["rmse_mm"] / out[rid]["pcrb_mm"]
            ns = sum(x["n_shared"] for x in conv)
            if ns:
                out[rid]["rmse_over_pcrb_shared"] = float(
                    np.sqrt(sum(x["sq_err_shared"] for x in conv) / sum(x["sq_bound_shared"] for x in conv))
                )
    steps = [p for r in runs for p in r["payload"]]
    delays = [p["delay"] for p in steps if p["delay"] is not None]
    out["payload"] = {
        "steps": len(steps),
        "detected": len(delays),
        "delay_max_s": max(delays) if delays else None,
        "delay_mean_s": float(np.mean(delays)) if delays else None,
        "mass_error_over_bound_1s_rms": float(np.sqrt(np.mean([(p["error_1s"] / p["bound_1s"]) ** 2 for p in steps]))),
        "mass_error_over_bound_1s_max": float(max(abs(p["error_1s"]) / p["bound_1s"] for p in steps)),
        "within_3_bounds": int(sum(abs(p["error_1s"]) <= 3 * p["bound_1s"] for p in steps)),
        "pos_rms_before_mm": 1e3 * float(np.sqrt(np.mean([p["pos_rms_before"] ** 2 for p in steps]))),
        "pos_rms_after_mm": 1e3 * float(np.sqrt(np.mean([p["pos_rms_after"] ** 2 for p in steps]))),
    }
    out["seconds_per_run"] = float(np.mean([r["seconds"] for r in runs]))
    return out


# ---------------------------------------------------------------------- births and deaths


def births(seed: int, particles: int) -> dict:
    cfg = load_config(CONFIGS / "raised_floor_4x3.toml")
    floor = Floor(cfg)
    rng = np.random.default_rng(seed)
    duration = 60.0
    specs = [RobotSpec.from_model(floor.robot, f"r{i}") for i in range(3)]
    truth, events = {}, []
    for i, s in enumerate(specs):
        lo, hi = ((0.25, 0.6), (1.0, 1.4), (1.8, 2.15))[i]
        pts = [[rng.uniform(lo, hi), rng.uniform(0.3, 1.5)] for _ in range(25)]
        t, p, _ = drive(cfg, pts, duration, 0.08, rng)
        down = 0.0 if i == 0 else rng.uniform(0.0, 15.0)
        up = rng.uniform(25.0, 40.0)
        again = rng.uniform(up + 3.0, 55.0) if rng.random() < 0.7 else None
        here = (t >= down) & (t < up)
        if again is not None:
            here |= t >= again
        p[~here] = np.nan
        truth[s.id] = p
        events += [("down", down, s.id), ("up", up, s.id)] + ([("down", again, s.id)] if again is not None else [])
    z = expected_readings(floor, specs, truth)
    z = z + rng.standard_normal(z.shape) * floor.noise_std
    t0 = time.perf_counter()
    res = localize_auto(floor, specs[0], t, z, Options(particles=particles), np.random.default_rng(seed + 10**6))
    seconds = time.perf_counter() - t0
    gt = {k: (t[np.isfinite(v[:, 0])], v[np.isfinite(v[:, 0])]) for k, v in truth.items()}
    series = ospa_series(t, gt, res)
    quiet = np.ones(len(t), dtype=bool)
    for _, te, _ in events:
        if te > 0:
            quiet &= ~((t >= te) & (t < te + 1.0))
    est_pos = positions_at(t, res)
    n_true = sum(np.isfinite(v[:, 0]) for v in truth.values())
    n_est = sum(np.isfinite(v[:, 0]) for v in est_pos.values())
    delays = {"down": [], "up": []}
    for kind, te, rid in events:
        if te <= 0:
            continue
        k0 = int(np.searchsorted(t, te - 1e-9))
        if kind == "down":
            d = np.fmin.reduce([np.hypot(*(p - truth[rid][:, :2]).T) for p in est_pos.values()], axis=0)
            hit = np.flatnonzero(d[k0:] < 0.005)
        else:
            hit = np.flatnonzero(n_est[k0:] == n_true[k0:])
        delays[kind].append(float(t[k0 + hit[0]] - t[k0]) if hit.size else None)
    return {
        "seed": seed,
        "seconds": seconds,
        "ospa_mean_quiet_mm": 1e3 * float(series[quiet].mean()),
        "ospa_mean_all_mm": 1e3 * float(series.mean()),
        "switches": identity_switches(t, gt, res),
        "tracks": len(res),
        "events": len(events),
        "delays": delays,
    }


def summarize_auto(runs: list[dict]) -> dict:
    down = [d for r in runs for d in r["delays"]["down"]]
    up = [d for r in runs for d in r["delays"]["up"]]
    return {
        "seeds": len(runs),
        "ospa_mean_quiet_mm": float(np.mean([r["ospa_mean_quiet_mm"] for r in runs])),
        "ospa_mean_quiet_worst_mm": float(max(r["ospa_mean_quiet_mm"] for r in runs)),
        "ospa_mean_all_mm": float(np.mean([r["ospa_mean_all_mm"] for r in runs])),
        "switches": int(sum(r["switches"] for r in runs)),
        "put_downs": len(down),
        "found_within_1s": int(sum(d is not None and d <= 1.0 for d in down)),
        "found_delay_max_s": max((d for d in down if d is not None), default=None),
        "lift_offs": len(up),
        "dropped_within_1s": int(sum(d is not None and d <= 1.0 for d in up)),
        "dropped_delay_max_s": max((d for d in up if d is not None), default=None),
        "seconds_per_run": float(np.mean([r["seconds"] for r in runs])),
    }


# ---------------------------------------------------------------------- scale


def scale(particles: int, counts=range(1, 11), steps: int = 40) -> list[dict]:
    floor = Floor(load_config(CONFIGS / "raised_floor_10x6.toml"))
    spec = RobotSpec.from_model(floor.robot, "r")
    motion = motion_model(floor, Options(), True)
    places = [(1.5 + 2.0 * i, 1.5 + 3.0 * j) for j in range(2) for i in range(5)]
    rows = []
    for count in counts:
        rng = np.random.default_rng(count)
        specs = [RobotSpec(f"r{i}", spec.wheels, spec.unit_loads, spec.mass) for i in range(count)]
        u = {s.id: (0.05, 0.1) for s in specs}
        truth = {s.id: np.empty((steps + 1, 3)) for s in specs}
        for s, (x, y) in zip(specs, places):
            p = truth[s.id]
            p[0] = (x, y, rng.uniform(0, 2 * np.pi))
            for k in range(1, steps + 1):
                p[k] = motion.mean(p[k - 1][None], u[s.id], DT)[0]
        z = expected_readings(floor, specs, truth)
        z = z + rng.standard_normal(z.shape) * floor.noise_std
        mf = MultiRobotFilter(floor, particles, rng)
        for s in specs:
            tr = mf.search(s, motion, z[0], s.id, 0, center=truth[s.id][0, :2])
            tr.particles = truth[s.id][0] + rng.standard_normal((particles, 3)) * [0.001, 0.001, 0.01]
            tr.log_w = np.zeros(particles)
            mf.prepare(tr)
            mf.add_track(tr)
        for k in range(1, 6):  # warm up (numba, caches)
            mf.step(u, z[k], DT)
        t0 = time.perf_counter()
        for k in range(6, steps + 1):
            mf.step(u, z[k], DT)
        ms = (time.perf_counter() - t0) / (steps - 5) * 1e3
        err = max(float(np.hypot(*(mf.estimate(tr)[0][:2] - truth[tr.id][-1, :2]))) for tr in mf.tracks)
        rows.append({"robots": count, "step_ms": ms, "worst_error_mm": 1e3 * err})
        print(f"  {count:2d} robots: {ms:6.1f} ms a step (worst position error {1e3 * err:.2f} mm)", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", default="all", choices=["two", "auto", "scale", "all"])
    ap.add_argument("--seeds", type=int, default=100, help="two-robot runs")
    ap.add_argument("--auto-seeds", type=int, default=20, help="births-and-deaths runs")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--particles", type=int, default=2000, help="per robot")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    report = {"particles": args.particles}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if args.part in ("two", "all"):
        runs = []
        for s in seeds:
            runs.append(two_robots(s, args.particles))
            r = runs[-1]
            print(
                f"two seed {s}: r1 {r['r1']['converged']} r2 {r['r2']['converged']}, {r['seconds']:.1f} s", flush=True
            )
        report["two"] = summarize_two(runs)
        report["two_runs"] = runs
        print(json.dumps(report["two"], indent=1), flush=True)
    if args.part in ("auto", "all"):
        runs = []
        for s in range(args.first_seed, args.first_seed + args.auto_seeds):
            runs.append(births(s, args.particles))
            r = runs[-1]
            found = max((d for d in r["delays"]["down"] if d is not None), default=0.0)
            print(f"auto seed {s}: OSPA {r['ospa_mean_quiet_mm']:.2f} mm, {r['switches']} switches, "
                  f"{r['tracks']} tracks for {r['events']} events (found within {found:.2f} s), "
                  f"{r['seconds']:.1f} s", flush=True)  # fmt: skip
        report["auto"] = summarize_auto(runs)
        report["auto_runs"] = runs
        print(json.dumps(report["auto"], indent=1), flush=True)
    if args.part in ("scale", "all"):
        print("scale (one core):", flush=True)
        report["scale"] = scale(args.particles)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
