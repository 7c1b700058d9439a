"""What the page is sent: the scene (JSON text, once per connection) and one binary message per frame.

A frame message is ``[u32 L][L bytes of JSON header][0-3 bytes padding][float32 (M, 3) particles]``, little
endian, the particles (x [m], y [m], theta [rad]) starting on a 4-byte boundary so the page reads them as a
``Float32Array`` without a copy.  M <= ``VIEW_PARTICLES``: a browser draws a few thousand dots smoothly, and
10^4 particles as JSON would cost ~5 ms to encode and ~300 kB a frame; float32 costs 12 bytes a particle.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

from floorloc.floor import Floor
from floorloc.robot import GRAVITY

#: Most particles sent per frame (a strided subsample of the filter's cloud).
VIEW_PARTICLES = 2000

_HEADER = struct.Struct("<I")


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (K, 2) of points (N, 2), counter-clockwise (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) <= 2:
        return np.array(pts)

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 0:
                    break
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(reversed(pts)))


def scene(floor: Floor, title: str = "", duration: float | None = None, t0: float = 0.0) -> dict:
    """The floor as the page draws it (sent once per connection, as JSON).

    extent [m]; panel (Lx, Ly) [m] and panels (nx, ny): seams at every multiple of the panel's size; supports
    (K, 2) [m]; sensors: id, kind, unit, x, y [m], full (the reading [N or Pa] a bar fills to: twice a load cell's
    share of the robot's weight, 300 noise sigmas of a stress sensor); robot: wheels
    (W, 2) [m] in the body frame and their hull (the footprint drawn); duration [s] of a replay (None live), t0 [s]
    its first frame's time (a seek's offsets count from it).
    """
    cfg = floor.cfg
    lx, ly = cfg.plate.size
    nx, ny = cfg.floor.panels if cfg.floor is not None else (1, 1)
    robot = floor.robot if cfg.robot is not None else None
    n_cells = max(1, len(floor.load_cells))
    weight = robot.weight if robot is not None else 1.0
    sensors = []
    for s in cfg.sensors:
        full = 2.0 * weight / n_cells if s.kind == "load_cell" else 300.0 * s.noise_std
        sensors.append(
            {"id": s.id, "kind": s.kind, "unit": s.unit, "x": s.position[0], "y": s.position[1], "full": full}
        )
    return {
        "type": "scene",
        "title": title or cfg.name or "floor",
        "extent": list(cfg.extent),
        "panel": [lx, ly],
        "panels": [nx, ny],
        "supports": [list(s.position) for s in cfg.supports],
        "sensors": sensors,
        "robot": None
        if robot is None
        else {"wheels": robot.wheels.tolist(), "footprint": _hull(robot.wheels).tolist(), "weight": weight},
        "duration": duration,
        "t0": float(t0),
    }


@dataclass
class Status:
    """The status panel's counters (what is not per-frame physics).

    rate [Hz] of published frames; dropped: frames the reader lost (live) or the page's queue dropped; skipped:
    frames the filter did not keep up with; faults: the reader's fault counters by name; relocalizations so far;
    mode: "replay", "live", "paused", ...; extra: anything else shown as it is (e.g. controls mode).
    """

    rate: float = 0.0
    dropped: int = 0
    skipped: int = 0
    faults: dict = field(default_factory=dict)
    relocalizations: int = 0
    mode: str = "replay"
    extra: dict = field(default_factory=dict)


def _num(v) -> float | None:
    """A JSON number, None for NaN or infinity (JSON has neither)."""
    v = float(v)
    return v if math.isfinite(v) else None


def frame_header(
    k: int,
    t: float,
    pose: np.ndarray,
    cov: np.ndarray,
    readings: np.ndarray,
    ess: float,
    chi2: float,
    relocalized: bool,
    status: Status,
    mass: float | None = None,
    truth: np.ndarray | None = None,
    n_particles: int = 0,
    reset: bool = False,
) -> dict:
    """The JSON header of frame k at t [s]: pose (3,) [m, m, rad], cov (3, 3) of it, readings (S,) [N or Pa],
    ess, best chi2, the relocalization flag, the status, estimated mass [kg], truth (3,) or None; reset: the page
    clears its trail (after a seek or a board restart)."""
    c = np.asarray(cov, dtype=float)
    return {
        "type": "frame",
        "k": int(k),
        "t": float(t),
        "pose": [float(pose[0]), float(pose[1]), float(pose[2])],
        "cov": [_num(c[0, 0]), _num(c[0, 1]), _num(c[1, 1]), _num(c[2, 2])],
        "readings": [_num(v) for v in readings],
        "ess": _num(ess),
        "chi2": _num(chi2),
        "relocalized": bool(relocalized),
        "mass": None if mass is None else _num(mass),
        "truth": None if truth is None else [float(truth[0]), float(truth[1]), float(truth[2])],
        "n": int(n_particles),
        "reset": bool(reset),
        "status": {
            "rate": round(float(status.rate), 2),
            "dropped": int(status.dropped),
            "skipped": int(status.skipped),
            "faults": status.faults,
            "relocalizations": int(status.relocalizations),
            "mode": status.mode,
            **status.extra,
        },
    }


def subsample(particles: np.ndarray | None, m: int = VIEW_PARTICLES) -> np.ndarray:
    """At most m rows of particles (N, D) as float32 (M, 3) [m, m, rad]: every (N / m)-th, so the cloud's shape
    is kept without a random draw (after resampling every particle weighs the same)."""
    if particles is None or len(particles) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    n = len(particles)
    if n > m:
        idx = (np.arange(m) * (n / m)).astype(np.intp)
        particles = particles[idx]
    return np.ascontiguousarray(particles[:, :3], dtype=np.float32)


def frame_message(header: dict, particles: np.ndarray | None, m: int = VIEW_PARTICLES) -> bytes:
    """The binary frame message (module docstring) of header and particles (N, D) subsampled to m."""
    text = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    pad = b"\0" * (-(_HEADER.size + len(text)) % 4)
    return b"".join((_HEADER.pack(len(text)), text, pad, subsample(particles, m).tobytes()))


def decode_frame(message: bytes) -> tuple[dict, np.ndarray]:
    """The inverse of ``frame_message``: (header, particles float32 (M, 3)); what the page does, for tests."""
    (n,) = _HEADER.unpack_from(message, 0)
    header = json.loads(message[_HEADER.size : _HEADER.size + n])
    start = _HEADER.size + n + (-(_HEADER.size + n) % 4)
    return header, np.frombuffer(message, dtype=np.float32, offset=start).reshape(-1, 3)


def estimated_mass(floor: Floor, readings: np.ndarray) -> float | None:
    """The load cells' total / g [kg] when it is the load on the floor (every support a load cell), else None."""
    if not floor.statics_exact or not len(floor.load_cells):
        return None
    return float(np.asarray(readings, dtype=float)[floor.load_cells].sum() / GRAVITY)
