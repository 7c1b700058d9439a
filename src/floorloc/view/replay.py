"""A recording played through the localization pipeline frame by frame, in real time or faster, with pause and
seek: what ``floorloc replay`` runs.

``Stepper`` is ``localization.localize``'s loop one frame at a time (the same estimator, seed, intervals and
latency compensation, so a replay's poses are the offline ones); ``Replay`` paces it against the wall clock and
hands every step to its sinks (the view's publisher, an MCAP writer, ...).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.evaluation import frame_intervals
from floorloc.floor import Floor
from floorloc.localization import FloorWatch, Options, check_load, make_estimator
from floorloc.robot import wrap_angle
from floorloc.view.encode import Status

#: A frame published this much later than its time [s] counts as late (the pipeline did not keep up; every
#: frame is still localized and shown, a recording has no newer frame to skip to).
LATE = 0.05


@dataclass
class Step:
    """One frame's result, what every sink gets.

    k: frame index; t [s]; pose (3,) [m, m, rad] (moved on by the latency); cov (3, 3); readings (S,) [N or Pa];
    ess, chi2 (best), relocalized: the estimator's; particles (N, D) or None (not a particle filter); truth (3,) or
    None; on_floor; reset: the first step after a seek or a restart (a trail starts again); counts: raw (S,) or None.
    """

    k: int
    t: float
    pose: np.ndarray
    cov: np.ndarray
    readings: np.ndarray
    ess: float
    chi2: float
    relocalized: bool
    particles: np.ndarray | None
    truth: np.ndarray | None = None
    on_floor: bool = True
    reset: bool = False
    counts: np.ndarray | None = None


Sink = Callable[[Step, Status], None]


class Stepper:
    """``localize``'s pipeline one frame at a time: ``step(control, z, dt) -> (pose (3,), cov (3, 3), Estimate)``."""

    def __init__(self, floor: Floor, method: str, options: Options, seed: int, with_controls: bool):
        self.floor, self.method, self.options, self.with_controls = floor, method, options, with_controls
        self.rng = np.random.default_rng(seed)
        self.est = make_estimator(method, floor, options, with_controls, self.rng)
        self.latency = options.latency if options.latency is not None else floor.cfg.filter.latency
        self.motion = getattr(self.est, "motion", None)
        self._first = True

    def step(self, control, z: np.ndarray, dt: float, offsets: np.ndarray | None = None):
        """offsets (S,) [s]: each channel's sample time less the frame's (``filters.asynchronous.frame_offsets``'
        row), as ``localization.localize`` reads a recording with sample-time columns; the latency then does
        not apply."""
        if offsets is not None:
            from floorloc.filters.asynchronous import prepare

            if prepare(self.est, offsets, control, dt) and self._first:  # as localize: no states before frame 0
                self.est.measurement.set_frame(offsets, control, None, dt)
        self._first = False
        e = self.est.step(control, z, dt)
        mean = e.mean
        if self.latency and self.motion is not None and offsets is None:
            mean = self.motion.mean(mean[None], control, self.latency)[0]
        return mean[:3].copy(), np.asarray(e.cov)[:3, :3].copy(), e

    @property
    def particles(self) -> np.ndarray | None:
        return getattr(self.est, "particles", None)


def truth_at(t_truth: np.ndarray, poses: np.ndarray, t: np.ndarray, tolerance: float) -> list[np.ndarray | None]:
    """The ground truth (3,) [m, m, rad] at each time t (T,) [s], linearly interpolated (the heading on the circle),
    None where no truth pose lies within ``tolerance`` [s]."""
    unwrapped = np.unwrap(poses[:, 2])
    x, y = np.interp(t, t_truth, poses[:, 0]), np.interp(t, t_truth, poses[:, 1])
    th = wrap_angle(np.interp(t, t_truth, unwrapped))
    idx = np.clip(np.searchsorted(t_truth, t), 1, max(1, len(t_truth) - 1))
    gap = np.minimum(np.abs(t_truth[idx - 1] - t), np.abs(t_truth[np.minimum(idx, len(t_truth) - 1)] - t))
    return [np.array([x[k], y[k], th[k]]) if gap[k] <= tolerance else None for k in range(len(t))]


class Replay:
    """Play frames (T, S) at times t (T,) [s] (with controls (T, 2) or None, truth per frame or None) through a
    ``Stepper`` and its sinks.

    speed: times real time (None: as fast as the pipeline goes); ``command(dict)`` (thread-safe) pauses, plays
    or seeks ({"cmd": "seek", "t": s from the start}); ``stop()`` ends ``run`` at the next frame.
    """

    def __init__(
        self,
        floor: Floor,
        t: np.ndarray,
        readings: np.ndarray,
        controls: np.ndarray | None,
        method: str = "pf",
        options: Options | None = None,
        seed: int = 0,
        speed: float | None = 1.0,
        truth: Sequence[np.ndarray | None] | None = None,
        sinks: Sequence[Sink] = (),
        sample_times: np.ndarray | None = None,
    ):
        if len(t) == 0:
            raise FloorlocError("the recording has no frames")
        check_load(floor, readings)
        self.floor, self.t, self.readings, self.controls = floor, np.asarray(t, float), readings, controls
        self.method, self.options, self.seed, self.speed = method, options or Options(), seed, speed
        self.truth = truth
        self.sinks = list(sinks)
        self.dts = frame_intervals(self.t)
        self.offsets = None  # (T, S) [s]: each channel's sample time less its frame's, where the recording has them
        if sample_times is not None:
            from floorloc.filters.asynchronous import frame_offsets

            self.offsets = frame_offsets(self.t, sample_times)
        self.status = Status(mode="replay")
        self._commands: queue.Queue = queue.Queue()
        self._stopped = threading.Event()
        self.paused = False
        self.published = 0
        self.ended = False  # the last frame was played (a run cut short before it has not)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def command(self, cmd: dict) -> None:
        self._commands.put(cmd)

    def stop(self) -> None:
        self._stopped.set()
        self._commands.put({"cmd": "stop"})

    def run(self, hold_at_end: bool = False) -> int:
        """Play to the end (then, if hold_at_end, wait for a seek or ``stop()``); -> frames published."""
        k, stepper, watch = 0, self._stepper(), FloorWatch(self.floor)
        reset, show_one = True, False
        clock = self._clock(0)
        rate_times: list[float] = []
        while not self._stopped.is_set():
            target = None
            for cmd in self._take_commands(block=self.paused or k >= len(self.t)):
                if cmd["cmd"] == "pause":
                    self.paused = True
                elif cmd["cmd"] == "play" and self.paused:
                    self.paused, clock = False, self._clock(min(k, len(self.t) - 1))
                elif cmd["cmd"] == "seek":
                    target = float(cmd["t"])
            if self._stopped.is_set():
                break
            if target is not None:  # the pipeline again from the start, unpublished, up to the frame before
                k, stepper, watch = self._index(target), self._stepper(), FloorWatch(self.floor)
                for j in range(k):
                    pose, _, _ = stepper.step(self._u(j), self.readings[j], float(self.dts[j]), self._offsets(j))
                    watch(float(self.t[j]), pose)
                reset, clock, show_one = True, self._clock(k), self.paused  # paused: show where it moved to
            if k >= len(self.t):
                if not hold_at_end:
                    break
                continue
            if self.paused and not show_one:
                continue
            self._wait(clock, k)
            pose, cov, e = stepper.step(self._u(k), self.readings[k], float(self.dts[k]), self._offsets(k))
            flag = watch(float(self.t[k]), pose)
            now = time.monotonic()
            if self.speed is not None and now - clock(k) > LATE:
                self.status.extra["late"] = self.status.extra.get("late", 0) + 1
            rate_times = [s for s in rate_times if now - s < 1.0] + [now]
            self.status.rate = (len(rate_times) - 1) / max(now - rate_times[0], 1e-3) if len(rate_times) > 1 else 0.0
            self.status.relocalizations += bool(e.relocalized)
            self.status.mode = "paused" if self.paused else "replay"
            step = Step(
                k,
                float(self.t[k]),
                pose,
                cov,
                self.readings[k],
                float(e.ess),
                float(e.chi2),
                bool(e.relocalized),
                stepper.particles,
                None if self.truth is None else self.truth[k],
                flag,
                reset,
            )
            for sink in self.sinks:
                sink(step, self.status)
            self.published += 1
            reset, show_one = False, False
            k += 1
            self.ended |= k >= len(self.t)
        watch.close()
        return self.published

    # ------------------------------------------------------------------ internals

    def _stepper(self) -> Stepper:
        return Stepper(self.floor, self.method, self.options, self.seed, self.controls is not None)

    def _offsets(self, k: int) -> np.ndarray | None:
        return None if self.offsets is None else self.offsets[k]

    def _u(self, k: int):
        return None if self.controls is None else self.controls[k]

    def _index(self, offset: float) -> int:
        """The first frame at or after ``offset`` s from the start (clipped to the recording)."""
        return int(np.clip(np.searchsorted(self.t, self.t[0] + offset), 0, len(self.t) - 1))

    def _clock(self, k0: int):
        """Wall time (monotonic) at which frame k is due, the replay (re)started at frame k0 now."""
        start, t0 = time.monotonic(), self.t[k0]
        speed = self.speed
        return (lambda k: start + (self.t[k] - t0) / speed) if speed else (lambda k: start)

    def _wait(self, clock, k: int) -> None:
        if self.speed is None:
            return
        delay = clock(k) - time.monotonic()
        if delay > 0:
            self._stopped.wait(delay)

    def _take_commands(self, block: bool) -> list[dict]:
        """The commands waiting (waiting up to 0.2 s for one if block)."""
        out = []
        try:
            out.append(self._commands.get(timeout=0.2) if block else self._commands.get_nowait())
            while True:
                out.append(self._commands.get_nowait())
        except queue.Empty:
            pass
        return [c for c in out if c.get("cmd") in ("pause", "play", "seek")]


def localize_through(
    floor: Floor,
    t: np.ndarray,
    readings: np.ndarray,
    controls: np.ndarray | None,
    sinks: Sequence[Sink],
    method: str = "pf",
    seed: int = 0,
    options: Options | None = None,
    progress: Callable[[int], None] | None = None,
    sample_times: np.ndarray | None = None,
):
    """``localization.localize`` (the same poses, the same checks) with every step handed to sinks as it comes
    (an MCAP file of a whole run, particles included, without keeping them) -> ``localization.Trajectory``."""
    from floorloc.localization import Trajectory

    n = len(t)
    poses, cov = np.empty((n, 3)), np.empty((n, 3, 3))
    relocalized, flags = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)

    def keep(step: Step, status: Status) -> None:
        k = step.k
        poses[k], cov[k], relocalized[k], flags[k] = step.pose, step.cov, step.relocalized, step.on_floor
        if progress:
            progress(step.k)

    player = Replay(
        floor, t, readings, controls, method, options, seed, speed=None, sinks=[*sinks, keep], sample_times=sample_times
    )
    player.run()
    return Trajectory(np.asarray(t, dtype=float), poses, cov, relocalized, method, {}, flags)
