"""Stamp and plausibility checks of every loop input, in one place (no rclpy, hot path).

Shared by the plant, observer and controller nodes and by hardware drivers, so the
nodes refuse the same things for the same reasons.  Every check returns the *kind*
of refusal (a short string, counted by :class:`Refusals`) or ``None`` when the
input is acceptable; nothing here changes state on a refusal, so a refused message
never locks the genuine stream out.

Stamps (:class:`StampGate`)
    * ``future``: stamped later than the node's clock plus a small tolerance.  A
      genuine sample is stamped when it was taken, so it is never ahead of the
      clock of a node on the same clock (a hardware driver on another machine:
      raise the tolerance).  Without this check one message stamped +2000 s made
      the observer predict 10^6 periods and the controller drop every estimate.
    * ``old`` / ``duplicate``: not strictly newer than the last *accepted* stamp.
    * :meth:`StampGate.reset` clears the history (the nodes' ``~/reset``).

Measurement jumps (:class:`JumpBound`, :class:`JumpCheck`)
    The rig cannot move farther in ``dt`` than its fastest motion allows:

    * cart: ``|xdot| <= v_max = voltage_limit * r_1 / K_b`` -- the motor's no-load
      speed: above it the back-emf ``K_b xdot / r_1`` exceeds the amplifier's limit and
      the motor brakes the cart (Table 1 rig: 12 V * 0.1 m / 0.407 V s = 2.95 m/s);
    * pendulum: ``|thetadot| <= w_max = sqrt(4 g / l + (v_max / l)^2)`` -- the rate of
      a pendulum that fell from upright at rest (energy ``m g l (1 - cos theta)``, at
      most ``2 m g l``) plus the rate a cart stopped dead at an end stop from ``v_max``
      gives it (Table 1 rig: 12.3 rad/s);

    times a safety factor (default 3: pushes, kicks and energy the motor pumps into a
    swinging pendulum), plus two encoder counts and 8 noise standard deviations of
    slack.  At 500 Hz the Table 1 rig's bound per period is 18.0 mm and 77 mrad: a
    jump of +1 m (or +1 rad) in one period is refused.  The bound grows with the time
    between the stamps up to ``MAX_DT_PERIODS`` (10) periods and then stays (0.18 m,
    0.74 rad): otherwise a stall of the genuine stream would let an implausible
    message in (measured: a 200 Hz stream of +1 m measurements got in after ~0.1 s
    stalls on a loaded machine); a genuine move larger than that after a long gap is
    taken by the re-anchoring below.  A rig with ``K_b = 0`` has no
    speed limit from the motor: the cart check then only uses the rail
    (``2 rail_half_length``).

    A genuine jump -- the plant's ``~/reset`` puts the rig back to its initial
    state -- must not lock the stream out for good: when refused measurements are
    consistent with each other (each within the bound of the one before, stamps
    increasing) for at least ``reanchor_s`` (0.25 s) of stamps and
    ``reanchor_samples`` (5) messages, and no acceptable measurement came in
    between, the check answers ``REANCHOR``: the new stream is taken as the rig's
    (the observer restarts its estimate from it).  A hostile message interleaved
    with the genuine stream never gets there: the next genuine sample breaks its
    chain; nor does a burst sent back to back (its stamps span too little time).
    Without publisher identities a hostile stream *alone* for 0.25 s (the genuine
    one silent that long) is indistinguishable from a reset: the bound is long so
    that the stalls of a loaded machine (measured: 20-100 ms, which let a hostile
    200 Hz stream in with a 10 ms chain) do not open the door.  The ``~/reset``
    services clear the history at once (:meth:`JumpCheck.reset`).

Commands (:class:`CommandGate`) -- the plant's rule, mirrored by the observer
    A command applies only when it is finite, its stamp is that of a sample the
    plant published (and the observer saw), newer than the last applied command and
    not older than ``command_timeout_s`` behind the latest sample; the volts are
    clamped to the amplifier limit.  Lockstep has always refused anything else.

References (:func:`reference_problem`)
    ``|r| <= rail_half_length - margin``: a reference the cart cannot reach without
    hitting the end stop is refused with the reason.

Logging (:class:`Refusals`)
    Counts every refusal by kind and gives at most one log line per kind per
    interval ("n refused in the last 1.0 s, m in all; last: ..."), never one per
    message.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from cartpole_ros.core.errors import CartpoleError

NS = 1_000_000_000

# Refusal kinds (the counters' names on /diagnostics and in the summaries).
FUTURE = "future"
OLD = "old"
DUPLICATE = "duplicate"
MALFORMED = "malformed"
NONFINITE = "nonfinite"
JUMP = "jump"
REANCHOR = "reanchor"  # not a refusal: a jump that persisted, taken as the rig's new state
UNMATCHED = "unmatched"
STALE = "stale"
REFERENCE = "reference"

DEFAULT_FUTURE_TOLERANCE_S = 0.005
DEFAULT_JUMP_SAFETY = 3.0
DEFAULT_REANCHOR_SAMPLES = 5
DEFAULT_REANCHOR_S = 0.25
MAX_DT_PERIODS = 10  # the jump bound stops growing after this many sample periods between stamps
SAMPLE_MEMORY = 256  # sample stamps a CommandGate remembers (0.5 s at 500 Hz; older ones are stale anyway)


class StampError(CartpoleError):
    """An invalid configuration of a check (negative tolerance, ...)."""


# --------------------------------------------------------------------------- stamps

class StampGate:
    """Stamps of one input: not from the future, strictly newer than the last accepted.

    ``future_tolerance_ns``: how far ahead of the node's clock a stamp may be.
    """

    __slots__ = ("future_tolerance_ns", "last_ns")

    def __init__(self, future_tolerance_ns: int):
        if not future_tolerance_ns >= 0:
            raise StampError(f"future tolerance must be >= 0 ns, got {future_tolerance_ns}")
        self.future_tolerance_ns = int(future_tolerance_ns)
        self.last_ns: int | None = None

    def check(self, stamp_ns: int, now_ns: int) -> str | None:
        """Kind of refusal of ``stamp_ns`` at node time ``now_ns``, or None (does not accept it)."""
        if stamp_ns - now_ns > self.future_tolerance_ns:
            return FUTURE
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            return DUPLICATE if stamp_ns == last else OLD
        return None

    def accept(self, stamp_ns: int) -> None:
        self.last_ns = stamp_ns

    def reset(self) -> None:
        """Forget the history: the next stamp (not from the future) is accepted."""
        self.last_ns = None


def future_tolerance_ns(tolerance_s: float, period_ns: float) -> int:
    """The nodes' tolerance: the parameter plus two sample periods.

    The two periods cover lockstep, where the node's clock is the plant's /clock and a
    sample may be processed just before the /clock message of its own time.
    """
    return int(tolerance_s * NS + 2 * period_ns)


# --------------------------------------------------------------------------- jumps

@dataclass(frozen=True)
class JumpBound:
    """Largest plausible change of the measurement (x m, theta rad) in ``dt`` seconds."""

    x_speed_m_s: float
    theta_rate_rad_s: float
    x_slack_m: float
    theta_slack_rad: float
    x_span_m: float  # the rail: no x change can be larger than 2 rail_half_length (+ slack)

    @classmethod
    def from_rig(cls, rig, safety: float = DEFAULT_JUMP_SAFETY) -> "JumpBound":
        """The bound for ``rig`` (a :class:`cartpole_ros.core.rig.RigParams`); see the module doc."""
        if not safety >= 1.0:
            raise StampError(f"jump safety factor must be >= 1, got {safety}")
        v_max = rig.voltage_limit * rig.r_1 / rig.K_b if rig.K_b > 0 else math.inf
        w_max = math.sqrt(4.0 * rig.g / rig.l + (v_max / rig.l) ** 2) if math.isfinite(v_max) else math.inf
        x_res = rig.x_resolution  # the rig's own cart encoder (motor pulley, own pinion or counts/m)
        th_res = rig.theta_resolution
        return cls(
            x_speed_m_s=safety * v_max,
            theta_rate_rad_s=safety * w_max,
            x_slack_m=2.0 * x_res + 8.0 * rig.noise_std_x,
            theta_slack_rad=2.0 * th_res + 8.0 * rig.noise_std_theta,
            x_span_m=2.0 * rig.rail_half_length,
        )

    def limits(self, dt_s: float) -> tuple[float, float]:
        """(max |dx| m, max |dtheta| rad) over ``dt_s`` seconds."""
        dx = min(self.x_speed_m_s * dt_s, self.x_span_m) + self.x_slack_m
        dth = self.theta_rate_rad_s * dt_s + self.theta_slack_rad
        return dx, dth


class JumpCheck:
    """Refuses a measurement that moved farther since the last accepted one than the rig can.

    ``min_dt_s``: the shortest interval the bound is evaluated for (one sample
    period: two stamps closer than that still bound the motion of one period);
    ``max_dt_s``: the longest (default ``MAX_DT_PERIODS`` periods; see the module doc).
    """

    __slots__ = ("bound", "min_dt_ns", "max_dt_ns", "reanchor_samples", "reanchor_ns", "last", "_chain",
                 "_chain_n", "_chain_t0")

    def __init__(self, bound: JumpBound, min_dt_s: float, reanchor_samples: int = DEFAULT_REANCHOR_SAMPLES,
                 max_dt_s: float | None = None, reanchor_s: float = DEFAULT_REANCHOR_S):
        if reanchor_samples < 1:
            raise StampError(f"reanchor_samples must be >= 1, got {reanchor_samples}")
        self.bound = bound
        self.min_dt_ns = int(min_dt_s * NS)
        self.max_dt_ns = int((MAX_DT_PERIODS * min_dt_s if max_dt_s is None else max_dt_s) * NS)
        self.reanchor_samples = int(reanchor_samples)
        self.reanchor_ns = max(int(reanchor_s * NS), (self.reanchor_samples - 1) * self.min_dt_ns)
        self.last: tuple[int, float, float] | None = None  # (stamp ns, x, theta) accepted
        self._chain: tuple[int, float, float] | None = None  # last refused one
        self._chain_n = 0
        self._chain_t0 = 0  # stamp of the chain's first sample

    def _within(self, ref, stamp_ns: int, x: float, theta: float) -> bool:
        dt = min(max(stamp_ns - ref[0], self.min_dt_ns), self.max_dt_ns) / NS
        dx, dth = self.bound.limits(dt)
        return abs(x - ref[1]) <= dx and abs(theta - ref[2]) <= dth

    def check(self, stamp_ns: int, x: float, theta: float) -> str | None:
        """None (plausible), :data:`JUMP` (refused) or :data:`REANCHOR` (a persistent jump: accept)."""
        last = self.last
        if last is None or self._within(last, stamp_ns, x, theta):
            self._chain = None
            self._chain_n = 0
            return None
        chain = self._chain
        if chain is not None and stamp_ns > chain[0] and self._within(chain, stamp_ns, x, theta):
            self._chain_n += 1
        else:
            self._chain_n = 1
            self._chain_t0 = stamp_ns
        self._chain = (stamp_ns, x, theta)
        if (self._chain_n >= self.reanchor_samples
                and stamp_ns - self._chain_t0 >= self.reanchor_ns):
            self._chain = None
            self._chain_n = 0
            return REANCHOR
        return JUMP

    def accept(self, stamp_ns: int, x: float, theta: float) -> None:
        self.last = (stamp_ns, x, theta)

    def reset(self) -> None:
        self.last = None
        self._chain = None
        self._chain_n = 0


# --------------------------------------------------------------------------- commands

class CommandGate:
    """The plant's command rule: only finite commands answering a published sample apply.

    The plant calls :meth:`sample` for every sample it publishes; the observer for
    every measurement it accepts.  :meth:`check` gives the refusal kind or None;
    :meth:`accept` records the applied command; :meth:`reset` forgets everything.
    """

    __slots__ = ("voltage_limit", "timeout_ns", "_stamps", "_set", "latest_sample_ns", "last_applied_ns")

    def __init__(self, voltage_limit: float, timeout_ns: float, memory: int = SAMPLE_MEMORY):
        if not (math.isfinite(voltage_limit) and voltage_limit > 0):
            raise StampError(f"voltage limit must be > 0, got {voltage_limit}")
        self.voltage_limit = float(voltage_limit)
        self.timeout_ns = timeout_ns
        self._stamps: deque[int] = deque(maxlen=memory)
        self._set: set[int] = set()
        self.latest_sample_ns: int | None = None
        self.last_applied_ns: int | None = None

    def sample(self, stamp_ns: int) -> None:
        """A sample with this stamp was published (plant) / accepted (observer)."""
        stamps = self._stamps
        if len(stamps) == stamps.maxlen:
            self._set.discard(stamps[0])
        stamps.append(stamp_ns)
        self._set.add(stamp_ns)
        self.latest_sample_ns = stamp_ns

    def check(self, stamp_ns: int, volts) -> str | None:
        if volts is None:
            return MALFORMED
        if not math.isfinite(volts):
            return NONFINITE
        last = self.last_applied_ns
        if last is not None and stamp_ns <= last:
            return DUPLICATE if stamp_ns == last else OLD
        if stamp_ns not in self._set:
            return UNMATCHED
        if self.latest_sample_ns - stamp_ns > self.timeout_ns:
            return STALE
        return None

    def clamp(self, volts: float) -> float:
        lim = self.voltage_limit
        return lim if volts > lim else -lim if volts < -lim else volts

    def accept(self, stamp_ns: int) -> None:
        self.last_applied_ns = stamp_ns

    def reset(self) -> None:
        self._stamps.clear()
        self._set.clear()
        self.latest_sample_ns = None
        self.last_applied_ns = None


# --------------------------------------------------------------------------- references

def reference_limit(rail_half_length: float, margin_m: float) -> float:
    """Largest |reference| accepted, m."""
    return rail_half_length - margin_m


def reference_problem(r: float, rail_half_length: float, margin_m: float) -> str | None:
    """Why cart reference ``r`` (m) is refused, or None."""
    if not math.isfinite(r):
        return f"reference {r} m is not finite"
    lim = reference_limit(rail_half_length, margin_m)
    if abs(r) > lim:
        return (f"reference {r:g} m is beyond the rail: |r| must be <= {lim:g} m (rail_half_length "
                f"{rail_half_length:g} m less reference_margin_m {margin_m:g} m)")
    return None


# --------------------------------------------------------------------------- counting + throttled logging

class Refusals:
    """Refusals counted by kind; at most one log line per kind per ``interval_s``.

    ``refuse(kind, detail, now_s)`` counts and returns a line to log (the first
    refusal of a kind at once, then one per interval summing what came in between)
    or None; ``flush(now_s)`` returns the lines still owed for kinds whose interval
    has elapsed (call it from a timer, so the last burst is reported too).
    """

    __slots__ = ("interval_s", "totals", "_pending", "_last_line", "_detail")

    def __init__(self, interval_s: float = 1.0):
        self.interval_s = float(interval_s)
        self.totals: dict[str, int] = {}
        self._pending: dict[str, int] = {}
        self._last_line: dict[str, float] = {}
        self._detail: dict[str, str] = {}

    def count(self, kind: str) -> int:
        return self.totals.get(kind, 0)

    @property
    def total(self) -> int:
        return sum(self.totals.values())

    def refuse(self, kind: str, detail: str, now_s: float) -> str | None:
        self.totals[kind] = self.totals.get(kind, 0) + 1
        self._pending[kind] = self._pending.get(kind, 0) + 1
        self._detail[kind] = detail
        last = self._last_line.get(kind)
        if last is None or now_s - last >= self.interval_s:
            return self._line(kind, now_s, last)
        return None

    def _line(self, kind: str, now_s: float, last: float | None) -> str:
        n = self._pending.pop(kind, 0)
        self._last_line[kind] = now_s
        span = "" if last is None else f" in the last {now_s - last:.1f} s"
        return f"refused {n} {kind}{span} ({self.totals[kind]} in all); last: {self._detail[kind]}"

    def flush(self, now_s: float) -> list[str]:
        out = []
        for kind in list(self._pending):
            last = self._last_line.get(kind)
            if last is None or now_s - last >= self.interval_s:
                out.append(self._line(kind, now_s, last))
        return out

    def items(self):
        return sorted(self.totals.items())


__all__ = [
    "StampError", "StampGate", "future_tolerance_ns", "JumpBound", "JumpCheck", "CommandGate", "Refusals",
    "reference_problem", "reference_limit",
    "FUTURE", "OLD", "DUPLICATE", "MALFORMED", "NONFINITE", "JUMP", "REANCHOR", "UNMATCHED", "STALE", "REFERENCE",
]
