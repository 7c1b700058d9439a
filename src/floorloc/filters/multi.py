"""Several robots on one floor: superposed readings, each robot's mass estimated online, births and deaths.

The readings of several robots **sum**: z = sum_i m_i u(x_i) + noise, u(x) the readings per kg of a robot
at pose x (``unit_loads`` = wheel loads per kg; the payload sits at the centre of mass, so the wheel loads
are linear in the mass).

The scheme (a factored, Rao-Blackwellized particle filter, exact where robots share sensors):

* **one particle cloud per robot** (D = 3 with known controls, 5 without), so the cost grows linearly with
  the number of robots while they are apart, not exponentially as one joint cloud's would;
* each cloud's **support**: the sensors its robot reads above ``SUPPORT_TOL`` sigma anywhere in the cloud.
  A robot's update uses only its support (the other sensors' terms are the same for all its particles);
  robots whose supports overlap form a **group**;
* robots that each read more than ``COUPLE_SIGMAS`` sigma on a common sensor (footprints on panels that
  share pedestals) form a **joint unit**: their clouds' rows are aligned (row p of every member is one joint
  particle; independent clouds are paired at random when a unit forms, which is a draw of their product),
  weighed together against the sum of their readings, their masses marginalized together (a K x K
  Gaussian per joint particle), resampled with common indices.  That is the joint particle filter of those
  robots, exact however strongly their errors couple; when they part, each keeps its rows (its marginal);
* the units of a group are updated by a **block Gauss-Seidel sweep**: each weighs its particles against z
  minus the other units' expected contributions, their spread (the clouds' per-sensor variance of m u, mass
  uncertainty included) added to the sensor noise, unit after unit, ``SWEEPS`` times from the same prior
  weights.  The weak overlaps (a pedestal's few-percent spill onto its neighbours) couple errors
  negligibly; robots apart (disjoint supports) are updated exactly as single-robot filters;
* the **mass** of each robot is a Gaussian (mean, variance) per track, marginalized analytically per
  particle (readings are linear in it given the pose): particle p's weight is the Gaussian marginal
  likelihood with m integrated out, its mass posterior follows in closed form, and the track's mass is the
  weighted mixture moment-matched (one Gaussian).  A known mass (``payload=None``) has variance 0.  A
  payload change is a jump: a mass innovation beyond ``JUMP_SIGMAS`` opens the variance to the payload's
  range for that frame; between jumps the mass follows a slow random walk (``MASS_RANDOM_WALK``);
* the tiled floor's readings come from each particle's pedestal pushes f (N, nu) on the few pedestals the
  cloud loads and the columns B (s, nu) mapping them to the support's sensors, so a single robot's
  quadratic forms cost nu^2 per particle, not the floor's sensor count;
* a new track (the start, a birth, a lost track) comes from an annealed global search of START_PARTICLES on
  the residual readings (the others' expected readings taken off), around the best pose of the robot laid on
  a grid; robots found together are laid on the grid greedily in every distinct order (``_start_orders``),
  each refined by coordinate descent, the order whose joint fit (masses fitted) has the least chi-square
  kept, and those sharing sensors annealed jointly.  It keeps START_PARTICLES until its cloud is compact,
  then thins to the tracking count.

``localize_many`` runs known robots (controls or none; identities fixed by the controls, resolved at the
start by competing assignments of the clouds found to the robots); ``localize_auto`` runs robots of one
type that are put down and lifted off (births from the residual load, deaths when a track explains the
readings worse than no robot).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from floorloc.errors import FloorlocError, quote
from floorloc.evaluation import frame_intervals
from floorloc.filters.initialization import UniformInitializer, robot_bounds
from floorloc.filters.models import JACOBIAN_STEP, FloorMeasurement
from floorloc.filters.particle import ParticleFilter, weighted_mean_cov
from floorloc.filters.resampling import effective_sample_size, resampler
from floorloc.robot import GRAVITY, wrap_angle

log = logging.getLogger(__name__)

#: A sensor is in a cloud's support when some particle's robot reads more than this many sigma there.
SUPPORT_TOL = 0.01
#: Gauss-Seidel sweeps of a group of robots whose supports overlap.
SWEEPS = 2
#: Robots that each read more than this many sigma on a common sensor are updated jointly (``_units``): on the
#: raised floors a pedestal's push spills ~4 % onto the next ring of cells (~20 sigma for a 10 kg robot), which
#: couples the errors negligibly and is left to the sweeps.
COUPLE_SIGMAS = 30.0
#: Random walk of a robot's mass between payload changes [kg / sqrt(s)].
MASS_RANDOM_WALK = 0.002
#: A mass innovation beyond this many sigma is a payload change: the mass variance opens to the range.
JUMP_SIGMAS = 6.0
#: Identity hypotheses (assignments of the clouds found at the start to the robots) this many nats below the
#: best are dropped; with more robots than ``MAX_HYPOTHESIS_ROBOTS`` only the first assignment is run.
HYPOTHESIS_MARGIN = 200.0
MAX_HYPOTHESIS_ROBOTS = 3
#: ``search_many`` tries every order of laying the robots on the grid for at most this many robots
#: (``_start_orders``); above it, the given order and the heaviest first.
MAX_START_ORDER_ROBOTS = 4
#: Births: the residual load of the load cells exceeds this fraction of a robot's weight for BIRTH_FRAMES.
BIRTH_FRACTION = 0.5
BIRTH_FRAMES = 2
#: Deaths: a track whose support is explained better without it for DEATH_FRAMES frames is dropped.
DEATH_FRAMES = 2
#: The global search's position spread around the residual centre of pressure [m].
START_SPREAD = 0.02
#: The global search's centre: the best of the robot laid on a grid (CENTER_GRID [m], CENTER_HEADINGS headings)
#: within its reach plus CENTER_WINDOW panel sides of the residual's most loaded cell (``_ResidualStart``).
CENTER_WINDOW = 1.5
CENTER_GRID = 0.04
CENTER_HEADINGS = 6
#: Particles of the global search (annealed, then thinned to the track's count): a heading is found at rest
#: only by a cloud dense enough that the annealing's moves do not settle in a wrong one.
START_PARTICLES = 10_000
#: A new track keeps the global search's START_PARTICLES until its cloud has been compact (position spread
#: < SETTLE_POSITION [m], heading spread modulo pi < SETTLE_HEADING [rad]) for SETTLE_FRAMES frames, then is
#: thinned to the tracking count: at rest a robot's heading is weakly seen, and a smaller cloud loses the
#: right heading before motion shows it.
SETTLE_POSITION = 0.003
SETTLE_HEADING = 0.05
SETTLE_FRAMES = 10
#: Coordinate-descent rounds of the grid poses when several robots are searched for at once.
START_ROUNDS = 3
#: Lost: a track's best particle's chi-square over its support exceeds S + LOST_SIGMAS sqrt(2 S) + LOST_MARGIN
#: for LOST_FRAMES frames in a row: its cloud is searched for again on the residual.
LOST_SIGMAS = 8.0
LOST_MARGIN = 20.0
LOST_FRAMES = 3


# ---------------------------------------------------------------------- what the caller gives and gets


@dataclass(frozen=True)
class RobotSpec:
    """One robot: id, wheels (W, 2) [m] body frame, unit_loads (W,) [N/kg] (wheel loads per kg of the robot's
    total mass), mass [kg] without payload, payload (min, max) [kg] of an unknown extra mass at the centre of
    mass (None: the mass is known and used as given)."""

    id: str
    wheels: np.ndarray
    unit_loads: np.ndarray
    mass: float
    payload: tuple[float, float] | None = None

    def __post_init__(self):
        object.__setattr__(self, "wheels", np.asarray(self.wheels, dtype=float).reshape(-1, 2))
        object.__setattr__(self, "unit_loads", np.asarray(self.unit_loads, dtype=float).ravel())
        if len(self.wheels) != len(self.unit_loads) or len(self.wheels) < 1:
            raise FloorlocError(
                f"robot {quote(self.id)}: {len(self.wheels)} wheels but {len(self.unit_loads)} unit loads"
            )
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise FloorlocError(f"robot {quote(self.id)}: mass must be > 0 kg (got {self.mass:g})")
        if self.payload is not None:
            lo, hi = (float(v) for v in self.payload)
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise FloorlocError(f"robot {quote(self.id)}: payload range [{lo:g}, {hi:g}] kg has min > max")
            if self.mass + lo <= 0:
                raise FloorlocError(f"robot {quote(self.id)}: mass + payload min must be > 0 kg")
            object.__setattr__(self, "payload", (lo, hi))

    @classmethod
    def from_model(cls, robot, id: str, payload: tuple[float, float] | None = None) -> RobotSpec:
        """From a ``robot.RobotModel`` (wheels (W, 2), loads (W,) [N]): its mass is sum(loads) / g."""
        loads = np.asarray(robot.loads, dtype=float)
        mass = float(loads.sum()) / GRAVITY
        return cls(id, np.asarray(robot.wheels, dtype=float), loads / mass, mass, payload)

    @property
    def mass_range(self) -> tuple[float, float]:
        """(lowest, highest) total mass [kg]."""
        if self.payload is None:
            return (self.mass, self.mass)
        return (self.mass + self.payload[0], self.mass + self.payload[1])

    @property
    def center_of_mass(self) -> np.ndarray:
        """(2,) [m] body frame: the wheel loads' centroid."""
        return self.unit_loads @ self.wheels / self.unit_loads.sum()

    @property
    def reach(self) -> float:
        """Largest distance of a wheel from the body origin [m]."""
        return float(np.hypot(*self.wheels.T).max())

    def same_type(self, other: RobotSpec) -> bool:
        return (
            self.wheels.shape == other.wheels.shape
            and np.allclose(self.wheels, other.wheels)
            and np.allclose(self.unit_loads, other.unit_loads)
        )


@dataclass(frozen=True)
class TrackResult:
    """One robot's (or track's) estimates over its frames: t (T,) [s]; poses (T, 3) [m, m, rad]; cov (T, 3, 3);
    mass (T,) and mass_std (T,) [kg], the total mass (robot and payload)."""

    t: np.ndarray
    poses: np.ndarray
    cov: np.ndarray
    mass: np.ndarray
    mass_std: np.ndarray


class RobotMeasurement(FloorMeasurement):
    """``FloorMeasurement`` for one robot of a ``RobotSpec`` at a given total mass [kg] (the floor's own robot
    plays no part): the single-robot measurement model the global search and the joint PCRB use."""

    def __init__(self, floor, spec: RobotSpec, mass: float, noise_std=None, outlier_prob: float = 0.0):
        self.floor = floor
        self.noise_std = np.asarray(floor.noise_std if noise_std is None else noise_std, dtype=float)
        self.inv_var = 1.0 / self.noise_std**2
        self.top_k = None
        self.outlier_prob = outlier_prob
        self.outlier_scale = 1000.0
        self.jacobian_step = np.asarray(JACOBIAN_STEP, dtype=float)
        self._field, self._wheels, self._loads = floor.field, spec.wheels, mass * spec.unit_loads


def expected_readings(floor, robots, poses: dict, masses: dict | None = None) -> np.ndarray:
    """The noise-free readings (T, S) [N] of several robots: the sum of each robot's m_i(t) u(x_i(t)).

    robots: ``RobotSpec`` list; poses: id -> (T, 3) [m, m, rad], NaN rows where the robot is not on the floor
    (it then adds nothing); masses: id -> (T,) total mass [kg] (default each robot's ``mass``).
    FloorlocError naming the robot and frame where a wheel is off the floor.
    """
    masses = masses or {}
    total = None
    for r in robots:
        p = np.asarray(poses[r.id], dtype=float).reshape(-1, 3)
        m = np.broadcast_to(np.asarray(masses.get(r.id, r.mass), dtype=float), (len(p),))
        here = np.isfinite(p).all(axis=1)
        u = np.zeros((len(p), len(floor.sensor_ids)))
        if here.any():
            u[here] = floor.field.pose_readings(p[here], r.wheels, r.unit_loads)
        bad = np.flatnonzero(~np.isfinite(u).all(axis=1))
        if bad.size:
            raise FloorlocError(f"robot {quote(r.id)}: a wheel is off the floor at frame {int(bad[0])}")
        total = m[:, None] * u if total is None else total + m[:, None] * u
    return total


# ---------------------------------------------------------------------- readings as pushes x columns


def _basis(field, poses: np.ndarray, wheels: np.ndarray, unit_loads: np.ndarray, cut: float):
    """The readings per kg of a cloud, factored: F (N, nu) pushes [N/kg] on the union of loaded pedestals,
    B (s, nu) the sensors' readings per unit push, sensors (s,) their indices, ok (N,) bool (all wheels on the
    floor).  U = F @ B.T (N, s) are the readings per kg on those sensors; elsewhere they are below ``cut``.

    A single plate has no pedestals: F are the readings per kg themselves and B the identity.
    """
    from floorloc.plate.tiled.field import TiledField
    from floorloc.plate.tiled.kernels import _pose_pushes

    poses = np.ascontiguousarray(poses[:, :3], dtype=float)
    wheels = np.ascontiguousarray(wheels, dtype=float)
    unit_loads = np.ascontiguousarray(unit_loads, dtype=float)
    n = len(poses)
    if not isinstance(field, TiledField):
        F = field.pose_readings(poses, wheels, unit_loads)
        ok = np.isfinite(F).all(axis=1)
        F[~ok] = 0.0
        return F, np.eye(F.shape[1]), np.arange(F.shape[1]), ok
    width = wheels.shape[0] * field.panel_peds.shape[1]
    peds = np.empty((n, width), dtype=np.int64)
    pushes = np.empty((n, width))
    counts = np.empty(n, dtype=np.int64)
    _pose_pushes(poses, wheels, unit_loads, field._geometry, peds, pushes, counts)
    ok = counts >= 0
    valid = np.arange(width)[None, :] < counts[:, None]
    used = peds[valid]
    union = np.unique(used)
    nu = len(union)
    slot = np.searchsorted(union, used)
    rows = np.nonzero(valid)[0]
    F = np.bincount(rows * nu + slot, weights=pushes[valid], minlength=n * nu).reshape(n, nu)
    indptr, rws, vals = field._likelihood_columns(cut)
    parts = [(rws[indptr[p] : indptr[p + 1]], vals[indptr[p] : indptr[p + 1]]) for p in union]
    sensors = np.unique(np.concatenate([r for r, _ in parts])) if parts else np.zeros(0, dtype=np.int64)
    B = np.zeros((len(sensors), nu))
    for u, (r, v) in enumerate(parts):
        B[np.searchsorted(sensors, r), u] = v
    return F, B, sensors, ok


# ---------------------------------------------------------------------- one robot's cloud


@dataclass
class _Track:
    """One robot's cloud and mass, and what this frame computed of it."""

    id: str
    spec: RobotSpec
    motion: object
    particles: np.ndarray
    log_w: np.ndarray
    mass: float
    mass_var: float
    born: int = 0
    lost_frames: int = 0
    dead_frames: int = 0
    # this frame:
    F: np.ndarray | None = None
    B: np.ndarray | None = None
    sensors: np.ndarray | None = None
    ok: np.ndarray | None = None
    prior_log_w: np.ndarray | None = None
    prior_mass: tuple[float, float] = (0.0, 0.0)
    contrib_mean: np.ndarray | None = None  # (S,) expected readings of this robot [N]
    contrib_var: np.ndarray | None = None  # (S,) their variance [N^2]
    chi2: float = 0.0
    chi2_dof: int = 1
    jumped: bool = False  # this frame saw a payload change
    settled: int = 0  # frames in a row its cloud has been compact (``_settled``)
    unit: frozenset = frozenset()  # the tracks this cloud's rows are aligned with (a joint unit), itself included
    history: list = field(default_factory=list)

    def copy(self) -> _Track:
        return _Track(
            self.id, self.spec, self.motion, self.particles.copy(), self.log_w.copy(), self.mass, self.mass_var,
            self.born, settled=self.settled, unit=self.unit,
        )  # fmt: skip

    def weights(self, log_w=None) -> np.ndarray:
        lw = self.log_w if log_w is None else log_w
        m = np.max(lw)
        if not np.isfinite(m):
            return np.full(len(lw), 1.0 / len(lw))
        w = np.exp(lw - m)
        return w / w.sum()

    def moments(self, n_sensors: int, w: np.ndarray | None = None) -> None:
        """contrib_mean, contrib_var (S,) from the cloud's weights w (N,) (default its own) and its mass."""
        w = self.weights() if w is None else w
        fbar = w @ self.F
        dev = self.F - fbar
        cf = dev.T @ (dev * w[:, None])
        ubar = self.B @ fbar
        var_u = np.einsum("si,ij,sj->s", self.B, cf, self.B)
        mean = np.zeros(n_sensors)
        var = np.zeros(n_sensors)
        mean[self.sensors] = self.mass * ubar
        var[self.sensors] = self.mass**2 * var_u + self.mass_var * (var_u + ubar**2)
        self.contrib_mean, self.contrib_var = mean, var


@dataclass(frozen=True)
class _Update:
    log_w: np.ndarray
    mass: float
    mass_var: float
    log_evidence: float
    chi2: float


def _weigh(track: _Track, y: np.ndarray, var: np.ndarray, mass: float, mass_var: float) -> tuple:
    """Per-particle quantities of the mass-marginal Gaussian likelihood of y (s,) on the track's sensors with
    per-sensor variance var (s,), mass prior N(mass, mass_var): -> (ll (N,), mass posterior mean (N,),
    variance (N,), a (N,), b (N,)) with a = u' W u, b = u' W (y - mass u)."""
    wt = 1.0 / var
    G = track.B.T @ (track.B * wt[:, None])
    g = track.B.T @ (wt * y)
    Y = float(y @ (wt * y))
    F = track.F
    a = np.einsum("ni,ni->n", F @ G, F)
    c = F @ g
    b = c - mass * a
    q = Y - 2.0 * mass * c + mass * mass * a
    denom = 1.0 + mass_var * a
    ll = -0.5 * (q - mass_var * b * b / denom) - 0.5 * np.log(denom)
    ll = np.where(track.ok, ll, -np.inf)
    m_post = mass + mass_var * b / denom
    v_post = mass_var / denom
    return ll, m_post, v_post, a, b, q


def _update(track: _Track, z: np.ndarray, noise_var: np.ndarray, others: list[_Track]) -> _Update:
    """Weigh the track's propagated cloud against z (S,) minus the others' expected contributions."""
    s = track.sensors
    y = z[s] - sum((o.contrib_mean[s] for o in others), np.zeros(len(s)))
    var = noise_var[s] + sum((o.contrib_var[s] for o in others), np.zeros(len(s)))
    finite = np.isfinite(y)
    y, var = np.where(finite, y, 0.0), np.where(finite, var, np.inf)
    mass, mass_var = track.prior_mass
    w0 = track.weights(track.prior_log_w)
    ll, m_post, v_post, a, b, q = _weigh(track, y, var, mass, mass_var)
    lo, hi = track.spec.mass_range
    if hi > lo:  # a payload change: the frame's mass innovation far beyond its spread
        a_bar, b_bar = float(w0 @ a), float(w0 @ b)
        if a_bar > 0:
            innovation = b_bar / a_bar
            if innovation**2 > JUMP_SIGMAS**2 * (mass_var + 1.0 / a_bar):
                log.info("%s: a payload change of about %.3g kg", track.id, innovation)
                track.jumped = True
                mass_var = max(mass_var, ((hi - lo) / 2.0) ** 2 + innovation**2)
                ll, m_post, v_post, a, b, q = _weigh(track, y, var, mass, mass_var)
    lw = track.prior_log_w + ll
    top = np.max(lw)
    if not np.isfinite(top):
        return _Update(track.prior_log_w.copy(), mass, mass_var, -np.inf, np.inf)
    w = np.exp(lw - top)
    evidence = float(top + np.log(w.sum()))
    w /= w.sum()
    m = float(w @ m_post)
    v = float(w @ (v_post + (m_post - m) ** 2))
    if hi > lo:
        m = min(max(m, lo), hi)
    best = int(np.argmax(ll))
    return _Update(lw, m, v, evidence, float(q[best]) if np.isfinite(q[best]) else np.inf)


def _settled(track: _Track) -> bool:
    """A compact cloud: position spread under SETTLE_POSITION and heading spread (modulo a half turn, which
    only motion tells apart) under SETTLE_HEADING."""
    w = track.weights()
    x = track.particles
    if np.sqrt(np.sum(w @ (x[:, :2] - w @ x[:, :2]) ** 2)) >= SETTLE_POSITION:
        return False
    two = 2.0 * x[:, 2]
    r = np.hypot(w @ np.cos(two), w @ np.sin(two))
    return np.sqrt(max(-2.0 * np.log(max(r, 1e-300)), 0.0)) / 2.0 < SETTLE_HEADING


def _groups(tracks: list[_Track], n_sensors: int) -> list[list[int]]:
    """Indices of the tracks in each group: tracks whose supports share a sensor, transitively."""
    owner = np.full(n_sensors, -1)
    parent = list(range(len(tracks)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, t in enumerate(tracks):
        for j in np.unique(owner[t.sensors]):
            if j >= 0:
                parent[find(int(j))] = find(i)
        owner[t.sensors] = i
    out: dict[int, list[int]] = {}
    for i in range(len(tracks)):
        out.setdefault(find(i), []).append(i)
    return list(out.values())


def _units(members: list[_Track], sigma: np.ndarray) -> list[list[int]]:
    """Indices into members of the joint units: robots that each read more than COUPLE_SIGMAS sigma on a
    common sensor, transitively (their errors couple; weaker overlaps are left to the sweeps)."""
    strong = [np.abs(t.contrib_mean) > COUPLE_SIGMAS * sigma for t in members]
    parent = list(range(len(members)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(members)):
        for j in range(i):
            if (strong[i] & strong[j]).any():
                parent[find(i)] = find(j)
    out: dict[int, list[int]] = {}
    for i in range(len(members)):
        out.setdefault(find(i), []).append(i)
    return list(out.values())


def _joint_update(unit: list[_Track], z: np.ndarray, noise_var: np.ndarray, others: list[_Track]) -> None:
    """Weigh a joint unit's aligned clouds (row p of every member is one joint particle) against z (S,) minus
    the others' expected contributions, the members' masses (K,) marginalized together per joint particle
    (readings linear in them: a K x K Gaussian), and set each member's weights (shared), mass and chi2."""
    K, n = len(unit), len(unit[0].particles)
    sens = np.unique(np.concatenate([t.sensors for t in unit]))
    y = z[sens] - sum((o.contrib_mean[sens] for o in others), np.zeros(len(sens)))
    var = noise_var[sens] + sum((o.contrib_var[sens] for o in others), np.zeros(len(sens)))
    finite = np.isfinite(y)
    y, wt = np.where(finite, y, 0.0), np.where(finite, 1.0 / var, 0.0)
    U = np.zeros((K, n, len(sens)))
    for i, t in enumerate(unit):
        U[i][:, np.searchsorted(sens, t.sensors)] = t.F @ t.B.T
    mu = np.array([t.prior_mass[0] for t in unit])
    pv = np.array([t.prior_mass[1] for t in unit])
    r = y - np.einsum("i,ins->ns", mu, U)
    A = np.einsum("ins,s,jns->nij", U, wt, U)
    b = np.einsum("ins,s,ns->ni", U, wt, r)
    q = (r * r) @ wt
    w0 = unit[0].weights(unit[0].prior_log_w)
    for i, t in enumerate(unit):
        lo, hi = t.spec.mass_range
        a_bar, b_bar = float(w0 @ A[:, i, i]), float(w0 @ b[:, i])
        if hi > lo and a_bar > 0 and (b_bar / a_bar) ** 2 > JUMP_SIGMAS**2 * (pv[i] + 1.0 / a_bar):
            log.info("%s: a payload change of about %.3g kg", t.id, b_bar / a_bar)
            t.jumped = True
            pv[i] = max(pv[i], ((hi - lo) / 2.0) ** 2 + (b_bar / a_bar) ** 2)
    sq = np.sqrt(pv)
    M = np.eye(K) + sq[None, :, None] * A * sq[None, None, :]
    bp = sq * b
    m_inv = np.linalg.inv(M)
    sol = np.einsum("nij,nj->ni", m_inv, bp)
    ll = -0.5 * (q - np.einsum("ni,ni->n", bp, sol)) - 0.5 * np.linalg.slogdet(M)[1]
    ok = np.logical_and.reduce([t.ok for t in unit])
    ll = np.where(ok, ll, -np.inf)
    lw = unit[0].prior_log_w + ll
    if not np.isfinite(lw).any():
        lw = unit[0].prior_log_w.copy()
    m_post = mu + sq * sol
    v_post = sq**2 * np.einsum("nii->ni", m_inv)
    top = np.max(lw)
    w = np.exp(lw - top)
    w /= w.sum()
    best = int(np.argmax(ll))
    for i, t in enumerate(unit):
        lo, hi = t.spec.mass_range
        m = float(w @ m_post[:, i])
        v = float(w @ (v_post[:, i] + (m_post[:, i] - m) ** 2))
        t.log_w, t.mass, t.mass_var = lw.copy(), (min(max(m, lo), hi) if hi > lo else m), v
        t.chi2, t.chi2_dof = float(q[best]) if np.isfinite(q[best]) else np.inf, len(sens)


# ---------------------------------------------------------------------- the filter


class MultiRobotFilter:
    """Factored Rao-Blackwellized particle filter over the tracks it holds (module docstring).

    floor: the ``Floor``; n_particles per track; rng: every draw; resampling, resample_threshold: as the
    single-robot filter's.  ``step(controls, z, dt)`` advances every track one frame; the caller adds and
    removes tracks (``add_track``, ``tracks``).
    """

    def __init__(self, floor, n_particles: int, rng: np.random.Generator, resampling="systematic",
                 resample_threshold=0.5, sweeps: int = SWEEPS):  # fmt: skip
        self.floor = floor
        self.field = floor.field
        self.n = int(n_particles)
        self.rng = rng
        self.resample = resampler(resampling)
        self.resample_threshold = resample_threshold
        self.sweeps = sweeps
        self.noise_var = floor.noise_std**2
        self.n_sensors = len(self.noise_var)
        self.tracks: list[_Track] = []
        self.log_evidence = 0.0  # sum of the frames' predictive log densities (identity hypotheses)
        self.last_evidence = 0.0  # this frame's
        self.pending = 0  # frames in a row the load cells have weighed a residual load (births)
        self.ended: dict[str, list] = {}  # track id -> the history of its ended lifetimes (deaths)
        self.deaths = 0  # tracks ended this frame

    def cut(self, spec: RobotSpec) -> float:
        """Column entries [N per N] below which a robot's readings stay under SUPPORT_TOL sigma."""
        return SUPPORT_TOL * float(np.sqrt(self.noise_var.min())) / (spec.mass_range[1] * GRAVITY)

    def copy(self) -> MultiRobotFilter:
        other = MultiRobotFilter.__new__(MultiRobotFilter)
        other.__dict__.update(self.__dict__)
        other.tracks = [t.copy() for t in self.tracks]
        other.ended = {k: list(v) for k, v in self.ended.items()}
        for new, old in zip(other.tracks, self.tracks):
            new.history = list(old.history)
        return other

    def add_track(self, track: _Track) -> None:
        self.tracks.append(track)

    def residual(self, z: np.ndarray, skip: _Track | None = None) -> np.ndarray:
        """z (S,) minus every track's expected contribution (last computed), but ``skip``'s."""
        r = np.array(z, dtype=float)
        for t in self.tracks:
            if t is not skip and t.contrib_mean is not None:
                r -= t.contrib_mean
        return r

    def prepare(self, track: _Track) -> None:
        """Basis and moments of a track's current cloud (after a birth, or before a step's update)."""
        track.F, track.B, track.sensors, track.ok = _basis(
            self.field, track.particles, track.spec.wheels, track.spec.unit_loads, self.cut(track.spec)
        )
        track.moments(self.n_sensors)

    def step(self, controls: dict, z: np.ndarray, dt: float) -> None:
        """One frame: propagate each track (its control controls[id] or None), update by groups, resample."""
        z = np.asarray(z, dtype=float)
        for t in self.tracks:
            t.particles = t.motion.propagate(t.particles, controls.get(t.id), dt, self.rng)
            t.prior_log_w = t.log_w
            t.prior_mass = (t.mass, t.mass_var + (MASS_RANDOM_WALK**2 * dt if t.spec.payload is not None else 0.0))
            t.mass, t.mass_var = t.prior_mass
            t.jumped = False
            self.prepare(t)
        self.last_evidence = self._predictive(z)
        for group in _groups(self.tracks, self.n_sensors):
            members = [self.tracks[i] for i in group]
            units = [[members[i] for i in u] for u in _units(members, np.sqrt(self.noise_var))]
            for unit in units:
                self._pair(unit)
            sweeps = 1 if len(units) == 1 else self.sweeps
            for _ in range(sweeps):
                for unit in units:
                    others = [o for o in members if o not in unit]
                    if len(unit) == 1:
                        t = unit[0]
                        up = _update(t, z, self.noise_var, others)
                        t.log_w, t.mass, t.mass_var, t.chi2 = up.log_w, up.mass, up.mass_var, up.chi2
                        t.chi2_dof = len(t.sensors)
                    else:
                        _joint_update(unit, z, self.noise_var, others)
                    for t in unit:
                        t.moments(self.n_sensors)
            for unit in units:
                w = unit[0].weights()
                idx = None
                if effective_sample_size(w) < self.resample_threshold * len(w):
                    idx = self.resample(w, self.rng)
                for t in unit:
                    t.settled = t.settled + 1 if _settled(t) else 0
                if len(w) > self.n and all(t.settled >= SETTLE_FRAMES for t in unit):
                    idx = self.resample(w, self.rng)[:: len(w) // self.n][: self.n]  # thin to the tracking count
                if idx is not None:
                    for t in unit:
                        t.particles, t.log_w = t.particles[idx], np.zeros(len(idx))
                        t.F, t.ok = t.F[idx], t.ok[idx]

    def _pair(self, unit: list[_Track]) -> None:
        """Align the rows of a joint unit's clouds: the members already aligned (one earlier unit) keep their
        rows, each other such block is permuted at random (independent clouds: any pairing is a draw of the
        joint), and the joint prior weight of a row is the sum of the blocks' log weights."""
        key = frozenset(t.id for t in unit)
        if all(t.unit == key for t in unit):
            return
        size = min(len(t.particles) for t in unit)
        for t in unit:  # a cloud still at its start's count is thinned to the others'
            if len(t.particles) > size:
                idx = self.resample(t.weights(t.prior_log_w), self.rng)[:: len(t.particles) // size][:size]
                t.particles, t.F, t.ok = t.particles[idx], t.F[idx], t.ok[idx]
                t.prior_log_w = t.log_w = np.zeros(size)
        blocks: dict[frozenset, list[_Track]] = {}
        for t in unit:
            blocks.setdefault(t.unit if len(unit) > 1 else key, []).append(t)
        joint = np.zeros(size)
        for b, (_, members) in enumerate(blocks.items()):
            if b > 0 and len(unit) > 1:
                perm = self.rng.permutation(size)
                for t in members:
                    t.particles, t.F, t.ok = t.particles[perm], t.F[perm], t.ok[perm]
                    t.prior_log_w = t.prior_log_w[perm]
                    t.log_w = t.log_w[perm]
            joint = joint + members[0].prior_log_w
        for t in unit:
            t.unit = key
            if len(unit) > 1:
                t.prior_log_w = joint.copy()
                t.log_w = joint.copy()

    def _predictive(self, z: np.ndarray) -> float:
        """log N(z; sum of the tracks' expected readings, noise + their spread), over the finite readings."""
        mean = np.zeros(self.n_sensors)
        var = self.noise_var.copy()
        for t in self.tracks:
            mean += t.contrib_mean
            var += t.contrib_var
        ok = np.isfinite(z)
        r = z[ok] - mean[ok]
        return float(-0.5 * np.sum(r * r / var[ok] + np.log(var[ok])))

    def estimate(self, track: _Track) -> tuple[np.ndarray, np.ndarray]:
        """(mean (3,), cov (3, 3)) of a track's pose."""
        mean, cov = weighted_mean_cov(track.particles, track.weights(), track.motion.angular_columns)
        mean[2] = float(wrap_angle(mean[2]))
        return mean[:3], cov[:3, :3]

    def record(self, t_k: float) -> None:
        for t in self.tracks:
            mean, cov = self.estimate(t)
            t.history.append((t_k, mean, cov, t.mass, math.sqrt(max(t.mass_var, 0.0))))

    # ------------------------------------------------------------------ the global search

    def search(
        self, spec: RobotSpec, motion, z_residual: np.ndarray, track_id: str, frame: int, mass: float | None = None,
        center: np.ndarray | None = None,
    ) -> _Track | None:  # fmt: skip
        """A new track for ``spec`` from residual readings (S,): positions around ``center`` (2,) [m] (default
        the best grid pose's centre of mass, ``_ResidualStart``), headings uniform, annealed to the likelihood
        (the single-robot filter's start) at ``mass`` [kg] (default: the residual's load when the payload is
        unknown, else the robot's mass).  None when the residual carries no load the load cells see."""
        lo, hi = spec.mass_range
        if mass is None:
            mass = 0.5 * (lo + hi)
            total = _cell_total(self.floor, z_residual)
            if hi > lo and total is not None:
                mass = min(max(total / GRAVITY, lo), hi)
        init = self._start(spec, motion, mass)
        if center is None:
            best = init.best_pose(z_residual)
            if best is None:
                return None
            center = best[2]
        init = _ResidualStart(**{**init.__dict__, "fixed_center": np.asarray(center, dtype=float)})
        meas = RobotMeasurement(self.floor, spec, mass, outlier_prob=1e-3)
        pf = ParticleFilter(motion, meas, init, max(self.n, START_PARTICLES), self.rng, anneal=True)
        pf.step(None, z_residual, 0.0)
        w = np.exp(pf.log_weights - pf.log_weights.max())
        idx = self.resample(w / w.sum(), self.rng)
        var = ((hi - lo) / 2.0) ** 2 if hi > lo else 0.0
        track = _Track(track_id, spec, motion, pf.particles[idx], np.zeros(len(idx)), mass, var, born=frame)
        track.unit = frozenset([track_id])
        self.prepare(track)
        if hi > lo:  # the frame's word on the mass, given the cloud (its weights already have the frame)
            track.prior_log_w, track.prior_mass = track.log_w, (mass, var)
            up = _update(track, z_residual, self.noise_var, [])
            track.mass, track.mass_var = up.mass, up.mass_var
            track.moments(self.n_sensors)
        return track

    def _fit_masses(self, specs, masses, found, z) -> list[float]:
        """The masses of the robots whose payload is unknown, by least squares of z (S,) on their grid poses'
        readings per kg (the others' readings at their known masses taken off), scaled so that they sum to what
        the load cells weigh when statics are exact, each clipped to its range."""
        free = [i for i, sp in enumerate(specs) if sp.payload is not None and found[i] is not None]
        if not free:
            return masses
        cells = self.floor.load_cells if self.floor.statics_exact else np.arange(len(z))
        known = sum((f[1] for i, f in enumerate(found) if f is not None and i not in free), np.zeros(len(z)))
        a = np.column_stack([found[i][1][cells] / masses[i] for i in free])
        rhs = (z - known)[cells]
        ok = np.isfinite(rhs) & np.isfinite(a).all(axis=1)
        sol = np.linalg.lstsq(a[ok], rhs[ok], rcond=None)[0]
        total = _cell_total(self.floor, z - known)
        if total is not None and sol.sum() > 0:  # the cells weigh the unknown ones together exactly (statics)
            sol = sol * (total / GRAVITY) / sol.sum()
        out = list(masses)
        for i, m in zip(free, sol):
            lo, hi = specs[i].mass_range
            out[i] = float(min(max(m, lo), hi))
        return out

    def _start(self, spec: RobotSpec, motion, mass: float) -> _ResidualStart:
        bounds = robot_bounds(self.floor)
        return _ResidualStart(bounds, motion.state_dim, *_speed_bounds(motion), floor=self.floor, spec=spec, mass=mass)

    def search_many(self, specs: list, motions: list, z: np.ndarray, ids: list, frame: int) -> list[_Track]:
        """New tracks for several robots at once on z (S,) less the tracks held: their grid poses refined by
        coordinate descent (each robot laid again on what the others' grid poses leave, ``START_ROUNDS``
        times: the greedy first round can put one robot between two), then each annealed in turn on what the
        tracks found and the others' grid poses leave.  Robots the residual has no load for are left out."""
        base = self.residual(z)
        best = None
        for order in _start_orders(specs):
            fit = self._grid_fit(specs, motions, base, order)
            if best is None or fit[2] < best[2]:  # ties keep the earlier order (the given one first)
                best = fit
        found, masses, _ = best
        tracks = []
        for i, (sp, mo) in enumerate(zip(specs, motions)):
            if found[i] is None:
                continue
            later = sum((f[1] for f in found[i + 1 :] if f is not None), np.zeros(len(z)))
            done = sum((t.contrib_mean for t in tracks), np.zeros(len(z)))
            tr = self.search(sp, mo, base - done - later, ids[i], frame, mass=masses[i], center=found[i][2])
            if tr is not None:
                tracks.append(tr)
        if len(tracks) > 1:
            for unit in _units(tracks, np.sqrt(self.noise_var)):
                if len(unit) == 1:
                    continue
                # Robots sharing sensors: each searched again (3 dimensions, reliable) on what the others'
                # clouds leave, START_ROUNDS times, then all annealed together from there.
                for _ in range(START_ROUNDS):
                    for j in unit:
                        old = tracks[j]
                        rest = sum((t.contrib_mean for t in tracks if t is not old), np.zeros(len(z)))
                        new = self.search(old.spec, old.motion, base - rest, old.id, frame, old.mass, _com(old))
                        if new is not None:
                            new.mass_var = old.mass_var
                            tracks[j] = new
                others = sum((t.contrib_mean for j, t in enumerate(tracks) if j not in unit), np.zeros(len(z)))
                self.joint_search([tracks[j] for j in unit], base - others)
        return tracks

    def _grid_fit(self, specs: list, motions: list, base: np.ndarray, order: tuple) -> tuple:
        """The robots' grid poses on z (S,) by coordinate descent, the first round greedy in ``order`` (robot
        indices), then ``START_ROUNDS`` - 1 rounds each laid again on what the others leave; the unknown
        masses fitted after each round.  -> (found: (pose, readings, centre) or None per robot, masses [kg],
        the joint fit's chi-square over the finite readings)."""
        masses = [0.5 * sum(sp.mass_range) for sp in specs]
        starts = starts0 = [self._start(sp, mo, m) for sp, mo, m in zip(specs, motions, masses)]
        found: list = [None] * len(specs)  # (pose, readings, centre) per robot
        for rnd in range(START_ROUNDS if len(specs) > 1 else 1):
            for i in order if rnd == 0 else range(len(specs)):
                others = sum((f[1] for j, f in enumerate(found) if j != i and f is not None), np.zeros(len(base)))
                found[i] = starts[i].best_pose(base - others)
            masses = self._fit_masses(specs, masses, found, base)
            starts = [replace(st, mass=m) for st, m in zip(starts, masses)]
            found = [
                None if f is None else (f[0], f[1] * m / s0.mass, f[2]) for f, m, s0 in zip(found, masses, starts0)
            ]
            starts0 = starts
        r = base - sum((f[1] for f in found if f is not None), np.zeros(len(base)))
        ok = np.isfinite(r)
        return found, masses, float(np.sum(r[ok] ** 2 / self.noise_var[ok]))

    def joint_search(self, unit: list[_Track], z: np.ndarray) -> None:
        """Anneal the clouds of robots that share sensors together (one cloud of their joint state, rows
        aligned), from around their current ones, on readings z (S,) that only they load: searched one after
        the other, each took the other's first guess as given and the pair is off by centimetres."""
        motion = _JointMotion(tuple(t.motion for t in unit))
        meas = _JointMeasurement(self, unit)
        init = _JointStart(unit, self.rng, START_SPREAD / 2)
        pf = ParticleFilter(motion, meas, init, max(self.n, START_PARTICLES), self.rng, anneal=True)
        pf.step(None, z, 0.0)
        w = np.exp(pf.log_weights - pf.log_weights.max())
        idx = self.resample(w / w.sum(), self.rng)
        key = frozenset(t.id for t in unit)
        for t, cols in zip(unit, motion.columns):
            t.particles = np.ascontiguousarray(pf.particles[idx][:, cols])
            t.log_w = np.zeros(len(idx))
            t.unit = key
            self.prepare(t)


@dataclass(frozen=True)
class _JointMotion:
    """Only what the global search asks of a motion model, for the joint state of several robots."""

    motions: tuple

    @property
    def columns(self) -> list[slice]:
        out, o = [], 0
        for m in self.motions:
            out.append(slice(o, o + m.state_dim))
            o += m.state_dim
        return out

    @property
    def state_dim(self) -> int:
        return sum(m.state_dim for m in self.motions)

    @property
    def angular_columns(self) -> tuple[int, ...]:
        return tuple(c.start + a for c, m in zip(self.columns, self.motions) for a in m.angular_columns)


class _JointMeasurement:
    """The Gaussian likelihood of readings z (S,) for the joint states (N, sum D) of a unit's robots at their
    current masses: their readings sum."""

    def __init__(self, mf: MultiRobotFilter, unit: list[_Track]):
        self.field, self.unit, self.noise_var = mf.field, unit, mf.noise_var
        self.columns = _JointMotion(tuple(t.motion for t in unit)).columns

    def predict(self, x: np.ndarray) -> np.ndarray:
        return sum(self.field.pose_readings(x[:, c][:, :3], t.spec.wheels, t.mass * t.spec.unit_loads)
                   for t, c in zip(self.unit, self.columns))  # fmt: skip

    def log_likelihood(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        ok = np.isfinite(z)
        h = self.predict(x)[:, ok]
        ll = -0.5 * (((z[ok] - h) ** 2) @ (1.0 / self.noise_var[ok]))
        return np.where(np.isfinite(ll), ll, -np.inf)

    def chi2(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return -2.0 * self.log_likelihood(x, z)

    def n_used(self, z: np.ndarray) -> int:
        return int(np.isfinite(z).sum())


class _JointStart:
    """Joint states drawn around each robot's cloud: headings uniform, its particles' velocities, positions its
    mean centre of mass plus Gaussian spread [m]; a uniform prior (wheels on the floor are the likelihood's)."""

    def __init__(self, unit: list[_Track], rng: np.random.Generator, spread: float):
        self.unit, self.spread = unit, spread
        self.columns = _JointMotion(tuple(t.motion for t in unit)).columns

    def sample(self, n: int, z, rng: np.random.Generator):
        parts, log_q = [], np.zeros(n)
        for t in self.unit:
            w = t.weights()
            x = t.particles[rng.choice(len(w), size=n, p=w)].copy()
            x[:, 2] = rng.uniform(0.0, 2 * np.pi, n)  # at rest a robot's heading is weakly seen: search it afresh
            com = _com(t)
            eps = rng.standard_normal((n, 2)) * self.spread
            cx, cy = t.spec.center_of_mass
            c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
            x[:, 0] = com[0] - (c * cx - s * cy) + eps[:, 0]
            x[:, 1] = com[1] - (s * cx + c * cy) + eps[:, 1]
            log_q += -0.5 * np.sum(eps**2, axis=1) / self.spread**2
            parts.append(x)
        return np.hstack(parts), -log_q

    def log_prior(self, x: np.ndarray) -> np.ndarray:
        return np.zeros(len(x))

    def move_scale(self, x: np.ndarray) -> np.ndarray:
        out = []
        for c in self.columns:
            xs = x[:, c]
            two = 2.0 * xs[:, 2]
            centre = np.arctan2(np.sin(two).mean(), np.cos(two).mean())
            spread = np.array([*xs[:, :2].std(axis=0), wrap_angle(two - centre).std() / 2.0])
            out.append(0.5 * np.maximum(spread, 1e-5))
            if xs.shape[1] > 3:
                out.append(np.zeros(xs.shape[1] - 3))
        return np.concatenate(out)


def _com(track: _Track) -> np.ndarray:
    """The weighted mean centre of mass (2,) [m] of a track's cloud."""
    w = track.weights()
    cx, cy = track.spec.center_of_mass
    x = track.particles
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    return np.array([w @ (x[:, 0] + c * cx - s * cy), w @ (x[:, 1] + s * cx + c * cy)])


def _speed_bounds(motion) -> tuple[float, float]:
    return (getattr(motion, "max_speed", 1.0), getattr(motion, "max_yaw_rate", 1.0))


def _cell_total(floor, z: np.ndarray) -> float | None:
    """The load cells' total [N] of readings z (S,) when statics are exact, else None."""
    if not floor.statics_exact:
        return None
    r = np.asarray(z, dtype=float)[floor.load_cells]
    return float(np.nansum(r))


@dataclass(frozen=True)
class _ResidualStart(UniformInitializer):
    """Positions drawn around the residual's centre of pressure near its most loaded cell, headings uniform
    (``initialization.PressureCenterInitializer`` for a ``RobotSpec`` and residual readings)."""

    floor: object = None
    spec: RobotSpec = None
    mass: float = 1.0
    spread: float = START_SPREAD
    fixed_center: np.ndarray | None = None

    def center(self, z) -> np.ndarray | None:
        """``fixed_center`` if given, else the centre of mass of ``best_pose(z)``."""
        if self.fixed_center is not None:
            return self.fixed_center
        best = self.best_pose(z)
        return None if best is None else best[2]

    def best_pose(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(pose (3,), its readings (S,) [N], centre of mass (2,) [m]) where the robot most likely is, or None
        when the load cells carry nothing.

        The centre of pressure of all cells would blend several robots; instead the robot is laid on a grid
        (``CENTER_GRID`` m, ``CENTER_HEADINGS`` headings) around the most loaded cell, reach plus
        ``CENTER_WINDOW`` panel sides either way (the whole plate on one plate), and the pose whose readings
        remove the most of the residual's weighted energy, 2 h.W r - h.W h, wins.
        """
        fl = self.floor
        if not fl.statics_exact:
            return None
        r = np.asarray(z, dtype=float)
        cells = fl.load_cells
        rc = np.where(np.isfinite(r[cells]), r[cells], 0.0)
        if not rc.sum() > 0:
            return None
        lx, ly = fl.cfg.extent
        if fl.cfg.floor is not None:
            c = fl.load_cell_positions[int(np.argmax(rc))]
            half = self.spec.reach + CENTER_WINDOW * np.asarray(fl.cfg.plate.size, dtype=float)
            x0, x1 = max(c[0] - half[0], 0.0), min(c[0] + half[0], lx)
            y0, y1 = max(c[1] - half[1], 0.0), min(c[1] + half[1], ly)
        else:
            x0, x1, y0, y1 = 0.0, lx, 0.0, ly
        gx = np.arange(x0, x1 + 1e-9, CENTER_GRID)
        gy = np.arange(y0, y1 + 1e-9, CENTER_GRID)
        th = np.linspace(0.0, np.pi, CENTER_HEADINGS, endpoint=False)
        cx, cy = np.meshgrid(gx, gy)
        com = np.repeat(np.column_stack([cx.ravel(), cy.ravel()]), len(th), axis=0)
        heading = np.tile(th, cx.size)
        poses = np.column_stack([self._origins(com, heading), heading])
        full = fl.field.pose_readings(poses, self.spec.wheels, self.mass * self.spec.unit_loads)
        h = full[:, cells]
        w = 1.0 / fl.noise_std[cells] ** 2
        score = 2.0 * h @ (w * rc) - (h * h) @ w
        score = np.where(np.isfinite(score), score, -np.inf)
        best = int(np.argmax(score))
        if not np.isfinite(score[best]):
            return None
        return poses[best], full[best], com[best]

    def _origins(self, com: np.ndarray, th: np.ndarray) -> np.ndarray:
        """Body origins (n, 2) that put the centre of mass at com (n, 2) with headings th (n,)."""
        cx, cy = self.spec.center_of_mass
        c, s = np.cos(th), np.sin(th)
        return np.column_stack([com[:, 0] - (c * cx - s * cy), com[:, 1] - (s * cx + c * cy)])

    def sample(self, n: int, z, rng: np.random.Generator):
        cop = self.center(z)
        if cop is None:
            return super().sample(n, z, rng)
        th = rng.uniform(0.0, 2 * np.pi, n)
        eps = rng.standard_normal((n, 2)) * self.spread
        pose = np.column_stack([self._origins(np.broadcast_to(cop, (n, 2)), th) + eps, th])
        log_q = -0.5 * np.sum(eps**2, axis=1) / self.spread**2
        return np.hstack([pose, self._draw_rest(n, rng)]), -log_q


# ---------------------------------------------------------------------- running a recording


def _check_inputs(floor, t, frames) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float).ravel()
    frames = np.asarray(frames, dtype=float)
    if len(t) == 0:
        raise FloorlocError("the recording has no frames")
    if frames.shape != (len(t), len(floor.sensor_ids)):
        raise FloorlocError(
            f"frames: shape {frames.shape}, expected ({len(t)}, {len(floor.sensor_ids)}) (frames x sensors)"
        )
    return t, frames


def _results(tracks_history: dict[str, list]) -> dict[str, TrackResult]:
    out = {}
    for tid, rows in tracks_history.items():
        if not rows:
            continue
        t = np.array([r[0] for r in rows])
        out[tid] = TrackResult(
            t,
            np.array([r[1] for r in rows]).reshape(-1, 3),
            np.array([r[2] for r in rows]).reshape(-1, 3, 3),
            np.array([r[3] for r in rows]),
            np.array([r[4] for r in rows]),
        )
    return out


def _filter_settings(floor, options) -> dict:
    fc = floor.cfg.filter
    return {
        "n_particles": options.particles or fc.particles,
        "resampling": options.resampling or fc.resampling,
        "resample_threshold": options.resample_threshold or fc.resample_threshold,
    }


def localize_many(floor, robots, t, frames, controls: dict, options, rng: np.random.Generator) -> dict:
    """Localize several known robots over a recording; their readings sum.

    floor: the ``Floor``; robots: ``RobotSpec`` list (ids unique); t (T,) [s]; frames (T, S) in the config's
    sensor order; controls: id -> (T, 2) [m/s, rad/s] per frame (NaN rows where the robot has no command: off
    the floor, it is held still there while still tracked), or None (or absent) for a robot without (no-controls
    motion, velocities in its state); options: ``localization.Options`` (particles per robot, motion noise);
    rng: every draw.
    -> id -> ``TrackResult`` over the frames its robot was tracked (none for a robot never found).  A robot
    whose payload is a range has its mass estimated.

    On a floor whose every support is a load cell a robot is absent until the cells weigh its load: a residual
    load (readings minus the tracks' expected ones) above BIRTH_FRACTION of the lightest absent robot's weight
    for BIRTH_FRAMES frames (at the first frame at once) starts the absent robots whose weights it matches
    (``_weighed_robots``) from the global search, as ``localize_auto``'s births; a track whose support the
    readings explain better without it for DEATH_FRAMES frames ends (``_deaths``: its robot was lifted off),
    and its robot is absent again.  On other floors every robot must be on the floor at the first frame.

    The robots found together are laid on the grid in the order whose joint fit explains them best
    (``_start_orders``: a light robot laid first takes a heavier one's place); which cloud is which robot, and
    which robots of one type are absent, is settled by competing assignments (``_identity_hypotheses``, for at
    most ``MAX_HYPOTHESIS_ROBOTS`` robots), the one the readings and the controls explain best kept (compared
    on the frames every hypothesis explains: as many tracks in each, none lost, dying or awaiting a birth, no
    payload change).
    """
    from floorloc.localization import motion_model

    t, frames = _check_inputs(floor, t, frames)
    robots = list(robots)
    ids = [r.id for r in robots]
    if not robots:
        raise FloorlocError("no robots given")
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise FloorlocError(f"robot id {quote(dup[0])} is given to more than one robot")
    controls = dict(controls or {})
    for key, u in controls.items():
        if key not in ids:
            raise FloorlocError(f"controls for {quote(key)}: no robot has that id (robots: {', '.join(ids)})")
        if u is not None and np.shape(u) != (len(t), 2):
            raise FloorlocError(f"controls for {quote(key)}: shape {np.shape(u)}, expected ({len(t)}, 2)")
    controls = {k: (None if u is None else np.asarray(u, dtype=float)) for k, u in controls.items()}
    motions = {r.id: motion_model(floor, options, controls.get(r.id) is not None) for r in robots}
    mf = MultiRobotFilter(floor, rng=rng, **_filter_settings(floor, options))
    weighed = floor.statics_exact
    if not weighed:  # no births: every robot at the first frame (``search_many``)
        for tr in mf.search_many(robots, [motions[i] for i in ids], frames[0], ids, 0):
            mf.add_track(tr)
        missing = [i for i in ids if i not in {tr.id for tr in mf.tracks}]
        if missing:
            raise FloorlocError(f"robot {quote(missing[0])}: the first frame carries no load for it")
        mf.tracks.sort(key=lambda tr: ids.index(tr.id))
    hypotheses = [mf] if weighed else _identity_hypotheses(mf, robots, motions, ids)
    dts = frame_intervals(t)
    for k in range(len(t)):
        z = frames[k]
        if k > 0:
            u = {i: _command(controls.get(i), k) for i in ids}
            for h in hypotheses:
                if h.tracks:
                    h.step(u, z, float(dts[k]))
                else:
                    h.last_evidence = 0.0
                h.deaths = _deaths(h, z, h.ended)
            # The hypotheses are compared on the frames they all explain: a payload change, a lost track, a
            # robot lifted off or put down makes one frame's density meaningless (millions of nats either way).
            quiet = len({len(h.tracks) for h in hypotheses}) == 1 and not any(
                h.deaths or h.pending or any(_lost(tr) or tr.jumped or tr.dead_frames for tr in h.tracks)
                for h in hypotheses
            )
            if quiet:
                for h in hypotheses:
                    h.log_evidence += h.last_evidence
            for h in hypotheses:
                _recover_lost(h, z, motions, k)
        if weighed:
            hypotheses = [v for h in hypotheses for v in _births(h, robots, motions, z, k)]
        for h in hypotheses:
            h.record(float(t[k]))
        if len(hypotheses) > 1:
            best = max(h.log_evidence for h in hypotheses)
            hypotheses = [h for h in hypotheses if h.log_evidence > best - HYPOTHESIS_MARGIN]
    best = max(hypotheses, key=lambda h: h.log_evidence)
    histories = {i: list(best.ended.get(i, [])) for i in ids}
    for tr in best.tracks:
        histories[tr.id] += tr.history
    out = _results(histories)
    empty = np.zeros(0)
    for i in ids:
        if i not in out:
            out[i] = TrackResult(empty, np.zeros((0, 3)), np.zeros((0, 3, 3)), empty, empty)
    return {i: out[i] for i in ids}


def _command(u: np.ndarray | None, k: int) -> np.ndarray | None:
    """A robot's command (2,) at frame k, zero (held still) where its controls have none (a NaN row)."""
    if u is None:
        return None
    row = u[k]
    return row if np.isfinite(row).all() else np.zeros(2)


def _births(h: MultiRobotFilter, robots: list, motions: dict, z: np.ndarray, k: int) -> list[MultiRobotFilter]:
    """Start the absent robots whose load the cells weigh (``localize_many``): -> [h] or, after a birth, h and
    its identity hypotheses among the robots of one type that were absent."""
    present = {tr.id for tr in h.tracks}
    absent = [r for r in robots if r.id not in present]
    if not absent:
        return [h]
    load = _cell_total(h.floor, h.residual(z))
    lightest = min(r.mass_range[0] for r in absent) * GRAVITY
    h.pending = h.pending + 1 if load > BIRTH_FRACTION * lightest else 0
    if not (h.pending >= BIRTH_FRAMES or (k == 0 and h.pending)):
        return [h]
    h.pending = 0
    born = _weighed_robots(h, absent, [motions[r.id] for r in absent], z)
    for tr in h.search_many(born, [motions[r.id] for r in born], z, [r.id for r in born], k):
        h.add_track(tr)
        log.info("frame %d: %s put down", k, tr.id)
    ids = [r.id for r in robots]
    h.tracks.sort(key=lambda tr: ids.index(tr.id))
    return _identity_hypotheses(h, robots, motions, [r.id for r in absent])


def _weighed_robots(h: MultiRobotFilter, absent: list, motions: list, z: np.ndarray) -> list:
    """The absent robots (``RobotSpec`` list, config order) the residual load of z (S,) weighs: the set whose
    weight range [N] comes nearest to what the load cells carry beyond the tracks' expected readings, within
    five of the sum's sigma (the cells' noise and the tracks' mass spread); of several such sets, the one whose
    grid fit (``_grid_fit``) leaves the least chi-square, the larger set and config order first on a tie (sets
    that differ only in which robots of one type and mass range they hold fit alike: the first is tried)."""
    residual = h.residual(z)
    load = _cell_total(h.floor, residual)
    cells = h.floor.load_cells
    spread = float(np.sum(h.noise_var[cells])) + GRAVITY**2 * sum(tr.mass_var for tr in h.tracks)
    kind = []
    for i, r in enumerate(absent):
        same = [j for j in range(i) if absent[j].same_type(r) and absent[j].mass_range == r.mass_range]
        kind.append(kind[same[0]] if same else i)
    subsets, seen = [], set()
    for size in range(len(absent), 0, -1):
        for sub in itertools.combinations(range(len(absent)), size):
            key = tuple(sorted(kind[i] for i in sub))
            if key in seen:
                continue
            seen.add(key)
            lo = sum(absent[i].mass_range[0] for i in sub) * GRAVITY
            hi = sum(absent[i].mass_range[1] for i in sub) * GRAVITY
            subsets.append((max(lo - load, load - hi, 0.0), sub))
    nearest = min(d for d, _ in subsets)
    close = [sub for d, sub in subsets if d <= nearest + 5.0 * math.sqrt(spread)]
    if len(close) > 1:
        fits = [
            h._grid_fit([absent[i] for i in sub], [motions[i] for i in sub], residual, tuple(range(len(sub))))[2]
            for sub in close
        ]
        close = [close[int(np.argmin(fits))]]
    return [absent[i] for i in close[0]]


def _identity_hypotheses(mf: MultiRobotFilter, robots: list, motions: dict, among: list) -> list[MultiRobotFilter]:
    """mf, then a copy for each other assignment of its clouds of the robots ``among`` (ids) to those robots of
    the same type (``RobotSpec.same_type``), for at most ``MAX_HYPOTHESIS_ROBOTS`` robots in all: robot i takes
    the cloud found for robot perm[i], or is absent where that robot has none."""
    if not 1 < len(robots) <= MAX_HYPOTHESIS_ROBOTS or len(among) < 2:
        return [mf]
    idx = [j for j, r in enumerate(robots) if r.id in among]
    found = {tr.id: tr for tr in mf.tracks}
    if not any(robots[j].id in found for j in idx):
        return [mf]
    out = [mf]
    seen = {tuple(robots[j].id if robots[j].id in found else None for j in idx)}
    for perm in itertools.permutations(idx):
        if list(perm) == idx or any(not robots[i].same_type(robots[j]) for i, j in zip(idx, perm)):
            continue
        key = tuple(robots[j].id if robots[j].id in found else None for j in perm)
        if key in seen:
            continue
        seen.add(key)
        h = mf.copy()
        own = {tr.id: tr for tr in h.tracks}
        keep = [tr for tr in h.tracks if tr.id not in among]
        for i, j in zip(idx, perm):  # robot i takes the cloud found for robot j
            src = found.get(robots[j].id)
            if src is None:
                continue
            r = robots[i]
            tr = own.get(r.id)
            if tr is None:  # absent in mf: its track from j's
                tr = _Track(r.id, r, motions[r.id], src.particles, src.log_w, src.mass, src.mass_var, src.born,
                            settled=src.settled, unit=frozenset([r.id]))  # fmt: skip
            tr.particles = _retype(src.particles, motions[r.id].state_dim)
            tr.log_w = src.log_w.copy()
            h.prepare(tr)
            keep.append(tr)
        ids = [r.id for r in robots]
        h.tracks = sorted(keep, key=lambda tr: ids.index(tr.id))
        out.append(h)
    return out


def _start_orders(specs: list) -> list[tuple[int, ...]]:
    """The orders (robot indices) in which ``search_many`` lays the robots on the grid first: the given one,
    then, for at most ``MAX_START_ORDER_ROBOTS`` robots, every other order that differs in more than the places
    of robots of one geometry (``RobotSpec.same_type``: which of those is which is the identity hypotheses'
    work in ``localize_many``, so their start is the given order's, as before), else the heaviest first.
    Laid greedily one after another, a light robot takes a heavier one's place when it comes first (it removes
    more of the readings there), and the coordinate descent that follows moves one robot at a time, so it
    cannot swap them back."""
    n = len(specs)
    kinds: list[int] = []
    for i, sp in enumerate(specs):
        same = [j for j in range(i) if sp.same_type(specs[j])]
        kinds.append(kinds[same[0]] if same else i)
    if n > MAX_START_ORDER_ROBOTS:
        heavy = tuple(sorted(range(n), key=lambda i: -specs[i].mass_range[1]))
        return [tuple(range(n))] + ([heavy] if heavy != tuple(range(n)) else [])
    out, seen = [], set()
    for order in itertools.permutations(range(n)):
        key = tuple(kinds[i] for i in order)
        if key not in seen:
            seen.add(key)
            out.append(order)
    return out


def _retype(x: np.ndarray, state_dim: int) -> np.ndarray:
    if x.shape[1] == state_dim:
        return x.copy()
    out = np.zeros((len(x), state_dim))
    d = min(state_dim, x.shape[1])
    out[:, :d] = x[:, :d]
    return out


def _lost(track: _Track) -> bool:
    s = track.chi2_dof
    return track.chi2 > s + LOST_SIGMAS * math.sqrt(2.0 * s) + LOST_MARGIN


def _recover_lost(mf: MultiRobotFilter, z: np.ndarray, motions: dict, frame: int) -> None:
    """Search again for a track lost LOST_FRAMES frames in a row; adopt the new cloud if it fits better."""
    for i, tr in enumerate(mf.tracks):
        tr.lost_frames = tr.lost_frames + 1 if _lost(tr) else 0
        if tr.lost_frames < LOST_FRAMES:
            continue
        tr.lost_frames = 0
        new = mf.search(tr.spec, motions[tr.id] if motions else tr.motion, mf.residual(z, skip=tr), tr.id, tr.born)
        if new is None:
            continue
        new.history = tr.history
        log.info("track %s lost (chi-square %.3g): searched again", tr.id, tr.chi2)
        mf.tracks[i] = new


def localize_auto(floor, robot: RobotSpec, t, frames, options, rng: np.random.Generator) -> dict:
    """Track robots of one type put down and lifted off at unknown times, identities unknown, no controls.

    robot: the type (its id unused); t (T,), frames (T, S) as ``localize_many``.
    -> "track0", "track1", ... (in order of birth) -> ``TrackResult`` over the track's lifetime.

    Births: the load cells' residual load (readings minus the tracks' expected ones) above BIRTH_FRACTION of
    the robot's weight for BIRTH_FRAMES frames starts a track by the global search on the residual (as many as
    the residual weighs robots).  Deaths: a track whose support the readings explain better without it for
    DEATH_FRAMES frames is ended.  A floor whose supports are not all load cells cannot weigh the residual:
    FloorlocError.
    """
    from floorloc.localization import motion_model

    t, frames = _check_inputs(floor, t, frames)
    if not floor.statics_exact:
        raise FloorlocError("--robots auto needs a floor whose every support is a load cell (births are weighed)")
    motion = motion_model(floor, options, False)
    mf = MultiRobotFilter(floor, rng=rng, **_filter_settings(floor, options))
    weight = robot.mass_range[0] * GRAVITY
    histories: dict[str, list] = {}
    counter = itertools.count()
    pending = 0
    dts = frame_intervals(t)
    for k in range(len(t)):
        z = frames[k]
        if mf.tracks:
            mf.step({}, z, float(dts[k]))
            _deaths(mf, z, histories)
            _recover_lost(mf, z, {}, k)
        residual_load = _cell_total(floor, mf.residual(z))
        pending = pending + 1 if residual_load > BIRTH_FRACTION * weight else 0
        if pending >= BIRTH_FRAMES or (k == 0 and pending):
            count = max(1, int(round(residual_load / weight)))
            tids = [f"track{next(counter)}" for _ in range(count)]
            for tr in mf.search_many([robot] * count, [motion] * count, z, tids, k):
                mf.add_track(tr)
                log.info("frame %d: %s born", k, tr.id)
            pending = 0
        mf.record(float(t[k]))
    for tr in mf.tracks:
        histories[tr.id] = tr.history
    return _results(dict(sorted(histories.items(), key=lambda kv: int(kv[0][5:]))))


def _deaths(mf: MultiRobotFilter, z: np.ndarray, histories: dict) -> int:
    """End the tracks whose support is explained better without them (DEATH_FRAMES in a row), their histories
    (less the DEATH_FRAMES - 1 frames already without their robot) added to histories[id]; -> how many ended.
    One at a time, the worst first, each judged on the residual the others still leave: a robot lifted off
    beside another must not take its neighbour's track with it."""
    for tr in mf.tracks:
        tr.dead_frames = tr.dead_frames + 1 if _excess(mf, tr, z) > 0 else 0
    ended = 0
    while True:
        dying = [tr for tr in mf.tracks if tr.dead_frames >= DEATH_FRAMES]
        if not dying:
            return ended
        worst = max(dying, key=lambda tr: _excess(mf, tr, z))
        log.info("%s ended", worst.id)
        histories.setdefault(worst.id, []).extend(worst.history[: len(worst.history) - (DEATH_FRAMES - 1)])
        ended += 1
        mf.tracks = [tr for tr in mf.tracks if tr is not worst]
        for tr in mf.tracks:
            if tr.dead_frames >= DEATH_FRAMES and _excess(mf, tr, z) <= 0:
                tr.dead_frames = 0


def _excess(mf: MultiRobotFilter, tr: _Track, z: np.ndarray) -> float:
    """How much worse (chi-square) the track's support is explained with its robot than without it."""
    s = tr.sensors
    y = mf.residual(z, skip=tr)[s]
    var = mf.noise_var[s] + sum((o.contrib_var[s] for o in mf.tracks if o is not tr), np.zeros(len(s)))
    ok = np.isfinite(y)
    with_ = np.sum((y[ok] - tr.contrib_mean[s][ok]) ** 2 / var[ok])
    return float(with_ - np.sum(y[ok] ** 2 / var[ok]))
