"""``floorloc design`` against hostile sizes and layouts that do not hold: refused up front with the
estimate and the option to change, one line, no traceback, nothing written."""

from __future__ import annotations

import tomllib

import pytest
from conftest import EXAMPLES
from test_hostile import assert_one_line, invoke, listing

from floorloc import memory

SIM = EXAMPLES / "paper_sim.toml"
#: Four cells bunched in the middle of the paper's panel: the plate see-saws when the robot nears an edge.
BUNCH = "0.5 0.5\n0.7 0.5\n0.5 0.7\n0.7 0.7\n"


@pytest.fixture
def machine(monkeypatch):
    """A machine with 16 GB available, whatever this one has."""
    monkeypatch.setattr(memory, "available_memory", lambda: 16_000_000_000)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--candidates", "grid:1e-9"], "--candidates grid:1e-9: 1.4e+18 candidate slots"),
        (["--candidates", "grid:1e-4"], "--candidates grid:1e-4: 144,024,001 candidate slots"),
        (["--candidates", "grid:0.001"], "--candidates grid:0.001: 1,442,401 candidate slots on a 1,200 x 1,200"),
        (["--poses", "100000000"], "--poses 100,000,000: 100,000,000 design poses x 625 candidate slots"),
    ],
)
def test_a_design_too_large_for_memory_is_refused_up_front_naming_the_option(machine, tmp_path, args, message):
    res = invoke("design", SIM, "--sensors", "9", *args, "--out", tmp_path / "layout.toml")
    assert_one_line(res, 1, message)
    assert "this machine has 16 GB available" in res.stderr and "need about" in res.stderr
    assert "element_size" not in res.stderr
    assert listing(tmp_path) == {}


def test_as_many_sensors_as_candidates_is_the_candidates_themselves(tmp_path):
    out = tmp_path / "layout.toml"
    res = invoke("design", SIM, "--sensors", "9", "--candidates", "grid:0.6", "--poses", "20", "--out", out)
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit)
    assert res.exit_code == 0, res.output
    doc = tomllib.loads(out.read_text())
    assert sorted(tuple(s["position"]) for s in doc["sensors"]) == [
        (x, y) for x in (0.0, 0.6, 1.2) for y in (0.0, 0.6, 1.2)
    ]


def test_a_layout_that_lifts_off_is_not_written_unless_allowed(tmp_path, monkeypatch):
    cands = tmp_path / "bunch.txt"
    cands.write_text(BUNCH)
    out = tmp_path / "layout.toml"
    args = ["design", SIM, "--sensors", "4", "--candidates", cands, "--poses", "20", "--out", out]
    res = invoke(*args, "--plot", tmp_path / "design.png")
    assert_one_line(res, 1, "design: no admissible layout of 4 load_cell sensors found, nothing written: the cell at")
    assert "lifts off" in res.stderr and "--allow-inadmissible" in res.stderr and "try more load cells" in res.stderr
    assert sorted(listing(tmp_path)) == ["bunch.txt"]

    from floorloc import plots

    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    res = invoke(*args, "--plot", tmp_path / "design.png", "--allow-inadmissible")
    assert res.exit_code == 0, res.output
    assert "chosen (NOT admissible, least compression -" in " ".join(res.stdout.split())
    assert [s["position"] for s in tomllib.loads(out.read_text())["sensors"]] == [
        [0.5, 0.5], [0.7, 0.5], [0.5, 0.7], [0.7, 0.7]
    ]  # fmt: skip
    (ax,) = figures[0].axes
    assert "design bound" in ax.get_title() and "not admissible" in ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("chosen: ") and t.endswith("mm, NOT admissible") for t in labels), labels
    assert any(t.startswith("input: 0.") and t.endswith(" mm") for t in labels), labels  # the 3 x 3 grid holds


def test_a_floor_without_density_is_warned_that_its_weight_is_not_counted(tmp_path):
    light = tmp_path / "light.toml"
    light.write_text("".join(line for line in SIM.read_text().splitlines(True) if not line.startswith("density")))
    cands = tmp_path / "bunch.txt"
    cands.write_text(BUNCH)
    args = ["--sensors", "4", "--candidates", cands, "--poses", "20", "--out", tmp_path / "l.toml"]
    res = invoke("design", light, *args, "--allow-inadmissible")
    assert res.exit_code == 0, res.output
    (warning,) = res.stderr.splitlines()
    assert warning.startswith("warning: ") and "no density" in warning and "weight" in warning
    assert "the plate's weight not counted" in " ".join(res.stdout.split())
