"""Run any localization method over a recording: frames (and optionally controls) in, poses out.

Methods, all on the same data and the same interface (``step(control, z, dt)``):

* ``pf`` -- the particle filter made to work in practice: centre-of-pressure
  informed start, annealed first update, ESS-triggered resampling, a robust
  likelihood, relocalization when lost;
* ``pf-paper`` -- the paper's filter as written: uniform start, plain Gaussian
  likelihood, systematic resampling every step;
* ``ekf`` -- an extended Kalman filter on the same models;
* ``dead-reckoning`` -- the commands integrated from the start pose;
* ``cop`` -- the load cells' centre of pressure, heading from the travel direction.

With controls the motion model is eqs 18-20; without, the velocities join the
state (``ConstantVelocityMotion``), for the robot that carries nothing and
tells nothing.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from floorloc import memory
from floorloc.config import Motion
from floorloc.errors import FloorlocError, quote
from floorloc.evaluation import frame_intervals
from floorloc.filters.baselines import CenterOfPressure, DeadReckoning
from floorloc.filters.initialization import UniformInitializer, default_initializer, robot_bounds
from floorloc.filters.kalman import ExtendedKalmanFilter
from floorloc.filters.models import ConstantVelocityMotion, ControlledMotion, FloorMeasurement
from floorloc.filters.particle import Estimate, ParticleFilter, Relocalization
from floorloc.floor import Floor

log = logging.getLogger(__name__)

METHODS = ("pf", "pf-paper", "ekf", "dead-reckoning", "cop")

#: Snapshot key of a particle filter's start cloud: the particles its initializer drew, before frame 0's weights.
START = -1

#: A frame's load-cell total may differ from the robot's weight by this fraction before it counts as implausible:
#: a config's robot mass is good to a few %, creep and zero drift move the total well under 10 % (docs/references.md,
#: load cells); 50 % off is a calibration (or a robot) that does not fit.
LOAD_TOLERANCE = 0.5
#: The fraction of frames that may be implausible before a run is refused ("most frames").
IMPLAUSIBLE_FRACTION = 0.5
#: The first stretch of a run [s], judged as a whole: every estimate in it off the floor refuses the run.
FIRST_STRETCH = 1.0


class OffFloorError(FloorlocError):
    """Estimates or readings that cannot come from the robot on this floor: most often a calibration (or a config)
    that does not fit.  The message is one line."""


@dataclass(frozen=True)
class Options:
    """Everything a method can be tuned by; None means the config's [filter] / [motion] value."""

    particles: int | None = None
    resampling: str | None = None
    resample_threshold: float | None = None
    recovery: bool | None = None
    velocity_noise: float | None = None
    yaw_rate_noise: float | None = None
    top_k: int | None = None
    initial_pose: tuple[float, float, float] | None = None
    # No-controls motion: how fast the robot's velocities may change, and their bounds (None: the config's
    # [motion] key, its default if the config has no [motion]).
    accel_noise: float | None = None  # m/s^2
    yaw_accel_noise: float | None = None  # rad/s^2
    max_speed: float | None = None  # m/s
    max_yaw_rate: float | None = None  # rad/s
    outlier_prob: float = 1e-3  # pf only: weight of the broad outlier component per sensor
    latency: float | None = None  # s the readings lag their timestamps (None: the config's [filter])
    drift: bool | None = None  # pf, pf-paper: each channel's zero drift as a state (filters.bias; None: [filter])


@dataclass(frozen=True)
class Trajectory:
    """t (T,) [s]; poses (T, 3) [m, m, rad]; cov (T, 3, 3) (NaN where a method has none); per-step flags:
    relocalized (T,) bool, on_floor (T,) bool (the estimate lies on the plate; None if not judged)."""

    t: np.ndarray
    poses: np.ndarray
    cov: np.ndarray
    relocalized: np.ndarray
    method: str
    # frame k -> particles (<= ~3000, D) after frame k's update; START -> the cloud before frame 0's update
    snapshots: dict = field(default_factory=dict)
    on_floor: np.ndarray | None = None


def motion_model(floor: Floor, options: Options, with_controls: bool):
    """The motion model for known controls (eqs 18-20) or for none (velocities in the state)."""
    m = floor.cfg.motion
    vn = options.velocity_noise if options.velocity_noise is not None else (m.velocity_noise if m else None)
    wn = options.yaw_rate_noise if options.yaw_rate_noise is not None else (m.yaw_rate_noise if m else None)
    if vn is None or wn is None:
        raise FloorlocError("config has no [motion] section (velocity_noise, yaw_rate_noise) and none was given")
    if with_controls:
        return ControlledMotion(vn, wn)
    accel, yaw_accel, max_speed, max_yaw_rate = (
        motion_setting(floor, options, name) for name in ("accel_noise", "yaw_accel_noise", "max_speed", "max_yaw_rate")
    )
    return ConstantVelocityMotion(vn, wn, accel, yaw_accel, max_speed, max_yaw_rate)


def motion_setting(floor: Floor, options: Options, name: str) -> float:
    """One of the optional [motion] keys: the option if given, else the config's (its default without [motion])."""
    value = getattr(options, name)
    if value is not None:
        return value
    motion = floor.cfg.motion
    return getattr(motion, name) if motion is not None else Motion.model_fields[name].default


def make_estimator(method: str, floor: Floor, options: Options, with_controls: bool, rng: np.random.Generator):
    """The object whose ``step(control, z, dt)`` is one frame of ``method``."""
    if method not in METHODS:
        raise FloorlocError(f"unknown method {quote(method)}, expected one of {', '.join(METHODS)}")
    _ = floor.robot  # every method needs the robot: FloorlocError here if the config has none
    fc = floor.cfg.filter
    motion = motion_model(floor, options, with_controls) if method != "cop" else None
    n = options.particles or fc.particles
    resampling = options.resampling or fc.resampling
    speed_bounds = [motion_setting(floor, options, name) for name in ("max_speed", "max_yaw_rate")]
    if method in ("pf", "pf-paper"):  # before the floor's field is built: a refusal costs nothing
        _check_particle_memory(n, motion.state_dim, method == "pf", "--particles" if options.particles else None)
    drift = fc.drift if options.drift is None else options.drift
    if method == "pf-paper":
        meas = _with_drift(FloorMeasurement(floor, top_k=options.top_k), drift)
        init = UniformInitializer(robot_bounds(floor), motion.state_dim, *speed_bounds)
        return ParticleFilter(motion, meas, init, n, rng, resampling=resampling, resample_threshold=1.0)
    if method == "pf":
        meas = _with_drift(FloorMeasurement(floor, top_k=options.top_k, outlier_prob=options.outlier_prob), drift)
        init = default_initializer(floor, motion.state_dim, max_speed=speed_bounds[0], max_yaw_rate=speed_bounds[1])
        recovery = fc.recovery if options.recovery is None else options.recovery
        threshold = options.resample_threshold or fc.resample_threshold
        return ParticleFilter(
            motion,
            meas,
            init,
            n,
            rng,
            resampling=resampling,
            resample_threshold=threshold,
            anneal=True,
            relocalization=Relocalization() if recovery else None,
        )
    start = _Start(floor, options, motion.state_dim if motion else 3)
    if method == "ekf":
        meas = FloorMeasurement(floor, top_k=options.top_k)
        return ExtendedKalmanFilter(motion, meas, start.gaussian)
    if method == "dead-reckoning":
        if not with_controls:
            raise FloorlocError("dead-reckoning needs the commands: give --controls")
        return DeadReckoning(motion, start.pose)
    if len(floor.load_cells) < 3:
        raise FloorlocError("cop needs at least three load cells")
    return CenterOfPressure(floor, start.pose)


def _with_drift(meas: FloorMeasurement, drift: bool):
    """The measurement with each channel's zero drift as a marginalized state (``filters.bias``) if drift."""
    if not drift:
        return meas
    from floorloc.filters.bias import BiasMeasurement

    return BiasMeasurement(meas)


def _check_particle_memory(n: int, state_dim: int, anneal: bool, option: str | None) -> None:
    """FloorlocError, before anything is allocated, when n particles of state_dim would not fit in memory."""
    need = memory.particle_filter_bytes(n, state_dim, anneal)
    avail = memory.exceeds_memory(need)
    if avail is None:
        return
    fit = int(memory.MEMORY_SAFETY * avail / memory.particle_filter_bytes(1, state_dim, anneal))
    fit -= fit % 10 ** max(0, len(str(fit)) - 2)  # two significant figures, rounded down
    where = f"{option} {n}" if option else f"filter.particles = {n}"
    raise FloorlocError(
        f"{where}: needs about {memory.format_bytes(need)}, {memory.machine_has(need, avail)} "
        f"(about {fit:,} particles fit)"
    )


@dataclass
class _Start:
    """A single starting pose for the estimators that need one (EKF, dead reckoning, cop)."""

    floor: Floor
    options: Options
    state_dim: int

    def pose(self, z) -> np.ndarray:
        if self.options.initial_pose is not None:
            return np.array(self.options.initial_pose, dtype=float)
        return initial_guess(self.floor, z)

    def gaussian(self, z):
        mean = np.zeros(self.state_dim)
        mean[:3] = self.pose(z)
        sd = np.array([0.003, 0.003, np.deg2rad(3.0), 0.1, 0.5][: self.state_dim])
        return mean, np.diag(sd**2)


def initial_guess(floor: Floor, z: np.ndarray, n_headings: int = 720) -> np.ndarray:
    """The best single pose for one frame: centre-of-pressure position, heading by a scan of the likelihood.

    The robot's half-turn symmetry makes theta and theta + pi near ties, so
    the scan picks either; the EKF inherits that.
    """
    meas = FloorMeasurement(floor)
    th = np.linspace(0.0, 2 * np.pi, n_headings, endpoint=False)
    cop = floor.center_of_pressure(z) if floor.statics_exact else None
    if cop is None:
        lx, ly = floor.cfg.extent
        gx, gy = np.meshgrid(np.linspace(0, lx, 49), np.linspace(0, ly, 49))
        cand = np.column_stack(
            [
                np.repeat(gx.ravel(), 36),
                np.repeat(gy.ravel(), 36),
                np.tile(np.linspace(0, 2 * np.pi, 36, endpoint=False), gx.size),
            ]
        )
        return cand[int(np.argmax(meas.log_likelihood(cand, z)))]
    cand = np.column_stack([floor.origin_for_center(cop, th), th])
    return cand[int(np.argmax(meas.log_likelihood(cand, z)))]


def on_floor(floor: Floor, poses: np.ndarray) -> np.ndarray:
    """Whether each pose (T, 3) or (3,) [m, m, rad] lies on the plate: (T,) or () bool; NaN is off."""
    p = np.asarray(poses, dtype=float)
    lx, ly = floor.cfg.extent
    x, y = p[..., 0], p[..., 1]
    return (x >= 0.0) & (x <= lx) & (y >= 0.0) & (y <= ly)


def load_totals(floor: Floor, readings: np.ndarray) -> np.ndarray | None:
    """The load cells' total (T,) [N] of readings (T, S): the load on the floor when statics are exact
    (every support a load cell); None otherwise (plain supports carry part of it)."""
    if not floor.statics_exact:
        return None
    return np.asarray(readings, dtype=float)[:, floor.load_cells].sum(axis=1)


def check_load(floor: Floor, readings: np.ndarray, what: str = "the recording") -> None:
    """OffFloorError when most frames of readings (T, S) [N] cannot carry the robot: their load-cell total more
    than LOAD_TOLERANCE off its weight in more than IMPLAUSIBLE_FRACTION of them.  Nothing to judge (no frames,
    a floor whose supports are not all load cells) passes.  ``what`` names the frames in the message."""
    totals = load_totals(floor, readings)
    if totals is None or len(totals) == 0:
        return
    weight = floor.robot.weight
    bad = ~(np.abs(totals - weight) <= LOAD_TOLERANCE * weight)  # NaN is bad
    if bad.mean() <= IMPLAUSIBLE_FRACTION:
        return
    median = float(np.nanmedian(totals)) if np.isfinite(totals).any() else float("nan")
    if abs(median) < 0.05 * weight:
        why = "the load cells carry no load: is the robot on the floor, and was the tare taken without it?"
    elif median < 0:
        why = "negative: cells wired reversed, or the tare taken with a load on the floor"
    else:
        why = "check the calibration's scales and the config's robot mass"
    raise OffFloorError(
        f"{what}: the load cells' readings sum to {median:.3g} N (median frame) but the robot weighs "
        f"{weight:.3g} N, more than {LOAD_TOLERANCE:.0%} off in {int(bad.sum())} of {len(bad)} frames: the "
        f"calibration likely does not fit ({why})"
    )


def off_floor_warning(off: int, total: int) -> str | None:
    """The line to print when ``off`` of ``total`` poses lay off the floor; None when none did."""
    if not off:
        return None
    return f"{off} of {total} poses off the floor: the calibration or config likely does not fit"


class FloorWatch:
    """Flags every estimate on or off the floor, and judges a run's first stretch (FIRST_STRETCH s) as a whole.

    Call it with each frame's time t [s] and estimate (3,) [m, m, rad]; it returns whether the estimate is on
    the floor.  At the first frame past the first stretch (or at ``close()`` for a shorter run) it raises
    OffFloorError if every estimate of the stretch was off the floor.  ``judged``: the stretch is behind.
    (Readings that cannot carry the robot are ``check_load``'s: check them before the filter sees them.)
    """

    def __init__(self, floor: Floor, first: float = FIRST_STRETCH):
        self.floor, self.first = floor, first
        self.judged = False
        self._t0: float | None = None
        self._any_on = False
        self._last: np.ndarray | None = None

    def __call__(self, t: float, pose: np.ndarray) -> bool:
        flag = bool(on_floor(self.floor, np.asarray(pose)[:3]))
        if self.judged:
            return flag
        if self._t0 is None:
            self._t0 = t
        elif t - self._t0 >= self.first:
            self._judge()
            return flag
        self._any_on |= flag
        self._last = np.asarray(pose, dtype=float)[:3]
        return flag

    def close(self) -> None:
        """Judge the first stretch now if the run ended within it."""
        if not self.judged and self._last is not None:
            self._judge()

    def _judge(self) -> None:
        self.judged = True
        if not self._any_on:
            lx, ly = self.floor.cfg.extent
            x, y = self._last[0], self._last[1]
            raise OffFloorError(
                f"every estimate of the first {self.first:g} s is off the floor (the last at x = {x:.4g} m, "
                f"y = {y:.4g} m; the plate spans [0, {lx:g}] x [0, {ly:g}] m): the calibration or config likely "
                "does not fit"
            )


def controls_for_frames(
    t_frames: np.ndarray, t_controls: np.ndarray, controls: np.ndarray, outside: bool = False
) -> np.ndarray:
    """(T, 2) command per frame: the control row stamped at the frame's time (within half a frame).

    outside: frames more than half a frame before the first command or after the last get NaN rows (a robot's
    controls that cover only its frames on the floor, ``simulate --present``); a gap within is still refused.
    FloorlocError naming the first frame without one.
    """
    if len(t_controls) == 0:
        raise FloorlocError("controls: no rows")
    idx = np.clip(np.searchsorted(t_controls, t_frames), 0, len(t_controls) - 1)
    prev = np.clip(idx - 1, 0, len(t_controls) - 1)
    best = np.where(np.abs(t_controls[prev] - t_frames) < np.abs(t_controls[idx] - t_frames), prev, idx)
    gap = np.abs(t_controls[best] - t_frames)
    half = 0.5 * np.median(np.diff(t_frames)) if len(t_frames) > 1 else np.inf
    away = np.zeros(len(t_frames), dtype=bool)
    if outside:
        away = (t_frames < t_controls[0] - half - 1e-9) | (t_frames > t_controls[-1] + half + 1e-9)
    bad = np.flatnonzero((gap > half + 1e-9) & ~away)
    if bad.size:
        k = int(bad[0])
        raise FloorlocError(f"controls: no command within half a frame of frame {k} (t = {t_frames[k]:.6g} s)")
    out = np.asarray(controls, dtype=float)[best]
    out[away] = np.nan
    return out


def run(
    estimator, t: np.ndarray, frames: np.ndarray, controls: np.ndarray | None, before: Callable | None = None
) -> Iterator[Estimate]:
    """Step an estimator through frames (T, S) at times t (T,), yielding one Estimate per frame;
    before(k, control), if given, is called before frame k's step."""
    dts = frame_intervals(t)
    for k in range(len(t)):
        u = None if controls is None else controls[k]
        if before is not None:
            before(k, u)
        yield estimator.step(u, frames[k], float(dts[k]))


def localize(
    floor: Floor,
    t: np.ndarray,
    frames: np.ndarray,
    controls: np.ndarray | None = None,
    method: str = "pf",
    seed: int = 0,
    options: Options = Options(),
    progress: Callable[[int], None] | None = None,
    snapshot_frames: tuple[int, ...] = (),
    check_floor: bool = True,
    sample_times: np.ndarray | None = None,
) -> Trajectory:
    """Localize over a whole recording.

    t (T,) [s]; frames (T, S) in config sensor order [N or Pa]; controls (T, 2)
    [m/s, rad/s] per frame or None (no-controls mode); seed for the filter's
    own numpy Generator.  progress(k) is called after each frame.

    snapshot_frames: for a particle filter, the frames whose particles
    (after that frame's update, resampling included) are kept in
    ``Trajectory.snapshots``; the key ``START`` (-1) keeps the cloud the
    filter starts from (the initializer's draw, before frame 0 weighs it).
    The paper's filter resamples at frame 0, so its frame-0 snapshot is
    already collapsed; only ``START`` shows its uniform start.
    check_floor: OffFloorError before the run if most frames cannot carry the
    robot (``check_load``), or once every estimate of the first second is off
    the floor (``FloorWatch``); each pose's ``on_floor`` flag is kept either way.
    sample_times (T, S) [s, t's clock]: when each reading was converted (a recording's ``t_<id>``
    columns): the filters read each channel at its own time (``filters.asynchronous``) and ``latency``
    is not applied; None: every reading at its frame's time, less ``latency``.
    """
    if len(t) == 0:
        raise FloorlocError("the recording has no frames")
    if options.initial_pose is not None:
        floor.check_pose(options.initial_pose)
    rng = np.random.default_rng(seed)
    est = make_estimator(method, floor, options, controls is not None, rng)
    if check_floor:
        check_load(floor, frames)
    watch = FloorWatch(floor) if check_floor else None
    flags = np.zeros(len(t), dtype=bool)
    poses = np.empty((len(t), 3))
    cov = np.empty((len(t), 3, 3))
    relocalized = np.zeros(len(t), dtype=bool)
    snapshots = {}
    latency = options.latency if options.latency is not None else floor.cfg.filter.latency
    motion = getattr(est, "motion", None)
    before = None
    holder = est  # where the floor's model sits: the estimator, or a bias state around it (filters.bias)
    if getattr(getattr(est, "measurement", None), "begin_frame", None) is not None:
        holder = est.measurement
    if sample_times is not None and isinstance(getattr(holder, "measurement", None), FloorMeasurement):
        from floorloc.filters.asynchronous import AsynchronousMeasurement, frame_offsets

        offsets = frame_offsets(t, sample_times)
        holder.measurement = asynchronous = AsynchronousMeasurement(holder.measurement, est.motion)
        latency = 0.0  # the estimate is at the frame's time: each channel was read at its own

        dts = frame_intervals(t)

        def before(k, u):  # a particle filter's particles before the step: each one's previous state
            asynchronous.set_frame(offsets[k], u, getattr(est, "particles", None) if k else None, float(dts[k]))

    start = None
    if START in snapshot_frames and getattr(est, "initializer", None) is not None:
        est.initializer = start = _FirstDraw(est.initializer)
    for k, e in enumerate(run(est, t, frames, controls, before)):
        mean = e.mean
        if latency and motion is not None:
            # The readings show the robot `latency` ago: report where it is at the frame's time,
            # moved on by the command of the interval that ends at this frame (row k).
            u = None if controls is None else controls[k]
            mean = motion.mean(mean[None], u, latency)[0]
        poses[k], cov[k], relocalized[k] = mean[:3], e.cov[:3, :3], e.relocalized
        if k == 0 and start is not None and start.cloud is not None:
            snapshots[START] = _thin(start.cloud)
        flags[k] = watch(float(t[k]), poses[k]) if watch else on_floor(floor, poses[k])
        if k in snapshot_frames and getattr(est, "particles", None) is not None:
            snapshots[k] = _thin(est.particles)
        if progress:
            progress(k)
    if watch:
        watch.close()
    return Trajectory(np.asarray(t, dtype=float), poses, cov, relocalized, method, snapshots, flags)


def _thin(particles: np.ndarray, most: int = 3000) -> np.ndarray:
    """A copy of every j-th particle (N, D), j chosen so that about ``most`` remain."""
    return particles[:: max(1, len(particles) // most)].copy()


class _FirstDraw:
    """An initializer that keeps a copy of the first cloud it draws (the filter's start); all else forwarded."""

    def __init__(self, initializer):
        self.initializer = initializer
        self.cloud: np.ndarray | None = None

    def sample(self, n: int, z, rng: np.random.Generator):
        x, log_correction = self.initializer.sample(n, z, rng)
        if self.cloud is None:
            self.cloud = x.copy()
        return x, log_correction

    def __getattr__(self, name):
        if name == "initializer":  # not set yet (a copy being built): no recursion
            raise AttributeError(name)
        return getattr(self.initializer, name)
