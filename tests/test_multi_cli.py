"""Several robots on one floor, the plumbing: the [[robots]] config, the simulator's summed readings and payload
steps, the files simulate, localize and evaluate read and write, and what they refuse."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import EXAMPLES

from floorloc.cli import cli
from floorloc.config import load_config, parse_config, read_toml
from floorloc.errors import ConfigError, FloorlocError
from floorloc.floor import Floor
from floorloc.io.recordings import read_controls, read_mass, read_tum
from floorloc.robot import wheel_loads, wheel_positions

TWO = EXAMPLES / "two_robots.toml"
DOCS = EXAMPLES.parent / "docs" / "multi.md"
# The shipped waypoints of docs/multi.md's commands (x, y [m]).
W1 = np.loadtxt(EXAMPLES / "w1.csv", delimiter=",", skiprows=1).tolist()
W2 = np.loadtxt(EXAMPLES / "w2.csv", delimiter=",", skiprows=1).tolist()


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def _waypoints(tmp, name, points):
    path = tmp / name
    path.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in points))
    return path


def _two(tmp):
    return [
        "--trajectory",
        f"r1=waypoints:{EXAMPLES / 'w1.csv'}",
        "--trajectory",
        f"r2=waypoints:{EXAMPLES / 'w2.csv'}",
    ]


def _doc_commands() -> list[list[str]]:
    """The floorloc commands of docs/multi.md's first sh block, continuation lines joined, comments dropped."""
    import shlex

    text = DOCS.read_text()
    block = text.split("```sh\n", 1)[1].split("```", 1)[0].replace("\\\n", " ")
    return [shlex.split(line, comments=True)[1:] for line in block.splitlines() if line.startswith("floorloc ")]


def test_the_docs_first_commands_run_as_written(tmp_path, monkeypatch):
    """docs/multi.md: simulate with the shipped waypoints (r2 lifted off at 5 s), localize, evaluate with the
    joint PCRB, run as written from a folder holding examples/ (localize with fewer particles, to be quick)."""
    simulate, localize, evaluate = _doc_commands()[:3]
    assert simulate[0] == "simulate" and "--present" in simulate and localize[0] == "localize"
    (tmp_path / "examples").symlink_to(EXAMPLES)
    monkeypatch.chdir(tmp_path)
    res = invoke(*simulate)
    assert res.exit_code == 0, res.output
    t_r2, _ = read_tum(tmp_path / "run" / "groundtruth_r2.tum")
    assert (t_r2[0], t_r2[-1]) == (0.0, 4.95)  # lifted off at 5 s
    res = invoke(*localize, "--particles", "300", "--seed", "3")
    assert res.exit_code == 0, res.output
    res = invoke(*evaluate, "--json")
    assert res.exit_code == 0, res.output
    figures = json.loads(res.stdout)["robots"]
    assert (figures["r1"]["n"], figures["r2"]["n"]) == (121, 100)  # r2 scored while it is on the floor
    for rid in ("r1", "r2"):
        assert 0 < figures[rid]["pcrb_position_rms"] < 0.005 and figures[rid]["position_rmse_converged"] < 0.02
    assert figures["r1"]["mass_known"] and not figures["r2"]["mass_known"]


# ----------------------------------------------------------------------------- config


def _robots_config(**change):
    data = read_toml(TWO)
    for key, value in change.items():
        data[key] = value
    return data


def test_the_example_describes_two_robots_with_their_loads_per_kg():
    floor = Floor(load_config(TWO))
    r1, r2 = floor.robots
    assert (r1.id, r2.id, r1.payload, r2.payload) == ("r1", "r2", None, (0.0, 10.0))
    # Loads are linear in the total mass: unit loads times the mass are wheel_loads, and sum to g per kg.
    assert np.allclose(r2.unit_loads * 19.0, wheel_loads(19.0, r2.wheels, r2.center_of_mass), rtol=1e-13)
    assert r2.unit_loads.sum() == pytest.approx(9.80665, rel=1e-12)
    with pytest.raises(FloorlocError, match=r"several robots \(\[\[robots\]\]\)"):
        _ = floor.robot  # no single robot to take silently


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["robots"][1].update(id="r1"), "robots[1].id: 'r1' used twice (robots[0])"),
        (lambda d: d["robots"][1].update(payload=[5.0, 2.0]), "robots[1].payload: min 5 kg is above max 2 kg"),
        (lambda d: d["robots"][0].update(payload=[-1.0, 2.0]), "robots[0].payload: both ends must be >= 0 kg"),
        (lambda d: d["robots"][0].update(id="a/b"), "robots[0].id: must be letters, digits"),
        (lambda d: d["robots"][0].pop("id"), "robots[0].id: missing required key"),
        (lambda d: d.update(robot=dict(d["robots"][0], id=None) | {"id": None}), None),
        (lambda d: d.update(robots=[]), "robots: needs at least 1 robot (got 0)"),
    ],
    ids=["duplicate id", "payload min > max", "negative payload", "id not a file name", "no id", "both", "empty"],
)
def test_bad_robot_lists_are_one_line_each(change, message):
    data = _robots_config()
    change(data)
    if message is None:  # [robot] and [[robots]] together
        robot = {k: v for k, v in data["robots"][0].items() if k not in ("id", "payload")}
        data["robot"] = robot
        message = "robots: give [robot] (one robot) or [[robots]] (several), not both"
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    assert info.value.problems == [message] or any(p.startswith(message) for p in info.value.problems)
    assert len(info.value.problems) == 1


def test_a_single_robot_config_is_as_before():
    floor = Floor(load_config(EXAMPLES / "raised_floor.toml"))
    assert floor.cfg.robots is None and floor.robot.weight == pytest.approx(98.0665)
    (only,) = floor.robots
    assert only.id == "robot" and np.allclose(only.model().loads, floor.robot.loads)


# ----------------------------------------------------------------------------- the simulator


@pytest.fixture(scope="module")
def floor():
    fl = Floor(load_config(TWO), use_cache=False)
    _ = fl.field
    return fl


def test_readings_are_the_sum_of_each_robots_direct_readings(floor, monkeypatch):
    import floorloc.sim.multi as multi

    monkeypatch.setattr(multi, "white_readings", lambda r, s, rng: r.copy())  # the readings without noise
    specs = {"r1": ("waypoints", np.array(W1)), "r2": ("waypoints", np.array(W2))}
    run = multi.simulate_many(floor, specs, 3.0, rng=np.random.default_rng(1), payloads={"r2": [(1.0, 4.0)]})
    r1, r2 = floor.robots
    expected = np.zeros_like(run.readings)
    for robot in (r1, r2):
        part = run.robots[robot.id]
        for k in range(len(run.t)):  # each frame on its own, with that frame's wheel loads
            loads = wheel_loads(part.mass[k], robot.wheels, robot.center_of_mass)
            expected[k] += floor.field.pose_readings(part.truth[k : k + 1], robot.wheels, loads)[0]
    assert np.allclose(run.readings, expected, rtol=1e-12, atol=1e-9)
    # ... and the floor's direct answer for every wheel of both robots as point loads, at the step's frame.
    k = int(np.searchsorted(run.t, 1.0))
    points = [
        (x, y, f)
        for robot in (r1, r2)
        for (x, y), f in zip(
            wheel_positions(run.robots[robot.id].truth[k], robot.wheels)[0],
            robot.loads(run.robots[robot.id].mass[k]),
        )
    ]
    assert np.allclose(floor.direct_readings(points)[3], run.readings[k], rtol=1e-9, atol=1e-9)
    assert run.readings[k, floor.load_cells].sum() == pytest.approx((10 + 15 + 4) * 9.80665, rel=1e-9)


def test_payload_steps_change_the_mass_at_their_times(floor):
    from floorloc.sim.multi import simulate_many

    specs = {"r1": ("waypoints", np.array(W1)), "r2": ("waypoints", np.array(W2))}
    run = simulate_many(floor, specs, 3.0, rng=np.random.default_rng(2), payloads={"r2": [(1.0, 4.0), (2.0, 0.0)]})
    m = run.robots["r2"].mass
    assert np.array_equal(m, np.where((run.t >= 1.0) & (run.t < 2.0), 19.0, 15.0))
    assert np.all(run.robots["r1"].mass == 10.0) and run.robots["r2"].payload_times == (1.0, 2.0)


def test_realistic_readings_weigh_both_robots_and_the_payload(floor):
    from floorloc.sim.multi import simulate_many

    specs = {"r1": ("waypoints", np.array(W1)), "r2": ("waypoints", np.array(W2))}
    run = simulate_many(floor, specs, 2.0, rng=np.random.default_rng(3), payloads={"r2": [(1.0, 4.0)]}, realistic=True)
    total = (
        np.median(run.readings[:, floor.load_cells].sum(axis=1)[run.t < 0.9]),
        np.median(run.readings[:, floor.load_cells].sum(axis=1)[run.t > 1.5]),
    )
    assert total == pytest.approx((25 * 9.80665, 29 * 9.80665), rel=0.01)


# ----------------------------------------------------------------------------- simulate's files


def test_simulate_writes_frames_and_each_robots_files(tmp_path):
    out = tmp_path / "run"
    res = invoke("simulate", TWO, *_two(tmp_path), "--payload", "r2=1:4,2:0", "--duration", "3", "--out", out)
    assert res.exit_code == 0, res.output
    names = {p.name for p in out.iterdir()}
    assert names == {"frames.csv"} | {
        f"{s}_{i}.{e}" for i in ("r1", "r2") for s, e in (("groundtruth", "tum"), ("controls", "csv"), ("mass", "csv"))
    }
    t, mass, std = read_mass(out / "mass_r2.csv")
    assert std is None and mass[t < 1].max() == 15.0 and np.all(mass[(t >= 1) & (t < 2)] == 19.0)
    assert np.all(mass[t >= 2] == 15.0)
    t_gt, gt = read_tum(out / "groundtruth_r1.tum")
    assert np.allclose(gt[0, :2], W1[0]) and len(t_gt) == len(t) == 61
    assert read_controls(out / "controls_r2.csv")[1].shape == (61, 2)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--trajectory", "r9=circle"], "--trajectory r9=circle: 'r9' is no robot of the config (robots: r1, r2)"),
        (["--payload", "r1=1:3"], "payload of 'r1': the robot has no payload range in the config"),
        (["--payload", "r2=1:30"], "payload of 'r2': 30 kg at 1 s is outside its payload range [0, 10] kg"),
        (["--payload", "r2=2:1,1:0"], "payload of 'r2': step times must increase"),
    ],
    ids=["unknown robot", "payload on a known mass", "payload above its range", "steps out of order"],
)
def test_simulate_refuses_and_writes_nothing(tmp_path, extra, message):
    res = invoke("simulate", TWO, *_two(tmp_path), *extra, "--duration", "3", "--out", tmp_path / "run")
    assert res.exit_code == 1 and res.stderr.splitlines() == [f"error: {message}"] or message in res.stderr
    assert len(res.stderr.splitlines()) == 1 and not (tmp_path / "run").exists()


def test_overlapping_start_poses_and_paths_are_refused(tmp_path):
    a = f"r1=waypoints:{_waypoints(tmp_path, 'a.csv', W1)}"
    near = f"r2=waypoints:{_waypoints(tmp_path, 'b.csv', [[0.5, 0.5], [0.5, 1.2]])}"
    res = invoke("simulate", TWO, "--trajectory", a, "--trajectory", near, "--duration", "2", "--out", tmp_path / "o")
    assert res.exit_code == 1 and "robots 'r1' and 'r2': start poses overlap" in res.stderr
    assert "convex hulls of their wheels" in res.stderr
    cross = f"r2=waypoints:{_waypoints(tmp_path, 'c.csv', [[1.5, 0.4], [0.6, 0.4]])}"
    res = invoke("simulate", TWO, "--trajectory", a, "--trajectory", cross, "--duration", "6", "--out", tmp_path / "o")
    assert res.exit_code == 1 and "robots 'r1' and 'r2': paths overlap at t = " in res.stderr
    assert not (tmp_path / "o").exists()


def test_footprints_overlap_is_exact_for_two_squares():
    from floorloc.sim.multi import footprint, footprints_overlap

    square = footprint(np.array([[0.1, 0.1], [-0.1, 0.1], [0.0, 0.0], [-0.1, -0.1], [0.1, -0.1]]))
    assert len(square) == 4  # the wheel inside is no corner
    at = np.zeros((4, 3))
    # side by side, just apart, a diamond's corner 0.0014 into the square, a diamond whose box (not itself) overlaps
    other = np.array([[0.199, 0.0, 0.0], [0.201, 0.0, 0.0], [0.24, 0.0, np.pi / 4], [0.22, 0.22, np.pi / 4]])
    assert footprints_overlap(at, square, other, square).tolist() == [True, False, True, False]


# ----------------------------------------------------------------------------- localize and evaluate


class _Track:
    def __init__(self, t, poses, mass):
        self.t, self.poses, self.mass = t, poses, mass
        self.cov = np.zeros((len(t), 3, 3))
        self.mass_std = np.full(len(t), 0.5)


@pytest.fixture
def stand_in(monkeypatch, tmp_path):
    """A stand-in for floorloc.filters.multi that checks what the CLI passes and what it writes and scores,
    to the digit: every robot 'found' at the truth of the run in tmp_path/run, its mass the base mass."""
    import sys
    import types
    from dataclasses import dataclass

    seen = {}
    fake = types.ModuleType("floorloc.filters.multi")

    @dataclass
    class RobotSpec:
        id: str
        wheels: np.ndarray
        unit_loads: np.ndarray
        mass: float
        payload: tuple | None

    def localize_many(floor, robots, t, frames, controls, options, rng):
        seen.update(robots=robots, controls=controls, options=options, frames=frames.shape)
        out = {}
        for r in robots:
            t_gt, gt = read_tum(tmp_path / "run" / f"groundtruth_{r.id}.tum")
            out[r.id] = _Track(t, gt, np.full(len(t), r.mass))
        return out

    def localize_auto(floor, robot, t, frames, options, rng):
        return {0: _Track(t[:5], np.tile([0.5, 0.5, 0.0], (5, 1)), np.full(5, robot.mass))}

    fake.RobotSpec, fake.localize_many, fake.localize_auto = RobotSpec, localize_many, localize_auto
    monkeypatch.setitem(sys.modules, "floorloc.filters.multi", fake)
    return seen


def test_localize_and_evaluate_several_robots(tmp_path, stand_in):
    run = tmp_path / "run"
    res = invoke("simulate", TWO, *_two(tmp_path), "--payload", "r2=1:4", "--duration", "3", "--out", run)
    assert res.exit_code == 0, res.output
    est = tmp_path / "est"
    res = invoke("localize", TWO, run / "frames.csv", "--controls", f"r1={run / 'controls_r1.csv'}",
                 "--particles", "500", "--out", est)  # fmt: skip
    assert res.exit_code == 0, res.output
    assert {p.name for p in est.iterdir()} == {"r1.tum", "r1.mass.csv", "r2.tum", "r2.mass.csv"}
    assert [r.id for r in stand_in["robots"]] == ["r1", "r2"] and stand_in["options"].particles == 500
    assert stand_in["controls"]["r1"].shape == (61, 2) and stand_in["controls"]["r2"] is None
    assert stand_in["robots"][1].payload == (0.0, 10.0) and stand_in["robots"][1].mass == 15.0
    t, m, s = read_mass(est / "r2.mass.csv")
    assert np.all(m == 15.0) and np.all(s == 0.5)

    res = invoke("evaluate", "--gt", run, "--est", est, "--json", "--plot", tmp_path / "plots")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "plots" / "multi.png").read_bytes()[:4] == b"\x89PNG"
    figures = json.loads(res.stdout)["robots"]
    assert figures["r1"]["position_rmse"] == 0.0 and figures["r2"]["n"] == 61
    (change,) = figures["r2"]["mass_changes"]  # the stand-in never saw the 4 kg
    assert (change["t"], change["before"], change["after"], change["error_1s"]) == (1.0, 15.0, 19.0, 4.0)
    assert change["error_over_std_1s"] == pytest.approx(8.0)


def test_the_filter_localizes_both_robots_and_weighs_the_payload(tmp_path):
    """End to end with the multi-robot filter: simulate, localize (r1 with its controls, r2 without), evaluate."""
    run, est = tmp_path / "run", tmp_path / "est"
    res = invoke("simulate", TWO, *_two(tmp_path), "--payload", "r2=1.5:4", "--duration", "4", "--out", run)
    assert res.exit_code == 0, res.output
    res = invoke("localize", TWO, run / "frames.csv", "--controls", f"r1={run / 'controls_r1.csv'}",
                 "--particles", "400", "--seed", "1", "--out", est)  # fmt: skip
    assert res.exit_code == 0, res.output
    res = invoke("evaluate", TWO, "--gt", run, "--est", est, "--json")  # with the joint PCRB
    assert res.exit_code == 0, res.output
    figures = json.loads(res.stdout)["robots"]
    for rid in ("r1", "r2"):
        assert figures[rid]["converged_at"] is not None and figures[rid]["position_rmse_converged"] < 0.01
        assert 0 < figures[rid]["pcrb_position_rms_converged"] < 0.005 and figures[rid]["rmse_over_pcrb"] < 3
    assert figures["r1"]["mass_error_max"] < 1e-9  # a known mass is used as given
    (change,) = figures["r2"]["mass_changes"]
    assert (change["before"], change["after"]) == (15.0, 19.0) and change["error_1s"] < 0.5
    assert change["bound_1s"] > 0 and change["error_over_bound_1s"] is not None


def _three_of_a_kind(tmp):
    """The two-robot floor with three robots of r1's type, a, b and c."""
    text = TWO.read_text()
    head, motion = text.split("[[robots]]")[0], text[text.index("[motion]") :]
    robot = (
        '[[robots]]\nid = "{}"\nmass = 10.0\nwheels = [[0.15, 0.10], [0.15, -0.10], [-0.15, -0.10], [-0.15, 0.10]]\n'
        "center_of_mass = [0.0, 0.0]\n\n"
    )
    path = tmp / "three.toml"
    path.write_text(head + "".join(robot.format(i) for i in "abc") + motion)
    return path


def test_robots_put_down_and_lifted_off_are_tracked_by_auto(tmp_path):
    three, run, tracks = _three_of_a_kind(tmp_path), tmp_path / "run", tmp_path / "tracks"
    paths = {"a": [[0.4, 0.4], [0.4, 1.4]], "b": [[1.2, 1.4], [1.2, 0.4]], "c": [[2.0, 0.4], [2.0, 1.4]]}
    spec = [f"--trajectory={i}=waypoints:{_waypoints(tmp_path, f'{i}.csv', w)}" for i, w in paths.items()]
    res = invoke("simulate", three, *spec, "--present", "b=1:3", "--present", "c=2:", "--duration", "4", "--out", run)
    assert res.exit_code == 0, res.output
    t_b, _ = read_tum(run / "groundtruth_b.tum")  # its files hold the frames it is on the floor
    assert (t_b[0], t_b[-1], len(read_mass(run / "mass_c.csv")[0])) == (1.0, 2.95, 41)
    res = invoke("localize", three, run / "frames.csv", "--robots", "auto", "--particles", "300", "--out", tracks)
    assert res.exit_code == 0, res.output
    res = invoke("evaluate", "--gt", run, "--est", tracks, "--json")
    assert res.exit_code == 0, res.output
    figures = json.loads(res.stdout)
    assert figures["tracks"] == {"track0": "a", "track1": "b", "track2": "c"} and figures["identity_switches"] == 0
    assert figures["ospa_mean"] < 0.02


@pytest.mark.parametrize(("window", "span"), [("r2=:1.5", (0.0, 1.45)), ("r2=1:", (1.0, 2.5))], ids=["lift", "put"])
def test_localize_by_id_follows_robots_put_down_and_lifted_off(tmp_path, window, span):
    """simulate --present, then localize by id with each robot's own controls (r2's cover only its frames on
    the floor): accepted, r2.tum holds poses only while r2 is on the floor (its track ends within a frame of
    the lift-off, starts within two of the put-down), and evaluate scores both robots on their frames."""
    run, est = tmp_path / "run", tmp_path / "est"
    res = invoke("simulate", TWO, *_two(tmp_path), "--present", window, "--duration", "2.5", "--out", run)
    assert res.exit_code == 0, res.output
    assert tuple(read_controls(run / "controls_r2.csv")[0][[0, -1]]) == span
    res = invoke("localize", TWO, run / "frames.csv", "--controls", f"r1={run / 'controls_r1.csv'}",
                 "--controls", f"r2={run / 'controls_r2.csv'}", "--particles", "300", "--seed", "5", "--out", est)  # fmt: skip
    assert res.exit_code == 0, res.output
    t_est, _ = read_tum(est / "r2.tum")
    assert span[0] <= t_est[0] <= span[0] + 2 * 0.05 + 1e-9 and span[1] <= t_est[-1] <= span[1] + 0.05 + 1e-9
    assert len(read_tum(est / "r1.tum")[0]) == 51
    res = invoke("evaluate", TWO, "--gt", run, "--est", est, "--json")
    assert res.exit_code == 0, res.output
    figures = json.loads(res.stdout)["robots"]
    assert figures["r2"]["n"] == len(t_est) and figures["r1"]["n"] == 51
    assert figures["r1"]["position_rmse_converged"] < 0.005
    if window.endswith(":"):
        return
    # A controls file cut short of its robot's frames on the floor is refused, not taken as "held still".
    short = tmp_path / "r1_short.csv"
    short.write_text("".join((run / "controls_r1.csv").read_text().splitlines(keepends=True)[:21]))
    res = invoke("localize", TWO, run / "frames.csv", "--controls", f"r1={short}",
                 "--controls", f"r2={run / 'controls_r2.csv'}", "--particles", "300", "--seed", "5",
                 "--out", tmp_path / "est2")  # fmt: skip
    assert res.exit_code == 1 and not (tmp_path / "est2").exists()
    assert f"--controls r1={short}: robot 'r1' was on the floor for 31 frames without a command" in res.stderr


def test_present_windows_out_of_the_run_are_refused(tmp_path):
    res = invoke("simulate", TWO, *_two(tmp_path), "--present", "r2=3:1", "--duration", "2", "--out", tmp_path / "o")
    assert res.exit_code == 1 and "present of 'r2': times must lie in the run [0, 2] s" in res.stderr
    res = invoke("simulate", TWO, *_two(tmp_path), "--present", "r2=x", "--duration", "2", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "expected T0:T1" in res.stderr and not (tmp_path / "o").exists()


def test_localize_auto_writes_tracks(tmp_path):
    run = tmp_path / "single"
    sim = invoke("simulate", EXAMPLES / "raised_floor.toml", "--duration", "1", "--trajectory", "circle", "--out", run)
    assert sim.exit_code == 0, sim.output
    res = invoke("localize", EXAMPLES / "raised_floor.toml", run / "frames.csv", "--robots", "auto",
                 "--particles", "300", "--out", tmp_path / "t")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert {p.name for p in (tmp_path / "t").iterdir()} == {"track0.tum", "track0.mass.csv"}
    t, mass, std = read_mass(tmp_path / "t" / "track0.mass.csv")
    assert np.allclose(mass, 10.0) and std is not None


@pytest.mark.parametrize(
    "args, code, message",
    [
        (lambda r, t: ["--controls", f"r9={r / 'controls_r1.csv'}", "--out", t / "e"], 1, "--controls r9="),
        (lambda r, t: ["--controls", f"{r / 'controls_r1.csv'}", "--out", t / "e"], 2, "expected ID=VALUE"),
        (lambda r, t: ["--method", "ekf", "--out", t / "e"], 2, "particle filter (pf) only"),
        (lambda r, t: ["--out", t / "e.tum"], 2, "several robots write a folder"),
        (lambda r, t: ["--robots", "auto", "--out", t / "e"], 2, "the config's [[robots]] differ"),
    ],
    ids=["unknown --controls id", "--controls without an id", "another method", "a TUM file", "auto, two types"],
)
def test_localize_refuses_in_one_line_and_writes_nothing(tmp_path, args, code, message):
    run = tmp_path / "run"
    assert invoke("simulate", TWO, *_two(tmp_path), "--duration", "1", "--out", run).exit_code == 0
    res = invoke("localize", TWO, run / "frames.csv", *args(run, tmp_path))
    assert res.exit_code == code, res.output
    assert len(res.stderr.splitlines()) == 1 and message in res.stderr
    assert not (tmp_path / "e").exists()
    if code == 1:
        assert "'r9' is no robot of the config (robots: r1, r2)" in res.stderr


def test_demo_multi_draws_tracks_and_masses(tmp_path):
    out = tmp_path / "demo"
    res = invoke("demo", "--scenario", "multi", "--duration", "1", "--out", out)
    assert res.exit_code == 0, res.output
    assert (out / "multi.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {p.name for p in (out / "estimates").iterdir()} == {"r1.tum", "r1.mass.csv", "r2.tum", "r2.mass.csv"}
    t, mass, _ = read_mass(out / "run" / "mass_r2.csv")  # r2 picks up 4 kg at a third of the run
    assert np.array_equal(mass, np.where((t >= 1 / 3) & (t < 2 / 3), 19.0, 15.0))
    res = invoke("demo", "--scenario", "multi", "--trajectory", "circle", "--out", tmp_path / "d2")
    assert res.exit_code == 2 and "takes no --trajectory" in res.stderr and not (tmp_path / "d2").exists()


def test_evaluate_and_demo_refuse_in_one_line(tmp_path, stand_in):
    run, est = tmp_path / "run", tmp_path / "est"
    assert invoke("simulate", TWO, *_two(tmp_path), "--duration", "1", "--out", run).exit_code == 0
    assert invoke("localize", TWO, run / "frames.csv", "--out", est).exit_code == 0
    cases = [
        (["evaluate", EXAMPLES / "raised_floor.toml", "--gt", run, "--est", est], "needs the run's [[robots]] config"),
        (["evaluate", "--gt", run, "--est", est / "r1.tum"], "expected a folder"),
        (["evaluate", "--gt", tmp_path, "--est", est], "no groundtruth_<id>.tum in the folder"),
        (["demo", "--scenario", "multi", EXAMPLES / "raised_floor.toml", "--out", tmp_path / "d"], "needs a config"),
        (["evaluate", "--gt", run, "--est", est], "no r2.tum for robot 'r2'"),
    ]
    for args, message in cases:
        if "r2.tum" in message:
            (est / "r2.tum").unlink()
        res = invoke(*args)
        assert res.exit_code == 1 and len(res.stderr.splitlines()) == 1 and message in res.stderr, res.output
    assert not (tmp_path / "d").exists()


def test_footprints_only_count_while_both_robots_are_on_the_floor():
    from floorloc.sim.multi import check_footprints

    robots = Floor(load_config(TWO)).robots
    t = np.array([0.0, 0.05, 0.1])
    same = {"r1": np.tile([1.0, 1.0, 0.0], (3, 1)), "r2": np.tile([1.05, 1.0, 0.0], (3, 1))}
    present = {"r1": np.array([True, True, False]), "r2": np.array([False, False, True])}  # r2 put down as r1 leaves
    check_footprints(robots, same, t, "paths", present=present)
    present["r2"][1] = True
    with pytest.raises(FloorlocError, match=r"robots 'r1' and 'r2': paths overlap at t = 0\.050 s"):
        check_footprints(robots, same, t, "paths", present=present)
