"""SerialRig: a :class:`~cartpole_ros.core.rig_interface.Rig` over pyserial speaking the protocol of docs/hardware.md.

Once per sample period the node calls :meth:`SerialRig.read`: one REQ_SAMPLE goes
out, the answer with the same sequence number comes back (answers to earlier
requests that arrive late are dropped and counted).  :meth:`write` sends SET_PWM
with the duty for the wanted voltage on the supply voltage the device measured.

Fault policy (docs/hardware.md#faults), never a traceback:

* an answer that misses its period is used at the next read when nothing newer came (it is a true
  sample of its own instant); a missing or corrupted answer: the reading is not new (``latched_ns`` of the
  last good sample; the node publishes nothing for it) -- the loop rides through
  single losses (1 % corrupted bytes lose ~1 sample in 4 at 500 Hz);
* no good answer for ``link_timeout_s`` (timeout, a CRC-error burst, a stalled
  device), more than ``crc_burst_fraction`` of the last ``crc_window`` exchanges
  corrupted, or the port gone (device unplugged, EIO): 0 V is sent (where the
  line still works), ``EncoderReading.fault`` names the reason and
  :meth:`status` is ERROR;
* a lost port is reopened every ``reconnect_interval_s``; the fault clears after
  ``recover_samples`` good answers in a row.
"""

from __future__ import annotations

import math
import os
import select
import time
from collections import deque

from cartpole_ros.hardware import protocol as P
from cartpole_ros.core.rig_interface import Capabilities, EncoderReading, Rig, RigError, RigLimits, RigStatus

DEFAULT_BAUD = 921600
RECENT_FAULT_S = 5.0  # WARN "recovered from ..." this long after a fault cleared


def parse_serial_spec(spec: str) -> tuple[str, int]:
    """``serial:PORT[,baud]`` -> (port, baud); RigError naming the spec when it is not that."""
    if not spec.startswith("serial:"):
        raise RigError(f"rig_backend {spec!r}: expected serial:PORT[,baud]")
    body = spec[len("serial:"):]
    port, _, baud_text = body.partition(",")
    if not port:
        raise RigError(f"rig_backend {spec!r}: no port given (serial:PORT[,baud], e.g. serial:/dev/ttyACM0,921600)")
    baud = DEFAULT_BAUD
    if baud_text:
        try:
            baud = int(baud_text)
        except ValueError:
            raise RigError(f"rig_backend {spec!r}: baud {baud_text!r} is not a whole number") from None
        if not 300 <= baud <= 20_000_000:
            raise RigError(f"rig_backend {spec!r}: baud {baud} out of range 300..20000000")
    return port, baud


class SerialRig(Rig):
    def __init__(self, port: str, limits: RigLimits, *, baud: int = DEFAULT_BAUD, reply_timeout_s: float | None = None,
                 link_timeout_s: float = 0.05, crc_window: int = 100, crc_burst_fraction: float = 0.5,
                 reconnect_interval_s: float = 0.25, recover_samples: int = 10, open_timeout_s: float = 1.0,
                 expected_counts: tuple[int, int] | None = None):
        self.port = port
        self.baud = baud
        self.limits = limits
        self.capabilities = Capabilities(hardware_id=f"serial:{port}")
        period = 1.0 / limits.sample_rate_hz
        # Wait for an answer at most 0.8 of a period: the next sample must not be delayed by this one.
        self.reply_timeout_s = 0.8 * period if reply_timeout_s is None else reply_timeout_s
        self.link_timeout_s = link_timeout_s
        self.crc_window = crc_window
        self.crc_burst_fraction = crc_burst_fraction
        self.reconnect_interval_s = reconnect_interval_s
        self.recover_samples = recover_samples
        self.open_timeout_s = open_timeout_s
        self.expected_counts = expected_counts
        self._serial = None
        self._fd = -1
        self._decoder = P.FrameDecoder()
        self._seq = 0
        self._info: P.DeviceInfo | None = None
        self._supply_v = limits.voltage_limit_v
        self._applied = 0.0
        self._last: EncoderReading | None = None
        self._last_good_mono = time.monotonic()
        self._last_reconnect = 0.0
        self._good_run = 0
        self._fault: str | None = None
        self._last_fault: tuple[str, float] | None = None  # (reason, monotonic s): shown after recovery too
        self._device_status = 0
        self._window: deque[bool] = deque(maxlen=crc_window)  # True: exchange lost to a decode error
        # counters for /diagnostics
        self.exchanges = 0
        self.answers = 0
        self.timeouts = 0
        self.late_answers = 0
        self.late_used = 0
        self._outstanding: dict[int, int] = {}  # seq -> latch instant of the requests not answered yet
        self._late = None  # (latched_ns, frame): the newest late answer
        self.faults = 0
        self.reconnects = 0
        self.device_errors = 0
        self.write_errors = 0
        self.write_stalls = 0
        self._crc_seen = 0

    # ------------------------------------------------------------------ connection
    def open(self) -> None:
        """Open the port and check the device (RigError naming the port when it is absent or not this rig)."""
        try:
            self._connect()
        except (OSError, RigError) as exc:
            self._drop_port()
            raise RigError(f"rig_backend serial:{self.port}: {exc}") from None

    def _connect(self) -> None:
        import serial  # pyserial; imported here so the protocol and the node import without it

        try:
            ser = serial.Serial(self.port, self.baud, timeout=0, exclusive=True)
        except (serial.SerialException, ValueError) as exc:
            raise RigError(f"cannot open the port: {exc}") from None
        self._serial = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)  # _send and _await use the fd directly (select, one write per frame)
        ser.reset_input_buffer()
        self._decoder.clear()
        self._outstanding.clear()
        self._late = None
        info = None
        deadline = time.monotonic() + self.open_timeout_s
        while info is None and time.monotonic() < deadline:
            seq = self._next_seq()
            self._send(P.encode_frame(P.REQ_INFO, seq))
            frame = self._await(P.INFO, seq, min(0.1, deadline - time.monotonic()))
            if frame is not None:
                info = P.decode_info(frame)
        if info is None:
            raise RigError(f"no INFO answer within {self.open_timeout_s:g} s (is this the rig's port, at "
                           f"{self.baud} baud?)")
        self._check_info(info)
        self._info = info
        self._supply_v = info.supply_mv / 1000.0
        self._send(P.encode_set_pwm(self._next_seq(), 0))
        self._send(P.encode_frame(P.RESET_FAULTS, self._next_seq()))
        self._applied = 0.0
        self._last_good_mono = time.monotonic()  # the INFO answer was a good answer

    def _check_info(self, info: P.DeviceInfo) -> None:
        if info.version != P.PROTOCOL_VERSION:
            raise RigError(f"device speaks protocol version {info.version}, this driver {P.PROTOCOL_VERSION}")
        if info.pwm_max < 1 or info.supply_mv == 0:
            raise RigError(f"device reports pwm_max {info.pwm_max}, supply {info.supply_mv} mV: not usable")
        if self.expected_counts is not None:
            for what, got, want in (("cart", info.cart_cpr, self.expected_counts[0]),
                                    ("pendulum", info.pendulum_cpr, self.expected_counts[1])):
                if got != want:
                    raise RigError(f"the device's {what} encoder has {got} counts/rev, the rig parameters say "
                                   f"{want} (rig.encoder_counts_{what})")

    def _drop_port(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may fail any way; it is gone either way
                pass
        self._serial = None
        self._fd = -1

    def close(self) -> None:
        if self._serial is not None:
            try:
                self._send(P.encode_set_pwm(self._next_seq(), 0))
            except Exception:  # noqa: BLE001
                pass
        self._drop_port()
        self._applied = 0.0

    # ------------------------------------------------------------------ line I/O
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _send(self, data: bytes) -> bool:
        """One frame in one non-blocking write.  Not pyserial's write(): with a write timeout it raises
        "Write timeout" when the writing thread was merely descheduled for that long after writing everything
        (seen on a loaded host: the driver dropped a working line).  A device that does not drain its input
        costs the frame (counted, as a frame lost on the line; a stalled device trips link_timeout); only an
        error of the line itself (EIO: unplugged) is a lost device."""
        if self._serial is None:
            return False
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            self.write_stalls += 1
            return False
        except OSError as exc:
            self.write_errors += 1
            self._lost(f"write failed: {exc.strerror or exc}")
            return False
        if n < len(data):
            self.write_stalls += 1  # the rest of the frame is lost; the device resynchronises on the next SOF
            return False
        return True

    def _await(self, ftype: int, seq: int, timeout_s: float):
        """Read until a frame of ``ftype`` with ``seq`` arrives or ``timeout_s`` passes; None on timeout."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while self._serial is not None:
            remaining = deadline - time.monotonic()
            try:
                ready, _, _ = select.select([self._fd], [], [], max(0.0, remaining))
                if not ready:
                    return None
                data = os.read(self._fd, 4096)
            except (OSError, ValueError) as exc:
                self._lost(f"read failed: {exc}")
                return None
            if not data:
                self._lost("device closed the line (end of file)")
                return None
            for frame in self._decoder.feed(data):
                if frame.type == ftype and frame.seq == seq:
                    return frame
                if frame.type == P.SAMPLE:
                    self.late_answers += 1
                    latched = self._outstanding.pop(frame.seq, None)
                    if latched is not None and (self._late is None or latched > self._late[0]):
                        self._late = (latched, frame)  # a late answer is still a true sample of its instant
                elif frame.type == P.ERROR:
                    self.device_errors += 1
        return None

    def _lost(self, why: str) -> None:
        self._drop_port()
        self._set_fault(f"serial:{self.port}: device lost ({why})")

    def _set_fault(self, why: str) -> None:
        if self._fault is None:
            self.faults += 1
        self._fault = why
        self._last_fault = (why, time.monotonic())
        self._good_run = 0

    # ------------------------------------------------------------------ Rig
    def read(self, now_ns: int) -> EncoderReading:
        t_entry = time.perf_counter_ns()
        if self._serial is None:
            self._try_reconnect()
            return self._stale(now_ns)
        seq = self._next_seq()
        t_send = time.perf_counter_ns()
        # Latched when the request reaches the device: sent + its time on the wire (10 bits a byte).
        latched = now_ns + (t_send - t_entry) + int(6 * 10 * 1e9 / self.baud)
        self._outstanding[seq] = latched
        while len(self._outstanding) > 8:
            self._outstanding.pop(next(iter(self._outstanding)))
        if not self._send(P.encode_frame(P.REQ_SAMPLE, seq)):
            return self._stale(now_ns)
        crc_before = self._decoder.errors.total()
        frame = self._await(P.SAMPLE, seq, self.reply_timeout_s)
        t_done = time.perf_counter_ns()
        self.exchanges += 1
        corrupted = self._decoder.errors.total() != crc_before
        self._window.append(frame is None and corrupted)
        last = self._last.latched_ns if self._last else -1
        if frame is None:
            self.timeouts += 1
            late, self._late = self._late, None
            if late is not None and late[0] > last and self._fault is None:
                self.late_used += 1  # the answer to an earlier request, newer than what we last gave
                return self._reading(late[1], late[0])
            return self._after_loss(now_ns)
        self._outstanding.pop(seq, None)
        self._late = None
        return self._reading(frame, min(latched, now_ns + (t_done - t_entry)))  # never after we had the answer

    def _reading(self, frame, latched: int) -> EncoderReading:
        s = P.decode_sample(frame)
        self.answers += 1
        self._last_good_mono = time.monotonic()
        pm = self._info.pwm_max if self._info else 1
        if s.supply_mv:
            self._supply_v = s.supply_mv / 1000.0
        self._applied = P.duty_to_volts(s.duty, self._supply_v, pm)
        self._device_status = s.status
        at = -1 if s.status & P.STATUS_LIMIT_NEG else 1 if s.status & P.STATUS_LIMIT_POS else 0
        device_fault = None
        if s.status & P.STATUS_DRIVER_FAULT:
            device_fault = f"serial:{self.port}: H-bridge fault reported by the device"
        elif s.status & P.STATUS_UNDERVOLTAGE:
            device_fault = f"serial:{self.port}: supply undervoltage ({s.supply_mv} mV)"
        if self._fault is not None:
            self._good_run += 1
            if self._good_run >= self.recover_samples and device_fault is None:
                self._fault = None
        if device_fault is not None:
            self._set_fault(device_fault)
        reading = EncoderReading(latched, s.cart_count * self.limits.x_resolution_m,
                                 s.pendulum_count * self.limits.theta_resolution_rad, at, self._fault)
        if self._fault is not None:
            self._stop_line()
        self._last = reading
        return reading

    def _after_loss(self, now_ns: int) -> EncoderReading:
        since = time.monotonic() - self._last_good_mono
        recent = list(self._window)
        burst = len(recent) >= min(20, self.crc_window) and sum(recent) > self.crc_burst_fraction * len(recent)
        if burst:
            self._set_fault(f"serial:{self.port}: CRC-error burst ({sum(recent)} of the last {len(recent)} "
                            f"exchanges corrupted)")
        elif since > self.link_timeout_s:
            self._set_fault(f"serial:{self.port}: no answer from the device for {since * 1e3:.0f} ms "
                            f"(link_timeout {self.link_timeout_s * 1e3:.0f} ms)")
        self._good_run = 0
        if self._fault is not None:
            self._stop_line()
        return self._stale(now_ns)

    def _stale(self, now_ns: int) -> EncoderReading:
        """No new sample: the last reading again (same latched_ns, so the node does not publish it)."""
        if self._serial is None and self._fault is None:
            self._set_fault(f"serial:{self.port}: port not open")
        last = self._last or EncoderReading(0, 0.0, 0.0)
        return EncoderReading(last.latched_ns, last.x_m, last.theta_rad, last.at_end_stop, self._fault)

    def _stop_line(self) -> None:
        """0 V while in fault (sent every period: the device may have missed the last one)."""
        if self._serial is not None and self._info is not None:
            self._send(P.encode_set_pwm(self._next_seq(), 0))
        self._applied = 0.0 if self._serial is None else self._applied

    def _try_reconnect(self) -> None:
        now = time.monotonic()
        if now - self._last_reconnect < self.reconnect_interval_s:
            return
        self._last_reconnect = now
        try:
            self._connect()
        except (OSError, RigError) as exc:
            self._drop_port()
            self._fault = f"serial:{self.port}: device lost, reconnecting ({exc})"
            return
        self.reconnects += 1
        self._last_good_mono = time.monotonic()
        self._window.clear()
        self._good_run = 0  # the fault clears after recover_samples good answers

    def write(self, volts: float, now_ns: int) -> float:  # noqa: ARG002 - the device applies on arrival
        lim = min(self.limits.voltage_limit_v, self._supply_v)
        v = lim if volts > lim else -lim if volts < -lim else float(volts)
        if self._fault is not None or self._info is None:
            v = 0.0  # in fault: 0 V whatever is asked
        duty = P.volts_to_duty(v, self._supply_v, self._info.pwm_max if self._info else 1)
        if self._serial is not None and self._info is not None:
            self._send(P.encode_set_pwm(self._next_seq(), duty))
        if self._info is None:
            return 0.0
        # What the bridge will apply: the duty's voltage (the next sample confirms it).
        self._applied = P.duty_to_volts(duty, self._supply_v, self._info.pwm_max) if self._serial else 0.0
        return self._applied

    def applied_voltage(self) -> float:
        return self._applied

    def stop(self, now_ns: int) -> None:
        self.write(0.0, now_ns)

    def reset(self, initial_state=None) -> None:  # noqa: ARG002 - a real rig cannot be put back by software
        """Clear the device's latched errors, 0 V."""
        if self._serial is not None:
            self._send(P.encode_set_pwm(self._next_seq(), 0))
            self._send(P.encode_frame(P.RESET_FAULTS, self._next_seq()))
        self._applied = 0.0

    def status(self) -> RigStatus:
        e = self._decoder.errors
        values = {
            "link": "lost" if self._serial is None else ("fault" if self._fault else "ok"),
            "port": self.port,
            "baud": str(self.baud),
            "exchanges": str(self.exchanges),
            "answers": str(self.answers),
            "timeouts": str(self.timeouts),
            "late_answers": str(self.late_answers),
            "late_answers_used": str(self.late_used),
            "crc_errors": str(e.crc),
            "framing_errors": str(e.length + e.unknown_type),
            "device_error_frames": str(self.device_errors),
            "write_stalls": str(self.write_stalls),
            "write_errors": str(self.write_errors),
            "link_faults": str(self.faults),
            "reconnects": str(self.reconnects),
            "supply_v": f"{self._supply_v:.3f}",
            "device_status": f"0x{self._device_status:02x}",
            "pwm_max": str(self._info.pwm_max if self._info else 0),
        }
        if self._last_fault is not None:
            values["last_fault"] = f"{self._last_fault[0]} ({time.monotonic() - self._last_fault[1]:.1f} s ago)"
        if self._fault is not None:
            return RigStatus(2, self._fault, values)
        if self._last_fault is not None and time.monotonic() - self._last_fault[1] < RECENT_FAULT_S:
            # A 1 Hz /diagnostics snapshot must not miss a fault that came and went between two of them.
            return RigStatus(1, f"recovered from: {self._last_fault[0]}", values)
        recent = sum(self._window)
        if recent:
            return RigStatus(1, f"{recent} of the last {len(self._window)} exchanges lost to line errors", values)
        if self._device_status & P.STATUS_WATCHDOG:
            return RigStatus(1, "device watchdog cut the PWM", values)
        return RigStatus(0, "OK", values)
