"""Runs of several robots scored: each robot's estimate by id (today's figures, its mass after each payload
change, the joint PCRB's bounds), or tracks of unknown identity against the robots (OSPA, identity switches,
matching).  The measures are ``evaluation.convergence``'s, ``evaluation.payload``'s and the filter half's
``evaluation.multi``; this module puts them together for ``floorloc evaluate`` and the multi-robot demo.

A track or truth is a pair (t (n,) [s], poses (n, 3) [m, m, rad]); a mass (t (n,) [s], mass (n,) [kg]).
"""

from __future__ import annotations

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.evaluation.convergence import evaluate_trajectory
from floorloc.evaluation.matching import DEFAULT_MAX_DT, frame_intervals
from floorloc.evaluation.payload import mass_errors


def joint_bounds(floor, robots, truth: dict, controls: dict, masses: dict | None = None) -> dict[str, dict]:
    """Each robot's bounds from the joint PCRB (all robots' states together, ``evaluation.multi.joint_pcrb``)
    along the truth.

    floor: the ``Floor``; robots: ``filters.multi.RobotSpec`` list; truth: id -> (t, poses) at the frames the
    robot is on the floor (a run made with ``simulate --present`` has robots put down late or lifted off
    early: each one's information starts at its first frame with the start's prior and ends at its last);
    controls: id -> (T_id, 2) [m/s, rad/s] at its truth's frames; masses: id -> (t, mass) the true total
    masses (a step restarts the mass's information, as the filter's does).
    -> id -> {"position": (T_id,) [m] sqrt(P_xx + P_yy), "mass_std": (T_id,) [kg] or None for a known mass},
    at its truth's frames.
    """
    from floorloc.evaluation.multi import joint_pcrb
    from floorloc.localization import Options

    masses = masses or {}
    ids = [r.id for r in robots]
    if sorted(ids) != sorted(truth):
        raise FloorlocError(f"the config's robots ({', '.join(ids)}) are not the run's ({', '.join(truth)})")
    t = np.unique(np.concatenate([np.asarray(truth[rid][0], dtype=float) for rid in ids]))
    present, poses, ctrl, m, changes = {}, {}, {}, {}, {}
    for rid in ids:
        t_r = np.asarray(truth[rid][0], dtype=float)
        on = np.isin(t, t_r)
        present[rid] = on
        poses[rid] = _on_frames(on, truth[rid][1], 3)
        ctrl[rid] = _on_frames(on, controls[rid], 2)
        if rid in masses:
            mass = np.interp(t_r, *masses[rid])
            m[rid] = _on_frames(on, mass, None)
            steps = np.flatnonzero(np.diff(mass) != 0) + 1  # within its frames on the floor
            changes[rid] = list(np.flatnonzero(on)[steps])
    bound = joint_pcrb(floor, robots, poses, ctrl, Options(), frame_intervals(t), m, changes, present)
    out = {}
    for rid in ids:
        on = present[rid]
        p = np.asarray(bound.pose[rid])[on]
        var = bound.mass_var.get(rid)
        out[rid] = {
            "position": np.sqrt(p[:, 0, 0] + p[:, 1, 1]),
            "mass_std": None if var is None else np.sqrt(np.maximum(np.asarray(var)[on], 0.0)),
        }
    return out


def _mass_known(mass_true, mass_est, std_est) -> bool:
    """Whether the filter was given the mass (no payload range): a constant truth, a std of 0 to rounding."""
    if std_est is None:
        return False
    scale = max(float(np.max(np.abs(mass_est))), 1.0)
    return bool(np.ptp(mass_true) == 0 and np.max(np.abs(std_est)) <= 1e-9 * scale)


def _on_frames(on: np.ndarray, rows, width: int | None) -> np.ndarray:
    """rows (on.sum(), width) or (on.sum(),) spread over the frames (T,): NaN where the robot is off the floor."""
    rows = np.asarray(rows, dtype=float)
    out = np.full((len(on),) if width is None else (len(on), width), np.nan)
    out[on] = rows
    return out


def score_robots(
    truth: dict,
    estimates: dict,
    masses: dict | None = None,
    estimated_masses: dict | None = None,
    bounds: dict | None = None,
    max_dt: float = DEFAULT_MAX_DT,
    offset: float = 0.0,
    **summary_options,
) -> dict[str, dict]:
    """id -> figures: each robot's estimate against its truth, by id.

    truth, estimates: id -> (t, poses); masses: id -> (t, mass) true; estimated_masses: id -> (t, mass, std or
    None); bounds: ``joint_bounds``'s; max_dt, offset [s] and summary_options: as ``evaluate_trajectory``'s.
    The figures: ``evaluate_trajectory``'s (with the joint bound's ``pcrb_position_rms``, ``rmse_over_pcrb``),
    and where both masses are given ``payload.mass_errors``' (ratios to the joint mass bound with bounds) and
    ``mass_known``: the estimate held the mass fixed (a robot without a payload range: its std is 0 and the
    true mass never changes), so its mass errors are rounding only.
    """
    masses, estimated_masses, bounds = masses or {}, estimated_masses or {}, bounds or {}
    out = {}
    for rid, (t_gt, gt) in truth.items():
        t_est, est = estimates[rid]
        bound = bounds.get(rid, {})
        figures = evaluate_trajectory(
            t_gt, gt, t_est, est, max_dt, offset, bound=bound.get("position"), **summary_options
        )
        if rid in masses and rid in estimated_masses:
            t_e, e, s = estimated_masses[rid]
            figures |= mass_errors(*masses[rid], np.asarray(t_e) + offset, e, s, bound=bound.get("mass_std"))
            figures["mass_known"] = _mass_known(masses[rid][1], e, s)
        out[rid] = figures
    return out


#: The OSPA and GOSPA parameters ``score_tracks`` uses: cut-off [m] and order.
OSPA_CUTOFF, OSPA_ORDER = 0.1, 2


def score_tracks(truth: dict, tracks: dict, offset: float = 0.0) -> dict:
    """Tracks of unknown identity (``--robots auto``'s) against the robots' truth, each a dict id -> (t, poses).

    Scored at every frame where a robot or a track exists (a track that lingers after its robot was lifted
    off is charged, as the OSPA definition has it), cut-off OSPA_CUTOFF [m], order OSPA_ORDER:
    {"ospa_mean", "ospa_max": [m] the OSPA distance's; "gospa_mean", "gospa_max": [m] GOSPA's (alpha = 2);
    "gospa_localization": [m] the RMS distance of the pairs GOSPA assigned (None if none); "gospa_missed",
    "gospa_false": how many (frame, robot) without a track and (frame, track) without a robot; "n_frames":
    the frames scored; "identity_switches", "n_tracks", "tracks": track id -> robot id (the optimal
    assignment over the run)}."""
    from floorloc.evaluation import multi

    est = {k: (np.asarray(te) + offset, p) for k, (te, p) in tracks.items()}
    t = multi.frame_times(truth, est)
    t_truth = np.unique(np.concatenate([np.asarray(te, dtype=float) for te, _ in truth.values()]))
    max_dt = 0.5 * float(np.median(np.diff(t_truth))) if len(t_truth) > 1 else None  # half the run's frame
    series = multi.ospa_series(t, truth, est, OSPA_CUTOFF, OSPA_ORDER, max_dt)
    g = multi.gospa_series(t, truth, est, OSPA_CUTOFF, OSPA_ORDER, max_dt)
    pairs = sum(x.assigned for x in g)
    return {
        "ospa_mean": float(np.mean(series)),
        "ospa_max": float(np.max(series)),
        "gospa_mean": float(np.mean([x.distance for x in g])),
        "gospa_max": float(max(x.distance for x in g)),
        "gospa_localization": float((sum(x.localization for x in g) / pairs) ** (1 / OSPA_ORDER)) if pairs else None,
        "gospa_missed": int(sum(x.missed for x in g)),
        "gospa_false": int(sum(x.false for x in g)),
        "n_frames": int(len(t)),
        "identity_switches": int(multi.identity_switches(t, truth, est, max_dt=max_dt)),
        "n_tracks": len(tracks),
        "tracks": multi.match_tracks(truth, est, t=t, max_dt=max_dt),
    }
