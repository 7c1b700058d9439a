"""``floorloc map`` (single-frame bound and ambiguity maps) and ``floorloc design`` (a sensor layout)."""

from __future__ import annotations

import json

import click
import numpy as np
from rich.console import Console

from floorloc.cli import cli
from floorloc.cli.options import FILE, POSITIVE
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.io.files import check_output_file, write_text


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
@click.option("--plot", type=FILE, required=True, help="Write the two maps to this PNG.")
@click.option("--json", "json_path", type=FILE, help="Write the grids and their units to this JSON file.")
def map_command(config, robot, resolution, headings, plot, json_path):
    """Single-frame Cramer-Rao bound and ambiguity of every robot position on the floor in CONFIG."""
    from floorloc.design.bounds import bound_map

    check_output_file(plot, "--plot", inputs=(config,))
    check_output_file(json_path, "--json", inputs=(config, plot))
    cfg, fl = _floor_with_robot(config, robot)
    bmap = bound_map(fl, resolution, headings)
    s = bmap.summary()
    from floorloc.plots import bound_map_figure

    text = None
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
        text = json.dumps(doc, indent=1) + "\n"
    bound_map_figure(cfg, bmap, plot)
    if text is not None:
        write_text(json_path, text)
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
    console.print(f"maps written to {plot}" + (f", grids to {json_path}" if json_path else ""))
