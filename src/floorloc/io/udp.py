"""The robot's side of ``floorloc live``: commanded velocities in and estimates out, one JSON line per datagram
(docs/live.md).

* ``ControlReceiver`` binds ``udp://HOST:PORT`` and keeps the commands it gets, ``{"t": s, "v": m/s, "omega":
  rad/s}`` (t on the host's clock, seconds since the epoch, as the recordings' t), for ``command_at(t)``;
* ``PosePublisher`` sends each estimate to ``udp://HOST:PORT``.

A datagram that is not what it should be (longer than ``MAX_DATAGRAM``, not UTF-8, not JSON, nested too deep to
read, not an object, a field missing or not a finite JSON number: ``"1.5"`` is a string, not a number) is counted
in ``malformed`` and otherwise ignored: each is read inside a guard, and nothing a datagram holds can end the
listener.  A send that fails is counted in ``send_errors``.  Neither stops the run.

The receiver listens on loopback unless told otherwise: the CLI refuses another interface (``is_loopback``)
without ``--allow-remote``, as it does for the view.
"""

from __future__ import annotations

import bisect
import ipaddress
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
#: The longest datagram read [bytes]; a longer one is malformed.  A command is ~60 bytes: this holds a burst of
#: them, and no datagram this size can nest JSON deeper than Python's recursion limit allows reading.
MAX_DATAGRAM = 4096


def parse_udp(url: str, option: str, port_zero: bool = True) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); FloorlocError naming the option otherwise (a malformed URL such as
    ``udp://[::1``; port 0, where not ``port_zero``: a destination needs a real port)."""
    expected = f"{option} {url}: expected udp://HOST:PORT (e.g. udp://127.0.0.1:9870)"
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:  # an unclosed [, a port out of range
        raise FloorlocError(expected) from None
    if parts.scheme != "udp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise FloorlocError(expected)
    if port == 0 and not port_zero:
        raise FloorlocError(f"{option} {url}: port 0 is no destination; give the port the robot listens on")
    return parts.hostname, port


def is_loopback(host: str) -> bool:
    """Whether host names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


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
                data = self.sock.recv(MAX_DATAGRAM + 1)  # the kernel drops what does not fit: seen as too long
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            try:
                self.feed(data)
            except Exception:  # a last guard: no datagram ends the listener
                self.malformed += 1

    def feed(self, data: bytes) -> None:
        """Take one datagram's JSON lines."""
        if len(data) > MAX_DATAGRAM:
            self.malformed += 1
            return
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
    """(t, v, omega) of one JSON line, or None if it is not a command (fields: finite JSON numbers)."""
    try:
        obj = json.loads(line)
        if not isinstance(obj, dict):
            return None
        raw = [obj.get(k) for k in ("t", "v", "omega")]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw):
            return None  # a string, null, a list: not a number
        values = tuple(float(v) for v in raw)  # OverflowError: an integer of 400 digits
    except (ValueError, RecursionError, OverflowError):  # RecursionError: [[[[... nested too deep to read
        return None
    return values if all(map(math.isfinite, values)) else None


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
