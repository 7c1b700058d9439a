"""Single-frame Cramer-Rao bounds and ambiguity over the floor, from the filters' own measurement model.

One frame's Fisher information is J = H^T R^-1 H + J0: H (S, 3) the Jacobian of the readings with respect
to (x, y, theta) (``FloorMeasurement.jacobian``), R = diag(noise_std^2) (``FloorMeasurement.noise_cov``)
and J0 a weak prior, so a direction no sensor sees shows as the prior's 1 cm / 0.1 rad rather than
infinity.  It is the first step of ``evaluation.pcrb.model_pcrb`` with that prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from floorloc.errors import FloorlocError

#: The weak prior of one frame: 1 cm in x and y, 0.1 rad in heading (inverse variances, [1/m^2, 1/m^2, 1/rad^2]).
WEAK_PRIOR = np.diag([1.0 / 0.01**2, 1.0 / 0.01**2, 1.0 / 0.1**2])
#: Poses count as different when at least this far apart [m] or this much turned [rad] (ambiguity map).
MIN_SEPARATION = 0.05
MIN_TURN = np.deg2rad(10.0)
#: Wheels must stay this far inside the floor [m] so the Jacobian's central differences stay on it.
_EDGE_MARGIN = 1e-5


def frame_covariance(H: np.ndarray, noise_std: np.ndarray, prior: np.ndarray = WEAK_PRIOR) -> np.ndarray:
    """The single-frame bound P = (H^T R^-1 H + J0)^-1.

    H (M, S, 3) [N/m, N/m, N/rad or Pa/..]: the readings' Jacobians; noise_std (S,) [N or Pa];
    prior (3, 3): J0 -> P (M, 3, 3) [m^2, m^2, rad^2].
    """
    Hw = np.asarray(H, dtype=float) / np.asarray(noise_std, dtype=float)[None, :, None]
    J = np.einsum("msi,msj->mij", Hw, Hw) + np.asarray(prior, dtype=float)
    P = np.linalg.inv(J)
    return 0.5 * (P + np.swapaxes(P, 1, 2))


def position_bound(P: np.ndarray) -> np.ndarray:
    """sqrt(P_xx + P_yy) (M,) [m] of covariances P (M, 3, 3)."""
    return np.sqrt(P[:, 0, 0] + P[:, 1, 1])


def reachable(extent, wheels: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Whether every wheel is on the floor [0, Lx] x [0, Ly] (a hair inside): poses (M, 3), wheels (n, 2) -> (M,)."""
    from floorloc.robot import wheel_positions

    w = wheel_positions(poses, wheels)
    lx, ly = extent
    m = _EDGE_MARGIN
    return ((w[..., 0] >= m) & (w[..., 0] <= lx - m) & (w[..., 1] >= m) & (w[..., 1] <= ly - m)).all(axis=1)


def position_box(extent, wheels: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Where the robot's reference point may be at each heading with every wheel on the floor, edges included.

    At a fixed heading the wheels move rigidly with (x, y), so the reachable positions are a rectangle:
    extent (Lx, Ly) [m], wheels (n, 2) [m], theta (M,) [rad] -> (M, 4) [m] rows (x0, x1, y0, y1); empty
    (x1 < x0 or y1 < y0) at a heading where the robot does not fit.
    """
    th = np.asarray(theta, dtype=float).reshape(-1)
    w = np.asarray(wheels, dtype=float)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    wx = c * w[:, 0] - s * w[:, 1]
    wy = s * w[:, 0] + c * w[:, 1]
    lx, ly = extent
    return np.column_stack([-wx.min(axis=1), lx - wx.max(axis=1), -wy.min(axis=1), ly - wy.max(axis=1)])


def half_turn_offset(wheels: np.ndarray, loads: np.ndarray, tol: float = 1e-9) -> np.ndarray | None:
    """The body point a (2,) [m] the robot is symmetric about under a half turn, or None if it is not.

    wheels (n, 2) [m], loads (n,) [N].  Turned by pi about a, every wheel lands on a wheel of the same
    load; the twin of pose (x, y, theta) is then (x, y) + 2 R(theta) a, theta + pi, with the same readings.
    """
    w = np.asarray(wheels, dtype=float)
    f = np.asarray(loads, dtype=float)
    a = (f @ w) / f.sum()  # the centre of the loads is the only possible centre
    turned = 2 * a - w
    scale = tol * max(1.0, np.abs(w).max())
    for p, load in zip(turned, f):
        d = np.hypot(*(w - p).T)
        j = int(np.argmin(d))
        if d[j] > scale or abs(f[j] - load) > tol * max(1.0, abs(load)):
            return None
    return a


def twin_poses(poses: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The half-turn twins (M, 3) of poses (M, 3) for a robot symmetric about body point ``offset`` (2,)."""
    p = np.array(poses, dtype=float)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    p[:, 0] += 2 * (c * offset[0] - s * offset[1])
    p[:, 1] += 2 * (s * offset[0] + c * offset[1])
    p[:, 2] = p[:, 2] + np.pi
    return p


def ambiguity(
    poses: np.ndarray,
    readings: np.ndarray,
    noise_std: np.ndarray,
    twins: np.ndarray | None = None,
    chunk: int = 512,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pose the smallest chi^2 between its noise-free readings and those of any other pose of the set at
    least ``MIN_SEPARATION`` away or ``MIN_TURN`` turned; poses near its half-turn twin are left out.

    poses (M, 3) [m, m, rad]; readings (M, S) [N or Pa], noise-free; noise_std (S,);
    twins (M, 3) or None: each pose's half-turn twin.
    -> (chi2 (M,), index (M,) of the closest such pose, twin_chi2 (M,): chi^2 to the nearest pose of the set
    within the separation of the twin; NaN without twins).
    """
    z = np.asarray(readings, dtype=float) / np.asarray(noise_std, dtype=float)
    sq = np.einsum("ms,ms->m", z, z)
    m = len(z)
    best = np.full(m, np.inf)
    arg = np.full(m, -1)
    twin_chi2 = np.full(m, np.nan)
    # "Near" by products, not by pairwise hypot and angle wrapping (ten times faster): |p - q|^2 < d^2 and
    # cos(theta - phi) > cos(turn); the slack keeps a pose exactly one grid step away counted as away.
    sep2, cos_turn = MIN_SEPARATION**2 * (1 - 1e-9), np.cos(MIN_TURN) + 1e-12
    xy, uv = poses[:, :2], np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    xy2 = np.einsum("mi,mi->m", xy, xy)

    def near(other):  # other (c, 3) -> (c, M) bool
        oxy = other[:, :2]
        d2 = np.einsum("ci,ci->c", oxy, oxy)[:, None] + xy2[None, :] - 2.0 * oxy @ xy.T
        ouv = np.column_stack([np.cos(other[:, 2]), np.sin(other[:, 2])])
        return (d2 < sep2) & (ouv @ uv.T > cos_turn)

    for i0 in range(0, m, chunk):
        sl = slice(i0, min(m, i0 + chunk))
        d2 = sq[sl, None] + sq[None, :] - 2.0 * z[sl] @ z.T  # (c, M)
        np.maximum(d2, 0.0, out=d2)
        close = near(poses[sl])
        if twins is not None:
            at_twin = near(twins[sl])
            tw = np.where(at_twin, d2, np.inf).min(axis=1)
            twin_chi2[sl] = np.where(np.isfinite(tw), tw, np.nan)
            close |= at_twin
        d2[close] = np.inf
        arg[sl] = np.argmin(d2, axis=1)
        best[sl] = d2[np.arange(d2.shape[0]), arg[sl]]
    return best, arg, twin_chi2


@dataclass(frozen=True)
class BoundMap:
    """Single-frame bounds and ambiguity on a grid of robot poses; NaN where a wheel would be off the floor.

    xs (nx,), ys (ny,) [m]: the body origin's positions; headings (H,) [rad];
    position (ny, nx, H) [m]: sqrt(P_xx + P_yy); heading (ny, nx, H) [rad]: sqrt(P_thth);
    ambiguity (ny, nx, H): smallest chi^2 to a pose >= 5 cm or 10 degrees away (its twin left out);
    ambiguity_pose (ny, nx, H, 3): that pose; twin (ny, nx, H): chi^2 to the half-turn twin (NaN if the
    robot has none, or it is off the floor).
    """

    xs: np.ndarray
    ys: np.ndarray
    headings: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    ambiguity: np.ndarray
    ambiguity_pose: np.ndarray
    twin: np.ndarray
    symmetric: bool

    def summary(self) -> dict[str, np.ndarray]:
        """(ny, nx) maps: mean and worst over the reachable headings of the position [m] and heading [rad]
        bounds, and the smallest ambiguity chi^2; NaN where no heading fits."""
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN positions stay NaN
            return {
                "position_mean": np.nanmean(self.position, axis=2),
                "position_worst": np.nanmax(self.position, axis=2),
                "heading_mean": np.nanmean(self.heading, axis=2),
                "heading_worst": np.nanmax(self.heading, axis=2),
                "ambiguity_min": np.nanmin(self.ambiguity, axis=2),
            }


def pose_grid(extent, resolution: float, n_headings: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """xs (nx,), ys (ny,) [m] spanning the floor at ``resolution`` and n_headings headings [rad] from 0."""
    if not resolution > 0:
        raise FloorlocError(f"--resolution: must be > 0 m (got {resolution:g})")
    lx, ly = extent
    nx, ny = int(round(lx / resolution)) + 1, int(round(ly / resolution)) + 1
    if nx * ny * n_headings > 2_000_000:
        raise FloorlocError(f"--resolution: {resolution:g} m gives {nx * ny:,} positions, too many (at most ~50,000)")
    return np.linspace(0, lx, nx), np.linspace(0, ly, ny), np.arange(n_headings) * (2 * np.pi / n_headings)


def bound_map(floor, resolution: float = 0.05, n_headings: int = 36, prior: np.ndarray = WEAK_PRIOR) -> BoundMap:
    """The single-frame bound and ambiguity maps of ``floor`` (a ``floorloc.floor.Floor`` with a robot).

    resolution [m]: grid step of the robot's position; n_headings: headings per position (10 degrees at 36).
    """
    from floorloc.filters.models import FloorMeasurement

    xs, ys, th = pose_grid(floor.cfg.extent, resolution, n_headings)
    gy, gx, gt = np.meshgrid(ys, xs, th, indexing="ij")
    poses = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    robot = floor.robot
    ok = reachable(floor.cfg.extent, robot.wheels, poses)
    if not ok.any():
        raise FloorlocError("map: the robot fits nowhere on the floor with all its wheels on it")
    meas = FloorMeasurement(floor)
    sub = poses[ok]
    P = frame_covariance(meas.jacobian(sub), meas.noise_std, prior)
    offset = half_turn_offset(robot.wheels, robot.loads)
    twins = None if offset is None else twin_poses(sub, offset)
    chi2, arg, twin_chi2 = ambiguity(sub, meas.predict(sub), meas.noise_std, twins)
    shape = gx.shape

    def fill(values, extra=()):
        out = np.full((ok.size, *extra), np.nan)
        out[ok] = values
        return out.reshape(*shape, *extra)

    return BoundMap(
        xs=xs,
        ys=ys,
        headings=th,
        position=fill(position_bound(P)),
        heading=fill(np.sqrt(P[:, 2, 2])),
        ambiguity=fill(np.where(np.isfinite(chi2), chi2, np.nan)),
        ambiguity_pose=fill(sub[arg], (3,)),
        twin=fill(twin_chi2),
        symmetric=offset is not None,
    )
