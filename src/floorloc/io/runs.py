"""A simulated run's folder, written whole or not at all: ``frames.csv``, ``groundtruth.tum`` and ``controls.csv``
for one robot; for several, ``frames.csv`` and per robot ``groundtruth_<id>.tum``, ``controls_<id>.csv`` and
``mass_<id>.csv``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from floorloc.errors import RecordingError
from floorloc.io.files import write_tree
from floorloc.io.recordings import (
    CONTROLS_FILE,
    FRAMES_FILE,
    GROUNDTRUTH_FILE,
    controls_text,
    frames_text,
    mass_text,
    tum_text,
)

if TYPE_CHECKING:  # only a type: io never imports the simulator
    from floorloc.sim import Run
    from floorloc.sim.multi import MultiRun

#: The files ``write_run`` writes into a run's folder.
RUN_FILES = (FRAMES_FILE, GROUNDTRUTH_FILE, CONTROLS_FILE)


def write_run(run: Run, out_dir: str | os.PathLike) -> None:
    """Write ``RUN_FILES`` into out_dir.

    Nothing is written if anything fails: every file is formatted and checked first, then written with
    ``floorloc.io.files.write_tree`` (a new folder appears whole; in an existing one the three files are
    staged beside the old ones and only then renamed over them).
    """
    write_tree(out_dir, run_files(run, out_dir), RecordingError)


def run_files(run: Run, out_dir: str | os.PathLike = ".") -> dict[str, str]:
    """The texts ``write_run`` writes, by file name, after the recording writers' checks.

    out_dir only names the files in error messages.
    """
    out_dir = Path(out_dir)
    comment = f"floorloc simulated ground truth: {run.trajectory or 'trajectory'}, {len(run.t)} frames"
    if run.kidnap_time is not None:
        comment += f"\nkidnap_time = {float(run.kidnap_time)!r}"
    return {
        FRAMES_FILE: frames_text(
            out_dir / FRAMES_FILE, run.t, run.readings, run.sensor_ids, sample_times=getattr(run, "sample_times", None)
        ),
        GROUNDTRUTH_FILE: tum_text(out_dir / GROUNDTRUTH_FILE, run.t, run.truth, comment),
        CONTROLS_FILE: controls_text(out_dir / CONTROLS_FILE, run.t, run.controls),
    }


def robot_files(robot_id: str) -> tuple[str, str, str]:
    """A robot's files in a run of several: ``groundtruth_<id>.tum``, ``controls_<id>.csv``, ``mass_<id>.csv``."""
    return f"groundtruth_{robot_id}.tum", f"controls_{robot_id}.csv", f"mass_{robot_id}.csv"


def multi_run_names(robot_ids) -> tuple[str, ...]:
    """The files ``write_multi_run`` writes for robots of these ids."""
    return (FRAMES_FILE, *(name for i in robot_ids for name in robot_files(i)))


def write_multi_run(run: MultiRun, out_dir: str | os.PathLike) -> None:
    """Write ``multi_run_names`` into out_dir, all or nothing (as ``write_run``)."""
    write_tree(out_dir, multi_run_files(run, out_dir), RecordingError)


def multi_run_files(run: MultiRun, out_dir: str | os.PathLike = ".") -> dict[str, str]:
    """The texts ``write_multi_run`` writes, by file name; out_dir only names the files in error messages.
    A robot's files hold the frames it is on the floor (``RobotRun.present``)."""
    out_dir = Path(out_dir)
    files = {FRAMES_FILE: frames_text(out_dir / FRAMES_FILE, run.t, run.readings, run.sensor_ids)}
    for rid, r in run.robots.items():
        gt, controls, mass = robot_files(rid)
        comment = f"floorloc simulated ground truth of robot {rid}: {r.trajectory or 'trajectory'}, {len(run.t)} frames"
        if r.payload_times:
            comment += "\npayload_times = " + ",".join(repr(float(x)) for x in r.payload_times)
        k = r.present  # the frames it is on the floor: a robot put down late or lifted off early has fewer
        files[gt] = tum_text(out_dir / gt, run.t[k], r.truth[k], comment)
        files[controls] = controls_text(out_dir / controls, run.t[k], r.controls[k])
        files[mass] = mass_text(out_dir / mass, run.t[k], r.mass[k])
    return files
