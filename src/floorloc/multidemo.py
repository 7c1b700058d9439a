"""Several robots on one floor, shown end to end: each robot loops in its own strip of the floor (the strips
meet, so the robots load shared panels as they pass), one of them picks up a payload and puts it down, and
the multi-robot filter tracks them all and weighs the payload.

``floorloc demo --scenario multi`` prints ``multi_demo``'s summaries and draws its figure; nothing here plots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.evaluation.robots import score_robots
from floorloc.floor import Floor
from floorloc.localization import Options
from floorloc.sim.multi import MultiRun, simulate_many
from floorloc.sim.trajectories import DEFAULT_MARGIN

#: Particles per robot: a 20 s run of two robots at 20 Hz localizes in about 10 s on one core.
DEMO_PARTICLES = 2000
#: The payload picked up at a third of the run and put down at two thirds [kg] (at most the robot's range).
DEMO_PAYLOAD = 4.0
#: Clearance [m] between a robot's reach and the edge of its strip, beyond the trajectories' margin.
STRIP_GAP = 0.05


@dataclass(frozen=True)
class MultiDemo:
    """What the demo found.

    run: the simulated run (every robot's truth, controls and true mass).
    estimates: id -> ``floorloc.filters.multi.TrackResult`` (poses, mass and its std over the run).
    summaries: id -> ``evaluation.robots.score_robots``' figures (today's, the mass after each payload change).
    payloads: id -> the payload steps ((t [s], kg), ...) simulated.
    """

    run: MultiRun
    estimates: dict
    summaries: dict[str, dict]
    payloads: dict[str, list[tuple[float, float]]]


def demo_paths(floor: Floor) -> dict[str, np.ndarray]:
    """id -> waypoints (N, 2) [m]: a rectangle loop in each robot's strip of the floor (equal strips along its
    longer side, in config order), driven three times; neighbours' loops pass along their common border.

    FloorlocError when a strip is too narrow for its robot."""
    robots = floor.robots
    lx, ly = floor.cfg.extent
    along_x = lx >= ly
    length, width = (lx, ly) if along_x else (ly, lx)
    strip = length / len(robots)
    out = {}
    for i, r in enumerate(robots):
        c = r.reach + DEFAULT_MARGIN + STRIP_GAP
        a, b = i * strip + c, (i + 1) * strip - c
        lo, hi = c, width - c
        if b - a < 0.1 or hi - lo < 0.1:
            raise FloorlocError(
                f"the floor [0, {lx:g}] x [0, {ly:g}] is too small for {len(robots)} robots side by side "
                f"(robot {r.id!r} needs a strip at least {2 * c + 0.1:.3g} m wide)"
            )
        # Even robots go round counter-clockwise, odd ones clockwise: neighbours meet on their common border.
        loop = [(a, lo), (b, lo), (b, hi), (a, hi)] if i % 2 == 0 else [(a, lo), (a, hi), (b, hi), (b, lo)]
        points = np.array(loop * 3 + loop[:1], dtype=float)
        out[r.id] = points if along_x else points[:, ::-1]
    return out


def demo_payloads(floor: Floor, duration: float) -> dict[str, list[tuple[float, float]]]:
    """The first robot with a payload range picks up ``DEMO_PAYLOAD`` (at most its range's max) at a third of
    the run and puts it down at two thirds; id -> steps."""
    for r in floor.robots:
        if r.payload is not None:
            kg = min(DEMO_PAYLOAD, r.payload[1])
            return {r.id: [(duration / 3, kg), (2 * duration / 3, max(0.0, r.payload[0]))]}
    return {}


def multi_demo(floor: Floor, duration: float, seed: int, particles: int = DEMO_PARTICLES) -> MultiDemo:
    """Simulate every robot of ``floor`` on its ``demo_paths`` loop with ``demo_payloads``, localize them all
    with their controls (``filters.multi.localize_many``, ``particles`` each), and score each against its truth.

    duration [s]; seed: the simulation's and the filter's generators (numpy.random.default_rng(seed), and
    seed + 1 for the filter).
    """
    from floorloc.filters.multi import RobotSpec, localize_many

    if floor.cfg.robots is None or len(floor.cfg.robots) < 2:
        raise FloorlocError("the multi-robot demo needs a config with two or more [[robots]]")
    if floor.cfg.motion is None:
        raise FloorlocError("config has no [motion] section: the simulator needs velocity_noise and yaw_rate_noise")
    paths = demo_paths(floor)
    payloads = demo_payloads(floor, duration)
    trajectories = {rid: ("waypoints", w) for rid, w in paths.items()}
    run = simulate_many(floor, trajectories, duration, rng=np.random.default_rng(seed), payloads=payloads)
    specs = [RobotSpec(r.id, r.wheels, r.unit_loads, r.mass, r.payload) for r in floor.robots]
    controls = {rid: part.controls for rid, part in run.robots.items()}
    estimates = localize_many(
        floor, specs, run.t, run.readings, controls, Options(particles=particles), np.random.default_rng(seed + 1)
    )
    summaries = score_robots(
        {rid: (run.t, part.truth) for rid, part in run.robots.items()},
        {rid: (e.t, e.poses) for rid, e in estimates.items()},
        {rid: (run.t, part.mass) for rid, part in run.robots.items()},
        {rid: (e.t, e.mass, e.mass_std) for rid, e in estimates.items()},
        motion_start=float(run.t[0]),
    )
    return MultiDemo(run, estimates, summaries, payloads)
