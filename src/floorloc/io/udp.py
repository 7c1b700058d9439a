"""The robot's side of ``floorloc live``: commanded velocities in and estimates out, one JSON line per datagram
(docs/live.md).

* ``ControlReceiver`` binds ``udp://HOST:PORT`` and keeps the commands it gets, ``{"t": s, "v": m/s, "omega":
  rad/s}`` (t on the host's clock, seconds since the epoch, as the recordings' t), for ``command_at(t)``;
* ``PosePublisher`` sends each estimate to ``udp://HOST:PORT``.

A datagram that is not what it should be (not UTF-8, not JSON, not an object, a missing or non-finite field) is
counted in ``malformed`` and otherwise ignored; a send that fails is counted in ``send_errors``.  Neither stops
the run.
"""

from __future__ import annotations

import bisect
import json
import math
import socket
import threading
from urllib.parse import urlsplit

from floorloc.errors import FloorlocError

#: Commands kept (10 minutes at 20 Hz); older ones are forgotten.
KEEP = 12_000
#: A frame uses the newest command stamped at most this long before it [s]; older means commands stopped.
STALE = 0.25
#: ... or this long after it [s] (a command stamped just after the frame it drove: clocks and jitter).
AHEAD = 0.025
#: The most bytes of one datagram read.
DATAGRAM = 65_507


def parse_udp(url: str, option: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); FloorlocError naming the option otherwise."""
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "udp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise FloorlocError(f"{option} {url}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:9870)")
    return parts.hostname, port


class ControlReceiver:
    """Commands from udp://host:port, received on a background thread.

    ``command_at(t)`` -> (v, omega) of the newest command stamped in [t - STALE, t + AHEAD], or None.  Counters:
    ``received`` commands, ``malformed`` datagrams or lines.
    """

    def __init__(self, host: str, port: int, option: str = "--controls"):
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            why = "in use" if exc.errno in (98, 48, 10048) else (exc.strerror or str(exc))
            raise FloorlocError(f"{option} udp://{host}:{port}: cannot listen ({why})") from None
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.2)
        self.received = self.malformed = 0
        self._t: list[float] = []
        self._u: list[tuple[float, float]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="floorloc-controls", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(DATAGRAM)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self.feed(data)

    def feed(self, data: bytes) -> None:
        """Take one datagram's JSON lines."""
        try:
            lines = data.decode("utf-8").splitlines()
        except UnicodeDecodeError:
            self.malformed += 1
            return
        for line in lines:
            if not line.strip():
                continue
            command = _command(line)
            if command is None:
                self.malformed += 1
                continue
            t, v, omega = command
            with self._lock:
                i = bisect.bisect_right(self._t, t)
                self._t.insert(i, t)
                self._u.insert(i, (v, omega))
                if len(self._t) > KEEP:
                    del self._t[: len(self._t) - KEEP]
                    del self._u[: len(self._u) - KEEP]
            self.received += 1

    def command_at(self, t: float) -> tuple[float, float] | None:
        with self._lock:
            i = bisect.bisect_right(self._t, t + AHEAD)
            if i == 0 or self._t[i - 1] < t - STALE:
                return None
            return self._u[i - 1]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def _command(line: str):
    """(t, v, omega) of one JSON line, or None if it is not a command."""
    try:
        obj = json.loads(line)
    except ValueError:
        return None
    if not isinstance(obj, dict):
        return None
    try:
        values = tuple(float(obj[k]) for k in ("t", "v", "omega"))
    except (KeyError, TypeError, ValueError):
        return None
    if any(isinstance(obj[k], bool) for k in ("t", "v", "omega")) or not all(map(math.isfinite, values)):
        return None
    return values


class PosePublisher:
    """Each estimate as a JSON line to udp://host:port: ``send(message)``; ``sent``, ``send_errors``."""

    def __init__(self, host: str, port: int):
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise FloorlocError(f"--publish udp://{host}:{port}: unknown host ({exc.strerror})") from None
        family, _, _, _, self.address = infos[0]
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sent = self.send_errors = 0

    def send(self, message: dict) -> None:
        data = (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()
        try:
            self.sock.sendto(data, self.address)
            self.sent += 1
        except OSError:  # nobody listening yet (an ICMP unreachable), a full buffer: counted, never fatal
            self.send_errors += 1

    def close(self) -> None:
        self.sock.close()
