"""The single-frame bound map against the PCRB recursion, and the ambiguity map against known twins."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli
from floorloc.config import load_config, parse_config
from floorloc.design.bounds import WEAK_PRIOR, bound_map
from floorloc.evaluation.pcrb import model_pcrb
from floorloc.filters.models import ControlledMotion, FloorMeasurement
from floorloc.floor import Floor

SIM = EXAMPLES / "paper_sim.toml"


@pytest.fixture(scope="module")
def sim_map():
    floor = Floor(load_config(SIM), use_cache=False)
    return floor, bound_map(floor, resolution=0.1, n_headings=36)


def test_map_bound_is_the_pcrb_recursions_first_frame(sim_map):
    floor, bmap = sim_map
    motion, meas = ControlledMotion(0.02, 0.2), FloorMeasurement(floor)
    for iy, ix, ih in [(6, 6, 0), (3, 4, 5), (8, 2, 20), (5, 9, 33)]:
        pose = np.array([[bmap.xs[ix], bmap.ys[iy], bmap.headings[ih]]])
        P = model_pcrb(motion, meas, pose, np.zeros((1, 2)), 0.1, WEAK_PRIOR)[0]
        assert bmap.position[iy, ix, ih] == pytest.approx(np.sqrt(P[0, 0] + P[1, 1]), rel=1e-10)
        assert bmap.heading[iy, ix, ih] == pytest.approx(np.sqrt(P[2, 2]), rel=1e-10)
    assert np.isnan(bmap.position[0, 0]).all()  # a wheel would be off the floor at the corner


def test_a_half_turn_symmetric_robot_has_its_twin_reported_apart(sim_map):
    _, bmap = sim_map
    assert bmap.symmetric
    twin = bmap.twin[np.isfinite(bmap.twin)]
    assert twin.size > 1000 and twin.max() < 1e-6  # the twin reads the same...
    assert np.nanmin(bmap.ambiguity) > 100  # ...but is not called ambiguous; the 3 x 3 grid tells all else apart


def test_a_layout_symmetric_about_a_line_shows_the_mirrored_pose_as_ambiguous():
    cfg = load_config(SIM).model_dump()
    cfg["plate"]["edges"] = "simply_supported"
    cells = ([0.3, 0.6], [0.6, 0.6], [0.9, 0.6])
    cfg["sensors"] = [
        {"id": f"c{i}", "kind": "load_cell", "position": p, "stiffness": 2e6, "noise_std": 0.02}
        for i, p in enumerate(cells)
    ]
    cfg.pop("floor")
    floor = Floor(parse_config(cfg), use_cache=False)
    bmap = bound_map(floor, resolution=0.1, n_headings=36)
    iy, ix, ih = 4, 5, 3  # (0.5, 0.4, 30 deg): its mirror image (0.5, 0.8, -30 deg) reads the same
    assert bmap.ambiguity[iy, ix, ih] < 1e-6
    x, y, th = bmap.ambiguity_pose[iy, ix, ih]
    assert (x, y) == pytest.approx((0.5, 0.8))
    # the mirror image, or the mirror image of the half-turn twin: both read the same
    gaps = [abs(np.angle(np.exp(1j * (th - t)))) for t in (-np.pi / 6, np.pi - np.pi / 6)]
    assert min(gaps) < 1e-9


def test_map_command_writes_the_plot_and_the_grids_with_units(tmp_path):
    res = CliRunner().invoke(
        cli,
        [
            "map",
            str(SIM),
            "--resolution",
            "0.2",
            "--headings",
            "8",
            "--plot",
            str(tmp_path / "m.png"),
            "--json",
            str(tmp_path / "m.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["units"]["position"] == "m" and len(doc["x"]) == 7
    assert doc["position_bound_mean"][0][0] is None and 1e-4 < doc["position_bound_mean"][3][3] < 1e-3
    assert (tmp_path / "m.png").stat().st_size > 10_000
