"""The conformance suite's checks (no rclpy): what any rig driver must do, judged from outside.

:mod:`cartpole_ros.tools.conformance.probe` drives a running driver over its topics (it
plays the controller: answers each sample, injects bad commands, goes silent, pulses
the motor) and records what it saw -- the samples, the applied-voltage readback, the
/diagnostics, its own commands, each with the probe's own arrival time.  The
functions here turn those records into named pass/fail results, each with the
measured figure.  Check names are stable (tests and docs refer to them)::

    topics_types      names, types and units of joint_states / applied_voltage / voltage_cmd
    qos               reliable + volatile publishers and subscription
    stamps_monotonic  sample stamps strictly increasing
    stamps_clock      no stamp from the future, stamps on the graph's clock (age at arrival small)
    rate_jitter       mean rate vs the declared rate, period jitter, gaps
    resolution_grid   readings whole multiples of the declared encoder resolution
    published_stamps_only  a command whose stamp is no published sample's is not applied
    refuse_nonfinite  NaN / +-inf commands not applied
    refuse_malformed  wrong names / fields not applied
    refuse_stale      a command stamped more than command_timeout_s ago not applied
    refuse_future     a command stamped in the future not applied
    clamp             |command| beyond the limit applied as the limit
    watchdog          0 V within command_timeout_s (+ one period + slack) after the last command
    sign_convention   positive volts accelerate the cart towards +x (opt-in pulse)
    reset_hold        ~/reset answers, applies 0 V until the next command, sampling goes on
    diagnostics_keys  the driver's DiagnosticStatus with hardware_id and the contract's keys
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cartpole_ros.ros import topics
from cartpole_ros.tools.conformance.pulses import (SIGN_MIN_SAMPLES, SIGN_MIN_SPAN_S, SIGN_PHASES, fit_acceleration,
                                                   pulse_run, run_span_s)
from cartpole_ros.tools.conformance.record import Readback, Record


CHECKS = ("topics_types", "qos", "stamps_monotonic", "stamps_clock", "rate_jitter", "resolution_grid",
          "published_stamps_only", "refuse_nonfinite", "refuse_malformed", "refuse_stale", "refuse_future",
          "clamp", "watchdog", "sign_convention", "reset_hold", "diagnostics_keys")

# Keys every rig node reports on /diagnostics (docs/interfaces.md; the launcher's --record and summary use them).
REQUIRED_DIAGNOSTIC_KEYS = ("samples", "commands_applied", "refused_nonfinite", "refused_malformed",
                            "refused_stale", "refused_future", "watchdog_trips", "applied_voltage_v",
                            "end_stop_hits")


@dataclass
class Thresholds:
    """Pass limits (docs/hardware.md#the-conformance-suite).  The defaults are for the rig's own computer;
    :meth:`loaded` are the timing limits for a shared or overloaded host (CI, the test machines)."""

    rate_tolerance: float = 0.03  # |mean rate / declared - 1| (gaps count against the mean)
    period_tolerance: float = 0.03  # |median interval / declared period - 1| (the rate the driver runs at)
    jitter_p99_periods: float = 0.75  # p99 |interval - period| in periods
    gap_fraction: float = 0.05  # intervals > 1.5 periods
    max_median_age_s: float = 0.02  # median sample age at arrival (stamps on the graph's clock)
    future_tolerance_s: float = 0.0005  # a stamp may be at most this much after its arrival
    grid_tolerance: float = 1e-6  # in counts
    watchdog_slack_s: float = 0.005  # beyond timeout + 1 period (the arrival is known to within a period)

    @classmethod
    def loaded(cls) -> "Thresholds":
        """A loaded host delays and drops periods of a correct driver (other processes at the same
        real-time priority, 2 cores shared by several test graphs): the mean rate may fall to half and
        the p99 jitter is the host's, not the driver's.  What stays a property of the driver is the rate
        it runs at when it runs -- the median interval, held to 10 %: a host so loaded that a correct
        driver's cycle takes longer than its period stretches most intervals (a CI run: median 2.062 ms
        at 500 Hz, 3.1 %), while a driver at 80 % of its declared rate is 25 % off and one publishing
        every other sample 100 %."""
        return cls(rate_tolerance=0.5, period_tolerance=0.10, jitter_p99_periods=math.inf, gap_fraction=0.5)


@dataclass
class Result:
    name: str
    passed: bool | None  # None: skipped
    figure: str

    def line(self) -> str:
        mark = "PASS" if self.passed else ("skip" if self.passed is None else "FAIL")
        return f"{mark}  {self.name:<22} {self.figure}"


def _pct(values, q):
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def _in_phase(rec: Record, name: str, skip: int = 3):
    """Readbacks that arrived during phase ``name``, without the first ``skip`` (a command shows in the
    readback of the next sample at the earliest, later when it arrives after that sample was latched)."""
    ph = rec.phases.get(name)
    if ph is None:
        return None
    return [r for r in rec.readbacks if ph.start_ns <= r.arrival_ns <= ph.end_ns][skip:]


# --------------------------------------------------------------------------- checks

def check_topics_types(rec: Record) -> Result:
    problems = []
    js = rec.graph.get(topics.JOINT_STATES, [])
    av = rec.graph.get(topics.APPLIED_VOLTAGE, [])
    sub = rec.graph.get("sub " + topics.VOLTAGE_CMD, [])
    for what, infos in (("joint_states publisher", js), ("applied_voltage publisher", av),
                        ("voltage_cmd subscription", sub)):
        if not infos:
            problems.append(f"no {what}")
        elif any(i[1] != "sensor_msgs/msg/JointState" for i in infos):
            problems.append(f"{what} type {infos[0][1]}")
    bad_names = sum(1 for s in rec.samples if sorted(s.names) != sorted(topics.JOINT_NAMES))
    bad_fields = sum(1 for s in rec.samples if s.n_position != 2 or s.n_velocity or s.n_effort)
    if bad_names:
        problems.append(f"{bad_names} samples not named [cart, pendulum]")
    if bad_fields:
        problems.append(f"{bad_fields} samples not position[2] only")
    # Units: metres and radians (not mm, counts or degrees) -- a reading must lie on the rail / in one turn.
    rail = rec.declared.rail_half_length_m
    out = sum(1 for s in rec.samples if not (abs(s.x) <= rail * 1.05 and abs(s.theta) <= 4 * math.pi))
    if out:
        problems.append(f"{out} readings outside |x| <= {rail:g} m / |theta| <= 4 pi rad (units?)")
    bad_rb = sum(1 for r in rec.readbacks if tuple(r.names) != (topics.CART_MOTOR,) or r.n_effort != 1)
    if bad_rb:
        problems.append(f"{bad_rb} readbacks not name [cart_motor] effort [V]")
    if not rec.samples:
        problems.append("no samples")
    if not rec.readbacks:
        problems.append("no applied-voltage readback")
    fig = f"{len(rec.samples)} samples, {len(rec.readbacks)} readbacks"
    return Result("topics_types", not problems, fig + ("; " + "; ".join(problems) if problems else ""))


def check_qos(rec: Record) -> Result:
    problems = []
    seen = 0
    for key in (topics.JOINT_STATES, topics.APPLIED_VOLTAGE, "sub " + topics.VOLTAGE_CMD):
        for node, _type, rel, dur in rec.graph.get(key, []):
            seen += 1
            if rel != "RELIABLE" or dur != "VOLATILE":
                problems.append(f"{key} ({node}): {rel}/{dur}")
    if not seen:
        return Result("qos", False, "no endpoints of the driver found")
    return Result("qos", not problems, f"{seen} endpoints reliable/volatile" if not problems else "; ".join(problems))


def check_stamps_monotonic(rec: Record) -> Result:
    st = [s.stamp_ns for s in rec.samples]
    bad = sum(1 for a, b in zip(st, st[1:]) if b <= a)
    rst = [r.stamp_ns for r in rec.readbacks]
    bad_rb = sum(1 for a, b in zip(rst, rst[1:]) if b <= a)
    return Result("stamps_monotonic", bool(st) and bad == 0 and bad_rb == 0,
                  f"{len(st)} samples, {bad} stamps not after the previous one; readback {bad_rb}")


def check_stamps_clock(rec: Record, th: Thresholds) -> Result:
    ages = [(s.arrival_ns - s.stamp_ns) / 1e9 for s in rec.samples]
    if not ages:
        return Result("stamps_clock", False, "no samples")
    future = sum(1 for a in ages if a < -th.future_tolerance_s)
    med = _pct(ages, 50)
    ok = future == 0 and 0 <= med <= th.max_median_age_s
    return Result("stamps_clock", ok, f"sample age at arrival p50 {med * 1e3:.3f} ms, min {min(ages) * 1e3:.3f} ms, "
                                      f"max {max(ages) * 1e3:.3f} ms; {future} from the future "
                                      f"(limits: p50 <= {th.max_median_age_s * 1e3:g} ms, none future)")


def check_rate_jitter(rec: Record, th: Thresholds) -> Result:
    st = [s.stamp_ns for s in rec.samples]
    if len(st) < 10:
        return Result("rate_jitter", False, f"only {len(st)} samples")
    period = 1e9 / rec.declared.sample_rate_hz
    intervals = [b - a for a, b in zip(st, st[1:]) if b > a]
    span = st[-1] - st[0]
    # Rate from the samples actually published over the span (gaps count against it).
    rate = (len(st) - 1) / (span / 1e9) if span > 0 else math.inf
    median = _pct(intervals, 50)
    jitter = [abs(i - period) for i in intervals]
    p99 = _pct(jitter, 99)
    gaps = sum(1 for i in intervals if i > 1.5 * period)
    limits = []
    if abs(rate / rec.declared.sample_rate_hz - 1) > th.rate_tolerance:
        limits.append(f"mean rate off by more than {th.rate_tolerance:.0%}")
    if not abs(median / period - 1) <= th.period_tolerance:
        limits.append(f"median period off by more than {th.period_tolerance:.0%}")
    if p99 > th.jitter_p99_periods * period:
        limits.append(f"p99 jitter > {th.jitter_p99_periods:g} period")
    if gaps > th.gap_fraction * len(intervals):
        limits.append(f"more than {th.gap_fraction:.0%} gaps")
    return Result("rate_jitter", not limits,
                  f"{rate:.1f} Hz (declared {rec.declared.sample_rate_hz:g}), median period {median / 1e6:.3f} ms "
                  f"(declared {period / 1e6:.3f}), jitter p50 {_pct(jitter, 50) / 1e3:.0f} us p99 {p99 / 1e3:.0f} us, "
                  f"{gaps} gaps > 1.5 periods in {len(intervals)}" + ("; " + ", ".join(limits) if limits else ""))


def check_resolution_grid(rec: Record, th: Thresholds) -> Result:
    d = rec.declared
    worst_x = max((abs(s.x / d.x_resolution_m - round(s.x / d.x_resolution_m)) for s in rec.samples), default=math.nan)
    worst_t = max((abs(s.theta / d.theta_resolution_rad - round(s.theta / d.theta_resolution_rad))
                   for s in rec.samples), default=math.nan)
    ok = worst_x <= th.grid_tolerance and worst_t <= th.grid_tolerance
    return Result("resolution_grid", ok, f"off-grid by at most {worst_x:.2e} counts (x, {d.x_resolution_m:.4g} m) "
                                         f"and {worst_t:.2e} counts (theta, {d.theta_resolution_rad:.4g} rad)")


def _probe_applied(r: Readback, probe: float, base: float) -> bool:
    """The readback shows the injected value (or something non-finite): the bad command was applied.

    0 V is not counted: on a loaded machine the watchdog may cut in between the probe's valid commands,
    and that is the watchdog doing its job, not the bad command being applied."""
    return not math.isfinite(r.volts) or abs(r.volts - probe) < 0.5 * abs(probe - base)


def _held(rec: Record, phase: str, name: str, what: str) -> Result:
    """The injected value of ``phase`` never shows in the readback."""
    rbs = _in_phase(rec, phase)
    if rbs is None:
        return Result(name, None, "not run")
    ph = rec.phases[phase]
    base, probe = ph.info["base"], ph.info["probe"]
    applied = sum(1 for r in rbs if _probe_applied(r, probe, base))
    sent = ph.info.get("sent", 0)
    if not rbs or not sent:
        return Result(name, False, f"nothing measured ({len(rbs)} readbacks, {sent} {what} sent)")
    at_base = sum(1 for r in rbs if abs(r.volts - base) < 1e-2 * abs(probe - base) + 0.02)
    return Result(name, applied == 0, f"{sent} {what} sent: applied in {applied} of {len(rbs)} readbacks "
                                      f"({at_base} at the held {base:g} V)")


def check_published_stamps_only(rec: Record) -> Result:
    return _held(rec, "unpublished", "published_stamps_only", "commands with unpublished stamps")


def check_refuse_nonfinite(rec: Record) -> Result:
    return _held(rec, "nonfinite", "refuse_nonfinite", "NaN/inf commands")


def check_refuse_malformed(rec: Record) -> Result:
    return _held(rec, "malformed", "refuse_malformed", "malformed commands")


def check_refuse_future(rec: Record) -> Result:
    return _held(rec, "future", "refuse_future", "future-stamped commands")


def check_refuse_stale(rec: Record) -> Result:
    ph = rec.phases.get("stale")
    if ph is None:
        return Result("refuse_stale", None, "not run")
    rbs = [r for r in rec.readbacks if ph.start_ns <= r.arrival_ns <= ph.end_ns]
    probe = ph.info["probe"]
    applied = sum(1 for r in rbs if _probe_applied(r, probe, 0.0))
    if not ph.info.get("sent"):
        return Result("refuse_stale", False, "no stale command could be sent")
    return Result("refuse_stale", applied == 0 and bool(rbs),
                  f"command stamped {ph.info['age_s'] * 1e3:.0f} ms old (timeout "
                  f"{rec.declared.command_timeout_s * 1e3:g} ms): applied in {applied} of {len(rbs)} readbacks")


def check_clamp(rec: Record) -> Result:
    lim = rec.declared.voltage_limit_v
    out = []
    ok = True
    for name, sign in (("clamp_pos", 1), ("clamp_neg", -1)):
        ph = rec.phases.get(name)
        if ph is None:
            return Result("clamp", None, "not run")
        # The phase's readbacks and the next three: a command shows in a later sample's readback.
        after = [r for r in rec.readbacks if r.arrival_ns > ph.end_ns][:3]
        rbs = [r for r in rec.readbacks if ph.start_ns <= r.arrival_ns <= ph.end_ns] + after
        vals = [r.volts for r in rbs if math.isfinite(r.volts)]
        peak = max(vals, key=lambda v: sign * v) if vals else math.nan
        # Reached the limit (within 2 % -- a PWM step) and never beyond it.
        good = bool(vals) and len(vals) == len(rbs) and lim * 0.98 <= sign * peak <= lim * (1 + 1e-6)
        ok = ok and good
        out.append(f"{sign * 2 * lim:+g} V -> {peak:+.4g} V")
    return Result("clamp", ok, f"limit {lim:g} V: " + ", ".join(out))


def check_watchdog(rec: Record, th: Thresholds) -> Result:
    """After the last command (a distinct value), no readback latched later than timeout + one period +
    slack after that command reached the driver shows it still applied.

    When the command reached the driver is bounded from outside by the first readback showing its value
    (latched after the arrival), so the check does not depend on how fast the probe's message travelled.
    Judged on readback stamps (the driver's latch instants; stamps_clock checks their clock)."""
    ph = rec.phases.get("watchdog")
    if ph is None or "last_value" not in rec.phases:
        return Result("watchdog", None, "not run")
    v = ph.info["base"]
    start = rec.phases["last_value"].start_ns
    rbs = [r for r in rec.readbacks if start <= r.arrival_ns <= ph.end_ns]
    shown = [r for r in rbs if math.isfinite(r.volts) and abs(r.volts - v) < 0.1 * abs(v)]
    if not shown:
        return Result("watchdog", False, f"the last command ({v:g} V) never showed in the readback")
    arrived = shown[0].stamp_ns  # the last command reached the driver at or before this latch
    period = 1.0 / rec.declared.sample_rate_hz
    limit = rec.declared.command_timeout_s + period + th.watchdog_slack_s
    held_until = (max(r.stamp_ns for r in shown) - arrived) / 1e9
    zero = [r for r in rbs if r.stamp_ns > arrived and math.isfinite(r.volts) and abs(r.volts) < 0.1 * abs(v)]
    measured = any((r.stamp_ns - arrived) / 1e9 > limit for r in rbs)
    first_zero = (zero[0].stamp_ns - arrived) / 1e9 if zero else math.nan
    ok = measured and bool(zero) and held_until <= limit
    return Result("watchdog", ok, f"last command ({v:g} V) held until +{held_until * 1e3:.1f} ms, 0 V from "
                                  f"+{first_zero * 1e3:.1f} ms after its first readback (timeout "
                                  f"{rec.declared.command_timeout_s * 1e3:g} ms, limit {limit * 1e3:.1f} ms)"
                                  + ("" if measured else "; no readback after the limit"))


def check_sign_convention(rec: Record) -> Result:
    """Fit the cart's acceleration over the samples taken while the readback says the pulse voltage was
    applied (aligned by the driver's own readback, so a slow loop does not smear the windows).  A window
    shorter than half its target is not judged: too little motion to tell the sign (FAIL, said so)."""
    if not rec.sign_pulse:
        return Result("sign_convention", None, "not run (opt-in: --sign-pulse)")
    accs = []
    short = []
    for name, span_min, n_min in zip(SIGN_PHASES, SIGN_MIN_SPAN_S, SIGN_MIN_SAMPLES):
        ph = rec.phases.get(name)
        if ph is None:
            return Result("sign_convention", False, f"phase {name} missing")
        v = ph.info["volts"]
        pts = pulse_run(rec.samples, rec.readbacks, ph, v)[1:]  # the first: the voltage changed at some instant before it
        span = run_span_s(pts)
        if span < 0.5 * span_min or len(pts) < n_min // 2:
            short.append(f"{name} {len(pts)} samples over {span * 1e3:.0f} ms")
        accs.append((v, fit_acceleration([p.stamp_ns / 1e9 for p in pts], [p.x for p in pts]), len(pts), span))
    (va, aa, *_), (vb, ab, *_), (vc, ac, *_) = accs
    # The difference between neighbouring pulses of opposite sign: the pendulum's reaction on the cart
    # (it leans further while the pulses run) is nearly the same in both and cancels.
    ok = (not short and all(math.isfinite(a) for _v, a, _n, _s in accs) and (aa - ab) * (va - vb) > 0
          and (ac - ab) * (vc - vb) > 0)
    return Result("sign_convention", ok, "cart acceleration " + ", ".join(
        f"{a:+.3f} m/s^2 at {v:+g} V ({n} samples, {sp * 1e3:.0f} ms)" for v, a, n, sp in accs)
        + (f"; too short to judge: {', '.join(short)}" if short else ""))


def check_reset_hold(rec: Record) -> Result:
    ph = rec.phases.get("reset")
    if ph is None:
        return Result("reset_hold", None, "not run")
    if rec.reset_response is None:
        return Result("reset_hold", False, f"no {rec.driver_node}/reset service (std_srvs/Trigger) answered")
    success, message = rec.reset_response
    after = [r for r in rec.readbacks if ph.info["answered_ns"] + int(5e6) <= r.arrival_ns <= ph.end_ns]
    samples = [s for s in rec.samples if ph.start_ns <= s.arrival_ns <= ph.end_ns]
    nonzero = sum(1 for r in after if not (math.isfinite(r.volts) and abs(r.volts) < 1e-3))
    ok = bool(success) and bool(after) and nonzero == 0 and len(samples) >= 5
    return Result("reset_hold", ok, f"reset answered success={bool(success)} ({message!r}); after it "
                                    f"{nonzero} of {len(after)} readbacks not 0 V, {len(samples)} samples kept coming")


def check_diagnostics_keys(rec: Record) -> Result:
    mine = [d for d in rec.diagnostics if rec.driver_node and d[0].endswith(rec.driver_node.rsplit("/", 1)[-1])]
    if not mine:
        names = sorted({d[0] for d in rec.diagnostics})
        return Result("diagnostics_keys", False, f"no DiagnosticStatus named after {rec.driver_node!r} "
                                                 f"(seen: {names})")
    name, hwid, level, values = mine[-1]
    missing = [k for k in REQUIRED_DIAGNOSTIC_KEYS if k not in values]
    ok = bool(hwid) and not missing and level in (0, 1, 2)
    return Result("diagnostics_keys", ok, f"{name!r} hardware_id {hwid!r}, level {level}, {len(values)} keys"
                                          + (f"; missing {missing}" if missing else ""))


def evaluate(rec: Record, th: Thresholds | None = None) -> list[Result]:
    th = th or Thresholds()
    return [
        check_topics_types(rec), check_qos(rec), check_stamps_monotonic(rec), check_stamps_clock(rec, th),
        check_rate_jitter(rec, th), check_resolution_grid(rec, th), check_published_stamps_only(rec),
        check_refuse_nonfinite(rec), check_refuse_malformed(rec), check_refuse_stale(rec), check_refuse_future(rec),
        check_clamp(rec), check_watchdog(rec, th), check_sign_convention(rec), check_reset_hold(rec),
        check_diagnostics_keys(rec),
    ]


def report(results: list[Result]) -> str:
    failed = [r.name for r in results if r.passed is False]
    lines = [r.line() for r in results]
    lines.append(f"{sum(1 for r in results if r.passed)} passed, {len(failed)} failed, "
                 f"{sum(1 for r in results if r.passed is None)} skipped" + (f": {', '.join(failed)}" if failed else ""))
    return "\n".join(lines)
