"""Each channel at its own time (floorloc.filters.asynchronous): the measurement model of unsynchronized HX711
channels and its PCRB, against the synchronous ones they extend."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc.config import load_config
from floorloc.evaluation import frame_intervals
from floorloc.evaluation.pcrb import pcrb, position_bound
from floorloc.filters.asynchronous import AsynchronousMeasurement, asynchronous_pcrb, frame_offsets
from floorloc.filters.models import ControlledMotion, FloorMeasurement
from floorloc.floor import Floor
from floorloc.hx711 import HX711Model
from floorloc.sim import simulate


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(EXAMPLES / "paper_sim.toml")
    floor = Floor(cfg)
    clean = HX711Model(drift=0.0, spike_rate=0.0, creep=0.0)
    run = simulate(floor, "figure8", 3.0, rng=np.random.default_rng(2), realistic=True, hx711=clean)
    motion = ControlledMotion(cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    return cfg, floor, run, motion


def test_zero_offsets_are_the_synchronous_model(setup):
    _, floor, run, motion = setup
    base = FloorMeasurement(floor, outlier_prob=1e-3)
    am = AsynchronousMeasurement(base, motion)
    x = run.truth[10:20] + np.random.default_rng(0).normal(0, 1e-3, (10, 3))
    z = run.readings[15]
    am.set_frame(np.zeros(base.n_sensors), run.controls[15], previous=run.truth[9:19], dt=0.05)
    assert np.array_equal(am.log_likelihood(x, z), base.log_likelihood(x, z))
    assert np.array_equal(am.predict(x), base.predict(x)) and np.array_equal(am.chi2(x, z), base.chi2(x, z))


def test_the_truth_explains_the_readings_at_their_own_times(setup):
    """Noise aside, the readings are the floor's at the pose on the line between frames, at each channel's
    conversion middle: the model's residuals at the truth are the white noise (0.02 N), the synchronous
    model's several times more."""
    cfg, floor, run, motion = setup
    base = FloorMeasurement(floor)
    am = AsynchronousMeasurement(base, motion)
    offsets = frame_offsets(run.t, run.sample_times)
    sync, asyn = [], []
    for k in range(1, len(run.t)):
        x = run.truth[k][None]
        am.set_frame(offsets[k], run.controls[k], previous=run.truth[k - 1][None], dt=0.05)
        asyn.append(run.readings[k] - am.predict(x)[0])
        sync.append(run.readings[k] - base.predict(x)[0])
    noise = np.array([s.noise_std for s in cfg.sensors])
    rms_async = np.sqrt(np.mean(np.square(asyn), axis=0))
    rms_sync = np.sqrt(np.mean(np.square(sync), axis=0))
    assert np.all(rms_async < 1.25 * noise), rms_async
    assert rms_sync.max() > 2.5 * noise.max() and np.mean(rms_sync) > 1.5 * np.mean(rms_async)


def test_the_fast_likelihood_is_the_exact_one(setup):
    """Two field evaluations interpolated per channel give the per-channel evaluation's log-likelihood, to
    0.01 (the particles' log-likelihoods differ by tens)."""
    _, floor, run, motion = setup
    am = AsynchronousMeasurement(FloorMeasurement(floor, outlier_prob=1e-3), motion)
    k = 30
    am.set_frame(frame_offsets(run.t, run.sample_times)[k], run.controls[k], run.truth[k - 1 : k + 199], 0.05)
    x = np.repeat(run.truth[k][None], 200, axis=0) + np.random.default_rng(1).normal(0, 2e-3, (200, 3))
    fast = am.log_likelihood(x, run.readings[k])
    exact = sum(
        am.base._field.pose_log_likelihood(
            am._poses(x, offset), am.base._wheels, am.base._loads, run.readings[k], w, outlier_prob=1e-3
        )
        for offset, channels in am._groups
        for w in [np.where(np.isin(np.arange(am.n_sensors), channels), am.base.inv_var, 0.0)]
    )
    const = np.log1p(-1e-3) * (am.n_sensors * (len(am._groups) - 1))  # left-out sensors add log(1 - eps) each
    assert len(am._groups) > 2 and np.allclose(fast, exact - const, atol=0.01, rtol=0)


def test_the_asynchronous_bound_is_the_synchronous_one_at_zero_offsets_and_above_it_otherwise(setup):
    cfg, floor, run, _ = setup
    dt = frame_intervals(run.t)
    noise = (cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    sync = pcrb(floor, run.truth, run.controls, dt, *noise)
    same = asynchronous_pcrb(floor, run.truth, run.controls, dt, np.zeros(run.readings.shape), *noise)
    assert np.allclose(same, sync, rtol=1e-9, atol=0)
    offsets = frame_offsets(run.t, run.sample_times)
    asyn = position_bound(asynchronous_pcrb(floor, run.truth, run.controls, dt, offsets, *noise))
    ratio = np.sqrt(np.mean(asyn[20:] ** 2) / np.mean(position_bound(sync)[20:] ** 2))
    assert 1.1 < ratio < 1.6  # measured 1.32: part of each frame's readings is about the previous pose


def test_evaluate_reports_the_asynchronous_bound_of_a_recording(setup, tmp_path):
    """`floorloc evaluate CONFIG --controls --frames`: the bound of the recording's own sample times."""
    import json

    from click.testing import CliRunner

    from floorloc.cli import cli
    from floorloc.io.runs import write_run

    cfg, floor, run, _ = setup
    write_run(run, tmp_path / "run")
    config, d = str(EXAMPLES / "paper_sim.toml"), tmp_path / "run"
    args = ["evaluate", config, "--gt", str(d / "groundtruth.tum"), "--est", str(d / "groundtruth.tum"), "--json"]
    args += ["--controls", str(d / "controls.csv")]
    sync = json.loads(CliRunner().invoke(cli, args).output)
    result = CliRunner().invoke(cli, [*args, "--frames", str(d / "frames.csv")])
    assert result.exit_code == 0, result.output
    asyn = json.loads(result.output)
    offsets = frame_offsets(run.t, run.sample_times)
    dt = frame_intervals(run.t)
    noise = (cfg.motion.velocity_noise, cfg.motion.yaw_rate_noise)
    expected = position_bound(asynchronous_pcrb(floor, run.truth, run.controls, dt, offsets, *noise))
    assert asyn["pcrb_position_rms"] == pytest.approx(np.sqrt(np.mean(expected**2)), rel=1e-9)
    assert asyn["pcrb_position_rms"] > 1.1 * sync["pcrb_position_rms"]
    # A recording without sample times is one line naming it.
    white = simulate(floor, "figure8", 3.0, rng=np.random.default_rng(2))
    write_run(white, tmp_path / "white")
    bad = CliRunner().invoke(cli, [*args, "--frames", str(tmp_path / "white" / "frames.csv")])
    assert bad.exit_code == 1 and "no sample-time columns (t_<id>)" in bad.output
