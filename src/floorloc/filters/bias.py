"""Zero drift: each channel's bias as a state, estimated online and marginalized analytically (Rao-Blackwellized).

A load cell's zero wanders (``floorloc.hx711.HX711Model``: a random walk of intensity ``drift_rate`` [N/sqrt(s)]),
so after an hour without a re-tare the readings are z = h(x) + b + v with a bias b (S,) of a few tenths of a
newton, ten times the white noise.  The readings are linear in b and b does not depend on the pose, so b is not
sampled: one Gaussian b ~ N(b_hat, P) (P (S, S) full) is shared by every particle, a Kalman filter beside the
particle filter:

* prediction: P += drift_rate^2 dt I (independent random walks);
* the particles' likelihood, b marginalized: p(z | x_i) = N(z; h(x_i) + b_hat, R + P), exact for a Gaussian b;
  the per-sensor (robust) likelihood of the wrapped model, so with diag(P) added to R (P's off-diagonal part
  is left out of the particle weights only);
* update: b's marginal given z with the pose marginalized over the propagated (prior) cloud, the readings'
  mean h_bar and covariance C = Cov_w(h(x_i)) under the prior weights: the innovation z - h_bar - b_hat,
  S = R + P + C, K = P S^-1, b_hat += K (z - h_bar - b_hat), P -= K S K^T.  C is what keeps a bias the pose
  can explain (a reading pattern the robot moving would make) from being taken for drift.  For readings linear
  in the pose this is the exact marginal update of b.

The approximation is that the pose-bias correlation a frame leaves is not carried to the next (the particles
and b are kept independent): each frame's two marginals are right, their joint is not.  Measured on a bias
ramp 25x faster than the HX711's drift (tests/test_drift.py) the bias error is ~1.4x its std (NEES 2.1 per
channel); the exact alternative, one Kalman mean per particle (the same P for all: H_b = I), loses that
correlation too once resampling has given every particle one ancestor.  Channels whose innovation is beyond
``GATE`` sigmas (a misread, a cloud that lost the robot) or NaN are not updated that frame.

``BiasMeasurement`` wraps a measurement model (``FloorMeasurement``, or an ``AsynchronousMeasurement``: each
channel at its own time, which it may be given afterwards through its ``measurement`` attribute) and keeps
(b_hat, P).  The particle filter calls ``begin_frame(dt, log_weights)`` at the start of each step (a model
without it is stepped as before); the step's first likelihood (the propagated particles) gives the update,
applied at the next frame's start or when ``bias`` is read.
"""

from __future__ import annotations

import numpy as np

from floorloc.filters.models import FloorMeasurement
from floorloc.hx711 import HX711Model

#: Innovation beyond this many standard deviations (of sigma^2 + P + the cloud's spread): the channel is not
#: updated this frame (a misread, or a cloud that has lost the robot).
GATE = 5.0


def default_drift_rate() -> float:
    """[N/sqrt(s)] the HX711 model's zero-drift random walk (3e-4 of a 20 kg cell's full scale after 5 min)."""
    return HX711Model().drift_rate


class BiasMeasurement:
    """A measurement model with a per-channel bias b (S,) [N] marginalized out (module docstring).

    measurement: the model of the unbiased readings (``FloorMeasurement`` or ``AsynchronousMeasurement``);
    drift_rate [N/sqrt(s)]: the random walk's intensity; initial_std [N]: b's std at the start (0: a fresh tare).
    ``bias`` (S,) [N] and ``bias_var`` (S,) [N^2]: the estimate, after the last frame's update.
    """

    def __init__(self, measurement, drift_rate: float | None = None, initial_std: float = 0.0):
        self.measurement = measurement
        self.drift_rate = default_drift_rate() if drift_rate is None else float(drift_rate)
        if not (self.drift_rate >= 0 and np.isfinite(self.drift_rate)):
            raise ValueError(f"drift_rate must be finite and >= 0 (got {drift_rate})")
        self._floor = measurement if isinstance(measurement, FloorMeasurement) else measurement.base
        self._var0 = self._floor.noise_std**2  # sigma^2 (S,)
        s = len(self._var0)
        self._b = np.zeros(s)
        self._pc = np.eye(s) * float(initial_std) ** 2  # (S, S) P, full: the update correlates the channels
        self._p = np.diag(self._pc).copy()
        self._prior_lw: np.ndarray | None = None
        self._pending: tuple | None = None
        self._set_noise()

    # the bias state ------------------------------------------------------------------------------

    @property
    def bias(self) -> np.ndarray:
        """(S,) [N] b_hat after the last frame."""
        self._apply()
        return self._b.copy()

    @property
    def bias_var(self) -> np.ndarray:
        """(S,) [N^2] diag(P) after the last frame."""
        self._apply()
        return self._p.copy()

    @property
    def bias_cov(self) -> np.ndarray:
        """(S, S) [N^2] P after the last frame."""
        self._apply()
        return self._pc.copy()

    def carry_bias(self, other) -> None:
        """Take over another ``BiasMeasurement``'s estimate (a filter replaced mid-run); anything else: nothing."""
        if isinstance(other, BiasMeasurement) and other.n_sensors == self.n_sensors:
            other._apply()
            self._b, self._pc, self._p = other._b.copy(), other._pc.copy(), other._p.copy()
            self._set_noise()

    def begin_frame(self, dt: float, log_weights: np.ndarray | None) -> None:
        """A new frame: the last frame's update applied, the random walk over dt [s]; log_weights (N,): the
        particles' weights before this frame (None: no cloud yet, no update from this frame)."""
        self._apply()
        self._pc = self._pc + np.eye(len(self._p)) * self.drift_rate**2 * max(float(dt), 0.0)
        self._p = np.diag(self._pc).copy()
        self._prior_lw = None if log_weights is None else np.asarray(log_weights, dtype=float)
        self._set_noise()

    def _set_noise(self) -> None:
        var = self._var0 + self._p
        self.noise_std = np.sqrt(var)
        self.inv_var = 1.0 / var
        self._floor.inv_var = self.inv_var  # the wrapped model's per-sensor weights: sigma^2 + P
        if hasattr(self.measurement, "inv_var"):
            self.measurement.inv_var = self.inv_var

    def _apply(self) -> None:
        """The pending update (the last frame's predicted readings over the prior cloud) into (b_hat, P)."""
        if self._pending is None:
            return
        z, h_bar, h_cov = self._pending
        self._pending = None
        innov = z - h_bar - self._b
        ok = np.isfinite(innov)
        spread = np.diag(h_cov)
        ok &= np.abs(np.nan_to_num(innov)) <= GATE * np.sqrt(self._var0 + np.diag(self._pc) + spread)
        if not ok.any():
            return
        i = np.flatnonzero(ok)
        p_i = self._pc[:, i]  # (S, s) Cov(b, b_i)
        s_mat = self._pc[np.ix_(i, i)] + h_cov[np.ix_(i, i)] + np.diag(self._var0[i])
        gain = np.linalg.solve(s_mat, p_i.T).T  # (S, s) = P[:, i] S^-1
        self._b = self._b + gain @ innov[i]
        pc = self._pc - gain @ p_i.T
        self._pc = 0.5 * (pc + pc.T)
        self._p = np.diag(self._pc).copy()

    def _update_from(self, h: np.ndarray, z: np.ndarray) -> None:
        """The update's statistics from the propagated cloud h (N, S) under its prior weights."""
        lw = self._prior_lw
        self._prior_lw = None
        live = np.isfinite(lw) & np.isfinite(h).all(axis=1)
        if not live.any():
            return
        w = np.exp(lw[live] - lw[live].max())
        w /= w.sum()
        hw = h[live]
        h_bar = w @ hw
        d = hw - h_bar
        self._pending = (np.asarray(z, dtype=float), h_bar, (w[:, None] * d).T @ d)

    # the MeasurementModel protocol ---------------------------------------------------------------

    @property
    def n_sensors(self) -> int:
        return len(self._var0)

    def set_frame(self, *args, **kwargs):
        """Forwarded to an ``AsynchronousMeasurement`` inside."""
        return self.measurement.set_frame(*args, **kwargs)

    def weights_for(self, z: np.ndarray) -> np.ndarray:
        return self.measurement.weights_for(z)

    def n_used(self, z: np.ndarray) -> int:
        return self.measurement.n_used(z)

    def noise_cov(self) -> np.ndarray:
        """R + P (S, S) [N^2]: the noise of a reading with the bias marginalized."""
        return np.diag(self._var0 + self._p)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(N, D) -> (N, S): the readings with the estimated bias."""
        return self.measurement.predict(x) + self._b

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        return self.measurement.jacobian(x)

    def chi2(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return self.measurement.chi2(x, np.asarray(z, dtype=float) - self._b)

    def log_likelihood(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """log N(z; h(x) + b_hat, R + P) per state (the wrapped model's robust mixture), (N, D) -> (N,).

        The first call of a frame with a cloud (``begin_frame``'s log_weights) is the propagated particles':
        their predicted readings, weighted, are the bias update's."""
        z = np.asarray(z, dtype=float)
        if self._prior_lw is None or len(self._prior_lw) != len(x):
            return self.measurement.log_likelihood(x, z - self._b)
        h = self.measurement.predict(x)  # (N, S), NaN rows off the plate
        f = self._floor
        weights = f.weights_for(z)
        q = (np.nan_to_num(z - self._b) - h) ** 2 * weights
        if f.outlier_prob > 0:
            inlier = np.log1p(-f.outlier_prob) - 0.5 * q
            outlier = np.log(f.outlier_prob / f.outlier_scale) - 0.5 * q / f.outlier_scale**2
            terms = np.where(weights > 0, np.maximum(inlier, outlier), 0.0)
        else:
            terms = np.where(weights > 0, -0.5 * q, 0.0)
        ll = terms.sum(axis=1)
        ll[~np.isfinite(h).all(axis=1)] = -np.inf  # a wheel off the plate
        self._update_from(h, z)
        return ll
