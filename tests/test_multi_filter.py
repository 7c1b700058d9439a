"""Several robots on one floor (filters.multi, evaluation.multi): mass, apart and sharing, OSPA, births."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.evaluation.multi import (
    gospa,
    gospa_series,
    identity_switches,
    joint_pcrb,
    match_tracks,
    ospa,
    ospa_series,
)
from floorloc.evaluation.pcrb import position_bound
from floorloc.evaluation.robots import score_tracks
from floorloc.filters.multi import (
    MultiRobotFilter,
    RobotSpec,
    _groups,
    _start_orders,
    _update,
    expected_readings,
    localize_auto,
    localize_many,
)
from floorloc.floor import Floor
from floorloc.localization import Options, motion_model

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "benchmarks" / "configs"
DT = 0.05


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(CONFIGS / "raised_floor_4x3.toml"))


def straight(start, heading, v, w, n):
    """Poses (n, 3) and controls (n, 2) of a robot driven by constant (v, w) from start, no motion noise."""
    poses = np.empty((n, 3))
    poses[0] = (*start, heading)
    for k in range(1, n):
        x, y, th = poses[k - 1]
        poses[k] = (x + v * np.cos(th) * DT, y + v * np.sin(th) * DT, th + w * DT)
    controls = np.tile([v, w], (n, 1)).astype(float)
    controls[0] = 0.0
    return poses, controls


def noisy(floor, z, seed):
    return z + np.random.default_rng(seed).standard_normal(z.shape) * floor.noise_std


def test_mass_converges_to_truth_within_its_std(floor):
    spec = RobotSpec.from_model(floor.robot, "r", payload=(0.0, 10.0))
    poses, controls = straight((0.9, 0.8), 0.3, 0.08, 0.2, 30)
    z = noisy(floor, expected_readings(floor, [spec], {"r": poses}, {"r": np.full(30, spec.mass + 3.0)}), 1)
    res = localize_many(floor, [spec], DT * np.arange(30), z, {"r": controls}, Options(particles=400),
                        np.random.default_rng(2))["r"]  # fmt: skip
    err = res.mass[-1] - (spec.mass + 3.0)
    assert 0 < res.mass_std[-1] < 0.05  # kg: the load cells weigh the robot to a few grams a frame
    assert abs(err) < 3 * res.mass_std[-1]
    assert np.hypot(*(res.poses[-1, :2] - poses[-1, :2])) < 0.005


def test_robots_apart_are_updated_as_single_robots():
    """On a floor where two robots read disjoint sensors, each cloud's weights from the frame of both equal those
    from its own robot's readings alone: the groups are single robots and the others add nothing."""
    floor = Floor(load_config(CONFIGS / "raised_floor_10x6.toml"))
    specs = [RobotSpec.from_model(floor.robot, "a"), RobotSpec.from_model(floor.robot, "b")]
    truth = {"a": np.array([[1.5, 1.5, 0.2]]), "b": np.array([[8.0, 4.2, -1.0]])}
    both = noisy(floor, expected_readings(floor, specs, truth), 3)[0]
    alone = both - expected_readings(floor, specs[1:], truth)[0]  # robot b's readings taken off
    rng = np.random.default_rng(4)
    mf = MultiRobotFilter(floor, 300, rng)
    motion = motion_model(floor, Options(), True)
    tracks = []
    for s in specs:
        p = truth[s.id] + rng.standard_normal((300, 3)) * [0.002, 0.002, 0.01]
        tr = mf.search(s, motion, both, s.id, 0, center=truth[s.id][0, :2])
        tr.particles, tr.log_w = p, np.zeros(300)
        tr.prior_log_w, tr.prior_mass = tr.log_w, (s.mass, 0.0)
        mf.prepare(tr)
        tracks.append(tr)
    mf.tracks = tracks
    assert sorted(map(sorted, _groups(tracks, len(floor.sensor_ids)))) == [[0], [1]]
    a = _update(tracks[0], both, mf.noise_var, [tracks[1]]).log_w
    b = _update(tracks[0], alone, mf.noise_var, []).log_w
    assert np.ptp(a) > 10  # the frame tells the particles apart
    np.testing.assert_allclose(a - a.max(), b - b.max(), atol=1e-3)


P = 600


def test_robots_sharing_pedestals_track_near_the_joint_bound(floor):
    """Two robots on neighbouring panels (the pedestals of their common seam carry both): each one's RMSE is
    within 1.6 times its joint PCRB over a short run, and the bound is the joint one (coupled)."""
    n = 40
    specs = [RobotSpec.from_model(floor.robot, "a"), RobotSpec.from_model(floor.robot, "b")]
    pa, ua = straight((0.95, 0.75), 0.0, 0.04, 0.3, n)
    pb, ub = straight((1.45, 1.05), 2.0, 0.06, -0.2, n)
    truth, ctrl = {"a": pa, "b": pb}, {"a": ua, "b": ub}
    z = noisy(floor, expected_readings(floor, specs, truth), 5)
    res = localize_many(floor, specs, DT * np.arange(n), z, ctrl, Options(particles=P), np.random.default_rng(6))
    bound = joint_pcrb(floor, specs, truth, ctrl, Options(), DT)
    shared = bound.full[:, 0:3, 3:6]
    assert np.abs(shared[-1]).max() > 0  # the robots' errors are coupled through the shared pedestals
    for key in ("a", "b"):
        e = np.hypot(*(res[key].poses[10:, :2] - truth[key][10:, :2]).T)
        b = position_bound(bound.pose[key][10:])
        ratio = np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(b**2))
        assert ratio < 1.6


def test_joint_pcrb_of_robots_put_down_and_lifted_off(floor):
    """The bound of a run with robots put down late or lifted off early (``present``): the same as the
    all-present one while everyone is on the floor, the start's prior at a put-down, nothing after a lift-off."""
    n = 40
    specs = [RobotSpec.from_model(floor.robot, "a"), RobotSpec.from_model(floor.robot, "b", payload=(0.0, 10.0))]
    pa, ua = straight((0.95, 0.75), 0.0, 0.04, 0.3, n)  # neighbouring panels: the robots' errors couple
    pb, ub = straight((1.45, 1.05), 2.0, 0.06, -0.2, n)
    truth, ctrl = {"a": pa, "b": pb}, {"a": ua, "b": ub}
    full = joint_pcrb(floor, specs, truth, ctrl, Options(), DT)
    # b lifted off after frame 24: the same bound up to there (both states), then b has no rows.
    lift = joint_pcrb(floor, specs, truth, ctrl, Options(), DT, present={"b": np.arange(n) < 25})
    np.testing.assert_allclose(lift.full[:25], full.full[:25], rtol=1e-9, atol=1e-15)
    assert np.isnan(lift.pose["b"][25:]).all() and np.isnan(lift.mass_var["b"][25:]).all()
    assert np.isfinite(lift.pose["a"]).all()
    assert not np.allclose(lift.pose["a"][25:], full.pose["a"][25:], rtol=1e-6)  # a no longer shares with b
    # A present window over the whole run is the all-present bound.
    always = joint_pcrb(floor, specs, truth, ctrl, Options(), DT, present={"b": np.ones(n, bool)})
    np.testing.assert_array_equal(always.full, full.full)
    # b put down at frame 15 (its rows before may be NaN): until then a's bound is a's alone; at the put-down b
    # starts from the start's prior, as b alone from frame 15 does (to the weak coupling of a's pedestals).
    late = {"a": pa, "b": np.where(np.arange(n)[:, None] < 15, np.nan, pb)}
    put = joint_pcrb(floor, specs, late, ctrl, Options(), DT, present={"b": np.arange(n) >= 15})
    alone_a = joint_pcrb(floor, specs[:1], {"a": pa}, {"a": ua}, Options(), DT)
    np.testing.assert_allclose(put.pose["a"][:15], alone_a.pose["a"][:15], rtol=1e-12)
    assert np.isnan(put.pose["b"][:15]).all()
    alone_b = joint_pcrb(floor, specs[1:], {"b": pb[15:]}, {"b": ub[15:]}, Options(), DT)
    # Exactly so for b alone on the floor, put down at frame 15.
    solo = joint_pcrb(floor, specs[1:], {"b": late["b"]}, {"b": ub}, Options(), DT, present={"b": np.arange(n) >= 15})
    np.testing.assert_allclose(solo.full[15:], alone_b.full, rtol=1e-9, atol=1e-15)
    ratio = np.sqrt(put.pose["b"][15, 0, 0] / alone_b.pose["b"][0, 0, 0])
    assert 1.0 <= ratio < 1.2  # a's uncertainty on the shared pedestals adds a little
    # and far from what b would know had it been on the floor from the start
    assert put.pose["b"][15, 0, 0] > 1.5 * full.pose["b"][15, 0, 0]
    assert put.mass_var["b"][15] > 4 * full.mass_var["b"][15]


def test_ospa_on_hand_made_sets():
    assert ospa(np.zeros((0, 2)), np.zeros((0, 2))) == 0.0
    assert ospa([[0.0, 0.0]], np.zeros((0, 2))) == pytest.approx(0.1)
    assert ospa([[0.0, 0.0]], [[0.03, 0.04]]) == pytest.approx(0.05)
    assert ospa([[0.0, 0.0]], [[3.0, 4.0]]) == pytest.approx(0.1)  # cut off
    # Two robots, one track on the second: the missing one costs the cutoff.
    assert ospa([[0.0, 0.0], [1.0, 0.0]], [[1.0, 0.03]]) == pytest.approx(np.sqrt((0.03**2 + 0.1**2) / 2))
    # The assignment is the optimal one, not the nearest-first.
    assert ospa([[0.0, 0.0], [0.05, 0.0]], [[0.05, 0.0], [0.1, 0.0]]) == pytest.approx(0.05)


def test_ospa_series_matching_and_switches_on_hand_made_tracks():
    t = np.arange(6) * 0.1
    ra = (t, np.column_stack([t, np.zeros(6)]))
    rb = (t, np.column_stack([t, np.full(6, 1.0)]))
    # track x follows a, then jumps to b at frame 3 (and y the other way): an identity swap.
    xa = np.where(np.arange(6)[:, None] < 3, ra[1], rb[1])
    xb = np.where(np.arange(6)[:, None] < 3, rb[1], ra[1])
    est = {"x": (t, xa), "y": (t, xb)}
    assert identity_switches(t, {"a": ra, "b": rb}, est) == 2
    assert identity_switches(t, {"a": ra, "b": rb}, {"x": ra, "y": rb}) == 0
    assert match_tracks({"a": ra, "b": rb}, {"p": (t, rb[1] + 0.01), "q": ra}) == {"p": "b", "q": "a"}
    late = {"x": (t[3:], ra[1][3:])}  # a track born at frame 3 on robot a; robot b never tracked
    series = ospa_series(t, {"a": ra, "b": rb}, late)
    np.testing.assert_allclose(series, [0.1, 0.1, 0.1, np.sqrt(0.1**2 / 2), np.sqrt(0.1**2 / 2), np.sqrt(0.1**2 / 2)])


def test_gospa_on_hand_made_sets():
    """GOSPA (alpha = 2): d^p per assigned pair, c^p / 2 per missed or false target, not normalized."""
    assert gospa(np.zeros((0, 2)), np.zeros((0, 2))).distance == 0.0
    one_missed = gospa([[0.0, 0.0]], np.zeros((0, 2)))
    assert (one_missed.distance, one_missed.missed, one_missed.false) == (pytest.approx(np.sqrt(0.005)), 1, 0)
    g = gospa([[0.0, 0.0], [1.0, 0.0]], [[1.0, 0.03]])  # one pair 3 cm apart, one robot missed
    assert (g.assigned, g.missed, g.false) == (1, 1, 0)
    assert g.localization == pytest.approx(0.03**2) and g.distance == pytest.approx(np.sqrt(0.03**2 + 0.005))
    far = gospa([[0.0, 0.0]], [[3.0, 4.0]])  # beyond the cut-off: one missed and one false
    assert (far.assigned, far.missed, far.false, far.distance) == (0, 1, 1, pytest.approx(0.1))
    g = gospa([[0.0, 0.0], [0.05, 0.0]], [[0.05, 0.0], [0.1, 0.0], [2.0, 2.0]])  # the optimal assignment
    assert (g.assigned, g.false) == (2, 1) and g.distance == pytest.approx(np.sqrt(2 * 0.05**2 + 0.005))


def test_a_track_left_behind_is_charged_at_every_frame():
    """A track that lingers after its robot was lifted off costs the cut-off at each of those frames, as the
    OSPA definition (and Stone Soup's OSPAMetric) has it; score_tracks scores every frame with a robot or track."""
    t = np.arange(10) * 0.05
    robot = {"a": (t[:5], np.column_stack([t[:5], np.zeros(5), np.zeros(5)]))}
    track = {"track0": (t, np.column_stack([t, np.full(10, 0.001), np.zeros(10)]))}
    s = score_tracks(robot, track)
    assert s["n_frames"] == 10 and s["ospa_max"] == pytest.approx(0.1)
    assert s["ospa_mean"] == pytest.approx((5 * 0.001 + 5 * 0.1) / 10)
    assert s["gospa_mean"] == pytest.approx((5 * 0.001 + 5 * np.sqrt(0.005)) / 10)
    assert (s["gospa_missed"], s["gospa_false"]) == (0, 5) and s["gospa_localization"] == pytest.approx(0.001)
    assert s["tracks"] == {"track0": "a"} and s["identity_switches"] == 0
    # The series: at frames where neither exists, 0.
    series = gospa_series(np.array([0.0, 0.6]), robot, {"x": (t[:1], np.zeros((1, 3)))}, max_dt=0.025)
    assert [g.distance for g in series] == [0.0, 0.0]


def test_a_robot_put_down_is_found(floor):
    """--robots auto: one robot from the start, a second put down at t = 1 s: a new track within 0.2 s, on it."""
    n = 36
    spec = RobotSpec.from_model(floor.robot, "r")
    specs = [RobotSpec.from_model(floor.robot, "a"), RobotSpec.from_model(floor.robot, "b")]
    pa, _ = straight((0.5, 0.5), 0.0, 0.05, 0.0, n)
    pb, _ = straight((1.8, 1.3), np.pi / 2, 0.0, 0.3, n)
    t = DT * np.arange(n)
    pb[t < 1.0] = np.nan
    z = noisy(floor, expected_readings(floor, specs, {"a": pa, "b": pb}), 7)
    res = localize_auto(floor, spec, t, z, Options(particles=400), np.random.default_rng(8))
    assert sorted(res) == ["track0", "track1"]
    assert res["track0"].t[0] == 0.0 and 1.0 <= res["track1"].t[0] <= 1.2
    assert np.hypot(*(res["track1"].poses[-1, :2] - pb[-1, :2])) < 0.01
    assert np.hypot(*(res["track0"].poses[-1, :2] - pa[-1, :2])) < 0.01


def _shared_pair(floor, n):
    """Two robots on neighbouring panels (the pedestals of their seam carry both): specs, truth, controls."""
    specs = [RobotSpec.from_model(floor.robot, "a"), RobotSpec.from_model(floor.robot, "b")]
    pa, ua = straight((0.95, 0.75), 0.0, 0.04, 0.3, n)
    pb, ub = straight((1.45, 1.05), 2.0, 0.06, -0.2, n)
    return specs, {"a": pa, "b": pb}, {"a": ua, "b": ub}


def _ratio(est, truth, bound) -> float:
    """RMSE of est (n, 3) against truth (n, 3) over the RMS of the joint bound's position (n, 3, 3)."""
    e = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    return float(np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(position_bound(bound) ** 2)))


#: Frames a lifted robot's track may outlive its last frame on the floor (DEATH_FRAMES = 2: the frame it is found
#: explained better without it is cut, the track ends on its last frame on the floor), and a put-down robot may
#: wait for its first pose (BIRTH_FRAMES = 2: its load weighed twice, from the frame after the put-down).
LIFT_FRAMES, PUT_FRAMES = 1, 2


def test_a_robot_by_id_lifted_off_ends_and_the_other_keeps_its_bound(floor):
    """localize_many by id, b lifted off at frame 25 beside a (they share pedestals), b's controls NaN after:
    b's track ends within LIFT_FRAMES of its last frame on the floor, and a stays within 1.6 x its joint PCRB
    after the lift-off (a track kept for b took a's load: 141 x the bound)."""
    n, off = 50, 25
    specs, truth, ctrl = _shared_pair(floor, n)
    on = np.arange(n) < off
    gone = {"a": truth["a"], "b": np.where(on[:, None], truth["b"], np.nan)}
    ctrl["b"] = np.where(on[:, None], ctrl["b"], np.nan)
    t = DT * np.arange(n)
    z = noisy(floor, expected_readings(floor, specs, gone), 11)
    res = localize_many(floor, specs, t, z, ctrl, Options(particles=P), np.random.default_rng(12))
    last = int(np.searchsorted(t, res["b"].t[-1]))
    assert off - 1 <= last <= off - 1 + LIFT_FRAMES
    assert np.all(np.diff(res["b"].t) > 0) and res["b"].t[0] == 0.0
    assert len(res["a"].t) == n
    bound = joint_pcrb(floor, specs, gone, ctrl, Options(), DT, present={"b": on})
    assert _ratio(res["a"].poses[off:], truth["a"][off:], bound.pose["a"][off:]) <= 1.6


def test_a_robot_by_id_put_down_is_picked_up(floor):
    """localize_many by id, b put down at frame 15 beside a (it was refused: the first frame carries no load for
    it), its controls NaN before: b's first pose within PUT_FRAMES of the put-down, b within 5 mm of its truth
    from 1 s after; a, pulled by b's load in the frames before b's birth (about 8 mm), within 1 cm throughout
    and within 1.6 x its joint PCRB from 1 s after the put-down."""
    n, put = 50, 15
    specs, truth, ctrl = _shared_pair(floor, n)
    on = np.arange(n) >= put
    late = {"a": truth["a"], "b": np.where(on[:, None], truth["b"], np.nan)}
    ctrl["b"] = np.where(on[:, None], ctrl["b"], np.nan)
    t = DT * np.arange(n)
    z = noisy(floor, expected_readings(floor, specs, late), 13)
    res = localize_many(floor, specs, t, z, ctrl, Options(particles=P), np.random.default_rng(14))
    first = int(np.searchsorted(t, res["b"].t[0]))
    assert put <= first <= put + PUT_FRAMES
    k = np.searchsorted(t, res["b"].t)
    settled = k >= put + 20
    assert settled.sum() >= n - put - 20
    assert np.hypot(*(res["b"].poses[settled, :2] - truth["b"][k[settled], :2]).T).max() < 0.005
    bound = joint_pcrb(floor, specs, late, ctrl, Options(), DT, present={"b": on})
    assert np.hypot(*(res["a"].poses[:, :2] - truth["a"][:, :2]).T).max() < 0.01
    assert _ratio(res["a"].poses[put + 20 :], truth["a"][put + 20 :], bound.pose["a"][put + 20 :]) <= 1.6


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda f, s: localize_many(f, [s, s], [0.0], np.zeros((1, 20)), {}, Options(), None), "more than one"),
        (lambda f, s: localize_many(f, [s], [0.0], np.zeros((1, 20)), {"zz": None}, Options(), None), "'zz'"),
        (lambda f, s: RobotSpec("q", s.wheels, s.unit_loads, 10.0, (5.0, 1.0)), "min > max"),
    ],
)
def test_bad_input_is_one_line(floor, call, message):
    spec = RobotSpec.from_model(floor.robot, "r")
    with pytest.raises(FloorlocError, match=message) as info:
        call(floor, spec)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("order", [("r1", "r2"), ("r2", "r1")])
def test_robots_of_different_types_are_not_swapped_at_the_start(order):
    """two_robots.toml: r1 (10 kg, four wheels) and r2 (15 kg, three wheels, payload unknown) at rest 1.2 m
    apart.  Laid on the grid one after another, r1 first, r1 took r2's place (it removes more of the readings
    there) and r2 r1's, and the filter never recovered; in either order of the list each is found on itself."""
    floor = Floor(load_config(ROOT / "examples" / "two_robots.toml"))
    by_id = {r.id: RobotSpec(r.id, r.wheels, r.unit_loads, r.mass, r.payload) for r in floor.robots}
    specs = [by_id[i] for i in order]
    n = 12
    pa, ua = straight((0.28, 0.28), 0.0, 0.1, 0.0, n)
    pb, ub = straight((1.5, 0.3), np.pi / 2, 0.1, 0.0, n)
    truth, ctrl = {"r1": pa, "r2": pb}, {"r1": ua, "r2": ub}
    z = noisy(floor, expected_readings(floor, specs, truth), 9)
    res = localize_many(floor, specs, DT * np.arange(n), z, ctrl, Options(particles=300), np.random.default_rng(10))
    for key in ("r1", "r2"):
        assert np.hypot(*(res[key].poses[-1, :2] - truth[key][-1, :2])) < 0.01
    assert abs(res["r2"].mass[-1] - 15.0) < 0.1  # kg: no payload, the floor weighs r2 alone


def test_start_orders_skip_orders_of_interchangeable_robots(floor):
    """One geometry (masses apart or not): the given order only, as before (the identity hypotheses tell those
    robots apart); robots of other geometries: every distinct order."""
    a = RobotSpec.from_model(floor.robot, "a")
    b = RobotSpec.from_model(floor.robot, "b", payload=(0.0, 10.0))
    c = RobotSpec("c", [[0.2, 0.0], [-0.1, 0.12], [-0.1, -0.12]], [9.81 / 3] * 3, 15.0, (0.0, 10.0))
    assert _start_orders([a]) == [(0,)]
    assert _start_orders([a, b]) == [(0, 1)]
    assert _start_orders([a, c]) == [(0, 1), (1, 0)]
    assert _start_orders([a, b, c]) == [(0, 1, 2), (0, 2, 1), (2, 0, 1)]
    assert len(_start_orders([a, b, c, c, b])) == 2  # above MAX_START_ORDER_ROBOTS: given, heaviest first
