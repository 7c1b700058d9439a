"""Choosing where the sensors go: the design bound of a layout, its admissibility, and the search.

The **design bound** of a layout is the mean over poses of the single-frame position bound
(``design.bounds``), the poses drawn uniformly over the reachable region (every wheel on the floor) with
uniform headings, from an explicit seeded Generator, once: every layout is scored on the same poses.

A layout is **admissible** when every load cell stays in compression (reading > 0, the plate's
self-weight included) for every reachable pose (every wheel on the floor, edges included), none carries
more than its ``capacity`` and the deflection stays within ``max_deflection``.  The search checks a grid
of poses that includes the region's boundary (a wheel on an edge, where a reaction is most negative);
every reported figure is then refined by local minimizations over the pose from the grid's worst poses
(``refine_extremes``), and worst poses found beyond the grid's are added to it and the swaps rerun.

Load cells are springs under the plate, so every layout is a different FEM.  ``LayoutModel`` solves one
base structure (the plate on the cells of a starting layout) for the fields of every candidate slot, then
turns any other layout into the base plus a few springs added or removed: a rank-|M| change
``K_L = K_B + E_M diag(delta) E_M^T`` of the stiffness, so by the Woodbury identity every reading is

    r_s(L) = u_s - B_sM (diag(1/delta) + A_MM)^-1 u_M,

u = K_B^-1-fields of the slots at the load, A_MM = E_M^T K_B^-1 E_M, B_sM = L_s^T K_B^-1 E_M: exact (the
same answer as assembling and solving the layout's own FEM, ``tests/test_design_layout.py``), at the cost
of an |M| x |M| solve.  Stress sensors do not change the structure (|M| = 0 for them).
"""

from __future__ import annotations

import heapq
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numba
import numpy as np
from scipy.optimize import minimize

from floorloc.design.bounds import WEAK_PRIOR, frame_covariance, position_bound, position_box, reachable
from floorloc.errors import FloorlocError
from floorloc.robot import GRAVITY

log = logging.getLogger(__name__)

#: Poses the design bound averages over, and the grid of poses admissibility is checked on:
#: positions every CHECK_STEP [m] (at most; the reachable rectangle's edges included), CHECK_HEADINGS headings.
DESIGN_POSES = 400
CHECK_STEP = 0.05
CHECK_HEADINGS = 12
#: The refinement of the check: from REFINE_STARTS distinct worst grid poses of each reaction (and of the
#: REFINE_NODES worst-deflected nodes), a bounded local minimization over the pose.  Worst poses found beyond
#: the grid's by more than REFINE_TOL of the robot's weight (of the deflection limit) join the check grid and
#: the swaps are rerun, at most REFINE_ROUNDS times.
REFINE_STARTS = 3
REFINE_NODES = 3
REFINE_TOL = 1e-3
REFINE_ROUNDS = 3
#: How far below the true least compression (above the greatest load) over the whole reachable region the
#: reported one may be, as a fraction of the robot's weight: the refinement's promise, tested.
REPORT_TOL = 0.01
#: A violation [N] of compression or capacity counts this much [m per N] in the search's objective, so any
#: violation outweighs any bound (bounds are ~1e-4 m).
VIOLATION_WEIGHT = 1.0
#: Swap passes at most (each tries every chosen cell against every free candidate), and the best moves
#: per chosen cell kept for the lazy deflection check.
MAX_SWAP_PASSES = 20
SWAP_TRIES = 5
#: 3 x 3 Gauss rule per element for the self-weight's consistent nodal loads (exact for the cubic shapes).
_GAUSS = np.polynomial.legendre.leggauss(3)


# ----------------------------------------------------------------------------- poses and candidates


def design_poses(extent, wheels: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n poses (n, 3) [m, m, rad] uniform over the reachable region, headings uniform (rejection sampling)."""
    lx, ly = extent
    out: list[np.ndarray] = []
    have = 0
    for _ in range(1000):
        p = np.column_stack([rng.uniform(0, lx, 4 * n), rng.uniform(0, ly, 4 * n), rng.uniform(-np.pi, np.pi, 4 * n)])
        p = p[reachable(extent, wheels, p)]
        out.append(p)
        have += len(p)
        if have >= n:
            return np.concatenate(out)[:n]
    raise FloorlocError("design: the robot fits almost nowhere on the floor with all its wheels on it")


def check_poses(extent, wheels: np.ndarray, step: float = CHECK_STEP, n_headings: int = CHECK_HEADINGS) -> np.ndarray:
    """The check grid (Q, 3) [m, m, rad]: ``n_headings`` headings, and at each the rectangle of positions
    where every wheel is on the floor (``bounds.position_box``) gridded at most ``step`` [m] apart, its
    edges and corners included (a wheel on an edge, two on two edges)."""
    th = np.arange(n_headings) * (2 * np.pi / n_headings)
    out = []
    for t, (x0, x1, y0, y1) in zip(th, position_box(extent, wheels, th)):
        if x1 < x0 or y1 < y0:
            continue
        xs = np.linspace(x0, x1, int(np.ceil((x1 - x0) / step - 1e-9)) + 1)
        ys = np.linspace(y0, y1, int(np.ceil((y1 - y0) / step - 1e-9)) + 1)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        out.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, t)]))
    if not out:
        raise FloorlocError("design: the robot does not fit on the floor with all its wheels on it")
    return np.concatenate(out)


def check_pose_count(extent, wheels: np.ndarray, step: float = CHECK_STEP, n_headings: int = CHECK_HEADINGS) -> int:
    """How many poses ``check_poses`` makes, counted without making them."""
    th = np.arange(n_headings) * (2 * np.pi / n_headings)
    box = position_box(extent, wheels, th)
    ok = (box[:, 1] >= box[:, 0]) & (box[:, 3] >= box[:, 2])
    nx = np.ceil((box[ok, 1] - box[ok, 0]) / step - 1e-9) + 1
    ny = np.ceil((box[ok, 3] - box[ok, 2]) / step - 1e-9) + 1
    return int((nx * ny).sum())


def _to_box(extent, wheels, poses: np.ndarray) -> np.ndarray:
    """Poses (P, 3) as (u, v, theta): u, v in [0, 1] across the heading's ``position_box``."""
    box = position_box(extent, wheels, poses[:, 2])
    dx, dy = box[:, 1] - box[:, 0], box[:, 3] - box[:, 2]
    u = np.where(dx > 0, (poses[:, 0] - box[:, 0]) / np.where(dx > 0, dx, 1.0), 0.5)
    v = np.where(dy > 0, (poses[:, 1] - box[:, 2]) / np.where(dy > 0, dy, 1.0), 0.5)
    return np.column_stack([np.clip(u, 0, 1), np.clip(v, 0, 1), poses[:, 2]])


def _from_box(extent, wheels, z: np.ndarray) -> np.ndarray:
    """(u, v, theta) (P, 3) -> poses (P, 3), NaN where the heading leaves the robot no room."""
    box = position_box(extent, wheels, z[:, 2])
    ok = (box[:, 1] >= box[:, 0]) & (box[:, 3] >= box[:, 2])
    x = box[:, 0] + z[:, 0] * (box[:, 1] - box[:, 0])
    y = box[:, 2] + z[:, 1] * (box[:, 3] - box[:, 2])
    return np.where(ok[:, None], np.column_stack([x, y, z[:, 2]]), np.nan)


def _box_pose(z, body, lx: float, ly: float) -> np.ndarray | None:
    """``_from_box`` of one (u, v, theta), in scalars (the refinement's inner loop): a pose (1, 3) or None."""
    u, v, th = z
    c, s = math.cos(th), math.sin(th)
    wx = [c * a - s * b for a, b in body]
    wy = [s * a + c * b for a, b in body]
    x0, x1, y0, y1 = -min(wx), lx - max(wx), -min(wy), ly - max(wy)
    if x1 < x0 or y1 < y0:
        return None
    return np.array([[x0 + u * (x1 - x0), y0 + v * (y1 - y0), th]])


def refine_extremes(evaluate, extent, wheels, poses: np.ndarray, values: np.ndarray, tol: float):
    """The least value of each column of ``evaluate`` over the whole reachable region (every wheel on the
    floor, edges included), from the grid's and local minimizations around its worst poses.

    evaluate: poses (P, 3) -> (P, n) values (NaN off the floor); poses (Q, 3), values (Q, n): the grid's;
    tol: the values' absolute tolerance.  Each column is minimized from ``REFINE_STARTS`` distinct worst grid
    poses by a bounded Nelder-Mead over (u, v, theta): the position across the heading's reachable rectangle
    (``bounds.position_box``; u, v in [0, 1], so every wheel stays on the floor) and the heading within a
    grid step either side.  -> (least (n,), the pose of each (n, 3)).
    """
    step = 2 * np.pi / CHECK_HEADINGS
    n = values.shape[1]
    body = [(float(a), float(b)) for a, b in np.asarray(wheels, dtype=float)]
    lx, ly = (float(v) for v in extent)
    best = np.empty(n)
    at = np.empty((n, 3))
    for j in range(n):
        order = np.argsort(values[:, j], kind="stable")
        best[j], at[j] = values[order[0], j], poses[order[0]]
        starts: list[np.ndarray] = []
        for q in order[: 50 * REFINE_STARTS]:
            p = poses[q]
            if all(
                np.hypot(*(p[:2] - o[:2])) > 2 * CHECK_STEP or abs(np.angle(np.exp(1j * (p[2] - o[2])))) > 1.5 * step
                for o in starts
            ):
                starts.append(p)
            if len(starts) == REFINE_STARTS:
                break

        def f(z, j=j):
            pose = _box_pose(z, body, lx, ly)
            if pose is None:
                return np.inf
            v = evaluate(pose)[0, j]
            return v if np.isfinite(v) else np.inf

        for p in starts:
            z0 = _to_box(extent, wheels, p[None])[0]
            box = position_box(extent, wheels, p[2:3])[0]
            bounds = [(0.0, 1.0), (0.0, 1.0), (p[2] - step, p[2] + step)]
            d = [min(0.5, CHECK_STEP / max(box[1] - box[0], 1e-12)), min(0.5, CHECK_STEP / max(box[3] - box[2], 1e-12))]
            d.append(step / 2)
            simplex = [z0]
            for k in range(3):
                z = z0.copy()
                z[k] += d[k] if z0[k] + d[k] <= bounds[k][1] else -d[k]
                simplex.append(z)
            res = minimize(
                f,
                z0,
                method="Nelder-Mead",
                bounds=bounds,
                options={"initial_simplex": np.array(simplex), "xatol": 1e-4, "fatol": tol, "maxfev": 300},
            )
            if res.fun < best[j]:
                best[j], at[j] = float(res.fun), _from_box(extent, wheels, res.x[None])[0]
    return best, at


def _refine_deflection(w: np.ndarray, poses: np.ndarray, node_evaluate, extent, wheels, tol: float):
    """The largest |w| [m] over the reachable region from the grid's w (n_nodes, Q) [m]: its REFINE_NODES
    worst nodes refined over the pose (``refine_extremes``).  node_evaluate(nodes) -> evaluate(poses) of
    those nodes' deflections (P, len(nodes)) [m].  -> (largest |w| [m], its pose (3,))."""
    peak = np.abs(w).max(axis=1)
    nodes = np.argsort(-peak, kind="stable")[:REFINE_NODES]
    rows = w[nodes]  # (k, Q)
    k = np.arange(nodes.size)
    q = np.abs(rows).argmax(axis=1)
    sign = np.sign(rows[k, q])
    sign[sign == 0] = 1.0
    ev = node_evaluate(nodes)
    least, at = refine_extremes(lambda p: -sign * ev(p), extent, wheels, poses, -(sign[:, None] * rows).T, tol)
    i = int(np.argmin(least))
    return float(-least[i]), at[i]


def grid_shape(extent, spacing: float) -> tuple[int, int]:
    """(points along x, along y) of ``grid_candidates``, counted without making them."""
    lx, ly = extent
    if not spacing > 0 or spacing > min(lx, ly):
        raise FloorlocError(f"--candidates grid:{spacing:g}: the spacing must be > 0 and at most the floor's side")
    return int(np.floor(lx / spacing * (1 + 1e-9))) + 1, int(np.floor(ly / spacing * (1 + 1e-9))) + 1


def grid_candidates(extent, spacing: float) -> np.ndarray:
    """Candidate points (C, 2) [m] every ``spacing`` over the floor, edges included."""
    nx, ny = grid_shape(extent, spacing)
    gx, gy = np.meshgrid(spacing * np.arange(nx), spacing * np.arange(ny), indexing="xy")
    return np.column_stack([gx.ravel(), gy.ravel()])


def design_bytes(cfg, n_slots: int, mesh: tuple[int, int], n_poses: int, n_check: int) -> float:
    """Estimated peak memory [B] of ``LayoutModel``: the base field's build with every slot a sensor
    (``plate.mesh.field_build_bytes``), the dense functionals and solutions (n_dofs each), the slots'
    flexibility A (n_slots^2), their pose gradients (K poses: the Jacobian and its copy, 3 K each) and
    check fields (Q each, twice while the search scores them); and with a deflection limit every node's
    flexibility (n_nodes^2) and check fields.  mesh: (nx, ny) elements."""
    from floorloc.plate.mesh import field_build_bytes

    nx, ny = mesh
    dofs = 3.0 * (nx + 1) * (ny + 1)
    need = field_build_bytes(nx, ny, n_slots) + 8.0 * n_slots * (2 * dofs + n_slots + 6.0 * n_poses + 2.0 * n_check)
    if cfg.plate.max_deflection is not None:
        nodes = dofs / 3
        need += 8.0 * nodes * (nodes + 2.0 * n_check)
    return need


def check_design_size(cfg, candidates: str, lines: tuple, n_slots: int, n_poses: int) -> None:
    """FloorlocError, before anything large is made, when the design model would not fit in memory: one line
    with the estimate (``design_bytes``) and what this machine has, naming the option to change.

    candidates: the --candidates text; lines: the candidates' distinct x and y values (arrays) or their
    counts (a grid: spread over the floor); n_slots: candidate slots (two per point for stress gauges).
    """
    from floorloc import memory
    from floorloc.plate.mesh import mesh_shape

    plate = cfg.plate
    if all(np.ndim(v) == 1 for v in lines):
        xs, ys = (np.asarray(v, dtype=float) for v in lines)
        k = max(xs.size, ys.size)
        pts = np.column_stack([np.resize(xs, k), np.resize(ys, k)])
        mesh = mesh_shape(plate.size, plate.element_size, np.concatenate([cfg.mesh_points.reshape(-1, 2), pts]))
    else:  # far too many to list: the candidate lines plus the elements between them, at least
        mesh = tuple(int(n) + int(np.ceil(side / plate.element_size)) for n, side in zip(lines, plate.size))
    n_check = check_pose_count(cfg.extent, np.array(cfg.robot.wheels))
    need = design_bytes(cfg, n_slots, mesh, n_poses, n_check)
    avail = memory.exceeds_memory(need)
    if avail is None:
        return

    def count(k: float) -> str:
        return f"{int(k):,}" if k < 1e9 else f"{k:.2g}"

    if memory.exceeds_memory(design_bytes(cfg, n_slots, mesh, 10, n_check)) is None:
        where = f"--poses {n_poses:,}: {n_poses:,} design poses x {count(n_slots)} candidate slots"
    else:
        where = (
            f"--candidates {candidates}: {count(n_slots)} candidate slots on a {count(mesh[0])} x "
            f"{count(mesh[1])} element mesh"
        )
    raise FloorlocError(
        f"{where} need about {memory.format_bytes(need)}; {memory.machine_has(need, avail)} (fewer candidates or poses)"
    )


def read_candidates(path: str | Path, extent) -> np.ndarray:
    """Candidate points (C, 2) [m] from a text file, one ``x, y`` (comma or space) per line, ``#`` comments.

    FloorlocError naming the file and line of a point that is not two numbers or is off the floor.
    """
    from floorloc.io.files import read_text  # a device or binary content is refused at once

    path = Path(path)
    lines = read_text(path, FloorlocError, "a file of candidate points").splitlines()
    lx, ly = extent
    tol = 1e-9 * max(lx, ly)
    out = []
    for k, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].replace(",", " ").split()
        if not text:
            continue
        try:
            x, y = (float(v) for v in text)
        except ValueError:
            raise FloorlocError(f"{path}:{k}: expected x, y in metres (got {line.strip()!r})") from None
        if not (-tol <= x <= lx + tol and -tol <= y <= ly + tol):
            raise FloorlocError(f"{path}:{k}: ({x:g}, {y:g}) is off the floor [0, {lx:g}] x [0, {ly:g}]")
        out.append((x, y))
    if not out:
        raise FloorlocError(f"{path}: no candidate points")
    return np.array(out)


def self_weight_load(model, density: float | None) -> np.ndarray:
    """Consistent nodal loads f (n_dofs,) [N] of the plate's own weight, rho t g per unit area; zero without density."""
    from floorloc.plate import element

    f = np.zeros(model.mesh.n_dofs)
    if not density:
        return f
    g, w = _GAUSS
    g, w = (g + 1.0) / 2.0, w / 2.0
    xi, eta = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    wq = np.outer(w, w).ravel()
    hx, hy = model.mesh.element_sizes
    q = density * model.thickness * GRAVITY  # [N/m^2]
    for e0 in range(0, model.mesh.n_elements, 4096):
        es = np.arange(e0, min(model.mesh.n_elements, e0 + 4096))
        n = element.shape_functions(
            np.tile(xi, es.size), np.tile(eta, es.size), np.repeat(hx[es], 9), np.repeat(hy[es], 9)
        )
        fe = (n.reshape(es.size, 9, 12) * wq[None, :, None]).sum(axis=1) * (q * hx[es] * hy[es])[:, None]
        np.add.at(f, model.mesh.element_dofs[es], fe)
    return f


def node_deflections(model, robot, poses: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """The robot's deflection w at every mesh node for each pose, by reciprocity (one solve per node).

    model: a factorized ``PlateModel``; robot: a ``RobotModel``; poses (Q, 3).
    -> (w (n_nodes, Q) [m], g_w (n_nodes, n_nodes): g_w[i, j] = w at node i under a unit load at node j [m/N]);
    g_w is dense, n_nodes^2 floats (830 MB at 100 x 100 elements; 3 MB on the paper's 24 x 24).
    """
    from floorloc.plate.influence import InfluenceField, element_coefficients

    nn = model.mesh.n_nodes
    out = np.empty((nn, len(poses)))
    flex = np.empty((nn, nn))
    for j0 in range(0, nn, chunk):
        cols = np.arange(j0, min(nn, j0 + chunk))
        rhs = np.zeros((model.mesh.n_dofs, cols.size))
        rhs[3 * cols, np.arange(cols.size)] = 1.0
        g = np.zeros_like(rhs)
        g[model.free] = model.factor.solve(np.ascontiguousarray(rhs[model.free]))
        flex[:, cols] = g[0::3]
        fld = InfluenceField(model.mesh.xs, model.mesh.ys, element_coefficients(model.mesh, g), ("w",) * cols.size)
        out[cols] = fld.pose_readings(poses, robot.wheels, robot.loads).T
    return out, flex


# ----------------------------------------------------------------------------- slots and the condensed model


@dataclass(frozen=True)
class Slot:
    """A place a sensor can be: position (2,) [m], kind "load_cell" | "stress", component (stress only),
    stiffness [N/m] (load cells), noise_std [N or Pa], capacity [N] or None, kept: an input sensor's id."""

    position: tuple[float, float]
    kind: str
    noise_std: float
    stiffness: float | None = None
    component: str | None = None
    capacity: float | None = None
    kept: str | None = None


class LayoutModel:
    """Exact readings, design bound and margins of any layout of ``slots``, by Woodbury updates of one FEM.

    cfg: the floor (its plate, supports and robot); slots: every place a sensor may be, kept sensors
    included; base: indices of the load-cell slots the base structure stands on (it must hold the plate);
    poses (K, 3): the design poses; check (Q, 3): the admissibility poses.
    """

    def __init__(self, cfg, slots: list[Slot], base: list[int], poses: np.ndarray, check: np.ndarray):
        from floorloc.config import parse_config
        from floorloc.filters.models import FloorMeasurement
        from floorloc.plate.influence import InfluenceField, element_coefficients
        from floorloc.plate.model import PlateModel
        from floorloc.robot import RobotModel

        self.slots, self.base = slots, sorted(base)
        self.poses, self.check = poses, check
        sensors = []
        for i, s in enumerate(slots):  # base cells are springs; every other slot only puts a node there
            if i in self.base:
                sensors.append({"id": f"slot{i}", "kind": "load_cell", "position": list(s.position),
                                "stiffness": s.stiffness, "noise_std": 1.0})  # fmt: skip
            else:
                sensors.append({"id": f"slot{i}", "kind": "stress", "position": list(s.position),
                                "component": s.component or "xx", "noise_std": 1.0})  # fmt: skip
        data = {
            "plate": cfg.plate.model_dump(mode="json"),
            "supports": [s.model_dump(mode="json") for s in cfg.supports],
            "sensors": sensors,
        }
        base_cfg = parse_config(data, source="design: base layout")
        model = PlateModel(base_cfg)
        self.mesh = model.mesh
        nodes = model.sensor_nodes
        self.cell = np.array([s.kind == "load_cell" for s in slots])
        functionals = model.sensor_functionals.copy()
        functionals[:, self.cell] = 0.0
        functionals[3 * nodes[self.cell], np.flatnonzero(self.cell)] = 1.0  # unit w: a cell reads k w
        g = np.zeros_like(functionals)
        g[model.free] = model.factor.solve(np.ascontiguousarray(functionals[model.free]))
        self.A = g[3 * nodes].copy()  # A[m, s] = e_m^T K_B^-1 L_s: slot s's field at slot m's node
        self.scale = np.array([s.stiffness if s.kind == "load_cell" else 1.0 for s in slots])
        self.noise = np.array([s.noise_std for s in slots])
        self.stiffness = np.array([s.stiffness or 0.0 for s in slots])
        self.capacity = np.array([np.inf if s.capacity is None else s.capacity for s in slots])
        fld = InfluenceField(model.mesh.xs, model.mesh.ys, element_coefficients(model.mesh, g), base_cfg.sensor_ids)
        robot = RobotModel.from_config(cfg.robot)
        meas = FloorMeasurement(SimpleNamespace(field=fld, robot=robot, noise_std=np.ones(len(slots))))
        jac = meas.jacobian(poses)  # (K, n_slots, 3): the filters' own central differences
        self.grad = np.ascontiguousarray(np.transpose(jac, (1, 0, 2)).reshape(len(slots), -1))  # (n_slots, 3K)
        self.check_fields = np.ascontiguousarray(fld.pose_readings(check, robot.wheels, robot.loads).T)  # (n, Q)
        self.self_weight = g.T @ self_weight_load(model, cfg.plate.density)  # (n_slots,) unit fields [m or Pa]
        self._field, self._robot, self._plate = fld, robot, model
        self.extent = cfg.extent
        self.weight = robot.weight
        self.evaluations = 0
        self.deflection_limit = cfg.plate.max_deflection
        self._extremes: dict[tuple[int, ...], Extremes] = {}  # refined figures per layout, for this check grid
        if self.deflection_limit is not None:  # every node's deflection, to check the limit anywhere on the mesh
            self.node_check, flex = node_deflections(model, robot, check)
            self.node_flex = flex[nodes]  # (n_slots, n_nodes): w at node n under a unit load at slot m's node

    def add_check_poses(self, poses: np.ndarray) -> None:
        """Check admissibility at poses (P, 3) too (worst poses the refinement found beyond the grid's)."""
        self.check = np.concatenate([self.check, poses])
        self._extremes.clear()  # refined from the grid's worst poses: a grid with more poses may refine further
        new = self._field.pose_readings(poses, self._robot.wheels, self._robot.loads).T
        self.check_fields = np.ascontiguousarray(np.concatenate([self.check_fields, new], axis=1))
        if self.deflection_limit is not None:
            w, _ = node_deflections(self._plate, self._robot, poses)
            self.node_check = np.concatenate([self.node_check, w], axis=1)

    def layout_field(self, cells):
        """The readings of the layout's own load cells as a field: (an ``InfluenceField`` of the sorted
        ``cells``' readings per newton [N/N], their self-weight readings (n,) [N])."""
        from floorloc.plate.influence import InfluenceField

        cells = np.asarray(sorted(int(c) for c in cells), dtype=int)
        m, s_inv = self._correction(cells)
        mix = np.zeros((cells.size, len(self.slots)))
        mix[np.arange(cells.size), cells] = 1.0
        if m.size:
            mix[:, m] -= self.A[np.ix_(m, cells)].T @ s_inv
        mix *= self.scale[cells, None]
        cols = np.unique(np.concatenate([cells, m]))
        coeffs = np.ascontiguousarray(np.einsum("eks,ts->ekt", self._field.coeffs[:, :, cols], mix[:, cols]))
        fld = InfluenceField(self._field.xs, self._field.ys, coeffs, tuple(f"slot{i}" for i in cells))
        own = self.fields(cells, cells, self.self_weight[:, None])[:, 0]
        return fld, own

    def _node_evaluate(self, cells):
        """nodes -> evaluate(poses (P, 3)) -> the layout's deflection w (P, len(nodes)) [m] at those mesh nodes."""
        from floorloc.plate.influence import InfluenceField, element_coefficients

        m, s_inv = self._correction(cells)

        def at(nodes):
            nodes = np.asarray(nodes, dtype=int)
            rhs = np.zeros((self.mesh.n_dofs, nodes.size))
            rhs[3 * nodes, np.arange(nodes.size)] = 1.0
            g = np.zeros_like(rhs)
            g[self._plate.free] = self._plate.factor.solve(np.ascontiguousarray(rhs[self._plate.free]))
            coeffs = element_coefficients(self.mesh, g)
            if m.size:
                mix = s_inv.T @ self.node_flex[m][:, nodes]  # (|M|, k): each node's share of the changed springs
                coeffs = coeffs - np.einsum("ekm,mn->ekn", self._field.coeffs[:, :, m], mix)
            fld = InfluenceField(self.mesh.xs, self.mesh.ys, np.ascontiguousarray(coeffs), tuple(map(str, nodes)))
            return lambda p: fld.pose_readings(p, self._robot.wheels, self._robot.loads)

        return at

    def extremes(self, cells) -> Extremes:
        """The layout's least compression, greatest load and largest deflection over the whole reachable
        region: the check grid's, refined by local minimizations over the pose (``refine_extremes``).
        Kept per layout until the check grid changes (the search, its comparisons and the report ask again)."""
        cells = np.asarray(sorted(int(c) for c in cells), dtype=int)
        key = tuple(int(c) for c in cells)
        if key not in self._extremes:
            self._extremes[key] = self._refined_extremes(cells)
        return self._extremes[key]

    def _refined_extremes(self, cells: np.ndarray) -> Extremes:
        """``extremes`` of the sorted load-cell slots ``cells``, computed."""
        fld, own = self.layout_field(cells)
        loads = self.fields(cells, cells, self.check_fields).T + own  # (Q, n) [N]
        wheels, tol = self._robot.wheels, REFINE_TOL * self.weight

        def ev(p):
            return fld.pose_readings(p, wheels, self._robot.loads) + own

        low, low_at = refine_extremes(ev, self.extent, wheels, self.check, loads, tol)
        capped = np.flatnonzero(np.isfinite(self.capacity[cells]))
        high, high_at = loads.max(axis=0), self.check[loads.argmax(axis=0)]
        if capped.size:
            h, h_at = refine_extremes(
                lambda p: -ev(p)[:, capped], self.extent, wheels, self.check, -loads[:, capped], tol
            )
            high[capped], high_at[capped] = -h, h_at
        out = Extremes(low, low_at, high, high_at, self.capacity[cells])
        if self.deflection_limit is not None:
            m, s_inv = self._correction(cells)
            w = self.node_check
            if m.size:
                w = w - self.node_flex[m].T @ (s_inv @ self.check_fields[m])
            out.deflection, out.deflection_at = _refine_deflection(
                w, self.check, self._node_evaluate(cells), self.extent, wheels, REFINE_TOL * self.deflection_limit
            )
        return out

    def _correction(self, cells: np.ndarray):
        """(M, S^-1) of a layout of load-cell slots ``cells``: the springs changed from the base and the
        inverse of the capacitance matrix diag(1/delta) + A_MM."""
        cells = {int(c) for c in cells}
        base = set(self.base)
        added, removed = sorted(cells - base), sorted(base - cells)
        m = np.array(added + removed, dtype=int)
        if not m.size:
            return m, None
        delta = np.concatenate([self.stiffness[added], -self.stiffness[removed]])
        cap = np.diag(1.0 / delta) + self.A[np.ix_(m, m)]
        try:
            return m, np.linalg.inv(cap)
        except np.linalg.LinAlgError:  # the layout does not hold the plate (a mechanism)
            return m, np.full((m.size, m.size), np.nan)

    def fields(self, measured: np.ndarray, cells: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Readings of slots ``measured`` in the layout whose load cells are ``cells``, for base fields
        x (n_slots, cols) -> (len(measured), cols) [N or Pa per unit of x's load]."""
        measured = np.asarray(measured, dtype=int)
        m, s_inv = self._correction(cells)
        out = x[measured]
        if m.size:
            out = out - self.A[np.ix_(m, measured)].T @ (s_inv @ x[m])
        return out * self.scale[measured, None]

    def readings(self, measured, cells, poses: np.ndarray) -> np.ndarray:
        """Readings (P, len(measured)) [N or Pa] of the robot at poses (P, 3), by the Woodbury update."""
        base = self._field.pose_readings(poses, self._robot.wheels, self._robot.loads).T
        return self.fields(measured, cells, base).T

    def bound(self, measured, cells) -> float:
        """The design bound [m] of the layout: mean single-frame position bound over the design poses."""
        self.evaluations += 1
        measured = np.asarray(measured, dtype=int)
        grad = self.fields(measured, cells, self.grad).reshape(len(measured), -1, 3)
        P = frame_covariance(np.transpose(grad, (1, 0, 2)), self.noise[measured], WEAK_PRIOR)
        return float(position_bound(P).mean())

    def margins(self, cells) -> tuple[np.ndarray, np.ndarray]:
        """Per load cell of the layout: the least compression [N] over the check poses (self-weight
        included; < 0 is lift-off) and capacity minus the greatest load [N] (< 0 is overload)."""
        cells = np.asarray(sorted(int(c) for c in cells), dtype=int)
        loads = self.fields(cells, cells, self.check_fields)
        own = self.fields(cells, cells, self.self_weight[:, None])[:, 0]
        return loads.min(axis=1) + own, self.capacity[cells] - (loads.max(axis=1) + own)

    def max_deflection(self, cells) -> float | None:
        """The largest |w| [m] the robot causes at any mesh node over the check poses (None without a limit)."""
        if self.deflection_limit is None:
            return None
        m, s_inv = self._correction(cells)
        w = self.node_check
        if m.size:
            w = w - self.node_flex[m].T @ (s_inv @ self.check_fields[m])
        return float(np.abs(w).max())

    def deflection_excess(self, cells) -> float:
        """How far [m] the layout's largest deflection exceeds the limit (0 within it or without a limit)."""
        d = self.max_deflection(cells)
        return 0.0 if d is None else max(0.0, d - self.deflection_limit)

    def objective(self, measured, cells) -> tuple[float, float, float]:
        """(search objective, design bound [m], violation [N]): the bound plus VIOLATION_WEIGHT x the sum of
        every negative margin."""
        b = self.bound(measured, cells)
        low, spare = self.margins(cells)
        v = float(np.clip(-low, 0, None).sum() + np.clip(-spare, 0, None).sum())
        if not (np.isfinite(b) and np.isfinite(v)):  # a mechanism: never chosen
            return np.inf, np.inf, np.inf
        return b + VIOLATION_WEIGHT * v, b, v

    def objectives_adding(self, measured, cells, cand, kind: str) -> np.ndarray:
        """The search objective of the layout plus each one of the slots ``cand`` (C,), all at once -> (C,).

        The layout (``measured`` slots read, ``cells`` its load cells, all measured) is the base updated by
        Woodbury; one more load cell c is then one Sherman-Morrison step on it: with y the layout's unit
        fields and F its flexibility between slots, y'_s = y_s - F_sc y_c / (1/k_c + F_cc), and c itself
        deflects y_c (1/k_c) / (1/k_c + F_cc).  A stress slot changes nothing but adds its own reading.
        """
        measured = np.asarray(measured, dtype=int)
        cells = np.asarray(cells, dtype=int)
        cand = np.asarray(cand, dtype=int)
        if not cand.size:  # every candidate already chosen
            return np.empty(0)
        m, s_inv = self._correction(cells)

        def rest(idx, cols):  # the layout's unit fields of slots idx
            out = cols[idx]
            if m.size:
                out = out - self.A[np.ix_(m, idx)].T @ (s_inv @ cols[m])
            return out

        loads = np.concatenate([self.check_fields, self.self_weight[:, None]], axis=1)
        if kind == "load_cell":
            flex = self.A[np.ix_(cand, measured)].T  # (n_meas, C): base flexibility, functional s to node c
            flex_cc = self.A[cand, cand]
            if m.size:
                am = self.A[np.ix_(m, cand)]
                flex = flex - self.A[np.ix_(m, measured)].T @ (s_inv @ am)
                flex_cc = flex_cc - np.einsum("mc,mc->c", am, s_inv @ am)
            compliance = 1.0 / self.stiffness[cand]
            denom = compliance + flex_cc
            beta = flex / denom  # (n_meas, C)
            own = compliance / denom
        else:
            beta = np.zeros((len(measured), cand.size))
            own = np.ones(cand.size)
        out = np.empty(cand.size)
        _objectives_adding(
            np.ascontiguousarray(rest(measured, self.grad).reshape(len(measured), -1, 3)),
            np.ascontiguousarray(rest(cand, self.grad).reshape(cand.size, -1, 3)),
            np.ascontiguousarray(rest(measured, loads)),
            np.ascontiguousarray(rest(cand, loads)),
            np.ascontiguousarray(beta),
            self.scale[measured] / self.noise[measured],
            own * self.scale[cand] / self.noise[cand],
            self.scale[measured],
            own * self.scale[cand],
            np.searchsorted(measured, cells),
            self.capacity[measured],
            self.capacity[cand],
            kind == "load_cell",
            np.ascontiguousarray(WEAK_PRIOR),
            VIOLATION_WEIGHT,
            out,
        )
        self.evaluations += cand.size
        return out


@numba.njit(cache=True)
def _objectives_adding(
    ym, yc, lm, lc, beta, a_meas, a_own, s_meas, s_own, cell_rows, cap_meas, cap_own, own_is_cell, prior, weight, out
):
    """For each candidate c: design bound + weight x violation of the layout plus c (``objectives_adding``).

    ym (S, K, 3), yc (C, K, 3): the layout's unit pose gradients of the measured slots and the candidates;
    lm (S, Q + 1), lc (C, Q + 1): their unit fields at the check poses, the self-weight last;
    beta (S, C): F_sc / (1/k_c + F_cc); a_meas (S,), a_own (C,): scale / noise of the readings (the
    candidate's own with its deflection factor); s_meas, s_own: scale alone; cell_rows: rows of ym that are
    load cells; cap_*: capacities [N].
    """
    n_meas, n_k = ym.shape[0], ym.shape[1]
    n_q = lm.shape[1] - 1
    for c in range(yc.shape[0]):
        total = 0.0
        for k in range(n_k):
            j00, j01, j02 = prior[0, 0], prior[0, 1], prior[0, 2]
            j11, j12, j22 = prior[1, 1], prior[1, 2], prior[2, 2]
            for s in range(n_meas + 1):
                if s < n_meas:
                    b, a = beta[s, c], a_meas[s]
                    g0 = a * (ym[s, k, 0] - b * yc[c, k, 0])
                    g1 = a * (ym[s, k, 1] - b * yc[c, k, 1])
                    g2 = a * (ym[s, k, 2] - b * yc[c, k, 2])
                else:
                    a = a_own[c]
                    g0, g1, g2 = a * yc[c, k, 0], a * yc[c, k, 1], a * yc[c, k, 2]
                j00 += g0 * g0
                j01 += g0 * g1
                j02 += g0 * g2
                j11 += g1 * g1
                j12 += g1 * g2
                j22 += g2 * g2
            det = j00 * (j11 * j22 - j12 * j12) - j01 * (j01 * j22 - j12 * j02) + j02 * (j01 * j12 - j11 * j02)
            total += np.sqrt((j11 * j22 - j12 * j12 + j00 * j22 - j02 * j02) / det)
        viol = 0.0
        for r in range(cell_rows.size + (1 if own_is_cell else 0)):
            lo, hi = np.inf, -np.inf
            if r < cell_rows.size:
                s = cell_rows[r]
                b, sc, cap = beta[s, c], s_meas[s], cap_meas[s]
                own_w = sc * (lm[s, n_q] - b * lc[c, n_q])
                for q in range(n_q):
                    v = sc * (lm[s, q] - b * lc[c, q])
                    lo = min(lo, v)
                    hi = max(hi, v)
            else:
                sc, cap = s_own[c], cap_own[c]
                own_w = sc * lc[c, n_q]
                for q in range(n_q):
                    v = sc * lc[c, q]
                    lo = min(lo, v)
                    hi = max(hi, v)
            viol += max(0.0, -(lo + own_w)) + max(0.0, hi + own_w - cap)
        o = total / n_k + weight * viol
        out[c] = o if np.isfinite(o) else np.inf


# ----------------------------------------------------------------------------- the search


@dataclass
class Extremes:
    """A layout's figures over the whole reachable region, per load cell (sorted slot order): least load
    low (n,) [N] (< 0: lift-off) at poses low_at (n, 3), greatest load high (n,) [N] at high_at (n, 3),
    capacity (n,) [N] (inf: none); the largest |w| deflection [m] and its pose where there is a limit."""

    low: np.ndarray
    low_at: np.ndarray
    high: np.ndarray
    high_at: np.ndarray
    capacity: np.ndarray
    deflection: float | None = None
    deflection_at: np.ndarray | None = None

    @property
    def spare(self) -> np.ndarray:
        """Capacity minus the greatest load (n,) [N] (< 0: overload)."""
        return self.capacity - self.high

    @property
    def violation(self) -> float:
        """The sum of every negative margin [N]."""
        return float(np.clip(-self.low, 0, None).sum() + np.clip(-self.spare, 0, None).sum())


@dataclass
class Design:
    """A search's answer: chosen slot indices, their design bound [m], their margins [N], the steps."""

    chosen: list[int]
    bound: float
    violation: float
    compression: np.ndarray
    spare_capacity: np.ndarray
    steps: list[str] = field(default_factory=list)
    evaluations: int = 0
    seconds: float = 0.0
    deflection: float | None = None  # the largest |w| under the robot [m], where the config sets a limit
    deflection_excess: float = 0.0  # [m] beyond the limit
    extremes: Extremes | None = None  # the figures over the whole reachable region, and where they occur

    @property
    def admissible(self) -> bool:
        return self.violation == 0.0 and self.deflection_excess == 0.0


def measured_slots(model: LayoutModel, chosen, kind: str) -> np.ndarray:
    """Slots that read: the chosen ones and every kept slot."""
    kept = [i for i, s in enumerate(model.slots) if s.kept is not None]
    return np.array(sorted(set(kept) | set(chosen)), dtype=int)


def layout_cells(model: LayoutModel, chosen, kind: str) -> np.ndarray:
    """Load-cell slots of the structure: kept load cells plus the chosen ones (load-cell design) or the base."""
    if kind == "stress":
        return np.array(model.base, dtype=int)
    kept = [i for i, s in enumerate(model.slots) if s.kept is not None and s.kind == "load_cell"]
    return np.array(sorted(set(kept) | set(chosen)), dtype=int)


def evaluate(model: LayoutModel, chosen, kind: str) -> tuple[float, float, float]:
    """(objective, bound [m], violation [N]) of the layout that adds ``chosen`` slots to the kept ones."""
    return model.objective(measured_slots(model, chosen, kind), layout_cells(model, chosen, kind))


def greedy_swap(model: LayoutModel, free: list[int], start: list[int], n: int, kind: str) -> Design:
    """Greedy with lazy evaluation from ``start`` up to n chosen slots (from ``free``), then best-improvement
    swap moves until none helps.  Lazy: a candidate's last gain bounds its gain now (it is re-evaluated
    only when it reaches the top), the usual accelerated greedy (Minoux)."""
    t0 = time.perf_counter()
    chosen = list(start)
    steps = []
    obj, b, v = evaluate(model, chosen, kind)
    steps.append(f"start {len(chosen)} slots: bound {b * 1e3:.4f} mm, violation {v:.3g} N")
    pool = np.array([c for c in free if c not in chosen], dtype=int)
    first = model.objectives_adding(
        measured_slots(model, chosen, kind), layout_cells(model, chosen, kind), pool, kind
    )  # every gain once, at once; later only the top is re-evaluated
    heap = [(-(obj - o), int(c), len(chosen)) for o, c in zip(first, pool)]
    heapq.heapify(heap)
    while len(chosen) < n and heap:
        step = len(chosen)
        while True:
            neg_gain, c, stamp = heapq.heappop(heap)
            if stamp == step:
                break
            o, _, _ = evaluate(model, chosen + [c], kind)
            heapq.heappush(heap, (-(obj - o), c, step))
        chosen.append(c)
        obj, b, v = evaluate(model, chosen, kind)
        steps.append(f"add slot {c} at {_xy(model, c)}: bound {b * 1e3:.4f} mm, violation {v:.3g} N")
    chosen = swap_moves(model, free, chosen, kind, steps)
    return finish(model, chosen, kind, steps, time.perf_counter() - t0)


def swap_moves(model: LayoutModel, free: list[int], chosen: list[int], kind: str, steps: list[str]) -> list[int]:
    """Best-improvement exchange: replace the one chosen slot by the one free slot that lowers the
    objective most, every pair scored at once (``objectives_adding``); until no swap helps."""
    chosen = list(chosen)
    obj, b, v = evaluate(model, chosen, kind)
    excess = model.deflection_excess(layout_cells(model, chosen, kind))
    for sweep in range(MAX_SWAP_PASSES):
        moves = []
        outside = np.array([c for c in free if c not in chosen], dtype=int)
        for i in list(chosen):
            rest = [c for c in chosen if c != i]
            objs = model.objectives_adding(
                measured_slots(model, rest, kind), layout_cells(model, rest, kind), outside, kind
            )
            for j in np.argsort(objs)[:SWAP_TRIES]:
                if objs[j] < obj * (1 - 1e-9):
                    moves.append((float(objs[j]), i, int(outside[j])))
        # The deflection limit is checked lazily, on the best moves only (it needs every node's field): a move
        # may not take the layout beyond it, nor further beyond it.
        for _, i, c in sorted(moves):
            new = [c if x == i else x for x in chosen]
            e = model.deflection_excess(layout_cells(model, new, kind))
            if e <= excess:
                break
        else:
            steps.append(f"swap pass {sweep + 1}: no swap improves")
            break
        chosen, excess = new, e
        obj, b, v = evaluate(model, chosen, kind)
        steps.append(f"swap {_xy(model, i)} -> {_xy(model, c)}: bound {b * 1e3:.4f} mm, violation {v:.3g} N")
    return chosen


def search(problem: Problem) -> Design:
    """The layout search: from the corner start (greedy, then swaps) and from the best regular grid of the
    count on the candidates, when there is one (swaps); the better answer, admissible first."""
    model, kind = problem.model, problem.kind
    t0 = time.perf_counter()
    runs = [greedy_swap(model, problem.free, problem.start, problem.n_choose, kind)]
    runs[0].steps.insert(0, "from the corners:")
    has_kept = any(s.kept is not None for s in model.slots)
    grid = None if has_kept else best_of(problem, regular_grids(problem, problem.n_choose))
    if grid is not None:
        steps = [f"from the best regular grid ({grid[0]}): bound {grid[1].bound * 1e3:.4f} mm"]
        chosen = swap_moves(model, problem.free, grid[1].chosen, kind, steps)
        runs.append(finish(model, chosen, kind, steps))
    for _ in range(REFINE_ROUNDS):  # worst poses the grid lacks join it, and the swaps run again
        extra = np.concatenate([_beyond_grid(model, d, kind) for d in runs])
        if not len(extra):
            break
        model.add_check_poses(extra)
        for i, d in enumerate(runs):
            d.steps.append(f"{len(extra)} worst poses found between the check grid's added to it")
            runs[i] = finish(model, swap_moves(model, problem.free, d.chosen, kind, d.steps), kind, d.steps)
    best = min(runs, key=lambda d: (not d.admissible, d.violation, d.deflection_excess, d.bound))
    best.steps = [line for d in runs for line in d.steps]
    best.evaluations, best.seconds = model.evaluations, time.perf_counter() - t0
    return best


def finish(model: LayoutModel, chosen, kind: str, steps=(), seconds: float = 0.0) -> Design:
    """The Design of the layout ``chosen``: its bound, and its margins and deflection over the whole
    reachable region (``LayoutModel.extremes``: the check grid's, refined)."""
    _, b, _ = evaluate(model, chosen, kind)
    ext = model.extremes(layout_cells(model, chosen, kind))
    d = Design(list(chosen), b, ext.violation, ext.low, ext.spare, list(steps), model.evaluations, seconds)
    d.extremes = ext
    if ext.deflection is not None:
        d.deflection, d.deflection_excess = ext.deflection, max(0.0, ext.deflection - model.deflection_limit)
    return d


def _beyond_grid(model: LayoutModel, d: Design, kind: str) -> np.ndarray:
    """The worst poses (P, 3) the refinement found for layout d beyond the check grid's figures (by more than
    REFINE_TOL of the weight or of the deflection limit): the poses the grid lacks."""
    cells = layout_cells(model, d.chosen, kind)
    low, spare = model.margins(cells)
    ext, tol = d.extremes, REFINE_TOL * model.weight
    out = [ext.low_at[ext.low < low - tol], ext.high_at[ext.spare < spare - tol]]
    grid_defl = model.max_deflection(cells)
    if grid_defl is not None and ext.deflection > grid_defl + REFINE_TOL * model.deflection_limit:
        out.append(ext.deflection_at[None])
    return np.concatenate(out)


def effective_independence(model: LayoutModel, free: list[int], n: int, kind: str) -> list[int]:
    """Kammer's effective independence on the candidates: start from all, drop the one whose readings add
    least to the Fisher information (the smallest mean leverage diag(H (H^T H)^-1 H^T) over the design
    poses) until n are left.  As in Kammer (1991) the sensitivities are those of one structure, the
    base: a load cell's effect on the plate is ignored while choosing (the chosen layout is then scored
    exactly)."""
    kept = [i for i, s in enumerate(model.slots) if s.kept is not None]
    keep = list(kept)
    pool = list(free)
    grad = model.grad.reshape(len(model.slots), -1, 3) * (model.scale / model.noise)[:, None, None]
    while len(pool) + len(keep) > n and pool:
        idx = np.array(keep + pool)
        h = np.transpose(grad[idx], (1, 0, 2))  # (K, c, 3)
        info = np.einsum("kci,kcj->kij", h, h) + WEAK_PRIOR
        lev = np.einsum("kci,kij,kcj->kc", h, np.linalg.inv(info), h).mean(axis=0)[len(keep) :]
        drop = max(1, (len(pool) + len(keep) - n) // 10)  # a tenth at a time while many are left
        for j in sorted(np.argsort(lev)[:drop], reverse=True):
            pool.pop(int(j))
    return pool


def _xy(model: LayoutModel, i: int) -> str:
    x, y = model.slots[i].position
    return f"({x:.3f}, {y:.3f})"


# ----------------------------------------------------------------------------- the whole problem


@dataclass
class Problem:
    """A design problem set up: the condensed model, the free candidate slots and the start."""

    model: LayoutModel
    free: list[int]
    start: list[int]
    n_choose: int
    kind: str
    candidates: np.ndarray


def setup(
    cfg,
    n: int,
    kind: str,
    candidates: np.ndarray,
    keep: tuple[str, ...] = (),
    seed: int = 0,
    n_poses: int = DESIGN_POSES,
    stiffness: float | None = None,
    noise_std: float | None = None,
    capacity: float | None = None,
) -> Problem:
    """The design of n sensors of ``kind`` on ``cfg``'s floor from candidates (C, 2) [m], the sensors
    ``keep`` (ids) kept; n counts the kept ones of that kind.  Poses from ``np.random.default_rng(seed)``.

    New sensors take stiffness [N/m], noise_std [N or Pa] and capacity [N] from the arguments, else from the
    config's first sensor of that kind.  FloorlocError (one line) for what cannot be designed.
    """
    from floorloc.config import mechanism_reason

    if cfg.floor is not None:
        raise FloorlocError("design: a floor of many panels is not supported (one plate only)")
    if cfg.robot is None:
        raise FloorlocError("design: the config has no [robot] section; the design bound needs a robot")
    ids = {s.id: s for s in cfg.sensors}
    for k in keep:
        if k not in ids:
            raise FloorlocError(f"--keep {k}: no sensor {k!r} in the config (it has {', '.join(ids)})")
    template = next((s for s in cfg.sensors if s.kind == kind), None)
    stiffness = stiffness if stiffness is not None else getattr(template, "stiffness", None)
    noise_std = noise_std if noise_std is not None else getattr(template, "noise_std", None)
    capacity = capacity if capacity is not None else getattr(template, "capacity", None)
    if noise_std is None or (kind == "load_cell" and stiffness is None):
        raise FloorlocError(f"design: the config has no {kind} to copy from; give --noise-std (and --stiffness)")
    slots = [
        Slot(
            tuple(s.position),
            s.kind,
            s.noise_std,
            getattr(s, "stiffness", None),
            getattr(s, "component", None),
            getattr(s, "capacity", None),
            kept=s.id,
        )  # fmt: skip
        for s in cfg.sensors
        if s.id in keep
    ]
    n_kept = sum(s.kind == kind for s in slots)
    taken = [s.position for s in slots if s.kind == kind] + [s.position for s in cfg.supports]
    tol = 1e-9 * max(cfg.extent)
    cands = np.array([p for p in candidates if all(np.hypot(p[0] - q[0], p[1] - q[1]) > tol for q in taken)])
    components = ("xx", "yy") if kind == "stress" else (None,)
    free = []
    for p in cands:
        for comp in components:
            free.append(len(slots))
            slots.append(Slot((float(p[0]), float(p[1])), kind, noise_std, stiffness, comp, capacity))
    n_choose = n - n_kept
    if n_choose < 1:
        raise FloorlocError(f"--sensors {n}: the {n_kept} kept {kind} sensors already make {n_kept}")
    if n_choose > len(free):
        raise FloorlocError(f"--sensors {n}: more than the {len(free) + n_kept} candidates (kept ones included)")
    kept_cells = [i for i, s in enumerate(slots) if s.kept is not None and s.kind == "load_cell"]
    held = SimpleNamespace(
        plate=cfg.plate,
        supports=cfg.supports,
        sensors=[SimpleNamespace(kind="load_cell", position=slots[i].position) for i in kept_cells],
    )
    start: list[int] = []
    if mechanism_reason(held) is not None:
        if kind == "stress":
            raise FloorlocError(
                "design: stress sensors do not hold the plate; keep load cells (--keep) or add supports"
            )
        start = _corner_start(slots, free, cfg.extent, min(4, n_choose))
        if len(start) < 3:
            raise FloorlocError(f"--sensors {n}: a free plate needs at least 3 load cells to stand on")
    rng = np.random.default_rng(seed)
    poses = design_poses(cfg.extent, np.array(cfg.robot.wheels), n_poses, rng)
    check = check_poses(cfg.extent, np.array(cfg.robot.wheels))
    model = LayoutModel(cfg, slots, kept_cells + start, poses, check)
    return Problem(model, free, start, n_choose, kind, cands)


def _corner_start(slots, free, extent, k: int) -> list[int]:
    """The k (3 or 4) free candidate slots nearest the floor's corners: a layout that holds the plate."""
    lx, ly = extent
    corners = [(0, 0), (lx, 0), (lx, ly), (0, ly)][:k] if k >= 4 else [(0, 0), (lx, 0), (lx / 2, ly)]
    pos = np.array([slots[i].position for i in free])
    out = []
    for c in corners:
        j = free[int(np.argmin(np.hypot(*(pos - c).T)))]
        if j not in out:
            out.append(j)
    return out


def regular_grids(problem: Problem, n: int) -> list[tuple[str, list[int]]]:
    """Every regular a x b grid (a b = n, a, b >= 2) whose points are all candidate slots, any margins:
    (label, slot indices)."""
    model = problem.model
    lookup = {(round(model.slots[i].position[0], 6), round(model.slots[i].position[1], 6)): i for i in problem.free}
    xs = sorted({k[0] for k in lookup})
    ys = sorted({k[1] for k in lookup})
    out = []
    for a in range(2, n // 2 + 1):
        if n % a:
            continue
        b = n // a
        for mx in [x for x in xs if x <= (xs[-1] + xs[0]) / 2 + 1e-9]:
            gx = np.linspace(mx, xs[-1] + xs[0] - mx, a)
            for my in [y for y in ys if y <= (ys[-1] + ys[0]) / 2 + 1e-9]:
                gy = np.linspace(my, ys[-1] + ys[0] - my, b)
                idx = [lookup.get((round(x, 6), round(y, 6))) for y in gy for x in gx]
                if None not in idx and len(set(idx)) == n:
                    out.append((f"{a} x {b} grid, margins {mx:g} m, {my:g} m", idx))
    return out


#: best_of refines (``finish``) at most this many layouts, in the check grid's order, for an admissible one.
BEST_OF_TRIES = 20


def best_of(problem: Problem, layouts) -> tuple[str, Design] | None:
    """The best (admissible over the whole reachable region first, then lowest bound) of (label, slot
    indices) layouts, as a Design: the layouts ordered on the check grid, the first BEST_OF_TRIES refined."""
    scored = []
    for label, idx in layouts:
        o, b, v = evaluate(problem.model, idx, problem.kind)
        scored.append(((v > 0, o), label, idx))
    model = problem.model
    ranked = sorted(scored, key=lambda t: t[0])
    tries = 0
    for (violated, _), label, idx in ranked:  # admissible on the check grid first; refined, the first that holds
        if violated or model.deflection_excess(layout_cells(model, idx, problem.kind)) > 0:
            continue
        d = finish(model, idx, problem.kind)
        if d.admissible:
            return label, d
        tries += 1
        if tries == BEST_OF_TRIES:
            break
    if not ranked:
        return None
    _, label, idx = ranked[0]
    return label, finish(model, idx, problem.kind)


def direct_figures(cfg, poses: np.ndarray, check: np.ndarray, refine: bool = False):
    """The design bound [m] and margins [N] (least compression, spare capacity per load cell, config order)
    of cfg's own layout from its own FEM and the filters' measurement model: no condensation, no update.

    poses (K, 3): the design poses; check (Q, 3): the poses the margins are taken over; refine: also
    minimize over the whole reachable region from the check's worst poses (``refine_extremes``), and return
    an ``Extremes`` (with the poses) in place of the two margins: (bound, Extremes).
    """
    from floorloc.filters.models import FloorMeasurement
    from floorloc.floor import Floor

    floor = Floor(cfg)
    meas = FloorMeasurement(floor)
    bound = float(position_bound(frame_covariance(meas.jacobian(poses), meas.noise_std)).mean())
    cells = floor.load_cells
    model = floor.model
    own = model.readings(model.solve(self_weight_load(model, cfg.plate.density)))[cells]
    loads = floor.pose_readings(check)[:, cells] + own
    cap = np.array([np.inf if cfg.sensors[i].capacity is None else cfg.sensors[i].capacity for i in cells])
    if not refine:
        return bound, loads.min(axis=0), cap - loads.max(axis=0)

    def ev(p):
        return floor.pose_readings(p)[:, cells] + own

    tol = REFINE_TOL * floor.robot.weight
    wheels = floor.robot.wheels
    low, low_at = refine_extremes(ev, cfg.extent, wheels, check, loads, tol)
    high, high_at = loads.max(axis=0), check[loads.argmax(axis=0)]
    capped = np.flatnonzero(np.isfinite(cap))
    if capped.size:
        h, h_at = refine_extremes(lambda p: -ev(p)[:, capped], cfg.extent, wheels, check, -loads[:, capped], tol)
        high[capped], high_at[capped] = -h, h_at
    out = Extremes(low, low_at, high, high_at, cap)
    if cfg.plate.max_deflection is not None:
        out.deflection, out.deflection_at = direct_deflection(cfg, check, refine=True)
    return bound, out


def direct_deflection(cfg, check: np.ndarray, refine: bool = False):
    """The largest |w| [m] the robot causes at any node of cfg's own mesh over the check poses (direct);
    refine: over the whole reachable region, refined from the check's worst (``_refine_deflection``):
    (largest |w| [m], its pose (3,))."""
    from floorloc.floor import Floor
    from floorloc.plate.influence import InfluenceField, element_coefficients

    floor = Floor(cfg)
    model = floor.model
    w, _ = node_deflections(model, floor.robot, check)
    if not refine:
        return float(np.abs(w).max())

    def at(nodes):
        g = np.stack([model.solve(np.eye(1, model.mesh.n_dofs, 3 * int(n))[0]) for n in nodes], axis=1)
        fld = InfluenceField(model.mesh.xs, model.mesh.ys, element_coefficients(model.mesh, g), tuple(map(str, nodes)))
        return lambda p: fld.pose_readings(p, floor.robot.wheels, floor.robot.loads)

    tol = REFINE_TOL * (cfg.plate.max_deflection or float(np.abs(w).max()))
    return _refine_deflection(w, check, at, cfg.extent, floor.robot.wheels, tol)


def layout_config(raw: dict, problem: Problem, chosen) -> dict:
    """The input config (``raw``, as read from its TOML) with its sensors replaced by the kept ones and the
    chosen slots (ids d1, d2, ...)."""
    model = problem.model
    kept_ids = [s.kept for s in model.slots if s.kept is not None]
    sensors = [dict(s) for s in raw.get("sensors", []) if s.get("id") in kept_ids]
    prefix = "d"
    while any(str(k).startswith(prefix) for k in kept_ids):
        prefix += "d"
    for k, i in enumerate(sorted(chosen, key=lambda i: model.slots[i].position[::-1]), start=1):
        s = model.slots[i]
        entry = {"id": f"{prefix}{k}", "kind": s.kind, "position": [round(v, 12) for v in s.position]}
        if s.kind == "load_cell":
            entry["stiffness"] = s.stiffness
        else:
            entry["component"] = s.component
        entry["noise_std"] = s.noise_std
        if s.capacity is not None:
            entry["capacity"] = s.capacity
        sensors.append(entry)
    out = {k: v for k, v in raw.items() if k != "sensors"}
    out["sensors"] = sensors
    return out
