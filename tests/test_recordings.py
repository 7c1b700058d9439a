"""Recording formats: bit-exact round trips, the TUM quaternion convention, one-line errors for bad input."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from floorloc.errors import FloorlocError
from floorloc.io import (
    Frames,
    RecordingError,
    read_controls,
    read_frames,
    read_tum,
    read_waypoints,
    write_controls,
    write_frames,
    write_tum,
    write_waypoints,
)

IDS = [f"s{i}" for i in range(1, 10)]


def awkward_numbers(rng, shape):
    """Values whose decimal form is long or unusual: a round trip through text must keep every bit."""
    x = rng.standard_normal(shape) * 10.0 ** rng.integers(-12, 12, size=shape)
    x.flat[:6] = [0.1, -0.0, 5e-324, 1.7976931348623157e308, 1 / 3, -2.5e-310][: x.size]
    return x


def one_line_error(func, *args, **kwargs) -> str:
    with pytest.raises(RecordingError) as err:
        func(*args, **kwargs)
    message = str(err.value)
    assert "\n" not in message and isinstance(err.value, FloorlocError)
    return message


def frames_file(tmp_path, text: str, name="frames.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- round trips


def test_frames_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.09, 200)) + 1e9  # large epoch timestamps keep their last bits too
    readings = awkward_numbers(rng, (200, 9))
    write_frames(tmp_path / "frames.csv", t, readings, IDS)
    back = read_frames(tmp_path / "frames.csv", IDS)
    assert isinstance(back, Frames) and back.sensor_ids == tuple(IDS)
    assert back.t.tobytes() == t.tobytes()
    assert back.readings.tobytes() == readings.tobytes()  # -0.0 and subnormals included
    assert (tmp_path / "frames.csv").read_text().splitlines()[0] == "t," + ",".join(IDS)


def test_controls_waypoints_and_tum_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    t = np.arange(50) / 20.0
    controls = awkward_numbers(rng, (50, 2))
    write_controls(tmp_path / "controls.csv", t, controls)
    t2, c2 = read_controls(tmp_path / "controls.csv")
    assert t2.tobytes() == t.tobytes() and c2.tobytes() == controls.tobytes()

    waypoints = rng.uniform(0, 1.2, (7, 2))
    write_waypoints(tmp_path / "wp.csv", waypoints)
    assert read_waypoints(tmp_path / "wp.csv").tobytes() == waypoints.tobytes()

    poses = np.column_stack([rng.uniform(0, 1.2, 50), rng.uniform(0, 1.2, 50), rng.uniform(-np.pi, np.pi, 50)])
    write_tum(tmp_path / "gt.tum", t, poses, header_comment="two\nlines")
    t3, p3 = read_tum(tmp_path / "gt.tum")
    assert t3.tobytes() == t.tobytes() and p3[:, :2].tobytes() == poses[:, :2].tobytes()
    # θ goes through (sin θ/2, cos θ/2) and atan2: exact to an ulp or two, not bit for bit.
    assert np.abs(p3[:, 2] - poses[:, 2]).max() <= 4 * np.finfo(float).eps
    assert (tmp_path / "gt.tum").read_text().startswith("# two\n# lines\n# timestamp tx ty tz qx qy qz qw\n")


def test_extra_columns_are_read_only_when_named(tmp_path):
    t = np.arange(4) / 20.0
    readings = np.arange(8, dtype=float).reshape(4, 2)
    extra = {"raw_s1": np.array([8388607, -8388608, 0, 12], dtype=np.int64), "status": np.array([0, 1, 0, 2])}
    path = tmp_path / "frames.csv"
    write_frames(path, t, readings, ["s1", "s2"], extra=extra)
    assert path.read_text().splitlines()[2] == "0.05,2.0,3.0,-8388608,1"  # integers stay integers
    back = read_frames(path, ["s1", "s2"], extra_columns=["raw_s1", "raw_s2", "status"])  # raw_s2 absent: fine
    assert back.readings.tolist() == readings.tolist()
    assert set(back.extra) == {"raw_s1", "status"} and back.extra["raw_s1"].tolist() == [8388607, -8388608, 0, 12]
    message = one_line_error(read_frames, path, ["s1", "s2"], extra_columns=["status"])
    assert message == (
        f"{path}:1: header names sensors s1, s2, raw_s1, the config has s1, s2 (not in the config: 'raw_s1')"
    )


def test_sensor_columns_in_another_order_are_put_in_config_order(tmp_path):
    path = frames_file(tmp_path, "t,s2,s1\n0,2,1\n0.05,20,10\n")
    back = read_frames(path, ["s1", "s2"])
    assert back.sensor_ids == ("s1", "s2") and back.readings.tolist() == [[1, 2], [10, 20]]
    assert read_frames(path).sensor_ids == ("s2", "s1")  # no config: file order


# ----------------------------------------------------------------------------- bad input, one line each


def test_missing_file(tmp_path):
    assert one_line_error(read_frames, tmp_path / "run" / "frames.csv") == f"{tmp_path}/run/frames.csv: no such file"
    assert one_line_error(read_tum, tmp_path / "gt.tum").endswith("gt.tum: no such file")
    assert one_line_error(read_controls, tmp_path).endswith(": is a directory, expected a CSV file")


@pytest.mark.parametrize(
    "body, expected",
    [
        ("0,1,2,3\n0.05,1,2\n0.1,1,2,3\n", "frames.csv:3: 3 values, expected 4"),
        ("0,1,2,3\n0.05,1,2,3,4\n", "frames.csv:3: 5 values, expected 4"),
        ("0,1,2,3\n0.05,1,abc,3\n", "frames.csv:3: column 's2': not a number ('abc')"),
        ("0,1,2,3\n0.05,1,2,\n", "frames.csv:3: column 's3': not a number ('')"),
        ("0,1,2,3\n0.05,1,nan,3\n", "frames.csv:3: NaN in column 's2'"),
        ("0,1,2,3\n0.05,1,2,-inf\n", "frames.csv:3: infinite value in column 's3'"),
        ("0,1,2,3\n0.05,1,2,3\n0.05,1,2,3\n", "frames.csv:4: t not increasing (0.05 after 0.05)"),
        ("0,1,2,3\n\n0.1,1,2,3\n0.07,1,2,3\n", "frames.csv:5: t not increasing (0.07 after 0.1)"),  # blank line counted
    ],
)
def test_bad_frames(tmp_path, body, expected):
    path = frames_file(tmp_path, "t,s1,s2,s3\n" + body)
    assert one_line_error(read_frames, path, ["s1", "s2", "s3"]) == f"{tmp_path}/{expected}"


def test_header_naming_other_sensors_than_the_config(tmp_path):
    path = frames_file(tmp_path, "t," + ",".join(IDS[:8]) + "\n0," + ",".join("1" * 8) + "\n")
    assert one_line_error(read_frames, path, IDS) == (
        f"{path}:1: header names sensors s1..s8 (8), the config has s1..s9 (9) (missing 's9')"
    )
    path = frames_file(tmp_path, "t,s1,s2,x\n0,1,2,3\n")
    assert one_line_error(read_frames, path, ["s1", "s2", "s3"]).endswith("(missing 's3'; not in the config: 'x')")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", ": empty file, expected a header line"),
        ("time,s1\n0,1\n", ":1: first column must be 't' (got 'time')"),
        ("t,s1,s1\n0,1,1\n", ":1: column 's1' appears twice"),
        ("t,s1,,s2\n0,1,1,1\n", ":1: column 3 has no name"),
    ],
)
def test_bad_frames_header(tmp_path, text, expected):
    path = frames_file(tmp_path, text)
    assert one_line_error(read_frames, path) == f"{path}{expected}"


def test_truncated_last_line_is_dropped_with_a_warning(tmp_path, caplog):
    whole = "t,s1,s2,s3\n0,1,2,3\n0.05,4,5,6\n"
    for cut in ("0.1,7,8", "0.1,7,", "0.1,7,8,9.5e", "0.1"):  # power lost mid-line: no newline at the end
        path = frames_file(tmp_path, whole + cut)
        with caplog.at_level(logging.WARNING, logger="floorloc.io.recordings"):
            caplog.clear()
            back = read_frames(path, ["s1", "s2", "s3"])
        assert back.t.tolist() == [0, 0.05] and back.readings.tolist() == [[1, 2, 3], [4, 5, 6]]
        assert f"{path}:4: last line cut short" in caplog.text
    # A complete last line without a newline is kept; a short line that did end is an error.
    assert read_frames(frames_file(tmp_path, whole + "0.1,7,8,9")).t.tolist() == [0, 0.05, 0.1]
    assert one_line_error(read_frames, frames_file(tmp_path, whole + "0.1,7,8\n")).endswith(":4: 3 values, expected 4")
    # The same for controls and TUM files, recorded live too.
    path = frames_file(tmp_path, "t,v,omega\n0,0,0\n0.05,0.1", "controls.csv")
    assert read_controls(path)[0].tolist() == [0.0]
    path = frames_file(tmp_path, "# gt\n0 1 2 0 0 0 0 1\n0.05 1 2 0 0", "gt.tum")
    assert read_tum(path)[0].tolist() == [0.0]


def test_bad_controls_tum_and_waypoints(tmp_path):
    path = frames_file(tmp_path, "t,v,w\n0,0,0\n", "controls.csv")
    assert one_line_error(read_controls, path) == f"{path}:1: header must be 't,v,omega' (got 't,v,w')"
    path = frames_file(tmp_path, "# c\n0 1 2 0 0 0 0 1\n0.1 1 2 0 0 0 1\n", "gt.tum")
    assert one_line_error(read_tum, path) == f"{path}:3: 7 values, expected 8 (timestamp tx ty tz qx qy qz qw)"
    path = frames_file(tmp_path, "0 1 2 0 0 0 0 1\n0.1 1 y 0 0 0 0 1\n", "gt.tum")
    assert one_line_error(read_tum, path) == f"{path}:2: column 'ty': not a number ('y')"
    path = frames_file(tmp_path, "0 1 2 0 0 0 0 0\n", "gt.tum")
    assert one_line_error(read_tum, path) == f"{path}:1: zero quaternion"
    path = frames_file(tmp_path, "x,y\n0.3,0.3\n", "wp.csv")
    assert one_line_error(read_waypoints, path) == f"{path}: needs at least two waypoints (got 1)"
    path = frames_file(tmp_path, "x,y\n0.3,0.3\n0.5", "wp.csv")  # a hand-written file is not a recording
    assert one_line_error(read_waypoints, path) == f"{path}:3: 1 values, expected 2"


# ----------------------------------------------------------------------------- TUM conventions


def test_tum_planar_quaternion_convention(tmp_path):
    path = tmp_path / "gt.tum"
    write_tum(path, [0.0, 1.0, 2.0], [[0.5, 0.25, math.pi / 2], [0, 0, math.pi], [0, 0, 0.0]])
    rows = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    tx, ty, tz, qx, qy, qz, qw = map(float, rows[0][1:])
    assert (tx, ty, tz, qx, qy) == (0.5, 0.25, 0.0, 0.0, 0.0)
    assert qz == pytest.approx(math.sqrt(0.5), abs=2e-16) and qw == pytest.approx(math.sqrt(0.5), abs=2e-16)
    assert list(map(float, rows[1][6:])) == pytest.approx([1.0, 0.0], abs=1e-16)  # θ = π: qz = 1, qw = 0
    assert read_tum(path)[1][:, 2] == pytest.approx([math.pi / 2, math.pi, 0.0], abs=1e-15)


def test_tum_headings_wrap_to_minus_pi_pi(tmp_path):
    path = tmp_path / "gt.tum"
    theta = np.array([3.5, -3.5, np.pi, -np.pi, 2 * np.pi + 0.1, -7.0])
    write_tum(path, np.arange(6.0), np.column_stack([np.zeros(6), np.zeros(6), theta]))
    qw = np.array([float(line.split()[7]) for line in path.read_text().splitlines() if not line.startswith("#")])
    assert (qw >= 0).all()  # written in (−π, π]: the scalar part is never negative
    got = read_tum(path)[1][:, 2]
    assert got == pytest.approx([3.5 - 2 * np.pi, 2 * np.pi - 3.5, np.pi, np.pi, 0.1, 2 * np.pi - 7.0], abs=1e-14)
    assert (got > -np.pi).all() and (got <= np.pi).all()
    # Another tool's q and −q are the same rotation: qw < 0 reads the same heading.
    path.write_text("0 0 0 0 0 0 -0.8660254037844386 -0.5\n")  # −q of θ = 120°: 2 atan2 gives −240°
    assert read_tum(path)[1][0, 2] == pytest.approx(np.radians(120), abs=1e-12)


def test_tum_non_planar_quaternion_gives_its_yaw(tmp_path, caplog):
    yaw, pitch, roll = 0.7, 0.2, -0.3  # z-y-x Euler angles
    cy, sy, cp, sp, cr, sr = (f(a / 2) for a in (yaw, pitch, roll) for f in (math.cos, math.sin))
    qw, qx = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
    qy, qz = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
    path = tmp_path / "gt.tum"
    path.write_text(f"# from a 6-DoF tracker\n1.5 0.1 0.2 0.3 {qx!r} {qy!r} {qz!r} {qw!r}\n")
    with caplog.at_level(logging.WARNING, logger="floorloc.io.recordings"):
        t, poses = read_tum(path)
    assert t.tolist() == [1.5] and poses[0] == pytest.approx([0.1, 0.2, yaw], abs=1e-12)
    assert "non-planar" in caplog.text


# ----------------------------------------------------------------------------- writers


def test_writers_refuse_what_readers_refuse_and_leave_the_old_file(tmp_path):
    path = tmp_path / "frames.csv"
    write_frames(path, [0.0, 0.05], [[1.0], [2.0]], ["s1"])
    before = path.read_bytes()
    assert one_line_error(write_frames, path, [0.0, 0.05], [[1.0], [np.nan]], ["s1"]) == (
        f"{path}: cannot write: s1 at row 1 is nan, not a finite number"
    )
    assert one_line_error(write_frames, path, [0.0, 0.0], [[1.0], [2.0]], ["s1"]).endswith(
        "t not increasing at row 1 (0.0 after 0.0)"
    )
    assert one_line_error(write_frames, path, [0.0, 0.05], [[1.0, 2.0]], ["s1"]).endswith(
        "readings has shape (1, 2), expected (2, 1)"
    )
    assert one_line_error(write_frames, path, [0.0], [[1.0]], ["t"]).endswith("column 't' appears twice")
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames.csv"]  # no temporary files left behind
    assert one_line_error(write_tum, tmp_path / "no" / "gt.tum", [0.0], [[0, 0, 0]]).startswith(
        f"{tmp_path}/no/gt.tum: cannot write ("
    )
