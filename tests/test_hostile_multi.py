"""Hostile input on the several-robot surfaces: physically absurd payloads, more robots than localize tracks.
Each gets one line naming what is wrong, exit 1, and nothing written."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli
from floorloc.cli.multi import MAX_LOCALIZED_ROBOTS

TWO = EXAMPLES / "two_robots.toml"
TRAJECTORIES = [
    "--trajectory",
    f"r1=waypoints:{EXAMPLES / 'w1.csv'}",
    "--trajectory",
    f"r2=waypoints:{EXAMPLES / 'w2.csv'}",
]


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.mark.parametrize(
    "payload, message",
    [
        ("[0.0, 1e300]", "robots[1].payload: robot 'r2': mass 15 kg plus max 1e+300 kg is more than a robot may weigh"),
        ("[0.0, 99990.0]", "robots[1].payload: robot 'r2': mass 15 kg plus max 99990 kg"),
    ],
    ids=["1e300 kg", "just over 100 t with the robot"],
)
def test_an_absurd_payload_is_refused_in_one_line(tmp_path, payload, message):
    config = tmp_path / "big.toml"
    config.write_text(TWO.read_text().replace("payload = [0.0, 10.0]", f"payload = {payload}"))
    res = invoke("simulate", config, *TRAJECTORIES, "--duration", "1", "--out", tmp_path / "run")
    assert res.exit_code == 1 and len(res.stderr.splitlines()) == 1 and message in res.stderr, res.output
    assert "Traceback" not in res.output and not (tmp_path / "run").exists()


def test_more_robots_than_localize_tracks_are_refused_up_front(tmp_path):
    text = TWO.read_text()
    head, motion = text.split("[[robots]]")[0], text[text.index("[motion]") :]
    robot = '[[robots]]\nid = "r{}"\nmass = 10.0\nwheels = [[0.05, 0.03], [0.05, -0.03], [-0.05, 0.0]]\n'
    robot += "center_of_mass = [0.0, 0.0]\n\n"
    config = tmp_path / "many.toml"
    config.write_text(head + "".join(robot.format(i) for i in range(55)) + motion)
    frames = tmp_path / "frames.csv"
    frames.write_text("t\n")
    res = invoke("localize", config, frames, "--particles", "20", "--out", tmp_path / "est")
    assert res.exit_code == 1 and len(res.stderr.splitlines()) == 1, res.output
    assert f"55 robots; localize tracks at most {MAX_LOCALIZED_ROBOTS} on one floor" in res.stderr
    assert not (tmp_path / "est").exists()
