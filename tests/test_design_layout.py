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
from floorloc.design.bounds import position_box, reachable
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
    result = lay.search(pr)
    assert result.admissible and result.compression.min() > 0
    grid = lay.best_of(pr, lay.regular_grids(pr, 6))
    assert grid[1].admissible and result.bound < grid[1].bound  # swaps from the grid still find better


def test_design_command_writes_a_floor_with_the_chosen_cells(tmp_path):
    assert load_config(SIM).plate.density == PLYWOOD  # the shipped panel is plywood
    cfg = tmp_path / "ply.toml"
    cfg.write_text(SIM.read_text().replace("element_size = 0.05 ", "element_size = 0.1  "))  # a coarser mesh
    assert load_config(cfg).plate.element_size == 0.1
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
    # m: with a wheel on the edge the best 3 x 2 grid bends 0.37 mm, the unlimited search's layout 0.88 mm
    data["plate"]["max_deflection"] = 4.0e-4
    data["plate"]["element_size"] = 0.1  # a coarse mesh: every node's field is solved for
    cfg = parse_config(data)
    cands = lay.grid_candidates(cfg.extent, 0.2)
    on_edge = np.isclose(cands, 0.0) | np.isclose(cands, 1.2)
    cands = cands[~on_edge.any(axis=1) | on_edge.all(axis=1)]  # the 0.2 m grid inside, and the corners to start on
    pr = lay.setup(cfg, 6, "load_cell", cands, seed=3, n_poses=40)
    grid = lay.best_of(pr, lay.regular_grids(pr, 6))[1]  # before the search, which refines it again from here
    result = lay.search(pr)
    assert result.admissible and result.deflection <= 4.0e-4
    assert grid.admissible and grid.deflection <= 4.0e-4 and result.bound < grid.bound
    out = parse_config(lay.layout_config(cfg.model_dump(mode="json", exclude_none=True), pr, result.chosen))
    cells = lay.layout_cells(pr.model, result.chosen, "load_cell")
    assert lay.direct_deflection(out, pr.model.check) == pytest.approx(pr.model.max_deflection(cells), rel=1e-9)
    refined, at = lay.direct_deflection(out, pr.model.check, refine=True)
    assert refined == pytest.approx(result.deflection, rel=1e-6)
    assert refined >= pr.model.max_deflection(cells)  # the refinement only finds worse poses than the grid's
    corners = [i for i in pr.free if np.isclose(pr.model.slots[i].position, [[0.0], [1.2]]).any(axis=0).all()]
    sag = lay.finish(pr.model, corners, "load_cell")  # the plate on its four corners: a sagging middle
    assert len(corners) == 4 and sag.violation == 0.0  # it holds the plate, every cell in compression
    assert np.isfinite(sag.deflection) and sag.deflection_excess > 0  # but it bends it beyond the limit


# ----------------------------------------------------------------------------- admissibility over the whole region

#: A 1.5 m x 1.0 m particle-board tile (18 mm, 3 GPa, 700 kg/m^3) on six 2e6 N/m load cells, driven by a
#: 10 kg tricycle; the cells where the search of the old check grid (every wheel 1e-5 inside the edge, a
#: 5 cm lattice) put them, called admissible with 1.9 N of least compression.
TILE_CELLS = [(0.45, 0.2), (1.05, 0.2), (1.05, 0.55), (0.45, 0.6), (0.45, 0.75), (1.05, 0.75)]


def _tile(cells=TILE_CELLS) -> dict:
    return {
        "name": "particle-board tile",
        "plate": {"size": [1.5, 1.0], "thickness": 0.018, "youngs_modulus": 3.0e9, "poisson_ratio": 0.3,
                  "element_size": 0.05, "edges": "free", "density": 700.0},
        "sensors": [{"id": f"c{k + 1}", "kind": "load_cell", "position": list(p), "stiffness": 2e6, "noise_std": 0.02}
                    for k, p in enumerate(cells)],
        "robot": {"mass": 10.0, "wheels": [[0.3, 0.0], [0.0, 0.2], [0.0, -0.2]], "center_of_mass": [0.1, 0.0]},
    }  # fmt: skip


def _old_check_grid(extent, wheels, step=0.05, n_headings=12) -> np.ndarray:
    """The check grid before the fix: a lattice over the floor, kept where every wheel is 1e-5 inside it."""
    lx, ly = extent
    g = np.meshgrid(np.linspace(0, lx, round(lx / step) + 1), np.linspace(0, ly, round(ly / step) + 1),
                    np.arange(n_headings) * 2 * np.pi / n_headings, indexing="ij")  # fmt: skip
    p = np.column_stack([a.ravel() for a in g])
    return p[reachable(extent, wheels, p)]


def _reachable_samples(extent, wheels, n, rng) -> np.ndarray:
    """n reachable poses (n, 3): a third with a wheel on an x edge, a third on a y edge, a third inside."""
    th = rng.uniform(-np.pi, np.pi, 4 * n)
    box = position_box(extent, wheels, th)
    ok = (box[:, 1] >= box[:, 0]) & (box[:, 3] >= box[:, 2])
    th, box = th[ok][:n], box[ok][:n]
    u, v = rng.uniform(0, 1, (2, n))
    u[: n // 3] = np.round(u[: n // 3])
    v[n // 3 : 2 * n // 3] = np.round(v[n // 3 : 2 * n // 3])
    return np.column_stack([box[:, 0] + u * (box[:, 1] - box[:, 0]), box[:, 2] + v * (box[:, 3] - box[:, 2]), th])


@pytest.fixture(scope="module")
def tile():
    cfg = parse_config(_tile())
    floor = Floor(cfg)
    model = floor.model
    own = model.readings(model.solve(lay.self_weight_load(model, cfg.plate.density)))[floor.load_cells]
    return cfg, floor, own


def test_a_layout_that_lifts_off_at_an_edge_pose_is_no_longer_called_admissible(tile):
    cfg, floor, own = tile
    wheels = np.array(cfg.robot.wheels)
    few = lay.design_poses(cfg.extent, wheels, 10, np.random.default_rng(0))
    _, old_low, _ = lay.direct_figures(cfg, few, _old_check_grid(cfg.extent, wheels))
    assert old_low.min() > 1.0  # the old check: every cell > 1 N in compression, "admissible"
    _, ext = lay.direct_figures(cfg, few, lay.check_poses(cfg.extent, wheels), refine=True)
    k = int(np.argmin(ext.low))
    assert ext.low[k] < -5.0  # newtons of tension: the floor lifts
    pose = ext.low_at[k]
    assert not reachable(cfg.extent, wheels, pose[None])  # a wheel on the edge: the old grid had no such pose
    on_floor = wheels @ np.array([[np.cos(pose[2]), np.sin(pose[2])], [-np.sin(pose[2]), np.cos(pose[2])]]) + pose[:2]
    assert (on_floor >= -1e-9).all() and (on_floor <= np.array(cfg.extent) + 1e-9).all()
    direct = floor.direct_readings(pose=pose)[3][floor.load_cells] + own  # an FEM solve with the robot there
    assert direct[k] == pytest.approx(ext.low[k], abs=1e-6)
    # no reachable pose, on an edge or not, is below the reported least compression by 1 % of the weight
    samples = _reachable_samples(cfg.extent, wheels, 3000, np.random.default_rng(7))
    assert np.isfinite(floor.pose_readings(samples)).all()  # every sample has its wheels on the floor
    loads = floor.pose_readings(samples)[:, floor.load_cells] + own
    weight = floor.robot.weight
    assert (loads.min(axis=0) >= ext.low - lay.REPORT_TOL * weight).all()
    for p in samples[np.argsort(loads.min(axis=1))[:3]]:  # the samples' worst, solved directly too
        assert (floor.direct_readings(pose=p)[3][floor.load_cells] + own >= ext.low - lay.REPORT_TOL * weight).all()


def test_the_condensed_model_refines_to_the_direct_solves_figures_and_the_search_avoids_lift_off(tile):
    cfg, floor, own = tile
    extra = [(0.0, 0.0), (1.5, 0.0), (1.5, 1.0), (0.0, 1.0), (0.75, 0.0), (0.75, 1.0), (0.3, 0.5), (1.2, 0.5)]
    cands = np.array(TILE_CELLS + extra)
    pr = lay.setup(cfg, 6, "load_cell", cands, n_poses=20)
    model = pr.model
    idx = {tuple(np.round(model.slots[i].position, 9)): i for i in pr.free}
    layout = [idx[p] for p in TILE_CELLS]
    ext = model.extremes(layout)
    order = np.lexsort(np.array(sorted(TILE_CELLS, key=lambda p: idx[p])).T)  # slot order -> config (y, x) order
    _, direct = lay.direct_figures(parse_config(lay.layout_config(_tile(), pr, layout)), model.poses, model.check,
                                   refine=True)  # fmt: skip
    np.testing.assert_allclose(ext.low[order], direct.low, atol=1e-3 * floor.robot.weight)
    assert ext.low.min() < -5.0 and not lay.finish(model, layout, "load_cell").admissible
    result = lay.search(pr)
    chosen = parse_config(lay.layout_config(_tile(), pr, result.chosen))
    fl = Floor(chosen)
    m = fl.model
    own_c = m.readings(m.solve(lay.self_weight_load(m, 700.0)))[fl.load_cells]
    samples = _reachable_samples(cfg.extent, np.array(cfg.robot.wheels), 2000, np.random.default_rng(3))
    true_low = (fl.pose_readings(samples)[:, fl.load_cells] + own_c).min()
    assert true_low >= result.compression.min() - lay.REPORT_TOL * fl.robot.weight
    assert result.admissible == (result.compression.min() > 0)
