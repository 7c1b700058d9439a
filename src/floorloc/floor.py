"""A floor as the rest of floorloc sees it: a config, its plate model, its influence field and its robot."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from floorloc.config import FloorConfig
from floorloc.errors import FloorlocError, OffPlateError
from floorloc.plate.influence import InfluenceField, influence_field
from floorloc.plate.model import PlateModel
from floorloc.plate.tiled.field import TiledField
from floorloc.plate.tiled.system import tiled_field
from floorloc.robot import NamedRobot, RobotModel

#: On a tiled floor the centre of pressure uses the cells this many panel sides beyond the robot's reach.
PRESSURE_PANELS = 2


class Floor:
    """The measurement model: pose -> every sensor's reading.

    The plate model is assembled and the influence field computed (or read
    from the disk cache) only when first needed.
    """

    def __init__(self, cfg: FloorConfig, cache_dir: str | Path | None = None, use_cache: bool = True):
        self.cfg = cfg
        self._cache_dir = cache_dir
        self._use_cache = use_cache

    @cached_property
    def model(self) -> PlateModel:
        if self.cfg.floor is not None:
            raise FloorlocError("floor: a floor of many panels has no single-plate model (use Floor.field)")
        return PlateModel(self.cfg)

    @cached_property
    def field(self) -> InfluenceField | TiledField:
        if self.cfg.floor is not None:  # many panels on shared pedestals, condensed onto the pedestals
            return tiled_field(self.cfg, self._cache_dir, self._use_cache)
        model = self.__dict__.get("model")  # reuse a factorization already made
        return influence_field(self.cfg, self._cache_dir, self._use_cache, model=model)

    @cached_property
    def robot(self) -> RobotModel:
        if self.cfg.robot is None:
            if self.cfg.robots is not None:
                raise FloorlocError("config describes several robots ([[robots]]); this needs one [robot]")
            raise FloorlocError("config has no [robot] section")
        return RobotModel.from_config(self.cfg.robot)

    @cached_property
    def robots(self) -> tuple[NamedRobot, ...]:
        """Every robot on the floor: the ``[[robots]]`` in config order, or the one ``[robot]`` (id "robot")."""
        if self.cfg.robots is not None:
            return tuple(NamedRobot.from_config(r) for r in self.cfg.robots)
        if self.cfg.robot is None:
            raise FloorlocError("config has no [robot] section")
        return (NamedRobot.from_config(self.cfg.robot, id="robot"),)

    @property
    def sensor_ids(self) -> list[str]:
        return self.cfg.sensor_ids

    @property
    def noise_std(self) -> np.ndarray:
        """(S,) [N or Pa]."""
        return np.array([s.noise_std for s in self.cfg.sensors])

    def pose_readings(self, poses: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """poses (M, 3) [m, m, rad] -> (M, S) [N or Pa]; NaN rows where a wheel is off the plate."""
        return self.field.pose_readings(poses, self.robot.wheels, self.robot.loads, out=out)

    @cached_property
    def load_cells(self) -> np.ndarray:
        """Indices (C,) of the load cells among the sensors."""
        return np.array([i for i, s in enumerate(self.cfg.sensors) if s.kind == "load_cell"], dtype=int)

    @cached_property
    def load_cell_positions(self) -> np.ndarray:
        """(C, 2) [m]."""
        return np.array([self.cfg.sensors[i].position for i in self.load_cells], dtype=float).reshape(-1, 2)

    @property
    def statics_exact(self) -> bool:
        """Every support is a load cell (free edges, no plain supports): then the cells' readings sum to the
        load and their centroid is the load's centroid, whatever the plate does (docs/references.md section 2)."""
        edges = self.cfg.plate.edges
        free = all(getattr(edges, e) == "free" for e in ("left", "right", "bottom", "top"))
        return free and not self.cfg.supports and len(self.load_cells) >= 3

    def center_of_pressure(self, z: np.ndarray) -> np.ndarray | None:
        """The load cells' reading-weighted centroid (2,) [m] for readings z (S,); None if they carry nothing.

        On a floor of many panels only the cells near the most loaded one count (``pressure_cells``): the far
        ones carry nothing but noise, which their distance would multiply.
        """
        r = np.asarray(z, dtype=float)[self.load_cells]
        if self.cfg.floor is not None and np.isfinite(r).any():
            near = self.pressure_cells(self.load_cell_positions[int(np.nanargmax(r))])
            r, pos = r[near], self.load_cell_positions[near]
        else:
            pos = self.load_cell_positions
        total = r.sum()
        if not (np.isfinite(total) and total > 0):
            return None
        return r @ pos / total

    def pressure_cells(self, point) -> np.ndarray:
        """Indices into ``load_cells`` of the cells that the centre of pressure near ``point`` (2,) [m] uses:
        all of them on one plate; on a tiled floor those within the robot's reach plus ``PRESSURE_PANELS``
        panel sides of the point (Chebyshev), where the load's influence has died out (``plate.tiled``)."""
        if self.cfg.floor is None:
            return np.arange(len(self.load_cells))
        reach = float(np.hypot(*self.robot.wheels.T).max()) if self.cfg.robot is not None else 0.0
        side = np.asarray(self.cfg.plate.size, dtype=float)
        gap = np.abs(self.load_cell_positions - np.asarray(point, dtype=float)) - reach
        return np.flatnonzero((gap <= PRESSURE_PANELS * side).all(axis=1))

    def origin_for_center(self, center, theta) -> np.ndarray:
        """Body origins (n, 2) [m] that put the robot's centre of mass at ``center`` (2,) with headings theta (n,)."""
        th = np.atleast_1d(np.asarray(theta, dtype=float))
        cx, cy = self.cfg.robot.center_of_mass
        c, s = np.cos(th), np.sin(th)
        return np.column_stack([center[0] - (c * cx - s * cy), center[1] - (s * cx + c * cy)])

    def check_pose(self, pose) -> None:
        """OffPlateError naming the first wheel off the plate at ``pose`` (3,)."""
        lx, ly = self.cfg.extent
        for i, (x, y) in enumerate(self.robot.wheel_positions(np.asarray(pose, dtype=float))[0]):
            if not (0.0 <= x <= lx and 0.0 <= y <= ly):
                raise OffPlateError(
                    f"robot.wheels[{i}] is at ({x:.4g}, {y:.4g}), off the plate [0, {lx:g}] x [0, {ly:g}]"
                )

    def direct_readings(self, loads=(), pose=None, load_names=None):
        """Every sensor's reading from a direct FEM solve (no influence field): point loads and/or the robot at a pose.

        loads (P, 3) [m, m, N, downward]: (x, y, force) of each point load; may be empty.
        pose (3,) [m, m, rad] or None: the config's robot there adds its wheel loads.
        load_names: what a message calls each load (default ``load k``).
        -> (points (Q, 2) [m], forces (Q,) [N], d (n_dofs,) or None, readings (S,)): the loads then the wheels;
        d is the plate's displacement vector, None on a floor of many panels (the condensed field is the FEM
        answer there).

        OffPlateError naming the load, or the wheel, that lies off the plate.
        """
        lx, ly = self.cfg.extent
        points, forces = [], []
        for k, (x, y, f) in enumerate(loads):
            if not (0.0 <= x <= lx and 0.0 <= y <= ly):
                name = f"load {k}" if load_names is None else load_names[k]
                raise OffPlateError(f"{name}: ({x:g}, {y:g}) is off the plate [0, {lx:g}] x [0, {ly:g}]")
            points.append((x, y))
            forces.append(f)
        if pose is not None:
            self.check_pose(pose)
            points.extend(map(tuple, self.robot.wheel_positions(np.array(pose, dtype=float))[0]))
            forces.extend(self.robot.loads)
        points, forces = np.array(points, dtype=float).reshape(-1, 2), np.array(forces, dtype=float)
        if self.cfg.floor is not None:
            return points, forces, None, self.field.point_readings(points[None], forces[None])[0]
        d = self.model.solve_loads(points, forces)
        return points, forces, d, self.model.readings(d)
