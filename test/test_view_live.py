"""The live view from outside: `cartpole launch --view` with Foxglove's own WebSocket client.

The client is test/js/foxglove_client.mjs: @foxglove/ws-protocol (Foxglove's protocol client)
over `ws`, ROS 2 CDR decoded by Foxglove's @foxglove/rosmsg2-serialization from the schema the
server advertised, protobuf scene messages decoded by protobufjs from the advertised
FileDescriptorSet.  No cartpole_ros code runs in it.  `make setup` installs it (`npm ci`).

* the scene's cart x and pendulum theta equal the joint states the same client decoded, for
  the same stamp (exactly: both are float64 end to end);
* a client that stops reading for 10 s: the plant's sample -> command latency (its own figures,
  per 1 s window on /diagnostics and for the whole run) is compared with a run without it, and
  the stuck client is seen to lose frames (the server drops for it, it does not wait).

Tiers (issue 24): ``make test`` runs one launch, ``cartpole launch --namespace rig2 --view``, and
one Foxglove client on it, shared by the tests that only observe them (the scene check on the
rig's /rig2/... topics, the namespace check), and ``cartpole play --view`` with a stand-in viewer and player.  ``make soak``
runs the scene check on a launch in the default namespace (the same property, another
parametrization), ``cartpole play --view`` of the last 6.6 s of bags/demo with Foxglove's client,
and the stuck-client measurement: two launches of 3 x 10 s phases.  The last is not
made short: the server drops for a stuck client only once the loopback buffers (up to 2.8 MB
seen) and its 1024-message queue are full, and 10 s of stall are just about that (in the runs
of docs/view.md some 10 s stalls overflowed them, others fitted), and the criterion is the
median of >= 5 one-second windows per phase against a control run of the same length.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rosgraph import REPO, ros_env, unique_domain_id, wait_until

pytestmark = pytest.mark.slow

JS_DIR = REPO / "test" / "js"
CLIENT = JS_DIR / "foxglove_client.mjs"
LOOP_CLOSED = "first valid command: state released"


def _node():
    node = shutil.which("node")
    assert node, "node (Node.js >= 20) is needed for the independent Foxglove client"
    assert (JS_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir(), (
        "test/js/node_modules missing: run `make setup` (it runs `npm ci` in test/js)")
    return node


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Launch:
    """`cartpole launch ... --view PORT` in its own process group, output collected."""

    def __init__(self, args, env):
        self.env = env
        self.proc = subprocess.Popen([sys.executable, "-m", "cartpole_ros.cli.main", "launch", *args], env=env, cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def has(self, text):
        return any(text in line for line in self.lines)

    def wait(self, timeout):
        try:
            self.proc.wait(timeout=timeout)
        finally:
            self.end()
        self._t.join(timeout=5)
        return self.proc.returncode

    def end(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()


def _client(port, out: Path, topics=(), seconds=3.0, stall_after=None, stall_for=0.0, quiet=False):
    args = [_node(), str(CLIENT), "--url", f"ws://127.0.0.1:{port}", "--seconds", str(seconds)]
    if topics:
        args += ["--topics", ",".join(topics)]
    if stall_after is not None:
        args += ["--stall-after", str(stall_after), "--stall-for", str(stall_for)]
    if quiet:
        args += ["--quiet"]
    return subprocess.Popen(args, cwd=JS_DIR, stdout=out.open("w"), stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _finish(proc, timeout):
    try:
        proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def _records(path: Path):
    out, summary = [], None
    for line in path.read_text().splitlines():
        if not line.startswith("{"):
            continue
        rec = json.loads(line)
        if "summary" in rec:
            summary = rec["summary"]
        else:
            out.append(rec)
    return out, summary


def _ns(t, sec="sec", nsec="nanosec"):
    return int(t[sec]) * 1_000_000_000 + int(t[nsec])


def _start_view_launch(tmp_path, extra_args, duration):
    env = ros_env(unique_domain_id())
    port = _free_port()
    launch = Launch(["--duration", str(duration), "--view", str(port), *extra_args], env)
    try:
        wait_until(lambda: launch.has("view: Foxglove WebSocket server on") or launch.proc.poll() is not None,
                   120, what="the viewer's start line")  # nice +10 on a loaded machine: slow imports
        assert launch.proc.poll() is None, "\n".join(launch.lines)
        wait_until(lambda: launch.has(LOOP_CLOSED) or launch.proc.poll() is not None, 120, what="the loop closing")  # a loaded machine: slow starts
        assert launch.proc.poll() is None, "\n".join(launch.lines)
    except BaseException:
        launch.end()
        raise
    return launch, port


RIG2 = "/rig2"  # the namespace of the shared launch


def _scene_run(tmp_path, ns: str, duration: float = 60) -> tuple[Path, list[str]]:
    """``cartpole launch [--namespace NS] --reference-step 0.3@2 --view PORT``, Foxglove's client on the
    scene test's topics for 5 s from the loop's closing (so it sees the step at 2 s), then the launch
    ended: (the client's output, the launch's lines)."""
    launch, port = _start_view_launch(tmp_path, [*(["--namespace", ns.strip("/")] if ns else []),
                                                 "--reference-step", "0.3@2"], duration=duration)
    try:
        out = tmp_path / "client.jsonl"
        client = _client(port, out, topics=(f"{ns}/cartpole/joint_states", f"{ns}/cartpole/scene",
                                            f"{ns}/cartpole/scene_tf", f"{ns}/robot_description",
                                            f"{ns}/cartpole/view_status"), seconds=5.0)
        assert _finish(client, 30) == 0, out.read_text()[-3000:] + "\n".join(launch.lines)
    finally:
        launch.end()
    return out, launch.lines


@pytest.fixture(scope="module")
def rig2_view(tmp_path_factory):
    """One ``cartpole launch --namespace rig2 --view`` and one Foxglove client on it (_scene_run) for the
    tests that only observe them: the scene check of `make test` and the namespace check."""
    return _scene_run(tmp_path_factory.mktemp("rig2_view"), RIG2)


@pytest.mark.parametrize("ns", [pytest.param(RIG2, id="rig2"), pytest.param("", id="default", marks=pytest.mark.soak)])
def test_scene_equals_joint_states_of_the_same_stamp(tmp_path, request, ns):
    """The scene equals the joint states of the same stamp; `make test` on the shared /rig2 launch
    (the namespace test's), the soak on a launch of its own in the default namespace."""
    out, _lines = request.getfixturevalue("rig2_view") if ns == RIG2 else _scene_run(tmp_path, ns)
    records, summary = _records(out)
    assert summary is not None and summary["serverName"], out.read_text()[-2000:]
    adv = summary["advertised"]
    assert adv[f"{ns}/cartpole/joint_states"] == {"schemaName": "sensor_msgs/msg/JointState", "encoding": "cdr",
                                                  "schemaEncoding": "ros2msg"}
    assert adv["/diagnostics"]["schemaName"] == "diagnostic_msgs/msg/DiagnosticArray"  # absolute in any namespace
    assert adv[f"{ns}/cartpole/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert adv[f"{ns}/cartpole/scene_tf"]["schemaName"] == "foxglove.FrameTransforms"

    joints = {}
    for r in records:
        if r["topic"] == f"{ns}/cartpole/joint_states":
            m = r["message"]
            i, j = m["name"].index("cart"), m["name"].index("pendulum")
            joints[_ns(m["header"]["stamp"])] = (m["position"][i], m["position"][j])
    matched, xs = 0, []
    for r in records:
        if r["topic"] == f"{ns}/cartpole/scene":
            ents = {e["id"]: e for e in r["message"]["entities"]}
            cart, pend = ents["cart"], ents["pendulum"]
            stamp = _ns(cart["timestamp"], "seconds", "nanos")
            if stamp not in joints:
                continue
            x, theta = joints[stamp]
            assert cart["cubes"][0]["pose"]["position"]["x"] == x
            q = pend["cylinders"][0]["pose"]["orientation"]
            assert 2 * math.atan2(q["y"], q["w"]) == pytest.approx(theta, abs=1e-12)
            assert set(ents) >= {"rail", "cart", "pendulum", "reference"}
            matched += 1
            xs.append(x)
        elif r["topic"] == f"{ns}/cartpole/scene_tf":
            tfs = {t["childFrameId"]: t for t in r["message"]["transforms"]}
            stamp = _ns(tfs["cart_link"]["timestamp"], "seconds", "nanos")
            if stamp in joints:
                x, theta = joints[stamp]
                assert tfs["cart_link"]["translation"]["x"] == x
                q = tfs["pendulum_link"]["rotation"]
                assert 2 * math.atan2(q["y"], q["w"]) == pytest.approx(theta, abs=1e-12)
    n_js = len(joints)
    # The server's queue is first in, first out: between two of its status messages (what it logged per
    # channel, once a second) a client that reads gets every joint state the server logged between them
    # (docs/view.md; the viewer itself sees fewer than the loop's 500/s on a busy machine: nice +10,
    # best-effort subscriptions, so the loop's rate is not what is judged here).
    status, got = [], 0  # (joint states the server had logged, joint states received so far)
    for r in records:
        if r["topic"] == f"{ns}/cartpole/joint_states":
            got += 1
        elif r["topic"] == f"{ns}/cartpole/view_status":
            status.append((next(n for t, n in r["message"]["logged"].items() if t.endswith("/cartpole/joint_states")),
                           got))
    logged = status[-1][0] - status[0][0] if len(status) >= 2 else None
    print(f"client decoded {n_js} joint states, {matched} scene frames matched by stamp; "
          f"x in the matched frames {min(xs):.4f} .. {max(xs):.4f} m; between the first and last of "
          f"{len(status)} status messages the server logged {logged} joint states, the client got "
          f"{status[-1][1] - status[0][1] if logged is not None else None}")
    assert len(status) >= 2 and status[-1][1] - status[0][1] == logged > 0, status
    assert n_js >= 100  # enough to mean something, whatever the load
    assert matched >= 20  # the scene at <= 50 Hz
    assert max(xs) - min(xs) > 0.02  # the cart moved (0.3 m step at 2 s): not a constant scene
    desc = [r for r in records if r["topic"] == f"{ns}/robot_description"]
    assert desc and '<joint name="cart" type="prismatic">' in desc[-1]["message"]["data"]


def _plant_latency(launch: Launch) -> tuple[float, float] | None:
    for line in launch.lines:
        if "sample -> command latency:" in line:
            # "... latency: p50 0.81 ms, p99 2.9 ms, max ..."
            parts = line.split("latency:", 1)[1].replace(",", " ").split()
            return float(parts[parts.index("p50") + 1]), float(parts[parts.index("p99") + 1])
    return None  # no summary line (stopped before the plant printed it): only the windows count


def _viewer_counts(launch: Launch):
    for line in launch.lines:
        if "view: stopped; messages logged:" in line:
            return line.split("view: stopped;", 1)[1].strip()
    return "(no viewer exit line)"


def _overflows(viewer_line: str) -> int:
    assert "slow-client queue overflows:" in viewer_line, viewer_line
    return int(viewer_line.rsplit("slow-client queue overflows:", 1)[1].split()[0].strip(";,"))


def _proc_stat(pid: int):
    """(ppid, nice) from /proc/PID/stat (fields after the command name)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    rest = text[text.rindex(")") + 2:].split()
    return int(rest[1]), int(rest[16])


def _descendants(root: int) -> dict[int, str]:
    """pid -> command line of every live process below ``root``."""
    parents, cmd = {}, {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = _proc_stat(int(d.name))[0]
                cmd[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except (OSError, ValueError, IndexError):
                continue
    out = {}
    for pid in parents:
        p = pid
        while p in parents and p not in (0, 1):
            p = parents[p]
            if p == root:
                out[pid] = cmd[pid]
                break
    return out


def _server_send_queue(port: int) -> list[int]:
    """Bytes in the send queues of the server's established connections on ``port``
    (/proc/net/tcp tx_queue: what the kernel holds for a client that does not read)."""
    out = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if int(f[1].split(":")[1], 16) == port and f[3] == "01":
            out.append(int(f[4].split(":")[0], 16))
    return out


def _cpu_busy(cpus) -> tuple[int, int]:
    """(busy, total) jiffies of ``cpus`` from /proc/stat: how busy the loop's CPU is, whoever uses it."""
    busy = total = 0
    for line in Path("/proc/stat").read_text().splitlines():
        f = line.split()
        if f[0].startswith("cpu") and f[0][3:].isdigit() and int(f[0][3:]) in cpus:
            vals = [int(v) for v in f[1:8]]  # user nice system idle iowait irq softirq
            total += sum(vals)
            busy += sum(vals) - vals[3] - vals[4]
    return busy, total


def _busy_fraction(samples, lo, hi) -> float | None:
    inside = [b for t, b in samples if lo <= t <= hi]
    if len(inside) < 2 or inside[-1][1] == inside[0][1]:
        return None
    return round((inside[-1][0] - inside[0][0]) / (inside[-1][1] - inside[0][1]), 3)


def _off_loop(cpus):
    def pre():
        os.nice(10)
        if cpus:
            os.sched_setaffinity(0, cpus)
    return pre


PHASE_S = 10.0  # read / stuck / read


def _stall_run(tmp_path, label: str, stuck: bool) -> dict:
    """One launch with the viewer; the outside latency watcher and one WebSocket client that
    reads 10 s, stops reading 10 s (or, in the control run, goes on reading), reads 10 s."""
    # Long enough for a slow start on a loaded machine; ended (SIGINT) once the client is done.
    launch, port = _start_view_launch(tmp_path, [], duration=3 * PHASE_S + 120)
    watch = client = None
    try:
        tree = _descendants(launch.proc.pid)
        viewer = [p for p, c in tree.items() if "cartpole_ros.cli.main view" in c and f"--port {port}" in c]
        plant = [p for p, c in tree.items() if "plant_node" in c and "cartpole_ros.cli.main launch" not in c]
        assert len(viewer) == 1 and plant, tree
        loop_cpus = os.sched_getaffinity(plant[0])
        # every thread of the viewer (rclpy's, DDS's, the SDK's server threads), not only its main one
        tids = [int(t.name) for t in Path(f"/proc/{viewer[0]}/task").iterdir()]
        viewer_cpus = set().union(*(os.sched_getaffinity(t) for t in tids))
        viewer_nice = min(_proc_stat(t)[1] for t in tids)
        others = set(os.sched_getaffinity(0)) - loop_cpus
        env = ros_env(int(launch.env["ROS_DOMAIN_ID"]))
        watch_out, client_out = tmp_path / f"diag-{label}.jsonl", tmp_path / f"client-{label}.json"
        watch = subprocess.Popen([sys.executable, str(REPO / "test" / "diag_watch.py"), "--seconds",
                                  str(3 * PHASE_S + 30)], env=env, stdout=watch_out.open("w"),
                                 stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                 preexec_fn=_off_loop(others))
        # The client starts once the watcher sees latency windows (discovery takes a while under load).
        wait_until(lambda: watch_out.read_text().count("\n") >= 2 or watch.poll() is not None, 90,
                   what="the latency watcher's first windows")
        assert watch.poll() is None, watch_out.read_text()
        cmd = [sys.executable, str(REPO / "test" / "ws_stall_client.py"), str(port), "--before", str(PHASE_S),
               "--stall", str(PHASE_S), "--after", str(PHASE_S)] + ([] if stuck else ["--no-stall"])
        client = subprocess.Popen(cmd, stdout=client_out.open("w"), stderr=subprocess.STDOUT, text=True,
                                  start_new_session=True, preexec_fn=_off_loop(others))
        sendq, busy = [], []
        while client.poll() is None:  # the server's send queue for the client, seen from outside
            sendq.append((time.time(), max(_server_send_queue(port), default=0)))
            busy.append((time.time(), _cpu_busy(loop_cpus)))
            time.sleep(0.25)
        assert _finish(client, 5) == 0, client_out.read_text()[-2000:]
        os.killpg(watch.pid, signal.SIGINT)  # the watcher ends on SIGINT, its lines are flushed
        _finish(watch, 20)
        launch.end()  # SIGINT: the nodes and the viewer print their summaries
        launch._t.join(timeout=10)
    finally:
        launch.end()
        for proc in (watch, client):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    result = json.loads(client_out.read_text().strip().splitlines()[-1])
    ph = result["phases"]
    windows = [json.loads(line) for line in watch_out.read_text().splitlines() if line.startswith("{")]

    def phase(lo, hi):  # windows that lie inside [lo, hi] (each covers the second before its stamp)
        return [w for w in windows if lo + 1.0 <= w["t"] <= hi and w["n"] > 0]

    result.update(
        label=label, viewer_nice=viewer_nice, viewer_cpus=sorted(viewer_cpus), loop_cpus=sorted(loop_cpus),
        windows={"before": phase(ph["before"] + 1.0, ph["stall"]), "stuck": phase(ph["stall"], ph["after"]),
                 "after": phase(ph["after"], ph["end"])},
        max_sendq_stuck=max((q for t, q in sendq if ph["stall"] <= t <= ph["after"]), default=0),
        run=_plant_latency(launch), viewer=_viewer_counts(launch))
    result["loop_cpu_busy"] = {k: _busy_fraction(busy, lo, hi) for k, (lo, hi) in
                               {"before": (ph["before"] + 1, ph["stall"]), "stuck": (ph["stall"], ph["after"]),
                                "after": (ph["after"], ph["end"])}.items()}
    result["overruns"] = {k: (v[-1]["overruns"] - v[0]["overruns"]) if v else None
                          for k, v in result["windows"].items()}
    result["medians"] = {k: statistics.median([w["p50"] for w in v]) for k, v in result["windows"].items()}
    result["p99_medians"] = {k: statistics.median([w["p99"] for w in v]) for k, v in result["windows"].items()}
    return result


def _describe(r: dict) -> str:
    m = r["medians"]
    return (f"{r['label']}: plant sample->command p50, median of the 1 s windows: before {m['before']:.3f} ms "
            f"(n {len(r['windows']['before'])}), {'stuck' if r['stalled'] else 'same 10 s, reading'} "
            f"{m['stuck']:.3f} ms (n {len(r['windows']['stuck'])}), after {m['after']:.3f} ms "
            f"(n {len(r['windows']['after'])}); window p99 medians {', '.join(f'{v:.2f}' for v in r['p99_medians'].values())} ms; "
            f"overruns per phase {r['overruns']}; loop CPU busy {r['loop_cpu_busy']}; whole run {r['run'] and 'p50 %s ms, p99 %s ms' % r['run']}\n"
            f"  client: rcvbuf {r['rcvbuf']} B, queued in it at the stall's end {r['queued_at_stall_end']}, "
            f"server send queue max while stuck {r['max_sendq_stuck']} B, frames {r['frames']}, "
            f"joint_states {r['joint_states']}, closed {r['closed_by_server']}\n"
            f"  viewer nice {r['viewer_nice']} on CPUs {r['viewer_cpus']} (loop on {r['loop_cpus']}); {r['viewer']}")


# Stated criterion (docs/view.md): the median of the plant's 1 s window p50s while the client is
# stuck may exceed the larger of the medians before and after the stall, in the same run, by at
# most 15 % + 0.15 ms.  That allowance was set from the runs in docs/view.md: the control runs'
# middle phase (no stuck client) moved by -0.095 .. +0.056 ms, the stuck runs' by up to +0.230 ms
# (83 % of its allowance, at load ~15); holding the controller half of the time during the stall
# (a mutation tried twice) moved it by +0.393 and +0.661 ms and fails it.  The window p99s and the
# missed periods are printed but not judged: on the shared machine a control run's middle phase
# moved them by +1.5 ms and +373 periods with no stuck client at all.
# The shared machine has load episodes of its own (all its developers' loops share CPU 0): when
# the control run -- same length, same processes, no stuck client -- shows its phase medians
# spread wider than that allowance, the spread it showed is the allowance (the stuck client may
# not do more than the machine did by itself).  On a machine of its own the spread is ~0.
STUCK_P50 = (0.15, 0.15)


def _spread(r: dict) -> float:
    m = r["medians"]
    return max(m.values()) - min(m.values())


def _excess(r: dict, key: str = "medians") -> float:
    m = r[key]
    return m["stuck"] - max(m["before"], m["after"])


def _p50_allowance(r: dict, control: dict | None) -> float:
    m = r["medians"]
    return max(STUCK_P50[0] * max(m["before"], m["after"]) + STUCK_P50[1], _spread(control) if control else 0.0)


def _verdicts(r: dict, control: dict | None = None) -> dict[str, bool]:
    """The stated criterion's verdict (the p50 one only: p99s and missed periods are figures, see above)."""
    return {"p50": _excess(r) <= _p50_allowance(r, control)}


@pytest.mark.soak
def test_stuck_client_does_not_slow_the_loop(tmp_path):
    """Two launches of the same length: the control run (the client reads all 30 s) and the
    stuck run (it stops reading for the middle 10 s).  The plant's latency windows come from an
    outside watcher (rclpy on /diagnostics), the client and the watcher run niced off the loop's
    CPU, like the viewer.

    Soak tier (issue 24): ~90 s, and a load episode of the shared machine in one phase of either run
    moves the medians by milliseconds (docs/view.md: the control-spread clause); beside other
    developers' test runs (load average 6-8) one stuck run went 6.45 -> 9.35 ms before -> stuck."""
    control = _stall_run(tmp_path, "control", stuck=False)
    stuck = _stall_run(tmp_path, "stuck", stuck=True)
    print(_describe(control))
    print(_describe(stuck))
    print(f"middle phase - larger neighbour: p50 control {_excess(control):+.3f} ms, stuck {_excess(stuck):+.3f} ms; "
          f"p99 control {_excess(control, 'p99_medians'):+.3f} ms, stuck {_excess(stuck, 'p99_medians'):+.3f} ms; "
          f"control run's phase spread {_spread(control):.3f} ms; stuck p50 allowance {_p50_allowance(stuck, control):.3f} ms; "
          f"verdicts control {_verdicts(control)}, stuck {_verdicts(stuck, control)}")
    for r in (control, stuck):
        assert r["viewer_nice"] == 10 and r["advertised"] >= 10, r
        if len(r["loop_cpus"]) < len(os.sched_getaffinity(0)):
            assert not set(r["viewer_cpus"]) & set(r["loop_cpus"]), r
        assert all(len(v) >= 5 for v in r["windows"].values()), r["windows"]
    # The stuck client really stopped reading: nothing reached it during the stall, its own
    # receive buffer is full and the server's send queue to it backs up (megabytes: loopback
    # buffers are large); it is still served after the stall.
    assert stuck["frames"]["stall"] == 0 and stuck["frames"]["after"] > 100 and not stuck["closed_by_server"], stuck
    assert stuck["queued_at_stall_end"] >= stuck["rcvbuf"] // 4, stuck
    assert stuck["max_sendq_stuck"] >= 64 * 1024, stuck
    # Whether 10 s overflow the loopback buffers plus the SDK queue depends on how much the viewer
    # forwards (fewer messages under load: it runs at nice +10).  When the server dropped for the
    # stuck client (joint states it logged but never sent to it, counted by the client against the
    # server's own figures), it also counted an overflow, and only then.
    # (The client can count only when it got two status messages: a starved viewer sends few.)
    if stuck["joint_states"]["dropped_by_server"] is not None:
        assert (stuck["joint_states"]["dropped_by_server"] > 0) == (_overflows(stuck["viewer"]) > 0), stuck
    # The control client, reading all along, was sent everything.
    assert _overflows(control["viewer"]) == 0 and control["joint_states"]["dropped_by_server"] in (0, None), control
    # The loop did not notice.
    assert _verdicts(stuck, control)["p50"], (_verdicts(stuck, control), _describe(stuck), _describe(control))


# The client reads 3 s once the player says it plays; the last 6.6 s of the 12.6 s bag leave it room
# for a slow start (its node process) and save the player 6 s of messages nobody reads.
PLAY_START_S = 6.0

# A stand-in for the viewer process: the real one's start line, then it waits for SIGINT.
STANDIN_VIEWER = """
import signal, sys, threading
stop = threading.Event()
signal.signal(signal.SIGINT, lambda *_: stop.set())
print("view: Foxglove WebSocket server on ws://127.0.0.1:0 (stand-in)", flush=True)
stop.wait(60)
print("stand-in viewer: got SIGINT" if stop.is_set() else "stand-in viewer: no SIGINT", flush=True)
"""


@pytest.mark.parametrize("viewer", ["starts", "dies"])
def test_play_view_runs_the_viewer_around_the_player(monkeypatch, viewer):
    """`cartpole play BAG --view PORT` (no ROS): the viewer process is made with the port and the bag's
    params.yaml, is up (its start line seen) before the player runs and is ended with SIGINT after; a
    viewer that exits before its start line is one error line, exit 2, and nothing is played.  The
    viewer and the player are stand-ins; the real ones: test_play_view_serves_the_replayed_bag (soak)."""
    from test_analysis_support import main_result

    from cartpole_ros.cli.commands import play
    from cartpole_ros.tools.view import process

    made, played = [], []
    real_from_args = process.Viewer.from_args.__func__

    def from_args(cls, args, params=None):
        v = real_from_args(cls, args, params)
        made.append((v, list(v.argv)))
        v.argv = [sys.executable, "-c", STANDIN_VIEWER if viewer == "starts" else "import sys; sys.exit(3)"]
        return v

    def fake_play(*_a):
        (v, _argv), = made
        played.append(v.proc is not None and v.proc.poll() is None)

    monkeypatch.setattr(process.Viewer, "from_args", classmethod(from_args))
    monkeypatch.setattr(play, "_play", fake_play)
    bag = REPO / "bags" / "demo"
    res = main_result("play", str(bag), "--view", "8799")
    (v, argv), = made
    assert argv[argv.index("--port") + 1] == "8799" and argv[argv.index("--params") + 1] == str(bag / "params.yaml")
    assert argv[argv.index("-m") + 1:argv.index("-m") + 3] == ["cartpole_ros.cli.main", "view"], argv
    assert v.proc is None  # ended and reaped
    if viewer == "starts":
        assert res.returncode == 0 and played == [True], (res, played)
        assert "[view] stand-in viewer: got SIGINT" in res.stderr, res.stderr
    else:
        assert res.returncode == 2 and played == [], (res, played)
        assert res.stderr.strip().splitlines()[-1] == (
            "cartpole play: error: --view: the viewer did not start (see its [view] lines above)"), res.stderr


@pytest.mark.soak
def test_play_view_serves_the_replayed_bag(tmp_path):
    """`cartpole play bags/demo --view PORT`: the recorded joint states reach Foxglove's client
    and the scene shows the recorded x and theta of the same stamp.

    Soak tier (issue 24): ~25 s of processes (viewer, player, Foxglove's client) for a second way in
    to the scene check that `make test` makes on the shared launch; `make test` checks this way in
    with stand-ins (test_play_view_runs_the_viewer_around_the_player)."""
    env = ros_env(unique_domain_id())
    port = _free_port()
    play = subprocess.Popen([sys.executable, "-m", "cartpole_ros.cli.main", "play", str(REPO / "bags" / "demo"),
                             "--start", str(PLAY_START_S), "--view", str(port)], env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(l.rstrip("\n") for l in play.stdout), daemon=True)
    reader.start()
    try:
        wait_until(lambda: any("playing on" in l for l in lines) or play.poll() is not None, 120,
                   what="the player to start")
        assert play.poll() is None, "\n".join(lines)
        out = tmp_path / "client.jsonl"
        client = _client(port, out, topics=("/cartpole/joint_states", "/cartpole/scene"), seconds=3.0)
        assert _finish(client, 30) == 0, out.read_text()[-3000:]
        assert play.wait(timeout=120) == 0, "\n".join(lines)
    finally:
        if play.poll() is None:
            os.killpg(play.pid, signal.SIGKILL)
            play.wait()
        reader.join(timeout=5)
    assert any("[view] view: stopped" in l for l in lines), "\n".join(lines)
    records, _ = _records(out)
    joints = {}
    for r in records:
        if r["topic"] == "/cartpole/joint_states":
            m = r["message"]
            joints[_ns(m["header"]["stamp"])] = (m["position"][m["name"].index("cart")],
                                                 m["position"][m["name"].index("pendulum")])
    matched = 0
    for r in records:
        if r["topic"] == "/cartpole/scene":
            ents = {e["id"]: e for e in r["message"]["entities"]}
            stamp = _ns(ents["cart"]["timestamp"], "seconds", "nanos")
            if stamp in joints:
                assert ents["cart"]["cubes"][0]["pose"]["position"]["x"] == joints[stamp][0]
                q = ents["pendulum"]["cylinders"][0]["pose"]["orientation"]
                assert 2 * math.atan2(q["y"], q["w"]) == pytest.approx(joints[stamp][1], abs=1e-12)
                matched += 1
    print(f"play --view: client decoded {len(joints)} recorded joint states, {matched} scene frames matched")
    assert len(joints) >= 100 and matched >= 20  # loose: the viewer yields to other load (nice +10)
    # the stamps are the bag's: they lie within the recording
    from cartpole_ros.orchestration.bag.series import load_series

    recorded = set(load_series(REPO / "bags" / "demo").joint_states.t_stamp.tolist())
    assert set(joints) <= recorded


def test_view_follows_the_graph_namespace(rig2_view):
    """`cartpole launch --namespace rig2 --view`: the viewer serves the rig's /rig2/... topics
    (the module's shared launch and client)."""
    out, _lines = rig2_view
    records, summary = _records(out)
    assert "/rig2/cartpole/joint_states" in summary["advertised"], summary["advertised"]
    assert "/cartpole/joint_states" not in summary["advertised"]
    assert summary["counts"].get("/rig2/cartpole/joint_states", 0) > 100, summary["counts"]
    assert summary["counts"].get("/rig2/cartpole/scene", 0) > 10, summary["counts"]
    desc = [r for r in records if r["topic"] == "/rig2/robot_description"]
    assert desc and "<robot name=" in desc[-1]["message"]["data"]
