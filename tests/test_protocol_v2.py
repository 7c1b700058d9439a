"""Protocol version 2: each channel's age in a frame (``G`` lines), decoded into per-channel sample times on the
board's clock; version 1 boards (``F`` lines) still decode; bad ages are one counted fault, nothing lost."""

from __future__ import annotations

import numpy as np
import pytest

from floorloc.bench.fakeboard import FakeBoard
from floorloc.errors import FloorlocError
from floorloc.io.decoder import FrameDecoder
from floorloc.io.protocol import (
    AGE_MAX,
    MAX_CHANNELS,
    MAX_LINE,
    WRAP,
    FrameError,
    FrameMsg,
    crc16,
    encode_boot,
    encode_frame,
    encode_line,
    parse_line,
)
from floorloc.io.serial import FrameReader

TIMEOUT = 10.0


def test_a_g_line_carries_each_channels_age():
    line = encode_frame(7, 1000, 0b11, [5, -6], ages=[3, 12])
    assert line == b"$G,7,1000,3,5,-6,3,12*%04X\r\n" % crc16(b"G,7,1000,3,5,-6,3,12")
    assert parse_line(line) == FrameMsg(7, 1000, (True, True), (5, -6), (3, 12))
    assert parse_line(encode_frame(7, 1000, 0b11, [5, -6])).ages is None  # version 1: F, no ages
    widest = encode_frame(WRAP - 1, WRAP - 1, 2**MAX_CHANNELS - 1, [-(2**23)] * MAX_CHANNELS, [AGE_MAX] * MAX_CHANNELS)
    assert len(widest) <= MAX_LINE and parse_line(widest).ages == (AGE_MAX,) * MAX_CHANNELS
    for bad in ([1], [1, 2, 3], [-1, 0], [0, AGE_MAX + 1]):
        with pytest.raises(ValueError):
            encode_frame(0, 0, 0, [1, 2], ages=bad)


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"G,1,50,3,5,-6,3", "bad field count"),  # one age for two channels
        (b"G,1,50,3,5,-6,3,4,5", "bad field count"),
        (b"G,1,50,1", "bad field count"),
        (b"G,1,50,3,5,-6,3,65536", "out of range"),
        (b"G,1,50,3,5,-6,3,-1", "not an integer"),
        (b"G,1,50,3,5,-6,3,x", "not an integer"),
    ],
)
def test_bad_ages_are_malformed_lines(payload, reason):
    with pytest.raises(FrameError) as err:
        parse_line(encode_line(payload))
    assert err.value.reason == reason


def test_the_decoder_gives_each_channels_sample_time_on_the_board_clock():
    d = FrameDecoder("test")
    d.feed(encode_boot(2, 2, 80), 0.0)
    d.feed(encode_frame(0, 50, 0b11, [1, 2], ages=[3, 40]), 0.1)
    d.feed(encode_frame(1, 100, 0b01, [1, 2], ages=[12, 90]), 0.2)  # channel 1 stale: older than the gap
    d.feed(encode_frame(2, 20, 0b11, [1, 2], ages=[0, 0]), 0.3)  # a reset whose B line was lost: no gap check
    first, second, third = d.frames
    assert first.sample_ms.tolist() == [47, 10] and second.sample_ms.tolist() == [88, 10]
    assert (second.ages.tolist(), d.stats.bad_ages, d.stats.corrupted) == ([12, 90], 0, 0)
    # Sample times wrap with millis(): a value read just before the wrap.
    d.feed(encode_frame(3, 5, 0b11, [1, 2], ages=[9, 0]), 0.4)
    assert d.frames[-1].sample_ms.tolist() == [WRAP - 4, 5]
    # A version 1 frame: no ages, no sample times.
    d.feed(encode_frame(4, 55, 0b11, [1, 2]), 0.5)
    assert d.frames[-1].ages is None and d.frames[-1].sample_ms is None and third.ages is not None


def test_ages_contradicting_the_fresh_bits_are_counted_and_the_frame_kept():
    d = FrameDecoder("test")
    d.feed(encode_frame(0, 50, 0b11, [1, 2], ages=[3, 4]), 0.0)
    d.feed(encode_frame(1, 100, 0b11, [3, 4], ages=[3, 51]), 0.1)  # fresh, but from before the previous frame
    d.feed(encode_frame(2, 150, 0b11, [5, 6], ages=[3, 50]), 0.2)  # read just at the previous frame: fine
    d.feed(encode_line(b"G,3,200,3,7,8,3"), 0.3)  # one age missing: corrupted, the next frame kept
    d.feed(encode_frame(4, 250, 0b11, [9, 10], ages=[1, 1]), 0.4)
    frames = list(d.frames)
    assert [f.seq for f in frames] == [0, 1, 2, 4] and [f.counts.tolist() for f in frames][1] == [3, 4]
    assert frames[1].ages is None and frames[2].ages.tolist() == [3, 50]
    s = d.stats
    assert (s.bad_ages, s.corrupted, s.dropped, s.corrupt_reasons) == (1, 1, 1, {"bad field count": 1})
    assert "1 bad ages" in s.summary()


@pytest.mark.parametrize("protocol", [1, 2])
def test_the_fake_board_speaks_either_version(protocol):
    board = FakeBoard(lambda t: np.array([1.0, 2.0, 3.0]), rng=np.random.default_rng(3), speed=25, protocol=protocol)
    try:
        with FrameReader(board.port, frame_timeout=TIMEOUT) as reader:
            board.start()
            frames = [reader.read_frame(timeout=TIMEOUT) for _ in range(40)]
            assert reader.identify().version == protocol and reader.boot.version == protocol
    finally:
        board.close()
    assert [f.seq for f in frames] == list(range(40)) and reader.stats.bad_ages == 0
    if protocol == 1:
        assert all(f.ages is None for f in frames)
        return
    # Each sample time is the model's conversion end on the chip's own clock, to the ms.
    rates, phases = board.model.rates, board.model.phases
    sample = np.array([f.sample_ms for f in frames[1:]]) / 1000.0
    k = np.round((sample - phases) * rates)
    assert np.all(np.abs(sample - (phases + k / rates)) <= 0.0006)
    assert np.all(np.array([f.ages for f in frames[1:]]) <= 50)


def test_a_fake_board_speaks_no_other_version():
    with pytest.raises(FloorlocError, match="protocol must be one of 1, 2"):
        FakeBoard(rng=np.random.default_rng(0), n_channels=2, protocol=3)
