"""Evaluation: timestamp matching, pose errors, summaries, the PCRB and the result table."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc import evaluation as ev
from floorloc.config import load_config
from floorloc.errors import FloorlocError
from floorloc.filters.kalman import ExtendedKalmanFilter
from floorloc.filters.models import ConstantVelocityMotion, ControlledMotion, FloorMeasurement
from floorloc.floor import Floor
from floorloc.robot import GRAVITY, wrap_angle
from floorloc.sim import simulate

# ----------------------------------------------------------------------------- associate


def test_associate_exact_timestamps_pair_one_to_one():
    t = np.arange(50) * 0.05
    i_ref, i_est = ev.associate(t, t.copy())
    assert i_ref.tolist() == list(range(50)) and i_est.tolist() == list(range(50))


def test_associate_jittered_timestamps_drops_only_pairs_beyond_max_dt():
    rng = np.random.default_rng(0)
    t_ref = np.arange(200) * 0.05
    t_est = t_ref + rng.uniform(-0.008, 0.008, t_ref.size)
    late = np.array([17, 90, 151])
    t_est[late] = t_ref[late] + 0.015  # still nearest to its own reference, but beyond 10 ms
    i_ref, i_est = ev.associate(t_ref, t_est, max_dt=0.01)
    keep = np.setdiff1d(np.arange(200), late)
    assert i_ref.tolist() == keep.tolist() and i_est.tolist() == keep.tolist()


def test_associate_unsorted_and_different_rates():
    # 30 Hz camera against 20 Hz estimates: each estimate is used once, by its nearest camera frame.
    t_ref = np.arange(90) / 30.0
    t_est = np.arange(60) / 20.0
    perm = np.random.default_rng(1).permutation(60)
    i_ref, i_est = ev.associate(t_ref, t_est[perm], max_dt=0.02)
    assert len(set(i_est.tolist())) == i_est.size == 60  # every estimate exactly once
    gaps = np.abs(t_ref[i_ref] - t_est[perm][i_est])
    assert gaps.max() == pytest.approx(1 / 60, abs=1e-12)  # every other estimate sits mid-way between frames
    # The exact coincidences (every 0.1 s) pair with gap 0.
    assert np.count_nonzero(gaps < 1e-12) == 30


def test_associate_closest_reference_keeps_a_shared_estimate():
    i_ref, i_est = ev.associate(np.array([0.0, 0.004, 0.009]), np.array([0.005]))
    assert i_ref.tolist() == [1] and i_est.tolist() == [0]


def test_associate_constant_offset():
    t_ref = 1000.0 + np.arange(40) * 0.05  # camera clock
    t_est = np.arange(40) * 0.05 + 0.002  # board clock
    i_ref, i_est = ev.associate(t_ref, t_est, offset=1000.0)
    assert i_ref.tolist() == list(range(40)) and i_est.tolist() == list(range(40))
    with pytest.raises(FloorlocError):
        ev.associate(t_ref, t_est)


def test_associate_without_overlap_says_so_in_one_line():
    with pytest.raises(FloorlocError) as err:
        ev.associate(np.arange(10.0), 100 + np.arange(10.0), max_dt=0.01)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("no estimate within 0.01 s of any reference pose")
    assert "reference 0 to 9 s" in msg and "estimates 100 to 109 s" in msg
    with pytest.raises(FloorlocError, match="no estimate poses"):
        ev.associate(np.arange(3.0), np.array([]))


# ----------------------------------------------------------------------------- errors


def test_wrap_angle_is_half_open_at_pi():
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 1.5 * np.pi, -1.5 * np.pi, 0.0, 2 * np.pi + 0.1]))
    np.testing.assert_allclose(a, [np.pi, np.pi, np.pi, -0.5 * np.pi, 0.5 * np.pi, 0.0, 0.1], atol=1e-12)
    assert (a > -np.pi).all() and (a <= np.pi).all()


def test_heading_error_across_plus_minus_pi():
    ref = np.array([[0, 0, np.deg2rad(359.0)], [0, 0, np.pi - 0.01], [0, 0, 0.3]])
    est = np.array([[0, 0, np.deg2rad(1.0)], [0, 0, -np.pi + 0.01], [0, 0, 0.3 - 4 * np.pi - 0.05]])
    np.testing.assert_allclose(ev.heading_errors(ref, est), [np.deg2rad(2.0), 0.02, -0.05], atol=1e-12)


def test_position_error_is_the_planar_distance():
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 2.0]])
    est = np.array([[0.003, 0.004, 3.0], [1.0, 0.99, -1.0]])
    np.testing.assert_allclose(ev.position_errors(ref, est), [0.005, 0.01], rtol=1e-12)


# ----------------------------------------------------------------------------- summarize

T10 = np.arange(100) * 0.1  # 10 s at 10 Hz


def converging(at: int, n: int = 100, big=0.05, small=0.002):
    pos = np.where(np.arange(n) < at, big, small)
    head = np.where(np.arange(n) < at, 0.5, np.deg2rad(1.0))
    return pos, head


def test_summary_figures_of_a_known_series():
    pos = np.array([0.003, 0.004, 0.0, 0.012])
    head = np.array([2 * np.pi - 0.1, 0.1, -0.1, 0.1 - 6 * np.pi])  # all 0.1 rad, circularly
    s = ev.summarize(np.arange(4.0), pos, head, hold=0.0)
    assert s["position_rmse"] == pytest.approx(np.sqrt((9 + 16 + 0 + 144) / 4) * 1e-3, rel=1e-12)  # 6.5 mm
    assert s["position_mean"] == pytest.approx(0.00475, rel=1e-12)
    assert s["position_median"] == pytest.approx(0.0035, rel=1e-12)
    assert s["position_max"] == 0.012
    assert s["heading_rmse"] == pytest.approx(0.1, rel=1e-12)
    assert s["heading_max"] == pytest.approx(0.1, rel=1e-12)
    assert s["n"] == 4


def test_convergence_time_at_the_right_sample_and_from_motion_start():
    pos, head = converging(30)
    s = ev.summarize(T10, pos, head)
    assert s["converged_at"] == pytest.approx(3.0) and s["time_to_converge"] == pytest.approx(3.0)
    assert s["n_converged"] == 70
    assert s["position_rmse_converged"] == pytest.approx(0.002) and s["heading_rmse_converged"] == pytest.approx(
        np.deg2rad(1.0)
    )
    assert s["fraction_converged"] == 1.0
    assert ev.summarize(T10, pos, head, motion_start=1.2)["time_to_converge"] == pytest.approx(1.8)
    # Converged before the robot moved: counted from the first sample at or after motion_start.
    assert ev.summarize(T10, pos, head, motion_start=5.0)["time_to_converge"] == pytest.approx(0.0)
    json.dumps(s, allow_nan=False)  # plain floats and ints


def test_convergence_needs_both_thresholds_and_reports_none_otherwise():
    pos, head = converging(30)
    never = ev.summarize(T10, pos, np.full(100, np.deg2rad(6.0)))  # position fine, heading never
    assert never["converged_at"] is None and never["time_to_converge"] is None
    assert never["position_rmse_converged"] is None and never["fraction_converged"] is None
    assert never["position_rmse"] == pytest.approx(np.sqrt((30 * 0.05**2 + 70 * 0.002**2) / 100))
    json.dumps(never, allow_nan=False)
    # Just under the thresholds counts, at them does not (strict <).
    assert ev.summarize(T10, np.full(100, 0.005), head)["converged_at"] is None
    assert ev.summarize(T10, np.full(100, 0.0049), head)["converged_at"] == pytest.approx(3.0)


def test_the_hold_rule():
    pos, head = converging(30)
    glitch = pos.copy()
    glitch[33] = 0.01  # 0.3 s after first reaching the truth: not converged yet
    assert ev.summarize(T10, glitch, head)["converged_at"] == pytest.approx(3.4)
    glitch = pos.copy()
    glitch[35] = 0.01  # exactly hold = 0.5 s later: the window is closed, still breaks it
    assert ev.summarize(T10, glitch, head)["converged_at"] == pytest.approx(3.6)
    glitch = pos.copy()
    glitch[36] = 0.01  # beyond the hold: converged at 3.0, and the relapse shows after it
    s = ev.summarize(T10, glitch, head)
    assert s["converged_at"] == pytest.approx(3.0)
    assert s["fraction_converged"] == pytest.approx(69 / 70)
    assert s["position_max_converged"] == 0.01
    # A single good sample is not convergence; with no hold it is.
    flicker = np.full(100, 0.05)
    flicker[[10, 50]] = 0.001
    assert ev.summarize(T10, flicker, np.zeros(100))["converged_at"] is None
    assert ev.summarize(T10, flicker, np.zeros(100), hold=0.0)["converged_at"] == pytest.approx(1.0)
    # Converged 0.2 s before the recording ends: too short for 0.5 s, enough for 0.2 s.
    pos, head = converging(97)
    assert ev.summarize(T10, pos, head)["converged_at"] is None
    assert ev.summarize(T10, pos, head, hold=0.2)["converged_at"] == pytest.approx(9.7)


def test_evaluate_trajectory_matches_and_summarizes():
    rng = np.random.default_rng(3)
    t = np.arange(200) * 0.05
    ref = np.column_stack([0.3 + 0.02 * t, 0.6 + 0.0 * t, np.pi - 0.01 * t])
    est = ref + np.column_stack([rng.normal(0, 1e-3, 200), rng.normal(0, 1e-3, 200), rng.normal(0, 1e-2, 200)])
    s = ev.evaluate_trajectory(t + 50.0, ref, t + 0.001, est, offset=50.0)
    d = est - ref
    assert s["n"] == 200 and s["n_reference"] == 200
    assert s["position_rmse"] == pytest.approx(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)), rel=1e-12)
    assert s["heading_rmse"] == pytest.approx(np.sqrt(np.mean(d[:, 2] ** 2)), rel=1e-12)  # no wrap artefact at pi


# ----------------------------------------------------------------------------- PCRB: linear-Gaussian


def spd(rng, n, scale=1.0):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def kalman_covariances(F, Q, H, R, P0):
    P = [P0]
    r_inv = np.linalg.inv(R)
    for k in range(1, F.shape[0]):
        prior = F[k] @ P[-1] @ F[k].T + Q[k]
        P.append(np.linalg.inv(np.linalg.inv(prior) + H[k].T @ r_inv @ H[k]))
    return np.array(P)


def test_pcrb_equals_the_kalman_covariance_for_a_linear_gaussian_system():
    rng = np.random.default_rng(4)
    T, n, S = 60, 3, 5
    F = np.eye(n) + 0.1 * rng.normal(size=(T, n, n))
    Q = np.array([spd(rng, n, 1e-3) for _ in range(T)])
    H = rng.normal(size=(T, S, n))
    H[::7, :, 2] = 0.0  # some steps say nothing about the third state
    R = spd(rng, S, 0.1)  # correlated measurement noise
    J0 = spd(rng, n, 2.0)
    P = ev.pcrb_recursion(F, Q, H, R, J0)
    K = kalman_covariances(F, Q, H, R, np.linalg.inv(J0))
    assert np.abs(P - K).max() / np.abs(K).max() < 1e-10
    np.testing.assert_allclose(P, K, rtol=1e-9)
    # A constant Q broadcasts.
    K3 = kalman_covariances(F, np.repeat(Q[3:4], T, 0), H, R, np.linalg.inv(J0))
    np.testing.assert_allclose(ev.pcrb_recursion(F, Q[3], H, R, J0), K3, rtol=1e-9)


def test_pcrb_from_an_uninformative_start_is_the_first_measurement_alone():
    # The filter starts uniform: with (almost) no information about x_0, P_1 = (H1' R^-1 H1)^-1.
    rng = np.random.default_rng(5)
    F = np.eye(3) + 0.1 * rng.normal(size=(3, 3, 3))
    H = rng.normal(size=(3, 4, 3))
    R = np.diag([0.1, 0.2, 0.3, 0.4])
    Q = np.eye(3) * 1e-2
    P = ev.pcrb_recursion(F, Q, H, R, 1e-9 * np.eye(3))
    np.testing.assert_allclose(P[1], np.linalg.inv(H[1].T @ np.linalg.inv(R) @ H[1]), rtol=1e-6)
    with pytest.raises(FloorlocError, match="singular at step 0"):
        ev.pcrb_recursion(F, Q, H, R, np.zeros((3, 3)))


# ----------------------------------------------------------------------------- PCRB: the paper's floor

DT = 0.05  # 20 Hz frames (docs/references.md section 4: 80 SPS, four cells per frame)


@pytest.fixture(scope="module")
def paper():
    cfg = load_config(EXAMPLES / "paper_sim.toml")
    return cfg, Floor(cfg, use_cache=False)


def standing(pose, T=200):
    return np.tile(np.asarray(pose, dtype=float), (T, 1)), np.zeros((T, 2))


def eqs_18_to_20_bound(floor, truth, controls, dt, sv, sw):
    """The PCRB as it was written before it took the filters' models: F, Q and H by hand (the record)."""
    T = len(truth)
    F = np.tile(np.eye(3), (T, 1, 1))
    F[1:, 0, 2] = -controls[1:, 0] * np.sin(truth[:-1, 2]) * dt[1:]
    F[1:, 1, 2] = controls[1:, 0] * np.cos(truth[:-1, 2]) * dt[1:]
    Q = np.zeros((T, 3, 3))
    Q[:, 0, 0] = Q[:, 1, 1] = (sv * dt) ** 2
    Q[:, 2, 2] = (sw * dt) ** 2
    Q[0] = np.eye(3)
    h = 1e-6
    H = np.stack(
        [(floor.pose_readings(truth + h * e) - floor.pose_readings(truth - h * e)) / (2 * h) for e in np.eye(3)], -1
    )
    R = np.diag(floor.noise_std**2)
    J0 = H[0].T @ np.linalg.solve(R, H[0]) + ev.uniform_prior_information(floor)
    return ev.pcrb_recursion(F, Q, H, R, J0)


def test_the_bound_from_the_filters_models_is_the_bound_of_record(paper):
    # The PCRB now calls the filters' own ControlledMotion and FloorMeasurement; the README's figures must not move.
    cfg, floor = paper
    sv, sw = cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise
    run = simulate(floor, "figure8", 10.0, rng=np.random.default_rng(0))
    dt = ev.frame_intervals(run.t)
    P = ev.pcrb(floor, run.truth, run.controls, dt, sv, sw)
    record = eqs_18_to_20_bound(floor, run.truth, run.controls, dt, sv, sw)
    np.testing.assert_allclose(P, record, rtol=1e-9, atol=1e-9 * np.abs(record).max())
    # Measured before the change (seed 0, 10 s figure-8): the RMS position and heading bounds over the run.
    assert np.sqrt(np.mean(ev.position_bound(P) ** 2)) == pytest.approx(2.2315933363560415e-4, rel=1e-9)
    assert np.sqrt(np.mean(ev.heading_bound(P) ** 2)) == pytest.approx(3.8769300547342265e-3, rel=1e-9)
    # The same through model_pcrb with the model objects themselves.
    Pm = ev.model_pcrb(
        ControlledMotion(sv, sw),
        FloorMeasurement(floor),
        run.truth,
        run.controls,
        dt,
        ev.uniform_prior_information(floor),
    )
    np.testing.assert_array_equal(Pm, P)


def test_a_change_to_the_model_changes_the_bound(paper):
    # One set of equations: a motion model whose noise is doubled doubles Q in the bound, and no-controls
    # (the velocities in the state) can only know less than known controls.
    cfg, floor = paper
    sv, sw = cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise
    run = simulate(floor, "figure8", 4.0, rng=np.random.default_rng(1))
    dt, prior = ev.frame_intervals(run.t), ev.uniform_prior_information(floor)
    meas = FloorMeasurement(floor)
    base = ev.model_pcrb(ControlledMotion(sv, sw), meas, run.truth, run.controls, dt, prior)
    noisy = ev.model_pcrb(ControlledMotion(2 * sv, 2 * sw), meas, run.truth, run.controls, dt, prior)
    assert (ev.position_bound(noisy)[1:] > ev.position_bound(base)[1:]).all()
    cv = ConstantVelocityMotion(sv, sw, 0.5, 4.0, 0.5, 2.0)
    # The state's velocities: the command that drives each step out of the state.
    truth5 = np.column_stack([run.truth, np.vstack([run.controls[1:], run.controls[-1:]])])
    prior5 = np.diag([*np.diag(prior), 12 / 0.5**2, 3 / 2.0**2])  # uniform v in [0, 0.5], omega in [-2, 2]
    P5 = ev.model_pcrb(cv, meas, truth5, None, dt, prior5)
    ratio = ev.position_bound(P5)[1:] / ev.position_bound(base)[1:]
    assert ratio.min() > 1 - 1e-9
    assert ratio[-20:].mean() < 1.1  # measured 1.006: the commands add little to 20 Hz frames


def test_standing_still_bound_is_positive_and_below_the_center_of_pressure_floor(paper):
    cfg, floor = paper
    truth, controls = standing([0.6, 0.6, 0.0])
    P = ev.pcrb(floor, truth, controls, DT, cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    pos, head = ev.position_bound(P), ev.heading_bound(P)
    assert pos[-1] == pytest.approx(pos[-2], rel=1e-9)  # steady
    # docs/references.md section 4: centre of pressure sigma_x ~ a sigma_F / W per axis; a = 1 m (cells 0.1 to 1.1).
    weight = cfg.robot.mass * GRAVITY
    cop = np.sqrt(2) * 1.0 * 0.02 / weight  # both axes: 0.288 mm
    assert 0.5 * cop < pos[-1] < cop  # measured 0.260 mm
    assert 0 < head[-1] < np.deg2rad(1.0)  # measured 0.37 deg
    # Filtering can only help: between one measurement's bound and (Q^-1 + H'R^-1H)^-1.
    H = FloorMeasurement(floor).jacobian(truth[:1])[0]
    info_z = H.T @ np.diag(floor.noise_std**-2) @ H
    Q = ControlledMotion(cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise).noise_cov(DT)
    single = np.linalg.inv(info_z + ev.uniform_prior_information(floor))  # the start's prior is uniform
    floor_bound = np.linalg.inv(np.linalg.inv(Q) + info_z)
    np.testing.assert_allclose(P[0], single, rtol=1e-10, atol=1e-12 * np.abs(single).max())
    assert np.linalg.eigvalsh(single - P[-1]).min() > 0
    assert np.linalg.eigvalsh(P[-1] - floor_bound).min() > 0


def test_bound_falls_with_the_sensor_noise(paper):
    cfg, floor = paper
    quiet_cfg = cfg.model_copy(update={"sensors": tuple(s.model_copy(update={"noise_std": 0.01}) for s in cfg.sensors)})
    quiet = Floor(quiet_cfg, use_cache=False)
    truth, controls = standing([0.55, 0.62, 0.4], T=100)
    none = np.zeros((3, 3))  # no prior, so that one measurement's P scales exactly with sigma^2
    P = ev.pcrb(floor, truth, controls, DT, 0.02, 0.2, prior_information=none)
    Pq = ev.pcrb(quiet, truth, controls, DT, 0.02, 0.2, prior_information=none)
    np.testing.assert_allclose(Pq[0], P[0] / 4, rtol=1e-10)
    assert (ev.position_bound(Pq) < ev.position_bound(P)).all()
    assert (ev.heading_bound(Pq) < ev.heading_bound(P)).all()
    assert ev.position_bound(Pq)[-1] < 0.6 * ev.position_bound(P)[-1]


def test_bound_while_driving_a_circle(paper):
    cfg, floor = paper
    T = 401
    t = np.arange(T) * DT
    v, r = 0.1, 0.3
    phi = v / r * t
    truth = np.column_stack([0.6 + r * np.sin(phi), 0.6 - r * np.cos(phi), phi])
    controls = np.column_stack([np.full(T, v), np.full(T, v / r)])
    P = ev.pcrb(floor, truth, controls, DT, cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    pos, head = ev.position_bound(P)[t > 5], np.rad2deg(ev.heading_bound(P)[t > 5])
    assert pos.min() > 0.15e-3 and pos.max() < 0.25e-3  # measured 0.20-0.22 mm
    assert head.min() > 0.1 and head.max() < 0.6  # measured 0.19-0.40 deg


def test_the_ekf_on_the_floor_attains_the_bound(paper):
    # Errors this small are well inside the linear regime, so filters/kalman.py's EKF, started at the
    # Gauss-Newton fit of the first frame, is nearly efficient: its Monte Carlo RMSE must match the PCRB.
    cfg, floor = paper
    sv, sw = cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise
    motion, meas = ControlledMotion(sv, sw), FloorMeasurement(floor)
    rng = np.random.default_rng(8)
    runs, T, v, w = 100, 101, 0.1, 0.1 / 0.3
    controls = np.column_stack([np.full(T, v), np.full(T, w)])
    r_inv = np.linalg.inv(meas.noise_cov())

    truth = [np.tile([0.6, 0.3, 0.0], (runs, 1))]
    for _ in range(1, T):
        truth.append(motion.propagate(truth[-1], (v, w), DT, rng))
    truth = np.array(truth)  # (T, runs, 3)
    z = floor.pose_readings(truth.reshape(-1, 3)).reshape(T, runs, -1)
    z += rng.normal(size=z.shape) * floor.noise_std

    def gauss_newton(x):
        def initial(z0):  # four Gauss-Newton steps on frame 0 from near the truth
            x_ = x
            for _ in range(4):
                H = meas.jacobian(x_[None])[0]
                info = H.T @ r_inv @ H
                x_ = x_ + np.linalg.solve(info, H.T @ r_inv @ (z0 - meas.predict(x_[None])[0]))
            return x_, np.linalg.inv(info)

        return initial

    starts = truth[0] + rng.normal(size=(runs, 3)) * [3e-4, 3e-4, 5e-3]
    err = np.empty((T, runs, 3))
    for n in range(runs):
        ekf = ExtendedKalmanFilter(motion, meas, gauss_newton(starts[n]))
        for k in range(T):
            err[k, n] = ekf.step(controls[k], z[k, n], DT).mean - truth[k, n]
    err[..., 2] = wrap_angle(err[..., 2])
    pos_rmse = np.sqrt(np.mean(err[..., 0] ** 2 + err[..., 1] ** 2, axis=1))  # (T,) over the runs
    head_rmse = np.sqrt(np.mean(err[..., 2] ** 2, axis=1))
    bound = np.mean([ev.pcrb(floor, truth[:, n], controls, DT, sv, sw) for n in range(10)], axis=0)
    settled = np.arange(T) >= 40
    pos_ratio = ev.rmse_over_pcrb(pos_rmse, ev.position_bound(bound), settled)
    head_ratio = ev.rmse_over_pcrb(head_rmse, ev.heading_bound(bound), settled)
    # Measured 0.997 and 0.992.
    assert pos_ratio == pytest.approx(1.0, abs=0.08) and head_ratio == pytest.approx(1.0, abs=0.08)


def test_pcrb_refuses_a_truth_off_the_plate(paper):
    _, floor = paper
    truth, controls = standing([0.05, 0.6, 0.0], T=3)
    with pytest.raises(FloorlocError, match=r"robot.wheels\[\d\] is at"):
        ev.pcrb(floor, truth, controls, DT, 0.02, 0.2)


def test_rmse_over_pcrb():
    bound = np.array([1.0, 1.0, 2.0, 2.0]) * 1e-4
    err = np.array([2.0, 2.0, 1.0, 7.0]) * 1e-4
    assert ev.rmse_over_pcrb(err, bound) == pytest.approx(np.sqrt(58 / 4) / np.sqrt(10 / 4), rel=1e-12)
    assert ev.rmse_over_pcrb(err, bound, np.array([True, True, False, False])) == pytest.approx(2.0, rel=1e-12)
    with pytest.raises(FloorlocError, match="selects no steps"):
        ev.rmse_over_pcrb(err, bound, np.zeros(4, dtype=bool))


def test_bound_on_a_floor_whose_first_frame_shows_no_heading():
    # 2 x 2 cells, the figure-8 starting at the centre: the first frame has no heading information,
    # which made J_0 singular; the uniform prior keeps the bound finite.
    cfg = load_config(EXAMPLES / "paper_real.toml")
    floor = Floor(cfg)
    run = simulate(floor, "figure8", 5.0, rng=np.random.default_rng(0))
    H0 = FloorMeasurement(floor).jacobian(run.truth[:1])[0]
    assert np.linalg.eigvalsh(H0.T @ H0).min() < 1e-9 * np.linalg.eigvalsh(H0.T @ H0).max()  # singular alone
    P = ev.pcrb(floor, run.truth, run.controls, 0.05, cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    assert np.isfinite(P).all()
    assert ev.heading_bound(P)[0] == pytest.approx(np.pi / np.sqrt(3), rel=1e-2)  # the prior's, at the start
    assert ev.position_bound(P)[-1] < 1e-3


def test_evaluate_prints_converged_at_from_the_runs_start(tmp_path):
    """A recording on the epoch clock: the text shows converged_at from the truth's first pose, the JSON keeps
    the clock's time."""
    import json

    from click.testing import CliRunner

    from floorloc.cli import cli

    t = 1.7e9 + 0.05 * np.arange(40)
    pose = np.column_stack([0.5 + 0.01 * np.arange(40), np.full(40, 0.5), np.zeros(40)])
    est = pose + np.where(np.arange(40)[:, None] < 10, [0.02, 0.0, 0.0], 0.0)  # converged from frame 10
    for name, p in (("gt.tum", pose), ("est.tum", est)):
        rows = "".join(f"{tk:.3f} {x} {y} 0 0 0 {np.sin(th / 2)} {np.cos(th / 2)}\n" for tk, (x, y, th) in zip(t, p))
        (tmp_path / name).write_text(rows)
    args = ["evaluate", "--gt", str(tmp_path / "gt.tum"), "--est", str(tmp_path / "est.tum")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 0, res.output
    assert "0.500 s from the start" in res.output and "1700000000" not in res.output
    figures = json.loads(CliRunner().invoke(cli, [*args, "--json"]).stdout)
    assert figures["converged_at"] == pytest.approx(t[10])
