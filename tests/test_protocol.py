"""The line protocol: CRC vector, exact round trips, one FrameError reason per malformed line, fuzzing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from floorloc.errors import FloorlocError
from floorloc.io.protocol import (
    COUNT_MAX,
    COUNT_MIN,
    MAX_CHANNELS,
    MAX_LINE,
    REASONS,
    SATURATED,
    AckMsg,
    BootMsg,
    ErrorMsg,
    FrameError,
    FrameMsg,
    IdentMsg,
    TareMsg,
    crc16,
    encode,
    encode_ack,
    encode_boot,
    encode_error,
    encode_frame,
    encode_ident,
    encode_line,
    encode_tare,
    parse_line,
)

PROTOCOL_DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def test_crc_known_vectors():
    assert crc16(b"123456789") == 0x29B1  # the CRC-16/CCITT-FALSE check value
    assert crc16(b"") == 0xFFFF
    assert crc16(b"F,1207,60412,F,84211,-1932,77012,80113") == 0x7696


def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, as the firmware computes it: poly 0x1021, init 0xFFFF, MSB first."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=MAX_LINE))
def test_crc_is_the_firmwares_bit_by_bit_crc(data):
    assert crc16(data) == _crc16_bitwise(data)


def test_saturation_rails():
    assert SATURATED == (8388607, -8388608) == (COUNT_MAX, COUNT_MIN)


def test_doc_examples_parse():
    """Every board line quoted in docs/protocol.md is valid, with its real CRC."""
    lines = re.findall(r"^\$[^\s`]*\*[0-9A-F]{4}$", PROTOCOL_DOC.read_text(encoding="utf-8"), flags=re.M)
    assert lines
    for line in lines:
        parse_line(line.encode("ascii") + b"\r\n")
    assert parse_line(b"$F,1207,60412,F,84211,-1932,77012,80113*7696\r\n") == FrameMsg(
        1207, 60412, (True, True, True, True), (84211, -1932, 77012, 80113)
    )


def test_encodings_are_the_firmware_bytes():
    assert encode_frame(0, 0, 0b0101, [1, -2, 3]) == b"$F,0,0,5,1,-2,3*%04X\r\n" % crc16(b"F,0,0,5,1,-2,3")
    assert encode_frame(7, 123, 0xA, [0, 0, 0, 0]).startswith(b"$F,7,123,A,0,0,0,0*")
    assert encode_boot(1, 4, 80).startswith(b"$B,1,4,80*")
    assert encode_ident("floorloc-hx711", 1, 4, 80).startswith(b"$I,floorloc-hx711,1,4,80*")
    assert encode_ack("TARE").startswith(b"$A,TARE*")
    assert encode_tare([-5, 6]).startswith(b"$T,-5,6*")
    assert encode_error("unknown command FOO").startswith(b"$E,unknown command FOO*")


# ----------------------------------------------------------------------------- round trips

counts = st.integers(COUNT_MIN, COUNT_MAX)
uint32 = st.integers(0, 2**32 - 1)
n_channels = st.integers(1, MAX_CHANNELS)
frames = n_channels.flatmap(
    lambda n: st.builds(FrameMsg, uint32, uint32, st.tuples(*[st.booleans()] * n), st.tuples(*[counts] * n))
)
messages = st.one_of(
    frames,
    st.builds(BootMsg, uint32, n_channels, st.integers(0, 65535)),
    st.builds(
        IdentMsg, st.from_regex(r"[A-Za-z0-9._-]{1,32}", fullmatch=True), uint32, n_channels, st.integers(0, 65535)
    ),
    st.builds(AckMsg, st.from_regex(r"[A-Z]{1,16}", fullmatch=True)),
    st.builds(TareMsg, st.lists(counts, min_size=1, max_size=MAX_CHANNELS).map(tuple)),
    st.builds(ErrorMsg, st.from_regex(r"[ -#%-)+-~]{1,64}", fullmatch=True)),
)


@settings(max_examples=300, deadline=None)
@given(messages)
def test_round_trip(msg):
    line = encode(msg)
    assert len(line) <= MAX_LINE and line.endswith(b"\r\n")
    assert parse_line(line) == msg
    assert parse_line(line[:-2]) == msg  # the line end is optional
    assert encode(parse_line(line)) == line


def test_widest_frame_fits():
    line = encode_frame(2**32 - 1, 2**32 - 1, 2**MAX_CHANNELS - 1, [COUNT_MIN] * MAX_CHANNELS)
    assert len(line) <= MAX_LINE
    assert parse_line(line).counts == (COUNT_MIN,) * MAX_CHANNELS


@pytest.mark.parametrize(
    "call",
    [
        lambda: encode_frame(-1, 0, 0, [0]),
        lambda: encode_frame(2**32, 0, 0, [0]),
        lambda: encode_frame(0, 0, 2, [0]),  # fresh bit beyond N
        lambda: encode_frame(0, 0, 0, [COUNT_MAX + 1]),
        lambda: encode_frame(0, 0, 0, []),
        lambda: encode_frame(0, 0, 0, [0] * (MAX_CHANNELS + 1)),
        lambda: encode_ident("no spaces allowed", 1, 1, 80),
        lambda: encode_ack("start"),
        lambda: encode_error("a $ sign"),
        lambda: encode_error(""),
    ],
)
def test_encoders_refuse_what_the_protocol_cannot_carry(call):
    with pytest.raises(ValueError):
        call()


# ----------------------------------------------------------------------------- malformed lines

GOOD = encode_frame(1207, 60412, 0xF, [84211, -1932, 77012, 80113])


@pytest.mark.parametrize(
    "line, reason",
    [
        (b"$F,1," + b"1" * MAX_LINE + b"*0000\r\n", "too long"),
        (GOOD[1:], "missing '$'"),
        (b"", "missing '$'"),
        (b"xx" + GOOD, "missing '$'"),
        (GOOD.replace(b"*", b""), "missing '*'"),
        (b"$F,1207,60412,F,84211", "missing '*'"),  # cut short
        (b"$A,START*7a9f\r\n", "bad CRC field"),  # lower-case hex
        (GOOD[:-4] + b"\r\n", "bad CRC field"),
        (GOOD[:-2] + b"0\r\n", "bad CRC field"),
        (GOOD.replace(b"84211", b"8421\xc3"), "non-ASCII"),
        (GOOD.replace(b"84211", b"8421\t"), "non-ASCII"),
        (GOOD.replace(b"84211", b"84212"), "bad CRC"),
        (encode_line(b"F,1,2,F,3$4"), "stray '$' or '*'"),
        (encode_line(b"X,1,2"), "unknown type"),
        (encode_line(b""), "unknown type"),
        (encode_line(b"F,1,2,1"), "bad field count"),
        (encode_line(b"F,1,2,1," + b",".join([b"0"] * 17)), "bad field count"),
        (encode_line(b"B,1,4"), "bad field count"),
        (encode_line(b"I,floorloc-hx711,1,4"), "bad field count"),
        (encode_line(b"A,START,STOP"), "bad field count"),
        (encode_line(b"T"), "not an integer"),
        (encode_line(b"F,1,2,F,1,2,3,abc"), "not an integer"),
        (encode_line(b"F,1,2,F,1,2,3,+4"), "not an integer"),
        (encode_line(b"F,1,2,F,1,2,3, 4"), "not an integer"),
        (encode_line(b"F,1,2,F,1,2,3,4.0"), "not an integer"),
        (encode_line(b"F,-1,2,F,1,2,3,4"), "not an integer"),
        (encode_line(b"F,1,2,G,1,2,3,4"), "not an integer"),
        (encode_line(b"F,1,2,f,1,2,3,4"), "not an integer"),
        (encode_line(b"F,1,2,F,1,2,3,8388608"), "out of range"),
        (encode_line(b"F,1,2,F,1,2,3,-8388609"), "out of range"),
        (encode_line(b"F,4294967296,2,F,1,2,3,4"), "out of range"),
        (encode_line(b"F,1,2,1F,1,2,3,4"), "out of range"),  # fresh bit 5 of 4 channels
        (encode_line(b"B,1,0,80"), "out of range"),
        (encode_line(b"B,1,17,80"), "out of range"),
        (encode_line(b"I,floorloc hx711,1,4,80"), "bad text"),
        (encode_line(b"A,start"), "bad text"),
        (encode_line(b"E,"), "bad text"),
        (encode_line(b"E," + b"x" * 65), "bad text"),
    ],
)
def test_malformed_lines_raise_frame_error_with_reason(line, reason):
    with pytest.raises(FrameError) as err:
        parse_line(line)
    assert err.value.reason == reason
    assert reason in REASONS and isinstance(err.value, FloorlocError)
    assert "\n" not in str(err.value)


def test_a_bad_count_names_its_channel_from_0():
    with pytest.raises(FrameError, match=r"channel 1: 'x'"):
        parse_line(encode_line(b"F,1,2,3,5,x"))
    with pytest.raises(FrameError, match=r"channel 0: 8388608, not a 24-bit count"):
        parse_line(encode_line(b"T,8388608,1"))


def test_every_single_byte_change_is_caught():
    """CRC-16 catches every one-byte error: no substitution before the line end parses."""
    for line in (GOOD, encode_boot(1, 4, 80), encode_tare([1, -2, 3])):
        for position in range(len(line) - 2):
            for value in range(256):
                if value == line[position]:
                    continue
                mutated = line[:position] + bytes([value]) + line[position + 1 :]
                with pytest.raises(FrameError):
                    parse_line(mutated)


# ----------------------------------------------------------------------------- fuzzing


def _parse_or_frame_error(data: bytes):
    try:
        return parse_line(data)
    except FrameError as exc:
        assert exc.reason in REASONS
        return None


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_arbitrary_bytes(data):
    _parse_or_frame_error(data)
    _parse_or_frame_error(b"$" + data)


@settings(max_examples=500, deadline=None)
@given(
    messages,
    st.lists(
        st.tuples(st.sampled_from(["insert", "delete", "replace"]), st.integers(0, 250), st.integers(0, 255)),
        min_size=1,
        max_size=6,
    ),
)
def test_fuzz_mutated_valid_lines(msg, edits):
    line = bytearray(encode(msg))
    for kind, where, value in edits:
        i = where % (len(line) + 1)
        if kind == "insert":
            line.insert(i, value)
        elif line and i < len(line):
            if kind == "delete":
                del line[i]
            else:
                line[i] = value
    result = _parse_or_frame_error(bytes(line))
    assert result is None or type(result) in (FrameMsg, BootMsg, IdentMsg, AckMsg, TareMsg, ErrorMsg)


ALPHABET = [b"$", b"*", b",", b"F", b"-", b"0", b"9", b"A", b"\r", b"\n", b"T", b"E"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(ALPHABET), max_size=60))
def test_fuzz_protocol_alphabet(pieces):
    body = b"".join(pieces)
    _parse_or_frame_error(body)
    _parse_or_frame_error(encode_line(body.replace(b"\n", b"")))
