"""What the channels of a simulated board read, with no port and no thread.

``BoardModel`` is what the channels of a board with N HX711s read: each channel has its own zero offset
(uniform in ±``offset_range`` counts) and gain (``gain`` counts/N within ±``gain_spread``; 127 counts/g for a
20 kg cell, docs/references.md §4), and its own conversion rate (80-92 Hz in 80 SPS mode, 10-11 Hz in 10 SPS
mode) and phase.  ``convert(t)`` gives a frame's content at time t: the latest conversion of each channel
with its fresh bit; a channel that has not converted since the previous frame repeats its value with the bit
clear (as at boot, where channels read 0 until their first conversion); ``sample_times`` holds when each
channel's latest conversion completed (what a version 2 frame's ages say).  A conversion reads the load at
the middle of its conversion period (a run or a plain callable source read there; a ``Scene`` through its
``readings_at``; another source with sensor ids at the frame's time) plus white noise (``noise_std`` [N]),
rounded to counts and clamped to the 24-bit rails.  The load is the source's (a simulated run, a callable
``newtons(t) -> (N,)``, a ``Scene``, or nothing) plus any masses placed.  ``calibration()`` returns the
exact offsets and gains.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from floorloc.errors import FloorlocError, OffPlateError
from floorloc.hx711 import (
    COUNTS_PER_NEWTON,
    GAIN_SPREAD,
    OFFSET_RANGE,
    SPS_RANGES,
    completion_time,
    draw_conversions,
    latest_conversion,
    next_frame,
    to_counts,
    white_noise,
)
from floorloc.io.protocol import COUNT_MAX, COUNT_MIN, MAX_CHANNELS
from floorloc.robot import GRAVITY

#: The tare window [s of board time].
TARE_WINDOW = 1.0


class BoardModel:
    """The channels of a board, with no port and no thread: what each frame carries.  Not thread-safe.

    source: a run (``.t`` (T,) [s], ``.readings`` (T, N) [N], optional ``.sensor_ids``; the row at or before
    t, the last after the run ends unless ``loop``), a callable t [s] -> (N,) [N] (one with ``.sensor_ids``,
    a ``Scene``, names the channels), or None (no load: give n_channels).
    rng: every random draw.
    sensor_ids: names for ``calibration()`` and ``place_mass`` (default: the run's, else s1..sN).
    sps: 80 or 10 (the RATE pin).
    noise_std: [N] per conversion, scalar or (N,).
    offset_range [counts], gain [counts/N], gain_spread [fraction]: the spread of the channels' offsets and gains.
    floor: a ``floorloc.floor.Floor`` for ``place_load``.
    loop: replay a run from its start when it ends.
    """

    def __init__(
        self,
        source=None,
        *,
        rng: np.random.Generator,
        n_channels: int | None = None,
        sensor_ids: Sequence[str] | None = None,
        sps: int = 80,
        noise_std: float | Sequence[float] = 0.0,
        offset_range: float = OFFSET_RANGE,
        gain: float = COUNTS_PER_NEWTON,
        gain_spread: float = GAIN_SPREAD,
        floor=None,
        loop: bool = False,
    ):
        self.source = source
        self._newtons, n, ids = _source(source, n_channels, loop)
        # a run or a plain callable may be read at any time; a source with its own clock (a Scene) only forwards
        self._any_time = source is None or not hasattr(source, "sensor_ids") or hasattr(source, "readings")
        if not 1 <= n <= MAX_CHANNELS:
            raise FloorlocError(f"a board has 1..{MAX_CHANNELS} channels (got {n})")
        if sps not in SPS_RANGES:
            raise FloorlocError(f"sps must be one of {sorted(SPS_RANGES)} (got {sps})")
        if sensor_ids is not None:
            ids = [str(s) for s in sensor_ids]
        ids = list(ids) if ids is not None else [f"s{i + 1}" for i in range(n)]
        if len(ids) != n or len(set(ids)) != n:
            raise FloorlocError(f"sensor_ids must be {n} distinct names (got {ids})")
        self.n_channels, self.sensor_ids, self.sps = n, ids, int(sps)
        self.noise_std = np.broadcast_to(np.asarray(noise_std, dtype=float), (n,)).copy()
        self.floor = floor
        self.rng = rng
        self.offsets = rng.uniform(-offset_range, offset_range, size=n)
        self.gains = gain * (1.0 + rng.uniform(-gain_spread, gain_spread, size=n))
        self.rates, self.phases = draw_conversions(n, SPS_RANGES[self.sps], rng)
        self.counts = np.zeros(n, dtype=np.int64)  # each channel's latest value
        self._conversion = latest_conversion(0.0, self.rates, self.phases)  # each channel's latest conversion
        #: (N,) [s]: when each channel's latest conversion completed (before its first: its last before t = 0).
        self.sample_times = completion_time(self._conversion, self.rates, self.phases)
        self.extra = np.zeros(n)  # placed masses and loads [N]
        self.stuck: dict[int, int] = {}
        self.saturated: dict[int, int] = {}

    def convert(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The frame at time t [s]: (fresh (N,) bool, counts (N,) int64); t must not go back between calls."""
        n = self.n_channels
        fresh, self._conversion = next_frame(t, self.rates, self.phases, self._conversion)
        self.sample_times = completion_time(self._conversion, self.rates, self.phases)
        middles = self.sample_times - 0.5 / self.rates  # a conversion averages the load over its period
        if hasattr(self.source, "readings_at"):  # a Scene: each channel at its own time
            clean = np.asarray(self.source.readings_at(middles), dtype=float)
        elif self._any_time:
            clean = np.array([self._newtons(m)[c] for c, m in enumerate(middles)], dtype=float)
        else:
            clean = self._newtons(t)
        load = clean + self.extra + white_noise(self.noise_std, n, self.rng)
        new = to_counts(load, self.gains, self.offsets)
        counts = np.where(fresh, new, self.counts)
        for c, value in self.stuck.items():
            counts[c], fresh[c] = value, True
        for c, value in self.saturated.items():
            counts[c], fresh[c] = value, True
        self.counts = counts
        return fresh, counts

    def power_on(self) -> None:
        """A restart: every channel reads 0 until its next conversion."""
        self.counts = np.zeros(self.n_channels, dtype=np.int64)

    def calibration(self) -> dict:
        """What a perfect calibration finds: ``{"sensors": {id: {"channel": i, "offset": counts, "scale": counts/N}}}``,
        a count being offset + scale × load [N] before rounding."""
        return {
            "sensors": {
                sid: {"channel": i, "offset": float(self.offsets[i]), "scale": float(self.gains[i])}
                for i, sid in enumerate(self.sensor_ids)
            }
        }

    def place_mass(self, sensor: int | str, kg: float) -> None:
        """Put ``kg`` on one channel (its index, or its sensor id): its load grows by kg·g newtons."""
        self.extra[self.channel(sensor)] += kg * GRAVITY

    def place_load(self, x: float, y: float, newtons: float) -> None:
        """Put a point load on the floor at (x, y) [m]: every channel gains its reading (needs ``floor``)."""
        if self.floor is None:
            raise FloorlocError("place_load needs the board's floor (FakeBoard(floor=...))")
        readings = np.asarray(self.floor.field.point_readings(np.array([[[x, y]]]), np.array([newtons]))[0])
        if not np.all(np.isfinite(readings)):
            lx, ly = self.floor.cfg.extent
            raise OffPlateError(f"load at ({x:g}, {y:g}) is off the plate [0, {lx:g}] x [0, {ly:g}]")
        if len(readings) != self.n_channels:
            raise FloorlocError(f"the floor has {len(readings)} sensors, the board {self.n_channels} channels")
        self.extra += readings

    def clear(self) -> None:
        """Remove every placed mass and load."""
        self.extra[:] = 0.0

    def stick(self, channel: int | str, value: int | None = None) -> None:
        """Freeze a channel at ``value`` counts (default: its last value), its fresh bit set, as a dead chip might."""
        c = self.channel(channel)
        self.stuck[c] = int(self.counts[c] if value is None else value)

    def saturate(self, channel: int | str, high: bool = True) -> None:
        """Hold a channel at its upper (or lower) rail."""
        self.saturated[self.channel(channel)] = COUNT_MAX if high else COUNT_MIN

    def release(self, channel: int | str) -> None:
        """Undo ``stick`` and ``saturate`` on a channel."""
        c = self.channel(channel)
        self.stuck.pop(c, None)
        self.saturated.pop(c, None)

    def channel(self, sensor: int | str) -> int:
        """A channel's index (0..N-1) from itself or its sensor id."""
        if isinstance(sensor, str):
            if sensor not in self.sensor_ids:
                raise FloorlocError(f"no sensor {sensor!r} on the board (it has {', '.join(self.sensor_ids)})")
            return self.sensor_ids.index(sensor)
        c = int(sensor)
        if not 0 <= c < self.n_channels:
            raise FloorlocError(f"no channel {c} on the board (it has 0..{self.n_channels - 1})")
        return c


def _source(source, n_channels, loop) -> tuple[Callable[[float], np.ndarray], int, list[str] | None]:
    """-> (newtons(t) -> (N,), N, sensor ids or None)."""
    if source is None:
        if n_channels is None:
            raise FloorlocError("a FakeBoard without a source needs n_channels")
        zeros = np.zeros(int(n_channels))
        return (lambda t: zeros), int(n_channels), None
    if callable(source) and hasattr(source, "sensor_ids") and not hasattr(source, "readings"):
        ids = list(source.sensor_ids)  # a source that names its sensors (a Scene): not called before a frame
        if n_channels is not None and n_channels != len(ids):
            raise FloorlocError(f"n_channels {n_channels} but the source names {len(ids)} sensors")
        return source, len(ids), ids
    if hasattr(source, "readings") and hasattr(source, "t"):
        t = np.asarray(source.t, dtype=float)
        readings = np.asarray(source.readings, dtype=float)
        if readings.ndim != 2 or len(t) != len(readings) or len(t) == 0:
            raise FloorlocError(f"the run's readings must be (T, S) with T = {len(t)} (got {readings.shape})")
        if n_channels is not None and n_channels != readings.shape[1]:
            raise FloorlocError(f"n_channels {n_channels} but the run has {readings.shape[1]} sensors")
        span = t[-1] - t[0] + (t[-1] - t[-2] if len(t) > 1 else 0.0)

        def from_run(now: float) -> np.ndarray:
            run_time = t[0] + (now % span if loop and span > 0 else now)
            k = int(np.searchsorted(t, run_time + 1e-9, side="right")) - 1  # a frame at a sample's time gets it
            return readings[min(max(k, 0), len(t) - 1)]

        ids = getattr(source, "sensor_ids", None)
        return from_run, readings.shape[1], (list(ids) if ids is not None else None)
    if callable(source):
        first = np.asarray(source(0.0), dtype=float)
        if first.ndim != 1:
            raise FloorlocError(f"the source must give (N,) newtons (got shape {first.shape})")
        if n_channels is not None and n_channels != len(first):
            raise FloorlocError(f"n_channels {n_channels} but the source gives {len(first)} values")
        return (lambda t: np.asarray(source(t), dtype=float)), len(first), None
    raise FloorlocError(f"a FakeBoard source is a run, a callable or None (got {type(source).__name__})")
