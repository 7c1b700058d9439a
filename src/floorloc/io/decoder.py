"""A board's bytes -> validated frames, with no port: every line checked, every fault detected and counted.

``FrameDecoder`` takes bytes as a port delivers them, splits them into lines, parses each with
``floorloc.io.protocol.parse_line`` and turns frame lines into ``Frame`` objects stamped with the host time
the caller gives.  Nothing it is fed can make it raise: a bad line is counted (``ReaderStats``) and skipped.
``floorloc.io.serial.FrameReader`` feeds it from a serial port; what it detects, per frame (``Frame.status``,
a ``Status`` flag set) and in total (``ReaderStats``):

- corrupted lines: anything from a ``$`` that does not parse (bad CRC, cut short, ...); bytes before the
  first ``$`` of a line are garbage.  A message cut short and glued to the next line is tried on its own,
  so the next message is kept.  One corrupted byte turned into a ``$`` makes two corrupted messages.
- dropped frames: a ``seq`` gap, the gap summed;
- board resets: a ``B`` line after the first message, or a ``seq`` or ``ms`` that goes back (the ``B``
  line lost); the frames the board sent before the first one received after a reset count as dropped;
- stale channels (fresh bit clear), saturated channels (a count at an HX711 rail), stuck channels (the
  same count in ``stuck_frames`` fresh frames in a row; a live load cell's noise is hundreds of counts,
  so even two equal conversions are rare);
- duplicated frames (the same seq and ms again): counted and discarded;
- version 2 frames (``G`` lines) whose ages contradict their fresh bits (a fresh channel older than the time
  since the previous frame): counted in ``bad_ages``, the frame kept without its ages;
- what its caller saw of the port: a gap (``mark(Status.GAP)``, carried by the next frame) and a line cut
  off when the port was lost (``cut_off``).

Channels are counted from 0, as everywhere.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from floorloc.io.protocol import (
    COUNT_MAX,
    COUNT_MIN,
    MAX_LINE,
    WRAP,
    BootMsg,
    ErrorMsg,
    FrameError,
    FrameMsg,
    IdentMsg,
    Message,
    parse_line,
)

log = logging.getLogger(__name__)

#: Fresh frames in a row with one unchanged count that make a channel stuck (0.5 s at 20 Hz).
STUCK_FRAMES = 10


class Status(enum.IntFlag):
    """What was wrong with a frame, or just before it.  ``int(status)`` is what a recording stores."""

    OK = 0
    STALE = 1  # a channel's fresh bit is clear: it repeats its previous value
    SATURATED = 2  # a channel reads an HX711 rail (Frame.saturated)
    STUCK = 4  # a channel has repeated one count for stuck_frames fresh frames (Frame.stuck)
    DROPPED = 8  # Frame.dropped frames are missing just before this one (a seq gap)
    RESET = 16  # the board restarted just before this frame
    GAP = 32  # the port was lost and re-opened just before this frame
    CORRUPTED = 64  # corrupted lines arrived since the previous frame
    SKIPPED = 128  # the reader skipped Frame.skipped frames just before this one to keep up


#: Flags about what happened before a frame: a frame that is skipped hands them on to the next one returned.
EVENTS = Status.DROPPED | Status.RESET | Status.GAP | Status.CORRUPTED


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame as the host received it.

    host_time [s]: ``time.monotonic()`` when the bytes that completed its line were read; seq, board_ms:
    the board's frame number and millis() (both wrap at 2**32); counts (N,) int64: raw signed 24-bit
    HX711 counts; fresh (N,) bool: a new conversion since the previous frame; status: ``Status`` flags;
    saturated, stuck (N,) bool; dropped: frames missing just before it; skipped: frames the reader
    skipped just before it (``latest``); ages (N,) int64 [ms] (version 2 boards, else None): how long before
    board_ms each channel's value was read (``sample_ms``).  The arrays are read-only.
    """

    host_time: float
    seq: int
    board_ms: int
    counts: np.ndarray
    fresh: np.ndarray
    status: Status
    saturated: np.ndarray
    stuck: np.ndarray
    dropped: int = 0
    skipped: int = 0
    ages: np.ndarray | None = None

    @property
    def n_channels(self) -> int:
        return len(self.counts)

    @property
    def sample_ms(self) -> np.ndarray | None:
        """(N,) int64: the board's millis() when each channel's value was read (a conversion is the load
        averaged over the 1/sps before it ended, and the board reads it within about 1 ms of its end);
        wraps at 2**32 as board_ms; None from a version 1 board."""
        if self.ages is None:
            return None
        return (self.board_ms - self.ages) % WRAP


@dataclass
class ReaderStats:
    """What the reader has seen since it was created; nothing here is ever reset.

    frames: good frames received (returned or skipped); corrupted: messages that failed to parse, with
    ``corrupt_reasons`` {reason: count}; dropped: frames missing from seq gaps; duplicates: repeated
    frames discarded; stale_channels, saturated_channels, stuck_channels: channel-frames that were stale,
    saturated, stuck; stuck_events: times a channel became stuck; resets: board restarts; reconnects:
    times a lost port was re-opened; garbage_bytes: bytes outside any message; skipped: good frames
    ``latest`` passed over to keep up; backlog: good frames that were already waiting on the port when
    ``skip_backlog`` was called, dropped (not ``skipped``: no consumer fell behind); board_errors: ``E`` lines;
    bad_ages: version 2 frames whose ages contradict their fresh bits (kept, without their ages).
    """

    frames: int = 0
    corrupted: int = 0
    dropped: int = 0
    duplicates: int = 0
    stale_channels: int = 0
    saturated_channels: int = 0
    stuck_channels: int = 0
    stuck_events: int = 0
    resets: int = 0
    reconnects: int = 0
    garbage_bytes: int = 0
    skipped: int = 0
    backlog: int = 0
    board_errors: int = 0
    bad_ages: int = 0
    corrupt_reasons: dict[str, int] = field(default_factory=dict)

    def copy(self) -> ReaderStats:
        return dataclasses.replace(self, corrupt_reasons=dict(self.corrupt_reasons))

    def summary(self) -> str:
        """One line: the frame count and every non-zero counter, e.g. ``1200 frames, 3 corrupted (bad CRC 3)``."""
        parts = [f"{self.frames} frames"]
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("frames", "corrupt_reasons") or not value:
                continue
            text = f"{value} {f.name.replace('_', ' ')}"
            if f.name == "corrupted" and self.corrupt_reasons:
                text += " (" + ", ".join(f"{r} {n}" for r, n in sorted(self.corrupt_reasons.items())) + ")"
            parts.append(text)
        return ", ".join(parts)


class FrameDecoder:
    """A board's byte stream -> ``Frame`` objects and the board's other messages, every fault counted.

    name: what log messages call the board (its port); n_channels: the expected N (frames with another N are
    corrupted), or None to learn it from the board; stuck_frames: see the module docstring.

    ``feed(data, now)`` takes bytes as they arrive.  Good frames go to ``frames`` (oldest first, for the
    caller to take), every other message to ``replies`` (the last 64), ``E`` texts to ``board_errors``
    ((host time, text), the last 100); ``ident`` and ``boot`` are the latest ``I`` and ``B`` lines; ``stats``
    counts everything and only grows.  Not thread-safe.
    """

    def __init__(self, name: str, *, n_channels: int | None = None, stuck_frames: int = STUCK_FRAMES):
        if stuck_frames < 2:
            raise ValueError(f"stuck_frames must be >= 2 (got {stuck_frames})")
        self.name = name
        self.stuck_frames = stuck_frames
        self.stats = ReaderStats()
        self.frames: deque[Frame] = deque()
        self.replies: deque[Message] = deque(maxlen=64)
        self.board_errors: deque[tuple[float, str]] = deque(maxlen=100)
        self.ident: IdentMsg | None = None
        self.boot: BootMsg | None = None
        self._n_fixed = n_channels is not None
        self._n: int | None = None
        self._buf = bytearray()
        self._pending = Status.OK  # events waiting for the next frame
        self._last_seq: int | None = None
        self._last_ms = 0
        self._after_boot = False  # a B line came: the next frame's seq counts the frames since boot
        self._seen_message = False
        if n_channels is not None:
            self._set_channels(int(n_channels))

    @property
    def n_channels(self) -> int | None:
        return self._n

    def feed(self, data: bytes, now: float) -> int:
        """Take bytes read at host time ``now`` [s] -> the number of good frames they completed."""
        before = self.stats.frames
        self._feed(data, now)
        return self.stats.frames - before

    def mark(self, status: Status) -> None:
        """Flag an event (``Status.GAP``: the port was lost and re-opened) on the next frame."""
        self._pending |= status

    def cut_off(self) -> None:
        """The stream broke (the port was lost): an unfinished message is corrupted, other bytes garbage."""
        if b"$" in self._buf:
            self._corrupt("cut off by the lost port", "a line cut off when the port was lost")
        else:
            self.stats.garbage_bytes += len(self._buf)
        self._buf.clear()

    def _feed(self, data: bytes, now: float) -> None:
        buf = self._buf
        buf += data
        start = 0
        while (end := buf.find(b"\n", start)) >= 0:
            self._line(bytes(buf[start : end + 1]), now)
            start = end + 1
        del buf[:start]
        if len(buf) > MAX_LINE:  # no line end in sight: give up on these bytes and resynchronize
            self._line(bytes(buf), now)
            buf.clear()

    def _line(self, raw: bytes, now: float) -> None:
        content = raw[:-1] if raw.endswith(b"\n") else raw
        if content.endswith(b"\r"):
            content = content[:-1]
        first = content.find(b"$")
        if first < 0:
            self.stats.garbage_bytes += len(content)
            return
        self.stats.garbage_bytes += first
        if content.count(b"$") == 1:
            starts = [first]
        else:  # a message cut short and glued to the next: try each piece
            starts = [i for i in range(first, len(content)) if content[i] == 0x24]
        for k, s in enumerate(starts):
            last = k == len(starts) - 1
            piece = raw[s:] if last else content[s : starts[k + 1]]
            try:
                msg = parse_line(piece)
            except FrameError as exc:
                self._corrupt(exc.reason, str(exc))
            else:
                self._dispatch(msg, now)

    def _corrupt(self, reason: str, detail: str) -> None:
        self.stats.corrupted += 1
        self.stats.corrupt_reasons[reason] = self.stats.corrupt_reasons.get(reason, 0) + 1
        self._pending |= Status.CORRUPTED
        log.debug("%s: corrupted line: %s", self.name, detail)

    def _dispatch(self, msg: Message, now: float) -> None:
        seen_before, self._seen_message = self._seen_message, True
        if isinstance(msg, FrameMsg):
            self._frame(msg, now)
            return
        if isinstance(msg, BootMsg):
            self.boot = msg
            if seen_before:
                self.stats.resets += 1
                self._pending |= Status.RESET
                log.warning("%s: the board restarted (B line)", self.name)
            self._last_seq = None
            self._after_boot = True
            self._adopt_channels(msg.n_channels, "B")
        elif isinstance(msg, IdentMsg):
            self.ident = msg
            self._adopt_channels(msg.n_channels, "I")
        elif isinstance(msg, ErrorMsg):
            self.stats.board_errors += 1
            self.board_errors.append((now, msg.text))
            log.warning("%s: the board reports: %s", self.name, msg.text)
        self.replies.append(msg)

    def _adopt_channels(self, n: int, where: str) -> None:
        if self._n == n:
            return
        if self._n is None or not self._n_fixed:
            if self._n is not None:
                log.warning("%s: the board now has %d channels (was %d)", self.name, n, self._n)
            self._set_channels(n)
        else:
            log.warning("%s: the %s line says %d channels, expected %d", self.name, where, n, self._n)

    def _set_channels(self, n: int) -> None:
        self._n = n
        self._reset_channel_state()

    def _reset_channel_state(self) -> None:
        n = self._n or 0
        self._run_value = np.zeros(n, dtype=np.int64)
        self._run_length = np.zeros(n, dtype=np.int64)
        self._was_stuck = np.zeros(n, dtype=bool)
        self._was_saturated = np.zeros(n, dtype=bool)

    def _frame(self, msg: FrameMsg, now: float) -> None:
        n = len(msg.counts)
        if self._n is None:
            self._set_channels(n)
        elif n != self._n:
            if not self.stats.corrupt_reasons.get("channel count changed"):
                log.warning("%s: frames have %d channels, expected %d: counted as corrupted", self.name, n, self._n)
            self._corrupt("channel count changed", f"frame {msg.seq} has {n} channels, expected {self._n}")
            return
        status, dropped = self._pending, 0
        previous_ms = None if self._last_seq is None or (msg.seq - self._last_seq) % WRAP != 1 else self._last_ms
        if self._last_seq is None:
            if self._after_boot:
                dropped = msg.seq  # frames the board sent after its B line that we never saw
        else:
            step = (msg.seq - self._last_seq) % WRAP
            clock_back = (msg.ms - self._last_ms) % WRAP >= WRAP // 2
            if step == 0 and msg.ms == self._last_ms:
                self.stats.duplicates += 1
                return
            if step == 0 or step >= WRAP // 2 or clock_back:  # went back: a restart whose B line we lost
                self.stats.resets += 1
                status |= Status.RESET
                dropped = msg.seq
                self._reset_channel_state()
                log.warning("%s: the board restarted (seq %d after %d)", self.name, msg.seq, self._last_seq)
            else:
                dropped = step - 1
        if dropped:
            status |= Status.DROPPED
            self.stats.dropped += dropped
        self._last_seq, self._last_ms, self._after_boot = msg.seq, msg.ms, False

        counts = np.array(msg.counts, dtype=np.int64)
        fresh = np.array(msg.fresh, dtype=bool)
        saturated = (counts == COUNT_MAX) | (counts == COUNT_MIN)
        repeat = fresh & ~saturated & (counts == self._run_value)
        run = np.where(saturated, 0, np.where(repeat, self._run_length + 1, 1))
        self._run_length = np.where(fresh, run, self._run_length)
        self._run_value = np.where(fresh, counts, self._run_value)
        stuck = self._run_length >= self.stuck_frames
        self._warn_onsets(stuck, self._was_stuck, "stuck at one count")
        self.stats.stuck_events += int(np.count_nonzero(stuck & ~self._was_stuck))
        self._warn_onsets(saturated, self._was_saturated, "saturated")
        self._was_stuck, self._was_saturated = stuck, saturated

        stale = int(n - np.count_nonzero(fresh))
        n_saturated, n_stuck = int(np.count_nonzero(saturated)), int(np.count_nonzero(stuck))
        for flag, count in ((Status.STALE, stale), (Status.SATURATED, n_saturated), (Status.STUCK, n_stuck)):
            if count:
                status |= flag
        s = self.stats
        s.frames += 1
        s.stale_channels += stale
        s.saturated_channels += n_saturated
        s.stuck_channels += n_stuck
        ages = self._ages(msg, fresh, previous_ms)
        for a in (counts, fresh, saturated, stuck) + ((ages,) if ages is not None else ()):
            a.setflags(write=False)
        self.frames.append(
            Frame(now, msg.seq, msg.ms, counts, fresh, Status(status), saturated, stuck, dropped, ages=ages)
        )
        self._pending = Status.OK

    def _ages(self, msg: FrameMsg, fresh: np.ndarray, previous_ms: int | None) -> np.ndarray | None:
        """A G line's ages, or None: a fresh channel cannot be older than the previous frame (its ms)."""
        if msg.ages is None:
            return None
        ages = np.array(msg.ages, dtype=np.int64)
        if previous_ms is not None:
            gap = (msg.ms - previous_ms) % WRAP
            bad = np.flatnonzero(fresh & (ages > gap))
            if bad.size:
                if not self.stats.bad_ages:
                    log.warning(
                        "%s: frame %d: channel %d is fresh but %d ms old, %d ms after the previous frame: "
                        "ages dropped (counted in bad ages)",
                        self.name,
                        msg.seq,
                        bad[0],
                        ages[bad[0]],
                        gap,
                    )
                self.stats.bad_ages += 1
                return None
        return ages

    def _warn_onsets(self, now_on: np.ndarray, before: np.ndarray, what: str) -> None:
        for c in np.flatnonzero(now_on & ~before):
            log.warning("%s: channel %d %s", self.name, c, what)  # channels count from 0, as everywhere
