"""Issue 8 with the real three-process graph: stray and hostile messages, recovery, one graph
per rig, namespaces, parameter dump.

Judged from outside the nodes: the pendulum (the plant's /cartpole/true_state, recorded by a
probe node in this process) and the nodes' counters on /diagnostics.  The hostile publishers
are processes of their own (test/inject.py, what `ros2 topic pub -r 200` does); the recovery
uses `cartpole reset` and single Trigger calls from new processes (what `ros2 service call`
does).  Figures printed here are copied into docs/reliability.md.

Thresholds that depend on the machine's load (how many genuine commands the loop answers
while a test runs) are loose on purpose and say so: this suite runs on a shared 2-core
machine; what is judged is lockout (none) and the pendulum (up), not speed.

Tiers (issue 24): the tests that only observe or poke a running rig share one graph (``rig``,
module scope, set up by the two classes at the end of this file, after every test that starts a
graph of its own): the message cases, the recovery, the parameter dump, the parameter checks and,
last, the missing input (it kills the rig's plant).  ``make test`` sends each message case for
SHORT_S and recovers with one of the four reset timings; ``make soak`` sends each for SOAK_S (the
issue's 1000 messages), recovers with all four, and runs the two rigs in namespaces.  Each
real-time test says what load beside it it passed with.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml

from rosgraph import HELD_UP_RAD as UP_RAD, REPO, start, stop, unique_domain_id, wait_until
from test_nodes_support import PARAMS, graph, probe

from cartpole_ros.ros import topics

PYTHON = sys.executable
INJECT = str(REPO / "test" / "inject.py")
RATE_HZ = 200.0
# How long each message case sends at RATE_HZ: make test 1 s (200 messages: a lockout of the genuine
# stream for that second applies ~0 commands, far below the > 100/s asked), the soak 5 s (1000).
SHORT_S = 1.0
SOAK_S = 5.0
DURATIONS = [pytest.param(SHORT_S, id="1s"), pytest.param(SOAK_S, id="5s", marks=pytest.mark.soak)]
S = 1_000_000_000


def _subscribers(case: str) -> int:
    # Subscribers to be matched first: voltage_cmd has the plant, the observer and the probe.
    return 3 if case.startswith("voltage_cmd") else 1


class Injector:
    """One hostile publisher process kept for every case of a class (``inject.py --serve``): the
    process start and its discovery once, not once a case (the cases took ~12 s each, 5 of them
    sending)."""

    def __init__(self, env: dict):
        self.proc = start([PYTHON, INJECT, "--serve"], env, stdin=subprocess.PIPE)
        self.lines: queue.Queue = queue.Queue()
        self.said: list[str] = []
        self.ran: dict[str, float] = {}  # case -> how long it was sent
        threading.Thread(target=self._read, daemon=True).start()
        assert self._next(60) == "ready", "\n".join(self.said)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.said.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))

    def _next(self, timeout: float) -> str:
        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"inject.py said nothing for {timeout:g} s: {self.said[-5:]}") from None

    def __call__(self, case: str, rate: float = RATE_HZ, duration: float = SHORT_S) -> int:
        """One case (what one ``inject.py CASE RATE_HZ DURATION_S`` run does): the number of messages sent."""
        self.ran[case] = duration
        self.proc.stdin.write(f"{case} {rate} {duration} {_subscribers(case)}\n")
        self.proc.stdin.flush()
        line = self._next(duration + 60)
        assert line.startswith("sent ") and "not all" not in line, "\n".join(self.said[-5:])
        return int(line.split()[1])

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=15)
        except (OSError, subprocess.TimeoutExpired):
            pass
        stop(self.proc)


def _theta(p, topic, t_from: int, t_to: int | None = None):
    return [v[1] for s, v in list(p.records[topic]) if s >= t_from and (t_to is None or s <= t_to)]


def _fresh_diag(p, node: str, after_ns: int) -> dict:
    return wait_until(lambda: p.diag_after(node, after_ns), 10, what=f"{node} diagnostics")


def _count(d: dict, key: str) -> int:
    return int(d.get(key, 0))


def _refusals(d: dict, topic: str) -> dict:
    """{kind: count} of the refusals of ``topic`` on a node's diagnostics (`refused <topic> <kind>`)."""
    pre = f"refused {topic} "
    return {k[len(pre):]: int(v) for k, v in d.items() if k.startswith(pre)}


def _covered(stamps_ns: list, t0: int, t1: int, every_s: float = 1.0) -> bool:
    """Whether the probe saw at least one stamp in every ``every_s`` of [t0, t1]."""
    n = max(1, int((t1 - t0) / (every_s * S)))
    seen = {int((s - t0) / (every_s * S)) for s in stamps_ns if t0 <= s < t0 + n * every_s * S}
    return len(seen) == n


def _start_rig(g, namespace: str | None = None, *extra_plant):
    ns = ["-r", f"__ns:={namespace}"] if namespace else []
    g.start("plant_node", *ns, *extra_plant)
    g.start("observer_node", *ns)
    g.start("controller_node", *ns)


# The probe (Python, one thread, in the test process at normal priority beside real-time nodes)
# keeps only the newest PROBE_DEPTH messages of each recorded topic.  On a loaded machine it
# takes far fewer than the 500/s per topic the graph publishes (measured: ~70/s per topic with 4
# topics recorded, load average 16); with a depth of 20000 it then works through an ever older
# backlog and a wait for the newest stamp ("5 s of both rigs") times out although the graph
# runs -- the CI timeout.  So the probe samples: what it judges (the pendulum up, commands
# throughout a window) holds for any subset of the samples that covers the window.
PROBE_DEPTH = 200

# case -> (node that refuses it, topic): every refusal of that topic counts, whatever the kind --
# a message stamped "now" that arrives after a newer genuine one is refused as `old` before its
# value is looked at (measured: a third of the state_estimate jumps on the loaded machine).
CASES = {
    "joint_states_future10": ("observer_node", "joint_states"),
    "joint_states_jump": ("observer_node", "joint_states"),
    "joint_states_nan": ("observer_node", "joint_states"),
    "state_estimate_future10": ("controller_node", "state_estimate"),
    "state_estimate_jump": ("controller_node", "state_estimate"),
    "voltage_cmd_future10": ("observer_node", "voltage_cmd"),
    "reference_100": ("controller_node", "reference"),
    "reference_1e9": ("controller_node", "reference"),
}


def _ensure_up(g, p):
    """Each case starts from a balancing loop: recover with `cartpole reset` if an earlier case
    failed (so one failure does not fail every later case)."""
    if p.diag("controller_node").get("fault"):
        _call(g)
        t = time.time_ns()
        wait_until(lambda: _commands_after(p, t), 20, what="recovered")
        # balancing again: the pendulum up in the probe's newest states and the controller's diagnostics
        # (published after the loop was back) without a fault
        wait_until(lambda: (p.records[topics.TRUE_STATE] and p.records[topics.TRUE_STATE][-1][0] > t
                            and abs(p.records[topics.TRUE_STATE][-1][1][1]) < UP_RAD
                            and p.diag_after("controller_node", t).get("fault") == ""), 20, what="balancing again")


def _fall(p, t_after: int):
    """Kick the pendulum over; wait until the controller latched and the pendulum is down."""
    assert p.trigger("/plant_node/kick_pendulum").success
    wait_until(lambda: p.diag_messages.get("controller_node", "").startswith("fault latched"), 10,
               what="the controller's fault")
    wait_until(lambda: any(abs(t) > 1.5 for t in _theta(p, topics.TRUE_STATE, t_after)), 10,
               what="the pendulum down")


def _call(g, *args) -> str:
    out = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "reset", *args], env=g.env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def _commands_after(p, t_ns: int) -> list[int]:
    """The stamps of the commands the probe saw stamped after ``t_ns`` and not in the future: a stamp
    ahead of the clock is no genuine command's (a command carries its sample's stamp) but a foreign
    one the message cases sent (voltage_cmd_future*: the probe records /cartpole/voltage_cmd)."""
    now = time.time_ns()
    return [s for s, _ in list(p.records[topics.VOLTAGE_CMD]) if t_ns < s <= now]


def _back_up_within(p, t_last_call: int, window_s: float = 2.0, hold_s: float = 3.0) -> float:
    """Seconds from the last reset call to the first command of the new loop; asserts it then
    holds the pendulum up for hold_s."""
    wait_until(lambda: _commands_after(p, t_last_call), window_s + 5, what="a command after the reset")
    first = min(_commands_after(p, t_last_call))
    wait_until(lambda: p.records[topics.TRUE_STATE][-1][0] > first + hold_s * S, hold_s + 10,
               what="the loop holding after the reset")
    theta = _theta(p, topics.TRUE_STATE, first, first + int(hold_s * S))
    seen = [s for s, _ in list(p.records[topics.TRUE_STATE]) if first <= s <= first + int(hold_s * S)]
    assert _covered(seen, first, first + int(hold_s * S)) and max(abs(t) for t in theta) < UP_RAD, \
        max(abs(t) for t in theta)
    return (first - t_last_call) / S


# --------------------------------------------------------------------------- graphs of their own

def test_reset_cli_errors_name_the_service(tmp_path):
    with graph(tmp_path) as g:
        out = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "reset", "--timeout", "1", "--namespace", "nosuch"],
                             env=g.env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "cartpole reset: error: service /nosuch/plant_node/reset not available after 1 s (is the node running, "
        "on this ROS_DOMAIN_ID and namespace?)"]


def test_second_publisher_is_an_error_naming_both(tmp_path):
    with graph(tmp_path) as g, probe(g.domain) as p:
        g.start("plant_node")
        g.start("controller_node")
        wait_until(lambda: "plant_node" in p.diag_messages and "controller_node" in p.diag_messages, 30,
                   what="first nodes' diagnostics")
        assert "second publisher" not in p.diag_messages["plant_node"]
        g.start("plant_node")  # a second rig in the same namespace
        g.start("controller_node")
        wait_until(lambda: "second publisher on /cartpole/joint_states" in p.diag_messages.get("plant_node", ""),
                   30, what="plant: second publisher")
        wait_until(lambda: "second publisher on /cartpole/voltage_cmd" in p.diag_messages.get("controller_node", ""),
                   30, what="controller: second publisher")
        # A participant that has just joined shows its endpoints before its node's name (rmw gives
        # "_NODE_NAME_UNKNOWN_" until then, said as "a node not yet discovered by name"; 852f9ca run 2
        # read that first message): the diagnostics of the next second name both.
        wait_until(lambda: "/plant_node and another /plant_node" in p.diag_messages.get("plant_node", ""), 30,
                   what="plant: the second publisher named")
        msg = p.diag_messages["plant_node"]
        print(f"\nplant diagnostics: {msg}")
        assert "/plant_node and another /plant_node" in msg
        wait_until(lambda: "second publisher on /cartpole/joint_states" in g.log("plant_node"), 10,
                   what="the log line")


def test_graph_check_finds_a_running_rig(tmp_path):
    from cartpole_ros.ros import graph_check

    with graph(tmp_path) as g, probe(g.domain) as p:
        d = g.domain
        assert graph_check.existing_publishers("/", wait_s=1.0, domain_id=d) == {}
        g.start("plant_node")
        wait_until(lambda: "plant_node" in p.diag_messages, 30, what="plant up")
        # Up to 10 s for discovery: a new participant met the running plant after 0.2-2.9 s here
        # (more than the default wait of 2.5 s at times); the answer comes as soon as it did.
        found = graph_check.existing_publishers("/", wait_s=10.0, domain_id=d)
        # It answers as soon as one rig topic has a named publisher (a launcher refuses on any):
        # the plant's topics are discovered one by one, so it may be true_state before joint_states.
        assert found and set(found) <= {topics.JOINT_STATES, topics.TRUE_STATE}, found
        assert all(nodes == ["/plant_node"] for nodes in found.values()), found
        assert graph_check.existing_publishers("/rig2", wait_s=1.0, domain_id=d) == {}
        line = graph_check.conflict_line(found)
        assert "already running in the default namespace" in line and "/plant_node" in line


# --------------------------------------------------------------------------- namespaces

@pytest.mark.soak
def test_two_rigs_in_namespaces_on_one_domain_both_hold(tmp_path):
    """Soak: six real-time nodes on the 2-core machine for 5 s.  The property (a rig in a namespace
    beside another, both held) keeps its make-test run in test_supervision.py
    (test_second_graph_refused_and_a_namespace_beside_it: `--namespace rig2` beside a running graph);
    the nodes' own namespacing (topics, diagnostics names, services) is what this adds."""
    t1, t2 = topics.in_namespace(topics.TRUE_STATE, "rig1"), topics.in_namespace(topics.TRUE_STATE, "rig2")
    assert t1 == "/rig1/cartpole/true_state"
    # Only the true states are recorded (the probe's load halved); the loops closed is read from the
    # plants' commands_applied, the pendulum from the true states.
    with graph(tmp_path) as g, probe(g.domain, record=(t1, t2), depth=PROBE_DEPTH) as p:
        _start_rig(g, "/rig1")
        _start_rig(g, "/rig2")
        wait_until(lambda: p.matched(t1, t2), 30, what="both rigs' topics")
        wait_until(lambda: all(_count(p.diag(f"{ns}/plant_node"), "commands_applied") > 200 for ns in ("rig1", "rig2")),
                   30, what="both loops closed (200 commands applied)")
        start = time.time_ns()
        wait_until(lambda: all(p.records[t] and p.records[t][-1][0] > start + 5 * S for t in (t1, t2)), 30,
                   what="5 s of both rigs")
        th1, th2 = _theta(p, t1, start, start + 5 * S), _theta(p, t2, start, start + 5 * S)
        lag_ms = (time.time_ns() - min(p.records[t1][-1][0], p.records[t2][-1][0])) / 1e6
        applied = {ns: _count(p.diag(f"{ns}/plant_node"), "commands_applied") for ns in ("rig1", "rig2")}
        names = {n for n, _ in p.node.get_node_names_and_namespaces()}
        graph_topics = {t for t, _ in p.node.get_topic_names_and_types()}
        print(f"\ntwo rigs: /rig1 max |theta| {max(map(abs, th1)):.4f} rad ({len(th1)} samples), /rig2 "
              f"{max(map(abs, th2)):.4f} rad ({len(th2)}); /cartpole/joint_states on the graph: "
              f"{topics.JOINT_STATES in graph_topics}; probe {lag_ms:.0f} ms behind; commands applied {applied}")
        assert max(map(abs, th1)) < UP_RAD and max(map(abs, th2)) < UP_RAD
        assert all(_covered([s for s, _ in list(p.records[t]) if start <= s <= start + 5 * S], start, start + 5 * S)
                   for t in (t1, t2))
        assert topics.JOINT_STATES not in graph_topics  # nothing left on the default names
        assert {"plant_node", "observer_node", "controller_node"} <= names
        for ns in ("rig1", "rig2"):
            for node in ("plant_node", "observer_node", "controller_node"):
                msg = wait_until(lambda: p.diag_messages.get(f"{ns}/{node}"), 10, what=f"{ns}/{node} diagnostics")
                assert "second publisher" not in msg, (ns, node, msg)
        # The services are in the namespace too: reset one rig only.
        assert p.trigger("/rig2/observer_node/reset").success


# --------------------------------------------------------------------------- the CLI's domain check

@pytest.mark.parametrize("domain", ["999", "abc"])
def test_reset_cli_bad_domain_one_line_exit_2(domain):
    from rosgraph import ros_env

    env = ros_env(unique_domain_id())
    env["ROS_DOMAIN_ID"] = domain
    out = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "reset", "--timeout", "1"], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"cartpole reset: error: ROS_DOMAIN_ID '{domain}' must be an integer in [0, 232]"]


# --------------------------------------------------------------------------- parameters

def _dump(p, node: str) -> dict:
    """What `ros2 param dump /node` does: ListParameters, GetParameters of all names (nested by '.')."""
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python

    names = p._call(ListParameters, f"/{node}/list_parameters", ListParameters.Request()).result.names
    req = GetParameters.Request()
    req.names = list(names)
    values = p._call(GetParameters, f"/{node}/get_parameters", req).values
    assert len(values) == len(names), f"GetParameters of {node} answered {len(values)} of {len(names)} names"
    flat = {}
    for name, v in zip(names, values):
        value = parameter_value_to_python(v)
        flat[name] = list(value) if isinstance(value, (list, tuple)) or type(value).__name__ == "array" else value
    nested: dict = {}
    for name, value in sorted(flat.items()):
        d = nested
        *path, leaf = name.split(".")
        for part in path:
            d = d.setdefault(part, {})
        d[leaf] = value
    return {node: {"ros__parameters": nested}}, flat


# --------------------------------------------------------------------------- recovery

# The reset timings: (label, how the calls are made).  make test recovers with one of them (the CLI's
# three calls back to back, as a user would; ~15 s on the loaded machine), the soak with the other three
# (the separate-process orders make three CLI processes: ~30 s).
RECOVERIES = [
    pytest.param("cartpole reset", id="reset"),
    # The same with exactly 1 s between the calls (one process: `cartpole reset --pause 1`).
    pytest.param("cartpole reset --pause 1", id="pause1", marks=pytest.mark.soak),
    # The three services as separate processes, >= 1 s apart (as `ros2 service call` would: each
    # a new process joining the graph), in the orders where the plant's reset is not first.
    pytest.param("controller, observer, plant 1 s apart", id="cop", marks=pytest.mark.soak),
    # the observer's reset comes after the loop is up again
    pytest.param("controller, plant, observer 1 s apart", id="cpo", marks=pytest.mark.soak),
]
ORDERS = {"controller, observer, plant 1 s apart": ("controller_node", "observer_node", "plant_node"),
          "controller, plant, observer 1 s apart": ("controller_node", "plant_node", "observer_node")}


def _recover(g, label: str) -> tuple[int, int]:
    """Make the reset calls of ``label``; (wall ns when the last call started, when it returned)."""
    if label in ORDERS:
        for i, node in enumerate(ORDERS[label]):
            if i:
                time.sleep(1.0)  # the timing under test (>= 1 s apart), not a wait for anything
            t_start = time.time_ns()
            _call(g, "--node", node)
            t_last = time.time_ns()
        return t_start, t_last
    t_start = time.time_ns()
    out = _call(g, *(["--pause", "1"] if label == "cartpole reset --pause 1" else []))
    if label == "cartpole reset":
        print("\n" + out.strip())
    return t_start, time.time_ns()

# --------------------------------------------------------------------------- the rig shared

@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The running rig the two classes below share (the plant's kick strong enough to make the
    pendulum fall, for the recovery).  Module scope, but only the classes at the end of this file use
    it: every other test of the file has run before it starts (3 real-time nodes and a probe recording
    1000 messages/s in this process beside another test's graph made the two-rig test time out on the
    2-core CI machine)."""
    tmp = tmp_path_factory.mktemp("reliability")
    with graph(tmp) as g, probe(g.domain, record=(topics.TRUE_STATE, topics.VOLTAGE_CMD), depth=PROBE_DEPTH) as p:
        _start_rig(g, None, "-p", "kick_pendulum_rad_s:=6.0")
        wait_until(lambda: p.matched(topics.TRUE_STATE, topics.VOLTAGE_CMD), 30, what="probe matched")
        wait_until(lambda: len(p.records[topics.VOLTAGE_CMD]) > 500, 30, what="the loop closed (500 commands)")
        yield g, p


@pytest.fixture(scope="class")
def injector(rig):
    """The hostile publisher process of the message cases (gone before the next class: its publishers
    are second publishers on every loop topic while it lives)."""
    g, _ = rig
    inj = Injector(g.env)
    try:
        yield inj
    finally:
        inj.close()


class TestMessagesIntoARunningGraph:
    """All message cases against one running graph (``rig``), from one hostile publisher process."""

    @pytest.mark.parametrize("duration", DURATIONS)
    @pytest.mark.parametrize("case", list(CASES))
    def test_message_case_refused_counted_pendulum_up(self, rig, injector, case, duration):
        """Load: the 1 s cases passed beside two CPU-bound processes (and other tests: load average ~10): 200 of
        200 refused in each, the plant applying 790-970 genuine commands a second, |theta| < 1 mrad."""
        g, p = rig
        _ensure_up(g, p)
        now = time.time_ns()  # one instant for the three: the wait is for the slowest, not their sum
        before = {n: _fresh_diag(p, n, now) for n in ("observer_node", "controller_node", "plant_node")}
        t0 = time.time_ns()
        sent = injector(case, duration=duration)
        t1 = time.time_ns()
        after = {n: _fresh_diag(p, n, t1 + S // 2) for n in ("observer_node", "controller_node", "plant_node")}
        theta_stamps = [s for s, _ in list(p.records[topics.TRUE_STATE]) if t0 <= s <= t1]
        theta = _theta(p, topics.TRUE_STATE, t0, t1)
        commands = [s for s, _ in list(p.records[topics.VOLTAGE_CMD]) if t0 <= s <= t1]
        span_s = (t1 - t0) / S
        node, topic = CASES[case]
        kinds = {k: n - _refusals(before[node], topic).get(k, 0) for k, n in _refusals(after[node], topic).items()}
        refused = sum(kinds.values())
        applied = _count(after["plant_node"], "commands_applied") - _count(before["plant_node"], "commands_applied")
        unanswered = (_count(after["plant_node"], "unanswered_samples")
                      - _count(before["plant_node"], "unanswered_samples"))
        held = after["observer_node"].get("held_voltage_v")
        print(f"\n{case}: sent {sent} at {RATE_HZ:g} Hz; refused {refused} by {node} "
              f"({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()) if n)}); plant applied {applied} genuine "
              f"commands in {span_s:.1f} s ({applied / span_s:.0f}/s; {unanswered} of its samples meanwhile "
              f"unanswered); the probe saw {len(commands)} commands, "
              f"{len(theta)} states; max |theta| {max(abs(t) for t in theta):.4f} rad; controller faults "
              f"{after['controller_node']['faults']}; observer held_voltage_v {held}")
        assert sent == int(RATE_HZ * duration)
        # Every message delivered is refused and counted, and nothing else is: the refusals of the topic
        # are at most the messages sent (a genuine one refused -- a foreign one taken as the last
        # accepted, say -- would add to them).  Not every one sent is delivered: the node's
        # subscription keeps the last 10 messages of the topic (shared with the 500 Hz genuine stream),
        # and on a loaded machine a node that falls behind loses the oldest -- measured 89-100 %
        # delivered here; 80 % asked for.
        assert 0.8 * sent <= refused <= sent, (kinds, sent)
        assert _covered(theta_stamps, t0, t1) and max(abs(t) for t in theta) < UP_RAD
        # Genuine stream never locked out: commands seen from outside in every second of the
        # window, and the plant applied them (500/s nominal; >= 100/s asked for because the shared
        # test machine may be loaded -- a lockout applies ~0, and the pendulum would fall).
        assert _covered(commands, t0, t1), "a second of the window without a genuine command"
        assert applied / span_s > 100
        # ... and by the plant's own counts over the same two snapshots: its samples were answered by an
        # applied command, but for those the loaded machine left unanswered (a lockout: most unanswered);
        # 90 % as the robustness test's foreign commands ask (docs/reliability.md).
        assert applied >= 0.9 * (applied + unanswered), (applied, unanswered)
        assert after["controller_node"]["faults"] == before["controller_node"]["faults"]
        assert after["controller_node"]["fault"] == ""
        if case.startswith("voltage_cmd"):
            assert abs(float(held)) < 12.0  # never adopted the foreign 12 V
        if case.startswith("reference"):
            assert float(after["controller_node"]["reference_m"]) == 0.0


    @pytest.mark.parametrize("case", ["joint_states_future2000", "state_estimate_future2000", "voltage_cmd_future2000"])
    def test_single_far_future_stamp_loop_carries_on(self, rig, injector, case):
        """One message stamped 2000 s ahead, then a 1 s window (was 2 s): a node that took the stamp as
        its newest would refuse every genuine message after it, and the loop would stop at once (no
        command applied after ~50 ms; > 100 applied in the second asked).  Load: passed beside two CPU-bound processes
        (load average ~10)."""
        g, p = rig
        node, key = {"joint_states": ("observer_node", "refused joint_states future"),
                     "state_estimate": ("controller_node", "refused state_estimate future"),
                     "voltage_cmd": ("observer_node", "refused voltage_cmd future")}[case.rsplit("_", 1)[0]]
        _ensure_up(g, p)
        before = _fresh_diag(p, node, time.time_ns())
        plant_before = _count(p.diag("plant_node"), "commands_applied")
        t0 = time.time_ns()
        assert injector(case, duration=0) == 1
        time.sleep(1.0)  # the window observed (no synchronisation)
        t1 = time.time_ns()
        after = _fresh_diag(p, node, t1)
        plant_after = _fresh_diag(p, "plant_node", t1)
        applied = _count(plant_after, "commands_applied") - plant_before
        theta_stamps = [s for s, _ in list(p.records[topics.TRUE_STATE]) if t0 <= s <= t1]
        theta = _theta(p, topics.TRUE_STATE, t0, t1)
        commands = [s for s, _ in list(p.records[topics.VOLTAGE_CMD]) if t0 <= s <= t1]
        obs = p.diag("observer_node")
        print(f"\n{case}: refused {_count(after, key) - _count(before, key)}; plant applied {applied} genuine "
              f"commands in the next {(t1 - t0) / S:.1f} s (the probe saw {len(commands)}); max |theta| "
              f"{max(abs(t) for t in theta):.4f} rad; observer estimate theta {obs['estimate_theta_rad']}, "
              f"skipped {obs['skipped_samples']}")
        assert _count(after, key) - _count(before, key) == 1
        assert math.isfinite(float(obs["estimate_theta_rad"]))
        assert _covered(theta_stamps, t0, t1) and max(abs(t) for t in theta) < UP_RAD
        assert _covered(commands, t0, t1) and applied / ((t1 - t0) / S) > 100
        assert p.diag("controller_node")["fault"] == ""

    def test_refusals_logged_throttled_not_per_message(self, rig, injector):
        g, _ = rig
        # After the cases above (>= 160 refused references in make test, >= 800 in the soak), the
        # controller's log has at most one refusal line per kind per second, and no line per accepted
        # or refused reference.
        duration = max((injector.ran.get(c, 0.0) for c in ("reference_100", "reference_1e9")), default=0.0) or SHORT_S
        sent = sum(int(RATE_HZ * injector.ran[c]) for c in ("reference_100", "reference_1e9") if c in injector.ran)
        log = g.log("controller_node")
        lines = [line for line in log.splitlines() if "refused" in line and "reference" in line]
        print(f"\ncontroller log: {len(lines)} reference refusal lines for {sent} references sent")
        assert 0 < len(lines) <= 2 * (duration + 3)
        assert any("beyond the rail" in line for line in lines)


class TestTheRunningGraphAfterTheMessages:
    """What else only needs a running rig, on the same ``rig``: the recovery from a fall, the
    parameter dump, the parameter checks and, last, the missing input (it kills the plant)."""

    @pytest.mark.parametrize("label", RECOVERIES)
    def test_recovery_from_fallen_pendulum_any_timing(self, rig, label):
        """Kick, fall, the reset calls of ``label``, then the loop back within 2 s and holding 3 s.
        Load: passed beside two CPU-bound processes (load average ~10): the first command 9 ms after the last call
        returned."""
        g, p = rig
        _ensure_up(g, p)
        _fall(p, time.time_ns())
        t_start, t_last = _recover(g, label)
        dt = _back_up_within(p, t_last)
        print(f"recovery ({label}): first command seen {dt * 1e3:.0f} ms after the last call returned (the "
              f"last call's process took {(t_last - t_start) / S:.2f} s), then held 3 s")
        if label == "cartpole reset":
            assert p.diag("controller_node")["fault"] == ""
        assert dt < 2.0, (label, dt)

    def test_param_dump_round_trips_through_a_params_file(self, rig, tmp_path):
        _, p = rig
        nodes = ("plant_node", "observer_node", "controller_node")
        dumps = {}
        for n in nodes:
            wait_until(lambda: n in p.diag_messages, 30, what=f"{n} up")
            doc, flat = _dump(p, n)
            path = tmp_path / f"{n}.yaml"
            path.write_text(yaml.safe_dump(doc))
            dumps[n] = (path, flat)
            print(f"\n{n}: dump has {len(flat)} parameters")
            assert len(flat) > 20 and "rig" in doc[n]["ros__parameters"]
        assert dumps["controller_node"][1]["reference_schedule"] == []
        from rcl_interfaces.srv import DescribeParameters

        req = DescribeParameters.Request()
        req.names = ["reference"]
        desc = p._call(DescribeParameters, "/controller_node/describe_parameters", req).descriptors[0].description
        assert "replaces the reference in use" in desc
        # Load each dump back (the file alone, no shipped gains file) and dump again: identical.
        (tmp_path / "again").mkdir()
        with graph(tmp_path / "again") as g2, probe(g2.domain) as p2:
            for n in nodes:
                g2.start(n, params=str(dumps[n][0]))
            for n in nodes:
                wait_until(lambda: n in p2.diag_messages, 30, what=f"{n} up from its dump")
                _, flat = _dump(p2, n)
                assert flat == dumps[n][1], {k: (flat.get(k), v) for k, v in dumps[n][1].items() if flat.get(k) != v}

    def test_reference_beyond_rail_refused_as_parameter(self, rig, tmp_path):
        _, p = rig
        res = p.set_parameters("controller_node", reference=100.0)[0]
        assert not res.successful and "beyond the rail" in res.reason and "1.3 m" in res.reason
        assert p.set_parameters("controller_node", reference=0.5)[0].successful
        res = p.set_parameters("controller_node", estimate_timeout_s=1e-4)[0]
        assert not res.successful and "3 sample periods" in res.reason
        assert p.set_parameters("controller_node", reference=0.0)[0].successful  # the rig as it was
        (tmp_path / "start").mkdir()
        with graph(tmp_path / "start") as g:
            proc = g.start("controller_node", "-p", "reference:=100.0")
            assert proc.wait(timeout=30) == 2
            assert "beyond the rail" in g.log("controller_node")

    def test_missing_input_is_an_error_on_diagnostics(self, rig):
        """Last on the shared rig: it kills the rig's plant."""
        g, p = rig
        _ensure_up(g, p)
        t = time.time_ns()
        wait_until(lambda: len(_commands_after(p, t)) > 200, 30,
                   what="the loop running (200 commands)")
        os.killpg(g.procs["plant_node"].pid, signal.SIGKILL)
        killed = time.time_ns()
        wait_until(lambda: "no measurements" in p.diag_messages.get("observer_node", ""), 10,
                   what="observer: no measurements")
        wait_until(lambda: p.diag_messages.get("controller_node", "").startswith("fault latched: no fresh estimate")
                   or "no fresh estimates" in p.diag_messages.get("controller_node", ""), 10,
                   what="controller: no estimates")
        print(f"\nplant killed: observer '{p.diag_messages['observer_node']}', controller "
              f"'{p.diag_messages['controller_node']}' ({(time.time_ns() - killed) / S:.1f} s after the kill)")
