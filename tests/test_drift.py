"""Each channel's zero drift as a marginalized state (floorloc.filters.bias): it tracks a known bias ramp, composes
with each channel's own sample time, and with drift off nothing changes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc.config import load_config
from floorloc.evaluation import frame_intervals, position_errors
from floorloc.filters.asynchronous import AsynchronousMeasurement, frame_offsets, prepare
from floorloc.filters.bias import BiasMeasurement
from floorloc.filters.models import FloorMeasurement
from floorloc.floor import Floor
from floorloc.hx711 import HX711Model
from floorloc.localization import Options, localize, make_estimator
from floorloc.sim import simulate

SECONDS = 20.0
#: [N] each channel's bias ramp over the run: up to 5 sigma of the readings' white noise (0.02 N)
RAMP = np.array([0.10, -0.08, 0.05, -0.03, 0.08, -0.10, 0.0, 0.06, -0.05])
#: [N/sqrt(s)] the random walk the test's filter assumes (a ramp this fast is ~ 1 sigma of it over the run)
DRIFT_RATE = 0.02


@pytest.fixture(scope="module")
def setup():
    floor = Floor(load_config(EXAMPLES / "paper_sim.toml"))
    clean = HX711Model(drift=0.0, spike_rate=0.0, creep=0.0)
    run = simulate(floor, "figure8", SECONDS, rng=np.random.default_rng(3), realistic=True, hx711=clean)
    bias = RAMP[None, :] * (run.t[:, None] / SECONDS)  # (T, S) the truth
    return floor, run, bias


def _track(floor, run, readings, drift: bool):
    """Step pf frame by frame as ``floorloc live`` does (each channel at its own time) -> (poses, b, b_std)."""
    est = make_estimator("pf", floor, Options(particles=500, drift=drift), True, np.random.default_rng(7))
    if drift:
        est.measurement.drift_rate = DRIFT_RATE
    offsets, dts = frame_offsets(run.t, run.sample_times), frame_intervals(run.t)
    poses, b, b_std = [], [], []
    for k in range(len(run.t)):
        assert prepare(est, offsets[k], run.controls[k], float(dts[k]))
        poses.append(est.step(run.controls[k], readings[k], float(dts[k])).mean[:3])
        if drift:
            b.append(est.measurement.bias)
            b_std.append(np.sqrt(est.measurement.bias_var))
    return np.array(poses), np.array(b), np.array(b_std)


def test_the_bias_estimate_tracks_a_known_ramp_within_its_std(setup):
    floor, run, bias = setup
    readings = run.readings + bias
    poses, b, b_std = _track(floor, run, readings, drift=True)
    late = run.t >= 5.0  # after the first seconds' convergence
    z = (b[late] - bias[late]) / b_std[late]  # (T', S) the errors in units of their std
    # the shared filter drops the pose-bias correlation a frame leaves: its std is ~1.4x small on this ramp
    # (25x the HX711's drift rate), not more (measured: 82 % within 2 std, 96 % within 3, NEES 2.1 per channel)
    assert np.mean(np.abs(z) < 2.0) > 0.75 and np.mean(np.abs(z) < 3.0) > 0.9, np.mean(np.abs(z) < 2.0)
    assert np.mean(z**2) < 3.0, np.mean(z**2)
    final = b[-1] - bias[-1]  # it has followed the ramp: the end's error a fraction of the bias (0.1 N)
    assert np.abs(final).max() < 0.025 and np.sqrt(np.mean(final**2)) < 0.25 * np.sqrt(np.mean(RAMP**2)), final
    # and the pose is better for it: without the state, the bias pulls the estimate off
    off, _, _ = _track(floor, run, readings, drift=False)
    rmse_on = np.sqrt(np.mean(position_errors(run.truth, poses)[late] ** 2))
    rmse_off = np.sqrt(np.mean(position_errors(run.truth, off)[late] ** 2))
    assert rmse_on < 0.7 * rmse_off, (rmse_on, rmse_off)


def test_a_zero_bias_state_is_the_wrapped_model(setup):
    floor, run, _ = setup
    base = FloorMeasurement(floor, outlier_prob=1e-3)
    bm = BiasMeasurement(base, drift_rate=0.0)
    x = run.truth[10:30] + np.random.default_rng(0).normal(0, 1e-3, (20, 3))
    z = run.readings[20]
    want = base.log_likelihood(x, z)
    assert np.array_equal(bm.log_likelihood(x, z), want)  # no cloud yet: the wrapped model's own
    bm.begin_frame(0.05, np.zeros(len(x)))
    np.testing.assert_allclose(bm.log_likelihood(x, z), want, rtol=1e-9, atol=1e-9)  # the update's pass
    assert np.array_equal(bm.predict(x), base.predict(x)) and np.array_equal(bm.chi2(x, z), base.chi2(x, z))


def test_drift_off_is_unchanged(setup, tmp_path):
    floor, run, _ = setup
    n = 60
    args = (floor, run.t[:n], run.readings[:n], run.controls[:n])
    kw = {"method": "pf", "seed": 1, "sample_times": run.sample_times[:n]}
    default = localize(*args, options=Options(particles=300), **kw)
    off = localize(*args, options=Options(particles=300, drift=False), **kw)
    on = localize(*args, options=Options(particles=300, drift=True), **kw)
    assert np.array_equal(default.poses, off.poses) and np.array_equal(default.cov, off.cov)
    assert not np.array_equal(on.poses, off.poses)  # the switch does something
    est = make_estimator("pf", floor, Options(), True, np.random.default_rng(0))
    assert type(est.measurement) is FloorMeasurement  # drift off: not even wrapped
    # the config's key turns it on
    text = (EXAMPLES / "paper_sim.toml").read_text()
    assert "[filter]" not in text
    cfg_path = tmp_path / "drift.toml"
    cfg_path.write_text(text + "\n[filter]\ndrift = true\n")
    on_floor = Floor(load_config(cfg_path))
    assert on_floor.cfg.filter.drift
    meas = make_estimator("pf", on_floor, Options(), True, np.random.default_rng(0)).measurement
    assert isinstance(meas, BiasMeasurement)
    assert type(make_estimator("pf", on_floor, Options(drift=False), True, np.random.default_rng(0)).measurement) is (
        FloorMeasurement
    )


def test_localize_composes_it_with_each_channels_own_time(setup):
    """localize with sample times and drift: the bias state wraps the asynchronous model."""
    floor, run, _ = setup
    est = make_estimator("pf", floor, Options(particles=50, drift=True), True, np.random.default_rng(0))
    assert prepare(est, np.zeros(9) - 0.01, run.controls[0], 0.05)
    assert isinstance(est.measurement, BiasMeasurement)
    assert isinstance(est.measurement.measurement, AsynchronousMeasurement)


def test_the_bias_survives_a_switch_of_motion_model(setup):
    """live with --controls: known-controls and no-controls filters in turn keep one bias estimate."""
    from floorloc.bench.controls import SwitchingEstimator

    floor, run, bias = setup
    est = SwitchingEstimator("pf", floor, Options(particles=200, drift=True), np.random.default_rng(1))
    readings = run.readings + bias
    for k in range(100):
        est.step(run.controls[k], readings[k], 0.05)
    before = est.est.measurement.bias
    assert np.abs(before).max() > 0.015  # 5 s of the ramp: up to 0.025 N
    est.step(None, readings[100], 0.05)
    assert est.switches == 1 and isinstance(est.est.measurement, BiasMeasurement)
    after = est.est.measurement.bias
    assert np.abs(after - before).max() < 0.3 * np.abs(before).max(), (before, after)  # not a fresh zero


def test_localize_drift_option(tmp_path):
    """--drift on the command line: the same recording, other poses; --no-drift: the default's, bitwise."""
    from click.testing import CliRunner

    from floorloc.cli import cli

    sim = str(EXAMPLES / "paper_sim.toml")
    runner = CliRunner()
    res = runner.invoke(
        cli,
        [
            "simulate",
            sim,
            "--trajectory",
            "circle",
            "--duration",
            "2",
            "--seed",
            "3",
            "--realistic",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert res.exit_code == 0, res.output
    frames, controls = tmp_path / "run" / "frames.csv", tmp_path / "run" / "controls.csv"
    poses = {}
    for extra in ((), ("--drift",), ("--no-drift",)):
        out = tmp_path / f"est{len(poses)}.tum"
        args = ["localize", sim, str(frames), "--controls", str(controls), "--particles", "300", *extra]
        res = runner.invoke(cli, [*args, "--out", str(out)])
        assert res.exit_code == 0, res.output
        poses[extra] = [ln for ln in out.read_text().splitlines() if not ln.startswith("#")]
    assert poses[()] == poses[("--no-drift",)] and poses[()] != poses[("--drift",)]
    assert len(poses[("--drift",)]) == len(poses[()]) == len(frames.read_text().splitlines()) - 1


def test_drift_is_refused_for_several_robots(tmp_path):
    from click.testing import CliRunner

    from floorloc.cli import cli

    frames = tmp_path / "frames.csv"
    frames.write_text("t\n")
    res = CliRunner().invoke(
        cli, ["localize", str(EXAMPLES / "two_robots.toml"), str(frames), "--drift", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code != 0 and "--drift: one robot only" in res.output, res.output
    assert not (tmp_path / "o").exists()
