"""A simulated board on a pty: the firmware's protocol (docs/protocol.md) with faults on demand.

``FakeBoard`` plays the board on a ``Port`` (a pty behind a stable ``port`` path).  In a background thread it
sends a ``B`` line, then one frame line per frame period (``G`` with each channel's age, protocol version 2;
``F`` with ``protocol=1``) (its content from a ``BoardModel``), and answers
``ID``, ``START``, ``STOP`` and ``TARE``.  ``close()`` (or leaving its ``with``) removes the pty and its folder.

Time: the board runs ``speed`` times faster than real time (a 50 ms period at speed 25 sends a frame every
2 ms); ``ms`` in the frames is the board's own time since its last boot.  ``unix_time`` stamps each frame
the way ``floorloc record`` and ``live`` do (``floorloc.bench.acquisition.BoardClock``: host epoch at an anchor
frame + the board's elapsed ms): the Unix time when the boot's first frame was made + board seconds since
that boot.  At speed 1 that is the recording's time of the same frame to its transport delay (~1 ms); at
another speed board seconds are not host seconds, and the two differ by a constant per stretch between
re-anchors (the board seconds since boot at the recording's first frame × (1 − 1/speed)).  A ``TruthLog``
(``on_frame``) appends the robot's true pose at that time to a TUM file.

Faults, each from the next frame (see each method): ``corrupt``, ``truncate`` (each gives one detectable
corrupted message per line), ``reset``, ``unplug`` / ``replug`` (frames sent meanwhile are lost, unless
``replug(reset=True)`` models a board powered by its USB cable, which reboots), ``stick``, ``saturate``,
``release``, ``flood``, ``send_raw``, ``garbage``.  ``history`` records every frame the board made, with its
fault.  Every random draw comes from the Generator passed in.  ``schedule`` and ``apply`` play events (the
same actions as text, ``events``).

One module of about 490 lines, nearly all of it ``FakeBoard``: its sending thread, its faults and its
answers to commands all change the one board state under one lock; split, that state would be shared
across modules.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from floorloc.bench.fakeboard.board import TARE_WINDOW, BoardModel
from floorloc.bench.fakeboard.events import Event, play
from floorloc.bench.fakeboard.port import Port
from floorloc.bench.fakeboard.scene import Scene
from floorloc.errors import FloorlocError
from floorloc.hx711 import FRAME_PERIOD
from floorloc.io.protocol import (
    AGE_MAX,
    VERSION,
    VERSIONS,
    encode_ack,
    encode_boot,
    encode_error,
    encode_frame,
    encode_ident,
    encode_tare,
    fresh_mask,
)

log = logging.getLogger(__name__)

#: The name a FakeBoard gives in its ``I`` line (the firmware says ``floorloc-hx711``).
FAKE_NAME = "floorloc-fake"
#: Board time between frames of a flood [s].
FLOOD_STEP = 0.001
#: Longest host command [bytes] before the board gives up on it.
COMMAND_LIMIT = 64


@dataclass(frozen=True)
class SentFrame:
    """A frame the board made.  fault: None (sent intact), "corrupted", "truncated", "unplugged" (sent to
    nowhere), "no reader" (no one held the port: lost), "overflow" (the reader did not read and the board's
    buffer was full), "stopped" (not sent: streaming off; seq did not advance)."""

    seq: int
    ms: int
    fresh: tuple[bool, ...]
    counts: tuple[int, ...]
    fault: str | None
    ages: tuple[int, ...] | None = None  # version 2: each channel's age [ms]


class FakeBoard:
    """A simulated floorloc board on a pseudo-terminal; see the module docstring.

    source, rng and the keywords in ``channels`` (n_channels, sensor_ids, sps, noise_std, offset_range, gain,
    gain_spread, floor, loop): handed to ``BoardModel``, which documents them (a ``Scene`` source lets
    ``robot`` events move its robot; rng also draws the garbage bytes).
    period: [s] of board time per frame.
    speed: board seconds per real second.
    name: the name in the ``I`` line.
    protocol: the version it speaks (2: ``G`` frames with each channel's age; 1: ``F`` frames, as a version 1
        firmware).
    history: how many SentFrame records to keep.
    on_frame: called with (t [s of board time], unix [s since the epoch]) for each frame made, before it is
        sent (a ``TruthLog``).
    on_event: called with (event, t [s of board time], error or None) for each event applied.

    ``start()`` (or ``with``) boots it; ``close()`` stops it and removes the pty, its symlink and their folder.
    """

    def __init__(
        self,
        source=None,
        *,
        rng: np.random.Generator,
        period: float = FRAME_PERIOD,
        speed: float = 1.0,
        name: str = FAKE_NAME,
        protocol: int = VERSION,
        history: int = 100_000,
        on_frame: Callable[[float, float], None] | None = None,
        on_event: Callable[[Event, float, BaseException | None], None] | None = None,
        **channels,
    ):
        if not (math.isfinite(period) and period > 0 and math.isfinite(speed) and speed > 0):
            raise FloorlocError(f"period and speed must be > 0 (got {period:g} s, {speed:g})")
        if protocol not in VERSIONS:
            raise FloorlocError(f"protocol must be one of {', '.join(map(str, VERSIONS))} (got {protocol})")
        self.protocol = int(protocol)
        self.model = BoardModel(source, rng=rng, **channels)
        self.scene = source if isinstance(source, Scene) else None
        self.period, self.speed, self.name = float(period), float(speed), name
        self.on_frame, self.on_event = on_frame, on_event
        self._rng = rng

        self._lock = threading.RLock()
        self._closing = threading.Event()
        #: Set by a ``stop`` event: whoever runs the board should close it.
        self.stop_requested = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self._port = Port()  # a board never closed still removes its folder at exit
        self.port = self._port.path

        self.history: deque[SentFrame] = deque(maxlen=history)
        self._t = 0.0  # board time since start() [s]; the world's clock, not reset by a reset
        self._boot_t = 0.0
        self._boot_unix: float | None = None  # Unix time of the boot's first frame, once made
        self._last_unix = -math.inf
        self._seq = 0
        self._streaming = True
        self._tare: tuple[float, np.ndarray, np.ndarray] | None = None
        self._corrupt_n = self._truncate_n = self._flood_n = 0
        self._reset_request: bool | None = None
        self._schedule: list[tuple[float, int, Event]] = []
        self._order = itertools.count()
        self.frames_made = 0

    # ------------------------------------------------------------------ life

    def start(self) -> FakeBoard:
        """Boot the board (``B`` line) and start sending frames."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="floorloc-fakeboard", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop the thread, close the pty, remove the symlink and its folder; raise if the board's thread failed."""
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        with self._lock:
            self._port.remove()
        if isinstance(self.error, FloorlocError):
            raise self.error
        if self.error is not None:
            raise FloorlocError(f"the fake board failed: {self.error!r}") from self.error

    def __enter__(self) -> FakeBoard:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def device(self) -> str | None:
        """The current pty slave (``/dev/pts/N``), None while unplugged."""
        with self._lock:
            return self._port.device

    @property
    def seq(self) -> int:
        """The seq of the next frame."""
        return self._seq

    @property
    def board_time(self) -> float:
        """The board time [s] of the next frame, since start (a reset does not restart it)."""
        return self._t

    @property
    def streaming(self) -> bool:
        return self._streaming

    @property
    def flooding(self) -> bool:
        """Whether frames of a flood are still to be made."""
        return self._flood_n > 0

    @property
    def pending_bytes(self) -> int:
        """Bytes made but not yet taken by the pty."""
        return len(self._port.out)

    def unix_time(self, t: float) -> float | None:
        """The recording's time [s since the epoch] of the frame at board time t (see the module docstring);
        None before the boot's first frame."""
        with self._lock:
            return None if self._boot_unix is None else self._boot_unix + (t - self._boot_t)

    def sent(self) -> list[SentFrame]:
        """A snapshot of ``history``: the frames made so far (the last ``history`` of them), oldest first."""
        with self._lock:
            return list(self.history)

    # the channels (BoardModel's)

    n_channels = property(lambda self: self.model.n_channels)
    sensor_ids = property(lambda self: self.model.sensor_ids)
    sps = property(lambda self: self.model.sps)
    offsets = property(lambda self: self.model.offsets)
    gains = property(lambda self: self.model.gains)
    rates = property(lambda self: self.model.rates)
    phases = property(lambda self: self.model.phases)
    noise_std = property(lambda self: self.model.noise_std)
    floor = property(lambda self: self.model.floor)

    def calibration(self) -> dict:
        """``BoardModel.calibration``."""
        return self.model.calibration()

    # ------------------------------------------------------------------ loads

    def place_mass(self, sensor: int | str, kg: float) -> None:
        """Put ``kg`` on one channel (its index, or its sensor id): its load grows by kg·g newtons."""
        with self._lock:
            self.model.place_mass(sensor, kg)

    def place_load(self, x: float, y: float, newtons: float) -> None:
        """Put a point load on the floor at (x, y) [m]: every channel gains its reading (needs ``floor``)."""
        with self._lock:
            self.model.place_load(x, y, newtons)

    def clear(self) -> None:
        """Remove every placed mass and load."""
        with self._lock:
            self.model.clear()

    # ------------------------------------------------------------------ faults

    def corrupt(self, n: int = 1) -> None:
        """Change one byte in each of the next n frame lines, never into ``$`` or a line end."""
        with self._lock:
            self._corrupt_n += n

    def truncate(self, n: int = 1) -> None:
        """Cut each of the next n frame lines short, losing its end and line end (it runs into the next line)."""
        with self._lock:
            self._truncate_n += n

    def reset(self, boot_line: bool = True) -> None:
        """Restart the board: seq and its clock from 0, streaming on, a ``B`` line unless ``boot_line`` is False."""
        with self._lock:
            self._reset_request = boot_line

    def unplug(self) -> None:
        """Pull the cable: close the pty (the reader's port hangs up, the device vanishes), remove the symlink."""
        with self._lock:
            self._port.close()

    def replug(self, reset: bool = False) -> None:
        """Plug it back: a new pty behind the same ``port``; ``reset``: the board reboots (a USB-powered board)."""
        with self._lock:
            if not self._port.plugged:
                self._port.open()
                if reset:
                    self._reset_request = True

    def stick(self, channel: int | str, value: int | None = None) -> None:
        """Freeze a channel at ``value`` counts (default: its last value), its fresh bit set, as a dead chip might."""
        with self._lock:
            self.model.stick(channel, value)

    def saturate(self, channel: int | str, high: bool = True) -> None:
        """Hold a channel at its upper (or lower) rail."""
        with self._lock:
            self.model.saturate(channel, high)

    def release(self, channel: int | str) -> None:
        """Undo ``stick`` and ``saturate`` on a channel."""
        with self._lock:
            self.model.release(channel)

    def flood(self, n: int) -> None:
        """Send the next n frames back to back, ``FLOOD_STEP`` of board time apart, then the normal period."""
        with self._lock:
            self._flood_n += n

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (garbage, hand-made lines)."""
        with self._lock:
            self._port.send(bytes(data))

    def garbage(self, n: int) -> None:
        """Send n random bytes (line noise: what contains ``$`` or a line end may read as corrupted lines)."""
        with self._lock:
            self._port.send(self._rng.bytes(int(n)))

    # ------------------------------------------------------------------ events

    def schedule(self, events: Iterable[Event]) -> None:
        """Play events at their board time (those without one, or whose time has passed, at once)."""
        for event in events:
            with self._lock:
                if event.time is None or event.time <= self._t:
                    self.apply(event)
                else:
                    heapq.heappush(self._schedule, (event.time, next(self._order), event))

    def apply(self, event: Event) -> None:
        """Play one event now (at the next frame's board time); a FloorlocError goes to ``on_event``."""
        with self._lock:
            t = self._t
            error = None
            try:
                play(self, event)
            except FloorlocError as exc:
                error = exc
            if self.on_event is not None:
                self.on_event(event, t, error)
            elif error is not None:
                log.warning("fake board: %s: %s", event.text, error)

    def _play_due(self, t: float) -> None:
        while self._schedule and self._schedule[0][0] <= t + 1e-9:
            _, _, event = heapq.heappop(self._schedule)
            self.apply(event)

    # ------------------------------------------------------------------ the board's loop

    def _run(self) -> None:
        try:
            wall_period = self.period / self.speed
            with self._lock:
                self._boot(send_line=True)
            next_due = time.monotonic()
            while not self._closing.is_set():
                with self._lock:
                    if self._reset_request is not None:
                        self._boot(send_line=self._reset_request)
                        self._reset_request = None
                    self._read_commands()
                    now = time.monotonic()
                    if self._flood_n > 0:
                        for _ in range(min(self._flood_n, 20)):
                            self._frame(FLOOD_STEP)
                            self._flood_n -= 1
                        next_due = now + wall_period
                    elif now >= next_due:
                        self._frame(self.period)
                        next_due += wall_period
                        if next_due < now - 1.0:  # starved for a second: carry on from now rather than burst
                            next_due = now + wall_period
                    self._port.flush()
                    listened, flooding, pending = self._port.listened(), self._flood_n > 0, bool(self._port.out)
                    master = self._port.master
                wait = 0.0 if flooding else max(0.0, next_due - time.monotonic())
                wait = min(wait, 0.002 if pending else 0.02)
                if not listened or wait == 0.0:  # no reader: the master would poll as readable (hung up)
                    time.sleep(wait)
                    continue
                with contextlib.suppress(OSError, ValueError):  # unplugged meanwhile
                    select.select([master], [master] if pending else [], [], wait)
        except FloorlocError as exc:  # one it can name (--groundtruth-out on a full disk): close() says it
            self.error = exc
        except BaseException as exc:
            log.exception("fake board thread failed")
            self.error = exc

    def _boot(self, send_line: bool) -> None:
        self._seq = 0
        self._boot_t = self._t
        self._boot_unix = None  # stamped when the boot's first frame is made
        self._streaming = True
        self._tare = None
        self.model.power_on()  # the firmware's values before the first conversion
        if send_line:
            self._port.send(encode_boot(self.protocol, self.model.n_channels, self.model.sps))

    def _frame(self, step: float) -> None:
        """Make the frame at the board's current time, send it if streaming, then advance the clock."""
        self._play_due(self._t)
        if self._reset_request is not None:  # an event restarted the board: the frame is the boot's first
            self._boot(send_line=self._reset_request)
            self._reset_request = None
        t = self._t
        fresh, counts = self.model.convert(t)
        if self._tare is not None:
            _, sums, numbers = self._tare
            sums += np.where(fresh, counts, 0)
            numbers += fresh
        if self._boot_unix is None:
            # Like BoardClock, which anchors a recording at a frame's arrival and keeps its time increasing.
            self._boot_unix = max(time.time(), self._last_unix + 1e-3)
        unix = self._boot_unix + (t - self._boot_t)
        self._last_unix = unix
        if self.on_frame is not None:
            self.on_frame(t, unix)
        ms = int(round((t - self._boot_t) * 1000.0)) % (1 << 32)
        fresh_t, counts_t = tuple(bool(f) for f in fresh), tuple(int(c) for c in counts)
        if self._streaming:
            ages = self._ages(t, ms)
            line = encode_frame(self._seq, ms, fresh_mask(fresh_t), counts_t, ages)
            fault = None
            if not self._port.plugged:
                fault = "unplugged"
            elif not self._port.listened():
                fault = "no reader"
            elif not self._port.fits(len(line)):
                fault = "overflow"
            elif self._corrupt_n:
                self._corrupt_n -= 1
                line, fault = self._corrupted(line), "corrupted"
            elif self._truncate_n:
                self._truncate_n -= 1
                line, fault = line[: int(self._rng.integers(1, len(line) - 2))], "truncated"
            ages_t = None if ages is None else tuple(ages)
            self.history.append(SentFrame(self._seq, ms, fresh_t, counts_t, fault, ages_t))  # before a reader sees it
            self._port.send(line)
            self._seq = (self._seq + 1) % (1 << 32)
        else:
            self.history.append(SentFrame(self._seq, ms, fresh_t, counts_t, "stopped"))
        self.frames_made += 1
        self._t = t + step
        self._finish_tare()

    def _ages(self, t: float, ms: int) -> list[int] | None:
        """Each channel's age [ms] at the frame made at board time t [s] with millis() ``ms`` (version 2), as the
        firmware counts it: ms minus the millis() when the conversion was read; None for version 1."""
        if self.protocol == 1:
            return None
        read_ms = np.round((self.model.sample_times - self._boot_t) * 1000.0)
        ages = np.clip(ms - read_ms, 0, AGE_MAX).astype(np.int64)
        for c in (*self.model.stuck, *self.model.saturated):  # forced fresh: their value is this frame's
            ages[c] = 0
        return ages.tolist()

    def _corrupted(self, line: bytes) -> bytes:
        """One byte between the ``$`` and the line end replaced by another that is not ``$`` or ``\\n``."""
        position = int(self._rng.integers(1, len(line) - 2))
        choices = [b for b in range(256) if b not in (line[position], 0x24, 0x0A)]
        out = bytearray(line)
        out[position] = choices[int(self._rng.integers(len(choices)))]
        return bytes(out)

    def _finish_tare(self) -> None:
        if self._tare is None or self._t < self._tare[0]:
            return
        _, sums, numbers = self._tare
        self._tare = None
        empty = np.flatnonzero(numbers == 0)
        if empty.size:
            self._port.send(encode_error(f"tare failed: channel {int(empty[0])} no data"))
            return
        mean = sums / numbers
        self._port.send(encode_tare([int(math.copysign(math.floor(abs(m) + 0.5), m)) for m in mean]))

    def _read_commands(self) -> None:
        lines, too_long = self._port.read_lines(COMMAND_LIMIT)
        for raw in lines:
            self._command(raw)
        if too_long:
            self._port.send(encode_error("command too long"))

    def _command(self, raw: bytes) -> None:
        text = raw.decode("ascii", "replace")
        if not text:
            return
        n, sps = self.model.n_channels, self.model.sps
        if text == "ID":
            self._port.send(encode_ident(self.name, self.protocol, n, sps))
        elif text in ("START", "STOP"):
            self._streaming = text == "START"
            self._port.send(encode_ack(text))
        elif text == "TARE":
            self._port.send(encode_ack("TARE"))
            self._tare = (self._t + TARE_WINDOW, np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64))
        else:
            shown = "".join(c if " " <= c <= "~" and c not in "$*" else "?" for c in text[:24])
            self._port.send(encode_error(f"unknown command {shown}"))
