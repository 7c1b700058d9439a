"""Choosing where the sensors go: the design bound of a layout, its admissibility, and the search.

The **design bound** of a layout is the mean over poses of the single-frame position bound
(``design.bounds``), the poses drawn uniformly over the reachable region (every wheel on the floor) with
uniform headings, from an explicit seeded Generator, once: every layout is scored on the same poses.

A layout is **admissible** when every load cell stays in compression (reading > 0, the plate's
self-weight included) for every pose of a check grid over the reachable region, and none carries more
than its ``capacity``.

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
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numba
import numpy as np

from floorloc.design.bounds import WEAK_PRIOR, frame_covariance, position_bound, reachable
from floorloc.errors import FloorlocError
from floorloc.robot import GRAVITY

log = logging.getLogger(__name__)

#: Poses the design bound averages over, and the grid of poses admissibility is checked on:
#: positions every CHECK_STEP [m], CHECK_HEADINGS headings.
DESIGN_POSES = 400
CHECK_STEP = 0.05
CHECK_HEADINGS = 12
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
    """The reachable poses (Q, 3) of a grid: positions every ``step`` [m], ``n_headings`` headings."""
    lx, ly = extent
    xs = np.linspace(0, lx, int(round(lx / step)) + 1)
    ys = np.linspace(0, ly, int(round(ly / step)) + 1)
    th = np.arange(n_headings) * (2 * np.pi / n_headings)
    gx, gy, gt = np.meshgrid(xs, ys, th, indexing="ij")
    p = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    return p[reachable(extent, wheels, p)]


def grid_candidates(extent, spacing: float) -> np.ndarray:
    """Candidate points (C, 2) [m] every ``spacing`` over the floor, edges included."""
    lx, ly = extent
    if not spacing > 0 or spacing > min(lx, ly):
        raise FloorlocError(f"--candidates grid:{spacing:g}: the spacing must be > 0 and at most the floor's side")
    xs = spacing * np.arange(int(np.floor(lx / spacing * (1 + 1e-9))) + 1)
    ys = spacing * np.arange(int(np.floor(ly / spacing * (1 + 1e-9))) + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    return np.column_stack([gx.ravel(), gy.ravel()])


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
        self._field, self._robot = fld, robot
        self.evaluations = 0
        self.deflection_limit = cfg.plate.max_deflection
        if self.deflection_limit is not None:  # every node's deflection, to check the limit anywhere on the mesh
            self.node_check, flex = node_deflections(model, robot, check)
            self.node_flex = flex[nodes]  # (n_slots, n_nodes): w at node n under a unit load at slot m's node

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
    best = min(runs, key=lambda d: (not d.admissible, d.violation, d.deflection_excess, d.bound))
    best.steps = [line for d in runs for line in d.steps]
    best.evaluations, best.seconds = model.evaluations, time.perf_counter() - t0
    return best


def finish(model: LayoutModel, chosen, kind: str, steps=(), seconds: float = 0.0) -> Design:
    """The Design of the layout ``chosen``, with its bound and margins."""
    _, b, v = evaluate(model, chosen, kind)
    cells = layout_cells(model, chosen, kind)
    low, spare = model.margins(cells)
    d = Design(list(chosen), b, v, low, spare, list(steps), model.evaluations, seconds)
    d.deflection, d.deflection_excess = model.max_deflection(cells), model.deflection_excess(cells)
    return d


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


def best_of(problem: Problem, layouts) -> tuple[str, Design] | None:
    """The best (admissible first, then lowest bound) of (label, slot indices) layouts, as a Design."""
    scored = []
    for label, idx in layouts:
        o, b, v = evaluate(problem.model, idx, problem.kind)
        scored.append(((v > 0, o), label, idx))
    first = None
    for _, label, idx in sorted(scored, key=lambda t: t[0]):
        d = finish(problem.model, idx, problem.kind)
        first = first or (label, d)
        if d.admissible:
            return label, d
        if problem.model.deflection_limit is None:
            break
    return first


def direct_figures(cfg, poses: np.ndarray, check: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The design bound [m] and margins [N] (least compression, spare capacity per load cell) of cfg's own
    layout from its own FEM and the filters' measurement model: no condensation, no update."""
    from floorloc.filters.models import FloorMeasurement
    from floorloc.floor import Floor

    floor = Floor(cfg)
    meas = FloorMeasurement(floor)
    bound = float(position_bound(frame_covariance(meas.jacobian(poses), meas.noise_std)).mean())
    cells = floor.load_cells
    loads = floor.pose_readings(check)[:, cells]
    model = floor.model
    own = model.readings(model.solve(self_weight_load(model, cfg.plate.density)))[cells]
    cap = np.array([np.inf if cfg.sensors[i].capacity is None else cfg.sensors[i].capacity for i in cells])
    return bound, loads.min(axis=0) + own, cap - (loads.max(axis=0) + own)


def direct_deflection(cfg, check: np.ndarray) -> float:
    """The largest |w| [m] the robot causes at any node of cfg's own mesh over the check poses (direct)."""
    from floorloc.floor import Floor

    floor = Floor(cfg)
    w, _ = node_deflections(floor.model, floor.robot, check)
    return float(np.abs(w).max())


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
