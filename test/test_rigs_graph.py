"""The Quanser IP02 profile through the real graph (`cartpole launch --rig quanser_ip02`).

* lockstep, a 0.2 m step, recorded twice: joint_states, state_estimate and voltage_cmd
  byte-identical between the runs (the step is the controller's reference_schedule,
  simulated time); the recorded run equals the ideal quantised loop `simulate()` of the
  same rig (computed here, independently of the graph) at every sample; pendulum held,
  |x| inside the rail, |u| within the 6 V limit, the gentle first second; the summary's
  figures equal the ones computed here from the bag.  Two lengths (issue 24): `make test`
  runs 2 s with the step at 1.5 s (the first second, then the step: byte identity and the
  ideal loop at each of the 1001 samples); the soak tier runs 15 s with the step at 3 s,
  long enough for the step to be tracked to 2 mm (simulate() is within 2 mm of it from
  t = 9.05 s on), which only that run asserts;
* real time (soak tier: a real-time run that checks no robustness property, issue 24): the
  same rig holds the pendulum and tracks the step.
"""

import hashlib
import json
import subprocess
import sys
from typing import NamedTuple

import numpy as np
import pytest

from rosgraph import REPO, ros_env, start, stop, unique_domain_id

IP02 = REPO / "config" / "rigs" / "quanser_ip02.yaml"
STEP_M = 0.2
REALTIME_STEP_AT_S = 3.0


class Lockstep(NamedTuple):
    duration_s: float
    step_at_s: float
    settles: bool  # long enough for the step to be tracked to 2 mm (simulate(): from t = 9.05 s with the step at 3 s)


LOCKSTEP = [pytest.param(Lockstep(2.0, 1.5, False), id="2s"),
            pytest.param(Lockstep(15.0, 3.0, True), id="15s", marks=pytest.mark.soak)]
LOOP_TOPICS = ("/cartpole/joint_states", "/cartpole/state_estimate", "/cartpole/voltage_cmd")


def launch(tmp_path, *args, timeout=300.0):
    env = ros_env(unique_domain_id(), XDG_CACHE_HOME=str(tmp_path / "cache"), CARTPOLE_RIGS=str(tmp_path / "none"))
    proc = start([sys.executable, "-m", "cartpole_ros.cli.main", "launch", "--rig", "quanser_ip02", *args], env)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(proc)
        out, _ = proc.communicate()
        raise AssertionError(f"launch did not end in {timeout:g} s:\n{out[-3000:]}")
    finally:
        stop(proc)
    return proc.returncode, out


def summary_of(out: str) -> dict:
    return json.loads(next(l for l in reversed(out.splitlines()) if l.startswith("{")))


def raw_digest(bag) -> dict:
    from cartpole_ros.orchestration.bag.reader import BagReader

    digests = {t: hashlib.sha256() for t in LOOP_TOPICS}
    counts = dict.fromkeys(LOOP_TOPICS, 0)
    with BagReader(bag, topics=LOOP_TOPICS) as reader:
        for m in reader.raw_messages():
            digests[m.topic].update(m.data)
            counts[m.topic] += 1
    return {t: (counts[t], d.hexdigest()) for t, d in digests.items()}


@pytest.fixture(scope="module", params=LOCKSTEP)
def lockstep_runs(request, tmp_path_factory):
    run: Lockstep = request.param
    runs = []
    for name in ("a", "b"):
        tmp = tmp_path_factory.mktemp(f"ip02_{name}")
        bag = tmp / "bag"
        code, out = launch(tmp, "--lockstep", "--duration", f"{run.duration_s:g}", "--reference-step",
                           f"{STEP_M:g}@{run.step_at_s:g}", "--record", str(bag), "--summary", "--json")
        assert code == 0, out[-4000:]
        runs.append((bag, out))
    return run, runs


def test_lockstep_runs_are_byte_identical(lockstep_runs):
    run, ((a, _), (b, _)) = lockstep_runs
    da, db = raw_digest(a), raw_digest(b)
    for t in LOOP_TOPICS:
        assert da[t][0] == int(run.duration_s * 500) + 1, (t, da[t][0])
    assert da == db


def test_lockstep_run_is_the_ideal_quantised_loop_of_the_rig(lockstep_runs):
    from cartpole_ros.orchestration.bag.series import load_series
    from cartpole_ros.core.design import design
    from cartpole_ros.core.rig import load_rig
    from cartpole_ros.core.simulate import simulate, step_reference

    run, ((bag, out), _) = lockstep_runs
    rig = load_rig(IP02)
    ideal = simulate(design(rig), run.duration_s, step_reference(STEP_M, run.step_at_s),
                     initial_state=(0.0, 0.02, 0.0, 0.0))
    s = load_series(bag)
    o = np.argsort(s.true_state.t_stamp)
    k = (s.true_state.t_stamp[o] // 2_000_000).astype(int)
    assert np.array_equal(k, np.arange(ideal.t.size))
    true = s.true_state.states[o]
    ou = np.argsort(s.voltage_cmd.t_stamp)
    u = s.voltage_cmd.v[ou]
    assert np.max(np.abs(true[:, 0] - ideal.state[:, 0])) <= 1e-9
    assert np.max(np.abs(true[:, 1] - ideal.state[:, 1])) <= 1e-9
    assert np.max(np.abs(u - ideal.voltage)) <= 1e-9
    # held, inside the rail and the voltage limit, step tracked (the real 22.75 um cart encoder)
    assert np.max(np.abs(true[:, 1])) < 0.05
    assert np.max(np.abs(true[:, 0])) < rig.rail_half_length - 0.1
    assert np.max(np.abs(u)) <= rig.voltage_limit
    final_error = abs(true[-1, 0] - STEP_M)
    if run.settles:
        assert final_error < 2e-3, final_error
    # the summary is the bag's, not what a subscriber happened to see
    summ = summary_of(out)
    assert summ["max_abs_u_v"] == pytest.approx(float(np.max(np.abs(u))), abs=1e-12)
    first = u[s.voltage_cmd.t_stamp[ou] < 1_000_000_000]
    assert summ["max_abs_u_first_second_v"] == pytest.approx(float(np.max(np.abs(first))), abs=1e-12)
    assert summ["max_abs_u_first_second_v"] < 0.2 * rig.voltage_limit  # the gentle start
    assert summ["max_abs_x_m"] == pytest.approx(float(np.max(np.abs(true[:, 0]))), abs=1e-12)
    assert summ["rail_half_length_m"] == 0.407 and summ["run"]["rig"] == "quanser_ip02"
    assert summ["samples"]["voltage_cmd"] == ideal.t.size
    print(f"IP02 lockstep, {run.duration_s:g} s: final error {final_error * 1e3:.3f} mm "
          f"(ideal {abs(ideal.state[-1, 0] - STEP_M) * 1e3:.3f} mm), "
          f"max |u| {np.max(np.abs(u)):.3f} V, first second {summ['max_abs_u_first_second_v']:.3f} V")


@pytest.mark.soak
def test_real_time_ip02_holds_the_pendulum(tmp_path):
    code, out = launch(tmp_path, "--duration", "8", "--reference-step", f"{STEP_M:g}@{REALTIME_STEP_AT_S:g}",
                       "--summary", "--json")
    assert code == 0, out[-4000:]
    summ = summary_of(out)
    assert summ["max_abs_theta_rad"] < 0.1 and summ["max_abs_x_m"] < 0.407
    assert summ["max_abs_u_v"] <= 6.0 and summ["final_error_m"] < 0.02, summ
    assert "[launch] rig quanser_ip02" in out
