"""Files floorloc reads and writes: recordings (frames CSV, TUM poses, controls CSV, waypoints)."""

from floorloc.io.recordings import (
    CONTROLS_FILE,
    FRAMES_FILE,
    GROUNDTRUTH_FILE,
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

__all__ = [
    "CONTROLS_FILE",
    "FRAMES_FILE",
    "GROUNDTRUTH_FILE",
    "Frames",
    "RecordingError",
    "read_controls",
    "read_frames",
    "read_tum",
    "read_waypoints",
    "write_controls",
    "write_frames",
    "write_tum",
    "write_waypoints",
]
