"""The particle filter core.  It sees a motion model, a measurement model and an initializer, nothing else.

One ``step(control, z, dt)`` is one filter step: predict (eqs 18-20), weight
(eq 21, in the log domain, eq 22), resample (eqs 23-25) and estimate (eq 26,
with a circular mean for the heading).  The paper's filter is this core with
``resample_threshold=1`` (resample every step), no annealing and no recovery;
``pf`` adds what makes it work in practice, each a switch:

* **annealing** of an update whose likelihood is far narrower than the
  particle cloud (the first frame from a uniform start, a relocalization):
  the likelihood is applied in tempered slices L^b1, L^b2, ... chosen so the
  effective sample size stays at half the particles, with a resampling and a
  Metropolis move under the tempered target after each slice, so particles
  climb to the peak instead of all but one dying;
* **ESS-triggered resampling** (resample only when ESS < threshold N);
* **relocalization** (kidnapped-robot recovery): when even the best particle
  explains the frame far worse than the sensor noise allows (a chi-square
  test), a fresh global cloud is drawn for this frame and adopted if it
  explains the frame markedly better.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from floorloc.filters.base import Estimate, Initializer, MeasurementModel, MotionModel
from floorloc.filters.resampling import effective_sample_size, resampler

log = logging.getLogger(__name__)

# Most tempering slices of one annealed update (a safeguard: ESS-halving slices reach beta = 1 in ~10-20).
_MAX_TEMPERING_STEPS = 60


@dataclass(frozen=True)
class Relocalization:
    """When and how the filter decides it is lost (settings only; the filter counts the frames).

    A frame is suspicious when the best particle's chi-square exceeds
    S + sigmas * sqrt(2 S) + margin (S the readings used); patience: that many
    suspicious frames in a row trigger a global search; improvement: the new
    cloud is adopted if its best chi-square is below ``improvement`` times the old one.
    """

    sigmas: float = 8.0
    margin: float = 20.0
    patience: int = 2
    improvement: float = 0.25

    def threshold(self, n_sensors: int) -> float:
        return n_sensors + self.sigmas * np.sqrt(2.0 * n_sensors) + self.margin


class ParticleFilter:
    """Sequential importance resampling over states (N, D); an ``Estimator``.

    motion, measurement, initializer: the ``filters.base`` Protocols (the motion
    model's ``angular_columns`` are averaged on the circle); the rest are switches
    (module docstring).
    """

    def __init__(
        self,
        motion: MotionModel,
        measurement: MeasurementModel,
        initializer: Initializer,
        n_particles: int,
        rng: np.random.Generator,
        resampling: str = "systematic",
        resample_threshold: float = 1.0,
        anneal: bool = False,
        relocalization: Relocalization | None = None,
        anneal_ess: float = 0.5,
        mh_moves: int = 2,
    ):
        if n_particles < 2:
            raise ValueError(f"need at least 2 particles (got {n_particles})")
        self.motion, self.measurement, self.initializer = motion, measurement, initializer
        self.n = int(n_particles)
        self.rng = rng
        self.resample = resampler(resampling)
        self.resample_threshold = resample_threshold
        self.anneal = anneal
        self.relocalization = relocalization
        self.anneal_ess = anneal_ess
        self.mh_moves = mh_moves
        self.particles: np.ndarray | None = None
        self.log_weights: np.ndarray | None = None
        self.n_resets = 0  # times every weight was zero and the cloud was drawn anew
        self.suspicious_frames = 0  # frames in a row that failed the relocalization's chi-square test

    # ------------------------------------------------------------------ public

    def step(self, control, z: np.ndarray, dt: float) -> Estimate:
        """Advance one frame: control (v, omega) or None, readings z (S,), dt [s]."""
        z = np.asarray(z, dtype=float)
        begin = getattr(self.measurement, "begin_frame", None)  # a model with a state of its own (filters.bias)
        if begin is not None:
            begin(dt, self.log_weights)
        if self.particles is None:
            x, ll = self._global(z)
            return self._finish(x, ll, z, relocalized=False)
        x = self.motion.propagate(self.particles, control, dt, self.rng)
        ll = self.measurement.log_likelihood(x, z)
        lw = self.log_weights + ll
        relocalized = False
        if not np.isfinite(lw).any():  # every particle impossible (off the plate): start again from this frame
            log.warning("all particle weights are zero; reinitializing from this frame")
            self.n_resets += 1
            x, lw = self._global(z)
            ll, relocalized = lw, True
        elif self.relocalization is not None:
            x, lw, ll, relocalized = self._maybe_relocalize(x, lw, ll, z)
        return self._finish(x, lw, z, relocalized=relocalized, chi2_ll=ll)

    def reset(self) -> None:
        """Forget everything; the next step starts from the initializer."""
        self.particles = self.log_weights = None
        self.suspicious_frames = 0

    # ------------------------------------------------------------------ internals

    def _finish(self, x, lw, z, relocalized=False, chi2_ll=None) -> Estimate:
        w = _normalize(lw)
        if not np.isfinite(w).all():  # even a fresh cloud found nothing on the plate
            w = np.full(len(x), 1.0 / len(x))
        ess = effective_sample_size(w)
        mean, cov = weighted_mean_cov(x, w, self.motion.angular_columns)
        chi2 = self._best_chi2(x, chi2_ll if chi2_ll is not None else lw, z)
        resampled = ess < self.resample_threshold * len(x)
        if resampled:
            idx = self.resample(w, self.rng)
            x, lw = x[idx], np.zeros(len(idx))
        else:
            with np.errstate(divide="ignore"):  # a zero weight is a log weight of -inf, on purpose
                lw = np.log(w)
        self.particles, self.log_weights = x, lw
        return Estimate(mean, cov, ess, chi2, resampled, relocalized)

    def _global(self, z):
        """A cloud for frame z from the initializer; annealed if enabled. -> (x, log_weights)."""
        x, log_corr = self.initializer.sample(self.n, z, self.rng)
        ll = self.measurement.log_likelihood(x, z)
        if not self.anneal:
            return x, log_corr + ll
        return self._anneal(x, log_corr, ll, z)

    def _anneal(self, x, log_corr, ll, z):
        """Adaptive tempering from the proposal to prior x likelihood, with resample-move steps."""
        beta, lw, steps = 0.0, log_corr.copy(), 0
        while beta < 1.0 and steps < _MAX_TEMPERING_STEPS:
            delta = _next_temperature(lw, ll, 1.0 - beta, self.anneal_ess * len(x))
            lw = lw + delta * ll
            beta += delta
            steps += 1
            if beta >= 1.0:
                break
            idx = self.resample(_normalize(lw), self.rng)
            x, ll = x[idx], ll[idx]
            lw = np.zeros(len(x))
            x, ll = self._mh_move(x, ll, z, beta)
        return x, lw

    def _mh_move(self, x, ll, z, beta):
        """Random-walk Metropolis under prior(x) L(x)^beta, scaled to the cloud's spread."""
        scale = self.initializer.move_scale(x)
        lp = self.initializer.log_prior(x)
        for _ in range(self.mh_moves):
            prop = x.copy()
            prop[:, : len(scale)] += self.rng.standard_normal((len(x), len(scale))) * scale
            lp_new = self.initializer.log_prior(prop)
            ll_new = self.measurement.log_likelihood(prop, z)
            log_a = (lp_new + beta * ll_new) - (lp + beta * ll)
            accept = np.log(self.rng.random(len(x))) < np.nan_to_num(log_a, nan=-np.inf)
            x = np.where(accept[:, None], prop, x)
            ll = np.where(accept, ll_new, ll)
            lp = np.where(accept, lp_new, lp)
        return x, ll

    def _best_chi2(self, x, ll, z) -> float:
        """The measurement's plain chi-square of the most likely particle."""
        return float(self.measurement.chi2(x[int(np.argmax(ll))][None], z)[0])

    def _maybe_relocalize(self, x, lw, ll, z):
        """-> (x, lw, ll, relocalized): a fresh global cloud after ``patience`` suspicious frames, if it is better."""
        rel = self.relocalization
        chi2 = self._best_chi2(x, ll, z)
        if not chi2 > rel.threshold(self.measurement.n_used(z)):
            self.suspicious_frames = 0
            return x, lw, ll, False
        self.suspicious_frames += 1
        if self.suspicious_frames < rel.patience:
            return x, lw, ll, False
        self.suspicious_frames = 0
        x_new, lw_new = self._global(z)
        ll_new = self.measurement.log_likelihood(x_new, z)
        chi2_new = self._best_chi2(x_new, ll_new, z)
        if chi2_new < rel.improvement * chi2:
            log.info("relocalized: best chi-square %.3g -> %.3g", chi2, chi2_new)
            return x_new, lw_new, ll_new, True
        return x, lw, ll, False


# ---------------------------------------------------------------------- helpers


def _normalize(lw: np.ndarray) -> np.ndarray:
    """Normalized weights from log weights (eq 22 in the log domain)."""
    m = np.max(lw)
    if not np.isfinite(m):
        return np.full(len(lw), np.nan)
    w = np.exp(lw - m)
    return w / w.sum()


def _next_temperature(lw, ll, remaining, target_ess) -> float:
    """Largest increment d <= remaining with ESS(lw + d ll) >= target_ess (bisection)."""
    ll = np.where(np.isfinite(ll), ll, -1e300)

    def ess(d):
        w = _normalize(lw + d * ll)
        return 1.0 / np.sum(w * w)

    if ess(remaining) >= target_ess:
        return remaining
    lo, hi = 0.0, remaining
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if ess(mid) >= target_ess:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-12 * remaining)


def weighted_mean_cov(x: np.ndarray, w: np.ndarray, angular_columns: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (eq 26) and covariance of states x (N, D) with normalized weights w (N,).

    angular_columns: the columns that are angles [rad] (the motion model's).  Their mean is
    circular, atan2(sum w sin, sum w cos), and their deviations are wrapped, so a cloud
    straddling +-pi averages correctly.  -> mean (D,), cov (D, D).
    """
    x = np.ascontiguousarray(x, dtype=float)
    angular = np.zeros(x.shape[1], dtype=np.bool_)
    angular[list(angular_columns)] = True
    mean = np.empty(x.shape[1])
    cov = np.empty((x.shape[1], x.shape[1]))
    _mean_cov(x, np.ascontiguousarray(w, dtype=float), angular, mean, cov)
    return mean, cov


@numba.njit(cache=True)
def _mean_cov(x, w, angular, mean, cov):
    n, d = x.shape
    s, c = np.zeros(d), np.zeros(d)
    for k in range(d):
        mean[k] = 0.0
    for i in range(n):
        for k in range(d):
            if angular[k]:
                s[k] += w[i] * np.sin(x[i, k])
                c[k] += w[i] * np.cos(x[i, k])
            else:
                mean[k] += w[i] * x[i, k]
    for k in range(d):
        if angular[k]:
            mean[k] = np.arctan2(s[k], c[k])
    cov[:, :] = 0.0
    dev = np.empty(d)
    for i in range(n):
        for k in range(d):
            dev[k] = x[i, k] - mean[k]
            if angular[k]:
                dev[k] = (dev[k] + np.pi) % (2.0 * np.pi) - np.pi
        for a in range(d):
            for b in range(a, d):
                cov[a, b] += w[i] * dev[a] * dev[b]
    for a in range(d):
        for b in range(a):
            cov[a, b] = cov[b, a]
