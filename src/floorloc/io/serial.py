"""Reading a board over a serial port: the port opened, read, re-opened when it disappears, and commanded.

``FrameReader`` opens the port with pyserial (a device, a pty path or a pyserial URL), reads what it
delivers into a ``floorloc.io.decoder.FrameDecoder`` (lines parsed and checked, frames stamped with the
host's monotonic clock, every fault counted: what it detects is listed there) and hands the frames out in
order (``read_frame``, ``frames``), newest first (``latest``) or after the backlog a late opening finds
(``skip_backlog``).  Nothing it reads can make it raise.  It raises ``BoardError`` only for what the caller
must decide about: a port that cannot be opened at all, one lost for longer than ``reconnect_timeout``, a
board silent for longer than ``frame_timeout``, a command left unanswered.  A lost port (any
``SerialException`` or ``OSError``) is closed, a ``Gap`` opened, and the port re-opened every
``reconnect_interval`` s; the first frame after it carries ``Status.GAP``.

``ReaderStats`` only grow; ``stats`` returns a copy.  One thread reads; ``stop()`` may be called from any
thread (a signal handler included) and ends ``frames()`` within about ``poll`` seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import re
import select
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import serial

from floorloc.errors import FloorlocError
from floorloc.io.decoder import EVENTS, STUCK_FRAMES, Frame, FrameDecoder, ReaderStats, Status
from floorloc.io.protocol import WRAP, BootMsg, ErrorMsg, IdentMsg, Message, TareMsg

log = logging.getLogger(__name__)

#: The protocol's line speed [baud].
BAUDRATE = 115200
#: Seconds between attempts to re-open a lost port.
RECONNECT_INTERVAL = 0.5
#: Longest a single read blocks [s]: how soon stop() and deadlines are noticed.
POLL = 0.05
#: Most bytes taken from the port in one read.
READ_CHUNK = 1 << 16
#: Most bytes one ``latest()`` drains before it answers (a flood cannot keep it draining forever).
DRAIN_LIMIT = 1 << 20
#: Frames that come after a wait this many times faster than the board's clock made them are still a backlog (a
#: board's buffer emptying at the port's speed, 1000x and more; a fake board runs at most a few tens of times real
#: time).  What is readable at once is a backlog whatever its pace (``FrameReader.skip_backlog``).
BACKLOG_SPEEDUP = 50.0
#: Longest ``skip_backlog`` keeps dropping [s] (a board that floods without end cannot hold it forever).
BACKLOG_LIMIT = 5.0

_COMMAND = re.compile(r"[A-Z]{1,16}")


class BoardError(FloorlocError):
    """The board or its port failed in a way the caller must handle (the message is one line)."""


@dataclass(frozen=True)
class Gap:
    """A stretch without the port: start and end [s, monotonic]; end is None while it lasts."""

    start: float
    end: float | None
    reason: str

    @property
    def duration(self) -> float | None:
        return None if self.end is None else self.end - self.start


class FrameReader:
    """Frames from a board on a serial port.

    port: a device path (``/dev/ttyACM0``), a pty or symlink path, or a pyserial URL; n_channels: the
    expected N (frames with another N are corrupted), or None to learn it from the board;
    reconnect_interval [s] between attempts to re-open a lost port; reconnect_timeout [s]: BoardError
    once the port has been gone this long (None: keep trying); frame_timeout [s]: BoardError when the open
    port delivers no frame this long (None: wait); stuck_frames: see ``floorloc.io.decoder``; poll [s]: the
    longest one read blocks; clock: the host clock stamped on frames.

    Use as a context manager, or call ``open()`` and ``close()``.  ``frames()`` iterates; ``read_frame()``
    returns the next frame in order, ``latest()`` the newest (skipping, counted).
    """

    def __init__(
        self,
        port: str,
        *,
        n_channels: int | None = None,
        baudrate: int = BAUDRATE,
        reconnect_interval: float = RECONNECT_INTERVAL,
        reconnect_timeout: float | None = None,
        frame_timeout: float | None = None,
        stuck_frames: int = STUCK_FRAMES,
        poll: float = POLL,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.port = str(port)
        self.baudrate = baudrate
        self.reconnect_interval = reconnect_interval
        self.reconnect_timeout = reconnect_timeout
        self.frame_timeout = frame_timeout
        self.stuck_frames = stuck_frames
        self.poll = poll
        self._clock = clock
        self._decoder = FrameDecoder(self.port, n_channels=n_channels, stuck_frames=stuck_frames)
        self._stats = self._decoder.stats  # the decoder's counters, and the reader's own (reconnects, skipped, backlog)
        self._queue = self._decoder.frames  # good frames not yet returned, oldest first
        self._replies = self._decoder.replies
        #: The board's ``E`` lines: (host time [s], text), the last 100.
        self.board_errors = self._decoder.board_errors
        self._serial: serial.SerialBase | None = None
        self._stop = threading.Event()
        self._gaps: list[Gap] = []
        self._last_frame_at = 0.0
        self._lost_at: float | None = None
        self._next_retry = 0.0

    # ------------------------------------------------------------------ port

    def open(self) -> FrameReader:
        """Open the port; BoardError if it cannot be opened."""
        if self._serial is None and self._lost_at is None:
            try:
                self._serial = self._open_port()
            except (serial.SerialException, OSError, ValueError) as exc:
                raise BoardError(f"{self.port}: cannot open ({_reason(exc)})") from None
            self._last_frame_at = self._clock()
        return self

    def close(self) -> None:
        """Close the port (the stats stay)."""
        if self._serial is not None:
            _close_quietly(self._serial)
            self._serial = None

    def __enter__(self) -> FrameReader:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def stop(self) -> None:
        """Ask the reader to stop, for good: ``frames()`` ends at once and ``read_frame`` / ``latest`` return None
        (frames already received but not returned stay counted in ``stats`` and ``queued``).  Thread-safe."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    @property
    def stats(self) -> ReaderStats:
        """A copy of the counters."""
        return self._stats.copy()

    @property
    def gaps(self) -> list[Gap]:
        """Every stretch without the port, oldest first."""
        return list(self._gaps)

    @property
    def n_channels(self) -> int | None:
        return self._decoder.n_channels

    @property
    def ident(self) -> IdentMsg | None:
        """The board's latest ``I`` line (the answer to ``ID``), None before one."""
        return self._decoder.ident

    @property
    def boot(self) -> BootMsg | None:
        """The board's latest ``B`` line, None before one."""
        return self._decoder.boot

    @property
    def queued(self) -> int:
        """Frames received and counted in ``stats`` but not yet returned."""
        return len(self._queue)

    # ------------------------------------------------------------------ frames

    def read_frame(self, timeout: float | None = None) -> Frame | None:
        """The next frame in order, waiting up to ``timeout`` s (None: until one comes); None on timeout or stop."""
        deadline = None if timeout is None else self._clock() + timeout
        while not self._queue or self._stop.is_set():
            if self._stop.is_set() or (deadline is not None and self._clock() >= deadline):
                return None
            self._pump(block=True)
        return self._queue.popleft()

    def latest(self, timeout: float | None = None) -> Frame | None:
        """The newest frame, skipping older ones, so a slow consumer never falls behind.

        Drains what the port holds (every frame is still parsed and counted), returns the newest frame and
        counts the others in ``stats.skipped``; the returned frame carries ``Status.SKIPPED``, ``skipped``,
        and the event flags (dropped, reset, gap, corrupted) and ``dropped`` of the frames it passed over.
        Waits up to ``timeout`` s (None: until one comes) if none is there; None on timeout or stop.
        """
        if self._stop.is_set():
            return None
        self._drain()
        if not self._queue:
            frame = self.read_frame(timeout)
            if frame is None:
                return None
            self._queue.appendleft(frame)
            self._drain()
        return self._take_newest()

    def skip_backlog(self, timeout: float | None = None, limit: float = BACKLOG_LIMIT) -> Frame | None:
        """The first current frame, after dropping the frames that were already waiting on the port.

        A port held open but not read, or opened on a board that has been sending, holds a backlog: the OS's
        buffer (pyserial discards what it held at the opening, not what was still on its way) and what the
        board still had to send.  A backlog is there without waiting.  Frames are dropped while (a) more are
        readable at once, without waiting (whatever the host's pace: a slow host only reads them later), or
        (b) what comes within a poll once the port is empty is more than a couple of frame periods ahead, on
        the board's clock, of what BACKLOG_SPEEDUP times the host time since the previous frame allows (a
        board's own buffer still emptying at the port's speed).  They are counted in ``stats.backlog``, not
        ``skipped``.  The frame returned carries the event flags (dropped, reset, gap, corrupted) of those
        it passed over.  Waits up to ``timeout`` s (None: until one comes) for a first frame; None on
        timeout or stop.
        """
        held = self.read_frame(timeout)
        if held is None:
            return None
        passed: list[Frame] = []
        start = self._clock()
        while not self._stop.is_set() and self._clock() - start < limit:
            self._drain()
            if not self._queue:
                self._pump(block=True)  # the port is empty: what comes within a poll tells the rest
                self._drain()
                if not self._queue:
                    break  # nothing more within a poll: the held frame was current
                newest = self._queue[-1]
                board_s = ((newest.board_ms - held.board_ms) % WRAP) / 1000.0
                host_s = max(newest.host_time - held.host_time, 0.0)
                if board_s <= BACKLOG_SPEEDUP * host_s + 2 * board_s / len(self._queue):
                    break  # frames come about as fast as the board makes them: caught up
            passed += [held, *list(self._queue)[:-1]]
            held = self._queue[-1]
            self._queue.clear()
        if not passed:
            return held
        self._stats.backlog += len(passed)
        events, dropped = Status.OK, held.dropped
        for frame in passed:
            events |= frame.status & EVENTS
            dropped += frame.dropped
        log.info("%s: dropped a backlog of %d frames waiting on the port", self.port, len(passed))
        return dataclasses.replace(held, status=held.status | events, dropped=dropped)

    def frames(self, max_frames: int | None = None, keep_up: bool = False) -> Iterator[Frame]:
        """Iterate frames until ``max_frames`` have been yielded or ``stop()`` is called.

        keep_up: each step yields ``latest()`` (for live use: skip rather than fall behind) instead of the
        next frame in order (for recording: every good frame).
        """
        count = 0
        while max_frames is None or count < max_frames:
            frame = self.latest() if keep_up else self.read_frame()
            if frame is None:
                return
            count += 1
            yield frame

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    # ------------------------------------------------------------------ commands

    def send_command(self, command: str) -> None:
        """Send one command line (``ID``, ``START``, ``STOP``, ``TARE``); BoardError if the port is gone."""
        if not isinstance(command, str) or not _COMMAND.fullmatch(command):
            raise ValueError(f"a command is 1-16 upper-case letters (got {command!r})")
        if self._serial is None:
            raise BoardError(f"{self.port}: cannot send {command}: the port is not open")
        try:
            self._serial.write(command.encode("ascii") + b"\n")
        except (serial.SerialException, OSError) as exc:
            self._lose(exc)
            raise BoardError(f"{self.port}: cannot send {command}: {_reason(exc)}") from None

    def identify(self, timeout: float = 3.0, resend: float = 1.0) -> IdentMsg:
        """Ask the board who it is (``ID``, resent every ``resend`` s: a board may still be booting).

        Frames that arrive meanwhile are kept for ``read_frame``.  BoardError without an answer in ``timeout`` s.
        """
        self._forget(IdentMsg)
        deadline = self._clock() + timeout
        while True:
            if self._serial is not None:
                self.send_command("ID")
            reply = self._wait_reply(lambda m: isinstance(m, IdentMsg), min(deadline, self._clock() + resend))
            if reply is not None:
                return reply
            if self._clock() >= deadline or self._stop.is_set():
                raise BoardError(f"{self.port}: no answer to ID within {timeout:g} s")

    def tare(self, timeout: float = 5.0) -> np.ndarray:
        """Ask the board to average every channel (``TARE``, about 1 s) -> the mean raw counts (N,) int64.

        Frames keep coming and are kept for ``read_frame``.  BoardError if the board reports a tare error
        or does not answer in ``timeout`` s.
        """
        self._forget(TareMsg)
        self.send_command("TARE")
        reply = self._wait_reply(
            lambda m: isinstance(m, TareMsg) or (isinstance(m, ErrorMsg) and m.text.lower().startswith("tare")),
            self._clock() + timeout,
        )
        if reply is None:
            raise BoardError(f"{self.port}: no answer to TARE within {timeout:g} s")
        if isinstance(reply, ErrorMsg):
            raise BoardError(f"{self.port}: the board says: {reply.text}")
        offsets = np.array(reply.offsets, dtype=np.int64)
        n = self._decoder.n_channels
        if n is not None and len(offsets) != n:
            raise BoardError(f"{self.port}: tare answer has {len(offsets)} channels, frames have {n}")
        return offsets

    def _forget(self, kind) -> None:
        for msg in [m for m in self._replies if isinstance(m, kind)]:
            self._replies.remove(msg)

    def _wait_reply(self, wanted: Callable[[Message], bool], deadline: float) -> Message | None:
        while True:
            for msg in self._replies:
                if wanted(msg):
                    self._replies.remove(msg)
                    return msg
            if self._clock() >= deadline or self._stop.is_set():
                return None
            self._pump(block=True)

    # ------------------------------------------------------------------ reading

    def _pump(self, block: bool) -> int:
        """Read what the port has (waiting up to ``poll`` for a first byte if ``block``), or try to re-open
        it -> the number of bytes read."""
        if self._serial is None:
            if self._lost_at is None:
                raise BoardError(f"{self.port}: the reader is not open")
            self._reopen(block)
            return 0
        try:
            waiting = self._serial.in_waiting
            if not waiting and not block and _readable(self._serial):
                # The tty's count lags what the kernel has yet to hand it (a pty's or a USB driver's buffer);
                # poll hands it over: "readable at once" then includes it.
                waiting = max(self._serial.in_waiting, 1)
            if waiting:
                data = self._serial.read(min(waiting, READ_CHUNK))
            elif block:
                data = self._serial.read(1)  # blocks up to poll
                more = self._serial.in_waiting if data else 0
                if more:
                    data += self._serial.read(min(more, READ_CHUNK))
            else:
                data = b""
        except (serial.SerialException, OSError) as exc:
            self._lose(exc)
            return 0
        now = self._clock()
        if data and self._decoder.feed(data, now):
            self._last_frame_at = now
        if self.frame_timeout is not None and now - self._last_frame_at > self.frame_timeout:
            raise BoardError(f"{self.port}: no frame for {now - self._last_frame_at:.1f} s")
        return len(data)

    def _drain(self) -> None:
        """Take everything the port holds now, without waiting (at most DRAIN_LIMIT bytes)."""
        taken = 0
        while taken < DRAIN_LIMIT and self._serial is not None:
            got = self._pump(block=False)
            if not got:
                break
            taken += got

    def _take_newest(self) -> Frame:
        newest = self._queue.pop()
        skipped = list(self._queue)
        self._queue.clear()
        if not skipped:
            return newest
        events, dropped = Status.OK, newest.dropped
        for frame in skipped:
            events |= frame.status & EVENTS
            dropped += frame.dropped
        self._stats.skipped += len(skipped)
        return dataclasses.replace(
            newest,
            status=newest.status | events | Status.SKIPPED,
            dropped=dropped,
            skipped=newest.skipped + len(skipped) + sum(f.skipped for f in skipped),
        )

    # ------------------------------------------------------------------ losing and re-opening the port

    def _open_port(self) -> serial.SerialBase:
        return serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=self.poll)

    def _lose(self, exc: BaseException) -> None:
        now = self._clock()
        log.warning("%s: lost the port (%s); re-opening every %g s", self.port, _reason(exc), self.reconnect_interval)
        if self._serial is not None:
            _close_quietly(self._serial)
        self._serial = None
        self._decoder.cut_off()
        self._lost_at = now
        self._next_retry = now
        self._gaps.append(Gap(now, None, _reason(exc)))

    def _reopen(self, block: bool) -> None:
        now = self._clock()
        if self.reconnect_timeout is not None and now - self._lost_at > self.reconnect_timeout:
            raise BoardError(f"{self.port}: port lost for more than {self.reconnect_timeout:g} s")
        if now < self._next_retry:
            if block:
                self._stop.wait(min(self._next_retry - now, self.poll))
            return
        try:
            self._serial = self._open_port()
        except (serial.SerialException, OSError, ValueError):
            self._next_retry = now + self.reconnect_interval
            if block:
                self._stop.wait(min(self.reconnect_interval, self.poll))
            return
        now = self._clock()
        self._stats.reconnects += 1
        self._decoder.mark(Status.GAP)
        gap = self._gaps[-1]
        self._gaps[-1] = dataclasses.replace(gap, end=now)
        log.warning("%s: port back after %.2f s", self.port, now - gap.start)
        self._lost_at = None
        self._last_frame_at = now


def _readable(port) -> bool:
    """Whether the port has bytes to read now, by poll (ports without a file descriptor: False)."""
    try:
        return bool(select.select([port.fileno()], [], [], 0)[0])
    except (AttributeError, OSError, ValueError, serial.SerialException):
        return False


def _close_quietly(port) -> None:
    with contextlib.suppress(serial.SerialException, OSError):
        port.close()


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
