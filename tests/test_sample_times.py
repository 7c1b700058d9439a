"""Each sensor's own sample time in a recording: the simulator's HX711 model writes ``t_<id>`` columns, the
reader returns them (``Frames.sample_times``), recordings without them still read, and columns that disagree
with the header or the frame times are one line naming the file, line and column."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES

from floorloc.config import load_config
from floorloc.errors import RecordingError
from floorloc.floor import Floor
from floorloc.io.recordings import read_frames, write_frames
from floorloc.io.runs import write_run
from floorloc.sim import simulate

IDS = ("a", "b")


@pytest.fixture(scope="module")
def floor():
    return Floor(load_config(EXAMPLES / "paper_sim.toml"))


def test_a_realistic_run_writes_and_reads_each_sensors_sample_time(floor, tmp_path):
    run = simulate(floor, "circle", 3.0, rng=np.random.default_rng(4), realistic=True)
    st = run.sample_times
    assert st.shape == run.readings.shape
    age = run.t[:, None] - st
    # 80-92 SPS and 50 ms frames: every value is from the chip's latest conversion, under 12.5 ms old.
    assert np.all((age >= 0) & (age < 1 / 80)) and np.ptp(age) > 0.005
    write_run(run, tmp_path / "run")
    frames = read_frames(tmp_path / "run" / "frames.csv", sensor_ids=floor.sensor_ids)
    assert np.array_equal(frames.sample_times, st) and np.array_equal(frames.readings, run.readings)
    header = (tmp_path / "run" / "frames.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", *floor.sensor_ids, *(f"t_{s}" for s in floor.sensor_ids)]
    # Without the config the time columns are still told from sensors.
    assert read_frames(tmp_path / "run" / "frames.csv").sensor_ids == tuple(floor.sensor_ids)


def test_white_noise_runs_and_old_recordings_have_no_sample_times(floor, tmp_path):
    run = simulate(floor, "circle", 1.0, rng=np.random.default_rng(4))
    assert run.sample_times is None
    write_run(run, tmp_path / "run")
    assert read_frames(tmp_path / "run" / "frames.csv", sensor_ids=floor.sensor_ids).sample_times is None
    # A sensor whose id merely starts with "t_" is a sensor.
    path = tmp_path / "old.csv"
    path.write_text("t,t_x,y\n0.0,1.0,2.0\n0.05,1.5,2.5\n")
    frames = read_frames(path)
    assert frames.sensor_ids == ("t_x", "y") and frames.sample_times is None


def write(path, header, rows):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize(
    "header, rows, message",
    [
        ("t,a,b,t_a,t_c", ["0.05,1,2,0.04,0.04"], "frames.csv:1: column 't_c' is the sample time of no sensor"),
        ("t,a,b,t_a", ["0.05,1,2,0.04"], "frames.csv:1: sample-time columns for some sensors but not for b"),
        ("t,a,b,t_a,t_b", ["0.05,1,2,0.04,0.04", "0.1,1,2,0.09,0.11"], "frames.csv:3: column 't_b': sample time 0.11"),
        ("t,a,b,t_a,t_b", ["100.0,1,2,99.9,30.0"], "frames.csv:2: column 't_b': sample time 30.0 is more than 65.536"),
    ],
)
def test_time_columns_that_disagree_are_one_line(tmp_path, header, rows, message):
    path = write(tmp_path / "frames.csv", header, rows)
    with pytest.raises(RecordingError) as err:
        read_frames(path, sensor_ids=IDS)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_the_writer_refuses_a_sample_after_its_frame(tmp_path):
    t = np.array([0.0, 0.05])
    with pytest.raises(RecordingError, match="sensor 'b''s sample time at row 1 is after its frame"):
        write_frames(tmp_path / "f.csv", t, np.zeros((2, 2)), IDS, sample_times=[[0.0, 0.0], [0.04, 0.06]])
    assert not (tmp_path / "f.csv").exists()
