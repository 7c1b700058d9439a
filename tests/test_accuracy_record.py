"""The accuracy table as a test of record: the README's figures for `pf`, and the EKF, against the PCRB.

The README's scenario through the library that makes its table (``evaluation.run_scenario``):
examples/paper_sim.toml, a figure-8 at 0.1 m/s for 10 s at 20 Hz, no initial pose given, 10^4
particles (the config's), the convergence rule and pooling of ``evaluation.score_run`` and
``pool_runs``.  Reduced to fit a test: a few seeds per scenario instead of 100 (white noise 8,
the others 6, the EKF 12), everything else as in the README.  Each bound passes the figures measured on these
seeds with margin and fails a 25 % regression of them (each bound's comment gives both); the
100-seed figures are the benchmark's (``benchmarks/bench_accuracy.py``).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc import evaluation as ev
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.filters.kalman import ExtendedKalmanFilter
from floorloc.filters.models import ControlledMotion, FloorMeasurement
from floorloc.floor import Floor
from floorloc.localization import initial_guess, run
from floorloc.robot import wrap_angle
from floorloc.sim import simulate

CONFIG = EXAMPLES / "paper_sim.toml"
DURATION = 10.0  # s, as the README's table


def pf(scenario: str, seeds: int) -> dict:
    """`pf`'s pooled figures of a scenario over seeds 0..seeds-1."""
    return ev.run_scenario(scenario, ("pf",), range(seeds), DURATION, config=CONFIG)["pf"]


def test_white_noise_pf_converges_every_run_and_tracks_at_the_bound():
    f = pf("white", 8)
    assert f["converged"] == f["runs"] == 8
    assert f["max_time_to_converge"] <= ev.CONVERGE_WITHIN  # measured 0.35 s
    assert f["rmse_over_pcrb"] <= 1.2  # measured 1.03 (0.229 / 0.223 mm; README, 100 seeds: 1.03); +25 % is 1.28
    assert np.rad2deg(f["heading_rmse_converged"]) <= 0.28  # measured 0.226 deg; +25 % is 0.282


def test_realistic_hx711_pf_converges_every_run_within_1_3_of_the_asynchronous_bound():
    """Each channel at its own time (protocol 2's sample times; before them 0.514 mm, 2.3x the white bound)."""
    f = pf("realistic", 6)
    assert f["converged"] == f["runs"] == 6
    assert f["rmse_over_pcrb"] <= 1.3  # measured 1.14 (0.336 / 0.295 mm, the asynchronous model's bound)
    assert f["position_rmse_converged"] <= 0.42e-3  # measured 0.336 mm; +25 % is 0.42 mm


def test_kidnapped_pf_is_back_within_3_s_every_run():
    f = pf("kidnap", 6)
    assert f["converged"] == f["runs"] == 6
    assert f["back"] == 6 and f["max_time_back"] <= 1.0  # back within 3 s; measured at most 0.6 s
    assert f["rmse_over_pcrb"] <= 1.2  # before the kidnap; measured 1.05; +25 % is 1.31


def test_no_controls_pf_converges_every_run_near_the_known_controls_bound():
    f = pf("no-controls", 6)
    assert f["converged"] == f["runs"] == 6
    assert f["rmse_over_pcrb"] <= 1.25  # of the known-controls PCRB; measured 1.06 (README: 1.05); +25 % is 1.33


def test_the_ekf_started_on_the_right_half_turn_attains_the_bound():
    # filters/kalman.py itself, on the filters' own models: a Gaussian cannot hold both half turns, so it is
    # started on the right one (the centre of pressure and a likelihood scan, turned by pi if that scan chose
    # the wrong one); from there it is nearly efficient (README: 1.00 over the 60 of 100 seeds it converged on).
    cfg = load_config(CONFIG)
    floor = Floor(cfg)
    sv, sw = cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise
    motion, meas = ControlledMotion(sv, sw), FloorMeasurement(floor)
    rows, flipped = [], 0
    for seed in range(12):
        r = simulate(floor, ev.TABLE_TRAJECTORY, DURATION, ev.TABLE_RATE, rng=np.random.default_rng(seed))
        guess = initial_guess(floor, r.readings[0])
        if abs(wrap_angle(guess[2] - r.truth[0, 2])) > np.pi / 2:
            theta = wrap_angle(guess[2] + np.pi)
            guess = np.array([*floor.origin_for_center(floor.center_of_pressure(r.readings[0]), theta)[0], theta])
            flipped += 1
        start = (guess, np.diag(np.square([0.003, 0.003, np.deg2rad(3.0)])))  # as localization's EKF start
        ekf = ExtendedKalmanFilter(motion, meas, lambda z, start=start: start)
        poses = np.array([e.mean for e in run(ekf, r.t, r.readings, r.controls)])
        bound = ev.position_bound(ev.pcrb(floor, r.truth, r.controls, ev.frame_intervals(r.t), sv, sw))
        rows.append(ev.score_run(r.t, r.truth, poses, bound))
    assert 0 < flipped < 12  # the scan alone picks either half turn
    f = ev.pool_runs(rows)
    assert f["converged"] == f["runs"] == 12
    assert f["rmse_over_pcrb"] <= 1.2  # measured 0.997 (3 of the 12 scans chose the wrong half turn); +25 % is 1.25


def test_an_unknown_scenario_is_refused():
    with pytest.raises(FloorlocError, match="unknown scenario 'walking', expected one of white, realistic"):
        ev.score_seed("walking", 0)


PANELS = EXAMPLES.parent / "benchmarks" / "configs" / "raised_floor_4x3.toml"


def test_pf_on_a_4x3_raised_floor_converges_from_no_prior_at_the_bound():
    """The README's panel figure (100 / 100, RMSE / PCRB 1.00 over 100 seeds) in reduced form: a 4 x 3 floor
    of 600 mm panels with a load cell in every pedestal, the figure-8 across seams and near a corner."""
    f = ev.run_scenario("white", ("pf",), range(3), DURATION, config=PANELS)["pf"]
    assert f["converged"] == f["runs"] == 3
    assert f["rmse_over_pcrb"] <= 1.15  # measured 0.95: a 25 % regression fails
