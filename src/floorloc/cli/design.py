"""``floorloc map`` (single-frame bound and ambiguity maps) and ``floorloc design`` (a sensor layout)."""

from __future__ import annotations

import io
import json

import click
import numpy as np
from rich.console import Console

from floorloc.cli import cli
from floorloc.cli.options import FILE, FOLDER, POSITIVE
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.io.files import check_output_file, write_files, write_text


def _floor_with_robot(config: str, robot: str | None):
    from floorloc.floor import Floor

    cfg = load_config(config)
    if cfg.robot is None:
        raise FloorlocError(f"{config}: no [robot] section, the map needs a robot")
    if robot not in (None, "0", "robot"):
        raise FloorlocError(f"--robot {robot}: {config} has one robot, 'robot' (or 0)")
    if cfg.floor is not None:
        raise FloorlocError(f"{config}: maps of a floor of many panels are not supported yet (one plate only)")
    return cfg, Floor(cfg)


def _grid(a: np.ndarray, scale: float = 1.0):
    """A (ny, nx) map as nested lists, NaN as null (JSON has no NaN)."""
    return [[None if not np.isfinite(v) else float(v) * scale for v in row] for row in a]


@cli.command("map")
@click.argument("config")
@click.option("--robot", help="Which robot of the config (one robot: 'robot' or 0, the default).")
@click.option("--resolution", type=POSITIVE, default=0.05, show_default=True, help="Grid step of the position [m].")
@click.option(
    "--headings",
    type=click.IntRange(min=1, max=360),
    default=36,
    show_default=True,
    help="Headings per position.",
)
@click.option("--plot", type=FILE, help="Write the two maps to this PNG.")
@click.option("--json", "json_path", type=FILE, help="Write the grids and their units to this JSON file.")
def map_command(config, robot, resolution, headings, plot, json_path):
    """Single-frame Cramer-Rao bound and ambiguity of every robot position on the floor in CONFIG: a summary,
    and the maps as a PNG (--plot) and as grids (--json); the two files are written together or not at all."""
    from floorloc.design.bounds import bound_map

    check_output_file(plot, "--plot", inputs=(config,))
    check_output_file(json_path, "--json", inputs=(config, plot))
    cfg, fl = _floor_with_robot(config, robot)
    bmap = bound_map(fl, resolution, headings)
    s = bmap.summary()
    outputs: dict = {}
    if json_path:
        doc = {
            "config": str(config),
            "units": {"x": "m", "y": "m", "position": "m", "heading": "rad", "ambiguity": "chi^2 (dimensionless)"},
            "x": bmap.xs.tolist(),
            "y": bmap.ys.tolist(),
            "headings": bmap.headings.tolist(),
            "grids_index": "[iy][ix]; null where the robot does not fit",
            "position_bound_mean": _grid(s["position_mean"]),
            "position_bound_worst": _grid(s["position_worst"]),
            "heading_bound_mean": _grid(s["heading_mean"]),
            "heading_bound_worst": _grid(s["heading_worst"]),
            "ambiguity_min": _grid(s["ambiguity_min"]),
            "half_turn_symmetric": bmap.symmetric,
            "twin_chi2_max": None if not bmap.symmetric else float(np.nanmax(bmap.twin)),
        }
        outputs[json_path] = json.dumps(doc, indent=1) + "\n"
    if plot:
        from floorloc.plots import bound_map_figure

        png = io.BytesIO()
        bound_map_figure(cfg, bmap, png)
        outputs = {plot: png.getvalue(), **outputs}
    write_files(outputs)  # a full disk leaves neither
    console = Console()
    pm, pw, hm, hw = s["position_mean"], s["position_worst"], s["heading_mean"], s["heading_worst"]
    console.print(f"{cfg.name or config}: {np.isfinite(pm).sum()} positions x {headings} headings")
    console.print(
        f"position bound: mean {np.nanmean(pm) * 1e3:.3f} mm, worst {np.nanmax(pw) * 1e3:.3f} mm; "
        f"heading bound: mean {np.degrees(np.nanmean(hm)):.3f} deg, worst {np.degrees(np.nanmax(hw)):.3f} deg"
    )
    amb = bmap.ambiguity
    k = np.unravel_index(np.nanargmin(amb), amb.shape)
    pose, other = (bmap.xs[k[1]], bmap.ys[k[0]], bmap.headings[k[2]]), bmap.ambiguity_pose[k]
    console.print(
        f"most ambiguous: ({pose[0]:.3f}, {pose[1]:.3f}, {pose[2]:.3f}) vs ({other[0]:.3f}, {other[1]:.3f}, "
        f"{other[2]:.3f}), chi^2 {amb[k]:.3g}"
    )
    if bmap.symmetric:
        console.print(f"half-turn twin (same readings by symmetry): chi^2 <= {np.nanmax(bmap.twin):.3g}, left out")
    written = [f"maps written to {plot}"] if plot else []
    written += [f"grids written to {json_path}"] if json_path else []
    if written:
        console.print(", ".join(written))


def _candidates(text: str, cfg, kind: str, n_poses: int):
    """--candidates grid:SPACING | FILE -> (points (C, 2) [m], the file read or None); refused with the
    estimate, before the points are made, when the design model would not fit in memory."""
    from floorloc.design.layout import check_design_size, grid_candidates, grid_shape, read_candidates

    per_point = 2 if kind == "stress" else 1
    if text.startswith("grid:"):
        try:
            spacing = float(text.split(":", 1)[1])
        except ValueError:
            raise click.BadParameter(f"{text!r}: expected grid:SPACING in metres", param_hint="--candidates") from None
        nx, ny = grid_shape(cfg.extent, spacing)
        lines = (spacing * np.arange(nx), spacing * np.arange(ny)) if nx + ny <= 1_000_000 else (nx, ny)
        check_design_size(cfg, text, lines, per_point * nx * ny, n_poses)
        return grid_candidates(cfg.extent, spacing), None
    points = read_candidates(text, cfg.extent)
    check_design_size(cfg, text, (np.unique(points[:, 0]), np.unique(points[:, 1])), per_point * len(points), n_poses)
    return points, text


def _verdict(ext, limit) -> tuple[bool, list[str]]:
    """(admissible, notes) of a layout's ``design.layout.Extremes`` over the reachable region."""
    low, spare = ext.low, ext.spare
    ok = bool(np.min(low, initial=np.inf) > 0 and np.min(spare, initial=np.inf) >= 0)
    notes = [f"least compression {np.min(low, initial=np.inf):.3g} N"] if low.size else []
    if np.isfinite(ext.capacity).any():
        notes.append(f"least spare capacity {np.min(spare):.3g} N")
    if ext.deflection is not None:
        ok = ok and ext.deflection <= limit
        notes.append(f"deflection {ext.deflection * 1e3:.3g} mm, limit {limit * 1e3:.3g} mm")
    return ok, notes


def _why_not(ext, positions, limit, has_density: bool) -> str:
    """What makes a layout inadmissible, where and at which pose, and what to change (one line)."""
    fix = "more load cells, or cells nearer the edges" + ("" if has_density else ", or the plate's [plate] density")
    if ext.low.size and ext.low.min() <= 0:
        k = int(np.argmin(ext.low))
        x, y, th = ext.low_at[k]
        what = (
            f"the cell at ({positions[k][0]:.3f}, {positions[k][1]:.3f}) lifts off ({ext.low[k]:.3g} N) with the "
            f"robot at ({x:.3f}, {y:.3f}, {th:.3f} rad)"
        )
    elif ext.spare.size and ext.spare.min() < 0:
        k = int(np.argmin(ext.spare))
        x, y, th = ext.high_at[k]
        what = (
            f"the cell at ({positions[k][0]:.3f}, {positions[k][1]:.3f}) carries {ext.high[k]:.3g} N, over its "
            f"capacity {ext.capacity[k]:.3g} N, with the robot at ({x:.3f}, {y:.3f}, {th:.3f} rad)"
        )
        fix = "cells of a higher capacity (--capacity), or more load cells"
    else:
        x, y, th = ext.deflection_at
        what = (
            f"the robot at ({x:.3f}, {y:.3f}, {th:.3f} rad) bends the plate {ext.deflection * 1e3:.3g} mm, over "
            f"max_deflection {limit * 1e3:.3g} mm"
        )
        fix = "more load cells, or a stiffer plate"
    return f"{what}; try {fix} (or --allow-inadmissible to write it anyway)"


@cli.command("design")
@click.argument("config")
@click.option("--sensors", "n", type=click.IntRange(min=1), required=True, help="Sensors of --kind in the layout.")
@click.option(
    "--kind",
    type=click.Choice(["load_cell", "stress"]),
    default="load_cell",
    show_default=True,
    help="What to place: load cells (they hold the plate) or stress gauges (they do not).",
)
@click.option(
    "--candidates",
    default="grid:0.05",
    show_default=True,
    metavar="grid:SPACING|FILE",
    help="Where a sensor may go: a grid over the floor [m], or a file of x, y lines.",
)
@click.option("--keep", default="", metavar="ID,...", help="Input sensors to keep where they are (counted in N).")
@click.option("--out", type=FILE, required=True, help="Write the config with the designed layout here (TOML).")
@click.option("--plot", type=FILE, help="Write the layout and the ones compared with it to this PNG.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the design poses.")
@click.option(
    "--poses",
    "n_poses",
    type=click.IntRange(min=10),
    default=400,
    show_default=True,
    help="Reachable poses the design bound averages over.",
)
@click.option("--stiffness", type=POSITIVE, help="New load cells' stiffness [N/m] (default: the config's first).")
@click.option("--noise-std", type=POSITIVE, help="New sensors' noise [N or Pa] (default: the config's first).")
@click.option("--capacity", type=POSITIVE, help="New load cells' rated load [N] (default: the config's first).")
@click.option(
    "--allow-inadmissible",
    is_flag=True,
    help="Write the layout even when it is not admissible (a cell lifts off or is overloaded, or the plate bends "
    "beyond max_deflection, at some reachable pose).",
)
def design_command(
    config, n, kind, candidates, keep, out, plot, seed, n_poses, stiffness, noise_std, capacity, allow_inadmissible
):
    """Choose N sensor positions on the floor in CONFIG that minimize the design bound (the mean single-frame
    position bound over reachable poses), every load cell in compression and within its capacity at every
    reachable pose (every wheel on the floor, edges included).  A layout that is not is not written (exit 1)
    unless --allow-inadmissible."""
    import tomli_w

    from floorloc.config import parse_config, read_toml
    from floorloc.design import layout as lay

    cfg = load_config(config)
    if cfg.robot is None:
        raise FloorlocError(f"{config}: no [robot] section; the design bound needs a robot")
    points, cand_file = _candidates(candidates, cfg, kind, n_poses)
    inputs = (config,) + ((cand_file,) if cand_file else ())
    check_output_file(out, "--out", inputs=inputs)
    check_output_file(plot, "--plot", inputs=inputs + (out,))
    if kind == "load_cell" and not cfg.plate.density:
        click.echo(
            f"warning: {config}: [plate] has no density, so the plate's own weight (which holds the cells down) "
            "is not counted in the admissibility check",
            err=True,
        )
    keep_ids = tuple(k for k in keep.split(",") if k)
    problem = lay.setup(cfg, n, kind, points, keep_ids, seed, n_poses, stiffness, noise_std, capacity)
    result = lay.search(problem)
    model = problem.model
    limit = cfg.plate.max_deflection
    ok, _ = _verdict(result.extremes, limit)
    if not ok and not allow_inadmissible:
        cells = lay.layout_cells(model, result.chosen, kind)
        raise FloorlocError(
            f"design: no admissible layout of {n} {kind} sensors found, nothing written: "
            + _why_not(result.extremes, [model.slots[i].position for i in cells], limit, bool(cfg.plate.density))
        )
    raw = read_toml(config)
    doc = lay.layout_config(raw, problem, result.chosen)
    parse_config(doc, source=f"{out} (designed)")  # what is written is a valid floor
    text = f"# floorloc design --sensors {n} --kind {kind} --candidates {candidates} --seed {seed}\n" + tomli_w.dumps(
        doc
    )
    own_bound, own = lay.direct_figures(cfg, model.poses, model.check, refine=True)
    grids = lay.best_of(problem, lay.regular_grids(problem, problem.n_choose)) if not keep_ids else None
    efi = lay.finish(model, lay.effective_independence(model, problem.free, n, kind), kind)
    rows = [("chosen", result.bound, result.extremes), ("input's own layout", own_bound, own)]
    if grids:
        rows.append((f"best regular grid: {grids[0]}", grids[1].bound, grids[1].extremes))
    rows.append(("effective independence (Kammer)", efi.bound, efi.extremes))
    if plot:
        from floorloc.plots import design_figure

        others = {"input": [s.position for s in cfg.sensors if s.kind == kind]}
        if grids:
            others["grid"] = [model.slots[i].position for i in grids[1].chosen]
        others["EfI"] = [model.slots[i].position for i in efi.chosen]
        chosen = np.array([model.slots[i].position for i in result.chosen])
        figures = {k: (b, _verdict(e, limit)[0]) for k, (_, b, e) in zip(["chosen", *others], rows)}
        design_figure(cfg, chosen, problem.candidates, others, plot, figures=figures, title=f"{n} {kind} sensors")
    write_text(out, text)
    console = Console()
    console.print(f"{cfg.name or config}: {n} {kind} sensors from {len(problem.free)} candidate slots, seed {seed}")
    for line in result.steps:
        console.print(f"  {line}")
    console.print(f"  {result.evaluations:,} layouts evaluated in {result.seconds:.1f} s")
    for label, bound, ext in rows:
        fit, notes = _verdict(ext, limit)
        verdict = "admissible" if fit else "NOT admissible"
        console.print(f"design bound {bound * 1e3:8.4f} mm  {label} ({', '.join([verdict, *notes])})")
    if not grids and not keep_ids:
        console.print("no regular grid of this count on the candidates")
    console.print(
        "margins over every reachable pose (every wheel on the floor, edges included), counting the plate's weight"
        if cfg.plate.density
        else "margins over every reachable pose (every wheel on the floor, edges included); the plate's weight "
        "not counted (no [plate] density)"
    )
    console.print(f"layout written to {out}" + (f", figure to {plot}" if plot else ""))


def _scheduler(ctx, param, value):
    """--scheduler's value, checked (a usage error for another scheme than tcp://, or no port)."""
    from floorloc.sweep import check_scheduler

    if value is None:
        return None
    try:
        return check_scheduler(value)
    except ValueError as exc:
        raise click.BadParameter(f"{value}: {exc}") from None


@cli.command("sweep")
@click.argument("spec")
@click.option("--out", type=FOLDER, required=True, help="Folder of results.csv (appended, resumable) and table.txt.")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    help="Local worker processes (default: the cores this process may use, at most one a task).",
)
@click.option(
    "--scheduler", metavar="ADDRESS", callback=_scheduler, help="Run on this Dask scheduler instead (tcp://HOST:8786)."
)
@click.pass_context
def sweep_command(ctx, spec, out, workers, scheduler):
    """Run every task of the sweep SPEC (a TOML file; see floorloc.sweep) not yet in OUT/results.csv, then
    print and write the pooled accuracy table.  Ctrl-C stops it (the workers too) with whole rows written:
    the same command again runs the rest."""
    import os

    from floorloc import sweep
    from floorloc.cli.options import CountProgress, Interrupted
    from floorloc.io.files import check_output_dir

    if workers is not None and scheduler is not None:
        raise click.UsageError("give --workers or --scheduler, not both")
    check_output_dir(out, "--out", files=(sweep.RESULTS, sweep.TABLE))
    tasks = sweep.load_spec(spec)  # every task checked: a refused one leaves nothing behind
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    client = sweep.connect(scheduler) if scheduler else None

    def plan(pending: int, n: int) -> None:  # the folder locked, results.csv read (a foreign one refused)
        where = f"the Dask scheduler {scheduler}" if client else f"{n} local worker{'s' if n > 1 else ''}"
        click.echo(
            f"{len(tasks)} tasks, {pending} to run on {where}, {len(tasks) - pending} already in {out / sweep.RESULTS}"
        )

    def group_done(label: str, k: int) -> None:
        bar.note(f"done: {label} ({k} task{'s' if k > 1 else ''})")

    stop = Interrupted()
    bar = CountProgress("sweep")
    try:
        with stop, bar:
            rows, ran = sweep.run_sweep(
                tasks, out, workers or cores, client, progress=bar.update, group_done=group_done, plan=plan
            )
    except KeyboardInterrupt:
        left = "" if bar.done is None else f"{bar.done} of {len(tasks)} tasks in {out / sweep.RESULTS}, "
        click.echo(f"error: stopped: {left}run the same command again to run the rest", err=True)
        ctx.exit(stop.exit_code)
    finally:
        if client is not None:
            client.close()
    text = sweep.table_text(sweep.pooled(tasks, rows))
    write_text(out / sweep.TABLE, text)
    click.echo(f"{len(tasks)} tasks, {ran} run now, {len(tasks) - ran} already in {out / sweep.RESULTS}")
    click.echo(text, nl=False)
