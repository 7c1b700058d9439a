"""What runs against a board: the guided calibration, recording and live localization.

Each function takes an open ``floorloc.io.serial.FrameReader`` (a real board or ``floorloc fake-board``)
and callbacks for what a person sees, so the CLI only wires terminals to them and tests drive them with
a simulated board.  Raw counts become newtons only through a ``Calibration``.

One module of about 480 lines: the three sessions share how a board is started and read (the first frame's
wait, the backlog, ``BoardClock``, the recording's columns), which would otherwise sit in a fourth.
"""

from __future__ import annotations

import itertools
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from floorloc.bench.calibration import (
    Calibration,
    Placement,
    assign_channel,
    check_floor_fit,
    check_scales,
    check_still,
    check_tare_still,
    fit_floor,
    fit_scales,
    level,
    noise,
    noise_residual,
    tare,
)
from floorloc.errors import FloorlocError, RecordingError
from floorloc.floor import Floor
from floorloc.hx711 import FRAME_PERIOD
from floorloc.io.recordings import FRAMES_FILE, tum_line
from floorloc.localization import METHODS

log = logging.getLogger(__name__)

#: Columns a recording adds after the sensors: the board's frame number and clock, the frame status.
FRAME_COLUMNS = ("seq", "board_ms", "status")
#: How long record and live wait for the board's first frame [s] before they give up.
FIRST_FRAME_TIMEOUT = 5.0
#: What ``live`` can run: every method but dead reckoning, which needs the controls a board does not send.
LIVE_METHODS = tuple(m for m in METHODS if m != "dead-reckoning")


def recording_columns(sensor_ids) -> tuple[str, ...]:
    """The extra columns of a recorded frames.csv: FRAME_COLUMNS, then ``raw_<id>`` per sensor."""
    return (*FRAME_COLUMNS, *(f"raw_{sid}" for sid in sensor_ids))


class BoardClock:
    """Frame times from the board's own clock, anchored to the host's: t [s since the epoch], dt [s].

    Host arrival times bunch (several frames arrive in one read) and jitter; the board stamps each
    frame with its millis(), which is regular.  t = host epoch at the anchor + board time since the
    anchor; the anchor is re-set on a board reset, a reconnect or a clock that goes back, and t is
    kept strictly increasing.  (A board clock drifts from the host's by ~1e-4; over an hour that is
    0.4 s: re-anchoring on every reconnect, and the camera offset estimate, absorb it.)

    The anchor is the frame of the stretch's first ANCHOR_WINDOW s (board time) that arrived soonest
    after it was made: a first frame held up by a busy host (20 ms of a loaded 2-core machine) would
    otherwise put the whole stretch that late.  A frame earlier than the anchor predicts is taken as the
    new anchor only by less than half the board time since it (a latency, not a board running fast).
    """

    #: How long after an anchor [s of board time] a frame that came sooner may replace it.
    ANCHOR_WINDOW = 1.0

    def __init__(self):
        self._epoch = time.time() - time.monotonic()
        self._anchor: tuple[float, int] | None = None
        self._anchored_ms: int | None = None  # board ms of the stretch's first frame
        self._last_t: float | None = None
        self._last_ms: int | None = None

    def update(self, frame) -> tuple[float, float | None]:
        """(t, dt) of a frame; dt None for the first one or after a re-anchor."""
        from floorloc.io.decoder import Status

        ms = int(frame.board_ms)
        restart = (
            self._anchor is None
            or self._last_ms is None
            or ms < self._last_ms
            or bool(frame.status & (Status.RESET | Status.GAP))
        )
        host = frame.host_time + self._epoch
        if restart:
            self._anchor = (host if self._last_t is None else max(host, self._last_t + 1e-3), ms)
            self._anchored_ms = ms
        elif ms - self._anchored_ms <= self.ANCHOR_WINDOW * 1000:
            early = self._anchor[0] + (ms - self._anchor[1]) / 1000.0 - host
            if 0 < early < (ms - self._anchor[1]) / 2000.0:
                self._anchor = (host, ms)
        t = self._anchor[0] + (ms - self._anchor[1]) / 1000.0
        if self._last_t is not None and t <= self._last_t:
            t = self._last_t + 1e-6
        dt = None if restart or self._last_t is None else t - self._last_t
        self._last_t, self._last_ms = t, ms
        return t, dt


# ----------------------------------------------------------------------------- calibration


def collect(reader, frames: int, settle: int = 0) -> np.ndarray:
    """Raw counts (frames, N) of the frames after ``settle`` more, all sent after this call.

    Frames that queued up while a person was placing a mass describe the floor before it: the backlog
    is dropped first (``reader.skip_backlog``: what the port holds, and what the board still had to send).
    FloorlocError if the board stops sending.
    """
    if reader.skip_backlog(timeout=5.0) is None:
        raise FloorlocError("the board sends no frames")
    got = []
    for k, frame in enumerate(reader.frames()):
        if k >= settle:
            got.append(frame.counts)
        if len(got) >= frames:
            return np.array(got, dtype=float)
    raise FloorlocError(f"the board stopped sending after {len(got)} of {frames} frames")


@dataclass(frozen=True)
class CalibrationReport:
    calibration: Calibration
    residual_newtons: float  # rms misfit of the placements' total load [N]
    noise_counts: np.ndarray  # (S,) per-frame noise of each sensor's channel while tared [counts]
    floor_fit: dict | None = None  # fit_floor's report, when fit points were measured


def default_fit_points(floor: Floor) -> list[tuple[float, float]]:
    """Three marked points for the floor fit: the centre and two off the symmetry lines."""
    lx, ly = floor.cfg.extent
    return [(lx / 2, ly / 2), (lx / 4, ly / 3), (0.7 * lx, 0.7 * ly)]


def guided_calibration(
    reader,
    floor: Floor,
    mass: float,
    ask: Callable[[str], None],
    say: Callable[[str], None],
    settle: int = 20,
    window: int = 40,
    fit_points=(),
) -> CalibrationReport:
    """Tare, then a known mass over each load cell in turn, guided by prompts; every measurement checked.

    ask(message) returns when the person confirms; say(message) informs.  settle/window: frames to
    skip after each confirmation and to average.  Which channel a cell is wired to is found by the
    placement itself (the channel that moves most), so any wiring order works.  fit_points (K, 2) [m]:
    marked points where the mass is placed afterwards, to fit the cells' stiffness relative to the
    plate against the floor model (``calibration.fit_floor``).

    ``calibration.CalibrationError`` (one line) when a measurement is not what it should be: the floor not
    still while taring or a load moving while measured, a placement that shows on no channel or on several,
    a scale no load cell on an HX711 can have (or negative: a reversed cell), a floor fit that does not fit.
    """
    cfg = floor.cfg
    if mass <= 0 or not np.isfinite(mass):
        raise FloorlocError(f"--mass must be > 0 kg (got {mass:g})")
    for sensor in cfg.sensors:
        if sensor.kind != "load_cell":
            raise FloorlocError(f"sensor {sensor.id!r} is a {sensor.kind} sensor: only load cells calibrate here")
    ask("Remove everything from the floor and keep clear of it; press Enter when it is empty.")
    say("taring: hold still...")
    tare_counts = collect(reader, window, settle)
    n = tare_counts.shape[1]
    if n < len(cfg.sensors):
        raise FloorlocError(f"the board has {n} channels, the config {len(cfg.sensors)} sensors")
    check_tare_still(tare_counts)
    offsets_all = tare(tare_counts)
    tared_noise = noise(tare_counts)
    assigned: dict[int, str] = {}
    placements = []
    for sensor in cfg.sensors:
        x, y = sensor.position
        ask(f"Place {mass * 1000:g} g over sensor {sensor.id} at ({x:g}, {y:g}) m and step back; press Enter.")
        say("measuring: hold still...")
        got = collect(reader, window, settle)
        check_still(got, tared_noise, f"sensor {sensor.id}")
        counts = level(got)
        channel = assign_channel(counts - offsets_all, tared_noise, assigned, sensor.id)
        assigned[channel] = sensor.id
        placements.append(Placement(mass, (x, y), counts))
        say(f"sensor {sensor.id}: channel {channel}, {counts[channel] - offsets_all[channel]:+.0f} counts")
    channels = np.array(list(assigned), dtype=int)
    scales, residual = fit_scales(floor, offsets_all[channels], placements, channels)
    check_scales(cfg.sensor_ids, channels, scales)
    cal = Calibration(tuple(cfg.sensor_ids), channels, offsets_all[channels], scales)
    floor_fit = None
    if len(fit_points):
        measured = []
        for x, y in fit_points:
            ask(f"Place {mass * 1000:g} g on the mark at ({x:g}, {y:g}) m and step back; press Enter.")
            say("measuring: hold still...")
            got = collect(reader, window, settle)
            check_still(got, tared_noise, f"mark ({x:g}, {y:g}) m")
            measured.append(cal.to_newtons(level(got)))
        measured = np.array(measured)
        _, floor_fit = fit_floor(cfg, [(x, y, mass) for x, y in fit_points], measured)
        check_floor_fit(floor_fit, measured, noise_residual(tared_noise[channels], scales, window, window))
    ask("Remove the mass from the floor; press Enter.")
    return CalibrationReport(cal, residual, tared_noise[channels], floor_fit)


# ----------------------------------------------------------------------------- recording


class FrameLog:
    """A frames.csv that grows a line per frame, flushed as it goes (fsync about once a second).

    A new file gets the header; an existing one is appended to if its header is the same, refused
    otherwise (two layouts in one file would be unreadable).  A last line cut short (a full disk, a power loss)
    is dropped before appending, with one warning (``floorloc.io.files.open_append``): left there, it would be
    a bad line in the middle of the recording.  Columns: t [s since the epoch], each
    sensor [N], then ``recording_columns``, then with ``sample_times`` (a version 2 board) each sensor's sample
    time ``t_<id>`` [s, t's clock] (docs/formats.md).  t comes from ``BoardClock``.
    """

    def __init__(self, path: str | Path, sensor_ids, sample_times: bool = False):
        from floorloc.io.files import open_append
        from floorloc.io.recordings import SAMPLE_PREFIX

        self.path = Path(path)
        self.sample_times = sample_times
        times = tuple(f"{SAMPLE_PREFIX}{sid}" for sid in sensor_ids) if sample_times else ()
        self.header = ",".join(("t", *sensor_ids, *recording_columns(sensor_ids), *times))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_file() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as fh:
                first = fh.readline(len(self.header) + 2)
            whole = first.endswith(b"\n")  # else the file is one line cut short: a header, if ours
            first = first.decode("utf-8", "replace").rstrip("\r\n")
            ours = first == self.header if whole else self.header.startswith(first)
            if not ours:
                raise RecordingError(f"{self.path}: exists with other columns; record into a new folder")
        self._log = open_append(self.path, error=RecordingError)  # written per line, fsync about once a second
        if not self._log.regular or self._log.size == 0:
            self._log.write(self.header + "\n")
        self.lines = 0

    def append(self, t: float, newtons: np.ndarray, frame, raw: np.ndarray, ages: np.ndarray | None = None) -> None:
        """ages (S,) [ms]: each sensor's age in the frame (written as t - age when the log has sample times; a
        frame without them, its ages dropped as contradictory, gets its own t)."""
        fields = [
            repr(float(t)),
            *(repr(float(v)) for v in newtons),
            str(frame.seq),
            str(frame.board_ms),
            str(int(frame.status)),
            *(str(int(c)) for c in raw),
        ]
        if self.sample_times:
            ages = np.zeros(len(raw)) if ages is None else np.asarray(ages, dtype=float)
            fields += [repr(float(t) - float(a) / 1000.0) for a in ages]
        self._log.write(",".join(fields) + "\n")
        self.lines += 1

    def close(self) -> None:
        self._log.close()


def record(
    reader,
    floor: Floor,
    calibration: Calibration,
    out_dir: str | Path,
    max_frames: int | None = None,
    on_frame: Callable[[int, object], None] | None = None,
    warn: Callable[[str], None] | None = None,
    first_timeout: float = FIRST_FRAME_TIMEOUT,
) -> dict:
    """Append every frame the board sends to out_dir/frames.csv until ``reader.stop()`` or max_frames.

    Before anything is written the first frame must come within ``first_timeout`` s and have every channel the
    calibration names (FloorlocError otherwise).  warn(message): a line for the person, once, when the first
    second's readings cannot carry the robot (``localization.check_load``; recording goes on: the robot may
    not be on the floor yet).  Ctrl-C (KeyboardInterrupt) ends it cleanly.  Returns a summary: frames kept,
    whether it was interrupted, and the reader's counts (dropped, corrupted, stale, resets, reconnects).
    """
    from floorloc.localization import FIRST_STRETCH, OffFloorError, check_load

    try:
        first = reader.read_frame(timeout=first_timeout)
    except KeyboardInterrupt:
        return {"frames_kept": 0, "interrupted": True, **_stats(reader)}
    if first is None:
        if reader.stopped:
            return {"frames_kept": 0, "interrupted": False, **_stats(reader)}
        raise FloorlocError(f"the board sent no frame within {first_timeout:g} s")
    calibration.check_channels(first.n_channels)
    path = Path(out_dir) / FRAMES_FILE
    log_file = FrameLog(path, floor.sensor_ids, sample_times=getattr(first, "ages", None) is not None)
    clock = BoardClock()
    kept, interrupted = 0, False
    first_second: list[np.ndarray] | None = []
    rest = reader.frames(max_frames=None if max_frames is None else max_frames - 1)
    try:
        for frame in itertools.chain([first], rest):
            if frame.n_channels != first.n_channels:
                raise FloorlocError(
                    f"the board now sends {frame.n_channels} channels (it sent {first.n_channels}): recording "
                    f"stopped; {path} holds the {kept} frames before"
                )
            newtons = calibration.to_newtons(frame.counts)
            t, _ = clock.update(frame)
            ages = getattr(frame, "ages", None)
            ages = None if ages is None else ages[calibration.channels]
            log_file.append(t, newtons, frame, np.asarray(frame.counts)[calibration.channels], ages)
            kept += 1
            if first_second is not None:
                first_second.append(newtons)
                if (frame.board_ms - first.board_ms) % (1 << 32) >= FIRST_STRETCH * 1000:
                    try:
                        check_load(floor, np.array(first_second), f"the first {FIRST_STRETCH:g} s")
                    except OffFloorError as exc:
                        if warn:
                            warn(str(exc))
                    first_second = None
            if on_frame:
                on_frame(kept, frame)
    except KeyboardInterrupt:  # Ctrl-C is how a recording ends
        interrupted = True
    finally:
        log_file.close()
    return {"frames_kept": kept, "interrupted": interrupted, **_stats(reader)}


def _stats(reader) -> dict:
    s = reader.stats
    return {k: v for k, v in vars(s).items() if isinstance(v, (int, float))}


# ----------------------------------------------------------------------------- live


def live(
    reader,
    floor: Floor,
    calibration: Calibration,
    emit: Callable[[dict], None],
    method: str = "pf",
    options=None,
    seed: int = 0,
    tum_path: str | Path | None = None,
    status: Callable[[dict], None] | None = None,
    max_frames: int | None = None,
    status_every: float = 0.5,
    first_timeout: float = FIRST_FRAME_TIMEOUT,
    observer: Callable[[dict], None] | None = None,
    controls: Callable[[float], object] | None = None,
) -> dict:
    """Localize at the board's frame rate, newest frame first: a slow filter skips frames (counted).

    Start: the frames already waiting on the port are dropped as a backlog (``FrameReader.skip_backlog``,
    counted in the summary's ``backlog``, not ``skipped``); the first frame must have every channel the
    calibration names.  The first second (``localization.FIRST_STRETCH``) is read in order and judged before
    anything is emitted or written: OffFloorError when most of its readings cannot carry the robot
    (``localization.check_load``) or, once localized, every estimate in it is off the floor
    (``localization.FloorWatch``).  Its poses are not emitted.
    emit(pose) gets one dict per frame after that: t [s since the epoch, on the board's clock], seq (the board's
    number of the frame: with skipped, which frames the filter took), x, y [m], theta [rad], std_xy [m],
    std_theta [rad], latency [s] from the frame's arrival to its pose, skipped frames before it, status (the
    frame's ``Status``), on_floor (the estimate lies on the plate).
    tum_path: each pose is also appended to this TUM file as it comes.  status(dict) about every
    ``status_every`` s: rate [Hz], latency [s], dropped, skipped, corrupted, off_floor (poses so far), the last
    pose.  No controls: the robot tells nothing, so the no-controls motion model runs.  A version 2 board's
    frames (each channel's age) are read each channel at its own time (``filters.asynchronous``; the latency
    option then does not apply).
    observer(dict) after each emit (the view, an MCAP file): pose (emit's dict), estimate (the ``Estimate``),
    mean (3,) or (5,) as emitted, particles (N, D) or None, readings (S,) [N], counts (the frame's raw counts),
    reset (the filter started again: the first pose, or after a board restart), reader (the reader's counts),
    controls (the mode, below, or None).
    controls(t) -> the command (v [m/s], omega [rad/s]) for the frame at t [s], or None: then known-controls mode
    runs while commands come and no-controls mode when they stop (``bench.controls.SwitchingEstimator``); each
    pose then says which (``controls``: "known" or "none").
    Returns a summary: poses, off_floor, interrupted, warm_up (frames of the first second) and the reader's counts.
    """
    from floorloc.filters.asynchronous import prepare
    from floorloc.hx711 import CONVERSION_CENTRE
    from floorloc.localization import FIRST_STRETCH, FloorWatch, Options, check_load, make_estimator, motion_model

    if method not in LIVE_METHODS:
        raise FloorlocError(f"live: method {method!r} cannot run live (choose {', '.join(LIVE_METHODS)})")
    options = options or Options()
    rng = np.random.default_rng(seed)

    def new_estimator():
        if controls is not None:
            from floorloc.bench.controls import SwitchingEstimator

            return SwitchingEstimator(method, floor, options, rng)
        return make_estimator(method, floor, options, with_controls=False, rng=rng)

    est = new_estimator()
    latency_comp = options.latency if options.latency is not None else floor.cfg.filter.latency
    motion = motion_model(floor, options, with_controls=False) if latency_comp else None
    clock = BoardClock()
    watch = FloorWatch(floor)
    steps, n_channels = 0, None
    seen: dict = {"reset": True}  # what the observer gets besides the pose: the last frame's readings

    def localize_frame(frame):
        """-> (t [s], estimate, mean (3,) or (5,) moved on by the latency) of one frame."""
        nonlocal est, steps
        if frame.n_channels != n_channels:
            raise FloorlocError(f"the board now sends {frame.n_channels} channels (it sent {n_channels})")
        z = calibration.to_newtons(frame.counts)
        t, dt = clock.update(frame)
        if dt is None and steps:  # the board restarted or came back: the old cloud means nothing now
            est = new_estimator()
            seen["reset"] = True
        seen["readings"] = z
        step = FRAME_PERIOD if dt is None else dt
        u = None if controls is None else controls(t)
        ages = getattr(frame, "ages", None)  # a version 2 board: each channel at its own time
        own_times = ages is not None and prepare(
            getattr(est, "est", None) or est, -ages[calibration.channels] / 1000.0 - CONVERSION_CENTRE, u, step
        )
        e = est.step(u, z, step)
        steps += 1
        mean = e.mean if motion is None or own_times else motion.mean(e.mean[None], None, latency_comp)[0]
        return t, e, mean

    first: list = []
    try:
        frame = reader.skip_backlog(timeout=first_timeout)
        if frame is None and not reader.stopped:
            raise FloorlocError(f"the board sent no frame within {first_timeout:g} s")
        if frame is not None:
            calibration.check_channels(frame.n_channels)
            n_channels = frame.n_channels
        # The first second, in order: its readings checked before the filter sees them, then localized and
        # judged, not emitted.
        while frame is not None:
            first.append(frame)
            if (frame.board_ms - first[0].board_ms) % (1 << 32) >= FIRST_STRETCH * 1000:
                break
            frame = reader.read_frame()
        if first:
            readings = np.array([calibration.to_newtons(f.counts) for f in first])
            check_load(floor, readings, f"the first {FIRST_STRETCH:g} s")
        for frame in first:
            t, _, mean = localize_frame(frame)
            watch(t, mean)
        watch.close()
    except KeyboardInterrupt:
        return {"poses": 0, "off_floor": 0, "interrupted": True, "warm_up": len(first), **_stats(reader)}
    warm_up = len(first)
    tum = _open_tum(tum_path) if tum_path else None
    n, last_status, rate_t0, rate_n = 0, time.monotonic(), time.monotonic(), 0
    off = 0
    pose_msg: dict = {}
    interrupted = False
    try:
        for frame in reader.frames(max_frames=max_frames, keep_up=True):
            t, e, mean = localize_frame(frame)
            flag = watch(t, mean)
            off += not flag
            done = time.monotonic()
            cov = e.cov
            pose_msg = {
                "t": t,
                "seq": int(frame.seq),
                "x": float(mean[0]),
                "y": float(mean[1]),
                "theta": float(mean[2]),
                "std_xy": float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))) if np.isfinite(cov).all() else None,
                "std_theta": float(np.sqrt(max(cov[2, 2], 0.0))) if np.isfinite(cov).all() else None,
                "latency": done - frame.host_time,
                "skipped": int(frame.skipped),
                "status": int(frame.status),
                "on_floor": flag,
            }
            if controls is not None:
                pose_msg["controls"] = est.mode
            emit(pose_msg)
            if observer:
                observer(
                    {
                        "pose": pose_msg,
                        "estimate": e,
                        "mean": mean,
                        "particles": getattr(est, "particles", None),
                        "readings": seen["readings"],
                        "counts": np.asarray(frame.counts),
                        "reset": seen["reset"],
                        "reader": _stats(reader),
                        "controls": getattr(est, "mode", None) if controls is not None else None,
                    }
                )
                seen["reset"] = False
            if tum:
                tum.write(tum_line(t, mean[:3]))
            n += 1
            rate_n += 1
            if status and done - last_status >= status_every:
                stats = _stats(reader)
                status(
                    {
                        "rate": rate_n / max(done - rate_t0, 1e-9),
                        "latency": pose_msg["latency"],
                        "dropped": stats.get("dropped", 0),
                        "skipped": stats.get("skipped", 0),
                        "corrupted": stats.get("corrupted", 0),
                        "off_floor": off,
                        "pose": pose_msg,
                    }
                )
                last_status, rate_t0, rate_n = done, done, 0
    except KeyboardInterrupt:  # Ctrl-C is how a live session ends
        interrupted = True
    finally:
        if tum:
            tum.close()
    return {"poses": n, "off_floor": off, "interrupted": interrupted, "warm_up": warm_up, **_stats(reader)}


def _open_tum(path):
    """The live TUM file, appended to and flushed per pose; a new one gets the column line."""
    from floorloc.io.files import open_append
    from floorloc.io.recordings import TUM_HEADER, read_tum

    if Path(path).is_file() and Path(path).stat().st_size > 0:  # poses go onto a trajectory, never another file
        try:
            read_tum(path)
        except RecordingError as exc:
            raise RecordingError(f"--out {path}: exists and is not a TUM trajectory ({exc}); give a new file") from None
    log = open_append(path, error=RecordingError)  # a last line cut short is dropped first
    if log.regular and log.size == 0:
        log.write(TUM_HEADER)
    return log


def json_line(pose: dict) -> str:
    """One pose as the JSON line ``floorloc live`` prints."""
    return json.dumps(pose, separators=(",", ":"))
