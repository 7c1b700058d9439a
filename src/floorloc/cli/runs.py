"""The commands that make and read runs: ``simulate`` one, ``demo`` (the paper's experiment), ``localize`` a
recording (``evaluate``, in its own module, scores the estimate)."""

from __future__ import annotations

import io
import time
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from floorloc import __version__
from floorloc.cli import cli, options
from floorloc.cli.options import (
    FILE,
    FOLDER,
    POSITIVE,
    LazyProgress,
    filter_options,
    load_or_default,
    parse_trajectory,
    progress_bar,
)
from floorloc.cli.view import localize_to_mcap, mcap_option
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.filters.resampling import SCHEMES
from floorloc.floor import Floor
from floorloc.io.files import check_output_dir, check_output_file, write_tree
from floorloc.localization import METHODS


@cli.command()
@click.argument("config")
@options.trajectory(several=True)
@click.option(
    "--payload",
    multiple=True,
    metavar="ID=T:KG[,T:KG...]",
    help="Several robots: from time T [s] robot ID carries KG kg more (0: puts it down); once per robot.",
)
@click.option(
    "--present",
    multiple=True,
    metavar="ID=T0:T1",
    help="Several robots: robot ID is put down at T0 and lifted off at T1 [s] (either may be empty: from the "
    "start, to the end); its files hold those frames.",
)
@options.duration(help="Length of the run [s].")
@click.option("--rate", type=POSITIVE, default=20.0, show_default=True, help="Frame rate [Hz].")
@options.seed("Seed of the simulation's random generator.")
@click.option(
    "--realistic", is_flag=True, help="HX711 behaviour: drift, quantization, spikes, unsynchronized channels."
)
@click.option(
    "--kidnap",
    type=POSITIVE,
    metavar="T",
    help="Carry the robot 0.3 m (--kidnap-distance) elsewhere at time T [s].",
)
@click.option(
    "--kidnap-distance",
    type=POSITIVE,
    default=0.3,
    show_default=True,
    help="How far --kidnap carries the robot [m].",
)
@click.option("--out", required=True, type=FOLDER, help="Folder for the recording.")
def simulate(config, trajectory, payload, present, duration, rate, seed, realistic, kidnap, kidnap_distance, out):
    """Simulate a run on the floor in CONFIG: writes frames.csv, groundtruth.tum and controls.csv in OUT.

    Several robots ([[robots]]): one --trajectory ID=SPEC each; writes frames.csv and per robot
    groundtruth_<id>.tum, controls_<id>.csv and mass_<id>.csv."""
    from floorloc.io.runs import RUN_FILES, write_run
    from floorloc.sim import simulate as run_sim

    check_output_dir(out, "--out", files=RUN_FILES)
    cfg = load_config(config)
    if cfg.robots is not None:
        from floorloc.cli.multi import simulate_several

        return simulate_several(cfg, trajectory, payload, present, duration, rate, seed, realistic, kidnap, out)
    if payload or present:
        raise click.UsageError("--payload and --present are for several robots ([[robots]] in the config)")
    if len(trajectory) > 1:
        raise click.UsageError("one robot ([robot]) takes one --trajectory")
    kind, waypoints = parse_trajectory(trajectory[0] if trajectory else "figure8")
    run = run_sim(
        Floor(cfg),
        kind,
        duration,
        rate,
        rng=np.random.default_rng(seed),
        realistic=realistic,
        kidnap_time=kidnap,
        kidnap_distance=kidnap_distance,
        waypoints=waypoints,
    )
    write_run(run, out)
    click.echo(f"{len(run.t)} frames of a {kind} run written to {out}/ (frames.csv, groundtruth.tum, controls.csv)")


# ----------------------------------------------------------------------------- demo

#: The figures ``demo`` draws into OUT (the paper's Figs. 3-6); the run goes to OUT/run/.
DEMO_FIGURES = ("stress.png", "particles.png", "trajectory.png", "errors.png")


@cli.command()
@click.argument("config", required=False)
@options.deprecated_config()
@options.trajectory()
@options.duration()
@options.seed("Seed of the simulation and of the filters.")
@click.option(
    "--out",
    type=FOLDER,
    default=Path("floorloc-demo"),
    show_default=True,
    help="Folder for the figures and the recording (run/); made if missing.",
)
@click.option(
    "--scenario",
    type=click.Choice(["paper", "multi"]),
    default="paper",
    show_default=True,
    help="paper: one robot, every method (Figs. 3-6); multi: several robots ([[robots]], default the embedded "
    "two_robots.toml), one picking up a payload, each on a loop of its own: multi.png.",
)
@click.pass_context
def demo(ctx, config, config_option, trajectory, duration, seed, out, scenario):
    """The paper's experiment on the floor in CONFIG (default: the embedded paper simulation): simulate,
    localize with every method, compare, and draw Figs. 3-6 into OUT.  Nothing is written if anything fails.

    --scenario multi: several robots on one floor, tracked and weighed; draws multi.png."""
    from floorloc import evaluation as ev
    from floorloc import plots
    from floorloc.cli.floor import write_stress_plot
    from floorloc.demo import check_methods, compare_methods, demo_run
    from floorloc.io.runs import RUN_FILES, run_files

    if config and config_option:
        raise click.UsageError("give the config once: as the CONFIG argument (--config is its old name)")
    config = config or config_option
    if scenario == "multi":
        from floorloc.cli.multi import demo_several

        if ctx.get_parameter_source("trajectory") is not click.core.ParameterSource.DEFAULT:
            raise click.UsageError("--scenario multi drives each robot on a loop of its own; it takes no --trajectory")
        return demo_several(config, duration, seed, out)
    check_output_dir(out, "--out", files=(*DEMO_FIGURES, *(f"run/{name}" for name in RUN_FILES)))
    cfg = load_or_default(config)
    fl = Floor(cfg)
    check_methods(fl)
    console = Console()
    kind, waypoints = parse_trajectory(trajectory)
    run = demo_run(fl, kind, duration, seed, waypoints)
    console.print(
        f"[bold]{cfg.name or 'floor'}[/]: simulated {duration:g} s of a {kind} at "
        f"{1 / np.median(np.diff(run.t)):.0f} Hz, seed {seed}"
    )
    with progress_bar(len(run.t) * len(METHODS), "localizing") as bar:
        task = bar.add_task("demo", total=len(run.t) * len(METHODS))
        found = compare_methods(fl, run, seed, progress=lambda k: bar.advance(task))
    results, summaries = found.trajectories, found.summaries

    table = Table(title="Localization on the same run (truth simulated; mm, degrees, s)", title_justify="left")
    for col in ("method", "RMSE", "max", "heading", "conv. at", "RMSE conv.", "/PCRB"):
        table.add_column(col, justify="left" if col == "method" else "right", no_wrap=True, min_width=6)
    for method, s in summaries.items():
        table.add_row(
            method,
            _mm(s["position_rmse"]),
            _mm(s["position_max"]),
            f"{np.rad2deg(s['heading_rmse']):.3g}",
            "never" if s["time_to_converge"] is None else f"{s['time_to_converge']:.2f}",
            _mm(s.get("position_rmse_converged")),
            "-" if s.get("rmse_over_pcrb") is None else f"{s['rmse_over_pcrb']:.2f}",
        )
    console.print(table)
    bound = summaries["pf"].get("pcrb_position_rms")
    if bound is not None:
        console.print(f"posterior Cramér-Rao bound on position (RMS over the run): {_mm(bound)} mm")

    # Every figure is drawn in memory, then all files are written as one (write_tree): nothing half-made.
    figures = {name: io.BytesIO() for name in DEMO_FIGURES}
    points, forces, d, readings = found.stress
    write_stress_plot(fl, d, points, forces, readings, figures["stress.png"], found.stress_pose)
    plots.particle_clouds_figure(
        cfg,
        run.t,
        run.truth,
        {
            "pf-paper": (results["pf-paper"].snapshots, results["pf-paper"].poses, None),
            "pf (zoomed on the truth)": (results["pf"].snapshots, results["pf"].poses, 0.02),
        },
        figures["particles.png"],
    )
    plots.trajectory_figure(
        cfg,
        run.truth,
        {m: r.poses for m, r in results.items() if m != "dead-reckoning"}
        | {"dead-reckoning": results["dead-reckoning"].poses},
        figures["trajectory.png"],
        t=run.t,
    )
    headings = {m: ev.heading_errors(run.truth, r.poses) for m, r in results.items()}
    plots.error_figure(run.t, found.errors, figures["errors.png"], bound=found.bound, headings=headings)
    files = {name: buf.getvalue() for name, buf in figures.items()}
    files |= {f"run/{name}": text for name, text in run_files(run, out / "run").items()}
    write_tree(out, files)
    console.print(
        f"figures: {out / 'stress.png'} (Fig. 3), {out / 'particles.png'} (Fig. 4), "
        f"{out / 'trajectory.png'} (Fig. 5), {out / 'errors.png'} (Fig. 6); the run: {out / 'run'}/"
    )


def _mm(value) -> str:
    return "-" if value is None else f"{value * 1e3:.3g}"


@cli.command()
@click.argument("config")
@click.argument("frames")
@click.option(
    "--controls",
    multiple=True,
    metavar="[ID=]FILE",
    help="controls.csv with the commanded t,v,omega; without it the no-controls motion model.  Several robots: "
    "ID=FILE, once per robot that has them.",
)
@click.option(
    "--robots",
    type=click.Choice(["config", "auto"]),
    default="config",
    show_default=True,
    help="config: the config's robots; auto: robots of its [robot] type put down and lifted off at unknown "
    "times, found from the readings (no controls; --out DIR gets track<k>.tum).",
)
@options.method(METHODS, "Estimator: particle filter, the paper's particle filter, EKF, or a baseline.")
@options.particles()
@options.seed()
@click.option(
    "--resampling",
    type=click.Choice(list(SCHEMES)),
    help="Resampling scheme (default: the config's [filter]).",
)
@click.option(
    "--resample-threshold", type=options.FiniteRange(0, 1, min_open=True), help="Resample when ESS < this x N."
)
@click.option("--recovery/--no-recovery", default=None, help="pf: relocalize when lost (default: the config's).")
@click.option(
    "--top-k", type=click.IntRange(min=1), help="Use only the k largest readings of each frame (the paper: 4)."
)
@options.pose("--initial-pose", "Start pose for ekf, dead-reckoning and cop (default: from the first frame).")
@click.option("--velocity-noise", type=POSITIVE, help="Override [motion] [m/s].")
@click.option("--yaw-rate-noise", type=POSITIVE, help="Override [motion] [rad/s].")
@options.latency(
    "How long the readings lag their timestamps [s] (an HX711 at f SPS: about 1/f); overrides [filter] latency. "
    "Unused for a recording with sample-time columns (t_<id>): each channel is read at its own time."
)
@options.drift()
@click.option(
    "--out",
    required=True,
    type=click.Path(path_type=Path),
    help="Estimated trajectory (TUM).  Several robots: a folder for <id>.tum and <id>.mass.csv.",
)
@mcap_option()
@click.pass_context
def localize(ctx, config, frames, controls, robots, method, seed, out, mcap, **filter_given):
    """Localize the robot over a recording FRAMES (frames.csv) of the floor in CONFIG; write its poses as TUM.

    Several robots ([[robots]], or --robots auto): OUT is a folder; --particles counts per robot."""
    from floorloc.bench.acquisition import recording_columns
    from floorloc.io.recordings import read_controls, read_frames, write_tum
    from floorloc.localization import controls_for_frames, off_floor_warning
    from floorloc.localization import localize as run_localize

    cfg = load_config(config)
    if cfg.robots is not None or robots == "auto":
        from floorloc.cli.multi import localize_several

        if mcap is not None:
            raise click.UsageError("--mcap: one robot only (several robots write a folder of TUM and mass files)")
        if filter_given.get("drift"):
            raise click.UsageError("--drift: one robot only (the several-robot filter has no zero-drift state)")
        opts = filter_options(**filter_given)
        return localize_several(cfg, frames, controls, robots, method, seed, out, opts)
    out = FILE.convert(str(out), next(p for p in ctx.command.params if p.name == "out"), ctx)  # a file, as before
    if len(controls) > 1:
        raise click.UsageError("one robot ([robot]) takes one --controls FILE")
    controls = controls[0] if controls else None
    check_output_file(out, "--out", inputs=(config, frames, controls))
    check_output_file(mcap, "--mcap", inputs=(config, frames, controls, out), outputs={"--out": out})
    rec = read_frames(frames, sensor_ids=cfg.sensor_ids, extra_columns=recording_columns(cfg.sensor_ids))
    if len(rec.t) == 0:
        raise FloorlocError(f"{frames}: no frames after the header (an empty recording)")
    u = None
    if controls:
        t_u, u_rows = read_controls(controls)
        u = controls_for_frames(rec.t, t_u, u_rows)
    opts = filter_options(**filter_given)  # --particles ... --latency, by their names
    fl = Floor(cfg)
    t0 = time.perf_counter()
    with LazyProgress(len(rec.t), method) as advance:
        times = rec.sample_times  # each channel's own time, where the recording has them
        if mcap:  # the same poses, every frame's particles into the file as they come
            traj = localize_to_mcap(fl, rec.t, rec.readings, u, mcap, method, seed, opts, advance, times)
        else:
            traj = run_localize(
                fl, rec.t, rec.readings, u, method=method, seed=seed, options=opts, progress=advance, sample_times=times
            )
    elapsed = time.perf_counter() - t0
    write_tum(
        out, traj.t, traj.poses, header_comment=f"floorloc {__version__} localize --method {method} --seed {seed}"
    )
    click.echo(
        f"{method}: {len(traj.t)} frames in {elapsed:.2f} s ({1e3 * elapsed / max(1, len(traj.t)):.2f} ms/frame), "
        f"{int(traj.relocalized.sum())} relocalizations; poses written to {out}"
        + (f", the run as MCAP to {mcap}" if mcap else "")
    )
    if warning := off_floor_warning(int(np.count_nonzero(~traj.on_floor)), len(traj.t)):
        click.echo(f"warning: {warning}", err=True)
