"""Every method on the same simulated runs: convergence, accuracy against the PCRB, kidnapping, no controls."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, paper_filter

from floorloc import evaluation as ev
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.localization import Options, controls_for_frames, initial_guess, localize
from floorloc.sim import simulate


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(EXAMPLES / "paper_sim.toml"), use_cache=False)


def sim(floor, seed, duration=6.0, **kw):
    return simulate(floor, "figure8", duration, rng=np.random.default_rng(seed), **kw)


def errors(run, traj):
    return ev.position_errors(run.truth, traj.poses), np.abs(ev.heading_errors(run.truth, traj.poses))


def converged_index(run, pos, head):
    ok = (pos < 0.005) & (head < np.deg2rad(5))
    return ev.convergence_index(run.t, ok, 0.5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pf_converges_from_a_uniform_start_and_tracks_near_the_bound(floor, seed):
    run = sim(floor, seed)
    traj = localize(floor, run.t, run.readings, run.controls, method="pf", seed=seed, options=Options(particles=4000))
    pos, head = errors(run, traj)
    k = converged_index(run, pos, head)
    assert k is not None and run.t[k] <= 3.0
    cfg = floor.cfg
    bound = ev.position_bound(
        ev.pcrb(
            floor,
            run.truth,
            run.controls,
            ev.frame_intervals(run.t),
            cfg.motion.velocity_noise,
            cfg.motion.yaw_rate_noise,
        )
    )
    # One short run is noisy; the 100-seed benchmark measures the ratio itself (README).
    assert ev.rmse_over_pcrb(pos, bound, np.arange(len(pos)) >= k) < 1.5


def test_pf_beats_the_centre_of_pressure_and_dead_reckoning(floor):
    run = sim(floor, 4)
    start = Options(initial_pose=tuple(run.truth[0]), particles=4000)
    rmse = {}
    for method in ("pf", "cop", "dead-reckoning"):
        pos, _ = errors(run, localize(floor, run.t, run.readings, run.controls, method=method, seed=1, options=start))
        rmse[method] = np.sqrt(np.mean(pos[20:] ** 2))
    assert rmse["pf"] < rmse["cop"] < rmse["dead-reckoning"]


def test_ekf_tracks_when_started_right(floor):
    run = sim(floor, 5)
    traj = localize(
        floor, run.t, run.readings, run.controls, method="ekf", options=Options(initial_pose=tuple(run.truth[0]))
    )
    pos, head = errors(run, traj)
    assert pos.max() < 0.002 and head.max() < np.deg2rad(3)


def test_pf_paper_is_the_plain_filter(floor):
    # Resampling every step from a uniform start: its first estimate is one collapsed cloud, no annealing.
    run = sim(floor, 0, duration=1.0)
    traj = paper_filter(floor, run, (0,))
    assert len(np.unique(traj.snapshots[0][:, :3], axis=0)) < 200  # 2000 particles collapsed on a handful


def test_pf_recovers_from_a_kidnap(floor):
    run = sim(floor, 7, duration=8.0, kidnap_time=4.0)
    traj = localize(floor, run.t, run.readings, run.controls, method="pf", seed=7, options=Options(particles=4000))
    pos, head = errors(run, traj)
    i0 = int(np.searchsorted(run.t, run.kidnap_time))
    assert pos[i0 - 1] < 0.005 and pos[i0] > 0.1  # tracking, then carried away
    back = ev.convergence_index(run.t[i0:], (pos[i0:] < 0.005) & (head[i0:] < np.deg2rad(5)), 0.5)
    assert back is not None and run.t[i0 + back] - run.t[i0] <= 3.0
    assert traj.relocalized[i0:].any()


def test_pf_without_controls(floor):
    run = sim(floor, 3)
    traj = localize(floor, run.t, run.readings, None, method="pf", seed=3, options=Options(particles=4000))
    pos, head = errors(run, traj)
    k = converged_index(run, pos, head)
    assert k is not None and run.t[k] <= 3.0
    assert np.sqrt(np.mean(pos[k:] ** 2)) < 0.0005


def test_seeded_localization_is_reproducible(floor):
    run = sim(floor, 0, duration=1.0)
    a = localize(floor, run.t, run.readings, run.controls, method="pf", seed=11, options=Options(particles=1000))
    b = localize(floor, run.t, run.readings, run.controls, method="pf", seed=11, options=Options(particles=1000))
    assert np.array_equal(a.poses, b.poses)


def test_top_k_uses_only_the_largest_readings(floor):
    run = sim(floor, 0, duration=2.0)
    traj = localize(
        floor, run.t, run.readings, run.controls, method="pf", seed=0, options=Options(particles=4000, top_k=4)
    )
    pos, _ = errors(run, traj)
    assert np.median(pos[10:]) < 0.003  # four cells still localize, less well


def test_initial_guess_is_on_the_robot(floor):
    run = sim(floor, 2, duration=0.5)
    g = initial_guess(floor, run.readings[0])
    assert np.hypot(*(g[:2] - run.truth[0, :2])) < 0.002
    # Up to the half-turn symmetry of the robot.
    assert (
        min(
            abs(ev.heading_errors(run.truth[:1], g[None]))[0],
            abs(np.pi - abs(ev.heading_errors(run.truth[:1], g[None])[0])),
        )
        < 0.05
    )


def test_dead_reckoning_needs_controls_and_methods_are_checked(floor):
    run = sim(floor, 0, duration=0.5)
    with pytest.raises(FloorlocError, match="dead-reckoning needs the commands"):
        localize(floor, run.t, run.readings, None, method="dead-reckoning")
    with pytest.raises(FloorlocError, match="unknown method 'magic'"):
        localize(floor, run.t, run.readings, run.controls, method="magic")


def test_controls_are_matched_to_frames_by_time():
    t = np.arange(5) * 0.05
    u = np.column_stack([np.arange(5.0), np.zeros(5)])
    assert controls_for_frames(t + 0.01, t, u)[:, 0] == pytest.approx(np.arange(5.0))
    with pytest.raises(FloorlocError, match="no command within half a frame of frame 5"):
        controls_for_frames(np.arange(6) * 0.05, t, u)
    # outside=True: a robot's controls covering only its frames on the floor (NaN rows beyond); a gap within
    # is still refused.
    frames = np.arange(-2, 8) * 0.05
    got = controls_for_frames(frames, t, u, outside=True)
    assert np.isnan(got[[0, 1, 7, 8, 9]]).all() and got[2:7, 0] == pytest.approx(np.arange(5.0))
    with pytest.raises(FloorlocError, match="no command within half a frame of frame 4 "):
        controls_for_frames(frames, np.delete(t, 2), np.delete(u, 2, axis=0), outside=True)


def test_latency_moves_the_estimate_by_the_command_of_the_frame(floor):
    # Readings that lag by L show the robot L ago; the reported pose moves on by row k's command.
    run = sim(floor, 0, duration=2.0)
    plain = localize(
        floor, run.t, run.readings, run.controls, method="ekf", options=Options(initial_pose=tuple(run.truth[0]))
    )
    late = localize(
        floor,
        run.t,
        run.readings,
        run.controls,
        method="ekf",
        options=Options(initial_pose=tuple(run.truth[0]), latency=0.01),
    )
    k = 30
    v, w = run.controls[k]
    th = plain.poses[k, 2]
    assert late.poses[k, :2] - plain.poses[k, :2] == pytest.approx(
        [v * np.cos(th) * 0.01, v * np.sin(th) * 0.01], abs=1e-12
    )
    assert late.poses[k, 2] - th == pytest.approx(w * 0.01, abs=1e-12)


def test_bad_starts_and_empty_recordings_are_refused(floor):
    run = sim(floor, 0, duration=0.5)
    with pytest.raises(FloorlocError, match="no frames"):
        localize(floor, run.t[:0], run.readings[:0], None)
    with pytest.raises(FloorlocError, match=r"robot.wheels\[0\] is at"):
        localize(floor, run.t, run.readings, run.controls, method="ekf", options=Options(initial_pose=(5.0, 5.0, 0.0)))
    data = floor.cfg.model_dump()
    data.pop("robot")
    from floorloc.config import parse_config

    with pytest.raises(FloorlocError, match=r"no \[robot\] section"):
        localize(Floor(parse_config(data)), run.t, run.readings, run.controls, method="cop")
    with pytest.raises(FloorlocError, match="carry no load"):
        localize(floor, run.t, np.zeros_like(run.readings), run.controls, method="cop")
