"""Several robots on one floor (a config with ``[[robots]]``, or ``localize --robots auto``): what ``simulate``,
``localize`` and ``evaluate`` do for them.  The commands stay in ``runs`` and ``evaluate`` and hand over here
when the config (or the ground truth) has several robots; the work is the library's (``floorloc.sim.multi``,
``floorloc.filters.multi``, ``floorloc.evaluation.multi``).

Per-robot options are ``ID=VALUE``, one per robot, the id one of the config's: ``--trajectory r1=circle``,
``--payload r2=2:4,6:0``, ``--controls r1=run/controls_r1.csv``.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Sequence
from pathlib import Path

import click
import numpy as np

from floorloc import __version__
from floorloc.cli.options import parse_trajectory
from floorloc.errors import FloorlocError, quote
from floorloc.floor import Floor
from floorloc.io.files import check_output_dir, write_tree

#: ``--robots auto`` names its tracks track<k> (their files track<k>.tum, track<k>.mass.csv).
TRACK_PREFIX = "track"
#: The most robots ``localize`` tracks on one floor: the filter's cost is measured up to 10 (docs/multi.md);
#: 55 robots with 20 particles each ran 300 s without finishing the start.
MAX_LOCALIZED_ROBOTS = 10


def robot_values(values: Sequence[str], option: str, ids: Sequence[str]) -> dict[str, str]:
    """``ID=VALUE`` strings -> {id: value}, in the order given.

    A value without ``=`` or an id given twice is a usage error; an id that is no robot of the config a
    FloorlocError (one line naming the option, the id and the robots there are).
    """
    out: dict[str, str] = {}
    for text in values:
        rid, sep, value = text.partition("=")
        if not sep or not rid or not value:
            raise click.BadParameter(f"{text!r}: expected ID=VALUE, ID one of the config's robots", param_hint=option)
        if rid not in ids:
            raise FloorlocError(f"{option} {text}: {quote(rid)} is no robot of the config (robots: {', '.join(ids)})")
        if rid in out:
            raise click.BadParameter(f"{text!r}: robot {rid!r} given twice", param_hint=option)
        out[rid] = value
    return out


def parse_payload(text: str, option: str = "--payload") -> list[tuple[float, float]]:
    """``T:KG,T:KG...`` -> [(t [s], extra mass [kg]), ...]; a usage error when malformed."""
    steps = []
    for part in text.split(","):
        when, sep, kg = part.partition(":")
        try:
            step = (float(when), float(kg))
        except ValueError:
            step = None
        if not sep or step is None or not all(math.isfinite(v) for v in step):
            raise click.BadParameter(f"{text!r}: expected T:KG[,T:KG...], times [s] and masses [kg]", param_hint=option)
        steps.append(step)
    return steps


# ----------------------------------------------------------------------------- simulate


def parse_window(text: str, option: str = "--present") -> tuple[float | None, float | None]:
    """``T0:T1`` (either may be empty: from the start, to the end) -> (t_on, t_off) [s]; a usage error when
    malformed."""
    lo, sep, hi = text.partition(":")
    try:
        window = tuple(float(v) if v.strip() else None for v in (lo, hi))
    except ValueError:
        window = None
    if not sep or window is None or not all(v is None or math.isfinite(v) for v in window):
        raise click.BadParameter(
            f"{text!r}: expected T0:T1 [s] (put down, lifted off; either may be empty)", param_hint=option
        )
    return window


def simulate_several(cfg, trajectory, payload, present, duration, rate, seed, realistic, kidnap, out) -> None:
    """``floorloc simulate`` for a config with [[robots]]: frames.csv and each robot's files in ``out``."""
    from floorloc.io.runs import multi_run_names, write_multi_run
    from floorloc.sim.multi import simulate_many

    if kidnap is not None:
        raise click.UsageError("--kidnap carries one robot ([robot]); this config has several ([[robots]])")
    ids = [r.id for r in cfg.robots]
    given = robot_values(trajectory, "--trajectory", ids)
    missing = [i for i in ids if i not in given]
    if missing:
        raise click.BadParameter(
            f"no trajectory for robot {missing[0]!r}: give --trajectory ID=SPEC for each of {', '.join(ids)}",
            param_hint="--trajectory",
        )
    specs = {rid: parse_trajectory(given[rid]) for rid in ids}
    steps = {rid: parse_payload(v) for rid, v in robot_values(payload, "--payload", ids).items()}
    windows = {rid: parse_window(v) for rid, v in robot_values(present, "--present", ids).items()}
    check_output_dir(out, "--out", files=multi_run_names(ids))
    run = simulate_many(
        Floor(cfg),
        specs,
        duration,
        rate,
        rng=np.random.default_rng(seed),
        payloads=steps,
        present=windows,
        realistic=realistic,
    )
    write_multi_run(run, out)
    click.echo(
        f"{len(run.t)} frames of {len(ids)} robots ({', '.join(ids)}) written to {out}/ "
        "(frames.csv, groundtruth_<id>.tum, controls_<id>.csv, mass_<id>.csv)"
    )


# ----------------------------------------------------------------------------- localize


def _one_type(robots) -> bool:
    """Whether every robot of a [[robots]] list is the first's type: wheels, centre of mass, mass, payload."""
    keys = ("wheels", "center_of_mass", "mass", "payload")
    return all(all(getattr(r, k) == getattr(robots[0], k) for k in keys) for r in robots)


def robot_specs(floor: Floor):
    """The filter's description of every robot of the floor (``floorloc.filters.multi.RobotSpec``)."""
    from floorloc.filters.multi import RobotSpec

    return [RobotSpec(r.id, r.wheels, r.unit_loads, r.mass, r.payload) for r in floor.robots]


def estimate_files(results: dict, out: Path, comment: str) -> dict[str, str]:
    """The texts of ``<id>.tum`` and ``<id>.mass.csv`` for each track (``TrackResult``), by file name."""
    from floorloc.io.recordings import mass_text, tum_text

    files = {}
    for rid, res in results.items():
        files[f"{rid}.tum"] = tum_text(out / f"{rid}.tum", res.t, res.poses, comment)
        files[f"{rid}.mass.csv"] = mass_text(out / f"{rid}.mass.csv", res.t, res.mass, res.mass_std)
    return files


#: Frames a robot may be tracked without a command (its controls file covering its frames on the floor only): the
#: track's birth and death are detected within a frame or two of the put-down and lift-off.
UNCOVERED_FRAMES = 2


def uncovered_controls(t: np.ndarray, u: dict, results: dict, controls: dict) -> None:
    """Refuse a controls file that stops short of its robot's frames on the floor.

    t: (T,) frame times [s]; u: id -> (T, 2) commands per frame (NaN rows outside the file) or None; results:
    id -> the robot's track (its ``t``: the frames it was on the floor).  A file may cover only its robot's frames
    on the floor (``simulate --present``), not fewer: FloorlocError naming the robot, the file and the first
    frame it was tracked without a command, when more than UNCOVERED_FRAMES are.
    """
    for rid, cmds in u.items():
        if cmds is None or rid not in results or len(results[rid].t) == 0:
            continue
        k = np.searchsorted(t, results[rid].t)
        bare = k[np.isnan(cmds[np.clip(k, 0, len(t) - 1), 0])]
        if len(bare) > UNCOVERED_FRAMES:
            raise FloorlocError(
                f"--controls {rid}={controls[rid]}: robot {quote(rid)} was on the floor for {len(bare)} frames "
                f"without a command, from frame {int(bare[0])} (t = {t[bare[0]]:.6g} s): its controls must cover "
                "every frame it is on the floor"
            )


def localize_several(cfg, frames, controls, robots, method, seed, out, opts) -> None:
    """``floorloc localize`` for several robots: a [[robots]] config (each with its controls or none), or
    ``--robots auto`` (the config's [robot] type, put down and lifted off at unknown times)."""
    from floorloc.bench.acquisition import recording_columns
    from floorloc.io.recordings import read_controls, read_frames
    from floorloc.localization import controls_for_frames

    if method != "pf":
        raise click.UsageError(f"--method {method}: several robots are localized by the particle filter (pf) only")
    if Path(out).suffix.lower() == ".tum" and not Path(out).is_dir():
        raise click.UsageError(
            f"--out {out}: several robots write a folder (<id>.tum, <id>.mass.csv), not one TUM file"
        )
    auto = robots == "auto"
    if auto:
        if cfg.robots is not None and not _one_type(cfg.robots):
            raise click.UsageError(
                "--robots auto tracks robots of one type: the config's [[robots]] differ (give one [robot])"
            )
        if controls:
            raise click.UsageError("--robots auto runs without controls (the robots' identities are unknown)")
        check_output_dir(out, "--out")
        ids = []
    else:
        ids = [r.id for r in cfg.robots]
        if len(ids) > MAX_LOCALIZED_ROBOTS:
            raise FloorlocError(
                f"[[robots]]: {len(ids)} robots; localize tracks at most {MAX_LOCALIZED_ROBOTS} on one floor (the "
                f"filter is measured up to that; {len(ids)} would run for many minutes without a result)"
            )
        controls = robot_values(controls, "--controls", ids)
        check_output_dir(out, "--out", files=[f"{i}{ext}" for i in ids for ext in (".tum", ".mass.csv")])
    rec = read_frames(frames, sensor_ids=cfg.sensor_ids, extra_columns=recording_columns(cfg.sensor_ids))
    if len(rec.t) == 0:
        raise FloorlocError(f"{frames}: no frames after the header (an empty recording)")
    u = {}
    for rid in ids:
        if rid in controls:
            t_u, rows = read_controls(controls[rid])
            u[rid] = controls_for_frames(rec.t, t_u, rows, outside=True)  # it may cover its frames on the floor only
        else:
            u[rid] = None
    fl = Floor(cfg)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    if auto:
        from floorloc.filters.multi import localize_auto

        found = localize_auto(fl, robot_specs(fl)[0], rec.t, rec.readings, opts, rng)  # the robots' one type
        results = {k if str(k).startswith(TRACK_PREFIX) else f"{TRACK_PREFIX}{k}": res for k, res in found.items()}
    else:
        from floorloc.filters.multi import localize_many

        results = localize_many(fl, robot_specs(fl), rec.t, rec.readings, u, opts, rng)
        uncovered_controls(rec.t, u, results, controls)
    elapsed = time.perf_counter() - t0
    how = "--robots auto" if auto else "--robots config"
    files = estimate_files(results, Path(out), f"floorloc {__version__} localize {how} --seed {seed}")
    write_tree(out, files)
    what = f"{len(results)} tracks" if auto else f"{len(results)} robots"
    click.echo(
        f"pf: {what} over {len(rec.t)} frames in {elapsed:.2f} s "
        f"({1e3 * elapsed / max(1, len(rec.t)):.2f} ms/frame); written to {out}/ "
        + ("(track<k>.tum, track<k>.mass.csv)" if auto else "(<id>.tum, <id>.mass.csv)")
    )


# ----------------------------------------------------------------------------- evaluate


#: The figure ``evaluate --plot DIR`` draws for several robots.
MULTI_FIGURE = "multi.png"


def evaluate_several(config, gt_dir, est_dir, controls, max_dt, offset, as_json, plot_dir=None) -> None:
    """``floorloc evaluate --gt DIR --est DIR``: a run of several robots (``simulate`` with [[robots]]) against
    ``localize``'s folder: per robot today's figures, matched by id, and its mass after each payload change; or,
    against ``--robots auto``'s tracks, the OSPA distance per frame and the identity switches.  CONFIG adds the
    joint PCRB (the controls: ``--controls ID=FILE``, else the run's controls_<id>.csv)."""
    import json

    from rich.console import Console

    from floorloc.config import load_config
    from floorloc.evaluation.robots import joint_bounds, score_robots, score_tracks
    from floorloc.io.recordings import read_controls, read_mass, read_tum
    from floorloc.localization import controls_for_frames

    if not math.isfinite(offset):
        raise FloorlocError(f"--offset must be a finite number of seconds (got {offset!r})")
    check_output_dir(plot_dir, "--plot", files=(MULTI_FIGURE,))
    gt_dir, est_dir = Path(gt_dir), Path(est_dir)
    if not est_dir.is_dir():
        raise FloorlocError(f"--est {est_dir}: expected a folder (localize's --out for several robots), as --gt is")
    gt_files = {p.name[len("groundtruth_") : -len(".tum")]: p for p in sorted(gt_dir.glob("groundtruth_*.tum"))}
    if not gt_files and (gt_dir / "groundtruth.tum").exists():  # one robot's run, against --robots auto's tracks
        gt_files = {"robot": gt_dir / "groundtruth.tum"}
    if not gt_files:
        raise FloorlocError(f"--gt {gt_dir}: no groundtruth_<id>.tum in the folder (a run of several robots)")
    ids = list(gt_files)
    truth = {rid: read_tum(path) for rid, path in gt_files.items()}
    tracks = sorted(p.stem for p in est_dir.glob(f"{TRACK_PREFIX}*.tum"))
    by_id = [rid for rid in ids if (est_dir / f"{rid}.tum").exists()]
    if not by_id and not tracks:
        raise FloorlocError(f"--est {est_dir}: neither <id>.tum for the robots {', '.join(ids)} nor track<k>.tum")
    if by_id and len(by_id) < len(ids):
        missing = next(rid for rid in ids if rid not in by_id)
        raise FloorlocError(f"--est {est_dir}: no {missing}.tum for robot {quote(missing)} of {gt_dir}")
    masses = {rid: read_mass(gt_dir / f"mass_{rid}.csv")[:2] for rid in ids if (gt_dir / f"mass_{rid}.csv").exists()}
    bounds = {}
    if config is not None and by_id:  # the joint PCRB of the robots' estimates by id (the tracks': OSPA, GOSPA)
        fl = Floor(load_config(config))
        if fl.cfg.robots is None:
            raise FloorlocError(f"{config}: the joint PCRB needs the run's [[robots]] config (it has one [robot])")
        given = robot_values(controls, "--controls", ids)
        u = {}
        for rid in ids:
            t_u, rows = read_controls(given.get(rid, gt_dir / f"controls_{rid}.csv"))
            u[rid] = controls_for_frames(truth[rid][0], t_u, rows)
        bounds = joint_bounds(fl, robot_specs(fl), truth, u, masses)
    elif controls:
        raise click.UsageError("--controls (for the joint PCRB) needs CONFIG and estimates by id (<id>.tum)")

    summary: dict = {"robots": {}}
    names = ids if by_id else tracks
    estimates = {k: read_tum(est_dir / f"{k}.tum") for k in names}
    est_masses = {k: read_mass(est_dir / f"{k}.mass.csv") for k in names if (est_dir / f"{k}.mass.csv").exists()}
    if by_id:
        summary["robots"] = score_robots(truth, estimates, masses, est_masses, bounds, max_dt, offset)
    else:
        summary |= score_tracks(truth, estimates, offset)
    if plot_dir is not None:
        _several_plot(config, truth, estimates, masses, est_masses, offset, summary.get("tracks"), plot_dir)
    if as_json:
        click.echo(json.dumps(summary))
        return
    start = min(float(t[0]) for t, _ in truth.values())  # the run's start: its first frame with a robot
    _print_several(Console(), summary, est_dir, gt_dir, start)


def _several_plot(config, truth, estimates, masses, est_masses, offset, matched, plot_dir) -> None:
    """multi.png in plot_dir: the estimates (by id, or tracks drawn beside the robot each followed, ``matched``:
    track -> robot) over the floor of ``config`` (None: no floor drawn), and the masses over time."""
    from floorloc import plots
    from floorloc.config import load_config

    shown = {k: (te + offset, p) for k, (te, p) in estimates.items()}
    robot_of = {k: k for k in shown} if matched is None else dict(matched)
    truths = {k: truth[robot_of[k]] for k in shown if k in robot_of}
    mass = {k: (masses.get(robot_of.get(k)), est_masses.get(k)) for k in truths}
    cfg = load_config(config) if config is not None else None
    png = io.BytesIO()  # drawn first: a failed write leaves no folder behind
    plots.multi_robot_figure(cfg, truths, {k: shown[k] for k in truths}, mass, png)
    write_tree(plot_dir, {MULTI_FIGURE: png.getvalue()})


def _print_several(console, summary: dict, est_dir, gt_dir, start: float = 0.0) -> None:
    from rich.table import Table

    robots = summary["robots"]
    if robots:
        table = Table(title=f"{est_dir} against {gt_dir}, by robot", title_justify="left")
        table.add_column("figure")
        for rid in robots:
            table.add_column(rid, justify="right")
        keys = [k for k in next(iter(robots.values())) if k not in ("mass_changes", "mass_known")]
        for key in keys:
            table.add_row(key, *(_mass_or(key, f.get(key), f.get("mass_known"), start) for f in robots.values()))
        console.print(table)
        for rid, f in robots.items():
            for c in f.get("mass_changes", []):
                parts = []
                for d in ("0.5s", "1s"):
                    if c.get(f"error_{d}") is None:
                        continue
                    part = f"{c[f'error_{d}']:.3g} kg {d} after"
                    if c.get(f"error_over_bound_{d}") is not None:
                        part += f" ({c[f'error_over_bound_{d}']:.3g} x the bound)"
                    parts.append(part)
                change = f"{c['before']:g} -> {c['after']:g} kg at {c['t']:.3f} s"
                console.print(f"{rid}: payload {change}: mass error " + (", ".join(parts) or "-"))
    if "ospa_mean" in summary:
        loc = summary["gospa_localization"]
        console.print(
            f"tracks against robots, over {summary['n_frames']} frames (every frame with a robot or a track; "
            "cut-off 0.1 m, order 2):\n"
            f"  OSPA mean {summary['ospa_mean'] * 1e3:.4g} mm, max {summary['ospa_max'] * 1e3:.4g} mm\n"
            f"  GOSPA (alpha 2) mean {summary['gospa_mean'] * 1e3:.4g} mm, max {summary['gospa_max'] * 1e3:.4g} mm; "
            f"localization {'-' if loc is None else f'{loc * 1e3:.4g} mm'} (RMS of the assigned), "
            f"{summary['gospa_missed']} missed and {summary['gospa_false']} false (robot or track frames)\n"
            f"  {summary['identity_switches']} identity switches; {summary['n_tracks']} tracks: "
            + (", ".join(f"{k} -> {v}" for k, v in summary["tracks"].items()) or "none matched")
        )


def _mass_or(key, value, known: bool | None = None, start: float = 0.0) -> str:
    """A robot's figure as text: masses in kg ("-" for a mass the filter was given), the rest as evaluate's."""
    from floorloc.cli.evaluate import _fmt_value

    if key.startswith("mass_") and value is not None:
        return "-" if known else f"{value:.4g} kg"
    return _fmt_value(key, value, start)


# ----------------------------------------------------------------------------- demo

#: The example floor ``demo --scenario multi`` uses by default, and the figure it draws into OUT.
MULTI_DEMO_CONFIG = "two_robots.toml"
MULTI_DEMO_FIGURE = "multi.png"


def demo_several(config, duration, seed, out) -> None:
    """``floorloc demo --scenario multi``: two or more robots on one floor, one picking up a payload;
    simulated, localized, scored, and drawn into OUT/multi.png (the run in OUT/run/, the estimates in
    OUT/estimates/).  Nothing is written if anything fails."""
    import io

    from rich.console import Console
    from rich.table import Table

    from floorloc import plots
    from floorloc.cli.options import example_path
    from floorloc.config import load_config
    from floorloc.io.runs import multi_run_files, multi_run_names
    from floorloc.multidemo import DEMO_PARTICLES, multi_demo

    cfg = load_config(config if config else example_path(MULTI_DEMO_CONFIG))
    if cfg.robots is None:
        raise FloorlocError("demo --scenario multi needs a config with [[robots]] (two or more robots)")
    ids = [r.id for r in cfg.robots]
    estimate_names = [f"estimates/{i}{ext}" for i in ids for ext in (".tum", ".mass.csv")]
    check_output_dir(
        out, "--out", files=(MULTI_DEMO_FIGURE, *(f"run/{n}" for n in multi_run_names(ids)), *estimate_names)
    )
    console = Console()
    fl = Floor(cfg)
    t0 = time.perf_counter()
    found = multi_demo(fl, duration, seed)
    run = found.run
    console.print(
        f"[bold]{cfg.name or 'floor'}[/]: {len(ids)} robots, {duration:g} s at {1 / np.median(np.diff(run.t)):.0f} Hz, "
        f"seed {seed}, {DEMO_PARTICLES} particles per robot: {time.perf_counter() - t0:.1f} s"
    )
    table = Table(title="Each robot against its truth (mm, s, kg)", title_justify="left")
    for col in ("robot", "RMSE", "conv. at", "RMSE conv.", "mass RMSE", "mass err. 1 s after each change"):
        table.add_column(col, justify="left" if col == "robot" else "right")
    for rid, s in found.summaries.items():
        after = ", ".join(
            f"{c['before']:g}->{c['after']:g} kg: " + ("-" if c["error_1s"] is None else f"{c['error_1s']:.3g}")
            for c in s["mass_changes"]
        )
        table.add_row(
            rid,
            f"{s['position_rmse'] * 1e3:.3g}",
            "never" if s["converged_at"] is None else f"{s['converged_at']:.2f}",
            "-" if s["position_rmse_converged"] is None else f"{s['position_rmse_converged'] * 1e3:.3g}",
            "-" if s.get("mass_known") or s["mass_rmse"] is None else f"{s['mass_rmse']:.3g}",
            after or "-",
        )
    console.print(table)
    figure = io.BytesIO()
    est = found.estimates
    plots.multi_robot_figure(
        cfg,
        {rid: (run.t, part.truth) for rid, part in run.robots.items()},
        {rid: (est[rid].t, est[rid].poses) for rid in ids},
        {rid: ((run.t, run.robots[rid].mass), (est[rid].t, est[rid].mass, est[rid].mass_std)) for rid in ids},
        figure,
        changes={rid: part.payload_times for rid, part in run.robots.items()},
    )
    files: dict[str, str | bytes] = {MULTI_DEMO_FIGURE: figure.getvalue()}
    files |= {f"run/{name}": text for name, text in multi_run_files(run, out / "run").items()}
    comment = f"floorloc {__version__} demo --scenario multi --seed {seed}"
    files |= {f"estimates/{n}": text for n, text in estimate_files(found.estimates, out / "estimates", comment).items()}
    write_tree(out, files)
    console.print(f"figure: {out / MULTI_DEMO_FIGURE}; the run: {out / 'run'}/; the estimates: {out / 'estimates'}/")
