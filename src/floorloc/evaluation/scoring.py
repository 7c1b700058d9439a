"""The accuracy table: the README's scenarios simulated over seeds, every method on the same runs.

Each run is scored by the one convergence rule (``score_run``, ``floorloc.evaluation.convergence``) and the
runs of a method pooled (``pool_runs``); ``run_scenario`` does a scenario over seeds, ``accuracy_table``
prints it.  ``benchmarks/bench_accuracy.py`` and the test of record call these.
"""

from __future__ import annotations

import functools
import itertools
import os
import time
from collections.abc import Callable, Iterable
from importlib import resources
from pathlib import Path

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.evaluation.convergence import CONVERGE_WITHIN, CONVERGED_HOLD, converged_mask, convergence_index
from floorloc.evaluation.matching import frame_intervals, heading_errors, position_errors
from floorloc.evaluation.pcrb import pcrb, position_bound

#: The scenarios of the accuracy table (README, "Accuracy"):
#: white: white sensor noise at the config's noise_std, for which the PCRB is exact;
#: realistic: HX711 recordings (drift, quantization, spikes, unsynchronized channels) with each channel's
#: sample time, which the filters use (``filters.asynchronous``), scored against the bound of that model
#: (``asynchronous_pcrb``); with ``sample_times=False`` the filters are told only the readings' mean latency
#: REALISTIC_LATENCY, against the same bound;
#: kidnap: white noise, the robot carried 0.3 m at half time;
#: no-controls: white noise, no controls (the velocities in the filter's state).
SCENARIOS = ("white", "realistic", "kidnap", "no-controls")

#: s the filters are told the readings lag in the realistic scenario: an HX711 value averages the load
#: 1/(2 f) to 3/(2 f) before its frame, f = 80-92 SPS, so about 1/f at f = 86 SPS.
REALISTIC_LATENCY = 1 / 86

#: The table's trajectory and frame rate: a figure-8 at the simulator's 0.1 m/s, 20 Hz.
TABLE_TRAJECTORY = "figure8"
TABLE_RATE = 20.0

# The filter's seed is the run's plus this, so that the filter and the simulation draw different streams.
_FILTER_SEED_OFFSET = 10_000


def score_run(
    t: np.ndarray, truth: np.ndarray, poses: np.ndarray, bound: np.ndarray, kidnap_time: float | None = None
) -> dict:
    """One run's figures for the accuracy table, ready to pool over runs (``pool_runs``).

    t (T,) [s]: the frame times.
    truth, poses (T, 3) [m, m, rad]: the true and estimated poses at those times.
    bound (T,) [m]: the PCRB's position bound (``position_bound``) along the truth.
    kidnap_time [s]: the first frame at the new place, or None.

    Returns, as plain floats and ints: ``converged`` (converged within CONVERGE_WITHIN of t[0]),
    ``time_to_converge`` [s] (None if never), ``n``, ``sq_position`` [m^2] (the sum of squared
    position errors over the run); when converged, over the frames from convergence to the end
    (to the kidnap, if any): ``n_after``, ``sq_position_after`` [m^2], ``sq_bound_after`` [m^2],
    ``sq_heading_after`` [rad^2]; with a kidnap, ``time_back`` [s] (from the kidnap to converged
    again, None if never) and ``back`` (within CONVERGE_WITHIN).
    """
    t = np.asarray(t, dtype=float)
    pos, head = position_errors(truth, poses), heading_errors(truth, poses)
    bound = np.asarray(bound, dtype=float)
    if not (t.shape == pos.shape == bound.shape):
        raise ValueError(f"t, poses and bound must have one length (got {t.size}, {pos.size}, {bound.size})")
    ok = converged_mask(pos, head)
    k = convergence_index(t, ok, CONVERGED_HOLD, start=t[0])
    row: dict = {
        "converged": k is not None and float(t[k] - t[0]) <= CONVERGE_WITHIN,
        "time_to_converge": None if k is None else float(t[k] - t[0]),
        "n": int(t.size),
        "sq_position": float(np.sum(pos**2)),
    }
    i0 = None if kidnap_time is None else int(np.searchsorted(t, kidnap_time))
    if row["converged"]:
        after = slice(k, t.size if i0 is None else i0)
        row.update(
            n_after=int(after.stop - after.start),
            sq_position_after=float(np.sum(pos[after] ** 2)),
            sq_bound_after=float(np.sum(bound[after] ** 2)),
            sq_heading_after=float(np.sum(head[after] ** 2)),
        )
    if i0 is not None:
        kb = convergence_index(t[i0:], ok[i0:], CONVERGED_HOLD)
        row["time_back"] = None if kb is None else float(t[i0 + kb] - t[i0])
        row["back"] = kb is not None and row["time_back"] <= CONVERGE_WITHIN
    return row


def pool_runs(runs: list[dict]) -> dict:
    """One method's figures over runs (``score_run``'s rows, each may carry ``seconds``), as plain floats.

    ``runs``, ``converged`` (how many), ``median_time_to_converge`` and ``max_time_to_converge`` [s]
    over the converged runs, ``position_rmse`` [m] over every frame of every run, and, pooled over
    the frames after convergence of the converged runs: ``position_rmse_converged`` [m],
    ``pcrb_position_rms_converged`` [m] (the root of the mean bound variance over the same frames),
    ``rmse_over_pcrb`` (their ratio) and ``heading_rmse_converged`` [rad]; with a kidnap ``back``
    (how many runs converged again within CONVERGE_WITHIN) and ``max_time_back`` [s] (None if some
    never did); ``seconds_per_run`` when the rows carry ``seconds``.  Figures of nothing are None.
    """
    if not runs:
        raise ValueError("no runs to pool")
    conv = [r for r in runs if r["converged"]]
    times = [r["time_to_converge"] for r in conv]
    out: dict = {
        "runs": len(runs),
        "converged": len(conv),
        "median_time_to_converge": float(np.median(times)) if conv else None,
        "max_time_to_converge": float(np.max(times)) if conv else None,
        "position_rmse": float(np.sqrt(sum(r["sq_position"] for r in runs) / sum(r["n"] for r in runs))),
        "position_rmse_converged": None,
        "pcrb_position_rms_converged": None,
        "rmse_over_pcrb": None,
        "heading_rmse_converged": None,
    }
    n_after = sum(r["n_after"] for r in conv)
    if n_after:
        se = sum(r["sq_position_after"] for r in conv)
        sb = sum(r["sq_bound_after"] for r in conv)
        out.update(
            position_rmse_converged=float(np.sqrt(se / n_after)),
            pcrb_position_rms_converged=float(np.sqrt(sb / n_after)),
            rmse_over_pcrb=float(np.sqrt(se / sb)),
            heading_rmse_converged=float(np.sqrt(sum(r["sq_heading_after"] for r in conv) / n_after)),
        )
    if "back" in runs[0]:
        out["back"] = sum(bool(r["back"]) for r in runs)
        back = [r["time_back"] for r in runs]
        out["max_time_back"] = None if any(b is None for b in back) else float(max(back))
    if all("seconds" in r for r in runs):
        out["seconds_per_run"] = float(np.mean([r["seconds"] for r in runs]))
    return out


def score_seed(
    scenario: str,
    seed: int,
    methods: tuple[str, ...] = ("pf",),
    duration: float = 10.0,
    particles: int | None = None,
    config=None,
    trajectory: str = TABLE_TRAJECTORY,
    sample_times: bool = True,
) -> dict[str, dict]:
    """Simulate one run of a scenario and score each method on it: {method: ``score_run``'s row}.

    scenario: one of SCENARIOS.
    seed: the simulation's generator (the filters get seed + 10000).
    methods: the ``localization.METHODS`` to score.
    duration [s]: of a TABLE_TRAJECTORY at TABLE_RATE.
    particles: None for the config's [filter].
    config: a floor file (default the shipped examples/paper_sim.toml) or a validated ``FloorConfig``.
    trajectory: a ``floorloc.sim.TRAJECTORIES`` kind other than waypoints.
    sample_times: realistic only: the filters read each channel at its own time (False: at its frame's time
    less REALISTIC_LATENCY, as before protocol 2).  Either way the bound is the asynchronous model's.

    No method is given a start pose.  dead-reckoning is skipped without controls.  Each row also
    carries ``seconds``, the method's wall time on the run.
    """
    # Above the filters: the simulator and the methods are imported here, not at module level
    # (localization itself imports this module).
    from floorloc.config import FloorConfig, load_config
    from floorloc.floor import Floor
    from floorloc.localization import Options, localize
    from floorloc.sim import simulate

    if scenario not in SCENARIOS:
        raise FloorlocError(f"unknown scenario {scenario!r}, expected one of {', '.join(SCENARIOS)}")
    if isinstance(config, FloorConfig):
        cfg = config
    else:
        cfg = load_config(config if config is not None else _shipped("paper_sim.toml"))
    if cfg.motion is None:
        raise FloorlocError("the config has no [motion] section, which the simulation and the PCRB need")
    floor = Floor(cfg)
    kidnap = duration / 2 if scenario == "kidnap" else None
    run = simulate(
        floor,
        trajectory,
        duration,
        TABLE_RATE,
        rng=np.random.default_rng(seed),
        realistic=scenario == "realistic",
        kidnap_time=kidnap,
    )
    noise = (cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    if run.sample_times is not None:  # each channel at its own time: that model's bound
        from floorloc.filters.asynchronous import asynchronous_pcrb, frame_offsets

        offsets = frame_offsets(run.t, run.sample_times)
        bound = position_bound(
            asynchronous_pcrb(floor, run.truth, run.controls, frame_intervals(run.t), offsets, *noise)
        )
    else:
        bound = position_bound(pcrb(floor, run.truth, run.controls, frame_intervals(run.t), *noise))
    controls = None if scenario == "no-controls" else run.controls
    use_times = run.sample_times is not None and sample_times
    latency = REALISTIC_LATENCY if scenario == "realistic" and not use_times else 0.0
    options = Options(particles=particles, latency=latency)
    out = {}
    for method in methods:
        if method == "dead-reckoning" and controls is None:
            continue
        t0 = time.perf_counter()
        traj = localize(
            floor,
            run.t,
            run.readings,
            controls,
            method=method,
            seed=seed + _FILTER_SEED_OFFSET,
            options=options,
            sample_times=run.sample_times if use_times else None,
        )
        seconds = time.perf_counter() - t0
        out[method] = {**score_run(run.t, run.truth, traj.poses, bound, run.kidnap_time), "seconds": seconds}
    return out


def run_scenario(
    scenario: str,
    methods: tuple[str, ...] = ("pf",),
    seeds: Iterable[int] = range(100),
    duration: float = 10.0,
    particles: int | None = None,
    config: str | os.PathLike | None = None,
    mapper: Callable = map,
    sample_times: bool = True,
) -> dict[str, dict]:
    """The accuracy table's figures of one scenario: {method: ``pool_runs``'s figures over the seeds}.

    Every method runs on the same simulated runs (``score_seed``, one per seed; arguments as there).
    ``mapper`` runs them: the builtin ``map`` in this process, or an executor's (for example
    ``ProcessPoolExecutor(2).map``) for several.
    """
    one = functools.partial(
        score_seed,
        methods=tuple(methods),
        duration=duration,
        particles=particles,
        config=config,
        sample_times=sample_times,
    )
    rows = list(mapper(one, itertools.repeat(scenario), seeds))
    return {m: pool_runs([r[m] for r in rows if m in r]) for m in methods if any(m in r for r in rows)}


def accuracy_table(figures: dict[str, dict]) -> str:
    """``run_scenario``'s figures as the benchmark prints them: one line per method, mm and degrees.

    Columns: converged / runs, median time to converge [s], position RMSE of all frames [mm], RMSE
    after convergence [mm], PCRB [mm], RMSE / PCRB, heading RMSE after convergence [deg], runs back
    after a kidnap, seconds per run.  A figure of nothing is "-".
    """

    def cell(value, fmt: str, width: int, scale: float | None = None) -> str:
        if value is None:
            return "-".rjust(width)
        return format(value if scale is None else value * scale, f"{width}{fmt}")

    lines = [
        f"{'method':15s} {'conv':>6s} {'t_conv':>7s} {'RMSE all':>10s} {'RMSE conv':>10s} {'PCRB':>8s} "
        f"{'ratio':>6s} {'head':>6s} {'back':>5s} {'s/run':>6s}"
    ]
    for m, e in figures.items():
        lines.append(
            f"{m:15s} {e['converged']:>3d}/{e['runs']:<2d} "
            + " ".join(
                [
                    cell(e["median_time_to_converge"], ".2f", 7),
                    cell(e["position_rmse"], ".3f", 10, 1e3),
                    cell(e["position_rmse_converged"], ".3f", 10, 1e3),
                    cell(e["pcrb_position_rms_converged"], ".3f", 8, 1e3),
                    cell(e["rmse_over_pcrb"], ".2f", 6),
                    cell(e["heading_rmse_converged"], ".2f", 6, float(np.rad2deg(1.0))),
                    cell(e.get("back"), "d", 5),
                    cell(e.get("seconds_per_run"), ".2f", 6),
                ]
            )
        )
    return "\n".join(lines)


def _shipped(name: str) -> Path:
    """The path of a floor file shipped with floorloc (``examples/`` links to these)."""
    return Path(str(resources.files("floorloc") / "examples" / name))
