"""End to end: `cartpole launch --plant serial:PTY` against `cartpole device-emulator` (each its own process),
observer and controller unchanged, recorded and analysed like any run.  Judged by the pendulum (the launcher's
measurement and, independently, the emulator's true state from its --state-file), the step against the
simulation computed here with the same encoders, and the driver's reports on /diagnostics (from the bag).

Two tiers (issue 24): `make test` keeps one short real-time run of the serial-link faults (a firmware stall and
corrupted bytes, 6 s); the soak tier runs the same check at its full 12 s, the clean run that tracks the step
(a real-time run that checks no robustness property: its 5 s tail band needs the 12 s) and the dropped-line
recovery (24 s: the fall, the reconnection, the operator's reset and 4 s held after it).  The driver's fault
rules (stall, dropped line, corruption) are also checked without ROS in test_hardware_serial.py."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosgraph import BIN, HELD_UP_RAD, PYTHON, processes, ros_env, shipped_design, start, unique_domain_id, wait_until

from cartpole_ros.core.rig import RigParams
from cartpole_ros.core.simulate import simulate, step_reference

STEP_AT = 2.0


class StateLog:
    """Polls the emulator's --state-file (the true state beside the rig) into ``rows`` (monotonic time, state)."""

    def __init__(self, path):
        self.path, self.rows, self._stop = path, [], False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop:
            try:
                with open(self.path) as f:
                    self.rows.append((time.monotonic(), json.load(f)))
            except (OSError, ValueError):
                pass
            time.sleep(0.02)

    def last(self):
        return self.rows[-1][1] if self.rows else {}

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)


def run(tmp_path, *emulator_args, duration=12.0, during=None):
    env = ros_env(unique_domain_id())
    link, bag, state = tmp_path / "rig", tmp_path / "bag", tmp_path / "device.json"
    with processes() as procs:
        em_log, launch_log = open(tmp_path / "emulator.log", "w"), open(tmp_path / "launch.log", "w")
        em = start([PYTHON, "-m", "cartpole_ros.cli.commands.device_emulator", "--link", str(link),
                    "--state-file", str(state), *emulator_args], env, stdout=em_log)
        procs.append(em)
        wait_until(link.exists, 30, what="the emulator's pty")
        log = StateLog(state)
        launch = start([str(BIN / "cartpole"), "launch", "--plant", f"serial:{link}", "--duration", str(duration),
                        "--reference-step", f"0.3@{STEP_AT}", "--summary", "--json", "--record", str(bag)], env,
                       stdout=launch_log)
        procs.append(launch)
        extra = during(em, env, log) if during is not None else None
        launch.wait(timeout=300)
        log.close()
        os.kill(em.pid, signal.SIGTERM)
        em.wait(timeout=30)
    em_log.close()
    launch_log.close()
    out, em_out = (tmp_path / "launch.log").read_text(), (tmp_path / "emulator.log").read_text()
    print(out)
    print(em_out)
    assert "Traceback" not in out and "Traceback" not in em_out
    summary = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    analyze = start([str(BIN / "cartpole"), "analyze", str(bag)], env)
    text, _ = analyze.communicate(timeout=120)
    assert analyze.returncode == 0 and "Traceback" not in text, text
    return summary, bag, log, extra


def plant_diagnostics(bag):
    out = []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/diagnostics"]
        msgs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]
    for t, msg in msgs:
        for st in msg.status:
            if st.name.endswith("plant_node"):
                level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                out.append((level, st.message, {kv.key: kv.value for kv in st.values}, t))
    return out


def true_rows(log, until_s, t_from=-math.inf):
    """(time, state) of the emulator's true state from the first command to ``until_s`` after it (the run's
    duration: after it the launcher stops, 0 V, and the emulated pendulum falls, as a real one would)."""
    return [(t, s["state"]) for t, s in log.rows
            if t >= t_from and s.get("run_time_s") is not None and s["run_time_s"] <= until_s]


def true_theta(log, until_s, t_from=-math.inf):
    return [abs(state[1]) for _t, state in true_rows(log, until_s, t_from)]


@pytest.mark.soak
def test_serial_rig_holds_the_pendulum_and_tracks_the_step(tmp_path):
    summary, bag, log, _ = run(tmp_path)
    assert summary["exit_status"] == 0
    assert summary["max_abs_theta_rad"] < 0.05
    theta = true_theta(log, summary["duration_s"])
    assert len(theta) > 100 and max(theta) < 0.05  # the true pendulum, beside the rig
    # The same loop in simulation, same encoders (quantised): it ends in a quantisation limit cycle; the
    # band it covers over its last 5 s is what that resolution gives.  The graph's final error must lie in it.
    sim = simulate(shipped_design(RigParams()), summary["duration_s"], reference=step_reference(0.3, STEP_AT))
    tail = sim.t >= sim.t[-1] - 5.0
    band = float(np.max(np.abs(sim.state[tail, 0] - 0.3)))
    rows = true_rows(log, summary["duration_s"])
    true_final = abs(rows[-1][1][0] - 0.3)
    tail_rows = [s for _t, s in log.rows if s.get("run_time_s") is not None
                 and summary["duration_s"] - 5.0 <= s["run_time_s"] <= summary["duration_s"]]
    mean_error = float(np.mean([abs(s["state"][0] - 0.3) for s in tail_rows]))
    print(f"final error {summary['final_error_m'] * 1e3:.1f} mm measured, {true_final * 1e3:.1f} mm true at the "
          f"emulator's last snapshot; mean |x - r| over the last 5 s {mean_error * 1e3:.1f} mm (true, "
          f"{len(tail_rows)} snapshots); simulation's band over the last 5 s {band * 1e3:.1f} mm")
    # docs/hardware.md: on average the loop stays within the band the ideal quantised loop covers; the
    # instant at the end may lie anywhere in the real-time loop's own limit cycle, which the sub-period
    # transport delay and jitter make a little wider (19.0 and 19.2 mm seen): within the 1-3 cm the
    # docs give for the 4096-count rig (README, docs/design.md).
    assert len(tail_rows) > 100 and mean_error <= band
    assert summary["final_error_m"] <= 0.030
    diag = plant_diagnostics(bag)
    assert diag and all(d[2]["rig_backend"].startswith("serial:") for d in diag)


@pytest.mark.alone
@pytest.mark.parametrize("duration, stall_at", [
    (6.0, 2.5),  # the stall once the loop runs, 3.5 s after it for the recovery and the 1 Hz reports
    pytest.param(12.0, 5.0, marks=pytest.mark.soak),
])
def test_device_faults_are_reported_and_recovered(tmp_path, duration, stall_at):
    """A 200 ms firmware stall and 1 % corrupted bytes: ridden through (pendulum held, true state), ERROR (or
    the WARN that follows it) on /diagnostics, the link fault counted, the driver back to a working link.

    "Held" is the suite's HELD_UP_RAD (0.1 rad), not the 0.05 of the clean run: for the 200 ms of the stall
    the plant gets no reading and applies 0 V (the watchdog), and how far the pendulum swings meanwhile
    depends on where the stall finds it (1 % of the bytes corrupted: every ~3rd sample is lost on the link).
    The 0.35 rad trip is a fall.

    Load: beside two CPU-bound processes 5 of 6 runs within 0.05 rad (the sixth's figure was not kept).  Marked ``alone`` (issue 25,
    open): in six `make test` runs beside the other pytest-xdist worker's tests it swung to 0.064 rad once
    and fell once (20 % overruns, the controller's trip at 0.36 rad after the stall): `make test` runs it
    after the others."""
    summary, bag, log, _ = run(tmp_path, "--corrupt", "0.01", "--fault", f"stall@{stall_at:g}:200",
                               duration=duration)
    theta = true_theta(log, summary["duration_s"])
    assert len(theta) > 100 and max(theta) < HELD_UP_RAD, max(theta)
    diag = plant_diagnostics(bag)
    last = diag[-1][2]
    print(f"faults: max |theta| {max(theta):.4f} rad (true state), final error {summary['final_error_m'] * 1e3:.1f} mm; "
          f"driver: link_faults {last['rig link_faults']}, crc_errors {last['rig crc_errors']}, framing_errors "
          f"{last.get('rig framing_errors')}, last_fault {last['rig last_fault']!r}; levels seen "
          f"{sorted({d[0] for d in diag})}; device: {log.last()['line']}")
    assert int(last["rig link_faults"]) >= 1 and int(last["rig crc_errors"]) > 0
    assert any(level == 2 or "recovered from" in msg for level, msg, _, _ in diag)
    assert last["rig link"] == "ok"
    assert "no answer from the device" in last["rig last_fault"]
    assert log.last()["line"]["stalls"] == 1 and log.last()["line"]["corrupted_bytes"] > 100


@pytest.mark.soak
def test_dropped_line_recovery(tmp_path):
    """The line dropped for 1 s: no feedback for a second, the pendulum falls (physics: docs/hardware.md).
    What "recovers" means: the driver reports the loss (ERROR on /diagnostics), reconnects by itself when the
    device is back and its fault clears; then the documented recovery -- the operator puts the pendulum back
    (the emulator's SIGUSR1) and runs `cartpole reset` -- brings the loop back: the true pendulum held again."""
    def recover(em, env, log):
        wait_until(lambda: log.last().get("line", {}).get("drops") == 1, 60, what="the line drop")
        wait_until(lambda: log.last().get("line_up"), 10, what="the line back")
        back = log.last()["firmware"]["requests"]
        # the driver talks to the device again (it reconnected by itself)
        wait_until(lambda: log.last()["firmware"]["requests"] > back + 200, 20, what="the driver's reconnection")
        # without feedback for 1 s the controller latched its fault: the pendulum goes on falling
        wait_until(lambda: max(true_theta(log, math.inf), default=0.0) > 0.35, 10, what="the pendulum down")
        fell = max(true_theta(log, math.inf))
        os.kill(em.pid, signal.SIGUSR1)  # the operator puts the rig back
        wait_until(lambda: log.last().get("rearms") == 1, 10, what="the re-arm")
        reset = subprocess.run([str(BIN / "cartpole"), "reset"], env=env, capture_output=True, text=True,
                               timeout=60)
        assert reset.returncode == 0, reset.stdout + reset.stderr
        return {"fell_rad": fell, "reset_done": time.monotonic()}

    summary, bag, log, extra = run(tmp_path, "--fault", "drop@3:1", duration=24.0, during=recover)
    assert extra["fell_rad"] > 0.35  # it did fall (else this test shows nothing)
    settle = extra["reset_done"] + 2.0
    rows = true_rows(log, summary["duration_s"], settle)
    after = [abs(state[1]) for _t, state in rows]
    held_s = rows[-1][0] - rows[0][0] if rows else 0.0
    print(f"fell to {extra['fell_rad']:.2f} rad; after the reset: held {held_s:.1f} s with max |theta| "
          f"{max(after):.4f} rad (true state)")
    assert held_s > 4.0 and len(after) > 100 and max(after) < 0.05
    diag = plant_diagnostics(bag)
    assert any(level == 2 and "device lost" in msg for level, msg, _, _ in diag), [d[:2] for d in diag]
    last = diag[-1][2]
    print(f"driver: reconnects {last['rig reconnects']}, link {last['rig link']}, last_fault {last['rig last_fault']!r}; "
          f"final level {diag[-1][0]} {diag[-1][1]!r}")
    assert int(last["rig reconnects"]) >= 1 and last["rig link"] == "ok"


def test_absent_port_is_one_line_exit_2(tmp_path):
    env = ros_env(unique_domain_id())
    p = start([PYTHON, "-m", "cartpole_ros.ros.nodes.plant_node", "--ros-args", "-p",
               f"rig_backend:=serial:{tmp_path / 'no-such-tty'}"], env)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and "rig_backend serial:" in lines[0] and "no-such-tty" in lines[0], out
