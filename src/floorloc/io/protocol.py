"""The board's serial line protocol (docs/protocol.md, versions 1 and 2): pure encoders and a strict parser.

A board line is ``$<type>,<field>,...*<crc>\\r\\n``: ASCII, at most ``MAX_LINE`` bytes with its line end, the CRC
being CRC-16/CCITT-FALSE of the bytes between ``$`` and ``*`` as four upper-case hex digits.  ``parse_line``
turns one such line into a small frozen message (``FrameMsg``, ``BootMsg``, ``IdentMsg``, ``AckMsg``,
``TareMsg``, ``ErrorMsg``) and raises nothing but ``FrameError`` for malformed bytes, whatever they are.
A version 2 board sends its frames as ``G`` lines: an ``F`` line's fields plus each channel's age [ms], how
long before the frame its value was converted (``FrameMsg.ages``; None for a version 1 ``F`` line).
The encoders write exactly what the firmware writes; they raise ``ValueError`` for values the protocol
cannot carry (a programming error, not bad input).
"""

from __future__ import annotations

import binascii
import re
from collections.abc import Sequence
from dataclasses import dataclass

from floorloc.errors import FloorlocError

#: Protocol version the board reports in its ``B`` and ``I`` lines (what this package's boards speak).
VERSION = 2
#: Every version this package reads: 1 (``F`` frames), 2 (``G`` frames, with each channel's age).
VERSIONS = (1, 2)
#: Longest board line [bytes], ``$`` to ``\n`` inclusive (a 16-channel ``G`` line is at most 277).
MAX_LINE = 300
#: Largest age [ms] a ``G`` line carries: a channel silent longer says 65535 (and its fresh bit is clear).
AGE_MAX = 65535
#: Most channels one board may have (a 16-bit fresh mask; a full frame line stays under MAX_LINE).
MAX_CHANNELS = 16
#: Raw HX711 counts: a signed 24-bit value.
COUNT_MIN, COUNT_MAX = -(1 << 23), (1 << 23) - 1
#: The HX711 clamps at its rails: a channel reading either value is saturated.
SATURATED = (COUNT_MAX, COUNT_MIN)
#: ``seq`` and ``ms`` wrap at 2**32.
WRAP = 1 << 32

_UINT = re.compile(rb"[0-9]{1,10}")
_INT = re.compile(rb"-?[0-9]{1,10}")
_HEX = re.compile(rb"[0-9A-F]{1,4}")
_CRC = re.compile(rb"[0-9A-F]{4}")
_NAME = re.compile(rb"[A-Za-z0-9._-]{1,32}")
_WORD = re.compile(rb"[A-Z]{1,16}")


class FrameError(FloorlocError):
    """A board line that is not a valid message.

    reason: a short fixed phrase, one of ``REASONS`` (what readers count); ``str(err)`` adds the detail.
    """

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason} ({detail})" if detail else reason)


#: Every FrameError reason parse_line gives.
REASONS = (
    "too long",
    "missing '$'",
    "missing '*'",
    "bad CRC field",
    "non-ASCII",
    "bad CRC",
    "stray '$' or '*'",
    "unknown type",
    "bad field count",
    "not an integer",
    "out of range",
    "bad text",
)


# ----------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class FrameMsg:
    """``F`` (version 1) or ``G`` (version 2): one frame.  seq and ms (the board's millis()) wrap at 2**32;
    fresh[i]: channel i delivered a new conversion since the previous frame; counts[i]: its raw signed 24-bit
    HX711 count; ages[i] (``G`` only, else None): ms from channel i's conversion being read to ms, 0..AGE_MAX."""

    seq: int
    ms: int
    fresh: tuple[bool, ...]
    counts: tuple[int, ...]
    ages: tuple[int, ...] | None = None


@dataclass(frozen=True)
class BootMsg:
    """``B``: the board (re)started."""

    version: int
    n_channels: int
    sps: int


@dataclass(frozen=True)
class IdentMsg:
    """``I``: the answer to ``ID``."""

    name: str
    version: int
    n_channels: int
    sps: int


@dataclass(frozen=True)
class AckMsg:
    """``A``: the board accepted ``command``."""

    command: str


@dataclass(frozen=True)
class TareMsg:
    """``T``: each channel's mean raw count over the tare window."""

    offsets: tuple[int, ...]


@dataclass(frozen=True)
class ErrorMsg:
    """``E``: an error the board reports (free text)."""

    text: str


Message = FrameMsg | BootMsg | IdentMsg | AckMsg | TareMsg | ErrorMsg


# ----------------------------------------------------------------------------- CRC


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, no final xor): b"123456789" -> 0x29B1.

    The standard library's ``binascii.crc_hqx`` is this CRC given the initial value 0xFFFF."""
    return binascii.crc_hqx(data, 0xFFFF)


# ----------------------------------------------------------------------------- encoding


def encode_line(payload: str | bytes) -> bytes:
    """Wrap a payload (``F,1,2,...``: the bytes between ``$`` and ``*``) into a board line with its CRC.

    No check of the payload's content: the fake board uses it to send malformed messages on purpose.
    """
    body = payload.encode("ascii") if isinstance(payload, str) else bytes(payload)
    return b"$" + body + b"*%04X\r\n" % crc16(body)


def fresh_mask(fresh: Sequence[bool]) -> int:
    """Fresh flags (N,) -> the bit mask of an ``F`` line (bit i: channel i, counted from 0)."""
    return sum(1 << i for i, f in enumerate(fresh) if f)


def encode_frame(seq: int, ms: int, fresh_mask: int, counts: Sequence[int], ages: Sequence[int] | None = None) -> bytes:
    """An ``F`` line, or with ``ages`` a ``G`` line (version 2).  seq, ms in [0, 2**32); fresh_mask in [0, 2**N);
    counts (N,) signed 24-bit, 1 <= N <= 16; ages (N,) [ms] integers in [0, AGE_MAX]."""
    n = _check_channels(counts)
    _check_uint("seq", seq, WRAP)
    _check_uint("ms", ms, WRAP)
    _check_uint("fresh_mask", fresh_mask, 1 << n)
    head = f"{int(seq)},{int(ms)},{int(fresh_mask):X}," + ",".join(_counts(counts))
    if ages is None:
        return encode_line("F," + head)
    if len(ages) != n:
        raise ValueError(f"ages must have one value per channel ({n}), got {len(ages)}")
    for a in ages:
        _check_uint("age", a, AGE_MAX + 1)
    return encode_line("G," + head + "," + ",".join(str(int(a)) for a in ages))


def encode_boot(version: int, n_channels: int, sps: int) -> bytes:
    """A ``B`` line."""
    _check_uint("version", version, WRAP)
    _check_n(n_channels)
    _check_sps(sps)
    return encode_line(f"B,{int(version)},{int(n_channels)},{int(sps)}")


def encode_ident(name: str, version: int, n_channels: int, sps: int) -> bytes:
    """An ``I`` line; name: 1-32 of ``A-Z a-z 0-9 . _ -``."""
    if not isinstance(name, str) or not _NAME.fullmatch(name.encode("ascii", "replace")):
        raise ValueError(f"board name must be 1-32 of A-Z a-z 0-9 . _ - (got {name!r})")
    _check_uint("version", version, WRAP)
    _check_n(n_channels)
    _check_sps(sps)
    return encode_line(f"I,{name},{int(version)},{int(n_channels)},{int(sps)}")


def encode_ack(command: str) -> bytes:
    """An ``A`` line; command: 1-16 upper-case letters."""
    if not isinstance(command, str) or not _WORD.fullmatch(command.encode("ascii", "replace")):
        raise ValueError(f"command must be 1-16 upper-case letters (got {command!r})")
    return encode_line(f"A,{command}")


def encode_tare(offsets: Sequence[int]) -> bytes:
    """A ``T`` line; offsets (N,) signed 24-bit counts."""
    _check_channels(offsets)
    return encode_line("T," + ",".join(_counts(offsets)))


def encode_error(text: str) -> bytes:
    """An ``E`` line; text: 1-64 printable ASCII characters other than ``$`` and ``*`` (spaces and commas allowed)."""
    if not isinstance(text, str) or not _is_text(text.encode("ascii", "replace")):
        raise ValueError(f"error text must be 1-64 printable ASCII characters, no '$' or '*' (got {text!r})")
    return encode_line(f"E,{text}")


def encode(msg: Message) -> bytes:
    """Any message -> its line."""
    if isinstance(msg, FrameMsg):
        if len(msg.fresh) != len(msg.counts):
            raise ValueError(f"fresh has {len(msg.fresh)} flags for {len(msg.counts)} counts")
        return encode_frame(msg.seq, msg.ms, fresh_mask(msg.fresh), msg.counts)
    if isinstance(msg, BootMsg):
        return encode_boot(msg.version, msg.n_channels, msg.sps)
    if isinstance(msg, IdentMsg):
        return encode_ident(msg.name, msg.version, msg.n_channels, msg.sps)
    if isinstance(msg, AckMsg):
        return encode_ack(msg.command)
    if isinstance(msg, TareMsg):
        return encode_tare(msg.offsets)
    if isinstance(msg, ErrorMsg):
        return encode_error(msg.text)
    raise TypeError(f"not a protocol message: {msg!r}")


def _check_uint(name, value, limit) -> None:
    if isinstance(value, bool) or int(value) != value or not 0 <= value < limit:
        raise ValueError(f"{name} must be an integer in [0, {limit}) (got {value!r})")


def _check_n(n) -> None:
    if isinstance(n, bool) or int(n) != n or not 1 <= n <= MAX_CHANNELS:
        raise ValueError(f"n_channels must be 1..{MAX_CHANNELS} (got {n!r})")


def _check_sps(sps) -> None:
    _check_uint("sps", sps, 1 << 16)


def _check_channels(counts) -> int:
    n = len(counts)
    _check_n(n)
    for c in counts:
        if isinstance(c, bool) or int(c) != c or not COUNT_MIN <= c <= COUNT_MAX:
            raise ValueError(f"counts must be integers in [{COUNT_MIN}, {COUNT_MAX}] (got {c!r})")
    return n


def _counts(counts) -> list[str]:
    return [str(int(c)) for c in counts]


# ----------------------------------------------------------------------------- parsing


def parse_line(line: bytes) -> Message:
    """One board line (with or without its ``\\r\\n``) -> its message.

    Raises FrameError, and nothing else, for any malformed line: longer than MAX_LINE, not starting with
    ``$``, no ``*``, a CRC field that is not four upper-case hex digits, bytes that are not printable
    ASCII, a CRC mismatch, an unknown type, the wrong number of fields, a field that is not an integer or
    out of range.  Leading garbage is the caller's to strip (the message starts at the line's last ``$``).
    """
    line = bytes(line)
    if len(line) > MAX_LINE:
        raise FrameError("too long", f"{len(line)} bytes, at most {MAX_LINE}")
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line.startswith(b"$"):
        raise FrameError("missing '$'")
    star = line.rfind(b"*")
    if star < 0:
        raise FrameError("missing '*'")
    crc_text = line[star + 1 :]
    if not _CRC.fullmatch(crc_text):
        raise FrameError("bad CRC field", f"{_show(crc_text)}, expected 4 upper-case hex digits")
    payload = line[1:star]
    if not all(0x20 <= b <= 0x7E for b in payload):
        raise FrameError("non-ASCII", "a byte outside printable ASCII")
    want, got = int(crc_text, 16), crc16(payload)
    if want != got:
        raise FrameError("bad CRC", f"line says {want:04X}, bytes give {got:04X}")
    if b"$" in payload or b"*" in payload:
        raise FrameError("stray '$' or '*'")
    kind, _, rest = payload.partition(b",")
    parser = _PARSERS.get(kind)
    if parser is None:
        raise FrameError("unknown type", _show(kind))
    return parser(rest)


def _parse_frame(rest: bytes) -> FrameMsg:
    fields = rest.split(b",")
    n = len(fields) - 3
    if not 1 <= n <= MAX_CHANNELS:
        raise FrameError(
            "bad field count", f"F has {len(fields)} fields, expected seq, ms, fresh and 1..{MAX_CHANNELS} counts"
        )
    seq = _uint(fields[0], "seq", WRAP)
    ms = _uint(fields[1], "ms", WRAP)
    if not _HEX.fullmatch(fields[2]):
        raise FrameError("not an integer", f"fresh {_show(fields[2])}, expected 1-4 upper-case hex digits")
    mask = int(fields[2], 16)
    if mask >> n:
        raise FrameError("out of range", f"fresh {mask:X} has bits beyond {n} channels")
    counts = tuple(_count(f, i) for i, f in enumerate(fields[3:]))
    return FrameMsg(seq, ms, tuple(bool(mask >> i & 1) for i in range(n)), counts)


def _parse_aged_frame(rest: bytes) -> FrameMsg:
    fields = rest.split(b",")
    n2 = len(fields) - 3
    if n2 % 2 or not 1 <= n2 // 2 <= MAX_CHANNELS:
        raise FrameError(
            "bad field count",
            f"G has {len(fields)} fields, expected seq, ms, fresh, then N counts and N ages, N in 1..{MAX_CHANNELS}",
        )
    n = n2 // 2
    frame = _parse_frame(b",".join(fields[: 3 + n]))
    ages = tuple(_uint(f, f"channel {i} age", AGE_MAX + 1) for i, f in enumerate(fields[3 + n :]))
    return FrameMsg(frame.seq, frame.ms, frame.fresh, frame.counts, ages)


def _parse_boot(rest: bytes) -> BootMsg:
    fields = _fields(rest, "B", 3)
    return BootMsg(_uint(fields[0], "version", WRAP), _n(fields[1]), _uint(fields[2], "sps", 1 << 16))


def _parse_ident(rest: bytes) -> IdentMsg:
    fields = _fields(rest, "I", 4)
    if not _NAME.fullmatch(fields[0]):
        raise FrameError("bad text", f"board name {_show(fields[0])}")
    return IdentMsg(
        fields[0].decode("ascii"), _uint(fields[1], "version", WRAP), _n(fields[2]), _uint(fields[3], "sps", 1 << 16)
    )


def _parse_ack(rest: bytes) -> AckMsg:
    fields = _fields(rest, "A", 1)
    if not _WORD.fullmatch(fields[0]):
        raise FrameError("bad text", f"command {_show(fields[0])}")
    return AckMsg(fields[0].decode("ascii"))


def _parse_tare(rest: bytes) -> TareMsg:
    fields = rest.split(b",")
    if not 1 <= len(fields) <= MAX_CHANNELS:
        raise FrameError("bad field count", f"T has {len(fields)} fields, expected 1..{MAX_CHANNELS}")
    return TareMsg(tuple(_count(f, i) for i, f in enumerate(fields)))


def _parse_error(rest: bytes) -> ErrorMsg:
    if not _is_text(rest):
        raise FrameError("bad text", "E needs 1-64 characters of text")
    return ErrorMsg(rest.decode("ascii"))


_PARSERS = {
    b"F": _parse_frame,
    b"G": _parse_aged_frame,
    b"B": _parse_boot,
    b"I": _parse_ident,
    b"A": _parse_ack,
    b"T": _parse_tare,
    b"E": _parse_error,
}


def _fields(rest: bytes, kind: str, n: int) -> list[bytes]:
    fields = rest.split(b",")
    if len(fields) != n:
        raise FrameError("bad field count", f"{kind} has {len(fields)} fields, expected {n}")
    return fields


def _uint(text: bytes, name: str, limit: int) -> int:
    if not _UINT.fullmatch(text):
        raise FrameError("not an integer", f"{name} {_show(text)}")
    value = int(text)
    if value >= limit:
        raise FrameError("out of range", f"{name} {value}, at most {limit - 1}")
    return value


def _n(text: bytes) -> int:
    n = _uint(text, "N", WRAP)
    if not 1 <= n <= MAX_CHANNELS:
        raise FrameError("out of range", f"N {n}, expected 1..{MAX_CHANNELS}")
    return n


def _count(text: bytes, channel: int) -> int:
    """One count field of channel ``channel`` (from 0, as everywhere)."""
    if not _INT.fullmatch(text):
        raise FrameError("not an integer", f"channel {channel}: {_show(text)}")
    value = int(text)
    if not COUNT_MIN <= value <= COUNT_MAX:
        raise FrameError("out of range", f"channel {channel}: {value}, not a 24-bit count")
    return value


def _is_text(text: bytes) -> bool:
    return 1 <= len(text) <= 64 and all(0x20 <= b <= 0x7E for b in text) and b"$" not in text and b"*" not in text


def _show(raw: bytes) -> str:
    """A field for an error message: short, printable."""
    shown = raw[:16].decode("ascii", "backslashreplace")
    return repr(shown + ("..." if len(raw) > 16 else ""))
