"""What the figures show: Fig. 4 starts from the filter's start cloud, one colour per method, legends off the plate."""

from __future__ import annotations

import subprocess
import sys

import matplotlib.colors as mcolors
import matplotlib.figure
import numpy as np
import pytest
from conftest import EXAMPLES, paper_filter
from matplotlib.backends.backend_agg import FigureCanvasAgg

from floorloc import evaluation as ev
from floorloc import plots
from floorloc.config import load_config
from floorloc.floor import Floor
from floorloc.localization import START, Options, localize
from floorloc.sim import simulate


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(EXAMPLES / "paper_sim.toml"), use_cache=False)


@pytest.fixture(scope="module")
def run(floor):
    return simulate(floor, "figure8", 1.0, rng=np.random.default_rng(0))


def test_the_start_cloud_is_spread_over_the_plate_and_later_ones_are_concentrated(floor, run):
    traj = paper_filter(floor, run, (START, 0, 10))
    lx, ly = floor.cfg.plate.size
    start = traj.snapshots[START]
    assert start.shape == (2000, 3)
    assert start[:, 0].std() > 0.2 * lx and start[:, 1].std() > 0.2 * ly  # uniform: size / sqrt(12) = 0.29 size
    assert len(np.unique(traj.snapshots[0][:, :3], axis=0)) < 200  # frame 0's update has collapsed it
    later = traj.snapshots[10]
    assert later[:, 0].std() < 0.01 * lx and later[:, 1].std() < 0.01 * ly


def test_keeping_the_start_cloud_changes_nothing_the_filter_does(floor, run):
    plain = paper_filter(floor, run, (10,))
    watched = paper_filter(floor, run, (START, 10))
    np.testing.assert_array_equal(plain.poses, watched.poses)
    np.testing.assert_array_equal(plain.snapshots[10], watched.snapshots[10])
    assert START not in plain.snapshots


def test_methods_without_particles_keep_no_start_cloud(floor, run):
    start = Options(initial_pose=tuple(run.truth[0]))
    traj = localize(floor, run.t, run.readings, run.controls, method="ekf", options=start, snapshot_frames=(START, 0))
    assert traj.snapshots == {}


@pytest.fixture
def drawn(monkeypatch):
    """Every figure saved, as {"lines": label -> colour, "legend": text -> colour, "overlap": bool} in order."""
    seen = []
    savefig = matplotlib.figure.Figure.savefig

    def record(fig, *args, **kwargs):
        canvas = FigureCanvasAgg(fig)  # the figures carry no canvas of their own (no pyplot): lay it out here
        canvas.draw()
        renderer = canvas.get_renderer()
        lines = {ln.get_label(): mcolors.to_hex(ln.get_color()) for ax in fig.axes for ln in ax.get_lines()}
        legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
        legend = {
            t.get_text(): mcolors.to_hex(h.get_color())
            for lg in legends
            for h, t in zip(lg.legend_handles, lg.get_texts())
            if hasattr(h, "get_color")
        }
        plates = [ax.get_window_extent(renderer) for ax in fig.axes if ax.get_aspect() == 1.0]
        boxes = [lg.get_window_extent(renderer) for lg in legends]
        overlap = any(b.overlaps(p) for b in boxes for p in plates)
        seen.append({"lines": lines, "legend": legend, "overlap": overlap})
        return savefig(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    return seen


def test_a_method_has_one_colour_in_every_figure_and_legends_stay_off_the_plate(floor, run, drawn, tmp_path):
    traj = paper_filter(floor, run, (START, 0, 10))
    ekf = localize(
        floor, run.t, run.readings, run.controls, method="ekf", options=Options(initial_pose=tuple(run.truth[0]))
    )
    estimates = {"pf": traj.poses, "ekf": ekf.poses}
    plots.trajectory_figure(floor.cfg, run.truth, estimates, tmp_path / "trajectory.png")
    errors = {m: ev.position_errors(run.truth, p) for m, p in estimates.items()}
    plots.error_figure(run.t, errors, tmp_path / "errors.png", bound=np.full(len(run.t), 1e-4))
    rows = {"pf (zoom +-2 cm)": (traj.snapshots, traj.poses, 0.02)}
    plots.particle_clouds_figure(floor.cfg, run.t, run.truth, rows, tmp_path / "particles.png")
    trajectory, error, particles = drawn

    pf, ekf_c = plots.colour("pf"), plots.colour("ekf")
    assert mcolors.to_hex(pf) != mcolors.to_hex(ekf_c)
    assert trajectory["lines"]["pf"] == error["lines"]["pf"] == mcolors.to_hex(pf)
    assert trajectory["lines"]["ekf"] == error["lines"]["ekf"] == mcolors.to_hex(ekf_c)
    assert trajectory["lines"]["truth"] == mcolors.to_hex(plots.COLOURS["truth"])
    assert error["lines"]["PCRB (position)"] == mcolors.to_hex(plots.COLOURS["bound"])
    assert particles["legend"]["pf particles"] == mcolors.to_hex(pf)  # the row label's first word names the method
    assert not trajectory["overlap"] and not particles["overlap"]
    for path in ("trajectory.png", "errors.png", "particles.png"):
        assert (tmp_path / path).stat().st_size > 10_000


def test_names_outside_the_mapping_get_a_stable_spare_colour():
    assert plots.colour("my-filter") == plots.colour("my-filter") != plots.colour("pf")
    assert plots.colour("estimate") == plots.COLOURS["estimate"]


def test_plotting_leaves_the_users_backend_and_pyplot_alone():
    """A notebook's backend is its own: importing plots and drawing a figure neither picks one nor imports pyplot."""
    code = """
import io, sys
import matplotlib
matplotlib.use("svg")
import numpy as np
from floorloc import plots
buf = io.BytesIO()
plots.error_figure(np.arange(3.0), {"pf": np.full(3, 1e-3)}, buf, bound=np.full(3, 1e-4))
print(matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules, buf.getvalue()[:4] == b"\\x89PNG")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["svg", "False", "True"]


@pytest.fixture
def figures(monkeypatch):
    """Every figure saved, laid out (so that limits and boxes are final), as matplotlib Figure objects in order."""
    seen = []
    savefig = matplotlib.figure.Figure.savefig

    def keep(fig, *args, **kwargs):
        FigureCanvasAgg(fig).draw()
        seen.append(fig)
        return savefig(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return seen


def _by_gid(ax, gid):
    return [ln for ln in ax.get_lines() if ln.get_gid() == gid]


def _fills(ax, xy, fraction):
    """Whether the points xy (N, 2) lie in ax's view and (unless they are a few points) their 5-95 % spread
    covers ``fraction`` of it."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    if len(np.unique(xy, axis=0)) < 5:  # a collapsed cloud: one dot, in view
        return inside.mean() > 0.95
    spread = np.percentile(xy, 95, axis=0) - np.percentile(xy, 5, axis=0)
    return inside.mean() > 0.95 and spread[0] > fraction * (x1 - x0) and spread[1] > fraction * (y1 - y0)


def test_fig4_has_units_on_every_axis_and_shows_each_cloud_at_a_scale_it_can_be_seen(floor, run, figures):
    """Zoomed panels fit the cloud (a converged one is a fraction of a mm: a fixed +-2 cm window showed only
    the estimate's marker); whole-plate panels zoom on a speck of a cloud in an inset that hides no load cell."""
    import io

    traj = paper_filter(floor, run, (START, 0, 10))
    rows = {"pf-paper": (traj.snapshots, traj.poses, None), "pf (zoomed)": (traj.snapshots, traj.poses, 0.02)}
    plots.particle_clouds_figure(floor.cfg, run.t, run.truth, rows, io.BytesIO())
    (fig,) = figures
    panels = [ax for ax in fig.axes if ax.get_label() != "inset_axes"]
    assert len(panels) == 6
    plate, zoomed = panels[:3], panels[3:]
    for ax in panels:
        assert "[m]" in ax.get_xlabel() and "[m]" in ax.get_ylabel() or "[mm]" in ax.get_xlabel() + ax.get_ylabel()
    for ax in zoomed:
        assert ax.get_xlabel().endswith("[mm]") and ax.get_ylabel().endswith("[mm]")
    for ax in zoomed[1:]:
        (cloud,) = _by_gid(ax, "particles")
        assert _fills(ax, cloud.get_xydata(), 0.25), ax.get_title()
    # pf-paper's start cloud covers the plate: the widest window, +-2 cm (or out to the cloud's median), shows part
    x1, xy = zoomed[0].get_xlim()[1], _by_gid(zoomed[0], "particles")[0].get_xydata()
    assert 20 <= x1 < 30 and np.any(np.all(np.abs(xy) < x1, axis=1))
    for ax, k in zip(plate[1:], (0, 10)):  # after the start: a cloud of < 1 mm on a 1.2 m plate
        (inset,) = ax.child_axes
        (cloud,) = _by_gid(inset, "particles")
        assert len(cloud.get_xydata()) == len(traj.snapshots[k])
        assert _fills(inset, cloud.get_xydata(), 0.25)
        assert "mm" in inset.get_title()
        box = inset.get_position().transformed(fig.transFigure).transformed(ax.transAxes.inverted())
        cells = ax.transAxes.inverted().transform(ax.transData.transform([s.position for s in floor.cfg.sensors]))
        assert not any(box.contains(*c) for c in cells)
    for ax in panels:  # the estimate never hides the cloud: hollow, or under it
        for est in _by_gid(ax, "estimate"):
            assert est.get_markerfacecolor() == "none"


def _loop(centre, radius, n=161):
    a = np.linspace(0, 1.8 * np.pi, n)
    return np.column_stack([centre[0] + radius * np.cos(a), centre[1] + 0.7 * radius * np.sin(a), a + np.pi / 2])


def test_trajectory_methods_have_their_own_line_style_and_an_error_panel_in_mm(figures):
    import io

    truth = _loop((0.6, 0.6), 0.3)
    rng = np.random.default_rng(1)
    estimates = {m: truth + rng.normal(0, 2e-4, truth.shape) for m in ("pf", "pf-paper", "ekf", "cop", "my-filter")}
    t = np.arange(len(truth)) * 0.05
    plots.trajectory_figure(None, truth, estimates, io.BytesIO(), t=t)
    (fig,) = figures
    plate = next(ax for ax in fig.axes if ax.get_title().startswith("True and estimated"))
    lines = {ln.get_label(): ln for ln in plate.get_lines()}
    looks = {m: (str(lines[m].get_linestyle()), lines[m].get_marker()) for m in [*estimates, "truth"]}
    assert len(set(looks.values())) == len(looks)  # no two methods (nor the truth) look alike
    assert all(lines[m].get_marker() not in ("None", "", None) for m in estimates)
    (errs,) = [ax for ax in fig.axes if ax.get_ylabel() == "position error [mm]"]
    drawn = {ln.get_label(): ln for ln in errs.get_lines()}
    for m, est in estimates.items():
        np.testing.assert_allclose(drawn[f"{m} error"].get_ydata(), ev.position_errors(truth, est) * 1e3)
        assert drawn[f"{m} error"].get_linestyle() == lines[m].get_linestyle()
    assert errs.get_xlabel() == "t [s]"


def test_errors_figure_has_a_heading_panel_in_degrees(figures):
    import io

    t = np.arange(50) * 0.05
    heading = np.deg2rad(np.linspace(-5, 5, 50))
    plots.error_figure(t, {"pf": np.full(50, 1e-3)}, io.BytesIO(), headings={"pf": heading})
    (fig,) = figures
    (hx,) = [ax for ax in fig.axes if "heading" in ax.get_ylabel()]
    assert "°" in hx.get_ylabel() and hx.get_xlabel() == "t [s]"
    (line,) = hx.get_lines()
    np.testing.assert_allclose(line.get_ydata(), np.maximum(np.abs(np.linspace(-5, 5, 50)), 1e-3))


@pytest.mark.parametrize("with_floor", [True, False])
def test_a_bench_loop_fills_the_trajectory_figure(with_floor, figures):
    """A 1 kg robot's 8 s loop (19 cm x 13 cm) on the 60 cm bench board: the view fits the tracks, and the
    plate's axes take most of the figure."""
    import io

    cfg = load_config(EXAMPLES / "paper_real.toml") if with_floor else None
    truth = _loop((0.4, 0.3), 0.095)
    plots.trajectory_figure(cfg, truth, {"estimate": truth + 2e-4}, io.BytesIO(), t=np.arange(len(truth)) * 0.05)
    (fig,) = figures
    plate = fig.axes[0]
    assert plate.get_aspect() == 1.0
    xy = truth[:, :2]
    (x0, x1), (y0, y1) = plate.get_xlim(), plate.get_ylim()
    assert np.ptp(xy[:, 0]) > 0.8 * (x1 - x0) and np.ptp(xy[:, 1]) > 0.8 * (y1 - y0)
    box = plate.get_position()  # in figure fraction, after the layout and the aspect
    assert box.width > 0.5 and box.height > 0.75  # the rest: the key and the error panel beside
    assert box.width * fig.get_figwidth() / (box.height * fig.get_figheight()) == pytest.approx(
        (x1 - x0) / (y1 - y0), rel=0.02
    )
