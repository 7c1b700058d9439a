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

    floor: the ``Floor``; robots: ``filters.multi.RobotSpec`` list; truth: id -> (t, poses), every robot at
    the same frames; controls: id -> (T, 2) [m/s, rad/s] per frame; masses: id -> (t, mass) the true total
    masses (a step restarts the mass's information, as the filter's does).
    -> id -> {"position": (T,) [m] sqrt(P_xx + P_yy), "mass_std": (T,) [kg] or None for a known mass}.
    """
    from floorloc.evaluation.multi import joint_pcrb
    from floorloc.localization import Options

    masses = masses or {}
    ids = [r.id for r in robots]
    if sorted(ids) != sorted(truth):
        raise FloorlocError(f"the config's robots ({', '.join(ids)}) are not the run's ({', '.join(truth)})")
    t = truth[ids[0]][0]
    if any(not np.array_equal(truth[rid][0], t) for rid in ids):
        raise FloorlocError("the joint PCRB needs every robot on the floor at every frame (a run without --present)")
    m = {rid: np.interp(t, *masses[rid]) for rid in ids if rid in masses}
    changes = {rid: list(np.flatnonzero(np.diff(mass) != 0) + 1) for rid, mass in m.items()}
    bound = joint_pcrb(
        floor, robots, {rid: truth[rid][1] for rid in ids}, controls, Options(), frame_intervals(t), m, changes
    )
    out = {}
    for rid in ids:
        p = np.asarray(bound.pose[rid])
        var = bound.mass_var.get(rid)
        out[rid] = {
            "position": np.sqrt(p[:, 0, 0] + p[:, 1, 1]),
            "mass_std": None if var is None else np.sqrt(np.maximum(np.asarray(var), 0.0)),
        }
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
    and where both masses are given ``payload.mass_errors``' (ratios to the joint mass bound with bounds).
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
        out[rid] = figures
    return out


def score_tracks(truth: dict, tracks: dict, offset: float = 0.0) -> dict:
    """Tracks of unknown identity (``--robots auto``'s) against the robots' truth, each a dict id -> (t, poses):
    {"ospa_mean", "ospa_max": [m] of the OSPA distance (cut-off 0.1 m, order 2) at every frame of the truth,
    "identity_switches", "n_tracks", "tracks": track id -> robot id (the optimal assignment over the run)}."""
    from floorloc.evaluation import multi

    est = {k: (np.asarray(te) + offset, p) for k, (te, p) in tracks.items()}
    t = np.unique(np.concatenate([np.asarray(te) for te, _ in truth.values()]))
    series = multi.ospa_series(t, truth, est)
    return {
        "ospa_mean": float(np.mean(series)),
        "ospa_max": float(np.max(series)),
        "identity_switches": int(multi.identity_switches(t, truth, est)),
        "n_tracks": len(tracks),
        "tracks": multi.match_tracks(truth, est, t=t),
    }
