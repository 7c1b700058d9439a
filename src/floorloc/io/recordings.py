"""Recordings on disk: sensor frames, poses (TUM), robot commands and waypoint lists.  SI units throughout.

``frames.csv``
    Header ``t,<sensor ids in config order>[,<extra columns>]``, one row per frame: t [s], then each
    sensor's reading [N for load cells, Pa for stress sensors], then any extra columns the recorder adds
    (raw counts, a frame status: numbers, named by the reader's ``extra_columns``).  Optionally every
    sensor's *sample time* ``t_<id>`` [s, the clock of t]: when that sensor's value was converted (an HX711's
    conversion end; ``SAMPLE_PREFIX``), each at or before its frame's t; all sensors' or none.
``groundtruth.tum`` and estimates
    The TUM trajectory format that evo and the TUM RGB-D tools read: ``timestamp tx ty tz qx qy qz qw``
    separated by spaces, ``#`` comment lines allowed.  A planar pose (x, y, θ) is written with
    tz = qx = qy = 0, qz = sin(θ/2), qw = cos(θ/2), θ wrapped to (−π, π] so that qw ≥ 0.  Reading gives
    θ = 2·atan2(qz, qw) wrapped to (−π, π]; a non-planar quaternion (qx or qy non-zero) gives its yaw,
    atan2(2(qw qz + qx qy), qw² + qx² − qy² − qz²), with a logged warning; tz is ignored.  A quaternion
    whose norm is off 1 by more than 1e-3 is normalized with a logged warning; a zero or non-finite one is
    an error.
``controls.csv``
    Header ``t,v,omega`` [s, m/s, rad/s].  Row k's (v, ω) is the command that drove the motion from frame
    k−1 to frame k, as in the paper's eq 18: x_k = x_{k−1} + (v_k cos θ_{k−1} + η_x) Δt.  Row 0's
    command is unused (the simulator writes (0, 0): the robot starts at rest).
``waypoints.csv``
    Header ``x,y`` [m], one waypoint a row, driven in order.
``mass_<id>.csv`` and ``<id>.mass.csv``
    A robot's total mass over time: header ``t,mass`` [s, kg] (the truth), or ``t,mass,std`` [s, kg, kg]
    (an estimate and its standard deviation).

Readers validate strictly and raise ``RecordingError`` with one line naming the file, the line and what is
wrong (``run/frames.csv:14: column 's3': not a number ('abc')``), quoting at most 80 characters of a bad
value (``errors.quote``).  A file that is not text (a device, binary content) is refused at once
(``floorloc.io.files.read_text``).  A UTF-8 byte-order mark (Excel's "CSV UTF-8") is skipped, and so are blank
lines.  A number is ASCII decimal or scientific notation (``-12``, ``0.5``, ``1e-3``; ``inf`` and ``nan`` read,
then are refused as not finite): ``1_000`` and other digits (Arabic-Indic, full-width), which Python's
``float`` takes, are refused.  A last line cut short by a power loss (no trailing newline, and fewer fields or
an unfinished number) is dropped with a logged warning: a recording stopped mid-write still reads.  Times
must increase strictly and be physical: at most ``MAX_TIME`` s from 0 (seconds since the Unix epoch or since a
run's start; 1e308 or a clock in ns is refused), so no interval between frames can overflow a filter.

Writers check what the readers check, format the whole file in memory and write it with
``floorloc.io.files.write_text``: atomically into place (a reader never sees a partial file, and a failed
write leaves what was there), through a symbolic link, or streamed to a FIFO or ``/dev/stdout``.  Numbers
are written as ``repr`` of a Python float (the shortest string that reads back to the same double), so a
round trip is bit-exact.  Every TUM line, in a file or appended live, is made by ``tum_line``/``tum_lines``.

One module of about 630 lines: the five formats share one strict CSV reader (``_read_csv``, ``_numbers``)
and its file:line messages; a module per format would each import them from a fifth.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from floorloc.errors import RecordingError, quote
from floorloc.io import files
from floorloc.io.files import write_text
from floorloc.robot import wrap_angle

log = logging.getLogger(__name__)

FRAMES_FILE = "frames.csv"
GROUNDTRUTH_FILE = "groundtruth.tum"
CONTROLS_FILE = "controls.csv"
CONTROLS_HEADER = ("t", "v", "omega")
WAYPOINTS_HEADER = ("x", "y")
MASS_HEADER = ("t", "mass")
MASS_STD_HEADER = ("t", "mass", "std")
#: Largest | |q| - 1 | read_tum takes silently; evo and the TUM tools write unit quaternions to ~1e-9.
QUATERNION_NORM_TOL = 1e-3
#: A sensor's sample-time column is this prefix + its id.
SAMPLE_PREFIX = "t_"
#: Earliest a sample time may be before its frame [s]: an HX711 age is at most 65.535 s (docs/protocol.md).
MAX_SAMPLE_AGE = 65.536
#: Latest a sample time may be after its frame [s]: the rounding of times written to the µs.
SAMPLE_SLACK = 1e-6
#: Largest |x|, |y| [m] a trajectory may hold: a kilometre is beyond any hall; 1e308 would overflow the errors.
MAX_POSITION = 1e3
#: Largest |t| [s] a recording may hold: the Unix epoch's seconds reach it in the year 2286; a time in ms or ns
#: since the epoch (1.7e12, 1.7e18) is beyond it, and two times within it never overflow an interval's powers.
MAX_TIME = 1e10
#: A number as a recording holds it: ASCII decimal or scientific notation, or the words inf and nan.
NUMBER = re.compile(r"[ \t]*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|inf|infinity|nan)[ \t]*", re.I)
#: What separates a TUM line's numbers: ASCII spaces and tabs (a no-break space is part of a number, and refused).
_TUM_FIELDS = re.compile(r"[ \t]+")
#: The characters a row of numbers may hold (checked first, as a whole row; a row with others is checked cell by
#: cell to name the bad one).
_ROW_CHARS = re.compile(r"[0-9eE+\-. \t,infatyINFATY]*")


@dataclass(frozen=True)
class Frames:
    """Sensor frames.  t (T,) [s]; readings (T, S) [N or Pa] in the order of ``sensor_ids``;
    extra: each extra column present in the file, name -> (T,); sample_times (T, S) [s, t's clock]: when
    each sensor's value was converted, or None (a recording without ``t_<id>`` columns)."""

    t: np.ndarray
    readings: np.ndarray
    sensor_ids: tuple[str, ...]
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    sample_times: np.ndarray | None = None


# ----------------------------------------------------------------------------- frames


def write_frames(
    path: str | os.PathLike,
    t: np.ndarray,
    readings: np.ndarray,
    sensor_ids: Sequence[str],
    extra: Mapping[str, np.ndarray] | None = None,
    sample_times: np.ndarray | None = None,
) -> None:
    """Write ``frames.csv``.  t (T,) [s] strictly increasing; readings (T, S) [N or Pa], finite;
    sensor_ids (S,); extra: columns written after the sensors, name -> (T,) (integer arrays as integers);
    sample_times (T, S) [s]: each sensor's sample time, written as ``t_<id>`` after the sensors, or None."""
    write_text(path, frames_text(path, t, readings, sensor_ids, extra, sample_times), RecordingError)


def frames_text(path, t, readings, sensor_ids, extra=None, sample_times=None) -> str:
    """The text ``write_frames`` writes, after the same checks (``path`` only names the file in errors)."""
    src = str(path)
    t = _times(src, t)
    readings = _matrix(src, "readings", readings, len(t), len(sensor_ids))
    ids = [str(s) for s in sensor_ids]
    extra = dict(extra or {})
    times = []
    if sample_times is not None:
        st = _matrix(src, "sample_times", sample_times, len(t), len(ids))
        _check_finite(src, "sample_times", st.ravel())
        late = np.argwhere(st > t[:, None] + SAMPLE_SLACK)
        if late.size:
            r, c = late[0]
            raise RecordingError(f"{src}: cannot write: sensor {ids[c]!r}'s sample time at row {r} is after its frame")
        times = [f"{SAMPLE_PREFIX}{i}" for i in ids]
        extra = {**dict(zip(times, st.T)), **extra}
    names = ["t", *ids, *extra]
    _check_names(src, names)
    columns = [t, *readings.T]
    for name, values in extra.items():
        col = np.asarray(values)
        if col.shape != t.shape:
            raise RecordingError(
                f"{src}: cannot write: extra column {name!r} has shape {col.shape}, expected {t.shape}"
            )
        columns.append(col)
    for name, col in zip(names[1:], columns[1:]):
        _check_finite(src, name, col)
    return _csv_text(names, columns)


def read_frames(
    path: str | os.PathLike, sensor_ids: Sequence[str] | None = None, extra_columns: Sequence[str] = ()
) -> Frames:
    """Read ``frames.csv`` -> Frames.

    sensor_ids: the config's sensors.  The header must name exactly these (in any order; the columns are
    returned in this order); a missing or unexpected one is an error naming it.  Without it every column
    after ``t`` that is not an extra column is a sensor, in file order.
    extra_columns: names of extra columns the caller knows (raw counts, a frame status); each one present
    is returned in ``Frames.extra``, the others need not be there.  Any other column is an error.
    Sample-time columns (``t_<id>``, a sensor's id after the prefix, and no sensor of that name) are every
    sensor's or none, each at most MAX_SAMPLE_AGE before its frame's t and not after it: ``Frames.sample_times``.
    """
    src = str(path)
    header, rows, lines = _read_csv(path, tolerate_truncation=True)
    if not header or header[0] != "t":
        raise RecordingError(f"{src}:1: first column must be 't' (got {quote(header[0])})")
    known_extra = set(extra_columns)
    named = [n for n in header[1:] if n not in known_extra]
    cut = len(SAMPLE_PREFIX)
    if sensor_ids is not None:  # t_<x> that is not a sensor of the config: a sample time (of x, or of nothing)
        config_ids = {str(s) for s in sensor_ids}
        time_cols = {n: n[cut:] for n in named if n.startswith(SAMPLE_PREFIX) and n not in config_ids}
    else:  # no config: t_<x> is a sample time when x is a column too
        time_cols = {n: n[cut:] for n in named if n.startswith(SAMPLE_PREFIX) and n[cut:] in named}
    file_sensors = [n for n in named if n not in time_cols]
    if sensor_ids is not None:
        want = [str(s) for s in sensor_ids]
        missing = [s for s in want if s not in file_sensors]
        unexpected = [s for s in file_sensors if s not in want]
        if missing or unexpected:
            what = "; ".join(
                part
                for part in (
                    f"missing {_quoted(missing)}" if missing else "",
                    f"not in the config: {_quoted(unexpected)}" if unexpected else "",
                )
                if part
            )
            raise RecordingError(
                f"{src}:1: header names sensors {_id_list(file_sensors)}, the config has {_id_list(want)} ({what})"
            )
        order = want
    else:
        if not file_sensors:
            raise RecordingError(f"{src}:1: no sensor columns after 't'")
        order = file_sensors
    _check_time_columns(src, time_cols, order)
    col = {name: i for i, name in enumerate(header)}
    data = _numbers(src, header, rows, lines)
    t = data[:, 0].copy()
    _check_increasing(src, "t", t, lines)
    readings = np.ascontiguousarray(data[:, [col[s] for s in order]])
    extra = {name: data[:, col[name]].copy() for name in header if name in known_extra}
    sample_times = None
    if time_cols:
        sample_times = np.ascontiguousarray(data[:, [col[SAMPLE_PREFIX + s] for s in order]])
        _check_sample_times(src, t, sample_times, order, lines)
    return Frames(t, readings, tuple(order), extra, sample_times)


def _check_time_columns(src, time_cols: dict[str, str], sensors: list[str]) -> None:
    """Sample-time columns name sensors of the file, and every one of them or none."""
    if not time_cols:
        return
    stray = [c for c, sid in time_cols.items() if sid not in sensors]
    if stray:
        raise RecordingError(
            f"{src}:1: column {quote(stray[0])} is the sample time of no sensor (the sensors are {_id_list(sensors)})"
        )
    lacking = [s for s in sensors if SAMPLE_PREFIX + s not in time_cols]
    if lacking:
        raise RecordingError(
            f"{src}:1: sample-time columns for some sensors but not for {_id_list(lacking)}: "
            f"give every sensor's '{SAMPLE_PREFIX}<id>' column or none"
        )


def _check_sample_times(src, t, sample_times, sensors, lines) -> None:
    """Each sample time at or before its frame's t and at most MAX_SAMPLE_AGE before it."""
    age = t[:, None] - sample_times
    bad = np.argwhere((age < -SAMPLE_SLACK) | (age > MAX_SAMPLE_AGE))
    if bad.size:
        r, c = bad[0]
        name = quote(SAMPLE_PREFIX + sensors[c])
        what = "after its frame's t" if age[r, c] < 0 else f"more than {MAX_SAMPLE_AGE:g} s before its frame's t"
        raise RecordingError(
            f"{src}:{lines[r]}: column {name}: sample time {float(sample_times[r, c])!r} is {what} ({float(t[r])!r})"
        )


# ----------------------------------------------------------------------------- TUM


def write_tum(path: str | os.PathLike, t: np.ndarray, poses: np.ndarray, header_comment: str | None = None) -> None:
    """Write planar poses in TUM format.  t (T,) [s] strictly increasing; poses (T, 3) [m, m, rad].

    header_comment: text written first as ``#`` comment lines (one per line of the text).
    """
    write_text(path, tum_text(path, t, poses, header_comment), RecordingError)


#: The column line every TUM file floorloc writes starts with.
TUM_HEADER = "# timestamp tx ty tz qx qy qz qw\n"


def tum_text(path, t, poses, header_comment=None) -> str:
    """The text ``write_tum`` writes, after the same checks."""
    src = str(path)
    t = _times(src, t)
    poses = _matrix(src, "poses", poses, len(t), 3)
    for j, name in enumerate(("x", "y", "theta")):
        _check_finite(src, name, poses[:, j])
    out = []
    if header_comment:
        out += [f"# {line}".rstrip() + "\n" for line in header_comment.splitlines()]
    out.append(TUM_HEADER)
    out += tum_lines(t, poses)
    return "".join(out)


def tum_line(t: float, pose) -> str:
    """One planar pose as a TUM line, newline included: t [s], pose (3,) [m, m, rad].

    The one formatter of TUM poses (files, live appends): θ wrapped to (−π, π] so that qw ≥ 0, each
    number ``repr`` of a Python float (never numpy's ``np.float64(...)``).
    """
    return tum_lines(np.array([t], dtype=float), np.asarray(pose, dtype=float).reshape(1, 3))[0]


def tum_lines(t: np.ndarray, poses: np.ndarray) -> list[str]:
    """TUM lines (newlines included) for t (T,) [s] and poses (T, 3) [m, m, rad], as ``tum_line`` makes them."""
    t = np.asarray(t, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    half = wrap_angle(poses[:, 2]) / 2
    zero = np.zeros_like(t)
    rows = np.column_stack([t, poses[:, 0], poses[:, 1], zero, zero, zero, np.sin(half), np.cos(half)]).tolist()
    return [" ".join(map(repr, row)) + "\n" for row in rows]  # tolist() gives Python floats


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory -> (t (T,) [s], poses (T, 3) [m, m, rad]), θ in (−π, π].

    θ = 2·atan2(qz, qw) for a planar quaternion (qx = qy = 0); otherwise the quaternion's yaw
    (rotation about z, in the z-y-x convention), with a warning.  tz is ignored.
    A quaternion whose norm is off 1 by more than ``QUATERNION_NORM_TOL`` (a hand-edited or
    low-precision file) is normalized with a logged warning naming its line; a zero one (no
    orientation) or one with a NaN or infinite component is a RecordingError naming the file and line.
    """
    src = str(path)
    lines, complete = _read_lines(path, "a TUM trajectory")
    rows, numbers = [], []
    content = [(i, line) for i, line in enumerate(lines, start=1) if line.strip() and not line.lstrip().startswith("#")]
    names = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
    for pos, (lineno, line) in enumerate(content):
        fields = line.strip(" \t").split() if line.isascii() else _TUM_FIELDS.split(line.strip(" \t"))
        last_cut = pos == len(content) - 1 and not complete
        if len(fields) != len(names):
            if last_cut and len(fields) < len(names):
                _warn_truncated(src, lineno)
                continue
            raise RecordingError(f"{src}:{lineno}: {len(fields)} values, expected {len(names)} ({' '.join(names)})")
        values = _parse_row(src, lineno, names, fields, last_cut)
        if values is None:
            continue
        rows.append(lineno)
        numbers.append(values)
    data = np.array(numbers, dtype=float).reshape(-1, len(names))
    _check_all_finite(src, names, data, rows)
    t = data[:, 0].copy()
    _check_increasing(src, "timestamp", t, rows)
    far = np.flatnonzero(np.abs(data[:, 1:3]).max(axis=1, initial=0.0) > MAX_POSITION)
    if far.size:  # a position no floor has: the errors computed from it would overflow
        i = int(far[0])
        raise RecordingError(f"{src}:{rows[i]}: position ({data[i, 1]:.3g}, {data[i, 2]:.3g}) m is not on any floor")
    q = data[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm == 0):
        i = int(np.flatnonzero(norm == 0)[0])
        raise RecordingError(f"{src}:{rows[i]}: zero quaternion")
    off = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOL)
    if off.size:
        i = int(off[0])
        more = f" (and {off.size - 1} more lines)" if off.size > 1 else ""
        log.warning("%s:%d: quaternion of norm %.6g, not 1%s: normalized", src, rows[i], norm[i], more)
    qx, qy, qz, qw = (q / norm[:, None]).T
    planar = (qx == 0) & (qy == 0)
    theta = 2 * np.arctan2(qz, qw)
    if not planar.all():
        i = int(np.flatnonzero(~planar)[0])
        log.warning("%s:%d: non-planar orientation (qx, qy not 0): taking its yaw", src, rows[i])
        yaw = np.arctan2(2 * (qw * qz + qx * qy), qw**2 + qx**2 - qy**2 - qz**2)
        theta = np.where(planar, theta, yaw)
    poses = np.column_stack([data[:, 1], data[:, 2], wrap_angle(theta)])
    return t, poses


# ----------------------------------------------------------------------------- controls


def write_controls(path: str | os.PathLike, t: np.ndarray, controls: np.ndarray) -> None:
    """Write ``controls.csv``.  t (T,) [s]; controls (T, 2) [m/s, rad/s], row k drove frame k−1 to k."""
    write_text(path, controls_text(path, t, controls), RecordingError)


def controls_text(path, t, controls) -> str:
    """The text ``write_controls`` writes, after the same checks."""
    src = str(path)
    t = _times(src, t)
    controls = _matrix(src, "controls", controls, len(t), 2)
    _check_finite(src, "v", controls[:, 0])
    _check_finite(src, "omega", controls[:, 1])
    return _csv_text(list(CONTROLS_HEADER), [t, controls[:, 0], controls[:, 1]])


def read_controls(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read ``controls.csv`` -> (t (T,) [s], controls (T, 2) [m/s, rad/s])."""
    src = str(path)
    header, rows, lines = _read_csv(path, tolerate_truncation=True)
    if tuple(header) != CONTROLS_HEADER:
        raise RecordingError(f"{src}:1: header must be {','.join(CONTROLS_HEADER)!r} (got {quote(','.join(header))})")
    data = _numbers(src, header, rows, lines)
    t = data[:, 0].copy()
    _check_increasing(src, "t", t, lines)
    return t, np.ascontiguousarray(data[:, 1:])


# ----------------------------------------------------------------------------- mass


def write_mass(path: str | os.PathLike, t: np.ndarray, mass: np.ndarray, std: np.ndarray | None = None) -> None:
    """Write a robot's mass over time: t (T,) [s]; mass (T,) [kg], its total; std (T,) [kg] for an estimate."""
    write_text(path, mass_text(path, t, mass, std), RecordingError)


def mass_text(path, t, mass, std=None) -> str:
    """The text ``write_mass`` writes (header ``t,mass`` or ``t,mass,std``), after the same checks."""
    src = str(path)
    t = _times(src, t)
    columns = [t, _matrix(src, "mass", np.reshape(mass, (-1, 1)), len(t), 1)[:, 0]]
    if std is not None:
        columns.append(_matrix(src, "std", np.reshape(std, (-1, 1)), len(t), 1)[:, 0])
    names = list(MASS_HEADER if std is None else MASS_STD_HEADER)
    for name, col in zip(names[1:], columns[1:]):
        _check_finite(src, name, col)
    return _csv_text(names, columns)


def read_mass(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read a mass file (header ``t,mass`` or ``t,mass,std``) -> (t (T,) [s], mass (T,) [kg], std (T,) or None)."""
    src = str(path)
    header, rows, lines = _read_csv(path, tolerate_truncation=True)
    if tuple(header) not in (MASS_HEADER, MASS_STD_HEADER):
        want = f"{','.join(MASS_HEADER)!r} or {','.join(MASS_STD_HEADER)!r}"
        raise RecordingError(f"{src}:1: header must be {want} (got {quote(','.join(header))})")
    data = _numbers(src, header, rows, lines)
    t = data[:, 0].copy()
    _check_increasing(src, "t", t, lines)
    return t, data[:, 1].copy(), data[:, 2].copy() if data.shape[1] == 3 else None


# ----------------------------------------------------------------------------- waypoints


def read_waypoints(path: str | os.PathLike) -> np.ndarray:
    """Read a waypoint list (header ``x,y``) -> (N, 2) [m], N >= 2, in file order."""
    src = str(path)
    header, rows, lines = _read_csv(path, tolerate_truncation=False)
    if tuple(header) != WAYPOINTS_HEADER:
        raise RecordingError(f"{src}:1: header must be {','.join(WAYPOINTS_HEADER)!r} (got {quote(','.join(header))})")
    data = _numbers(src, header, rows, lines)
    if len(data) < 2:
        raise RecordingError(f"{src}: needs at least two waypoints (got {len(data)})")
    return data


def write_waypoints(path: str | os.PathLike, waypoints: np.ndarray) -> None:
    """Write a waypoint list (N, 2) [m]."""
    src = str(path)
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[1] != 2:
        raise RecordingError(f"{src}: cannot write: waypoints has shape {w.shape}, expected (N, 2)")
    for j, name in enumerate(WAYPOINTS_HEADER):
        _check_finite(src, name, w[:, j])
    write_text(path, _csv_text(list(WAYPOINTS_HEADER), [w[:, 0], w[:, 1]]), RecordingError)


# ----------------------------------------------------------------------------- helpers


def read_text(path, error=RecordingError, what: str = "a file") -> str:
    """A UTF-8 text input's contents (``floorloc.io.files.read_text``: a device or binary content is refused at
    once); ``error`` (a FloorlocError class) with one line naming the file otherwise."""
    return files.read_text(path, error, what)


def _read_lines(path, what: str) -> tuple[list[str], bool]:
    """The file's lines (without line ends) and whether its last line was complete (ended by a newline);
    what: what the file should be, for the message when it is not text (``a CSV file``)."""
    text = read_text(path, what=what)
    complete = text.endswith("\n")
    lines = text.split("\n")
    if complete:
        lines.pop()
    return [line.rstrip("\r") for line in lines], complete


def _read_csv(path, tolerate_truncation: bool) -> tuple[list[str], list[list[str]], list[int]]:
    """Header names, the data rows' fields and their line numbers; drops a truncated last line."""
    src = str(path)
    lines, complete = _read_lines(path, "a CSV file")
    numbered = [(i, line) for i, line in enumerate(lines, start=1) if line.strip()]
    if not numbered:
        raise RecordingError(f"{src}: empty file, expected a header line")
    head_no, head = numbered[0]
    header = [name.strip() for name in head.split(",")]
    for i, name in enumerate(header, start=1):
        if not name:
            raise RecordingError(f"{src}:{head_no}: column {i} has no name")
    seen = set()
    for name in header:
        if name in seen:
            raise RecordingError(f"{src}:{head_no}: column {quote(name)} appears twice")
        seen.add(name)
    rows, linenos = [], []
    body = numbered[1:]
    for pos, (lineno, line) in enumerate(body):
        fields = line.split(",")
        last_cut = tolerate_truncation and pos == len(body) - 1 and not complete
        if len(fields) != len(header):
            if last_cut and len(fields) < len(header):
                _warn_truncated(src, lineno)
                continue
            raise RecordingError(f"{src}:{lineno}: {len(fields)} values, expected {len(header)}")
        if last_cut and not _is_number(fields[-1]):
            _warn_truncated(src, lineno)
            continue
        rows.append(fields)
        linenos.append(lineno)
    return header, rows, linenos


def _numbers(src, header, rows, lines) -> np.ndarray:
    """rows of strings -> (N, C) floats; one line naming the first bad cell, non-finite ones included."""
    out = np.empty((len(rows), len(header)))
    row_chars = _ROW_CHARS.fullmatch
    for r, (fields, lineno) in enumerate(zip(rows, lines)):
        try:
            if not row_chars(",".join(fields)):  # a character no number has: name the cell
                raise ValueError
            out[r] = [float(f) for f in fields]
        except ValueError:
            out[r] = _parse_row(src, lineno, header, fields, False)  # raises naming the column
    _check_all_finite(src, header, out, lines)
    return out


def _parse_row(src, lineno, names, fields, last_cut):
    """Fields -> floats, or None for a truncated last line; RecordingError naming a bad column."""
    values = []
    for j, (name, text) in enumerate(zip(names, fields)):
        if _is_number(text):
            values.append(float(text))
            continue
        if last_cut and j == len(fields) - 1:
            _warn_truncated(src, lineno)
            return None
        digits = " (ASCII decimal or scientific notation: 1000, 0.5, 1e-3)" if _looks_numeric(text) else ""
        raise RecordingError(f"{src}:{lineno}: column {quote(name)}: not a number ({quote(text.strip())}){digits}")
    return values


def _is_number(text: str) -> bool:
    """Whether ``text`` is a number as a recording writes one (``NUMBER``): not ``1_000``, not other digits."""
    return NUMBER.fullmatch(text) is not None


def _looks_numeric(text: str) -> bool:
    """Whether Python's float reads ``text``, though a recording does not (digit separators, other digits)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_all_finite(src, names, data, lines) -> None:
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        what = "NaN" if np.isnan(data[r, c]) else "infinite value"
        raise RecordingError(f"{src}:{lines[r]}: {what} in column {quote(names[c])}")


def _check_increasing(src, name, t, lines) -> None:
    """Times that are physical (``MAX_TIME``) and strictly increasing, else one line naming the line and column."""
    far = np.flatnonzero(np.abs(t) > MAX_TIME)
    if far.size:  # checked first: the interval between two such times may overflow
        i = int(far[0])
        raise RecordingError(
            f"{src}:{lines[i]}: column {quote(name)}: {float(t[i])!r} s is not a physical time "
            f"(at most {MAX_TIME:g} s from 0: seconds since the Unix epoch or since the run's start)"
        )
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(f"{src}:{lines[i]}: {name} not increasing ({float(t[i])!r} after {float(t[i - 1])!r})")


def _warn_truncated(src, lineno) -> None:
    log.warning("%s:%d: last line cut short (no newline at the end of the file): dropped", src, lineno)


def _times(src, t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise RecordingError(f"{src}: cannot write: t has shape {t.shape}, expected (T,)")
    _check_finite(src, "t", t)
    far = np.flatnonzero(np.abs(t) > MAX_TIME)
    if far.size:
        i = int(far[0])
        raise RecordingError(f"{src}: cannot write: t at row {i} is {float(t[i])!r} s, more than {MAX_TIME:g} s from 0")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(
            f"{src}: cannot write: t not increasing at row {i} ({float(t[i])!r} after {float(t[i - 1])!r})"
        )
    return t


def _matrix(src, name, values, rows, cols) -> np.ndarray:
    m = np.asarray(values, dtype=float)
    if m.shape != (rows, cols):
        raise RecordingError(f"{src}: cannot write: {name} has shape {m.shape}, expected ({rows}, {cols})")
    return m


def _check_finite(src, name, values) -> None:
    v = np.asarray(values)
    if v.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            i = int(bad[0])
            raise RecordingError(f"{src}: cannot write: {name} at row {i} is {float(v[i])!r}, not a finite number")


def _check_names(src, names) -> None:
    seen = set()
    for name in names:
        if not name or name != name.strip() or any(c in name for c in ",\n\r\"'"):
            raise RecordingError(f"{src}: cannot write: column name {name!r} (empty, or has a comma, quote or spaces)")
        if name in seen:
            raise RecordingError(f"{src}: cannot write: column {name!r} appears twice")
        seen.add(name)


def _csv_text(names: list[str], columns: list[np.ndarray]) -> str:
    cols = [c.tolist() if np.asarray(c).dtype.kind in "iu" else np.asarray(c, dtype=float).tolist() for c in columns]
    body = [",".join(map(repr, row)) for row in zip(*cols)]
    return "\n".join([",".join(names), *body]) + "\n"


def _quoted(names: list[str]) -> str:
    """The names quoted, each cut by ``errors.quote``: 'a', 'b'; a long list shows its first four and its length."""
    shown = ", ".join(quote(n) for n in names[:4])
    return shown if len(names) <= 4 else f"{shown}, … ({len(names):,} in all)"


def _id_list(ids: Sequence[str]) -> str:
    """'s1, s2, s3' or, for long lists, 's1..s9' (the ends and the count)."""
    ids = list(ids)
    if not ids:
        return "none"
    if len(ids) <= 4:
        return ", ".join(quote(i, fmt=str) for i in ids)
    return f"{quote(ids[0], fmt=str)}..{quote(ids[-1], fmt=str)} ({len(ids)})"
