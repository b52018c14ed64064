"""The serial-line protocol of the home-built rig (docs/hardware.md#the-serial-protocol): pure functions.

A frame on the wire::

    SOF 0xA5 | TYPE u8 | SEQ u8 | LEN u8 | PAYLOAD (LEN bytes) | CRC u16 big-endian

CRC = CRC-16/XMODEM (poly 0x1021, init 0) over TYPE..PAYLOAD, i.e. Python's
``binascii.crc_hqx(data, 0)`` (stdlib; a C implementation, so nothing is written by
hand here but the framing).  Multi-byte payload fields are little-endian (what every
microcontroller toolchain packs natively).  The receiver resynchronises after any
error by dropping one byte and looking for the next SOF: a corrupted byte costs the
frames it touches, never the link.

Nothing here raises on bad input from the line: :func:`parse` returns the frames it
found, the bytes it must keep for later, and a count of each kind of decode error.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

from cartpole_ros.core.errors import CartpoleError

SOF = 0xA5
HEADER_LEN = 4  # SOF, TYPE, SEQ, LEN
CRC_LEN = 2
MAX_PAYLOAD = 64
PROTOCOL_VERSION = 1

# host -> device
REQ_INFO = 0x01
REQ_SAMPLE = 0x02
SET_PWM = 0x03
RESET_FAULTS = 0x04
# device -> host
INFO = 0x81
SAMPLE = 0x82
ERROR = 0x8E

# SAMPLE.status bits
STATUS_WATCHDOG = 0x01  # device watchdog cut the PWM (no SET_PWM for watchdog_ms)
STATUS_DRIVER_FAULT = 0x02  # H-bridge fault pin (overcurrent / overtemperature)
STATUS_UNDERVOLTAGE = 0x04  # supply below the device's minimum: PWM off
STATUS_LIMIT_NEG = 0x08  # -x end-stop switch closed
STATUS_LIMIT_POS = 0x10  # +x end-stop switch closed
STATUS_RX_ERROR = 0x20  # the device dropped a host frame (CRC / framing) since the last SAMPLE

# ERROR.code
ERR_BAD_FRAME = 1
ERR_UNKNOWN_TYPE = 2
ERR_BAD_LENGTH = 3

# payload layouts (struct formats, little-endian)
INFO_FMT = "<BHIIHHH"  # version, pwm_max, cart_cpr, pendulum_cpr, supply_mv, watchdog_ms, latency_us
SAMPLE_FMT = "<IiihHBBH"  # device_us, cart_count, pendulum_count, duty, supply_mv, status, error, rx_errors
SET_PWM_FMT = "<h"  # duty, -pwm_max..+pwm_max
ERROR_FMT = "<BB"  # code, offending type
INFO_LEN = struct.calcsize(INFO_FMT)
SAMPLE_LEN = struct.calcsize(SAMPLE_FMT)

PAYLOAD_LEN = {REQ_INFO: 0, REQ_SAMPLE: 0, SET_PWM: 2, RESET_FAULTS: 0,
               INFO: INFO_LEN, SAMPLE: SAMPLE_LEN, ERROR: struct.calcsize(ERROR_FMT)}


class ProtocolError(CartpoleError):
    """A frame cannot be built from these values (out of range): a bug or a bad setting, not line noise."""


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes


@dataclass
class DecodeErrors:
    """Counts of what :func:`parse` threw away (line noise, resynchronisation)."""

    crc: int = 0  # a complete frame whose CRC did not match
    length: int = 0  # LEN beyond MAX_PAYLOAD or not the length of TYPE
    unknown_type: int = 0
    skipped_bytes: int = 0  # bytes dropped while looking for SOF

    def total(self) -> int:
        return self.crc + self.length + self.unknown_type

    def add(self, other: "DecodeErrors") -> None:
        self.crc += other.crc
        self.length += other.length
        self.unknown_type += other.unknown_type
        self.skipped_bytes += other.skipped_bytes


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0x0000, no reflection): check value 0x31C3 for b"123456789"."""
    return binascii.crc_hqx(data, 0)


def encode_frame(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    if not (0 <= ftype <= 0xFF and 0 <= seq <= 0xFF):
        raise ProtocolError(f"frame type {ftype} / seq {seq} must be 0..255")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes((ftype, seq, len(payload))) + payload
    return bytes((SOF,)) + body + crc16(body).to_bytes(2, "big")


def parse(buffer: bytes) -> tuple[list[Frame], bytes, DecodeErrors]:
    """Split ``buffer`` into frames.

    Returns (frames, rest, errors): ``rest`` is an incomplete frame at the end, to be
    prepended to the next bytes read.  Never raises.
    """
    frames: list[Frame] = []
    errors = DecodeErrors()
    data = bytes(buffer)
    i = 0
    n = len(data)
    while i < n:
        if data[i] != SOF:
            j = data.find(SOF, i)
            if j < 0:
                errors.skipped_bytes += n - i
                return frames, b"", errors
            errors.skipped_bytes += j - i
            i = j
        if n - i < HEADER_LEN:
            break
        ftype, seq, length = data[i + 1], data[i + 2], data[i + 3]
        expected = PAYLOAD_LEN.get(ftype)
        if expected is None:
            # Not a type of this protocol version: line noise (or a false SOF).  Dropping the
            # byte now, instead of waiting for a CRC, keeps a false SOF from holding back the
            # real frame behind it.
            errors.unknown_type += 1
            errors.skipped_bytes += 1
            i += 1
            continue
        if length != expected:
            errors.length += 1
            errors.skipped_bytes += 1
            i += 1
            continue
        end = i + HEADER_LEN + length + CRC_LEN
        if end > n:
            break
        body = data[i + 1:end - CRC_LEN]
        if crc16(body) != int.from_bytes(data[end - CRC_LEN:end], "big"):
            errors.crc += 1
            errors.skipped_bytes += 1
            i += 1  # resynchronise: this SOF may have been a data byte
            continue
        frames.append(Frame(ftype, seq, bytes(body[3:])))
        i = end
    return frames, data[i:], errors


@dataclass
class FrameDecoder:
    """Stream wrapper over :func:`parse`: keeps the partial frame and adds up the errors."""

    rest: bytes = b""
    errors: DecodeErrors = field(default_factory=DecodeErrors)
    frames: int = 0

    def feed(self, data: bytes) -> list[Frame]:
        frames, self.rest, errs = parse(self.rest + data)
        if len(self.rest) > HEADER_LEN + MAX_PAYLOAD + CRC_LEN:  # cannot happen (parse bounds it); be safe
            self.rest = self.rest[-(HEADER_LEN + MAX_PAYLOAD + CRC_LEN):]
        self.errors.add(errs)
        self.frames += len(frames)
        return frames

    def clear(self) -> None:
        self.rest = b""


# --------------------------------------------------------------------------- messages

@dataclass(frozen=True)
class DeviceInfo:
    version: int
    pwm_max: int
    cart_cpr: int
    pendulum_cpr: int
    supply_mv: int
    watchdog_ms: int
    latency_us: int


@dataclass(frozen=True)
class Sample:
    device_us: int  # device clock at the latch, us (wraps at 2**32)
    cart_count: int
    pendulum_count: int
    duty: int  # PWM duty being applied at the latch, -pwm_max..+pwm_max
    supply_mv: int  # measured H-bridge supply, mV
    status: int  # STATUS_* bits
    error: int  # last device error code (0: none)
    rx_errors: int  # host frames the device dropped since power-on (wraps at 2**16)


def _pack(fmt: str, values, what: str) -> bytes:
    try:
        return struct.pack(fmt, *values)
    except struct.error as exc:
        raise ProtocolError(f"{what}: value out of range ({exc})") from None


def encode_info(seq: int, info: DeviceInfo) -> bytes:
    return encode_frame(INFO, seq, _pack(INFO_FMT, (info.version, info.pwm_max, info.cart_cpr, info.pendulum_cpr,
                                                    info.supply_mv, info.watchdog_ms, info.latency_us), "INFO"))


def decode_info(frame: Frame) -> DeviceInfo:
    return DeviceInfo(*struct.unpack(INFO_FMT, frame.payload))


def encode_sample(seq: int, s: Sample) -> bytes:
    return encode_frame(SAMPLE, seq, _pack(SAMPLE_FMT, (s.device_us & 0xFFFFFFFF, s.cart_count, s.pendulum_count,
                                                        s.duty, s.supply_mv, s.status, s.error,
                                                        s.rx_errors & 0xFFFF), "SAMPLE"))


def decode_sample(frame: Frame) -> Sample:
    return Sample(*struct.unpack(SAMPLE_FMT, frame.payload))


def encode_set_pwm(seq: int, duty: int) -> bytes:
    return encode_frame(SET_PWM, seq, _pack(SET_PWM_FMT, (duty,), "SET_PWM"))


def decode_set_pwm(frame: Frame) -> int:
    return struct.unpack(SET_PWM_FMT, frame.payload)[0]


def encode_error(seq: int, code: int, offending_type: int) -> bytes:
    return encode_frame(ERROR, seq, _pack(ERROR_FMT, (code, offending_type), "ERROR"))


def decode_error(frame: Frame) -> tuple[int, int]:
    return struct.unpack(ERROR_FMT, frame.payload)


def volts_to_duty(volts: float, supply_v: float, pwm_max: int) -> int:
    """PWM duty for ``volts`` on a bridge fed with ``supply_v`` (nearest step, clamped to +-pwm_max)."""
    if not supply_v > 0:
        return 0
    duty = round(volts / supply_v * pwm_max)
    return max(-pwm_max, min(pwm_max, duty))


def duty_to_volts(duty: int, supply_v: float, pwm_max: int) -> float:
    return duty * supply_v / pwm_max
