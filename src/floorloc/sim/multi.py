"""Several robots on one floor: each tracks its own reference trajectory, carries what its payload steps say,
and the sensors read the sum of every robot's contribution.

Readings are linear in the loads, and a robot's wheel loads are linear in its total mass (the payload sits at
its centre of mass), so robot k adds m_k(t) * field.pose_readings(pose_k(t), wheels_k, unit_loads_k) to
every sensor: the same kernel the filters evaluate, once per robot.

A robot may be put down on the floor late and lifted off early (``present``): outside that window it adds
nothing to the readings and its files hold no rows (it still follows its path, carried above the floor).

Robots are solid: two footprints on the floor may never overlap.  A footprint is the convex hull of the robot's wheels
(the body may be larger; a clearance is the trajectory's business).  Start poses that overlap are refused
before anything is simulated, paths that ever overlap after the motion is drawn, before anything is written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from floorloc.config import FloorConfig, Robot
from floorloc.errors import FloorlocError, quote
from floorloc.floor import Floor
from floorloc.hx711 import HX711Model, hx711_frames
from floorloc.robot import NamedRobot, wheel_positions
from floorloc.sim.controller import follow_reference
from floorloc.sim.sensors import _pose_interpolator, white_readings
from floorloc.sim.trajectories import DEFAULT_MARGIN, DEFAULT_RATE, DEFAULT_SPEED, reference_trajectory, wrapped_poses

#: A robot's trajectory: (kind, waypoints) as for ``reference_trajectory`` (waypoints None, a file or (N, 2) [m]).
TrajectorySpec = tuple[str, "str | os.PathLike | np.ndarray | None"]


@dataclass(frozen=True)
class RobotRun:
    """One robot's part of a run; the arrays are read-only.

    truth (T, 3) [m, m, rad], θ in (−π, π]; controls (T, 2) [m/s, rad/s] (row k drove frame k−1 to k);
    mass (T,) [kg], the true total (base plus payload); reference (T, 3) the planned poses;
    payload_times: the times [s] of its payload steps; trajectory: its kind;
    present (T,) bool: the frames it is on the floor (all of them unless put down late or lifted off early).
    """

    truth: np.ndarray
    controls: np.ndarray
    mass: np.ndarray
    reference: np.ndarray
    payload_times: tuple[float, ...]
    trajectory: str
    present: np.ndarray


@dataclass(frozen=True)
class MultiRun:
    """A synthetic recording of several robots: t (T,) [s]; readings (T, S) [N or Pa] in ``sensor_ids``
    order, the sum of every robot's contribution plus the sensor noise; robots: id -> RobotRun, in the
    config's order."""

    t: np.ndarray
    readings: np.ndarray
    sensor_ids: tuple[str, ...]
    robots: dict[str, RobotRun]


def simulate_many(
    floor: Floor,
    trajectories: Mapping[str, TrajectorySpec],
    duration: float,
    rate: float = DEFAULT_RATE,
    *,
    rng: np.random.Generator,
    payloads: Mapping[str, Sequence[tuple[float, float]]] | None = None,
    present: Mapping[str, tuple[float | None, float | None]] | None = None,
    realistic: bool = False,
    hx711: HX711Model | None = None,
    speed: float = DEFAULT_SPEED,
    margin: float = DEFAULT_MARGIN,
) -> MultiRun:
    """A synthetic recording of every robot of ``floor`` (``Floor.robots``) tracking its trajectory.

    trajectories: robot id -> (kind, waypoints), one for every robot.
    duration [s], rate [Hz], speed [m/s], margin [m]: as for ``sim.simulate``, the same for every robot.
    rng: every random draw (the robots' motion noise in config order, then the sensors').
    payloads: robot id -> steps ((t [s], extra mass [kg]), ...), t increasing in [0, duration]: from t on the
        robot carries that extra mass (0 puts it down); before its first step it carries none.  Only a robot
        with a payload range, and within it.
    present: robot id -> (put down [s] or None: from the start, lifted off [s] or None: to the end); on the
        floor for t_on <= t < t_off, 0 <= t_on < t_off <= duration.  A robot not named is there throughout.
    realistic: HX711 sampling and errors (``hx711``, default ``HX711Model()``) instead of white noise.

    FloorlocError (one line) for an id that is no robot, a robot without a trajectory, a payload step out of
    order or out of range, start poses or paths whose footprints overlap, a wheel off the floor.
    """
    cfg = floor.cfg
    if cfg.motion is None:
        raise FloorlocError("config has no [motion] section: the simulator needs velocity_noise and yaw_rate_noise")
    if hx711 is not None and not realistic:
        raise FloorlocError("an HX711 model is only used with realistic=True")
    if realistic and any(s.kind != "load_cell" for s in cfg.sensors):
        stress = next(s.id for s in cfg.sensors if s.kind != "load_cell")
        raise FloorlocError(f"realistic readings model load cells on HX711s; sensor {stress!r} is a stress sensor")
    if speed > cfg.motion.max_speed:
        raise FloorlocError(f"speed {speed:g} m/s is above the robot's [motion] max_speed {cfg.motion.max_speed:g} m/s")
    robots = floor.robots
    ids = [r.id for r in robots]
    _check_ids(ids, trajectories, "trajectory", every=True)
    payloads = dict(payloads or {})
    _check_ids(ids, payloads, "payload", every=False)
    for r in robots:
        _check_steps(r, payloads.get(r.id, ()), duration)
    present = dict(present or {})
    _check_ids(ids, present, "present", every=False)
    windows = {r.id: _window(r.id, present.get(r.id, (None, None)), duration) for r in robots}

    refs = {}
    for r, source in zip(robots, _robot_configs(cfg)):
        kind, waypoints = trajectories[r.id]
        one = cfg.model_copy(update={"robot": source, "robots": None})  # the trajectory sized to this robot
        try:
            refs[r.id] = reference_trajectory(
                kind, one, duration, rate, waypoints=waypoints, speed=speed, margin=margin
            )
        except FloorlocError as exc:
            raise type(exc)(f"robot {quote(r.id)}: {exc}") from None
    t = refs[ids[0]].t
    on = {rid: (t >= lo) & (t < hi) for rid, (lo, hi) in windows.items()}
    if not all(mask.any() for mask in on.values()):
        rid = next(i for i, mask in on.items() if not mask.any())
        raise FloorlocError(f"present of {quote(rid)}: the window holds no frame at {rate:g} Hz")
    # The robots on the floor from the start, before any motion is drawn (one put down later: the paths' check).
    starts = {rid: ref.poses[:1] for rid, ref in refs.items()}
    check_footprints(robots, starts, t[:1], "start poses", present={rid: mask[:1] for rid, mask in on.items()})

    dt = 1.0 / rate
    motion = cfg.motion
    scale = np.array([motion.velocity_noise, motion.velocity_noise, motion.yaw_rate_noise])
    truth, arrive, controls = {}, {}, {}
    for r in robots:
        noise = rng.standard_normal((len(t), 3)) * scale
        truth[r.id], arrive[r.id], controls[r.id] = follow_reference(
            refs[r.id], noise, dt, speed, max_speed=motion.max_speed, max_yaw_rate=motion.max_yaw_rate, rng=rng
        )
    check_footprints(robots, {i: wrapped_poses(p) for i, p in truth.items()}, t, "paths", present=on)

    steps = {r.id: tuple(payloads.get(r.id, ())) for r in robots}
    mass = {r.id: total_mass(r, steps[r.id], t) for r in robots}
    true_readings = np.zeros((len(t), len(floor.sensor_ids)))  # also the check that every wheel is on the floor
    for r in robots:
        k = on[r.id]
        true_readings[k] += robot_readings(floor, r, t[k], wrapped_poses(truth[r.id][k]), mass[r.id][k])
    if realistic:
        readings = _hx711_readings(floor, robots, t, truth, arrive, steps, windows, hx711 or HX711Model(), rng)
    else:
        readings = white_readings(true_readings, floor.noise_std, rng)
    runs = {}
    for r in robots:
        arrays = [wrapped_poses(truth[r.id]), controls[r.id], mass[r.id], refs[r.id].poses, on[r.id]]
        for a in arrays:
            a.setflags(write=False)
        runs[r.id] = RobotRun(*arrays[:4], tuple(float(s[0]) for s in steps[r.id]), trajectories[r.id][0], arrays[4])
    for a in (t, readings):
        a.setflags(write=False)
    return MultiRun(t, readings, tuple(floor.sensor_ids), runs)


def robot_readings(floor: Floor, robot: NamedRobot, t: np.ndarray, poses: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """One robot's contribution (T, S) [N or Pa] to every sensor: poses (T, 3) [m, m, rad], total mass (T,) [kg].

    FloorlocError naming the robot, the time and the wheel when a wheel is off the floor.
    """
    unit = floor.field.pose_readings(poses, robot.wheels, robot.unit_loads)
    bad = np.flatnonzero(np.isnan(unit).any(axis=1))
    if bad.size:
        k = int(bad[0])
        lx, ly = floor.cfg.extent
        at = wheel_positions(poses[k], robot.wheels)[0]
        off = [w for w, (x, y) in enumerate(at) if not (0.0 <= x <= lx and 0.0 <= y <= ly)]
        w = off[0] if off else 0
        raise FloorlocError(
            f"the simulated robot {quote(robot.id)} left the plate at t = {t[k]:.3f} s: its wheels[{w}] is at "
            f"({at[w, 0]:.4g}, {at[w, 1]:.4g}), off [0, {lx:g}] x [0, {ly:g}]"
        )
    return unit * np.asarray(mass, dtype=float)[:, None]


def total_mass(robot: NamedRobot, steps: Sequence[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    """(N,) [kg]: the robot's base mass plus the extra mass of its latest payload step at or before each time
    t (N,) [s] (none before its first step)."""
    t = np.asarray(t, dtype=float)
    if not steps:
        return np.full(t.shape, robot.mass)
    times = np.array([s[0] for s in steps], dtype=float)
    extra = np.concatenate([[0.0], [s[1] for s in steps]])
    return robot.mass + extra[np.searchsorted(times, t, side="right")]


def footprint(wheels: np.ndarray) -> np.ndarray:
    """(H, 2) [m]: the convex hull of the wheels (W, 2) in the body frame, counter-clockwise (Andrew's chain)."""
    pts = sorted(map(tuple, np.asarray(wheels, dtype=float).reshape(-1, 2)))

    def half(points):
        out: list[tuple[float, float]] = []
        for p in points:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def footprints_overlap(poses_a: np.ndarray, hull_a: np.ndarray, poses_b: np.ndarray, hull_b: np.ndarray) -> np.ndarray:
    """(T,) bool: whether two robots' footprints (convex hulls (H, 2) in their body frames) at poses (T, 3)
    overlap or touch, by the separating axis theorem (two convex polygons are apart if and only if one of
    their edge normals separates their projections)."""
    pa, pb = np.atleast_2d(poses_a), np.atleast_2d(poses_b)
    reach = np.hypot(*hull_a.T).max() + np.hypot(*hull_b.T).max()
    out = np.zeros(len(pa), dtype=bool)
    near = np.flatnonzero(np.hypot(*(pa[:, :2] - pb[:, :2]).T) <= reach)  # farther apart: certainly separate
    if near.size == 0:
        return out
    a, b = wheel_positions(pa[near], hull_a), wheel_positions(pb[near], hull_b)  # (N, H, 2)
    apart = np.zeros(len(near), dtype=bool)
    for poly in (a, b):
        edge = np.roll(poly, -1, axis=1) - poly
        normal = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)  # (N, H, 2)
        on_a, on_b = np.einsum("nkd,nhd->nkh", normal, a), np.einsum("nkd,nhd->nkh", normal, b)
        apart |= ((on_a.max(axis=2) < on_b.min(axis=2)) | (on_b.max(axis=2) < on_a.min(axis=2))).any(axis=1)
    out[near] = ~apart
    return out


def check_footprints(
    robots: Sequence[NamedRobot],
    poses: Mapping[str, np.ndarray],
    t: np.ndarray,
    what: str,
    present: Mapping[str, np.ndarray] | None = None,
) -> None:
    """FloorlocError (one line) naming the first two robots whose footprints (convex hulls of their wheels)
    overlap at any of the times t (T,) [s] at which both are on the floor (present: id -> (T,) bool, default
    always); poses: id -> (T, 3) [m, m, rad]; ``what`` names the poses."""
    hulls = {r.id: footprint(r.wheels) for r in robots}
    for i, a in enumerate(robots):
        for b in robots[i + 1 :]:
            hit = footprints_overlap(poses[a.id], hulls[a.id], poses[b.id], hulls[b.id])
            if present is not None:
                hit &= present[a.id] & present[b.id]
            hit = np.flatnonzero(hit)
            if hit.size:
                k = int(hit[0])
                pa, pb = poses[a.id][k], poses[b.id][k]
                when = "" if len(t) == 1 else f" at t = {t[k]:.3f} s"
                raise FloorlocError(
                    f"robots {quote(a.id)} and {quote(b.id)}: {what} overlap{when} (footprints: the convex hulls of "
                    f"their wheels; at ({pa[0]:.3g}, {pa[1]:.3g}) and ({pb[0]:.3g}, {pb[1]:.3g}) m)"
                )


def _robot_configs(cfg: FloorConfig) -> list[Robot]:
    return list(cfg.robots) if cfg.robots is not None else [cfg.robot]


def _check_ids(ids: Sequence[str], given: Mapping[str, object], what: str, every: bool) -> None:
    names = ", ".join(ids)
    for key in given:
        if key not in ids:
            raise FloorlocError(f"{what} for {quote(key)}: no such robot in the config (robots: {names})")
    if every:
        missing = [i for i in ids if i not in given]
        if missing:
            raise FloorlocError(f"no {what} for robot {quote(missing[0])} (every robot needs one; robots: {names})")


def _check_steps(robot: NamedRobot, steps: Sequence[tuple[float, float]], duration: float) -> None:
    who = f"payload of {quote(robot.id)}"
    if steps and robot.payload is None:
        raise FloorlocError(f"{who}: the robot has no payload range in the config (its mass is known)")
    last = -math.inf
    for when, kg in steps:
        if not (math.isfinite(when) and 0.0 <= when <= duration):
            raise FloorlocError(f"{who}: step time {when:g} s is outside the run [0, {duration:g}] s")
        if when <= last:
            raise FloorlocError(f"{who}: step times must increase ({when:g} s after {last:g} s)")
        lo, hi = robot.payload
        if not (math.isfinite(kg) and lo <= kg <= hi):
            raise FloorlocError(f"{who}: {kg:g} kg at {when:g} s is outside its payload range [{lo:g}, {hi:g}] kg")
        last = when


def _hx711_readings(floor, robots, t, truth, arrive, steps, windows, model, rng) -> np.ndarray:
    """Every robot's load through the HX711 boards' unsynchronized conversions (``sim.sensors.hx711_readings``
    for several robots): each conversion reads the sum at its time, each robot's pose interpolated between
    frames, its mass that of its latest payload step, nothing while it is off the floor."""
    poses_at = {r.id: _pose_interpolator(t, truth[r.id], arrive[r.id]) for r in robots}

    def clean(times, channel):
        total = np.zeros(len(times))
        for r in robots:
            lo, hi = windows[r.id]
            k = (times >= lo) & (times < hi)
            if k.any():
                poses = wrapped_poses(poses_at[r.id](times[k]))
                mass = total_mass(r, steps[r.id], times[k])
                total[k] += robot_readings(floor, r, times[k], poses, mass)[:, channel]
        return total

    return hx711_frames(t, clean, floor.noise_std, model, rng)


def _window(rid: str, window, duration: float) -> tuple[float, float]:
    """(put down, lifted off) [s] of ``present``, None ends filled in (-inf, inf); FloorlocError when not
    0 <= t_on < t_off <= duration."""
    lo, hi = window
    lo = -math.inf if lo is None else float(lo)
    hi = math.inf if hi is None else float(hi)
    if (math.isfinite(lo) and not 0.0 <= lo <= duration) or (math.isfinite(hi) and not 0.0 < hi <= duration):
        raise FloorlocError(f"present of {quote(rid)}: times must lie in the run [0, {duration:g}] s")
    if lo >= hi:
        raise FloorlocError(f"present of {quote(rid)}: put down at {lo:g} s is not before lifted off at {hi:g} s")
    return lo, hi
