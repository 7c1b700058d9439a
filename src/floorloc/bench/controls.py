"""Known controls when the robot sends them, no controls when it stops: one estimator over both modes.

``SwitchingEstimator.step(control, z, dt)`` runs the known-controls motion model (paper eqs 18-20) for a frame
with a command and the no-controls model (velocities in the state) for one without.  A particle filter keeps
its cloud across a switch (the velocity columns added from the last command, or dropped); another method starts
again.  Its Estimate is always of the no-controls state (x, y, theta, v, omega): in known mode the velocities are
the command's, so ``live``'s latency compensation moves the pose on by what the robot was told to do.
"""

from __future__ import annotations

import numpy as np

from floorloc.filters.base import Estimate
from floorloc.floor import Floor
from floorloc.localization import Options, make_estimator, motion_model

#: The modes, as ``live`` reports them (its poses' ``controls``, the view's status).
KNOWN, NONE = "known", "none"


class SwitchingEstimator:
    """An estimator (``step(control, z, dt)``) that follows whether each frame has a command.

    mode: KNOWN or NONE (that of the last step); switches: how many times it changed.
    """

    def __init__(self, method: str, floor: Floor, options: Options, rng: np.random.Generator):
        self.method, self.floor, self.options, self.rng = method, floor, options, rng
        self.mode: str | None = None
        self.est = None
        self.switches = 0
        self._last_u = (0.0, 0.0)
        m = motion_model(floor, options, with_controls=True)
        self._velocity_var = np.array([m.velocity_noise**2, m.yaw_rate_noise**2])

    @property
    def particles(self):
        return getattr(self.est, "particles", None)

    def _switch(self, mode: str) -> None:
        old = self.est
        self.est = make_estimator(self.method, self.floor, self.options, mode == KNOWN, self.rng)
        if self.mode is not None:
            self.switches += 1
        self.mode = mode
        carry = getattr(getattr(self.est, "measurement", None), "carry_bias", None)  # a zero-drift state
        if carry is not None and old is not None:
            carry(getattr(old, "measurement", None))
        cloud = getattr(old, "particles", None)
        if cloud is None or not hasattr(self.est, "particles"):
            return  # no cloud to carry over: the new one starts from the initializer
        if mode == KNOWN:
            cloud = cloud[:, :3]
        else:
            cloud = np.column_stack([cloud, np.tile(self._last_u, (len(cloud), 1))])
        self.est.particles, self.est.log_weights = cloud.copy(), old.log_weights.copy()

    def step(self, control, z: np.ndarray, dt: float) -> Estimate:
        mode = KNOWN if control is not None else NONE
        if mode != self.mode:
            self._switch(mode)
        e = self.est.step(control, z, dt)
        if mode == NONE:
            return e
        self._last_u = (float(control[0]), float(control[1]))
        mean = np.concatenate([e.mean[:3], self._last_u])
        cov = np.zeros((5, 5))
        cov[:3, :3] = e.cov[:3, :3]
        cov[3:, 3:] = np.diag(self._velocity_var)
        return Estimate(mean, cov, e.ess, e.chi2, e.resampled, e.relocalized)
