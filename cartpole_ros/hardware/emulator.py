"""The device emulator: the home-built rig's firmware on a pseudo-terminal, the simulator's physics inside.

:class:`DeviceFirmware` is the firmware as a pure state machine (bytes in, timed
bytes out; time is passed in): integer encoder counts, a PWM duty of ``pwm_max``
steps on a measured supply voltage, its own answer latency, a device watchdog
(PWM off after ``watchdog_ms`` without SET_PWM), end-stop switches, host-frame
error counting -- with :class:`cartpole_ros.core.plant.PlantSimulator` as the rig it
drives.  :class:`PtyDevice` puts it on a pty (what a USB-serial rig looks like to
the host) and injects line faults: drop the line, corrupt a fraction of the
bytes, stall the firmware.

Physics time starts at the first non-zero SET_PWM (as ``hold_until_first_command``
in the simulated plant: a hand holds the pendulum until the loop runs; the driver's
0 V at connection does not count); fault times are seconds from then.
"""

from __future__ import annotations

import math
import os
import random
import select
import time
import tty
from dataclasses import dataclass, field

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.hardware import protocol as P
from cartpole_ros.core.plant import PlantSimulator
from cartpole_ros.core.rig import RigParams


class EmulatorError(CartpoleError):
    """Bad emulator option (fault spec, link path...): the message names it."""


@dataclass
class FirmwareCounters:
    requests: int = 0
    samples_sent: int = 0
    pwm_commands: int = 0
    rx_errors: int = 0
    watchdog_trips: int = 0


class DeviceFirmware:
    """What the microcontroller does, without I/O.  ``now_s`` is the device's own clock (monotonic seconds)."""

    def __init__(self, rig: RigParams, *, pwm_max: int = 1000, supply_v: float = 12.0, latency_us: int = 200,
                 watchdog_ms: int = 100, physics_rate_hz: float = 5000.0,
                 initial_state=(0.0, 0.02, 0.0, 0.0), seed: int = 0, hold_until_command: bool = True):
        if not 1 <= pwm_max <= 32767:
            raise EmulatorError(f"--pwm-max {pwm_max}: must be 1..32767")
        if not (0 < supply_v < 65.0):
            raise EmulatorError(f"--supply-v {supply_v:g}: must be in (0, 65) V")
        if not 0 <= latency_us <= 65535:
            raise EmulatorError(f"--latency-us {latency_us}: must be 0..65535")
        if not 1 <= watchdog_ms <= 65535:
            raise EmulatorError(f"--watchdog-ms {watchdog_ms}: must be 1..65535")
        self.rig = rig
        self.info = P.DeviceInfo(P.PROTOCOL_VERSION, pwm_max, rig.encoder_counts_cart, rig.encoder_counts_pendulum,
                                 int(round(supply_v * 1000)), watchdog_ms, latency_us)
        self.supply_v = supply_v
        self.sim = PlantSimulator(rig, physics_rate_hz, initial_state, seed=seed)
        self.hold = hold_until_command
        self.t0: float | None = None if hold_until_command else 0.0  # the fault clock: the first command
        self._phys_t0: float | None = self.t0  # physics time zero (again after a re-arm)
        self.rearms = 0
        self.boot_s: float | None = None
        self.duty = 0
        self.status = 0
        self.error = 0
        self.last_pwm_s: float | None = None
        self.decoder = P.FrameDecoder()
        self.counters = FirmwareCounters()
        self._rx_errors_seen = 0

    # -- physics --------------------------------------------------------------
    def run_time(self, now_s: float) -> float | None:
        """Seconds since the first non-zero SET_PWM (None before it)."""
        return None if self.t0 is None else now_s - self.t0

    def advance(self, now_s: float) -> None:
        if self.boot_s is None:
            self.boot_s = now_s
        if self.last_pwm_s is not None and self.duty and now_s - self.last_pwm_s > self.info.watchdog_ms / 1e3:
            cut = self.last_pwm_s + self.info.watchdog_ms / 1e3
            self._integrate(cut)
            self._set_duty(0)
            self.status |= P.STATUS_WATCHDOG
            self.counters.watchdog_trips += 1
        self._integrate(now_s)

    def _integrate(self, now_s: float) -> None:
        if self._phys_t0 is not None:
            self.sim.advance_to(now_s - self._phys_t0)

    def rearm(self, now_s: float) -> None:
        """The operator puts the rig back: cart at its start, pendulum at the initial state (upright), held
        by hand until the next non-zero SET_PWM, as at power-up (the counters read that state again, as a
        real pendulum counter re-zeroed at its index mark).  The fault clock runs on."""
        self.advance(now_s)
        self._set_duty(0)
        self.sim.reset()
        self._phys_t0 = None
        self.rearms += 1

    def _set_duty(self, duty: int) -> None:
        pm = self.info.pwm_max
        self.duty = max(-pm, min(pm, int(duty)))
        self.sim.set_voltage(P.duty_to_volts(self.duty, self.supply_v, pm))

    def counts(self) -> tuple[int, int]:
        x, th = self.sim.measure()
        return int(round(x / self.rig.x_resolution)), int(round(th / self.rig.theta_resolution))

    # -- the line ---------------------------------------------------------------
    def receive(self, data: bytes, now_s: float) -> list[tuple[float, bytes]]:
        """Handle bytes from the host; return (due time, bytes) answers, due after the device's latency."""
        self.advance(now_s)
        out: list[tuple[float, bytes]] = []
        for frame in self.decoder.feed(data):
            out.extend(self._handle(frame, now_s))
        errs = self.decoder.errors.total()
        if errs != self._rx_errors_seen:
            self.counters.rx_errors += errs - self._rx_errors_seen
            self._rx_errors_seen = errs
            self.status |= P.STATUS_RX_ERROR
            self.error = P.ERR_BAD_FRAME
            out.append((now_s, P.encode_error(0, P.ERR_BAD_FRAME, 0)))
        return out

    def _handle(self, frame: P.Frame, now_s: float) -> list[tuple[float, bytes]]:
        due = now_s + self.info.latency_us / 1e6
        if frame.type == P.REQ_SAMPLE:
            self.counters.requests += 1
            cart, pend = self.counts()  # latched now; answered after the latency
            status = self.status
            at = self.sim.at_end_stop
            status |= P.STATUS_LIMIT_NEG if at < 0 else P.STATUS_LIMIT_POS if at > 0 else 0
            sample = P.Sample(int((now_s - self.boot_s) * 1e6), cart, pend, self.duty, self.info.supply_mv,
                              status, self.error, self.counters.rx_errors)
            self.status &= ~P.STATUS_RX_ERROR
            self.counters.samples_sent += 1
            return [(due, P.encode_sample(frame.seq, sample))]
        if frame.type == P.SET_PWM:
            self.counters.pwm_commands += 1
            duty = P.decode_set_pwm(frame)
            if self._phys_t0 is None and duty != 0:
                self._phys_t0 = now_s  # the hand lets go at the first non-zero command: physics time starts
                if self.t0 is None:
                    self.t0 = now_s
            self._set_duty(duty)
            self.last_pwm_s = now_s
            self.status &= ~P.STATUS_WATCHDOG
            return []
        if frame.type == P.REQ_INFO:
            return [(due, P.encode_info(frame.seq, self.info))]
        if frame.type == P.RESET_FAULTS:
            self.status = 0
            self.error = 0
            return []
        # A device->host type sent to the device.
        self.error = P.ERR_UNKNOWN_TYPE
        return [(due, P.encode_error(frame.seq, P.ERR_UNKNOWN_TYPE, frame.type))]


# --------------------------------------------------------------------------- faults

@dataclass(frozen=True)
class Fault:
    kind: str  # drop | stall | corrupt
    at_s: float  # run time (s since the first non-zero SET_PWM)
    duration_s: float
    fraction: float = 0.0  # corrupt: probability that a byte is flipped


def parse_fault(spec: str) -> Fault:
    """``drop@T:S`` (line gone for S s), ``stall@T:MS`` (firmware stuck MS ms), ``corrupt@T:S:F`` (flip a
    fraction F of the bytes for S s)."""
    kind, _, rest = spec.partition("@")
    parts = rest.split(":")
    usage = "expected drop@T:S, stall@T:MS or corrupt@T:S:FRACTION"
    try:
        nums = [float(v) for v in parts]
    except ValueError:
        raise EmulatorError(f"--fault {spec!r}: {usage}") from None
    if not all(math.isfinite(v) and v >= 0 for v in nums):
        raise EmulatorError(f"--fault {spec!r}: times must be finite and >= 0")
    if kind == "drop" and len(nums) == 2:
        return Fault("drop", nums[0], nums[1])
    if kind == "stall" and len(nums) == 2:
        return Fault("stall", nums[0], nums[1] / 1e3)
    if kind == "corrupt" and len(nums) == 3:
        if not 0 <= nums[2] <= 1:
            raise EmulatorError(f"--fault {spec!r}: fraction must be in [0, 1]")
        return Fault("corrupt", nums[0], nums[1], nums[2])
    raise EmulatorError(f"--fault {spec!r}: {usage}")


@dataclass
class LineCounters:
    bytes_in: int = 0
    bytes_out: int = 0
    corrupted_bytes: int = 0
    drops: int = 0
    stalls: int = 0
    faults: list = field(default_factory=list)


STATE_EVERY_S = 0.02  # --state-file refresh


class PtyDevice:
    """The firmware on a pseudo-terminal.  ``link``: a symlink kept pointing at the current pty (the pty's
    name changes when the line is dropped and comes back, as a USB device's would without a udev rule)."""

    def __init__(self, firmware: DeviceFirmware, *, link: str | None = None, faults=(), corrupt_fraction: float = 0.0,
                 seed: int = 0, state_file: str | None = None):
        if not 0 <= corrupt_fraction <= 1:
            raise EmulatorError(f"--corrupt {corrupt_fraction:g}: must be in [0, 1]")
        self.fw = firmware
        self.link = link
        self.faults = sorted(faults, key=lambda f: f.at_s)
        self.base_corrupt = corrupt_fraction
        self.rng = random.Random(seed)
        self.counters = LineCounters()
        self.master = self.slave = -1
        self.path = ""
        self._pending: list[tuple[float, bytes]] = []
        self.state_file = state_file
        self._state_written = 0.0
        self.rearm_requested = False  # set from a signal handler (the operator's hand)
        self._open()

    def _open(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line discipline: a raw byte pipe, as a USB CDC device
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        if self.link:
            tmp = self.link + ".tmp"
            try:
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(self.path, tmp)
                os.replace(tmp, self.link)
            except OSError as exc:
                raise EmulatorError(f"--link {self.link}: cannot create the symlink: {exc.strerror}") from None

    def _close(self) -> None:
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

    def close(self) -> None:
        self._close()
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)

    def _active(self, kind: str, rt: float | None) -> Fault | None:
        if rt is None:
            return None
        for f in self.faults:
            if f.kind == kind and f.at_s <= rt < f.at_s + f.duration_s:
                return f
        return None

    def _corrupt(self, data: bytes, fraction: float) -> bytes:
        if not fraction:
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self.rng.random() < fraction:
                out[i] ^= self.rng.randrange(1, 256)
                self.counters.corrupted_bytes += 1
        return bytes(out)

    def _fraction(self, rt: float | None) -> float:
        f = self._active("corrupt", rt)
        return f.fraction if f else self.base_corrupt

    def run(self, duration_s: float = 0.0, stop=lambda: False) -> None:
        start = time.monotonic()
        if self.state_file:
            # Its own thread: a file system busy with other processes' writes must not delay the firmware.
            import threading

            done = []
            writer = threading.Thread(target=self._state_writer, args=(done,), daemon=True)
            writer.start()
        try:
            self._serve(start, duration_s, stop)
        finally:
            if self.state_file:
                done.append(1)
                writer.join(timeout=1.0)
                self._write_state(time.monotonic())

    def _state_writer(self, done: list) -> None:
        while not done:
            try:
                self._write_state(time.monotonic())
            except EmulatorError as exc:
                print(f"device-emulator: {exc}; no more snapshots", flush=True)
                return
            time.sleep(STATE_EVERY_S)

    def _serve(self, start: float, duration_s: float, stop) -> None:
        dropped_until = None
        stalled = None
        while not stop() and not (duration_s and time.monotonic() - start >= duration_s):
            now = time.monotonic()
            rt = self.fw.run_time(now)
            if self.rearm_requested:
                self.rearm_requested = False
                self.fw.rearm(now)
                self._log("operator: rig put back (pendulum upright, held until the next PWM command)")
            # --- line dropped: no pty at all, the firmware runs on (its watchdog cuts the PWM)
            if dropped_until is not None:
                self.fw.advance(now)
                if now >= dropped_until:
                    dropped_until = None
                    self._open()
                    self._log(f"line back on {self.path}")
                else:
                    time.sleep(0.005)
                    continue
            drop = self._active("drop", rt)
            if drop is not None and drop not in self.counters.faults:
                self.counters.faults.append(drop)
                self.counters.drops += 1
                self._close()
                self._pending.clear()
                dropped_until = now + drop.duration_s
                self._log(f"fault: line dropped for {drop.duration_s:g} s")
                continue
            # --- firmware stalled: nothing read, nothing answered, the PWM holds its last duty
            stall = self._active("stall", rt)
            if stall is not None and stall not in self.counters.faults:
                self.counters.faults.append(stall)
                self.counters.stalls += 1
                stalled = self.fw.t0 + stall.at_s + stall.duration_s
                self._log(f"fault: firmware stalled for {stall.duration_s * 1e3:g} ms")
            if stalled is not None:
                if now < stalled:
                    time.sleep(min(0.005, stalled - now))
                    continue
                stalled = None
            # --- normal service
            timeout = 0.01
            if self._pending:
                timeout = max(0.0, min(timeout, self._pending[0][0] - now))
            try:
                ready, _, _ = select.select([self.master], [], [], timeout)
            except (OSError, ValueError):
                ready = []
            now = time.monotonic()
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    data = b""  # no host has the pty open (EIO): nothing to read
                    time.sleep(0.002)
                if data:
                    self.counters.bytes_in += len(data)
                    data = self._corrupt(data, self._fraction(self.fw.run_time(now)))
                    self._pending.extend(self.fw.receive(data, now))
                    self._pending.sort(key=lambda item: item[0])
            else:
                self.fw.advance(now)
            while self._pending and self._pending[0][0] <= time.monotonic():
                _, out = self._pending.pop(0)
                out = self._corrupt(out, self._fraction(self.fw.run_time(time.monotonic())))
                try:
                    os.write(self.master, out)
                    self.counters.bytes_out += len(out)
                except OSError:
                    pass  # host gone / buffer full: the bytes are lost, as on a real line

    def state(self, now_s: float) -> dict:
        """What an observer beside the real rig would see (true state, PWM being applied) and the counters:
        for tests and tools, never read by the driver."""
        import dataclasses

        fw = self.fw
        return {"run_time_s": fw.run_time(now_s), "duty": fw.duty, "volts": fw.sim.voltage,
                "state": list(fw.sim.state), "rearms": fw.rearms, "line_up": self.master >= 0,
                "firmware": dataclasses.asdict(fw.counters),
                "line": {k: v for k, v in dataclasses.asdict(self.counters).items() if k != "faults"}}

    def _write_state(self, now_s: float) -> None:
        import json

        self._state_written = now_s
        tmp = self.state_file + ".tmp"
        try:
            with open(tmp, "w") as f:
                json.dump(self.state(now_s), f)
            os.replace(tmp, self.state_file)
        except OSError as exc:
            raise EmulatorError(f"--state-file {self.state_file}: cannot write: {exc.strerror}") from None

    def _log(self, text: str) -> None:
        rt = self.fw.run_time(time.monotonic())
        when = f"t = {rt:.3f} s" if rt is not None else "before the first command"
        print(f"device-emulator: {when}: {text}", flush=True)

    def summary(self) -> str:
        c, f = self.counters, self.fw.counters
        return (f"device-emulator: {f.requests} sample requests, {f.samples_sent} samples sent, "
                f"{f.pwm_commands} PWM commands, {f.rx_errors} bad host frames, {f.watchdog_trips} device "
                f"watchdog trips; line: {c.bytes_in} bytes in, {c.bytes_out} out, {c.corrupted_bytes} corrupted, "
                f"{c.drops} drops, {c.stalls} stalls")
