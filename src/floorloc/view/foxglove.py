"""A run as Foxglove reads it: an MCAP file (``--mcap FILE``) and/or Foxglove's WebSocket protocol
(``--foxglove``), the same channels on both, through the ``foxglove-sdk`` package (the ``[foxglove]`` extra).

Channels (frame ``floor``: x, y on the floor [m], z up):

* ``/floorloc/estimate`` ``foxglove.PoseInFrame``: the estimate (heading as a yaw quaternion);
* ``/floorloc/truth`` ``foxglove.PoseInFrame``: the ground truth, where a replay has one;
* ``/floorloc/particles`` ``foxglove.PosesInFrame``: the cloud, a strided subsample of ``FOXGLOVE_PARTICLES``;
* ``/floorloc/floor`` ``foxglove.SceneUpdate``: the panels, supports and sensors (at the first frame);
* ``/floorloc/robot`` ``foxglove.SceneUpdate``: the footprint at the estimate and its 2-sigma ellipse;
* ``/floorloc/readings`` (JSON, schema ``floorloc.Readings``): calibrated readings [N or Pa] by sensor id;
* ``/floorloc/raw`` (JSON, ``floorloc.RawCounts``): the board's counts by sensor id (live only);
* ``/floorloc/status`` (JSON, ``floorloc.Status``): rate, dropped, skipped, faults, best chi2, ESS, mass, ...

Every message is logged at the frame's time t [s] (log_time = t in ns); a recording whose t starts at 0 (a
simulation) starts the file at the epoch.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path

import numpy as np

from floorloc.errors import FloorlocError
from floorloc.floor import Floor
from floorloc.interrupts import held
from floorloc.io.files import open_staged
from floorloc.view.encode import Status, estimated_mass, scene, subsample

#: Particles logged per frame: ~60 bytes each as protobuf, 500 keep a 20 Hz file near 0.6 MB/s.
FOXGLOVE_PARTICLES = 500
EXTRA_HINT = "pip install 'floorloc[foxglove]'"


def _sdk():
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
    except ImportError:
        raise FloorlocError(f"--mcap and --foxglove need the foxglove-sdk package: {EXTRA_HINT}") from None
    return foxglove


def _json_schema(fg, name: str, properties: dict):
    data = json.dumps({"title": name, "type": "object", "properties": properties}).encode()
    return fg.Schema(name=name, encoding="jsonschema", data=data)


def _num(v):
    v = float(v)
    return v if math.isfinite(v) else None


class FoxgloveSink:
    """A ``replay.Sink`` that logs every step to the channels above.

    mcap: a file to write, through the project's one writer (``io.files.open_staged``): a regular file is filled
    beside its place and put there by ``close()`` (``abort()`` removes it and leaves what was there); a link is
    written through; a FIFO or device is streamed to, never replaced.  A write that fails (a full disk) is a
    FloorlocError naming the file at the next frame.  foxglove: (host, port) of a Foxglove WebSocket server to
    start, or None.  ``frames``: the steps logged.
    """

    def __init__(self, floor: Floor, mcap: str | os.PathLike | None = None, foxglove=None):
        fg = _sdk()
        m = fg.messages
        self.fg, self.m, self.floor = fg, m, floor
        self.context = fg.Context()
        self.path = Path(mcap) if mcap is not None else None
        self.file = self.writer = self.server = None
        self.messages = self.frames = 0
        if foxglove is not None:
            host, port = foxglove
            try:
                self.server = fg.start_server(name="floorloc", host=host, port=port, context=self.context)
            except Exception as exc:  # the SDK raises its own error for a port in use
                raise FloorlocError(f"--foxglove-port {port}: cannot serve on {host}:{port} ({exc})") from None
        if self.path is not None:
            from foxglove.mcap import MCAPWriteOptions

            try:
                self.file = open_staged(self.path)
                # Each chunk is made in memory and written whole: no seek back, so a FIFO or device takes it too.
                options = MCAPWriteOptions(disable_seeking=True)
                with held():
                    self.writer = fg.open_mcap(self.file, context=self.context, writer_options=options)
                self.file.check()  # the header: a full device says so now
            except FloorlocError as exc:
                self.abort()
                raise FloorlocError(f"--mcap {exc}") from None
            except Exception as exc:
                self.abort()
                raise FloorlocError(f"--mcap {self.path}: cannot write ({exc})") from None
            except BaseException:  # Ctrl-C or SIGTERM while the file was being opened
                self.abort()
                raise
        c, ctx = fg.channels, self.context
        self.estimate = c.PoseInFrameChannel("/floorloc/estimate", context=ctx)
        self.truth = c.PoseInFrameChannel("/floorloc/truth", context=ctx)
        self.particles = c.PosesInFrameChannel("/floorloc/particles", context=ctx)
        self.floor_ch = c.SceneUpdateChannel("/floorloc/floor", context=ctx)
        self.robot = c.SceneUpdateChannel("/floorloc/robot", context=ctx)
        ids = {s: {"type": ["number", "null"]} for s in floor.sensor_ids}
        self.readings = fg.Channel(
            "/floorloc/readings",
            schema=_json_schema(fg, "floorloc.Readings", ids),
            message_encoding="json",
            context=ctx,
        )
        self.raw = fg.Channel(
            "/floorloc/raw", schema=_json_schema(fg, "floorloc.RawCounts", ids), message_encoding="json", context=ctx
        )
        props = {k: {"type": ["number", "null"]} for k in ("t", "rate", "chi2", "ess", "mass", "particles")}
        props |= {k: {"type": "integer"} for k in ("dropped", "skipped", "relocalizations")}
        props |= {"relocalized": {"type": "boolean"}, "mode": {"type": "string"}, "faults": {"type": "object"}}
        self.status = fg.Channel(
            "/floorloc/status", schema=_json_schema(fg, "floorloc.Status", props), message_encoding="json", context=ctx
        )
        self._scene_sent = False

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    # ------------------------------------------------------------------ messages

    def _time(self, t: float):
        sec = math.floor(t)
        return self.m.Timestamp(sec=int(sec), nsec=int(round((t - sec) * 1e9)) % 1_000_000_000)

    def _pose(self, x, y, theta, z=0.0):
        m = self.m
        return m.Pose(
            position=m.Vector3(x=float(x), y=float(y), z=float(z)),
            orientation=m.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)),
        )

    def _floor_update(self, ts):
        m, sc = self.m, scene(self.floor)
        (lx, ly), (px, py), (nx, ny) = sc["extent"], sc["panel"], sc["panels"]
        grey, dark = m.Color(r=0.93, g=0.91, b=0.87, a=1.0), m.Color(r=0.3, g=0.3, b=0.3, a=1.0)
        cubes = [
            m.CubePrimitive(
                pose=self._pose((i + 0.5) * px, (j + 0.5) * py, 0.0, z=-0.005),
                size=m.Vector3(x=px * 0.998, y=py * 0.998, z=0.01),
                color=grey,
            )
            for i in range(nx)
            for j in range(ny)
        ]
        spheres = [
            m.SpherePrimitive(pose=self._pose(x, y, 0.0), size=m.Vector3(x=0.02, y=0.02, z=0.02), color=dark)
            for x, y in sc["supports"]
        ]
        orange = m.Color(r=0.84, g=0.54, b=0.06, a=1.0)
        spheres += [
            m.SpherePrimitive(
                pose=self._pose(s["x"], s["y"], 0.0), size=m.Vector3(x=0.03, y=0.03, z=0.03), color=orange
            )
            for s in sc["sensors"]
        ]
        texts = [
            m.TextPrimitive(
                pose=self._pose(s["x"] + 0.03, s["y"], 0.0, z=0.02),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=dark,
                text=s["id"],
            )
            for s in sc["sensors"]
        ]
        entity = m.SceneEntity(
            timestamp=ts, frame_id="floor", id="floor", cubes=cubes, spheres=spheres, texts=texts, frame_locked=True
        )
        return m.SceneUpdate(entities=[entity]), lx, ly

    def _robot_update(self, ts, step):
        m = self.m
        red = m.Color(r=0.75, g=0.22, b=0.17, a=1.0)
        x, y, th = step.pose
        c, s = math.cos(th), math.sin(th)
        hull = scene(self.floor)["robot"]["footprint"] if self.floor.cfg.robot is not None else []
        pts = [m.Point3(x=x + c * bx - s * by, y=y + s * bx + c * by, z=0.01) for bx, by in hull]
        lines = [
            m.LinePrimitive(
                type=m.LinePrimitiveLineType.LineLoop, thickness=2.0, scale_invariant=True, points=pts, color=red
            )
        ]
        cov = np.asarray(step.cov, dtype=float)[:2, :2]
        if np.isfinite(cov).all():
            vals, vecs = np.linalg.eigh(cov)
            a = np.linspace(0, 2 * np.pi, 33)[:-1]
            ring = (vecs @ (2 * np.sqrt(np.maximum(vals, 0))[:, None] * np.vstack([np.cos(a), np.sin(a)]))).T
            lines.append(
                m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineLoop,
                    thickness=1.5,
                    scale_invariant=True,
                    points=[m.Point3(x=x + u, y=y + v, z=0.01) for u, v in ring],
                    color=red,
                )
            )
        entity = m.SceneEntity(timestamp=ts, frame_id="floor", id="robot", lines=lines, frame_locked=True)
        return m.SceneUpdate(entities=[entity])

    def __call__(self, step, status: Status) -> None:
        with held():  # Ctrl-C or SIGTERM waits for the frame: cut inside the writer's write, the file is lost
            self._log(step, status)
            self.frames += 1
        if self.file is not None:
            try:
                self.file.check()
            except FloorlocError as exc:
                raise FloorlocError(f"--mcap {exc}") from None

    def _log(self, step, status: Status) -> None:
        m = self.m
        ns = max(0, int(round(step.t * 1e9)))
        ts = self._time(step.t)
        if not self._scene_sent:
            update, _, _ = self._floor_update(ts)
            self.floor_ch.log(update, log_time=ns)
            self._scene_sent = True
            self.messages += 1
        x, y, th = (float(v) for v in step.pose)
        self.estimate.log(m.PoseInFrame(timestamp=ts, frame_id="floor", pose=self._pose(x, y, th)), log_time=ns)
        self.messages += 1
        if step.truth is not None:
            tx, ty, tt = (float(v) for v in step.truth)
            self.truth.log(m.PoseInFrame(timestamp=ts, frame_id="floor", pose=self._pose(tx, ty, tt)), log_time=ns)
            self.messages += 1
        cloud = subsample(step.particles, FOXGLOVE_PARTICLES)
        poses = [self._pose(px, py, pt) for px, py, pt in cloud.tolist()]
        self.particles.log(m.PosesInFrame(timestamp=ts, frame_id="floor", poses=poses), log_time=ns)
        self.robot.log(self._robot_update(ts, step), log_time=ns)
        ids = self.floor.sensor_ids
        self.readings.log(json.dumps({s: _num(v) for s, v in zip(ids, step.readings)}).encode(), log_time=ns)
        self.messages += 3
        if step.counts is not None:
            self.raw.log(json.dumps({s: int(v) for s, v in zip(ids, step.counts)}).encode(), log_time=ns)
            self.messages += 1
        body = {
            "t": step.t,
            "rate": status.rate,
            "dropped": status.dropped,
            "skipped": status.skipped,
            "faults": status.faults,
            "chi2": _num(step.chi2),
            "ess": _num(step.ess),
            "mass": estimated_mass(self.floor, step.readings),
            "particles": 0 if step.particles is None else len(step.particles),
            "relocalized": bool(step.relocalized),
            "relocalizations": status.relocalizations,
            "mode": status.mode,
            **status.extra,
        }
        self.status.log(json.dumps(body).encode(), log_time=ns)
        self.messages += 1

    # ------------------------------------------------------------------ the end

    def stop_server(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    def close(self) -> None:
        """Finish the MCAP file (its summary written, then put in place) and stop the server.  FloorlocError
        naming the file if it cannot be written; nothing is put in place then."""
        self.stop_server()
        if self.writer is None:
            return
        writer, self.writer = self.writer, None
        try:
            with held():
                writer.close()
            self.file.commit()
        except FloorlocError as exc:
            raise FloorlocError(f"--mcap {exc}") from None
        except Exception as exc:  # the SDK's own error
            raise FloorlocError(f"--mcap {self.path}: cannot write ({exc})") from None
        finally:
            self.file.discard()

    def abort(self) -> None:
        """Stop without leaving a file (a run that failed or was cut short): nothing is put in the file's place.
        A FIFO or device, which cannot be taken back, gets the summary and is closed."""
        self.stop_server()
        writer, self.writer = self.writer, None
        if self.file is not None and self.file.regular:
            self.file.discard()  # first: what the writer writes on closing goes nowhere
        if writer is not None:
            with contextlib.suppress(Exception), held():
                writer.close()
        if self.file is not None:
            self.file.discard()
