"""The layout search's condensed model against direct FEM solves of the layouts it scores."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli
from floorloc.config import load_config, parse_config
from floorloc.design import layout as lay
from floorloc.floor import Floor

SIM = EXAMPLES / "paper_sim.toml"
PLYWOOD = 550.0  # kg/m^3


def _plywood_sim() -> dict:
    data = load_config(SIM).model_dump(mode="json")
    data["plate"]["density"] = PLYWOOD
    data.pop("floor")
    return data


@pytest.fixture(scope="module")
def problem():
    cfg = parse_config(_plywood_sim())
    # 0.1 m candidates lie on the 0.05 m mesh lines, so every layout's own mesh is the design model's
    return cfg, lay.setup(cfg, 6, "load_cell", lay.grid_candidates(cfg.extent, 0.1), seed=3, n_poses=40)


def test_woodbury_readings_bound_and_margins_equal_a_direct_solve_of_the_layout(problem):
    cfg, pr = problem
    model = pr.model
    chosen = [pr.free[k] for k in (14, 30, 60, 100, 120, 150)]  # none of the base's four corners
    cells = lay.layout_cells(model, chosen, "load_cell")
    out = parse_config(lay.layout_config(cfg.model_dump(mode="json", exclude_none=True), pr, chosen))
    floor = Floor(out)
    order = np.lexsort(np.array([model.slots[i].position for i in cells]).T)  # layout_config's id order (y, x)
    poses = model.poses[:3]
    woodbury = model.readings(cells, cells, poses)[:, order]
    direct = np.array([floor.direct_readings(pose=p)[3] for p in poses])
    np.testing.assert_allclose(woodbury, direct, rtol=1e-9, atol=1e-9)
    _, bound, _ = lay.evaluate(model, chosen, "load_cell")
    own_bound, low, spare = lay.direct_figures(out, model.poses, model.check)
    assert bound == pytest.approx(own_bound, rel=1e-7)
    w_low, _ = model.margins(cells)
    np.testing.assert_allclose(w_low[order], low, rtol=1e-8, atol=1e-8)


def test_one_more_cell_by_sherman_morrison_equals_the_woodbury_layout(problem):
    _, pr = problem
    model = pr.model
    chosen = pr.start + [pr.free[40]]
    cand = np.array([c for c in pr.free[::7] if c not in chosen])
    fast = model.objectives_adding(
        lay.measured_slots(model, chosen, "load_cell"), lay.layout_cells(model, chosen, "load_cell"), cand, "load_cell"
    )
    slow = np.array([lay.evaluate(model, chosen + [int(c)], "load_cell")[0] for c in cand])
    np.testing.assert_allclose(fast, slow, rtol=1e-9)


def test_cells_bunched_at_the_centre_lift_off_and_the_search_avoids_them(problem):
    cfg, pr = problem
    model = pr.model
    lookup = {tuple(np.round(model.slots[i].position, 6)): i for i in pr.free}
    bunch = [lookup[(x, y)] for x in (0.5, 0.6, 0.7) for y in (0.6, 0.7)]
    _, _, violation = lay.evaluate(model, bunch, "load_cell")
    assert violation > 1.0  # newtons of tension: the plate see-saws
    result = lay.greedy_swap(model, pr.free, pr.start, pr.n_choose, "load_cell")
    assert result.admissible and result.compression.min() > 0
    grid = lay.best_of(pr, lay.regular_grids(pr, 6))
    assert grid[1].admissible and result.bound < grid[1].bound


def test_design_command_writes_a_floor_with_the_chosen_cells(tmp_path):
    cfg = tmp_path / "ply.toml"
    cfg.write_text(SIM.read_text().replace('edges = "free"', f'edges = "free"\ndensity = {PLYWOOD}'))
    out = tmp_path / "layout.toml"
    args = ["design", str(cfg), "--sensors", "4", "--candidates", "grid:0.2", "--poses", "30", "--out", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    doc = tomllib.loads(out.read_text())
    assert [s["id"] for s in doc["sensors"]] == ["d1", "d2", "d3", "d4"]
    assert doc["plate"]["density"] == PLYWOOD and doc["robot"]["mass"] == 10.0
    assert "chosen (admissible" in res.output and "best regular grid: 2 x 2" in res.output


def test_stress_gauges_on_kept_cells_read_as_the_fem_and_only_add_information():
    cfg = parse_config(_plywood_sim())
    keep = ("s1", "s3", "s7", "s9")
    pr = lay.setup(cfg, 2, "stress", lay.grid_candidates(cfg.extent, 0.3), keep=keep, n_poses=30, noise_std=2000.0)
    model = pr.model
    result = lay.search(pr)
    assert len(result.chosen) == 2 and all(model.slots[i].kind == "stress" for i in result.chosen)
    _, kept_only, _ = lay.evaluate(model, [], "stress")
    assert result.bound < kept_only  # the structure is the same; two gauges more can only add information
    out = parse_config(lay.layout_config(cfg.model_dump(mode="json", exclude_none=True), pr, result.chosen))
    assert out.sensor_ids == [*keep, "d1", "d2"] and out.sensors[4].kind == "stress"
    measured = lay.measured_slots(model, result.chosen, "stress")
    woodbury = model.readings(measured, lay.layout_cells(model, result.chosen, "stress"), model.poses[:2])
    direct = np.array([Floor(out).direct_readings(pose=p)[3] for p in model.poses[:2]])
    by_id = {s.kept: k for k, s in enumerate(model.slots[i] for i in measured) if s.kept}
    np.testing.assert_allclose(woodbury[:, [by_id[k] for k in keep]], direct[:, :4], rtol=1e-9)
    gauges = (4, 5)  # d1, d2
    pos = [tuple(out.sensors[k].position) for k in gauges]
    col = [next(j for j, i in enumerate(measured) if tuple(np.round(model.slots[i].position, 12)) == p
                and model.slots[i].kind == "stress" and model.slots[i].component == out.sensors[k].component)
           for p, k in zip(pos, gauges)]  # fmt: skip
    np.testing.assert_allclose(woodbury[:, col], direct[:, 4:], rtol=1e-9)


def test_a_deflection_limit_is_honoured_and_the_updated_deflection_is_the_fems():
    data = _plywood_sim()
    data["plate"]["max_deflection"] = 3.0e-4  # m: the best 3 x 2 grid bends 0.27 mm, the unlimited search 0.63
    data["plate"]["element_size"] = 0.1  # a coarse mesh: every node's field is solved for
    cfg = parse_config(data)
    pr = lay.setup(cfg, 6, "load_cell", lay.grid_candidates(cfg.extent, 0.2), seed=3, n_poses=40)
    result = lay.search(pr)
    assert result.admissible and result.deflection <= 3.0e-4
    grid = lay.best_of(pr, lay.regular_grids(pr, 6))[1]
    assert grid.admissible and result.bound < grid.bound
    out = parse_config(lay.layout_config(cfg.model_dump(mode="json", exclude_none=True), pr, result.chosen))
    assert lay.direct_deflection(out, pr.model.check) == pytest.approx(result.deflection, rel=1e-9)
    corners = [i for i in pr.free if pr.model.slots[i].position in ((0.0, 0.0), (1.2, 0.0), (0.0, 1.2), (1.2, 1.2))]
    assert lay.finish(pr.model, corners[:4] + pr.free[50:52], "load_cell").deflection_excess > 0  # a sagging middle
