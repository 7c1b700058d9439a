"""Several robots: OSPA distance, track-to-robot matching, identity switches, and the joint PCRB.

A *track* is anything with ``t`` (n,) [s] and ``poses`` (n, >= 2) [m, m, ...] attributes (a
``filters.multi.TrackResult``, a ``localization.Trajectory``) or a pair ``(t, poses)``; a set of tracks is a
dict id -> track.  A track is present at a frame time when it has a sample within ``max_dt`` of it (default
half the median frame interval).

* ``ospa``: the optimal sub-pattern assignment distance (Schuhmacher, Vo & Vo 2008) between two point sets;
* ``gospa``: the generalized OSPA (Rahmathullah, Garcia-Fernandez & Svensson 2017) with alpha = 2, split into
  localization, missed and false targets;
* ``ospa_series``, ``gospa_series``: them at every frame between the true robots and the estimated tracks
  present (every frame where a robot or a track exists: a track left behind by a robot lifted off costs the
  cut-off, as the definition and Stone Soup's ``OSPAMetric`` have it);
* ``match_tracks``: which track is which robot (optimal assignment over the whole run);
* ``identity_switches``: how often a robot's nearest track (per frame, optimal assignment) changes;
* ``joint_pcrb``: the posterior Cramer-Rao bound of every robot's state together, from the filter's own
  model objects (``localization.motion_model``, ``filters.multi.RobotMeasurement``, the mass random walk of
  ``filters.multi``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from floorloc.errors import FloorlocError, quote
from floorloc.evaluation.pcrb import pcrb_recursion

#: Process variance [kg^2] of a robot's mass at a payload change the bound is told of: the mass starts afresh.
RESET_MASS_VAR = 1e6


def ospa(truth, est, cutoff: float = 0.1, order: float = 2) -> float:
    """OSPA distance [m] between point sets truth (K, 2) and est (L, 2) [m].

    d = ((min over assignments sum min(d_ij, c)^p + c^p |K - L|) / max(K, L))^(1/p), c = cutoff [m],
    p = order; 0 when both are empty, c when exactly one is.
    """
    if cutoff <= 0 or order < 1:
        raise ValueError(f"cutoff must be > 0 and order >= 1 (got {cutoff}, {order})")
    a = np.asarray(truth, dtype=float).reshape(-1, 2)
    b = np.asarray(est, dtype=float).reshape(-1, 2)
    k, m = len(a), len(b)
    if k == 0 and m == 0:
        return 0.0
    if k == 0 or m == 0:
        return float(cutoff)
    d = np.minimum(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), cutoff) ** order
    rows, cols = linear_sum_assignment(d)
    total = d[rows, cols].sum() + cutoff**order * abs(k - m)
    return float((total / max(k, m)) ** (1.0 / order))


@dataclass(frozen=True)
class Gospa:
    """GOSPA (alpha = 2) between two point sets: distance [m] = (localization + c^p / 2 (missed + false))^(1/p);
    localization [m^p]: the sum of d^p over the assigned pairs (those closer than c); missed: truths without an
    estimate; false: estimates without a truth; assigned: the pairs."""

    distance: float
    localization: float
    missed: int
    false: int
    assigned: int


def gospa(truth, est, cutoff: float = 0.1, order: float = 2) -> Gospa:
    """GOSPA with alpha = 2 between point sets truth (K, 2) and est (L, 2) [m] (module docstring).

    Unlike OSPA it is not divided by max(K, L): each missed or false target adds c^p / 2, each assigned pair
    d^p; a pair at c or farther counts as one missed and one false (c^p, as it would assigned).
    """
    if cutoff <= 0 or order < 1:
        raise ValueError(f"cutoff must be > 0 and order >= 1 (got {cutoff}, {order})")
    a = np.asarray(truth, dtype=float).reshape(-1, 2)
    b = np.asarray(est, dtype=float).reshape(-1, 2)
    loc, pairs = 0.0, 0
    if len(a) and len(b):
        d = np.minimum(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), cutoff) ** order
        rows, cols = linear_sum_assignment(d)
        close = d[rows, cols] < cutoff**order
        loc, pairs = float(d[rows, cols][close].sum()), int(close.sum())
    missed, false = len(a) - pairs, len(b) - pairs
    return Gospa(float((loc + 0.5 * cutoff**order * (missed + false)) ** (1.0 / order)), loc, missed, false, pairs)


def _track(track) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(track, tuple):
        t, p = track
    else:
        t, p = track.t, track.poses
    t = np.asarray(t, dtype=float).ravel()
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[0] != len(t) or p.shape[1] < 2:
        raise ValueError(f"a track needs t (n,) and poses (n, >= 2) (got {t.shape} and {p.shape})")
    order = np.argsort(t, kind="stable")
    return t[order], p[order, :2]


def _default_max_dt(t: np.ndarray) -> float:
    return 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else np.inf


def positions_at(t: np.ndarray, tracks: dict, max_dt: float | None = None) -> dict[str, np.ndarray]:
    """id -> (T, 2) [m] each track's position at the frame times t (T,) [s] (its nearest sample within max_dt),
    NaN where it is absent."""
    t = np.asarray(t, dtype=float).ravel()
    tol = _default_max_dt(t) if max_dt is None else max_dt
    out = {}
    for key, tr in tracks.items():
        tt, p = _track(tr)
        pos = np.full((len(t), 2), np.nan)
        if len(tt):
            i = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
            j = np.clip(i - 1, 0, len(tt) - 1)
            near = np.where(np.abs(tt[j] - t) < np.abs(tt[i] - t), j, i)
            ok = np.abs(tt[near] - t) <= tol + 1e-12
            pos[ok] = p[near[ok]]
        out[key] = pos
    return out


def _sets_at(t, truth: dict, est: dict, max_dt: float | None):
    """Per frame time t (T,) [s]: (the robots' positions (K, 2), the tracks' (L, 2)) present there."""
    t = np.asarray(t, dtype=float).ravel()
    a, b = positions_at(t, truth, max_dt), positions_at(t, est, max_dt)
    for k in range(len(t)):
        pa = np.array([p[k] for p in a.values() if np.isfinite(p[k]).all()]).reshape(-1, 2)
        pb = np.array([p[k] for p in b.values() if np.isfinite(p[k]).all()]).reshape(-1, 2)
        yield pa, pb


def ospa_series(t, truth: dict, est: dict, cutoff: float = 0.1, order: float = 2, max_dt: float | None = None):
    """(T,) OSPA [m] at each frame time t (T,) [s] between the robots of ``truth`` and the tracks of ``est``
    present there (module docstring): 0 where neither is, the cut-off where only one is."""
    return np.array([ospa(pa, pb, cutoff, order) for pa, pb in _sets_at(t, truth, est, max_dt)], dtype=float)


def gospa_series(t, truth: dict, est: dict, cutoff: float = 0.1, order: float = 2, max_dt: float | None = None):
    """[``Gospa``] (alpha = 2) at each frame time t (T,) [s], as ``ospa_series``."""
    return [gospa(pa, pb, cutoff, order) for pa, pb in _sets_at(t, truth, est, max_dt)]


def frame_times(truth: dict, est: dict) -> np.ndarray:
    """(T,) [s] every time at which a robot of ``truth`` or a track of ``est`` has a sample, increasing."""
    ts = [_track(tr)[0] for tr in (*truth.values(), *est.values())]
    ts = [x for x in ts if len(x)]
    return np.unique(np.concatenate(ts)) if ts else np.zeros(0)


def match_tracks(truth: dict, est: dict, cutoff: float = 0.1, t=None, max_dt: float | None = None) -> dict:
    """est id -> truth id: the optimal one-to-one assignment (scipy's linear_sum_assignment) of the tracks to
    the robots, each pair costing its mean min(distance, cutoff) [m] over the frames where either is present
    (cutoff where only one is); pairs that cost cutoff or more are left out.  t (T,): the frame times (default
    every time either set has)."""
    t = frame_times(truth, est) if t is None else np.asarray(t, dtype=float).ravel()
    if not truth or not est or len(t) == 0:
        return {}
    a, b = positions_at(t, truth, max_dt), positions_at(t, est, max_dt)
    tid, eid = list(a), list(b)
    cost = np.empty((len(tid), len(eid)))
    for i, ki in enumerate(tid):
        for j, kj in enumerate(eid):
            pa, pb = a[ki], b[kj]
            here_a, here_b = np.isfinite(pa).all(axis=1), np.isfinite(pb).all(axis=1)
            either = here_a | here_b
            both = here_a & here_b
            d = np.full(len(t), cutoff)
            d[both] = np.minimum(np.linalg.norm(pa[both] - pb[both], axis=1), cutoff)
            cost[i, j] = d[either].mean() if either.any() else cutoff
    rows, cols = linear_sum_assignment(cost)
    return {eid[j]: tid[i] for i, j in zip(rows, cols) if cost[i, j] < cutoff}


def identity_switches(t, truth: dict, est: dict, cutoff: float = 0.1, max_dt: float | None = None) -> int:
    """How many times, over the frame times t (T,) [s], a robot's assigned track changes from one track to
    another (per frame the optimal assignment of the tracks present to the robots present, pairs farther than
    cutoff [m] apart left unassigned; a robot's frames without a track do not count as a change, and a robot
    absent from the truth, lifted off, starts afresh when put down again: any track may then take it)."""
    t = np.asarray(t, dtype=float).ravel()
    a, b = positions_at(t, truth, max_dt), positions_at(t, est, max_dt)
    last: dict = {}
    switches = 0
    for k in range(len(t)):
        ta = [key for key, p in a.items() if np.isfinite(p[k]).all()]
        tb = [key for key, p in b.items() if np.isfinite(p[k]).all()]
        for key in [x for x in last if x not in ta]:  # a robot lifted off: put down again, it is a new one
            del last[key]
        if not ta or not tb:
            continue
        d = np.linalg.norm(np.array([a[x][k] for x in ta])[:, None] - np.array([b[y][k] for y in tb])[None], axis=2)
        rows, cols = linear_sum_assignment(np.minimum(d, cutoff))
        for i, j in zip(rows, cols):
            if d[i, j] >= cutoff:
                continue
            if ta[i] in last and last[ta[i]] != tb[j]:
                switches += 1
            last[ta[i]] = tb[j]
    return switches


# ---------------------------------------------------------------------- the joint bound


def _present_mask(key: str, mask, T: int) -> np.ndarray:
    if mask is None:
        return np.ones(T, dtype=bool)
    mask = np.asarray(mask, dtype=bool).ravel()
    if mask.shape != (T,):
        raise FloorlocError(f"joint_pcrb: present of robot {quote(key)}: {mask.size} frames, expected {T}")
    if not mask.any():
        raise FloorlocError(f"joint_pcrb: robot {quote(key)} is never on the floor")
    return mask


@dataclass(frozen=True)
class JointBound:
    """The joint PCRB of several robots.  full (T, n, n): every state together (per robot x, y, theta [m, m,
    rad], then its mass [kg] when its payload is unknown); slices: id -> its columns; pose: id -> (T, 3, 3) its
    pose block; mass_var: id -> (T,) [kg^2] its mass's bound, None for a known mass."""

    full: np.ndarray
    slices: dict
    pose: dict
    mass_var: dict


def joint_pcrb(
    floor,
    robots,
    truth: dict,
    controls: dict,
    options,
    dt,
    masses: dict | None = None,
    mass_changes: dict | None = None,
    present: dict | None = None,
) -> JointBound:
    """The posterior Cramer-Rao bound of all robots' states together along their true trajectories.

    floor: the ``Floor``; robots: ``filters.multi.RobotSpec`` list; truth: id -> (T, 3) [m, m, rad] true poses
    (rows where ``present`` is False unused); controls: id -> (T, 2) [m/s, rad/s] (row k drives k-1 -> k);
    options: ``localization.Options`` (the motion noise, as the filter is given); dt: (T,) or one float [s];
    masses: id -> (T,) [kg] true total masses (default each robot's ``mass``); mass_changes: id -> frame
    indices where its payload changed (the mass's information starts afresh there, as the filter's does);
    present: id -> (T,) bool, the frames the robot is on the floor (default every frame; a run made with
    ``simulate --present``): its rows of truth, controls and masses elsewhere are not read (may be NaN).

    The same model objects as the filter: ``localization.motion_model(floor, options, True)`` for each pose
    (its Jacobian F and noise Q), ``filters.multi.RobotMeasurement`` at 1 kg for the readings per kg u(x) and
    their Jacobian (the robot's readings are m u(x), so H = [m du/dx, u] for its pose and mass), R =
    diag(noise_std^2), the mass's random walk ``filters.multi.MASS_RANDOM_WALK``.  The readings of all robots
    sum, so H of the joint state is the robots' blocks side by side: where footprints share sensors, the
    robots' errors couple.  The start's prior: uniform over the floor and heading per robot, the payload
    uniform over its range.  A robot put down later starts with that prior at its first frame on the floor
    (as the filter's search does: nothing is known of where it was put down); one lifted off leaves the state
    (its information marginalized out), and its rows of the bound are NaN while it is off the floor.
    FloorlocError when a robot lacks controls or truth, or a pose is off the floor.
    """
    from floorloc.filters.multi import MASS_RANDOM_WALK, RobotMeasurement
    from floorloc.localization import motion_model

    robots = list(robots)
    masses = masses or {}
    mass_changes = mass_changes or {}
    motion = motion_model(floor, options, True)
    ids = [r.id for r in robots]
    for key in ids:
        if key not in truth:
            raise FloorlocError(f"joint_pcrb: no truth for robot {quote(key)}")
        if controls.get(key) is None:
            raise FloorlocError(f"joint_pcrb: robot {quote(key)} has no controls (the bound needs them)")
    T = len(np.asarray(truth[ids[0]]))
    present = {key: _present_mask(key, (present or {}).get(key), T) for key in ids}
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (T,)) if np.ndim(dt) == 0 else np.asarray(dt, dtype=float)
    dims = [3 + (r.payload is not None) for r in robots]
    offsets = np.concatenate([[0], np.cumsum(dims)])
    n = int(offsets[-1])
    S = len(floor.sensor_ids)
    F = np.broadcast_to(np.eye(n), (T, n, n)).copy()
    Q = np.broadcast_to(np.eye(n), (T, n, n)).copy()
    H = np.zeros((T, S, n))
    J0 = np.zeros((n, n))
    lx, ly = floor.cfg.extent
    active = np.zeros((T, n), dtype=bool)
    for r, o, d in zip(robots, offsets, dims):
        on = present[r.id]
        active[:, o : o + d] = on[:, None]
        x = np.asarray(truth[r.id], dtype=float).reshape(T, 3)[on]
        u_ctrl = np.asarray(controls[r.id], dtype=float).reshape(T, 2)
        m = np.broadcast_to(np.asarray(masses.get(r.id, r.mass), dtype=float), (T,))[on]
        meas = RobotMeasurement(floor, r, 1.0)
        du = meas.jacobian(x)  # (T_on, S, 3) readings per kg
        u = meas.predict(x)
        bad = np.flatnonzero(~(np.isfinite(du).all(axis=(1, 2)) & np.isfinite(u).all(axis=1)))
        if bad.size:
            step = int(np.flatnonzero(on)[bad[0]])
            raise FloorlocError(f"joint_pcrb: robot {quote(r.id)} has a wheel off the floor at step {step}")
        H[on, :, o : o + 3] = m[:, None, None] * du
        full = np.full((T, 3), np.nan)
        full[on] = x
        for k in np.flatnonzero(on[1:] & on[:-1]) + 1:  # steps it drives on the floor
            F[k, o : o + 3, o : o + 3] = motion.jacobian(full[k - 1], u_ctrl[k], float(dt[k]))
            Q[k, o : o + 3, o : o + 3] = motion.noise_cov(float(dt[k]))
        J0[o : o + 3, o : o + 3] = np.diag([12.0 / lx**2, 12.0 / ly**2, 3.0 / np.pi**2])
        if d == 4:
            H[on, :, o + 3] = u
            Q[1:, o + 3, o + 3] = MASS_RANDOM_WALK**2 * dt[1:]
            for k in mass_changes.get(r.id, ()):
                if 0 < int(k) < T:
                    Q[int(k), o + 3, o + 3] = RESET_MASS_VAR
            lo, hi = r.mass_range
            J0[o + 3, o + 3] = 12.0 / max(hi - lo, 1e-6) ** 2
    R = np.diag(floor.noise_std**2)
    prior = J0
    J0 = prior + H[0].T @ np.linalg.solve(R, H[0])
    P = pcrb_recursion(F, Q, H, R, J0, active=active, birth=prior)
    slices = {r.id: slice(int(o), int(o + d)) for r, o, d in zip(robots, offsets, dims)}
    pose = {k: P[:, s.start : s.start + 3, s.start : s.start + 3] for k, s in slices.items()}
    mass_var = {
        r.id: (P[:, slices[r.id].start + 3, slices[r.id].start + 3] if d == 4 else None) for r, d in zip(robots, dims)
    }
    return JointBound(P, slices, pose, mass_var)
