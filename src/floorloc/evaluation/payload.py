"""A robot's estimated mass against its true mass: the error over the run, and after each payload change (a
step of the true mass: something picked up or put down)."""

from __future__ import annotations

import numpy as np

#: After a payload change, the mass error is read this long after it [s] (issue 10: seen within 0.5 s, within
#: 3x its bound 1 s after the step).
MASS_DELAYS = (0.5, 1.0)


def payload_changes(t: np.ndarray, mass: np.ndarray) -> list[tuple[float, float, float]]:
    """The steps of a true mass: t (T,) [s], mass (T,) [kg] -> [(time [s], before [kg], after [kg]), ...], the
    time that of the first sample with the new mass."""
    t, mass = np.asarray(t, dtype=float), np.asarray(mass, dtype=float)
    k = np.flatnonzero(np.diff(mass) != 0) + 1
    return [(float(t[i]), float(mass[i - 1]), float(mass[i])) for i in k]


def mass_errors(
    t_true: np.ndarray,
    mass_true: np.ndarray,
    t_est: np.ndarray,
    mass_est: np.ndarray,
    std_est: np.ndarray | None = None,
    delays=MASS_DELAYS,
    bound: np.ndarray | None = None,
) -> dict:
    """Score an estimated mass against the truth.

    t_true (T,) [s], mass_true (T,) [kg]: the true total mass (a step function, held between samples).
    t_est (M,) [s], mass_est (M,) [kg], std_est (M,) [kg] or None: the estimate and its standard deviation.
    delays [s]: read the error this long after each change.
    bound (T,) [kg]: the mass's PCRB (its standard deviation) at the true samples, e.g. the joint PCRB's.
    -> {"mass_rmse": over every estimate inside the truth's time [kg], "mass_error_max": [kg],
    "mass_changes": [{"t", "before", "after", "error_<d>s", "std_<d>s" and "error_over_std_<d>s" (with std),
    "bound_<d>s" and "error_over_bound_<d>s" (with bound)}, ...]},
    each error |estimate - truth| at the first estimate at or after change + d (None past the estimate's end).
    """
    t_true, mass_true = np.asarray(t_true, dtype=float), np.asarray(mass_true, dtype=float)
    t_est, mass_est = np.asarray(t_est, dtype=float), np.asarray(mass_est, dtype=float)
    inside = (t_est >= t_true[0]) & (t_est <= t_true[-1])
    held = mass_true[np.clip(np.searchsorted(t_true, t_est, side="right") - 1, 0, len(t_true) - 1)]
    err = np.abs(mass_est - held)
    out: dict = {
        "mass_rmse": float(np.sqrt(np.mean(err[inside] ** 2))) if inside.any() else None,
        "mass_error_max": float(err[inside].max()) if inside.any() else None,
        "mass_changes": [],
    }
    for when, before, after in payload_changes(t_true, mass_true):
        change: dict = {"t": when, "before": before, "after": after}
        for d in delays:
            k = int(np.searchsorted(t_est, when + d - 1e-9, side="left"))
            label = f"{d:g}s"
            if k >= len(t_est):
                change[f"error_{label}"] = None
                continue
            change[f"error_{label}"] = float(err[k])
            if std_est is not None:
                s = float(np.asarray(std_est, dtype=float)[k])
                change[f"std_{label}"] = s
                change[f"error_over_std_{label}"] = float(err[k] / s) if s > 0 else None
            if bound is not None:
                b = float(np.asarray(bound, dtype=float)[min(int(np.searchsorted(t_true, t_est[k])), len(t_true) - 1)])
                change[f"bound_{label}"] = b
                change[f"error_over_bound_{label}"] = float(err[k] / b) if b > 0 else None
        out["mass_changes"].append(change)
    return out
