"""cartpole_ros.core.stamps: the shared stamp / plausibility checks (plain Python, microseconds)."""

import math

import pytest

from cartpole_ros.core import stamps
from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.stamps import CommandGate, JumpBound, JumpCheck, Refusals, StampGate

MS = 1_000_000
PERIOD = 2 * MS  # 500 Hz


def test_future_stamp_refused_beyond_tolerance_only():
    g = StampGate(5 * MS)
    now = 1_000 * MS
    assert g.check(now + 5 * MS, now) is None
    assert g.check(now + 5 * MS + 1, now) == stamps.FUTURE
    assert g.check(now + 2000 * 1000 * MS, now) == stamps.FUTURE


def test_refusal_does_not_change_history():
    g = StampGate(5 * MS)
    g.accept(100 * MS)
    assert g.check(10_000_000 * MS, 100 * MS) == stamps.FUTURE
    # The future stamp was not accepted: the genuine next sample still is.
    assert g.check(102 * MS, 103 * MS) is None


def test_strictly_newer_and_duplicate():
    g = StampGate(0)
    g.accept(10)
    assert g.check(10, 100) == stamps.DUPLICATE
    assert g.check(9, 100) == stamps.OLD
    assert g.check(11, 100) is None


def test_reset_clears_history():
    g = StampGate(0)
    g.accept(500)
    assert g.check(100, 1000) == stamps.OLD
    g.reset()
    assert g.check(100, 1000) is None


def test_negative_tolerance_is_an_error():
    with pytest.raises(stamps.StampError):
        StampGate(-1)


def test_tolerance_adds_two_periods():
    assert stamps.future_tolerance_ns(0.005, PERIOD) == 9 * MS


# --------------------------------------------------------------------------- jumps

def _independent_bound(rig, dt, safety=3.0):
    # Recomputed here from the physics stated in the docs, not from the module.
    v = rig.voltage_limit * rig.r_1 / rig.K_b
    w = math.sqrt(4 * rig.g / rig.l + (v / rig.l) ** 2)
    return (safety * v * dt + 2 * 2 * math.pi * rig.r_1 / rig.encoder_counts_cart,
            safety * w * dt + 2 * 2 * math.pi / rig.encoder_counts_pendulum)


def test_table1_bound_per_period():
    rig = RigParams()
    dx, dth = JumpBound.from_rig(rig).limits(0.002)
    ex, eth = _independent_bound(rig, 0.002)
    assert dx == pytest.approx(ex) and dth == pytest.approx(eth)
    # The figures the module doc quotes.
    assert round(dx * 1e3, 1) == 18.0 and round(dth * 1e3) == 77
    assert rig.voltage_limit * rig.r_1 / rig.K_b == pytest.approx(2.948, abs=1e-3)


def test_free_fall_stays_inside_the_bound():
    # The pendulum falling from upright with the cart driven at full voltage: simulate it
    # with the model and check no sample-to-sample change comes near the bound.
    from cartpole_ros.core.model import rk4_step

    rig = RigParams()
    dx, dth = JumpBound.from_rig(rig, safety=1.0).limits(0.002)
    s = (0.0, 0.01, 0.0, 0.0)
    worst_x = worst_th = 0.0
    for _ in range(1500):  # 3 s at 500 Hz
        prev = s
        for _ in range(10):
            s = rk4_step(rig, s, 12.0, 0.0002)
        worst_x = max(worst_x, abs(s[0] - prev[0]))
        worst_th = max(worst_th, abs(s[1] - prev[1]))
    assert 0 < worst_x < dx and 0 < worst_th < dth


def test_jump_of_one_metre_refused_and_genuine_kept():
    rig = RigParams()
    j = JumpCheck(JumpBound.from_rig(rig), 0.002)
    assert j.check(0, 0.0, 0.02) is None
    j.accept(0, 0.0, 0.02)
    assert j.check(PERIOD, 1.0, 0.02) == stamps.JUMP
    assert j.check(PERIOD, 0.0, 1.02) == stamps.JUMP
    assert j.check(PERIOD, 0.001, 0.021) is None


def test_bound_grows_with_the_gap_up_to_ten_periods():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002)
    j.accept(0, 0.0, 0.0)
    assert j.check(PERIOD, 0.1, 0.0) == stamps.JUMP
    assert j.check(10 * PERIOD, 0.1, 0.0) is None  # 20 ms later 0.1 m is possible
    # ... but not 1 m, however long the genuine stream stalled (a hostile "now" stamp after a stall).
    assert j.check(100 * PERIOD, 1.0, 0.0) == stamps.JUMP
    assert j.check(100 * PERIOD, 0.0, 1.0) == stamps.JUMP


def test_genuine_move_after_a_long_gap_reanchors():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002)
    j.accept(0, 0.0, 0.0)
    kinds = [j.check(S_GAP + k * PERIOD, 0.5 + 0.001 * k, 0.0) for k in range(126)]
    assert kinds == [stamps.JUMP] * 125 + [stamps.REANCHOR]


S_GAP = 400 * PERIOD


def test_interleaved_hostile_jumps_never_reanchor():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002, reanchor_samples=5)
    j.accept(0, 0.0, 0.0)
    t = 0
    for k in range(100):
        t += PERIOD // 2
        assert j.check(t, 1.0, 0.0) == stamps.JUMP  # hostile, always the same value
        t += PERIOD // 2
        assert j.check(t, 0.0, 0.0) is None  # genuine breaks the chain
        j.accept(t, 0.0, 0.0)


def test_persistent_jump_reanchors_after_a_quarter_second():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002, reanchor_samples=5)
    j.accept(0, 0.9, 3.1)  # fallen pendulum
    kinds = [j.check(k * PERIOD, 0.0, 0.02) for k in range(1, 200)]  # plant reset: held at the initial state
    first = kinds.index(stamps.REANCHOR)
    assert set(kinds[:first]) == {stamps.JUMP}
    assert first * PERIOD == 250 * MS  # 0.25 s of stamps after the first refused one (k = 1)


def test_hostile_stream_during_a_100ms_stall_does_not_reanchor():
    # The genuine stream silent for 100 ms (a loaded machine), a hostile 200 Hz stream alone meanwhile.
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002)
    j.accept(0, 0.0, 0.0)
    assert [j.check(k * 5 * MS, 1.0, 1.0) for k in range(1, 21)] == [stamps.JUMP] * 20
    assert j.check(100 * MS + PERIOD, 0.001, 0.0) is None  # the genuine stream resumes


def test_reset_clears_the_jump_history_at_once():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002)
    j.accept(0, 0.9, 3.1)
    j.reset()
    assert j.check(PERIOD, 0.0, 0.02) is None


def test_burst_of_hostile_messages_does_not_reanchor():
    # A hostile publisher starved for a while sends its backlog back to back: consecutive, consistent,
    # but spanning far less time than the rig's own stream would.
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002, reanchor_samples=5)
    j.accept(0, 0.0, 0.0)
    assert [j.check(PERIOD + k * 10_000, 1.0, 0.0) for k in range(50)] == [stamps.JUMP] * 50


def test_inconsistent_refused_samples_restart_the_chain():
    j = JumpCheck(JumpBound.from_rig(RigParams()), 0.002, reanchor_samples=3, reanchor_s=0.0)
    j.accept(0, 0.0, 0.0)
    vals = [1.0, -1.0, 1.0, -1.0, 1.0, -1.0]
    assert [j.check((k + 1) * PERIOD, v, 0.0) for k, v in enumerate(vals)] == [stamps.JUMP] * 6


def test_no_back_emf_uses_the_rail_only():
    rig = RigParams(K_b=0.0)
    b = JumpBound.from_rig(rig)
    dx, dth = b.limits(0.002)
    assert dx == pytest.approx(2 * rig.rail_half_length + b.x_slack_m) and math.isinf(dth)


# --------------------------------------------------------------------------- commands

def test_command_only_for_a_published_sample():
    c = CommandGate(12.0, 50 * MS)
    for k in range(5):
        c.sample(k * PERIOD)
    assert c.check(4 * PERIOD, 1.0) is None
    assert c.check(4 * PERIOD + 1, 1.0) == stamps.UNMATCHED  # "now" from a foreign publisher
    assert c.check(4 * PERIOD, math.nan) == stamps.NONFINITE
    assert c.check(4 * PERIOD, None) == stamps.MALFORMED
    c.accept(4 * PERIOD)
    assert c.check(4 * PERIOD, 1.0) == stamps.DUPLICATE
    assert c.check(3 * PERIOD, 1.0) == stamps.OLD
    assert c.clamp(1e9) == 12.0 and c.clamp(-1e9) == -12.0 and c.clamp(3.0) == 3.0


def test_stale_command_and_bounded_memory():
    c = CommandGate(12.0, 10 * MS, memory=8)
    for k in range(20):
        c.sample(k * PERIOD)
    assert c.check(19 * PERIOD - 12 * MS, 1.0) == stamps.STALE
    assert c.check(2 * PERIOD, 1.0) == stamps.UNMATCHED  # forgotten (memory 8)
    assert len(c._set) == 8
    c.reset()
    assert c.check(19 * PERIOD, 1.0) == stamps.UNMATCHED


# --------------------------------------------------------------------------- references

def test_reference_beyond_rail_less_margin():
    assert stamps.reference_problem(1.3, 1.5, 0.2) is None
    why = stamps.reference_problem(100.0, 1.5, 0.2)
    assert "beyond the rail" in why and "1.3" in why
    assert stamps.reference_problem(-1e9, 1.5, 0.2) is not None
    assert "not finite" in stamps.reference_problem(math.inf, 1.5, 0.2)


# --------------------------------------------------------------------------- throttled counting

def test_refusals_counted_every_time_logged_per_interval():
    r = Refusals(1.0)
    lines = []
    for i in range(1000):  # 200 Hz for 5 s
        line = r.refuse("joint_states future", f"msg {i}", i * 0.005)
        if line:
            lines.append(line)
    lines += r.flush(10.0)
    assert r.count("joint_states future") == 1000 and r.total == 1000
    assert 5 <= len(lines) <= 7
    # The lines add up to every refusal.
    assert sum(int(line.split()[1]) for line in lines) == 1000
    assert "(1000 in all)" in lines[-1]


def test_flush_owes_nothing_within_the_interval():
    r = Refusals(1.0)
    assert r.refuse("a", "x", 0.0) is not None
    assert r.refuse("a", "x", 0.1) is None
    assert r.flush(0.5) == []
    assert r.flush(1.2) == ["refused 1 a in the last 1.2 s (2 in all); last: x"]
    assert r.flush(5.0) == []
