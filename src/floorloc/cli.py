"""The floorloc command line: thin commands over the library.

Each command parses, calls the library, and prints.  A FloorlocError becomes
one line per problem on stderr (``error: ...``) and exit status 1.
"""

from __future__ import annotations

import json
import math
import sys
import time
from importlib import resources
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from floorloc import __version__
from floorloc.config import FloorConfig, load_config
from floorloc.errors import FloorlocError, OffPlateError
from floorloc.floor import Floor

#: The embedded default floor, the paper's simulation.
DEFAULT_CONFIG = "paper_sim.toml"


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except FloorlocError as exc:
            for line in str(exc).splitlines():
                click.echo(f"error: {line}", err=True)
            ctx.exit(1)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="floorloc")
def cli():
    """Localize a mobile robot from load cells under the floor."""


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="floorloc")


# ----------------------------------------------------------------------------- helpers


def _triple(option: str, names: str):
    def parse(ctx, param, value):
        out = []
        for text in value if isinstance(value, tuple) else (value,):
            if text is None:
                continue
            parts = text.split(",")
            try:
                nums = [float(p) for p in parts]
            except ValueError:
                nums = []
            if len(nums) != 3 or not all(math.isfinite(v) for v in nums):
                raise click.BadParameter(f"{text!r}: expected {names}, three finite numbers separated by commas")
            out.append(tuple(nums))
        return tuple(out) if isinstance(value, tuple) else (out[0] if out else None)

    return parse


def _example_path(name: str) -> Path:
    return Path(str(resources.files("floorloc") / "examples" / name))


def _load(config: str | None) -> FloorConfig:
    return load_config(config if config else _example_path(DEFAULT_CONFIG))


def _readings_table(cfg: FloorConfig, readings: np.ndarray, title: str) -> Table:
    table = Table(title=title, title_justify="left")
    for col, just in (("sensor", "left"), ("kind", "left"), ("x \\[m]", "right"), ("y \\[m]", "right"), ("reading", "right"), ("unit", "left")):
        table.add_column(col, justify=just)
    for s, r in zip(cfg.sensors, readings):
        table.add_row(s.id, s.kind, f"{s.position[0]:.3f}", f"{s.position[1]:.3f}", f"{r:.6g}", s.unit)
    return table


def floor_readings(floor: Floor, loads: list[tuple[float, float, float]], pose: tuple[float, float, float] | None):
    """Direct FEM solve for point loads and/or a robot pose.

    Returns (points (P, 2) [m], forces (P,) [N], d (n_dofs,), readings (S,)).
    """
    lx, ly = floor.cfg.plate.size
    points, forces = [], []
    for x, y, f in loads:
        if not (0.0 <= x <= lx and 0.0 <= y <= ly):
            raise OffPlateError(f"--load {x:g},{y:g},{f:g}: ({x:g}, {y:g}) is off the plate [0, {lx:g}] x [0, {ly:g}]")
        points.append((x, y))
        forces.append(f)
    if pose is not None:
        floor.check_pose(pose)
        points.extend(map(tuple, floor.robot.wheel_positions(np.array(pose))[0]))
        forces.extend(floor.robot.loads)
    points, forces = np.array(points, dtype=float).reshape(-1, 2), np.array(forces, dtype=float)
    d = floor.model.solve_loads(points, forces)
    return points, forces, d, floor.model.readings(d)


# ----------------------------------------------------------------------------- floor


@cli.command()
@click.argument("config")
@click.option("--load", "loads", multiple=True, callback=_triple("--load", "X,Y,NEWTONS"), metavar="X,Y,NEWTONS",
              help="A point load [m, m, N, downward]; repeat for several.")
@click.option("--pose", callback=_triple("--pose", "X,Y,THETA"), metavar="X,Y,THETA",
              help="The config's robot at this pose [m, m, rad].")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object instead of a table.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), help="Write the stress field to this PNG.")
def floor(config, loads, pose, as_json, plot):
    """Sensor readings of the floor in CONFIG under point loads or a robot pose (a direct FEM solve)."""
    if not loads and pose is None:
        raise click.UsageError("give at least one --load X,Y,NEWTONS or a --pose X,Y,THETA")
    cfg = load_config(config)
    fl = Floor(cfg)
    points, forces, d, readings = floor_readings(fl, list(loads), pose)
    if plot:
        _write_plot(fl, d, points, forces, readings, plot, pose)
    if as_json:
        out = {"readings": dict(zip(cfg.sensor_ids, map(float, readings))), "total_load": float(forces.sum())}
        click.echo(json.dumps(out))
        return
    console = Console()
    console.print(_readings_table(cfg, readings, f"{cfg.name or config}"))
    cells = np.array([s.kind == "load_cell" for s in cfg.sensors])
    console.print(f"applied load {forces.sum():.6g} N; load cells carry {readings[cells].sum():.6g} N")
    if plot:
        console.print(f"stress field written to {plot}")


def _write_plot(fl: Floor, d, points, forces, readings, path: Path, pose) -> None:
    from floorloc.plots import stress_field_figure  # plotting is imported only when asked for

    footprint = None
    if pose is not None:
        footprint = _hull(fl.robot.wheel_positions(np.array(pose))[0])
    try:
        stress_field_figure(fl.model, d, points, forces, readings, path, footprint=footprint)
    except OSError as exc:
        raise FloorlocError(f"--plot {path}: cannot write ({exc.strerror or exc})") from None


def _hull(points: np.ndarray) -> np.ndarray:
    """Wheel contact points ordered around their centroid (a convex footprint)."""
    c = points.mean(axis=0)
    return points[np.argsort(np.arctan2(points[:, 1] - c[1], points[:, 0] - c[0]))]


# ----------------------------------------------------------------------------- demo


@cli.command()
@click.option("--config", default=None, help="Floor TOML (default: the embedded paper simulation).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("floorloc-demo"),
              show_default=True, help="Folder for the figures.")
def demo(config, out):
    """The paper's simulated floor: readings, statics, the stress field (Fig. 3) and the evaluator's speed."""
    cfg = _load(config)
    fl = Floor(cfg)
    console = Console()
    lx, ly = cfg.plate.size
    pose = (lx / 2, ly / 2, 0.0)
    points, forces, d, readings = floor_readings(fl, [], pose)
    console.print(_readings_table(cfg, readings, f"{cfg.name}: robot at ({pose[0]:g}, {pose[1]:g}, 0)"))
    cells = np.array([s.kind == "load_cell" for s in cfg.sensors])
    pos = np.array([s.position for s in cfg.sensors])[cells]
    cop = readings[cells] @ pos / readings[cells].sum()
    console.print(
        f"statics: load cells carry {readings[cells].sum():.9g} N of {forces.sum():.9g} N; "
        f"centre of pressure ({cop[0]:.6f}, {cop[1]:.6f}) m"
    )

    t0 = time.perf_counter()
    field = fl.field
    console.print(f"influence field ready in {time.perf_counter() - t0:.3f} s "
                  f"({field.coeffs.shape[0]} elements, {field.n_sensors} sensors)")
    rng = np.random.default_rng(0)
    margin = np.abs(fl.robot.wheels).max() * 1.5
    m = 200_000
    poses = np.column_stack([rng.uniform(margin, lx - margin, m), rng.uniform(margin, ly - margin, m),
                             rng.uniform(-np.pi, np.pi, m)])
    fl.pose_readings(poses[:10])  # compile
    t0 = time.perf_counter()
    fl.pose_readings(poses)
    rate = m / (time.perf_counter() - t0)
    exact = np.abs(fl.pose_readings(np.array([pose]))[0] - readings).max() / np.abs(readings).max()
    console.print(f"batch evaluator: {rate:,.0f} poses/s on one core; agrees with the FEM solve to {exact:.1e}")

    out.mkdir(parents=True, exist_ok=True)
    path = out / "stress.png"
    _write_plot(fl, d, points, forces, readings, path, pose)
    console.print(f"stress field (the paper's Fig. 3) written to {path}")
