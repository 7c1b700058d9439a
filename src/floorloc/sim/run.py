"""A synthetic recording: the config's robot tracking a reference trajectory on the floor, and what the sensors read."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.hx711 import HX711Model
from floorloc.sim.controller import Kidnap, follow_reference
from floorloc.sim.sensors import check_on_plate, hx711_readings, white_readings
from floorloc.sim.trajectories import (
    DEFAULT_MARGIN,
    DEFAULT_RATE,
    DEFAULT_SPEED,
    reference_trajectory,
    safe_box,
    wrapped_poses,
)


@dataclass(frozen=True)
class Run:
    """A synthetic recording; the arrays are read-only.

    t: (T,) [s].
    truth: (T, 3) [m, m, rad], θ in (−π, π].
    controls: (T, 2) [m/s, rad/s]; row k drove frame k−1 to k (row 0 is (0, 0), unused).
    readings: (T, S) [N or Pa] in ``sensor_ids`` order.
    reference: (T, 3) the planned poses.
    kidnap_time: [s] the first frame at the new place, or None.
    trajectory: its kind.
    sample_times: (T, S) [s] when each reading was converted (realistic HX711 runs), or None (white noise:
        every reading at its frame's time).
    """

    t: np.ndarray
    truth: np.ndarray
    controls: np.ndarray
    readings: np.ndarray
    sensor_ids: tuple[str, ...]
    reference: np.ndarray
    kidnap_time: float | None
    trajectory: str = ""
    sample_times: np.ndarray | None = None


def check_simulation(cfg, realistic: bool, hx711) -> None:
    """FloorlocError (one line) where a config cannot be simulated as asked: no [motion], an HX711 model
    without realistic readings, realistic readings of a stress sensor."""
    if cfg.motion is None:
        raise FloorlocError("config has no [motion] section: the simulator needs velocity_noise and yaw_rate_noise")
    if hx711 is not None and not realistic:
        raise FloorlocError("an HX711 model is only used with realistic=True")
    if realistic and any(s.kind != "load_cell" for s in cfg.sensors):
        stress = next(s.id for s in cfg.sensors if s.kind != "load_cell")
        raise FloorlocError(f"realistic readings model load cells on HX711s; sensor {stress!r} is a stress sensor")


def simulate(
    floor: Floor,
    trajectory: str,
    duration: float,
    rate: float = DEFAULT_RATE,
    *,
    rng: np.random.Generator,
    realistic: bool = False,
    hx711: HX711Model | None = None,
    kidnap_time: float | None = None,
    kidnap_distance: float = 0.3,
    waypoints: str | os.PathLike | np.ndarray | None = None,
    speed: float = DEFAULT_SPEED,
    margin: float = DEFAULT_MARGIN,
) -> Run:
    """A synthetic recording of the config's robot tracking ``trajectory`` on ``floor``.

    duration: [s].
    rate: frame rate [Hz].
    rng: every random draw (the same seed gives the same Run).
    realistic: HX711 sampling and errors (``hx711``, default ``HX711Model()``) instead of white noise.
    kidnap_time: [s] in (0, duration]: at the first frame at or after it the robot is carried ``kidnap_distance``
        [m] in a random direction that keeps it in the safe box, heading unchanged.
    waypoints, speed, margin: as for ``reference_trajectory``.

    The truth follows eqs 18-20 with the config's [motion] noise, its commands from ``follow_reference``.
    """
    cfg = floor.cfg
    check_simulation(cfg, realistic, hx711)
    ref = reference_trajectory(trajectory, cfg, duration, rate, waypoints=waypoints, speed=speed, margin=margin)
    if speed > cfg.motion.max_speed:
        raise FloorlocError(f"speed {speed:g} m/s is above the robot's [motion] max_speed {cfg.motion.max_speed:g} m/s")
    t, dt = ref.t, 1.0 / rate
    kidnap = None
    if kidnap_time is not None:
        if not (0 < kidnap_time <= t[-1]):
            raise FloorlocError(f"kidnap_time must be in (0, {t[-1]:g}] s (got {kidnap_time:g})")
        if not (math.isfinite(kidnap_distance) and kidnap_distance > 0):
            raise FloorlocError(f"kidnap_distance must be > 0 m (got {kidnap_distance:g})")
        frame = int(np.searchsorted(t, kidnap_time, side="left"))
        kidnap = Kidnap(frame, kidnap_distance, safe_box(cfg, margin))

    noise = rng.standard_normal((len(t), 3)) * np.array(
        [cfg.motion.velocity_noise, cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise]
    )
    truth, arrive, controls = follow_reference(
        ref,
        noise,
        dt,
        speed,
        max_speed=cfg.motion.max_speed,
        max_yaw_rate=cfg.motion.max_yaw_rate,
        rng=rng,
        kidnap=kidnap,
    )

    true_readings = floor.pose_readings(wrapped_poses(truth))
    check_on_plate(floor, t, truth, true_readings)
    sample_times = None
    if realistic:
        readings, sample_times = hx711_readings(floor, t, truth, arrive, hx711 or HX711Model(), rng)
        sample_times.setflags(write=False)
    else:
        readings = white_readings(true_readings, floor.noise_std, rng)
    arrays = [t, wrapped_poses(truth), controls, readings, ref.poses]
    for a in arrays:
        a.setflags(write=False)
    return Run(
        *arrays[:4],
        sensor_ids=tuple(floor.sensor_ids),
        reference=arrays[4],
        kidnap_time=float(t[kidnap.frame]) if kidnap is not None else None,
        trajectory=trajectory,
        sample_times=sample_times,
    )
