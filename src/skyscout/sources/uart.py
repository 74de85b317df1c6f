"""Rangefinder and IMU from a microcontroller over UART, as the dissertation's ESP32 streamed them (§4).

The frame format (all integers little-endian; docs/hardware.md has the same table):

======  ====  =========================================================================
offset  size  field
======  ====  =========================================================================
0       2     sync ``0xA5 0x5A``
2       1     payload length N (must match the message type)
3       1     message type: 1 = range, 2 = IMU
4       4     timestamp: uint32 microseconds of the device clock (wraps after ~71.6 min)
8       N     payload
8+N     2     CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 2 .. 8+N-1
======  ====  =========================================================================

Payloads: range (N = 3): uint16 ``range_mm``, uint8 status (0 valid, 1 no target, 2+ invalid reading);
IMU (N = 24): float32 gyro x, y, z (rad/s) then float32 accel x, y, z (m/s^2), in the body FLU frame (mount
the IMU so, or rotate on the device).

The decoder never raises on its input: a wrong length or type, a CRC mismatch or a frame cut short is
skipped one byte at a time until the next sync word, and counted in ``DecoderStats``. Device timestamps are
unwrapped and mapped onto the run clock by ``ClockAligner`` (offset = the smallest host-minus-device time
seen, i.e. the least-delayed frame).
"""

from __future__ import annotations

import binascii
import logging
import math
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Final

import numpy as np

from skyscout.errors import InputError
from skyscout.messages import ImuSample, RangeSample, RangeStatus

log = logging.getLogger(__name__)

SYNC: Final = b"\xa5\x5a"
HEADER_LEN: Final = 8  # sync, length, type, timestamp
CRC_LEN: Final = 2
TYPE_RANGE: Final = 1
TYPE_IMU: Final = 2
PAYLOAD_LEN: Final = {TYPE_RANGE: 3, TYPE_IMU: 24}
MAX_FRAME_LEN: Final = HEADER_LEN + max(PAYLOAD_LEN.values()) + CRC_LEN
_RANGE = struct.Struct("<HB")
_IMU = struct.Struct("<6f")
_HEAD = struct.Struct("<2sBBI")
RANGE_MIN_M: Final = 0.04  # VL53L1X
RANGE_MAX_M: Final = 4.0


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor); check("123456789") = 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One decoded frame: its type, the device timestamp (microseconds, as sent) and the payload bytes."""

    msg_type: int
    timestamp_us: int
    payload: bytes


def encode_frame(msg_type: int, timestamp_us: int, payload: bytes) -> bytes:
    """The bytes of one frame (what the microcontroller sends)."""
    if msg_type not in PAYLOAD_LEN or len(payload) != PAYLOAD_LEN[msg_type]:
        raise ValueError(f"message type {msg_type} needs a {PAYLOAD_LEN.get(msg_type)}-byte payload")
    body = struct.pack("<BBI", len(payload), msg_type, timestamp_us & 0xFFFFFFFF) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


def encode_range(timestamp_us: int, range_mm: int, status: int = 0) -> bytes:
    """A range frame: ``range_mm`` (0-65535) and the sensor status (0 valid, 1 no target)."""
    return encode_frame(TYPE_RANGE, timestamp_us, _RANGE.pack(range_mm, status))


def encode_imu(timestamp_us: int, gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray) -> bytes:
    """An IMU frame (body FLU, float32)."""
    payload = _IMU.pack(*np.asarray(gyro_rad_s, float), *np.asarray(accel_m_s2, float))
    return encode_frame(TYPE_IMU, timestamp_us, payload)


@dataclass
class DecoderStats:
    """What the decoder met: frames decoded and every way bytes were thrown away."""

    frames: int = 0
    crc_errors: int = 0
    bad_header: int = 0  # unknown type or a length that does not match it
    bytes_skipped: int = 0  # bytes dropped while looking for the next sync word

    @property
    def resyncs(self) -> int:
        return self.crc_errors + self.bad_header


class FrameDecoder:
    """Incremental, resynchronising decoder: ``feed(bytes)`` returns the complete frames found so far."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = DecoderStats()

    def feed(self, data: bytes) -> list[RawFrame]:
        buf = self._buf
        buf += data
        out: list[RawFrame] = []
        i = 0
        n = len(buf)
        st = self.stats
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                keep = n - 1 if n > i and buf[n - 1] == SYNC[0] else n  # a sync word may straddle two reads
                st.bytes_skipped += keep - i
                i = keep
                break
            st.bytes_skipped += j - i
            i = j
            if n - i < HEADER_LEN:
                break
            length, msg_type = buf[i + 2], buf[i + 3]
            if PAYLOAD_LEN.get(msg_type) != length:
                st.bad_header += 1
                st.bytes_skipped += 1
                i += 1
                continue
            end = i + HEADER_LEN + length + CRC_LEN
            if end > n:
                # incomplete: wait, unless a complete valid frame starts inside it (then this one was cut short)
                if self._valid_frame_after(i + 1) is None:
                    break
                st.crc_errors += 1
                st.bytes_skipped += 1
                i += 1
                continue
            if not self._crc_ok(i, end):
                st.crc_errors += 1
                st.bytes_skipped += 1
                i += 1  # the sync word may have been payload: look again one byte on
                continue
            (ts,) = struct.unpack_from("<I", buf, i + 4)
            out.append(RawFrame(msg_type, ts, bytes(buf[i + HEADER_LEN:end - CRC_LEN])))
            st.frames += 1
            i = end
        del buf[:i]
        return out

    def _crc_ok(self, i: int, end: int) -> bool:
        buf = self._buf
        return crc16(bytes(buf[i + 2:end - CRC_LEN])) == buf[end - 2] | (buf[end - 1] << 8)

    def _valid_frame_after(self, start: int) -> int | None:
        """The start of the first complete, CRC-valid frame at or after ``start`` in the buffer, if any."""
        buf, n = self._buf, len(self._buf)
        k = buf.find(SYNC, start)
        while 0 <= k and k + HEADER_LEN <= n:
            length = buf[k + 2]
            end = k + HEADER_LEN + length + CRC_LEN
            if PAYLOAD_LEN.get(buf[k + 3]) == length and end <= n and self._crc_ok(k, end):
                return k
            k = buf.find(SYNC, k + 1)
        return None

    def flush(self) -> list[RawFrame]:
        """At the end of a stream: give up on an incomplete frame and decode what follows it."""
        out: list[RawFrame] = []
        while len(self._buf) >= HEADER_LEN:
            k = self._valid_frame_after(1)
            if k is None:
                break
            self.stats.crc_errors += 1
            self.stats.bytes_skipped += k
            del self._buf[:k]
            out += self.feed(b"")
        self.stats.bytes_skipped += len(self._buf)
        self._buf.clear()
        return out


class ClockAligner:
    """Device microseconds (uint32, wrapping) -> run-clock seconds.

    ``t_run = t_device + offset`` with ``offset = min(arrival - t_device)`` over the frames seen so far (the
    least-delayed frame bounds the latency); without an arrival clock the device time itself is used.
    """

    WRAP: Final = 1 << 32

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._wraps = 0
        self.offset_s: float | None = None

    def device_seconds(self, timestamp_us: int) -> float:
        last = self._last_raw
        if last is not None and timestamp_us < last and last - timestamp_us > self.WRAP // 2:
            self._wraps += 1
        self._last_raw = timestamp_us
        return (timestamp_us + self._wraps * self.WRAP) * 1e-6

    def to_run(self, timestamp_us: int, arrival_s: float | None) -> float:
        t_dev = self.device_seconds(timestamp_us)
        if arrival_s is None:
            return t_dev
        off = arrival_s - t_dev
        self.offset_s = off if self.offset_s is None else min(self.offset_s, off)
        return t_dev + self.offset_s


def frame_to_message(frame: RawFrame, t: float) -> RangeSample | ImuSample | None:
    """A decoded frame -> ``RangeSample`` / ``ImuSample`` at run time ``t`` (None for an invalid reading)."""
    if frame.msg_type == TYPE_RANGE:
        range_mm, status = _RANGE.unpack(frame.payload)
        if status == 1:
            return RangeSample(t, math.inf, RangeStatus.NO_TARGET, RANGE_MIN_M, RANGE_MAX_M)
        if status != 0 or range_mm == 0:
            return None
        return RangeSample(t, range_mm * 1e-3, RangeStatus.VALID, RANGE_MIN_M, RANGE_MAX_M)
    if frame.msg_type == TYPE_IMU:
        v = np.array(_IMU.unpack(frame.payload), dtype=np.float64)
        if not np.all(np.isfinite(v)):
            return None
        return ImuSample(t, v[:3], v[3:])
    return None


class UartReader:
    """Reads the microcontroller's frames from a serial port (pyserial) as skyscout messages.

    ``clock`` (the run clock, seconds) stamps arrivals for ``ClockAligner``; None keeps device time.
    """

    def __init__(self, port: str, baud: int = 921600, *, clock: Callable[[], float] | None = time.monotonic,
                 timeout_s: float = 0.02) -> None:
        import serial

        try:
            self.serial = serial.Serial(port, baud, timeout=timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise InputError(f"cannot open the microcontroller's serial port {port} at {baud} baud: {exc}") from exc
        self.port = port
        self.decoder = FrameDecoder()
        self.clock = clock
        self.aligner = ClockAligner()
        self.invalid_readings = 0

    @property
    def stats(self) -> DecoderStats:
        return self.decoder.stats

    def poll(self) -> list[RangeSample | ImuSample]:
        """Whatever complete frames have arrived (waits at most the read timeout for the first byte)."""
        import serial

        try:
            data = self.serial.read(max(1, self.serial.in_waiting))
        except (serial.SerialException, OSError) as exc:
            raise InputError(f"serial port {self.port} failed: {exc} (cable unplugged?)") from exc
        if not data:
            return []
        arrival = None if self.clock is None else self.clock()
        out: list[RangeSample | ImuSample] = []
        for f in self.decoder.feed(data):
            msg = frame_to_message(f, self.aligner.to_run(f.timestamp_us, arrival))
            if msg is None:
                self.invalid_readings += 1
            else:
                out.append(msg)
        return out

    def messages(self, stop: Callable[[], bool] = lambda: False) -> Iterator[RangeSample | ImuSample]:
        """Messages until ``stop()`` is true."""
        while not stop():
            yield from self.poll()

    def close(self) -> None:
        self.serial.close()
        s = self.stats
        log.info("UART %s: %d frames, %d CRC errors, %d bad headers, %d bytes skipped", self.port, s.frames,
                 s.crc_errors, s.bad_header, s.bytes_skipped)
