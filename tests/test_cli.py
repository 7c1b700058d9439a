"""The command line: readings, JSON, plots, and one clear line for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import EXAMPLES
from floorloc.cli import cli

SIM = str(EXAMPLES / "paper_sim.toml")


def run(*args):
    return CliRunner().invoke(cli, list(args))


def test_floor_json_for_a_pose_balances_the_weight():
    res = run("floor", SIM, "--pose", "0.6,0.6,0", "--json")
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert list(out["readings"]) == [f"s{i}" for i in range(1, 10)]
    assert out["total_load"] == pytest.approx(10.0 * 9.80665)
    assert sum(out["readings"].values()) == pytest.approx(out["total_load"], rel=1e-9)
    # Symmetric pose: mirror-image cells read the same.
    r = out["readings"]
    assert r["s1"] == pytest.approx(r["s9"]) and r["s4"] == pytest.approx(r["s6"])
    assert max(r, key=r.get) == "s5"


def test_floor_loads_and_pose_add_up():
    a = json.loads(run("floor", SIM, "--load", "0.3,0.4,20", "--json").stdout)["readings"]
    b = json.loads(run("floor", SIM, "--pose", "0.7,0.5,1.0", "--json").stdout)["readings"]
    ab = json.loads(run("floor", SIM, "--load", "0.3,0.4,20", "--pose", "0.7,0.5,1.0", "--json").stdout)["readings"]
    assert np.array(list(ab.values())) == pytest.approx(np.array(list(a.values())) + np.array(list(b.values())))


def test_floor_table_and_plot(tmp_path):
    png = tmp_path / "stress.png"
    res = run("floor", SIM, "--pose", "0.6,0.6,0", "--plot", str(png))
    assert res.exit_code == 0, res.output
    assert "s5" in res.stdout and "98.0665" in res.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--pose", "1.1,0.6,0"], "error: robot.wheels[0] is at (1.25, 0.7), off the plate [0, 1.2] x [0, 1.2]"),
        (["--pose", "0.6,0.12,1.5708"], "error: robot.wheels[2] is at (0.7, -0.03), off the plate [0, 1.2] x [0, 1.2]"),
        (["--load", "1.3,0.5,10"], "error: --load 1.3,0.5,10: (1.3, 0.5) is off the plate [0, 1.2] x [0, 1.2]"),
    ],
)
def test_off_plate_loads_and_wheels_are_named(tmp_path, args, message):
    png = tmp_path / "out.png"
    res = run("floor", SIM, *args, "--plot", str(png))
    assert res.exit_code == 1
    assert res.stderr.strip() == message
    assert res.stdout == "" and not png.exists()  # no partial output


def test_bad_config_gives_one_line_per_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((EXAMPLES / "paper_sim.toml").read_text().replace("stiffness = 2e6", "stiffness = -2", 1))
    res = run("floor", str(bad), "--load", "0.5,0.5,1")
    assert res.exit_code == 1
    assert res.stderr.strip() == f"error: {bad}: sensors[0].stiffness: must be > 0 (got -2) (sensor 's1')"


def test_malformed_option_is_a_usage_error():
    res = run("floor", SIM, "--load", "0.5,0.5")
    assert res.exit_code == 2
    assert "expected X,Y,NEWTONS" in res.stderr
    assert run("floor", SIM).exit_code == 2  # neither --load nor --pose


def test_no_traceback_from_the_console_script(tmp_path):
    res = subprocess.run(
        [sys.executable, "-c", "from floorloc.cli import main; main()", "floor", str(tmp_path / "nope.toml"), "--load", "0,0,1"],
        capture_output=True, text=True,
    )
    assert res.returncode == 1
    assert res.stderr.strip() == f"error: {tmp_path / 'nope.toml'}: no such file"


def test_demo_runs_every_method_and_draws_the_figures(tmp_path):
    res = run("demo", "--out", str(tmp_path / "demo"), "--duration", "4")
    assert res.exit_code == 0, res.output
    for name in ("stress", "particles", "trajectory", "errors"):
        assert (tmp_path / "demo" / f"{name}.png").stat().st_size > 20_000
    for method in ("pf", "pf-paper", "ekf", "dead-reckoning", "cop"):
        assert method in res.stdout
    assert (tmp_path / "demo" / "run" / "frames.csv").exists()
