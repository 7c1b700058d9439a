"""The view's server: the page over HTTP and the frames over a websocket, on one port, in a background thread.

The run (a replay or the live loop) calls ``publish`` from its own thread; the server's asyncio loop fans each
message out to every open tab through a bounded queue per tab (a tab that cannot keep up loses its oldest
frames, counted in ``dropped``; on loopback none is lost).  A tab that connects (or reconnects after a restart)
first gets the scene and the trail so far.  What a tab sends back (JSON commands: pause, play, seek) goes to
``on_command``; a message that is not one (not JSON, nested too deep to read, a seek to no finite time) is
counted in ``bad_commands`` and otherwise ignored: the tab stays connected.

Only the view's own pages may use it.  A request whose ``Host`` is not the address the server is bound to (or
``localhost``) with its port is refused (a DNS-rebinding page names its own host), and a websocket upgrade whose
``Origin`` is not the view's own (``http://`` + that host): a page of another site the user visits could
otherwise open ``ws://127.0.0.1:PORT/ws``, read the poses and send pause and seek.  A refusal is a 403, counted
in ``refused`` and logged once.  A client that is no browser sends no Origin and is let through on its Host.
Bound to an interface other machines reach (``--allow-remote``), any address literal is a valid Host (not a
name: that is what rebinding uses); browse to the view by its address.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import ipaddress
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from importlib import resources
from urllib.parse import urlsplit

from floorloc.errors import FloorlocError
from floorloc.io.udp import is_loopback
from floorloc.view.encode import VIEW_PARTICLES, estimated_mass, frame_header, frame_message

log = logging.getLogger(__name__)

#: Frames a tab may fall behind before its oldest are dropped (6 s at 20 Hz).
QUEUE_FRAMES = 120
#: Trail points kept for a tab that connects late (30 s at 20 Hz).
TRAIL_POINTS = 600
#: The page's files, shipped in the package (floorloc/view/static), by URL path.
ASSETS = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/view.js": ("view.js", "text/javascript; charset=utf-8"),
    "/view.css": ("view.css", "text/css; charset=utf-8"),
}
COMMANDS = ("pause", "play", "seek")
#: What a refused request gets back.
REFUSED = "refused: this view serves only its own page (Host or Origin not the view's)\n"


def asset(name: str) -> bytes:
    """The bytes of one of the page's files."""
    return (resources.files("floorloc.view") / "static" / name).read_bytes()


class ViewServer:
    """Serve the page at http://HOST:PORT/ and the frames at ws://HOST:PORT/ws.

    host: the interface (loopback unless the caller has been told otherwise); port: 0 picks a free one.
    on_command(dict): each valid command a tab sends ({"cmd": "pause" | "play" | "seek", "t": s}), called on
    the server's thread; on_open(): each time a tab connects (a replay waits for the first).  Counters: ``sent``
    messages, ``dropped`` (tabs' queues full), ``bad_commands``, ``refused`` (requests of other sites: a Host
    or Origin not the view's, see the module).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        on_command: Callable[[dict], None] | None = None,
        on_open: Callable[[], None] | None = None,
    ):
        self.host, self.port = host, port
        self.on_command, self.on_open = on_command, on_open
        self.sent = self.dropped = self.bad_commands = self.refused = 0
        self._scene = json.dumps({"type": "scene"})
        self._trail: collections.deque = collections.deque(maxlen=TRAIL_POINTS)
        self._truth: collections.deque = collections.deque(maxlen=TRAIL_POINTS)
        self._queues: set[asyncio.Queue] = set()
        self._assets = {path: (asset(name), ctype) for path, (name, ctype) in ASSETS.items()}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None

    # ------------------------------------------------------------------ the run's side

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def clients(self) -> int:
        return len(self._queues)

    def start(self) -> str:
        """Bind and serve in a background thread; -> the page's URL.  FloorlocError if the port cannot be bound."""
        ready: dict = {}
        bound = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready, bound), name="floorloc-view", daemon=True)
        self._thread.start()
        bound.wait()
        if "error" in ready:
            self._thread.join()
            exc = ready["error"]
            why = "in use" if getattr(exc, "errno", None) in (98, 48, 10048) else (exc.strerror or str(exc))
            raise FloorlocError(f"--view-port {self.port}: cannot serve on {self.host}:{self.port} ({why})")
        return self.url

    def set_scene(self, scene: dict) -> None:
        """The scene every tab gets first (``encode.scene``); sent now to the open ones."""
        self._scene = json.dumps(scene, separators=(",", ":"))
        self._send_all(self._scene)

    def publish(self, message: bytes, point=None, truth=None, reset: bool = False) -> None:
        """Send one frame message (``encode.frame_message``) to every tab; thread-safe, never blocks.

        point (x, y) [m]: the estimate, kept for the trail a late tab gets; truth (x, y) the same for the
        ground truth; reset: forget the trail first (a seek).
        """
        if reset:
            self._trail.clear()
            self._truth.clear()
        if point is not None:
            self._trail.append((round(float(point[0]), 5), round(float(point[1]), 5)))
        if truth is not None:
            self._truth.append((round(float(truth[0]), 5), round(float(truth[1]), 5)))
        self._send_all(message)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout=5)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    # ------------------------------------------------------------------ the server's thread

    def _send_all(self, message) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                loop.call_soon_threadsafe(self._fanout, message)

    def _fanout(self, message) -> None:
        for q in self._queues:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(message)

    def _run(self, ready: dict, bound: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._serve(ready, bound))
        finally:
            bound.set()
            loop.close()

    async def _serve(self, ready: dict, bound: threading.Event) -> None:
        from websockets.asyncio.server import serve

        self._stop = asyncio.Event()
        try:
            server = await serve(
                self._client, self.host, self.port, process_request=self._http, max_size=2**16, compression=None
            )
        except OSError as exc:
            ready["error"] = exc
            return
        self.port = server.sockets[0].getsockname()[1]
        self._loop = asyncio.get_running_loop()
        bound.set()
        async with server:
            await self._stop.wait()
            for _ in range(100):  # up to 1 s for the tabs to get what was published before the stop
                if all(q.empty() for q in self._queues):
                    break
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.02)  # the last send under way
            server.close()
        self._loop = None

    def _http(self, connection, request):
        """Plain HTTP for the page's files; None lets /ws go on to the websocket handshake."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        path = request.path.split("?", 1)[0]
        why = self._foreign(request.headers, websocket=path == "/ws")
        if why is not None:
            self.refused += 1
            if self.refused == 1:
                log.warning("view: refused a request from another site (%s); later ones are only counted", why)
            return connection.respond(403, REFUSED)
        if path == "/ws":
            return None
        if path not in self._assets:
            return connection.respond(404, "not found\n")
        body, ctype = self._assets[path]
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))), ("Cache-Control", "no-store")])
        return Response(200, "OK", headers, body)

    def _foreign(self, headers, websocket: bool) -> str | None:
        """Why a request is not one of the view's own (its Host, and for the websocket its Origin), or None."""
        hosts = headers.get_all("Host")
        if len(hosts) != 1 or not self._own_host(hosts[0]):
            return f"Host {hosts[0][:80]!r}" if hosts else "no Host"
        origins = headers.get_all("Origin")
        if websocket and origins:
            own = {f"{scheme}://{hosts[0]}".lower() for scheme in ("http", "https")}
            if len(origins) != 1 or origins[0].lower() not in own:
                return f"Origin {origins[0][:80]!r}"
        return None

    def _own_host(self, value: str) -> bool:
        """Whether a Host header names this server: its port, and its bound address or localhost (any address
        literal when it is bound to an interface other machines reach)."""
        try:
            parts = urlsplit("//" + value)
            name, port = parts.hostname, parts.port
        except ValueError:
            return False
        if name is None or port != self.port or parts.username is not None or parts.path:
            return False
        bound = self.host.strip("[]").lower()
        if name in ("localhost", bound):
            return True
        if is_loopback(bound):
            return bound == "localhost" and is_loopback(name)
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return True

    async def _client(self, ws) -> None:
        q: asyncio.Queue = asyncio.Queue(maxsize=QUEUE_FRAMES)
        hello = json.dumps({"type": "trail", "trail": list(self._trail), "truth": list(self._truth)})
        self._queues.add(q)
        sender = asyncio.create_task(self._sender(ws, q, (self._scene, hello)))
        if self.on_open is not None:
            self.on_open()
        try:
            async for text in ws:
                self._command(text)
        except Exception:  # a tab closed without a goodbye: nothing to do
            pass
        finally:
            self._queues.discard(q)
            sender.cancel()

    async def _sender(self, ws, q: asyncio.Queue, first) -> None:
        try:
            for message in first:
                await ws.send(message)
                self.sent += 1
            while True:
                await ws.send(await q.get())
                self.sent += 1
        except Exception:  # the tab went away
            pass

    def _command(self, text) -> None:
        try:
            cmd = json.loads(text)
            ok = isinstance(cmd, dict) and cmd.get("cmd") in COMMANDS
            if ok and cmd["cmd"] == "seek":
                t = cmd.get("t")
                ok = isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t)
                cmd = {"cmd": "seek", "t": float(t)} if ok else cmd
        except (ValueError, TypeError, RecursionError, OverflowError):  # RecursionError: [[[[... 64 KiB deep
            ok = False
        if not ok:
            self.bad_commands += 1
            return
        if self.on_command is not None:
            try:
                self.on_command(cmd)
            except Exception:  # a command must never take the server down
                log.exception("view command %r failed", cmd)


class Publisher:
    """A replay's or live loop's sink for the view: each step encoded (``encode.frame_message``) and published.

    Called as ``publisher(step, status)`` with a ``replay.Step`` and an ``encode.Status``; ``seconds``: the CPU
    time the run's thread spent encoding and handing off [s], summed (its share of the server's per-frame cost;
    wall time would also count waits for the GIL while the server's thread sends).
    """

    def __init__(self, server: ViewServer, floor, particles: int | None = None):
        self.server, self.floor = server, floor
        self.particles = particles or VIEW_PARTICLES
        self.frames, self.seconds = 0, 0.0
        self.last_message = b""

    def __call__(self, step, status) -> None:
        t0 = time.thread_time()
        n = 0 if step.particles is None else len(step.particles)
        header = frame_header(
            step.k,
            step.t,
            step.pose,
            step.cov,
            step.readings,
            step.ess,
            step.chi2,
            step.relocalized,
            status,
            mass=estimated_mass(self.floor, step.readings),
            truth=step.truth,
            n_particles=n,
            reset=step.reset,
        )
        header["on_floor"] = bool(step.on_floor)
        message = frame_message(header, step.particles, self.particles)
        self.last_message = message
        self.server.publish(message, step.pose[:2], None if step.truth is None else step.truth[:2], step.reset)
        self.seconds += time.thread_time() - t0
        self.frames += 1
