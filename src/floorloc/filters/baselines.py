"""Baselines on the filters' interface: dead reckoning and the centre of pressure."""

from __future__ import annotations

import numpy as np

from floorloc.filters.models import wrap_angle
from floorloc.filters.particle import Estimate

_NO_COV = np.full((3, 3), np.nan)


class DeadReckoning:
    """The paper's "simple position prediction": integrate the commands from a start pose (eqs 18-20, no noise)."""

    def __init__(self, motion, start):
        """start: ``start(z) -> pose (3,)``, called on the first frame."""
        self.motion, self.start = motion, start
        self.pose: np.ndarray | None = None

    def step(self, control, z, dt: float) -> Estimate:
        if self.pose is None:
            self.pose = np.asarray(self.start(np.asarray(z, dtype=float)), dtype=float)[:3].copy()
        else:
            self.pose = self.motion.mean(self.pose[None], control, dt)[0]
            self.pose[2] = wrap_angle(self.pose[2])
        return Estimate(self.pose.copy(), _NO_COV, ess=1.0, chi2=float("nan"))


class CentreOfPressure:
    """Position from the load cells' reading-weighted centroid; heading from the direction of travel.

    Exact statics make the centroid the robot's centre of mass (when every
    support is a load cell), so position needs no model at all; the heading
    is the direction of the last ``min_travel`` [m] of motion (robots drive
    forward), the start heading until then.
    """

    def __init__(self, cell_positions: np.ndarray, cell_index: np.ndarray, center_of_mass: np.ndarray, start,
                 min_travel: float = 0.01):
        self.cells, self.index = np.asarray(cell_positions), np.asarray(cell_index)
        self.com = np.asarray(center_of_mass, dtype=float)
        self.start, self.min_travel = start, min_travel
        self.heading: float | None = None
        self.anchor: np.ndarray | None = None

    def step(self, control, z, dt: float) -> Estimate:
        z = np.asarray(z, dtype=float)
        r = z[self.index]
        cop = r @ self.cells / r.sum()
        if self.heading is None:
            self.heading = float(self.start(z)[2])
            self.anchor = cop
        moved = cop - self.anchor
        if np.hypot(*moved) >= self.min_travel:
            self.heading = float(np.arctan2(moved[1], moved[0]))
            self.anchor = cop
        c, s = np.cos(self.heading), np.sin(self.heading)
        origin = cop - np.array([c * self.com[0] - s * self.com[1], s * self.com[0] + c * self.com[1]])
        return Estimate(np.array([*origin, self.heading]), _NO_COV, ess=1.0, chi2=float("nan"))
