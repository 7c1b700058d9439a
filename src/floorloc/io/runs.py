"""A simulated run's folder: ``frames.csv``, ``groundtruth.tum`` and ``controls.csv``, written whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from floorloc.errors import RecordingError
from floorloc.io.files import write_tree
from floorloc.io.recordings import CONTROLS_FILE, FRAMES_FILE, GROUNDTRUTH_FILE, controls_text, frames_text, tum_text

if TYPE_CHECKING:  # only a type: io never imports the simulator
    from floorloc.sim import Run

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
