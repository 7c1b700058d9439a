"""The config's checks of several robots (``[[robots]]``): one description of the robots, unique ids.

``[robot]`` describes the one robot of a floor, ``[[robots]]`` several, each with an ``id``; a config gives
one form or the other.  The checks of one robot's own keys are the models' (``config.Robot``,
``config.FleetRobot``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from floorloc.errors import quote

if TYPE_CHECKING:
    from floorloc.config import FloorConfig


def robots_problems(cfg: FloorConfig) -> list[tuple[tuple, str]]:
    """-> [(location, message)]: [robot] and [[robots]] together, an empty list, an id used twice."""
    if cfg.robots is None:
        return []
    if cfg.robot is not None:
        return [(("robots",), "give [robot] (one robot) or [[robots]] (several), not both")]
    if not cfg.robots:
        return [(("robots",), "needs at least 1 robot (got 0)")]
    out: list[tuple[tuple, str]] = []
    seen: dict[str, int] = {}
    for i, r in enumerate(cfg.robots):
        if r.id in seen:
            out.append((("robots", i, "id"), f"{quote(r.id)} used twice (robots[{seen[r.id]}])"))
        seen.setdefault(r.id, i)
    return out
