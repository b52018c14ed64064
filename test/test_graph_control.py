"""The real three-process graph, started by the launcher, in lockstep (simulated time):
the pendulum held up, a 0.5 m step published on /cartpole/reference, the estimate,
and x(t) against the ideal simulation of the same discrete design.

Lockstep makes 15 s of simulated time deterministic and independent of the
machine's load; the step is published by test/external_check.py (an independent
rclpy process) when it sees the sample at t = 3 s, and the sample from which the
controller used it is read back from the loop itself (r_k = (u_k + K xhat_k) / Nbar).

Finding (docs/design.md, quantisation): with the shipped 4096-count pendulum
encoder (1.53 mrad per count, K_theta ~ 281 V/rad: ~0.43 V per count) the cart
wanders +-1-2 cm about the reference in the ideal simulation as well; the graph is
held against the ideal simulation of the same quantised plant.  The 2 % end-error
criterion is checked for the shipped rig (where the graph must end where the ideal
quantised simulation ends, and may miss 2 % only when that simulation misses it too;
no xfail) and for the same rig with a fine (2^20-count) pendulum encoder, where it is
a property of the control design alone.

Two lengths (issue 24; a lockstep second costs 1-2 s of wall time here): `make test` runs the shipped rig for
4 s with the step seen at t = 1.5 s (the held pendulum, the estimate, x(t) equal to the ideal simulation at each
of the 2001 samples, the end where the simulation ends); the soak tier runs it for 15 s with the step at 3 s
(the step settled: the 2 % criterion means something only there) and the fine-encoder run (the same graph on
another encoder: the 2 % criterion of the control design, which needs the 15 s).
"""

from __future__ import annotations

import dataclasses
import re
from typing import NamedTuple

import numpy as np
import pytest

pytestmark = pytest.mark.slow

from rosgraph import shipped_design
from test_graph_common import STEP, STEP_AT, effective_step_time, run_graph

from cartpole_ros.core.gains import load_gains
from cartpole_ros.orchestration.launch import default_params_path
from cartpole_ros.core.rig import default_rig_path, load_rig
from cartpole_ros.core.simulate import simulate, step_reference

FINE_COUNTS = 2**20
THETA0 = 0.02


class Length(NamedTuple):
    duration: float  # s of simulated time
    step_at: float  # sample time at which external_check publishes the step


SHORT = Length(4.0, 1.5)
FULL = Length(15.0, STEP_AT)  # the step settles in ~10 s


def _run(tmp_path_factory, plant_params: dict, length: Length):
    tmp = tmp_path_factory.mktemp("graph")
    run = run_graph(
        tmp,
        duration=length.duration,
        lockstep=True,
        node_params={"plant": {"paused": True, **plant_params}},
        check_args=["--step", STEP, "--at", length.step_at, "--unpause", "plant_node", "--min-messages", 1000],
        timeout=120.0,
        # The launcher's check for a second graph (3.5 s of discovery when there is none) is not what is
        # judged here: test_supervision.py's test_second_graph_refused_and_a_namespace_beside_it is.
        graph_check=False,
    )
    print(f"lockstep graph: {length.duration:g} s simulated in {run.wall_s:.1f} s wall; launcher status {run.status}")
    assert run.status == 0, run.output[-4000:]
    run.length = length
    return run


def _ideal(run, counts=None):
    rig = load_rig(default_rig_path())
    if counts is not None:
        rig = dataclasses.replace(rig, encoder_counts_pendulum=counts)
    d = shipped_design(rig)  # the gains the nodes run, bit for bit (a new design differs in the last digits elsewhere)
    g = load_gains(default_params_path())
    t_step = effective_step_time(run, g["K"], g["Nbar"], g["voltage_limit"])
    sim = simulate(d, run.length.duration, step_reference(STEP, t_step), initial_state=(0.0, THETA0, 0.0, 0.0))
    return sim, t_step


@pytest.fixture(scope="module", params=[pytest.param(SHORT, id="4s"),
                                        pytest.param(FULL, id="15s", marks=pytest.mark.soak)])
def shipped(request, tmp_path_factory):
    run = _run(tmp_path_factory, {}, request.param)
    sim, t_step = _ideal(run)
    return run, sim, t_step


@pytest.fixture(scope="module")
def fine(tmp_path_factory):
    run = _run(tmp_path_factory, {"rig.encoder_counts_pendulum": FINE_COUNTS}, FULL)
    sim, t_step = _ideal(run, FINE_COUNTS)
    return run, sim, t_step


def _true(run):
    tr = run.series("true_state")  # t, x, theta, xdot, thetadot
    assert tr.shape[0] > 1000, f"only {tr.shape[0]} true_state samples seen"
    return tr


def test_pendulum_held_up(shipped):
    run, _, _ = shipped
    tr = _true(run)
    assert tr[0, 0] == 0.0 and tr[0, 2] == pytest.approx(THETA0), "the first sample (t = 0, theta0) was seen"
    max_theta = float(np.max(np.abs(tr[:, 2])))
    print(f"max |theta| = {max_theta:.4f} rad over {tr[-1, 0]:.1f} s ({tr.shape[0]} samples)")
    assert max_theta < 0.05
    assert tr[-1, 0] == pytest.approx(run.length.duration)


def test_estimation_error_after_1s(shipped):
    run, _, _ = shipped
    rms_x = run.check["estimate_rms_x_m"]
    print(f"estimate RMS error after 1 s: x {1e3 * rms_x:.4f} mm, theta {1e3 * run.check['estimate_rms_theta_rad']:.3f}"
          f" mrad over {run.check['estimate_matched']} stamp-matched samples")
    assert run.check["estimate_matched"] > 1000
    assert rms_x < 0.005


def test_x_matches_ideal_simulation(shipped):
    run, sim, t_step = shipped
    tr = _true(run)
    k = np.rint(tr[:, 0] / (sim.t[1] - sim.t[0])).astype(int)  # matched by stamp: sample k at k Ts
    assert np.allclose(sim.t[k], tr[:, 0])
    diff = tr[:, 1:5] - sim.state[k, :]  # x, theta, xdot, thetadot
    dev = float(np.max(np.abs(diff)))
    timeouts = re.findall(r"lockstep timeouts: (\d+), resends: (\d+)", run.output)
    print(f"step took effect at t = {t_step:.3f} s; graph true state vs ideal quantised simulation: max deviation "
          f"{dev:.3g} over {tr.shape[0]} samples (x RMS {1e3 * float(np.sqrt(np.mean(diff[:, 0] ** 2))):.4f} mm); "
          f"plant lockstep timeouts, resends: {timeouts}")
    # Published by another process when it saw the t = 3 s sample; lockstep does not
    # wait for it, so it lands a few samples later when that process lags (load).
    at = run.length.step_at
    assert at - 1e-9 <= t_step < at + 0.5
    # docs/interfaces.md: the lockstep graph IS simulate() (float64 carried bit-exactly), unless the
    # plant advanced without a command (lockstep_timeout_s, counted): none may have happened.
    assert timeouts and all(t == "0" for t, _ in timeouts), timeouts
    assert dev == 0.0, dev


def test_step_ends_within_2pct_shipped_encoder(shipped):
    run, sim, _ = shipped
    tr = _true(run)
    err = abs(tr[-1, 1] - STEP)
    ideal = abs(sim.state[-1, 0] - STEP)
    print(f"shipped 4096-count encoder: final x {tr[-1, 1]:.4f} m at t = {tr[-1, 0]:.1f} s, error {1e3 * err:.2f} mm "
          f"({100 * err / STEP:.2f} % of the step); ideal quantised simulation {1e3 * ideal:.2f} mm")
    # The graph ends where the ideal simulation of the same quantised plant ends (1 mm: the
    # step takes effect at the sample the loop saw it, see test_x_matches_ideal_simulation) ...
    assert abs(tr[-1, 1] - sim.state[-1, 0]) < 1e-3, "the graph ends elsewhere than the ideal simulation"
    # ... and misses 2 % of the step only when quantisation makes that simulation miss it too.
    if err >= 0.02 * STEP:
        assert ideal >= 0.02 * STEP, (err, ideal)


@pytest.mark.soak
def test_step_ends_within_2pct_fine_encoder(fine):
    run, sim, t_step = fine
    tr = _true(run)
    err = abs(tr[-1, 1] - STEP)
    k = np.rint(tr[:, 0] / (sim.t[1] - sim.t[0])).astype(int)
    rms = float(np.sqrt(np.mean((tr[:, 1] - sim.state[k, 0]) ** 2)))
    print(f"{FINE_COUNTS}-count pendulum encoder: final x {tr[-1, 1]:.5f} m, error {1e3 * err:.2f} mm "
          f"({100 * err / STEP:.2f} %); x(t) vs ideal simulation RMS {1e3 * rms:.4f} mm; "
          f"max |theta| {np.max(np.abs(tr[:, 2])):.4f} rad; estimate RMS {1e3 * run.check['estimate_rms_x_m']:.4f} mm")
    assert err < 0.02 * STEP
    assert rms < 0.02 * STEP
    assert np.max(np.abs(tr[:, 2])) < 0.05
