"""The simulator: reference trajectories (``trajectories``), the robot tracking them (``controller``), what
the sensors read (``sensors``, with the HX711 board of ``floorloc.hx711``), and a whole run (``run``; several
robots on one floor: ``multi``).
``floorloc.io.runs`` writes a run's files."""

from floorloc.hx711 import HX711Model, hx711_frames, hx711_timed_frames
from floorloc.sim.controller import Kidnap, follow_reference
from floorloc.sim.multi import MultiRun, RobotRun, simulate_many
from floorloc.sim.run import Run, simulate
from floorloc.sim.sensors import hx711_readings, white_readings
from floorloc.sim.trajectories import (
    DEFAULT_MARGIN,
    DEFAULT_RATE,
    DEFAULT_SPEED,
    TRAJECTORIES,
    Reference,
    reference_trajectory,
    robot_reach,
    safe_box,
)

__all__ = [
    "DEFAULT_MARGIN",
    "DEFAULT_RATE",
    "DEFAULT_SPEED",
    "TRAJECTORIES",
    "HX711Model",
    "Kidnap",
    "MultiRun",
    "Reference",
    "RobotRun",
    "Run",
    "follow_reference",
    "hx711_frames",
    "hx711_timed_frames",
    "hx711_readings",
    "reference_trajectory",
    "robot_reach",
    "safe_box",
    "simulate",
    "simulate_many",
    "white_readings",
]
