"""The floor a simulated board's cells stand under: its robot, and the robot's true pose as a TUM file.

``Scene`` is a robot that drives a simulated run (looping; the run's readings carry their own noise), stands
still at a pose, or is not on the floor (then the readings are the floor's white noise); ``newtons(t)`` is
what every sensor reads, ``pose(t)`` the robot's true pose.  ``TruthLog`` appends that pose to a TUM file as
a ``FakeBoard`` makes its frames, stamped with each frame's ``unix_time`` (see ``pty``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.hx711 import CONVERSION_CENTRE, FRAME_PERIOD

#: What the robot of a Scene does.
ROBOT_MODES = ("drive", "still", "none")


class Scene:
    """The floor's loads besides placed masses: the config's robot driving a run, standing still, or absent.

    floor: a ``floorloc.floor.Floor``.
    run: a simulated run (``floorloc.sim.Run``: ``.t`` (T,) [s], ``.truth`` (T, 3) [m, m, rad], ``.readings``
        (T, S) [N] with their noise) that the robot drives, looping; None: it cannot drive.
    robot: "drive", "still" or "none", what it does from t = 0.
    still_pose: (3,) [m, m, rad] where "still" parks it (default: its origin at the plate's centre, heading 0).
    rng: the white noise (the floor's sensors' ``noise_std``) of readings while it does not drive.

    ``newtons(t)`` (also ``scene(t)``) -> (S,) [N]; ``pose(t)`` -> (3,) or None while it is off the floor.
    Times t [s] are the board's world clock; they must not go back.
    """

    def __init__(self, floor, run=None, *, robot: str = "drive", still_pose=None, rng: np.random.Generator):
        self.floor = floor
        self.run = run
        self._rng = rng
        self._noise = floor.noise_std
        n = len(floor.cfg.sensors)
        if run is not None:
            t = np.asarray(run.t, dtype=float)
            if np.asarray(run.readings).shape != (len(t), n) or len(t) == 0:
                raise FloorlocError(f"the run's readings must be ({len(t)}, {n}) (got {np.shape(run.readings)})")
            self._span = t[-1] - t[0] + (t[-1] - t[-2] if len(t) > 1 else FRAME_PERIOD)
        lx, ly = floor.cfg.extent
        self.still_pose = np.array([lx / 2, ly / 2, 0.0] if still_pose is None else still_pose, dtype=float)
        self.mode = "none"
        self._pose: np.ndarray | None = None
        self._still_readings = np.zeros(n)
        self._zeros = np.zeros(n)
        self._drive_start = 0.0
        self._value_times: np.ndarray | None = None  # (T, S): the time each of the run's readings stands for
        self.set_robot(robot, 0.0)

    def set_robot(self, mode: str, t: float, pose=None) -> None:
        """From time t [s]: "drive" (the run from its start), "still" at ``pose`` (default: where it stands,
        else ``still_pose``), or "none"."""
        if mode not in ROBOT_MODES:
            raise FloorlocError(f"robot mode must be one of {', '.join(ROBOT_MODES)} (got {mode!r})")
        if mode == "drive":
            if self.run is None:
                raise FloorlocError("the robot cannot drive: no simulated run (the config needs [robot] and [motion])")
            self._drive_start = float(t)
        elif mode == "still":
            if pose is None:
                pose = self.pose(t)
                pose = self.still_pose if pose is None else pose
            pose = np.array(pose, dtype=float)
            self.floor.check_pose(pose)
            self._pose = pose
            self._still_readings = self.floor.pose_readings(pose[None])[0]
        self.mode = mode

    def _row(self, t: float) -> int:
        run_t = np.asarray(self.run.t)
        run_time = run_t[0] + (t - self._drive_start) % self._span
        k = int(np.searchsorted(run_t, run_time + 1e-9, side="right")) - 1  # a frame at a sample's time gets it
        return min(max(k, 0), len(run_t) - 1)

    def newtons(self, t: float) -> np.ndarray:
        """Every sensor's reading (S,) [N] at time t [s]."""
        if self.mode == "drive":
            return np.asarray(self.run.readings[self._row(t)], dtype=float)
        base = self._still_readings if self.mode == "still" else self._zeros
        return base + self._rng.standard_normal(len(base)) * self._noise

    __call__ = newtons

    def readings_at(self, times: np.ndarray) -> np.ndarray:
        """(S,) [N]: sensor c's reading at its own time times[c] [s] (each HX711 channel converting on its own
        clock).  Driving, the run's readings interpolated linearly between the times they stand for (a
        realistic run's sample times less ``CONVERSION_CENTRE``, else its frame times), looping as ``newtons``
        does and its first reading before the drive began; otherwise ``newtons`` at the latest of the times."""
        times = np.asarray(times, dtype=float)
        if self.mode != "drive":
            return self.newtons(float(times.max()))
        run_t = np.asarray(self.run.t, dtype=float)
        if self._value_times is None:
            st = getattr(self.run, "sample_times", None)
            readings = np.asarray(self.run.readings, dtype=float)
            stood = np.broadcast_to(run_t[:, None], readings.shape) if st is None else st - CONVERSION_CENTRE
            self._value_times = np.ascontiguousarray(stood, dtype=float)
        run_time = run_t[0] + np.maximum(times - self._drive_start, 0.0) % self._span
        readings = self.run.readings
        return np.array(
            [np.interp(run_time[c], self._value_times[:, c], readings[:, c]) for c in range(len(times))], dtype=float
        )

    @property
    def sensor_ids(self) -> list[str]:
        """The floor's sensors, in the order of ``newtons``: a board's channels."""
        return list(self.floor.cfg.sensor_ids)

    def pose(self, t: float) -> np.ndarray | None:
        """The robot's true pose (3,) [m, m, rad] at time t [s]; None while it is off the floor."""
        if self.mode == "drive":
            return np.asarray(self.run.truth[self._row(t)], dtype=float)
        if self.mode == "still":
            return self._pose.copy()
        return None


class TruthLog:
    """The robot's true pose, appended to a TUM file as a board makes its frames (``FakeBoard(on_frame=...)``).

    path: the TUM file (appended to; a header when it is new or empty); scene: the ``Scene`` whose robot it
    follows.  One line per frame while the robot is on the floor, flushed at once, at the frame's
    ``unix_time`` [s since the epoch].  Use as a context manager, or ``close()`` it.
    """

    def __init__(self, path: str | os.PathLike, scene: Scene):
        from floorloc.io.files import open_append
        from floorloc.io.recordings import TUM_HEADER

        self.path, self.scene = Path(path), scene
        self._file = open_append(self.path)  # a last line cut short (a full disk) is dropped first
        if not self._file.regular or self._file.size == 0:
            self._file.write(TUM_HEADER)
        self.lines = 0

    def __call__(self, t: float, unix: float) -> None:
        """Write the pose at board time t [s] stamped ``unix`` [s since the epoch]."""
        from floorloc.io.recordings import tum_line  # the one TUM formatter

        pose = self.scene.pose(t)
        if pose is None or self._file.closed:
            return
        self._file.write(tum_line(unix, pose))
        self._file.flush()
        self.lines += 1

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> TruthLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
