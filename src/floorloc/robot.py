"""The robot as the floor feels it: wheel contact points and the load on each.

A pose is (x, y, theta) [m, m, rad]: the position of the body-frame origin in
the floor frame and the heading of the body x axis (forward) from the floor x
axis.  With ``center_of_mass = [0, 0]`` the pose is the centre of mass, as in
the paper (eq 15).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Standard gravity [m/s^2].
GRAVITY = 9.80665


def wrap_angle(a):
    """Angles [rad] -> the same angles in (-pi, pi] (pi stays pi, -pi becomes pi)."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def wheel_loads(mass: float, wheels: np.ndarray, center_of_mass: np.ndarray) -> np.ndarray:
    """Static vertical load on each wheel [N], positive pressing down.

    mass [kg]: the robot's.
    wheels (n, 2) [m]: the contact points in the body frame.
    center_of_mass (2,) [m]: in the body frame.
    -> (n,) [N].

    The loads balance the weight W = m g and its moment about both axes:
    sum F = W, sum F r = W c.  With three wheels that fixes them.  With more the
    problem is statically indeterminate, and we take the **least-norm**
    solution, which is exactly a rigid chassis on equally stiff wheels (or
    suspension) on a rigid floor: the chassis settles as a plane, so each load
    is affine in the wheel position, F_i = a + b x_i + c y_i.  Four wheels in a
    rectangle with the centre of mass in the middle each carry W/4.
    """
    r = np.asarray(wheels, dtype=float).reshape(-1, 2)
    c = np.asarray(center_of_mass, dtype=float)
    weight = mass * GRAVITY
    a = np.vstack([np.ones(len(r)), r.T])  # (3, n)
    b = weight * np.array([1.0, c[0], c[1]])
    return a.T @ np.linalg.solve(a @ a.T, b)


def wheel_positions(poses: np.ndarray, wheels: np.ndarray) -> np.ndarray:
    """Wheel contact points in the floor frame.

    poses (M, 3) [m, m, rad]; wheels (n, 2) body frame [m] -> (M, n, 2) [m].
    """
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    r = np.asarray(wheels, dtype=float).reshape(-1, 2)
    c, s = np.cos(p[:, 2])[:, None], np.sin(p[:, 2])[:, None]
    x = p[:, 0:1] + c * r[:, 0] - s * r[:, 1]
    y = p[:, 1:2] + s * r[:, 0] + c * r[:, 1]
    return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class RobotModel:
    """Wheel layout (n, 2) [m] in the body frame and the load on each wheel (n,) [N]."""

    wheels: np.ndarray
    loads: np.ndarray

    @classmethod
    def from_config(cls, robot) -> RobotModel:
        wheels = np.array(robot.wheels, dtype=float)
        return cls(wheels, wheel_loads(robot.mass, wheels, np.array(robot.center_of_mass)))

    @property
    def weight(self) -> float:
        """Total load [N]."""
        return float(self.loads.sum())

    def wheel_positions(self, poses: np.ndarray) -> np.ndarray:
        """poses (M, 3) -> (M, n, 2) [m]."""
        return wheel_positions(poses, self.wheels)


@dataclass(frozen=True)
class NamedRobot:
    """One robot of several on a floor (``[[robots]]``), as the simulator and the filters see it.

    id: the config's, unique on the floor.
    wheels (W, 2) [m]: contact points in the body frame.
    unit_loads (W,) [N/kg]: each wheel's load per kg of the robot's total mass.  The loads are linear in the
    total mass (``wheel_loads``) because a payload sits at the centre of mass: loads = total mass * unit_loads.
    mass [kg]: without payload.
    payload: (min, max) [kg] of an unknown extra mass, or None (the mass is known).
    center_of_mass (2,) [m]: in the body frame.
    """

    id: str
    wheels: np.ndarray
    unit_loads: np.ndarray
    mass: float
    payload: tuple[float, float] | None
    center_of_mass: np.ndarray

    @classmethod
    def from_config(cls, robot, id: str | None = None) -> NamedRobot:
        """A ``config.Robot`` (id given) or ``config.FleetRobot`` (its own id and payload)."""
        wheels = np.array(robot.wheels, dtype=float)
        com = np.array(robot.center_of_mass, dtype=float)
        return cls(
            id if id is not None else robot.id,
            wheels,
            wheel_loads(1.0, wheels, com),
            float(robot.mass),
            getattr(robot, "payload", None),
            com,
        )

    def loads(self, total_mass: float) -> np.ndarray:
        """(W,) [N]: each wheel's load with the robot's total mass [kg] (base plus payload)."""
        return total_mass * self.unit_loads

    def model(self, extra: float = 0.0) -> RobotModel:
        """The robot carrying ``extra`` kg as a RobotModel (wheels and loads)."""
        return RobotModel(self.wheels, self.loads(self.mass + extra))

    @property
    def reach(self) -> float:
        """Largest distance of a wheel from the body origin [m]."""
        return float(np.hypot(*self.wheels.T).max())
