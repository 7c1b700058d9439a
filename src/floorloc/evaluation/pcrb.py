"""The posterior Cramer-Rao bound: the best any estimator of the pose could do, step by step.

``model_pcrb`` runs the recursion of Tichavsky, Muravchik & Nehorai (1998) for the filters' own motion
and measurement model objects, so the bound and the filters share one set of equations; ``pcrb`` is it
for the paper's motion (eqs 18-20) and the floor's readings.  ``position_bound`` and ``heading_bound``
turn the covariance bound into RMS errors, ``rmse_over_pcrb`` compares an estimate with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.evaluation.matching import rmse

if TYPE_CHECKING:  # the floor and the models (numba, the plate) are only needed by pcrb's caller
    from floorloc.filters.base import MeasurementModel, MotionModel
    from floorloc.floor import Floor


def pcrb_recursion(
    F: np.ndarray,
    Q: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    J0: np.ndarray,
    active: np.ndarray | None = None,
    birth: np.ndarray | None = None,
) -> np.ndarray:
    """The recursive posterior Cramer-Rao bound for additive Gaussian noise (Tichavsky et al. 1998).

    x_k = f(x_{k-1}) + w_k, w_k ~ N(0, Q_k); z_k = h(x_k) + v_k, v_k ~ N(0, R), with F_k, H_k
    the Jacobians (here given, evaluated along the truth):

        D11 = F_k^T Q_k^-1 F_k,  D12 = -F_k^T Q_k^-1 = D21^T,  D22 = Q_k^-1 + H_k^T R^-1 H_k,
        J_k = D22 - D21 (J_{k-1} + D11)^-1 D12.

    F (T, n, n): the motion's Jacobians (row 0 unused).
    Q (T, n, n) or (n, n): the motion noise covariance, positive definite (row 0 unused).
    H (T, S, n): the measurement's Jacobians.
    R (S, S): the measurement noise covariance, positive definite.
    J0 (n, n): the information about x_0 (its measurement and any prior), positive semi-definite: the
    recursion needs no inverse of J_{k-1}.
    active (T, n) bool, optional: the components that exist at each step (a robot put down late or lifted off
    early).  A component leaves the state when it stops being active (its information is marginalized out:
    the Schur complement), and one that becomes active at step k > 0 starts afresh with the prior information
    ``birth`` (n, n) (its block; the recursion adds H_k's information).  J0 then covers the components active
    at step 0.  F and Q must not couple a continuing component with one that enters or leaves (per robot
    blocks do not); rows of F, Q and H of inactive components are not read.
    -> P (T, n, n) = J_k^-1, the bound on the covariance of any unbiased estimator of x_k; with ``active``,
    NaN in the rows and columns of the components inactive at step k.
    For a linear-Gaussian system this is the Kalman filter's covariance, exactly.
    FloorlocError if some J_k is singular (the data do not fix the state at that step).
    """
    if active is not None and not np.all(active):
        return _pcrb_windows(F, Q, H, R, J0, np.asarray(active, dtype=bool), birth)
    F = np.asarray(F, dtype=float)
    H = np.asarray(H, dtype=float)
    T, n = F.shape[0], F.shape[1]
    Q = np.broadcast_to(np.asarray(Q, dtype=float), (T, n, n))
    q_inv = np.linalg.inv(Q[1:]) if T > 1 else np.zeros((0, n, n))
    r_inv = np.linalg.inv(np.asarray(R, dtype=float))
    info_z = np.einsum("tsi,sr,trj->tij", H, r_inv, H)  # H^T R^-1 H per step
    J = np.empty((T, n, n))
    J[0] = np.asarray(J0, dtype=float)
    for k in range(1, T):
        qi, f = q_inv[k - 1], F[k]
        d12 = -f.T @ qi
        d11 = -d12 @ f
        d22 = qi + info_z[k]
        jk = d22 - d12.T @ np.linalg.solve(J[k - 1] + d11, d12)
        J[k] = 0.5 * (jk + jk.T)
    return _covariances(J)


def _pcrb_windows(F, Q, H, R, J0, active: np.ndarray, birth) -> np.ndarray:
    """``pcrb_recursion`` over a state whose components come and go (``active`` (T, n))."""
    F = np.asarray(F, dtype=float)
    H = np.asarray(H, dtype=float)
    T, n = F.shape[0], F.shape[1]
    if active.shape != (T, n):
        raise ValueError(f"active must be (T, n) = ({T}, {n}) (got {active.shape})")
    if birth is None:
        raise ValueError("active needs birth, the prior information of a component put down after step 0")
    birth = np.asarray(birth, dtype=float).reshape(n, n)
    Q = np.broadcast_to(np.asarray(Q, dtype=float), (T, n, n))
    r_inv = np.linalg.inv(np.asarray(R, dtype=float))
    P = np.full((T, n, n), np.nan)
    J_prev = np.zeros((0, 0))
    for k in range(T):
        cur = np.flatnonzero(active[k])
        if k == 0:  # J0 holds the first measurement's information
            Jk = np.asarray(J0, dtype=float)[np.ix_(cur, cur)].copy()
        else:
            Hk = H[k][:, cur]
            Jk = Hk.T @ r_inv @ Hk
            prev = np.flatnonzero(active[k - 1])
            keep = np.isin(prev, cur)  # of the previous components, those that go on
            Jm = J_prev
            if not keep.all():  # lifted off: marginalize them out of the information (Schur complement)
                a, b = np.flatnonzero(keep), np.flatnonzero(~keep)
                Jm = Jm[np.ix_(a, a)] - Jm[np.ix_(a, b)] @ np.linalg.solve(Jm[np.ix_(b, b)], Jm[np.ix_(b, a)])
            go_on = prev[keep]
            at = np.searchsorted(cur, go_on)
            if go_on.size:
                ix = np.ix_(go_on, go_on)
                qi = np.linalg.inv(Q[k][ix])
                f = F[k][ix]
                d12 = -f.T @ qi
                d11 = -d12 @ f
                Jk[np.ix_(at, at)] += qi - d12.T @ np.linalg.solve(Jm + d11, d12)
            new = np.flatnonzero(~np.isin(cur, prev))  # put down at k: the start's prior
            Jk[np.ix_(new, new)] += birth[np.ix_(cur[new], cur[new])]
        Jk = 0.5 * (Jk + Jk.T)
        J_prev = Jk
        if cur.size:
            try:
                Pk = _covariances(Jk[None])[0]
            except FloorlocError as exc:
                raise FloorlocError(str(exc).replace("step 0", f"step {k}")) from None
            P[k][np.ix_(cur, cur)] = Pk
    return P


def _covariances(J: np.ndarray) -> np.ndarray:
    eig = np.linalg.eigvalsh(J)
    singular = np.flatnonzero(eig[:, 0] <= 1e-12 * np.maximum(eig[:, -1], 1e-300))
    if singular.size:
        k = int(singular[0])
        raise FloorlocError(
            f"the Fisher information is singular at step {k} (eigenvalues {eig[k].tolist()}): "
            "the measurements and the motion do not determine the pose there"
        )
    P = np.linalg.inv(J)
    return 0.5 * (P + np.swapaxes(P, 1, 2))


def model_pcrb(
    motion: MotionModel,
    measurement: MeasurementModel,
    truth: np.ndarray,
    controls: np.ndarray | None,
    dt,
    prior_information: np.ndarray,
) -> np.ndarray:
    """The posterior Cramer-Rao bound of the state along a true trajectory, for the filters' own models.

    motion: a ``filters.base.MotionModel`` (its ``jacobian`` F_k and ``noise_cov`` Q_k).
    measurement: a ``MeasurementModel`` (its ``jacobian`` H_k and ``noise_cov`` R).
    These are the objects the filters run on, so the bound and the filters share one set of equations.
    truth (T, D): the true states.
    controls (T, C) or None: row k drives the motion from step k-1 to k (row 0 unused).
    dt (T,) [s] (row 0 unused) or one float: the step lengths.
    prior_information (D, D): the information about x_0 beyond its measurement (positive semi-definite).
    -> P (T, D, D): E[(x_hat_k - x_k)(x_hat_k - x_k)^T] >= P_k for any unbiased estimator of x_k
    from the measurements z_0..z_k and the controls.

    The expectations over the true state in D11, D12 and D22 are evaluated at the given truth
    (F and H along the trajectory): the usual bound "for a given truth" rather than the average
    over all trajectories the process could produce.  J_0 is the first measurement's information
    H_0^T R^-1 H_0 plus the prior's.  An angle error is treated as a real number, which is right
    once the bound is well below pi.  FloorlocError if H is not finite at some step.
    """
    truth, controls, dt = _trajectory(truth, controls, dt, motion.state_dim)
    T, n = truth.shape
    F = np.broadcast_to(np.eye(n), (T, n, n)).copy()
    Q = np.broadcast_to(np.eye(n), (T, n, n)).copy()  # row 0 unused (no step into x_0); keeps the batch inverse finite
    for k in range(1, T):
        u = None if controls is None else controls[k]
        F[k] = motion.jacobian(truth[k - 1], u, float(dt[k]))
        Q[k] = motion.noise_cov(float(dt[k]))
    H = measurement.jacobian(truth)
    bad = np.flatnonzero(~np.isfinite(H).all(axis=(1, 2)))
    if bad.size:
        k = int(bad[0])
        raise FloorlocError(
            f"truth[{k}] = ({', '.join(f'{v:.6g}' for v in truth[k])}) has a wheel on the plate's edge: "
            "no derivative of the readings there"
        )
    R = measurement.noise_cov()
    J0 = H[0].T @ np.linalg.solve(R, H[0]) + np.asarray(prior_information, dtype=float).reshape(n, n)
    return pcrb_recursion(F, Q, H, R, J0)


def pcrb(
    floor: Floor,
    truth: np.ndarray,
    controls: np.ndarray,
    dt,
    velocity_noise: float,
    yaw_rate_noise: float,
    prior_information: np.ndarray | None = None,
) -> np.ndarray:
    """The posterior Cramer-Rao bound of the pose along a true trajectory on this floor, with known controls.

    ``model_pcrb`` for the models the filters use with controls: the paper's motion (eqs 18-20,
    ``ControlledMotion(velocity_noise, yaw_rate_noise)``) and the floor's readings
    (``FloorMeasurement(floor)``: h = ``Floor.pose_readings``, R = diag(noise_std^2), H by central
    differences of the exact FEM readings).

    floor: the ``Floor`` the robot drives on.
    truth (T, 3) [m, m, rad]: the true poses.
    controls (T, 2) [m/s, rad/s]: (v, omega); row k drives the motion from step k-1 to k (row 0 unused).
    dt (T,) [s] (row 0 unused) or one float: the step lengths.
    velocity_noise [m/s], yaw_rate_noise [rad/s]: sigma_v and sigma_omega (the config's ``[motion]``).
    prior_information (3, 3): information about x_0 beyond its measurement (default: that of the
    filters' uniform start, ``uniform_prior_information``).
    -> P (T, 3, 3) [m^2, m^2, rad^2].

    The filters start uniform over the plate and the heading, which has no Fisher information
    proper; the uniform prior's inverse variance (L^2/12 per axis, pi^2/3 for the heading) is
    negligible whenever one frame pins the pose, and what keeps J_0 invertible when it does not
    (a robot at the centre of a 2 x 2 grid shows no heading).  OffPlateError naming the wheel if
    the truth puts one off the plate.
    """
    from floorloc.filters.models import ControlledMotion, FloorMeasurement  # numba: only when a bound is asked for

    if velocity_noise <= 0 or yaw_rate_noise <= 0:
        raise ValueError("velocity_noise and yaw_rate_noise must be > 0")
    truth = np.asarray(truth, dtype=float)
    if truth.ndim == 2 and truth.shape[1] == 3 and truth.shape[0] and np.isfinite(truth).all():
        off = np.flatnonzero(np.isnan(floor.pose_readings(truth)).any(axis=1))
        if off.size:
            floor.check_pose(truth[off[0]])  # raises OffPlateError naming the wheel
    if prior_information is None:
        prior_information = uniform_prior_information(floor)
    motion = ControlledMotion(velocity_noise, yaw_rate_noise)
    return model_pcrb(motion, FloorMeasurement(floor), truth, controls, dt, prior_information)


def uniform_prior_information(floor: Floor) -> np.ndarray:
    """(3, 3) inverse variances of a pose uniform over the plate and the heading: 12/L^2 and 3/pi^2."""
    lx, ly = floor.cfg.extent
    return np.diag([12.0 / lx**2, 12.0 / ly**2, 3.0 / np.pi**2])


def position_bound(P: np.ndarray) -> np.ndarray:
    """sqrt(P_xx + P_yy): the bound on the RMS position error, P (T, 3, 3) -> (T,) [m]."""
    P = np.asarray(P, dtype=float)
    return np.sqrt(P[:, 0, 0] + P[:, 1, 1])


def heading_bound(P: np.ndarray) -> np.ndarray:
    """sqrt(P_thth): the bound on the RMS heading error, P (T, 3, 3) -> (T,) [rad]."""
    return np.sqrt(np.asarray(P, dtype=float)[:, 2, 2])


def rmse_over_pcrb(pos_err: np.ndarray, bound: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMSE of the position error over the mask / sqrt(mean(P_xx + P_yy) over the mask).

    pos_err (T,) [m]: the position errors.
    bound (T,) [m]: ``position_bound(P)`` at the same steps.
    mask (T,) bool: the steps to use (default all; e.g. the steps after convergence).

    1 is the best any unbiased
    estimator can do on average over many runs; a single run scatters around its value.
    """
    pos_err = np.asarray(pos_err, dtype=float).ravel()
    bound = np.asarray(bound, dtype=float).ravel()
    if pos_err.shape != bound.shape:
        raise ValueError(f"pos_err and bound must have one length (got {pos_err.size} and {bound.size})")
    m = np.ones(pos_err.size, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).ravel()
    if m.shape != pos_err.shape:
        raise ValueError(f"mask must have the length of pos_err (got {m.size}, expected {pos_err.size})")
    if not m.any():
        raise FloorlocError("rmse_over_pcrb: the mask selects no steps")
    return rmse(pos_err[m]) / float(np.sqrt(np.mean(bound[m] ** 2)))


def _trajectory(truth, controls, dt, state_dim: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    truth = np.asarray(truth, dtype=float)
    if truth.ndim != 2 or truth.shape[1] != state_dim or truth.shape[0] == 0:
        raise ValueError(f"truth must be (T, {state_dim}) with T >= 1 (got {truth.shape})")
    T = truth.shape[0]
    if controls is not None:
        controls = np.asarray(controls, dtype=float)
        if controls.ndim != 2 or controls.shape[0] != T:
            raise ValueError(f"controls must be (T, C) with T = {T} (got {controls.shape})")
    dt = np.asarray(dt, dtype=float)
    dt = np.full(T, float(dt)) if dt.ndim == 0 else dt
    if dt.shape != (T,):
        raise ValueError(f"dt must be a float or (T,) = ({T},) (got {dt.shape})")
    if T > 1 and not (dt[1:] > 0).all():
        raise ValueError("dt must be > 0 (rows 1..T-1)")
    for name, a in (("truth", truth), ("controls", controls), ("dt", dt[1:])):
        if a is not None and not np.isfinite(a).all():
            raise FloorlocError(f"{name}: {int((~np.isfinite(a)).sum())} values are not finite numbers")
    return truth, controls, dt
