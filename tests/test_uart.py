"""The microcontroller UART frame format: encoder, resynchronising decoder (fuzzed), pyserial reader on a pty."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skyscout.errors import InputError
from skyscout.messages import ImuSample, RangeSample, RangeStatus
from skyscout.sources.uart import (
    TYPE_IMU,
    TYPE_RANGE,
    ClockAligner,
    FrameDecoder,
    RawFrame,
    UartReader,
    crc16,
    encode_frame,
    encode_imu,
    encode_range,
    frame_to_message,
)


def test_crc_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE


def test_frame_layout_is_the_documented_one() -> None:
    b = encode_range(0x01020304, 1234, 0)
    assert b[:2] == b"\xa5\x5a" and b[2] == 3 and b[3] == TYPE_RANGE
    assert b[4:8] == bytes([4, 3, 2, 1])  # little-endian microseconds
    assert b[8:10] == (1234).to_bytes(2, "little") and b[10] == 0
    assert int.from_bytes(b[11:13], "little") == crc16(b[2:11]) and len(b) == 13
    assert len(encode_imu(5, np.zeros(3), np.zeros(3))) == 8 + 24 + 2
    with pytest.raises(ValueError):
        encode_frame(TYPE_RANGE, 0, b"\x00")


def test_decoded_messages() -> None:
    d = FrameDecoder()
    stream = (encode_range(1_000_000, 1500) + encode_range(1_010_000, 0, 1) + encode_range(1_020_000, 99, 4)
              + encode_imu(1_005_000, [0.1, -0.2, 0.3], [0.0, 0.5, 9.81]))
    frames = d.feed(stream)
    assert [f.msg_type for f in frames] == [TYPE_RANGE, TYPE_RANGE, TYPE_RANGE, TYPE_IMU]
    msgs = [frame_to_message(f, f.timestamp_us * 1e-6) for f in frames]
    assert isinstance(msgs[0], RangeSample) and msgs[0].range_m == 1.5 and msgs[0].t == 1.0
    assert msgs[1].status == RangeStatus.NO_TARGET and msgs[1].range_m == math.inf
    assert msgs[2] is None  # an invalid reading (status 4) is no measurement
    imu = msgs[3]
    assert isinstance(imu, ImuSample)
    np.testing.assert_allclose(imu.gyro_rad_s, [0.1, -0.2, 0.3], rtol=1e-7)
    np.testing.assert_allclose(imu.accel_m_s2, [0.0, 0.5, 9.81], rtol=1e-7)


def test_corruption_is_skipped_and_counted() -> None:
    a, b, c = encode_range(1, 100), encode_range(2, 200), encode_range(3, 300)
    bad = bytearray(b)
    bad[9] ^= 0x40  # a flipped payload bit
    d = FrameDecoder()
    out = d.feed(b"\x00\xa5\x5a\xff" + a + bytes(bad) + c[:7])  # garbage, a false sync, a bad frame, a cut
    assert [f.timestamp_us for f in out] == [1]
    assert d.stats.crc_errors == 1 and d.stats.bad_header == 1
    out = d.feed(c[7:] + b[:5])  # the rest of c arrives; b starts
    assert [f.timestamp_us for f in out] == [3]
    out = d.feed(b[5:])
    assert [f.timestamp_us for f in out] == [2] and d.stats.frames == 3
    # a frame cut short by the next one: the next is still recovered
    d2 = FrameDecoder()
    assert [f.timestamp_us for f in d2.feed(a[:9] + b + c)] == [2, 3] and d2.stats.crc_errors == 1


def test_sync_word_split_across_reads() -> None:
    a = encode_range(7, 700)
    d = FrameDecoder()
    assert d.feed(b"\x11" + a[:1]) == []
    assert [f.timestamp_us for f in d.feed(a[1:])] == [7]


def test_clock_aligner_unwraps_and_takes_the_least_delay() -> None:
    c = ClockAligner()
    assert c.device_seconds(4_294_967_000) == pytest.approx(4294.967)
    assert c.device_seconds(100) == pytest.approx((2**32 + 100) * 1e-6)  # wrapped once
    a = ClockAligner()
    t1 = a.to_run(1_000_000, 50.020)  # 20 ms delayed
    t2 = a.to_run(1_100_000, 50.105)  # 5 ms delayed: the better offset
    assert t1 == pytest.approx(50.020) and t2 == pytest.approx(50.105)
    assert a.offset_s == pytest.approx(49.005) and a.to_run(1_200_000, 50.3) == pytest.approx(50.205)


_frame = st.one_of(
    st.tuples(st.just(TYPE_RANGE), st.integers(0, 2**32 - 1),
              st.tuples(st.integers(0, 65535), st.integers(0, 255))),
    st.tuples(st.just(TYPE_IMU), st.integers(0, 2**32 - 1),
              st.lists(st.floats(-1e3, 1e3, width=32), min_size=6, max_size=6)),
)
_damage = st.one_of(st.just(("intact",)), st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(1, 255)),
                    st.tuples(st.just("cut"), st.integers(0, 10**6)),
                    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=40)))


def _encode(f) -> bytes:
    kind, ts, payload = f
    if kind == TYPE_RANGE:
        return encode_range(ts, *payload)
    return encode_imu(ts, payload[:3], payload[3:])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(_frame, _damage), max_size=25), st.lists(st.integers(1, 64), max_size=40),
       st.binary(max_size=30))
def test_fuzzed_corruption_never_raises_and_every_intact_frame_is_recovered(items, chunks, tail) -> None:
    stream = bytearray()
    intact: list[tuple[int, int, bytes]] = []
    for f, damage in items:
        b = bytearray(_encode(f))
        if damage[0] == "flip":
            b[damage[1] % len(b)] ^= damage[2]
        elif damage[0] == "cut":
            b = b[: damage[1] % len(b)]
        elif damage[0] == "garbage":
            stream += damage[1]  # garbage before an intact frame
        if damage[0] in ("intact", "garbage"):
            intact.append((b[3], int.from_bytes(b[4:8], "little"), bytes(b[8:-2])))
        stream += b
    stream += tail
    d = FrameDecoder()
    got: list[RawFrame] = []
    pos = 0
    for n in chunks:  # the serial port hands over arbitrary pieces
        got += d.feed(bytes(stream[pos:pos + n]))
        pos += n
    got += d.feed(bytes(stream[pos:]))
    decoded = [(f.msg_type, f.timestamp_us, f.payload) for f in got]
    it = iter(decoded)
    assert all(any(x == want for x in it) for want in intact), "an intact frame was lost"
    assert d.stats.frames == len(decoded)
    for f in got:  # nothing undecodable comes out
        frame_to_message(f, 0.0)


def test_uart_reader_over_a_real_pty() -> None:
    master, slave = os.openpty()
    reader = UartReader(os.ttyname(slave), 921600, clock=None)
    try:
        frames = [encode_range(1_000_000 + 20_000 * i, 1000 + i) for i in range(50)]
        frames[10] = frames[10][:6]  # truncated
        imu = [encode_imu(1_000_000 + 5_000 * i, [0.0, 0.0, 0.01 * i], [0.0, 0.0, 9.81]) for i in range(20)]
        payload = b"".join(frames[:25]) + b"\xa5\x5a\x03\x01junk" + b"".join(imu) + b"".join(frames[25:])
        for k in range(0, len(payload), 97):  # written in pieces, as a UART delivers
            os.write(master, payload[k:k + 97])
        msgs: list = []
        deadline = time.monotonic() + 5.0
        while len(msgs) < 69 and time.monotonic() < deadline:
            msgs += reader.poll()
        ranges = [m for m in msgs if isinstance(m, RangeSample)]
        imus = [m for m in msgs if isinstance(m, ImuSample)]
        assert len(ranges) == 49 and len(imus) == 20
        assert [round(r.range_m * 1000) for r in ranges] == [1000 + i for i in range(50) if i != 10]
        assert ranges[0].t == pytest.approx(1.0) and imus[-1].gyro_rad_s[2] == pytest.approx(0.19, rel=1e-6)
        assert reader.stats.resyncs >= 2 and reader.stats.bytes_skipped > 0
    finally:
        reader.close()
        os.close(master)
        os.close(slave)


def test_missing_port_is_input_error() -> None:
    with pytest.raises(InputError, match="serial port"):
        UartReader("/dev/does-not-exist-skyscout")
