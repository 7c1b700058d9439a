"""Each channel at its own time: the measurement model of unsynchronized HX711 channels, and its PCRB.

A frame's reading of channel c was converted at its own sample time (a version 2 board's ages, a recording's
``t_<id>`` columns, ``Run.sample_times``); an HX711 conversion averages the load over its period, so the value
stands for the load about half a period (``CONVERSION_CENTRE``) before that time.  The state is the pose at
the frame's time t_k; channel c reads the floor at the pose of time t_k + delta_c,
delta_c = sample_c - CONVERSION_CENTRE - t_k (< 0, a fraction a_c = delta_c / dt of the frame interval).
Between two frames the robot moves from x_{k-1} to x_k (the motion's noise included: at sigma_v = 0.05 m/s
over 12 ms that is 0.6 mm, more than the bound, so it cannot be left out), so that pose is

    p_c = x_k + a_c (x_k - x_{k-1}),   h_c = floor reading c at p_c,

the line between the two states (the simulator's model, and the HX711's within a frame).  A particle
filter knows each particle's x_{k-1} (``set_frame(previous=...)``: the particles before the step, row by
row); a state without one (the first frame, a particle drawn anew, the EKF) is moved back with the motion
model's mean under the frame's control, f(x_k, u_k, delta_c).

``AsynchronousMeasurement`` is this model, a ``filters.base.MeasurementModel`` around ``FloorMeasurement``
(the same field, noise, top_k and outlier mixture).  Its ``jacobian`` (for the EKF) is the chain rule
H_c(f(x, u, delta_c)) F(x, u, delta_c).  ``asynchronous_pcrb`` is the bound for the two-state model: the
recursion of Tichavsky et al. (1998) with a measurement of (x_{k-1}, x_k), whose information enters D11,
D12 and D22.  A white-noise run (every channel at its frame's time) is delta = 0: the synchronous model
and its bound exactly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numba
import numpy as np

from floorloc.errors import FloorlocError
from floorloc.filters.models import FloorMeasurement
from floorloc.hx711 import CONVERSION_CENTRE
from floorloc.plate.influence import InfluenceField, _add_point_load, wheel_xy

if TYPE_CHECKING:
    from floorloc.filters.base import MotionModel
    from floorloc.floor import Floor

#: [s] offsets closer than this are one group (one evaluation of the field per group and frame).
OFFSET_RESOLUTION = 1e-4
#: Fastest a particle may have moved since its previous state for the line between them to be its path
#: [m/s, rad/s]; one that moved more was drawn anew (relocalization) and is moved back with the motion model.
MAX_PATH_SPEED, MAX_PATH_YAW_RATE = 2.0, 10.0


def frame_offsets(t: np.ndarray, sample_times: np.ndarray, centre: float = CONVERSION_CENTRE) -> np.ndarray:
    """(T, S) [s]: each channel's offset from its frame to the middle of its conversion.

    t (T,) [s] frame times; sample_times (T, S) [s, t's clock] the conversions' ends."""
    t = np.asarray(t, dtype=float)
    st = np.asarray(sample_times, dtype=float)
    if st.ndim != 2 or st.shape[0] != t.shape[0]:
        raise ValueError(f"sample_times must be (T, S) with T = {t.shape[0]} (got {st.shape})")
    return st - centre - t[:, None]


class AsynchronousMeasurement:
    """``FloorMeasurement`` with each channel read at its own time (module docstring).

    base: the synchronous model (field, noise_std, top_k, outlier mixture); motion: the filter's motion model.
    ``set_frame(offsets (S,) [s], control)`` before each frame; until then (and with offsets None) every
    offset is 0 and it is ``base`` exactly.
    """

    def __init__(self, base: FloorMeasurement, motion: MotionModel):
        self.base, self.motion = base, motion
        self.noise_std, self.inv_var = base.noise_std, base.inv_var
        self._groups: list[tuple[float, np.ndarray]] = []
        self._control = None
        self._previous: np.ndarray | None = None
        self._dt = 0.0

    @property
    def n_sensors(self) -> int:
        return self.base.n_sensors

    def set_frame(self, offsets: np.ndarray | None, control, previous: np.ndarray | None = None, dt: float = 0.0):
        """The frame's offsets (S,) [s] (``frame_offsets``' row; None: all 0), control (the motion's), and the
        states before the step (N, D) with the interval dt [s] (a particle filter's particles; None: none)."""
        self._control = control
        ok = previous is not None and dt > 0
        self._previous = np.array(previous[:, :3], dtype=float) if ok else None
        self._dt = float(dt)
        if offsets is None:
            self._groups = []
            return
        offsets = np.asarray(offsets, dtype=float)
        if offsets.shape != (self.n_sensors,) or not np.isfinite(offsets).all():
            raise ValueError(f"offsets must be ({self.n_sensors},) finite seconds (got {offsets})")
        keys = np.round(offsets / OFFSET_RESOLUTION)
        self._groups = [(float(offsets[keys == k].mean()), np.flatnonzero(keys == k)) for k in np.unique(keys)]

    def _poses(self, x: np.ndarray, offset: float) -> np.ndarray:
        """(N, D) states at the frame -> (N, 3) poses at frame time + offset."""
        if offset == 0.0:
            return x[:, :3]
        prev = self._previous
        if prev is None or len(prev) != len(x):
            return self.motion.mean(x, self._control, offset)[:, :3]
        step = x[:, :3] - prev
        step[:, 2] = (step[:, 2] + np.pi) % (2 * np.pi) - np.pi
        on_path = (np.hypot(step[:, 0], step[:, 1]) <= MAX_PATH_SPEED * self._dt) & (
            np.abs(step[:, 2]) <= MAX_PATH_YAW_RATE * self._dt
        )
        poses = x[:, :3] + (offset / self._dt) * step
        if not on_path.all():
            poses[~on_path] = self.motion.mean(x[~on_path], self._control, offset)[:, :3]
        return poses

    # the MeasurementModel protocol ---------------------------------------------------------------

    def weights_for(self, z: np.ndarray) -> np.ndarray:
        return self.base.weights_for(z)

    def n_used(self, z: np.ndarray) -> int:
        return self.base.n_used(z)

    def noise_cov(self) -> np.ndarray:
        return self.base.noise_cov()

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(N, D) -> (N, S): channel c from the pose at its own time; NaN rows off the plate."""
        if not self._groups:
            return self.base.predict(x)
        out = np.empty((len(x), self.n_sensors))
        for offset, channels in self._groups:
            out[:, channels] = self.base.predict(self._poses(x, offset))[:, channels]  # predict reads x[:, :3]
        return out

    def log_likelihood(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """log p(z | x) up to a constant, (N, D) -> (N,): the base's per-sensor terms, each at its own pose."""
        return self._summed(x, z, robust=True)

    def chi2(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return -2.0 * self._summed(x, z, robust=False)

    def _summed(self, x: np.ndarray, z: np.ndarray, robust: bool) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        weights = self.base.weights_for(z)
        b = self.base
        if len(self._groups) > 2:
            return self._interpolated(x, z, weights, robust)
        mixture = {"outlier_prob": b.outlier_prob, "outlier_scale": b.outlier_scale} if robust else {}
        if not self._groups:
            groups = [(0.0, np.arange(self.n_sensors))]
        else:
            groups = self._groups
        total = np.zeros(len(x))
        for offset, channels in groups:  # the likelihood is a sum over sensors: each group's sensors alone
            w = np.zeros_like(weights)
            w[channels] = weights[channels]
            if not w.any():
                continue
            total += b._field.pose_log_likelihood(
                self._poses(x, offset), b._wheels, b._loads, np.nan_to_num(z), w, **mixture
            )
        return total

    def _interpolated(self, x: np.ndarray, z: np.ndarray, weights: np.ndarray, robust: bool) -> np.ndarray:
        """The log-likelihood from the readings at the frame's earliest and latest offsets, each channel's
        interpolated linearly between them by its own offset: two evaluations of the field instead of one per
        channel.  The pose moves about a millimetre over those 12 ms, along which the readings are smooth
        (cubic within an element): the interpolation's error is second order in that millimetre."""
        offsets = np.array([o for o, _ in self._groups])
        lo, hi = offsets.min(), offsets.max()
        lam = np.zeros(self.n_sensors)
        for offset, channels in self._groups:
            lam[channels] = (offset - lo) / (hi - lo)
        b = self.base
        p0, p1 = self._poses(x, lo), self._poses(x, hi)
        if isinstance(b._field, InfluenceField):  # one pass, both ends, no (N, S) arrays
            eps = b.outlier_prob if robust else 0.0
            out = np.empty(len(x))
            _two_point_log_likelihood(
                np.ascontiguousarray(p0),
                np.ascontiguousarray(p1),
                lam,
                np.ascontiguousarray(b._wheels, dtype=float),
                np.ascontiguousarray(b._loads, dtype=float),
                b._field._grid,
                b._field.coeffs,
                np.nan_to_num(z),
                weights,
                np.log1p(-eps),
                np.log(eps / b.outlier_scale) if eps > 0 else -np.inf,
                1.0 / b.outlier_scale**2,
                out,
            )
            return out
        r0, r1 = b.predict(p0), b.predict(p1)
        q = (np.nan_to_num(z) - (r0 + lam * (r1 - r0))) ** 2 * weights  # (N, S)
        if robust and b.outlier_prob > 0:
            inlier = np.log1p(-b.outlier_prob) - 0.5 * q
            outlier = np.log(b.outlier_prob / b.outlier_scale) - 0.5 * q / b.outlier_scale**2
            terms = np.where(weights > 0, np.maximum(inlier, outlier), 0.0)
        else:
            terms = -0.5 * q
        out = terms.sum(axis=1)
        out[np.isnan(out)] = -np.inf  # a wheel off the plate at either end
        return out

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """dh/dx (N, D) -> (N, S, D): channel c's rows H_c(f(x, u, delta_c)) F(x, u, delta_c)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if not self._groups:
            return self.base.jacobian(x)
        out = np.empty((len(x), self.n_sensors, x.shape[1]))
        for offset, channels in self._groups:
            moved = np.array(x, copy=True)
            moved[:, :3] = self.motion.mean(x, self._control, offset)[:, :3]
            h = self.base.jacobian(moved)[:, channels]  # (N, s, D) at the moved poses
            f = np.stack([self.motion.jacobian(xi, self._control, offset) for xi in x])  # (N, D, D)
            out[:, channels] = np.einsum("nsd,nde->nse", h, f)
        return out


def prepare(estimator, offsets: np.ndarray, control, dt: float) -> bool:
    """Before an estimator's next step: each channel's offset (S,) [s] (``frame_offsets``' row) for it.

    Its ``FloorMeasurement`` is wrapped (once) in an ``AsynchronousMeasurement`` and told the frame, its
    particles (if any) as their previous states; False (nothing done) for an estimator without one (cop,
    dead reckoning).  For a filter stepped a frame at a time (``floorloc live``)."""
    holder = estimator
    meas = getattr(estimator, "measurement", None)
    if getattr(meas, "begin_frame", None) is not None:  # a wrapper around the floor's model (filters.bias)
        holder, meas = meas, meas.measurement
    if isinstance(meas, FloorMeasurement):
        meas = holder.measurement = AsynchronousMeasurement(meas, estimator.motion)
    if not isinstance(meas, AsynchronousMeasurement):
        return False
    meas.set_frame(offsets, control, getattr(estimator, "particles", None), dt)
    return True


def bound_from_recording(
    floor: Floor, t: np.ndarray, truth: np.ndarray, controls: np.ndarray, frames_path
) -> np.ndarray:
    """(T,) [m]: the position bound along a simulated truth (t (T,) [s], truth (T, 3)) of readings each at the
    sample times of its recording ``frames_path`` (``t_<id>`` columns), one frame at each truth time.

    FloorlocError (one line, naming the file) for a recording without sample times, or without a frame at
    some truth time."""
    from floorloc.evaluation import frame_intervals
    from floorloc.evaluation.pcrb import position_bound
    from floorloc.io.recordings import read_frames

    frames = read_frames(frames_path, sensor_ids=floor.sensor_ids, extra_columns=_recording_extras(floor))
    if frames.sample_times is None:
        raise FloorlocError(f"{frames_path}: no sample-time columns (t_<id>): the bound needs each reading's time")
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(frames.t, t), 0, len(frames.t) - 1)
    k = np.where((k > 0) & (np.abs(frames.t[k - 1] - t) < np.abs(frames.t[k] - t)), k - 1, k)
    off = np.flatnonzero(np.abs(frames.t[k] - t) > 1e-6)
    if off.size:
        raise FloorlocError(f"{frames_path}: no frame at the ground truth's time {t[off[0]]!r} s (is it that run's?)")
    motion = floor.cfg.motion
    if motion is None:
        raise FloorlocError("the config has no [motion] section, which the PCRB needs")
    offsets = frame_offsets(frames.t, frames.sample_times)[k]
    return position_bound(
        asynchronous_pcrb(
            floor, truth, controls, frame_intervals(t), offsets, motion.velocity_noise, motion.yaw_rate_noise
        )
    )


def _recording_extras(floor: Floor) -> tuple[str, ...]:
    from floorloc.bench.acquisition import recording_columns

    return recording_columns(floor.sensor_ids)


def asynchronous_pcrb(
    floor: Floor,
    truth: np.ndarray,
    controls: np.ndarray,
    dt,
    offsets: np.ndarray,
    velocity_noise: float,
    yaw_rate_noise: float,
    prior_information: np.ndarray | None = None,
) -> np.ndarray:
    """The PCRB of the pose for readings each at its own time on the line between frames (module docstring),
    with known controls.

    As ``floorloc.evaluation.pcrb.pcrb`` (its arguments and units), with offsets (T, S) [s] each channel's
    offset from its frame (``frame_offsets``).  -> P (T, 3, 3) [m^2, m^2, rad^2].

    Frame k's readings depend on x_{k-1} and x_k: channel c through p_c = (1 + a_c) x_k - a_c x_{k-1}, so
    with H_c the floor's Jacobian at p_c, Hc = (1 + a_c) H_c and Hp = -a_c H_c, and (Tichavsky et al. 1998)

        D11 = F^T Q^-1 F + Hp^T R^-1 Hp,  D12 = -F^T Q^-1 + Hp^T R^-1 Hc,  D22 = Q^-1 + Hc^T R^-1 Hc,
        J_k = D22 - D12^T (J_{k-1} + D11)^-1 D12.

    Frame 0 (no frame before it) reads at the truth's pose moved back with the motion's mean.
    """
    from floorloc.evaluation.pcrb import _covariances, _trajectory, uniform_prior_information
    from floorloc.filters.models import ControlledMotion

    motion = ControlledMotion(velocity_noise, yaw_rate_noise)
    truth, controls, dt = _trajectory(truth, controls, dt, 3)
    offsets = np.asarray(offsets, dtype=float)
    T, S = len(truth), len(floor.noise_std)
    if offsets.shape != (T, S):
        raise ValueError(f"offsets must be (T, S) = ({T}, {S}) (got {offsets.shape})")
    base = FloorMeasurement(floor)
    r_inv = np.linalg.inv(base.noise_cov())
    meas = AsynchronousMeasurement(base, motion)
    meas.set_frame(offsets[0], controls[0])
    h0 = meas.jacobian(truth[:1])[0]
    prior = uniform_prior_information(floor) if prior_information is None else prior_information
    J = np.empty((T, 3, 3))
    J[0] = h0.T @ r_inv @ h0 + np.asarray(prior, dtype=float).reshape(3, 3)
    for k in range(1, T):
        a = offsets[k] / dt[k]  # (S,)
        step = truth[k] - truth[k - 1]
        step[2] = (step[2] + np.pi) % (2 * np.pi) - np.pi
        poses = truth[k] + a[:, None] * step  # (S, 3): channel c's pose
        h = base.jacobian(poses)[np.arange(S), np.arange(S)]  # (S, 3): row c of the Jacobian at pose c
        if not np.isfinite(h).all():
            c = int(np.flatnonzero(~np.isfinite(h).all(axis=1))[0])
            floor.check_pose(poses[c])
            raise FloorlocError(f"truth near frame {k}: channel {c}'s pose has a wheel on the plate's edge")
        hc, hp = (1 + a)[:, None] * h, -a[:, None] * h
        f = motion.jacobian(truth[k - 1], controls[k], float(dt[k]))
        qi = np.linalg.inv(motion.noise_cov(float(dt[k])))
        d11 = f.T @ qi @ f + hp.T @ r_inv @ hp
        d12 = -f.T @ qi + hp.T @ r_inv @ hc
        d22 = qi + hc.T @ r_inv @ hc
        jk = d22 - d12.T @ np.linalg.solve(J[k - 1] + d11, d12)
        J[k] = 0.5 * (jk + jk.T)
    return _covariances(J)


@numba.njit(cache=True)
def _two_point_log_likelihood(p0, p1, lam, wheels, loads, grid, coeffs, z, inv_var, log_in, log_out, inv_c2, out):
    """``AsynchronousMeasurement._interpolated`` on an ``InfluenceField``: for each state the readings at its
    two poses p0, p1 (M, 3), channel s interpolated by lam[s], and the per-sensor (max-)mixture of
    ``InfluenceField.pose_log_likelihood`` (sensors with inv_var 0 left out) -> out (M,)."""
    n_sensors = coeffs.shape[2]
    rows = np.empty((2, n_sensors))
    for m in range(p0.shape[0]):
        inside = True
        for r, poses in ((0, p0), (1, p1)):
            for k in range(n_sensors):
                rows[r, k] = 0.0
            cos, sin = np.cos(poses[m, 2]), np.sin(poses[m, 2])
            for w in range(wheels.shape[0]):
                x, y = wheel_xy(poses, m, cos, sin, wheels, w)
                inside &= _add_point_load(x, y, loads[w], grid, coeffs, rows, r)
        acc = 0.0
        for k in range(n_sensors):
            if inv_var[k] == 0.0:
                continue
            h = rows[0, k] + lam[k] * (rows[1, k] - rows[0, k])
            q = (z[k] - h) ** 2 * inv_var[k]
            acc += max(log_in - 0.5 * q, log_out - 0.5 * q * inv_c2)
        out[m] = acc if inside else -np.inf
