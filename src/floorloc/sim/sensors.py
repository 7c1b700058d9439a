"""What the simulated sensors read along the true motion: white noise on the exact floor model, or the
HX711 board's unsynchronized conversions (``floorloc.hx711``) of the load between frames."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from floorloc.errors import FloorlocError, OffPlateError
from floorloc.floor import Floor
from floorloc.hx711 import HX711Model, hx711_timed_frames, white_noise


def white_readings(true_readings: np.ndarray, noise_std: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """true_readings (T, S) [N or Pa] plus white Gaussian noise of each sensor's noise_std (S,)."""
    return true_readings + white_noise(noise_std, true_readings.shape, rng)


def hx711_readings(
    floor: Floor,
    t: np.ndarray,
    truth: np.ndarray,
    arrive: np.ndarray,
    model: HX711Model,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Frames (T, S) [N] of the load cells on HX711s, each conversion reading the floor at the pose of its time,
    and their sample times (T, S) [s] (``floorloc.hx711.hx711_timed_frames``).

    t: (T,) [s] frame times.
    truth, arrive: (T, 3) [m, m, rad], headings unwrapped, as ``controller.follow_reference`` gives them.

    Conversions fall between frames: the pose there is linear between the two frames around it (heading
    along the shorter arc, a kidnap a jump at its frame); before the first frame the robot stands at its first pose.
    """
    poses_at = _pose_interpolator(t, truth, arrive)

    def clean(times, channel):
        poses = poses_at(times)
        r = floor.pose_readings(poses)
        if np.isnan(r).any():
            check_on_plate(floor, times, poses, r)
        return r[:, channel]

    return hx711_timed_frames(t, clean, floor.noise_std, model, rng)


def check_on_plate(floor: Floor, t, poses, readings) -> None:
    """FloorlocError at the first of the times t (T,) [s] whose readings (T, S) are not finite, naming the wheel
    off the plate at its pose (T, 3)."""
    bad = np.flatnonzero(np.isnan(readings).any(axis=1))
    if bad.size:
        k = int(bad[0])
        try:
            floor.check_pose(poses[k])
        except OffPlateError as exc:
            raise FloorlocError(f"the simulated robot left the plate at t = {t[k]:.3f} s: {exc}") from None
        raise FloorlocError(f"the simulated readings are not finite at t = {t[k]:.3f} s")


def _pose_interpolator(t, truth, arrive) -> Callable:
    """times (N,) [s] -> poses (N, 3): linear between frame k−1 and where the motion from it ended; the first
    pose before t_0, the last after t_{T−1}."""

    def poses_at(times):
        times = np.asarray(times, dtype=float)
        k = np.clip(np.searchsorted(t, times, side="right"), 1, len(t) - 1)
        alpha = np.clip((times - t[k - 1]) / (t[k] - t[k - 1]), 0.0, 1.0)[:, None]
        start, end = truth[k - 1], arrive[k]
        out = start + alpha * (end - start)  # headings unwrapped: the shorter arc
        before = times < t[0]
        out[before] = truth[0]
        return out

    return poses_at
