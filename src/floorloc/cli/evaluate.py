"""``floorloc evaluate``: an estimated trajectory against the ground truth (and the PCRB, given the run)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from floorloc.cli import cli, options
from floorloc.cli.options import FOLDER, POSITIVE
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.evaluation.matching import DEFAULT_MAX_DT
from floorloc.floor import Floor
from floorloc.io.files import check_output_dir, write_tree


@cli.command()
@click.argument("config", required=False)
@click.option("--gt", "gt_path", required=True, help="Ground-truth trajectory (TUM).")
@click.option("--est", "est_path", required=True, help="Estimated trajectory (TUM).")
@options.deprecated_config()
@click.option(
    "--controls",
    multiple=True,
    metavar="[ID=]FILE",
    help="controls.csv of the run: with CONFIG, adds the posterior Cramér-Rao bound.  Several robots (--gt and "
    "--est folders): ID=FILE, default the run's controls_<id>.csv; the bound is the joint one.",
)
@click.option(
    "--frames",
    "frames_path",
    help="frames.csv of the run, with sample-time columns (t_<id>): the bound is that of readings each at its own "
    "time (with CONFIG and --controls).",
)
@click.option(
    "--max-dt",
    type=POSITIVE,
    default=DEFAULT_MAX_DT,
    show_default=True,
    help="Largest timestamp gap to match [s].",
)
@click.option(
    "--offset",
    type=float,
    default=0.0,
    show_default=True,
    help="Added to the estimate's timestamps to put them on the truth's clock [s]; with --align, the search centre.",
)
@click.option(
    "--align",
    is_flag=True,
    help="Find the clock offset from the motion both tracks saw (their speed profiles); refuses an ambiguous one.",
)
@click.option(
    "--align-window",
    type=POSITIVE,
    metavar="S",
    help="With --align: search offsets in [--offset - S, --offset + S] [s] (default: every offset at which the "
    "tracks overlap by half the shorter one).",
)
@click.option(
    "--interpolate",
    is_flag=True,
    help="Compare each ground-truth pose with the estimate interpolated at its time, not the nearest estimate "
    "within --max-dt: for a camera whose frames fall between the estimate's.",
)
@click.option(
    "--plot",
    "plot_dir",
    type=FOLDER,
    help="Write trajectory.png and errors.png (truth against estimate) here; several robots: multi.png.",
)
@options.json_flag()
def evaluate(
    config,
    gt_path,
    est_path,
    config_option,
    controls,
    frames_path,
    max_dt,
    offset,
    align,
    align_window,
    interpolate,
    plot_dir,
    as_json,
):
    """Errors of an estimated trajectory against the ground truth: RMSE, mean, median, max, heading, convergence.

    CONFIG (the floor TOML) with --controls adds the posterior Cramér-Rao bound.
    """
    from floorloc.io.recordings import read_controls, read_tum

    if config_option is not None:
        if config is not None:
            raise click.UsageError("give the config once: CONFIG (--config is its deprecated spelling)")
        click.echo("warning: evaluate --config is deprecated; give CONFIG as the first argument", err=True)
        config = config_option
    if Path(gt_path).is_dir():  # a run of several robots against localize's folder
        from floorloc.cli.multi import evaluate_several

        if align or interpolate:
            raise click.UsageError("--align and --interpolate score one trajectory, not --gt/--est folders")
        return evaluate_several(config, gt_path, est_path, controls, max_dt, offset, as_json, plot_dir)
    if len(controls) > 1:
        raise click.UsageError("one trajectory takes one --controls FILE")
    controls = controls[0] if controls else None
    if (config is None) != (controls is None):
        raise click.UsageError("the PCRB needs both CONFIG and --controls")
    if frames_path is not None and config is None:
        raise click.UsageError("--frames gives the PCRB's sample times: it needs CONFIG and --controls")
    if align_window is not None and not align:
        raise click.UsageError("--align-window needs --align")
    if not math.isfinite(offset):
        raise FloorlocError(f"--offset must be a finite number of seconds (got {offset!r})")
    check_output_dir(plot_dir, "--plot", files=("trajectory.png", "errors.png"))
    t_gt, gt = read_tum(gt_path)
    t_est, est = read_tum(est_path)
    cfg = load_config(config) if config else None
    t_u, u_rows = read_controls(controls) if controls else (None, None)
    found = None
    if align:
        from floorloc.evaluation.alignment import align_clocks

        found = align_clocks(  # est clock + offset = gt clock
            t_est,
            est,
            t_gt,
            gt,
            offset,
            align_window,
            names=(str(est_path), str(gt_path)),
            hint_names=("--offset", "--align-window"),
        )
        offset = found.offset
    from floorloc import evaluation as ev
    from floorloc.localization import controls_for_frames

    n_estimate = len(t_est)
    if interpolate:
        from floorloc.evaluation.alignment import sample_track

        at, ok = sample_track(t_est + offset, est, t_gt)
        if not ok.any():
            raise FloorlocError(
                f"--interpolate: no pose of {gt_path} lies within {est_path}'s time (offset {offset:g} s)"
            )
        t_est, est = t_gt[ok] - offset, at[ok]
    bound_floor = Floor(cfg) if cfg is not None else None
    u = controls_for_frames(t_gt, t_u, u_rows) if t_u is not None else None
    # Convergence is timed from the first matched pose: a recording may start in the middle of the truth.
    bound = None
    if frames_path is not None:
        from floorloc.filters.asynchronous import bound_from_recording

        bound = bound_from_recording(bound_floor, t_gt, gt, u, frames_path)
    summary = ev.evaluate_trajectory(t_gt, gt, t_est, est, max_dt, offset, floor=bound_floor, controls=u, bound=bound)
    summary.update(
        n_estimate=n_estimate,
        time_offset=offset,
        align_peak=None if found is None else found.peak,
        align_second_peak=None if found is None else found.second_peak,
        align_second_offset=None if found is None else found.second_offset,
    )
    if plot_dir:
        _evaluation_plots(t_gt, gt, t_est, est, offset, max_dt, plot_dir, cfg)
    if as_json:
        click.echo(json.dumps(summary))
        return
    table = Table(title=f"{est_path} against {gt_path}", title_justify="left")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in summary.items():
        if key.startswith("align_") and found is None:
            continue
        table.add_row(key, _fmt_value(key, value, start=float(t_gt[0])))
    Console().print(table)


def _evaluation_plots(t_gt, gt, t_est, est, offset, max_dt, plot_dir: Path, cfg) -> None:
    """The paper's Figs. 8 and 9 for a run: trajectories, and the position error over time."""
    from floorloc import evaluation as ev
    from floorloc import plots

    i_ref, i_est = ev.associate(t_gt, t_est, max_dt=max_dt, offset=offset)
    t = t_gt[i_ref] - t_gt[i_ref][0]  # from the first matched pose: a recording's t may be Unix time
    ref, found = gt[i_ref], est[i_est]
    trajectory, errors = io.BytesIO(), io.BytesIO()  # drawn first, then written as one (a full disk leaves neither)
    plots.trajectory_figure(cfg, ref, {"estimate": found}, trajectory, t=t)
    plots.error_figure(
        t,
        {"estimate": ev.position_errors(ref, found)},
        errors,
        headings={"estimate": ev.heading_errors(ref, found)},
    )
    write_tree(plot_dir, {"trajectory.png": trajectory.getvalue(), "errors.png": errors.getvalue()})


def _fmt_value(key: str, value, start: float = 0.0) -> str:
    """One figure of ``evaluate``'s table with its unit: mm, degrees, s, poses, a fraction or a correlation.
    ``converged_at`` (a time on the truth's clock, an epoch time for a recording) is shown from ``start`` [s],
    the run's first ground-truth time."""
    if value is None:
        return "never" if "converge" in key else "-"
    if key.startswith("n_") or key == "n":
        return f"{value} poses"
    if key == "converged_at":
        return f"{value - start:.3f} s from the start"
    if key in ("time_offset", "align_second_offset"):
        return f"{value:.4f} s"  # may be an epoch time: every digit to the ms counts
    if key.startswith("time_"):
        return f"{value:.4g} s"
    if key.startswith("fraction"):
        return f"{100 * value:.4g} %"
    if key.startswith("align_"):
        return f"{value:.3f} (correlation)"
    if key == "rmse_over_pcrb":
        return f"{value:.4g} × the bound"
    if "position" in key or key.startswith("pcrb"):
        return f"{value * 1e3:.4g} mm"
    if "heading" in key:
        return f"{np.rad2deg(value):.4g}°"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
