"""The HX711 board, one model for the simulator (``floorloc.sim``) and the simulated board
(``floorloc.bench.fakeboard``): its cells' scale, each chip's own conversion timing, the errors of a
conversion, and the firmware's frame period.

Figures and their sources: docs/references.md §4.  The 24-bit rails are the line protocol's
(``floorloc.io.protocol.COUNT_MIN``, ``COUNT_MAX``), where the count field is defined.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.io.protocol import COUNT_MAX, COUNT_MIN
from floorloc.robot import GRAVITY

#: The board's frame period [s]: the firmware's FRAME_PERIOD_MS (firmware/README.md), the paper's 50 ms frames.
FRAME_PERIOD = 0.05
#: [s] how long before its end (its sample time) a conversion's value is centred: half the period at 86 SPS,
#: the middle of 80-92 SPS (a sigma-delta conversion averages the load over its period).
CONVERSION_CENTRE = 0.5 / 86
#: A 20 kg cell (the cells of ``examples/paper_sim.toml``) at gain 128: 127 counts/g, rated load [N].
COUNTS_PER_GRAM = 127.0
FULL_SCALE = 20.0 * GRAVITY
#: The same scale [counts/N].
COUNTS_PER_NEWTON = COUNTS_PER_GRAM * 1000.0 / GRAVITY
#: Conversion rates [Hz] by RATE-pin mode (measured 80-92 Hz in 80 SPS mode; about 10-11 Hz in 10 SPS mode).
SPS_RANGES = {80: (80.0, 92.0), 10: (10.0, 11.0)}
#: Uncalibrated gain spread between cells (±10 %) and zero offsets [counts] (±200000).
GAIN_SPREAD = 0.10
OFFSET_RANGE = 200_000.0


# ----------------------------------------------------------------------------- conversion timing


def draw_conversions(n: int, sps_range: tuple[float, float], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Unsynchronized chips: rates (n,) [Hz] uniform in ``sps_range``, phases (n,) [s] uniform over each period.

    Chip c completes its conversion i at phases[c] + i / rates[c].
    """
    lo, hi = sps_range
    rates = rng.uniform(lo, hi, size=n)
    phases = rng.uniform(0.0, 1.0, size=n) / rates
    return rates, phases


def latest_conversion(t, rates, phases) -> np.ndarray:
    """Index (float) of the latest conversion completed at or before t [s]; negative before the first.

    Broadcasts: t scalar with rates, phases (N,) -> (N,); t (T,) with one chip's rate and phase -> (T,).
    """
    return np.floor((t - phases) * rates)


def completion_time(index, rate, phase) -> np.ndarray:
    """When conversion ``index`` of a chip with this rate [Hz] and phase [s] completed [s]."""
    return phase + index / rate


def next_frame(t: float, rates, phases, previous) -> tuple[np.ndarray, np.ndarray]:
    """A frame at t [s] after a frame that saw conversions ``previous`` (N,): (fresh (N,) bool, latest (N,)).

    fresh: the chip completed a conversion since that frame (the frame's fresh bit); t must not go back.
    """
    conversion = latest_conversion(t, rates, phases)
    return conversion > previous, np.maximum(conversion, previous)


# ----------------------------------------------------------------------------- a conversion's value


def white_noise(std, size, rng: np.random.Generator) -> np.ndarray:
    """White Gaussian noise of standard deviation std [N] (scalar or broadcasting with size), one draw a conversion."""
    return rng.standard_normal(size) * std


def to_counts(load, gain, offset) -> np.ndarray:
    """What the chip reports for load [N]: offset [counts] + gain [counts/N] × load, rounded and clamped at
    the rails -> int64."""
    return np.clip(np.rint(offset + gain * load), COUNT_MIN, COUNT_MAX).astype(np.int64)


@dataclass(frozen=True)
class HX711Model:
    """The slow and gross errors of a load cell read by an HX711 at gain 128; defaults: a 20 kg cell in 80 SPS mode.

    sps_range [Hz]: each chip's conversion rate is drawn uniformly from it (``SPS_RANGES``).
    full_scale [N]: the cell's rated load.
    counts_per_gram: the converter's scale (420 for a 5 kg cell); readings are rounded to whole counts.
    drift [fraction of full scale]: std of the zero drift, a random walk, after 5 min (3e-4: 6 g for 20 kg).
    spike_rate: probability that a conversion is a gross misread, uniform in ±full scale.
    creep [fraction of the load], creep_time_constant [s]: a first-order lag towards (1 + creep) × load;
        0 turns it off; settled at t = 0 (the robot has stood at its start pose).

    White noise is each sensor's ``noise_std`` from the config.  Temperature drift and settling after
    power-up are not modelled.  A 5 kg cell: ``HX711Model(full_scale=5 * GRAVITY, counts_per_gram=420)``.
    """

    sps_range: tuple[float, float] = SPS_RANGES[80]
    full_scale: float = FULL_SCALE
    counts_per_gram: float = COUNTS_PER_GRAM
    drift: float = 3e-4
    spike_rate: float = 1e-4
    creep: float = 5e-4
    creep_time_constant: float = 60.0

    def __post_init__(self):
        lo, hi = self.sps_range
        checks = [
            (0 < lo <= hi and math.isfinite(hi), f"sps_range must be 0 < low <= high (got {self.sps_range})"),
            (self.full_scale > 0, f"full_scale must be > 0 (got {self.full_scale:g})"),
            (self.counts_per_gram > 0, f"counts_per_gram must be > 0 (got {self.counts_per_gram:g})"),
            (self.drift >= 0, f"drift must be >= 0 (got {self.drift:g})"),
            (0 <= self.spike_rate < 1, f"spike_rate must be in [0, 1) (got {self.spike_rate:g})"),
            (self.creep >= 0, f"creep must be >= 0 (got {self.creep:g})"),
            (self.creep_time_constant > 0, f"creep_time_constant must be > 0 (got {self.creep_time_constant:g})"),
        ]
        for ok, message in checks:
            if not ok:
                raise FloorlocError(f"HX711Model: {message}")

    @property
    def counts_per_newton(self) -> float:
        """Converter scale [counts/N]."""
        return self.counts_per_gram * 1000.0 / GRAVITY

    @property
    def drift_rate(self) -> float:
        """Random-walk intensity of the zero drift [N/√s]: its std after τ seconds is drift_rate·√τ."""
        return self.drift * self.full_scale / math.sqrt(300.0)


def hx711_frames(
    t: np.ndarray,
    clean: Callable[[np.ndarray, int], np.ndarray],
    noise_std: np.ndarray,
    model: HX711Model,
    rng: np.random.Generator,
) -> np.ndarray:
    """Frames read from unsynchronized HX711 channels, in newtons quantized to counts: ``hx711_timed_frames``'s
    values, without their sample times (the same draws)."""
    return hx711_timed_frames(t, clean, noise_std, model, rng)[0]


def hx711_timed_frames(
    t: np.ndarray,
    clean: Callable[[np.ndarray, int], np.ndarray],
    noise_std: np.ndarray,
    model: HX711Model,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Frames read from unsynchronized HX711 channels, in newtons quantized to counts, and when each value
    was converted.

    t: (T,) [s] frame times.
    clean: (times (N,) [s], channel) -> (N,) [N], the true load on that channel at those times.
    noise_std: (S,) [N] white noise per conversion.
    -> (values (T, S) [N], sample times (T, S) [s]: the end of each value's conversion, what a version 2
    board's ages give (docs/protocol.md); the value averages the load over the 1/f before it).

    A frame reports each channel's latest conversion at or before its time, so at 10 SPS about half the frames
    repeat a stale one.  A sigma-delta conversion averages the load over its period; we take the load at the
    period's midpoint, so a value lags its frame by 1/(2 f) to 3/(2 f).  Each conversion adds the white noise,
    the zero drift (0 at the first conversion), the creep, and with probability ``spike_rate`` is a misread.
    """
    t = np.asarray(t, dtype=float)
    noise_std = np.asarray(noise_std, dtype=float)
    n_channels = len(noise_std)
    rates, phases = draw_conversions(n_channels, model.sps_range, rng)
    cpn = model.counts_per_newton
    out = np.empty((len(t), n_channels))
    times = np.empty((len(t), n_channels))
    for c in range(n_channels):
        f = rates[c]
        conversions, which = np.unique(latest_conversion(t, f, phases[c]), return_inverse=True)
        done = completion_time(conversions, f, phases[c])
        load = np.asarray(clean(done - 0.5 / f, c), dtype=float)
        m = len(done)
        white = white_noise(noise_std[c], m, rng)
        steps = rng.standard_normal(m - 1) * (model.drift_rate * np.sqrt(np.diff(done)))
        drift = np.concatenate([[0.0], np.cumsum(steps)])
        spike = rng.random(m) < model.spike_rate
        misread = rng.uniform(-model.full_scale, model.full_scale, size=int(spike.sum()))
        value = load + drift + white + _creep(done, load, model)
        value[spike] = misread
        out[:, c] = (np.round(value * cpn) / cpn)[which]
        times[:, c] = done[which]
    return out, times


def _creep(times: np.ndarray, load: np.ndarray, model: HX711Model) -> np.ndarray:
    """First-order creep towards ``creep`` × load, the load held between conversions; settled at the start."""
    if model.creep == 0:
        return np.zeros_like(load)
    target = model.creep * load
    decay = np.exp(-np.diff(times) / model.creep_time_constant).tolist()
    out = np.empty_like(load)
    state = out[0] = target[0]
    for i, (goal, d) in enumerate(zip(target[1:].tolist(), decay), start=1):
        state = goal + (state - goal) * d
        out[i] = state
    return out
