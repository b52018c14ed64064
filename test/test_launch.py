"""The launcher's process handling, against stand-in nodes (no ROS, fast).

The same behaviour with the real three-node graph: test/test_graph_launch.py.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.orchestration.launch import (
    Launcher,
    ReferenceStep,
    check_params_file,
    default_params_path,
    format_param,
    parse_cpu_affinity,
    parse_nodes,
    parse_reference_step,
)

REPO = Path(__file__).resolve().parent.parent

STANDIN = textwrap.dedent(
    """
    import os, signal, subprocess, sys, time
    name, mode = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "ok")
    stop = []
    signal.signal(signal.SIGINT, lambda s, f: stop.append(s))
    if mode == "ignore":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if mode == "grandchild":
        g = subprocess.Popen([sys.executable, "-c", "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(60)"])
        print(f"grandchild {g.pid}", flush=True)
    print(f"out {name} pid {os.getpid()}", flush=True)
    print(f"err {name}", file=sys.stderr, flush=True)
    print(f"env {os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')} cpus {sorted(os.sched_getaffinity(0))}", flush=True)
    if mode == "stuck":  # deaf to SIGINT/SIGTERM, blocked in a read, with faulthandler on SIGUSR1
        import faulthandler
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        def blocked_in_a_read():
            r, w = os.pipe()
            os.read(r, 1)
        blocked_in_a_read()
    t = time.time()
    while not stop:
        time.sleep(0.01)
        if mode == "die" and time.time() - t > 0.4:
            print("dying", flush=True)
            sys.exit(3)
    print(f"bye {name}", flush=True)
    """
)


@pytest.fixture
def standin(tmp_path):
    path = tmp_path / "standin.py"
    path.write_text(STANDIN)
    return lambda name, mode="ok": [sys.executable, str(path), name, mode]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is as good as gone (its parent has not reaped it yet).
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _launcher(standin, modes: dict, **kw) -> tuple[Launcher, io.StringIO]:
    out = io.StringIO()
    kw.setdefault("grace", 1.0)
    launcher = Launcher(
        nodes=list(modes),
        commands={n: standin(n, m) for n, m in modes.items()},
        output=out,
        **kw,
    )
    return launcher, out


def test_prefixes_every_line_and_duration_exits_0(standin):
    launcher, out = _launcher(standin, {"plant": "ok", "observer": "ok", "controller": "ok"}, duration=1.0)
    t = time.monotonic()
    assert launcher.run() == 0
    assert time.monotonic() - t < 4.0
    text = out.getvalue()
    for name in ("plant", "observer", "controller"):
        assert f"[{name}_node] out {name} pid" in text
        assert f"[{name}_node] err {name}" in text  # stderr too
        assert f"[{name}_node] bye {name}" in text  # SIGINT reached it, it exited cleanly
        assert f"[launch] {name}_node stopped (status 0)" in text
    for line in text.splitlines():
        assert line.startswith(("[plant_node] ", "[observer_node] ", "[controller_node] ", "[launch] ")), line
    assert not any(_alive(pid) for pid in launcher.pids.values())


def test_dead_node_stops_the_rest_nonzero(standin):
    launcher, out = _launcher(standin, {"plant": "ok", "observer": "ok", "controller": "die"}, duration=20.0)
    t = time.monotonic()
    assert launcher.run() == 1
    assert time.monotonic() - t < 5.0
    text = out.getvalue()
    assert "[controller_node] dying" in text
    assert "controller_node exited with status 3; stopping the others" in text
    assert "[plant_node] bye plant" in text and "[observer_node] bye observer" in text
    assert launcher.failed == "controller_node exited with status 3"
    for pid in launcher.pids.values():
        assert not _alive(pid) and not _group_alive(pid)


def test_node_ignoring_sigint_is_killed_after_grace(standin):
    # duration: longer than a stand-in's Python start-up on a loaded machine (a SIGINT before its
    # handler is a KeyboardInterrupt, not what is tested here)
    # grace 1.5 s: the "ok" stand-in must be gone within it (0.5 s is tight beside the other xdist worker)
    launcher, out = _launcher(standin, {"plant": "ok", "controller": "ignore"}, duration=2.0, grace=1.5)
    t = time.monotonic()
    assert launcher.run() == 1  # not a clean exit
    assert time.monotonic() - t < 12.0  # 2 s + a grace a step, not a hang
    text = out.getvalue()
    assert "controller_node did not exit after SIGINT: sending SIGTERM" in text
    assert "controller_node did not exit after SIGTERM: sending SIGKILL" in text
    assert not any(_alive(pid) for pid in launcher.pids.values())


def test_a_process_that_will_not_stop_says_where_it_is_stuck_before_it_is_killed(standin):
    """Before the SIGKILL the launcher logs each thread's state and kernel wait (read from /proc,
    from outside) and, for a process that registered faulthandler on SIGUSR1 (the recorder does),
    its Python stacks: the stand-in's are those of a read of a pipe nobody writes."""
    launcher, out = _launcher(standin, {"plant": "ok", "controller": "stuck"}, duration=2.0, grace=1.5)
    assert launcher.run() == 1
    text = out.getvalue()
    pid = launcher.pids["controller_node"]
    report = [ln for ln in text.splitlines() if ln.startswith(f"[launch] controller_node thread {pid} ")]
    assert report, text
    assert "state S" in report[0] and "pipe_read" in report[0], report  # the kernel: asleep in a pipe read
    assert "in blocked_in_a_read" in text, text  # its own Python stack, via SIGUSR1
    assert text.index(report[0]) < text.index("controller_node did not exit after SIGTERM: sending SIGKILL")
    # a process with no SIGUSR1 handler is not sent one (its default action would kill it)
    assert "[launch] plant_node thread" not in text
    assert not any(_alive(p) for p in launcher.pids.values())


def test_grandchildren_are_cleaned_up(standin):
    launcher, out = _launcher(standin, {"plant": "grandchild"})
    launcher.start()
    try:
        # stopped once the stand-in is up (its SIGINT handler set: it printed), not after a fixed time
        deadline = time.monotonic() + 60
        while "out plant" not in out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.02)
        launcher.request_stop("test done")
        assert launcher.wait(timeout=30) == 0, out.getvalue()
    finally:
        launcher.stop()
    line = next(l for l in out.getvalue().splitlines() if "grandchild" in l)
    gpid = int(line.split()[-1])
    deadline = time.monotonic() + 3
    while _alive(gpid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(gpid)


def test_sigint_to_launcher_is_forwarded_exit_0(standin, tmp_path):
    """A launcher in its own process (as `cartpole launch` runs), SIGINTed like a Ctrl-C."""
    script = tmp_path / "run_launcher.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        from cartpole_ros.orchestration.launch import Launcher
        cmds = {{n: {standin('X')!r}[:-2] + [n, "ok"] for n in ("plant", "observer", "controller")}}
        sys.exit(Launcher(commands=cmds, grace=2.0).run())
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO, start_new_session=True)
    try:
        pids, seen = [], []
        deadline = time.monotonic() + 20
        while len(pids) < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            seen.append(line)
            if "out " in line and " pid " in line:
                pids.append(int(line.split()[-1]))
        assert len(pids) == 3, "".join(seen)
        os.kill(proc.pid, signal.SIGINT)
        rest, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = "".join(seen) + rest
    assert proc.returncode == 0, text
    assert "[launch] got SIGINT: stopping the nodes" in text
    for name in ("plant", "observer", "controller"):
        assert f"[{name}_node] bye {name}" in text
    assert not any(_alive(pid) for pid in pids)


def test_discovery_range_default_and_user_value_and_cpu_affinity(standin):
    # 1 s: the stand-in prints its environment at start-up (as in test_prefixes_every_line_and_duration_exits_0)
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    launcher, out = _launcher(standin, {"plant": "ok"}, duration=1.0, env=env, cpu_affinity="0")
    assert launcher.run() == 0
    assert "[plant_node] env LOCALHOST cpus [0]" in out.getvalue()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    launcher, out = _launcher(standin, {"plant": "ok"}, duration=1.0, env=env, cpu_affinity=None)
    assert launcher.run() == 0
    all_cpus = sorted(os.sched_getaffinity(0))
    assert f"[plant_node] env OFF cpus {all_cpus}" in out.getvalue()
    def default_run():  # default: one CPU, the lowest allowed (unless another graph's nodes are on it)
        launcher, out = _launcher(standin, {"plant": "ok"}, duration=1.0)
        assert launcher.run() == 0
        return out.getvalue()

    text, (cpu,), others = _auto_and_what_it_should_be(all_cpus, {}, set(), default_run)
    assert f"cpus [{cpu}]" in text, f"others pinned: {others}"
    if not others:
        assert f"cpus [{all_cpus[0]}]" in text


def _marked_pinned_processes(exclude: set[int]) -> dict[int, list[str]]:
    """{CPU: ["PID cmdline", ...]} of the processes on this machine, other than ``exclude``, that have
    CARTPOLE_PARENT_PID in their environment and are pinned to that one CPU -- read here (psutil),
    not by the code under test, so that a graph left over from an earlier test (or a user's graph
    beside the suite) is counted and named instead of being taken for "no other graph"."""
    found: dict[int, list[str]] = {}
    for proc in psutil.process_iter():
        if proc.pid in exclude or proc.pid == os.getpid():
            continue
        try:
            environ = proc.environ()
            cmdline = " ".join(proc.cmdline())
            cpus = os.sched_getaffinity(proc.pid)
        except (psutil.Error, OSError):
            continue
        if "CARTPOLE_PARENT_PID" in environ and len(cpus) == 1:
            found.setdefault(next(iter(cpus)), []).append(f"{proc.pid} {cmdline[:120]}")
    return found


def _auto_and_what_it_should_be(allowed: list[int], ours: dict[int, int], our_pids: set[int],
                                auto=lambda: parse_cpu_affinity("auto")):
    """``auto()`` (default parse_cpu_affinity("auto")) and, by the documented rule (the fewest other
    graphs' nodes, the lowest on a tie), the CPU it should give with our own marked processes ``ours``
    ({CPU: count}) and whatever else /proc shows; repeated while that /proc reading changes across the
    call (a leftover process ending meanwhile, another developer's graph starting)."""
    for _ in range(50):
        before = _marked_pinned_processes(our_pids)
        got = auto()
        if _marked_pinned_processes(our_pids) == before:
            count = {cpu: len(before.get(cpu, ())) + ours.get(cpu, 0) for cpu in allowed}
            return got, {min(allowed, key=lambda cpu: (count[cpu], cpu))}, before
        time.sleep(0.1)
    raise AssertionError("the marked processes on this machine kept changing for 5 s")


def test_auto_cpu_avoids_the_cpu_of_another_graphs_nodes():
    """'auto' pins to the lowest allowed CPU, unless another launcher's nodes (processes with the
    launcher's CARTPOLE_PARENT_PID in their environment) are pinned to it: then the next one.
    A pinned process without the marker is not a rig node and does not count.

    Other graphs' nodes already on the machine (in one suite run beside two CPU-bound processes,
    'auto' answered CPU 0 with our three on it, so at least three marked processes were pinned to
    CPU 1) are read from /proc by the test itself, named in the failure, and counted by the rule."""
    allowed = sorted(os.sched_getaffinity(0))
    env = dict(os.environ)
    env.pop("CARTPOLE_PARENT_PID", None)
    plain = subprocess.Popen(["sleep", "60"], env=env)
    marked = []
    try:
        os.sched_setaffinity(plain.pid, {allowed[0]})
        got, expected, others = _auto_and_what_it_should_be(allowed, {}, {plain.pid})
        assert got == expected, f"others pinned: {others}"
        if not others:
            assert got == {allowed[0]}
        for _ in range(3):  # a graph's three nodes on the lowest CPU
            proc = subprocess.Popen(["sleep", "60"], env={**env, "CARTPOLE_PARENT_PID": "1"})
            marked.append(proc)
            os.sched_setaffinity(proc.pid, {allowed[0]})
        ours = {p.pid for p in marked}
        got, expected, others = _auto_and_what_it_should_be(allowed, {allowed[0]: 3}, ours | {plain.pid})
        assert got == expected, f"others pinned: {others}"
        if not others and len(allowed) > 1:
            assert got == {allowed[1]}
    finally:
        for proc in (plain, *marked):
            proc.kill()
            proc.wait()
    got, expected, others = _auto_and_what_it_should_be(allowed, {}, set())
    assert got == expected, f"others pinned: {others}"
    if not others:
        assert got == {allowed[0]}


def test_auto_cpu_above_500_hz_gives_the_graph_every_allowed_cpu(tmp_path):
    """'auto' is one CPU up to 500 Hz and every allowed CPU above (at 1 kHz the three nodes need
    92 % of one CPU: options.auto_cpus); the launcher takes the rate from the params file or a
    -p plant:sensor_rate_hz override."""
    import yaml

    allowed = set(os.sched_getaffinity(0))
    both = allowed if len(allowed) > 1 else {min(allowed)}
    # up to 500 Hz: one CPU, the lowest allowed unless another graph's nodes are pinned to it (then the
    # documented rule's; test_auto_cpu_avoids_the_cpu_of_another_graphs_nodes)
    for auto in (lambda: parse_cpu_affinity("auto", 500.0), lambda: parse_cpu_affinity("auto"),
                 lambda: Launcher(params=default_params_path(), duration=1.0).options.cpus):
        got, expected, others = _auto_and_what_it_should_be(sorted(allowed), {}, set(), auto)
        assert got == expected, f"others pinned: {others}"
        if not others:
            assert got == {min(allowed)}
    assert parse_cpu_affinity("auto", 1000.0) == both
    assert parse_cpu_affinity("0", 1000.0) == {0}  # a list given is a list kept
    doc = yaml.safe_load(default_params_path().read_text())
    doc["plant_node"]["ros__parameters"]["sensor_rate_hz"] = 1000.0
    fast = tmp_path / "fast.yaml"
    fast.write_text(yaml.safe_dump(doc))
    assert Launcher(params=fast, duration=1.0).options.cpus == both
    assert Launcher(params=default_params_path(), duration=1.0,
                    node_params={"plant": {"sensor_rate_hz": 1000.0}}).options.cpus == both


def test_node_command_line(tmp_path):
    launcher = Launcher(lockstep=True, duration=5, node_params={"plant": {"initial_state": [0.0, 0.05, 0.0, 0.0], "noise_seed": 3}})
    params = str(default_params_path().resolve())
    plant = launcher.node_argv("plant")
    assert plant[:6] == [sys.executable, "-m", "cartpole_ros.ros.nodes.plant_node", "--ros-args", "--params-file", params]
    assert plant[6:] == ["-p", "lockstep:=true", "-p", "duration_s:=5.0",
                         "-p", "initial_state:=[0.0,0.05,0.0,0.0]", "-p", "noise_seed:=3"]
    ctl = launcher.node_argv("controller")
    assert ctl[2] == "cartpole_ros.ros.nodes.controller_node"
    assert ctl[6:] == ["-p", "lockstep:=true"]
    assert Launcher().node_argv("observer")[6:] == []


def test_parsers():
    assert parse_nodes(None) == ("plant", "observer", "controller")
    assert parse_nodes("controller,plant") == ("plant", "controller")
    assert parse_nodes("observer_node") == ("observer",)
    with pytest.raises(CartpoleError, match="unknown node 'driver'"):
        parse_nodes("plant,driver")
    assert parse_reference_step("0.5@3") == ReferenceStep(0.5, 3.0)
    assert parse_reference_step("-0.25@0") == ReferenceStep(-0.25, 0.0)
    for bad in ("0.5", "a@3", "0.5@-1", "nan@1"):
        with pytest.raises(CartpoleError):
            parse_reference_step(bad)
    assert parse_cpu_affinity(None) is None and parse_cpu_affinity("none") is None
    assert parse_cpu_affinity("0") == {0}
    got, expected, others = _auto_and_what_it_should_be(sorted(os.sched_getaffinity(0)), {}, set())
    assert got == expected, f"others pinned: {others}"  # another graph's nodes beside the suite: the rule's CPU
    if not others:
        assert got == {min(os.sched_getaffinity(0))}
    with pytest.raises(CartpoleError):
        parse_cpu_affinity("999")
    with pytest.raises(CartpoleError):
        parse_cpu_affinity("1-0")
    assert format_param(True) == "true"
    assert format_param([0, 0.5]) == "[0,0.5]"
    assert format_param(float("nan")) == ".nan"


def test_bad_params_refused_before_anything_starts(tmp_path):
    with pytest.raises(CartpoleError, match="not found"):
        Launcher(params=tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant_node: [unclosed\n")
    with pytest.raises(CartpoleError, match="malformed YAML"):
        check_params_file(bad)
    bad.write_text("plant_node:\n  ros__parameters:\n    sensor_rate_hz: 500.0\n")
    with pytest.raises(CartpoleError, match="no parameters for observer_node"):
        check_params_file(bad)
    assert check_params_file(bad, ["plant"]) == bad.resolve()  # a subset needs only its sections
    # Gains the nodes would refuse are refused here too: an unstable K.
    text = default_params_path().read_text().replace("K: [-3.8", "K: [3.8")
    bad.write_text(text)
    with pytest.raises(CartpoleError, match="unstable"):
        check_params_file(bad)


def test_cli_bad_params_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just\n- a list\n")
    proc = subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", "launch", "--params", str(bad), "--duration", "1"],
                          capture_output=True, text=True, cwd=REPO, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "bad.yaml" in proc.stderr and "launch: error" in proc.stderr


# --------------------------------------------------------------------------- issue 9: the supervisor's parts


def test_console_that_does_not_read_never_blocks_and_counts(tmp_path):
    """A pipe nobody reads as the console: putting lines never blocks, the overflow is counted,
    the log file has every line."""
    from cartpole_ros.orchestration.launch.output import Console, RunLogs

    r, w = os.pipe()
    stream = os.fdopen(w, "w")
    logs = RunLogs(Console(stream, capacity=100), tmp_path)
    t = time.monotonic()
    for i in range(20000):  # ~1 MB: far beyond the 64 KiB pipe and the queue
        logs.line("plant_node", f"line {i} " + "x" * 40)
    put_s = time.monotonic() - t
    assert logs.console.total_dropped > 10000
    logs.console.close(timeout=0.2)
    logs.close()
    lines = (tmp_path / "plant_node.log").read_text().splitlines()
    assert len(lines) == 20000 and lines[-1].startswith("line 19999 ")
    os.close(r)
    stream_closed = True
    try:
        stream.close()
    except OSError:
        stream_closed = False
    print(f"20000 lines offered in {put_s:.3f} s, {logs.console.total_dropped} not shown; closed {stream_closed}")


def test_console_says_how_many_lines_it_lost_when_it_moves_again(tmp_path):
    from cartpole_ros.orchestration.launch.output import Console

    r, w = os.pipe()
    stream = os.fdopen(w, "w")
    console = Console(stream, capacity=50)
    for i in range(5000):
        console.put("plant_node", f"[plant_node] {i} " + "y" * 60)
    got = b""
    os.set_blocking(r, False)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and b"lines not shown" not in got:
        try:
            got += os.read(r, 65536)
        except BlockingIOError:
            time.sleep(0.01)
        console.put("plant_node", "[plant_node] later")
    console.close(timeout=1.0)
    assert b"lines not shown: the console did not keep up" in got
    os.close(r)


def test_repeated_warnings_are_counted_per_interval():
    from cartpole_ros.ros.nodes.common import RepeatedWarnings

    warnings = RepeatedWarnings(max_interval_s=30.0)
    said = [(i / 1000, line) for i in range(60_000) if (line := warnings.note("gap", "1 missing", i / 1000, 1.0))]
    assert said[0] == (0.0, "1 missing")
    assert said[1] == (1.0, "1 missing (1000 times in the last 1 s, 1001 in all)")
    assert len(said) <= 8  # one a second would be 60
    counted = sum(int(line.split("(")[1].split(" times")[0]) for _t, line in said[1:])
    rest = warnings.pending(60.0)
    assert counted + 1 + int(rest[0].split("(")[1].split(" times")[0]) == 60_000  # nothing lost
    # after a quiet spell the interval starts again from the period
    assert warnings.note("gap", "1 missing", 200.0, 1.0) is not None


def test_plant_namespace_and_respawn_options(tmp_path):
    from cartpole_ros.orchestration.launch.options import LaunchError, parse_namespace, parse_plant, parse_respawn

    launcher = Launcher(plant="serial:/dev/ttyACM0,115200", namespace="rig2", respawn="observer,controller")
    plant = launcher.node_argv("plant")
    assert plant[plant.index("-p") + 1] == "rig_backend:=serial:/dev/ttyACM0,115200"
    assert plant[-2:] == ["-r", "__ns:=/rig2"] and launcher.node_argv("observer")[-2:] == ["-r", "__ns:=/rig2"]
    assert launcher.resolve("/cartpole/joint_states") == "/rig2/cartpole/joint_states"
    assert launcher.resolve("/clock") == "/clock"
    assert launcher.options.respawn == ("observer", "controller")
    assert parse_respawn("") == ("plant", "observer", "controller") and parse_respawn(None) == ()
    driver = tmp_path / "my_driver"
    driver.write_text("#!/bin/sh\nexit 0\n")
    driver.chmod(0o755)
    launcher = Launcher(plant=f"exec:{driver}")
    argv = launcher.node_argv("plant")
    assert argv[:2] == [str(driver), "--ros-args"] and launcher.process_name("plant") == "my_driver"
    for bad, why in (("serial:", "expected sim"), (f"exec:{tmp_path}/none", "no such file"),
                     ("serial:/dev/x,fast", "baud rate"), ("usb", "expected sim")):
        with pytest.raises(LaunchError, match=why):
            parse_plant(bad)
    with pytest.raises(LaunchError, match="not a ROS namespace"):
        parse_namespace("2rig")
    with pytest.raises(CartpoleError, match="unknown node 'recorder'"):
        Launcher(respawn="recorder")


def test_second_graph_check_asks_the_launched_nodes_topics_on_the_launch_domain(monkeypatch):
    """The check for a rig graph already running: only the topics the nodes started here publish
    (`--nodes observer,controller` beside the rig computer's plant is fine), on the domain of the
    launch's env (not this process's), and the refusal line names that domain."""
    from cartpole_ros.ros import graph_check
    from cartpole_ros.orchestration.launch.options import LaunchError

    asked = []

    def fake_existing(namespace="/", topic_names=graph_check.OWNED_TOPICS, wait_s=0.0, domain_id=None):
        asked.append((namespace, tuple(topic_names), domain_id))
        # The graph already there: a plant (whatever was asked, the fake answers for the topics asked).
        pubs = {"/cartpole/joint_states": ["/plant_node"], "/cartpole/true_state": ["/plant_node"]}
        return {t: p for t, p in pubs.items() if t in topic_names}

    monkeypatch.setattr(graph_check, "existing_publishers", fake_existing)
    monkeypatch.setenv("ROS_DOMAIN_ID", "3")
    env = dict(os.environ, ROS_DOMAIN_ID="42")
    with pytest.raises(LaunchError) as refused:
        Launcher(nodes="plant,observer,controller", env=env, output=io.StringIO()).start()
    assert "on ROS_DOMAIN_ID 42: /cartpole/joint_states is published by /plant_node" in str(refused.value)
    assert asked[-1][2] == 42 and "/cartpole/joint_states" in asked[-1][1]
    # Observer and controller only: their own topics asked, nothing found -> no refusal (the
    # launch goes on; stopped at once).
    launcher = Launcher(nodes="observer,controller", env=env, output=io.StringIO())
    launcher.request_stop("test")
    launcher.options.graph_check = True
    launcher._refuse_second_graph()
    assert set(asked[-1][1]) == {"/cartpole/state_estimate", "/cartpole/voltage_cmd"} and asked[-1][2] == 42


def test_recorder_is_not_essential(standin):
    """A non-essential process dies: one line, the loop keeps running to --duration, exit 1."""
    from cartpole_ros.orchestration.launch import ExtraProcess

    out = io.StringIO()
    launcher = Launcher(nodes=["plant"], commands={"plant": standin("plant")}, duration=1.5, output=out, grace=1.0,
                        extra=[ExtraProcess("viewer", [sys.executable, "-c", "import sys; print('bye'); sys.exit(4)"],
                                            essential=False)])
    assert launcher.run() == 1
    text = out.getvalue()
    assert "[launch] viewer exited with status 4 (bye): no more viewer; the loop keeps running" in text
    assert "[launch] duration 1.5 s reached: stopping the nodes" in text
    assert "[plant_node] bye plant" in text
    assert launcher.failed == "run incomplete: viewer exited with status 4"


def test_children_die_with_the_launcher(standin, tmp_path):
    """kill -9 of a launcher process: the kernel's parent-death signal ends its children."""
    script = tmp_path / "run_launcher.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        from cartpole_ros.orchestration.launch import Launcher
        cmds = {{n: {standin('X')!r}[:-2] + [n, "ok"] for n in ("plant", "observer", "controller")}}
        sys.exit(Launcher(commands=cmds, grace=2.0, log_dir=False).run())
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO, start_new_session=True)
    pids = []
    try:
        deadline = time.monotonic() + 20
        while len(pids) < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if "out " in line and " pid " in line:
                pids.append(int(line.split()[-1]))
        assert len(pids) == 3
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 5
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not any(_alive(p) for p in pids)
    finally:
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_recover_in_place_when_there_is_no_room_for_a_copy(tmp_path, monkeypatch):
    """A truncated MCAP bag (a recorder that met a full disk) is ended in place when a copy does
    not fit: readable with rosbags afterwards, nothing else left in the directory."""
    from rosbags.rosbag2 import Reader

    from cartpole_ros.orchestration.bag import recover as recover_mod
    from cartpole_ros.orchestration.bag.format import jazzy_typestore
    from cartpole_ros.orchestration.bag.writer import checkpoint, open_writer

    store = jazzy_typestore()
    bag = tmp_path / "bag"
    writer = open_writer(bag, "mcap", "test")
    Float64 = store.types["std_msgs/msg/Float64"]
    conn = writer.add_connection("/cartpole/reference", "std_msgs/msg/Float64", typestore=store)
    for i in range(300):
        writer.write(conn, 1000 + i, store.serialize_cdr(Float64(data=float(i)), "std_msgs/msg/Float64"))
        if i % 100 == 99:
            checkpoint(writer)
    checkpoint(writer)
    mcap = next(bag.glob("*.mcap"))
    writer.storage.bio.write(b"\x06" + (5000).to_bytes(8, "little") + b"partial")  # an unfinished chunk
    writer.storage.bio.flush()
    writer.abort()
    monkeypatch.setattr(recover_mod, "_free_bytes", lambda _p: 10)  # "the disk is full"
    result = recover_mod.recover(bag)
    assert "ended in place" in result.note and result.counts == {"/cartpole/reference": 300}
    assert sorted(p.name for p in bag.iterdir()) == sorted([mcap.name, "metadata.yaml"])
    with Reader(bag) as reader:
        values = [store.deserialize_cdr(raw, c.msgtype).data for c, _t, raw in reader.messages()]
    assert values == [float(i) for i in range(300)]
    # The file was ended but metadata.yaml did not fit ("free some space and run --recover again"):
    # the next call, still without room for a copy, writes metadata.yaml and cuts nothing more.
    (bag / "metadata.yaml").unlink()
    size = mcap.stat().st_size
    again = recover_mod.recover(bag)
    assert "already complete" in again.note and again.counts == {"/cartpole/reference": 300}, again.note
    assert mcap.stat().st_size == size
    assert sorted(p.name for p in bag.iterdir()) == sorted([mcap.name, "metadata.yaml"])
    with Reader(bag) as reader:
        assert [store.deserialize_cdr(raw, c.msgtype).data for c, _t, raw in reader.messages()] == values


def test_standby_takes_over_at_fifo_1_when_its_node_will_be_real_time(tmp_path):
    """A standby told to go makes its node at SCHED_FIFO 1 (every thread, checked from /proc by the
    kernel's own answer), only when the node will be real time at rt_priority > 1 anyway."""
    from cartpole_ros.orchestration.launch.processes import raise_to_fifo

    child = subprocess.Popen([sys.executable, "-c", "import threading, time\n"
                              "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
                              "print('up', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "up"
        problem = raise_to_fifo(child.pid, 1)
        if problem is not None:
            pytest.skip(f"SCHED_FIFO not permitted here: {problem}")
        tids = [t.id for t in psutil.Process(child.pid).threads()]
        assert len(tids) >= 2
        assert all(os.sched_getscheduler(t) == os.SCHED_FIFO and os.sched_getparam(t).sched_priority == 1
                   for t in tids)
    finally:
        child.kill()
        child.wait()
    assert Launcher(respawn="controller")._startup_priority("controller") is True
    assert Launcher(respawn="controller", lockstep=True)._startup_priority("controller") is False
    assert Launcher(respawn="controller", node_params={"controller": {"rt_priority": 0}}
                    )._startup_priority("controller") is False
    assert Launcher(respawn="controller", env={**os.environ, "CARTPOLE_RT_PRIORITY": "0"}
                    )._startup_priority("controller") is False


class _LockstepClient:
    """Stands in for the launcher's graph client in a lockstep run: /clock is at the last sample
    (t = duration) from the start; the loop's answer to it comes ``answer_after_s`` later (None:
    never)."""

    def __init__(self, answer_after_s):
        self.answer_after_s = answer_after_s
        self.t0, self.error, self.clock_t = 0.0, None, None
        self.answered_at = None

    def start(self):
        self.started = time.monotonic()

    def stop(self):
        pass

    def sim_elapsed(self):
        self.clock_t = 1.0
        return 1.0

    def last_sample_answered(self):
        if self.answer_after_s is None or time.monotonic() - self.started < self.answer_after_s:
            return False
        if self.answered_at is None:
            self.answered_at = time.monotonic()
        return True

    def summary(self):
        return None


@pytest.mark.parametrize("answer_after_s", [1.5, None])
def test_lockstep_stops_only_once_the_last_sample_is_answered(standin, monkeypatch, answer_after_s):
    """Lockstep: /clock at t = duration is not the end: the launcher stops the nodes when the loop
    has answered that last sample (the Monte-Carlo graph path needs an estimate and a command for
    every sample), and after LAST_ANSWER_WAIT_S at most (one line says so)."""
    from cartpole_ros.orchestration.launch import client, supervise

    fake = _LockstepClient(answer_after_s)
    monkeypatch.setattr(client, "GraphClient", lambda *a, **k: fake)
    monkeypatch.setattr(supervise, "LAST_ANSWER_WAIT_S", 2.0)  # the answer at 1.5 s comes 0.5 s into it
    launcher, out = _launcher(standin, {"plant": "ok", "observer": "ok", "controller": "ok"},
                              duration=1.0, lockstep=True)
    assert launcher.client is None
    t = time.monotonic()
    status = launcher.run()
    text = out.getvalue()
    stopped = text.index("duration 1 s reached: stopping the nodes")
    if answer_after_s is not None:
        assert status == 0, text
        assert fake.answered_at is not None and fake.answered_at - fake.started >= answer_after_s
        assert "did not answer" not in text
    else:
        assert "[launch] the loop did not answer the last sample within 2 s" in text[:stopped], text
        assert time.monotonic() - t >= 2.0
    assert text.count("did not answer the last sample") <= 1


def test_graph_client_knows_when_the_last_sample_is_answered():
    """A command answers the sample of the same stamp: /clock at 2.5 s is answered by a command
    stamped 2.5 s, not by the one of 2.498 s."""
    from sensor_msgs.msg import JointState

    from cartpole_ros.orchestration.launch.client import GraphClient

    c = GraphClient({}, lockstep=True)
    assert not c.last_sample_answered()
    c.clock_t = 2.5
    for sec, nanosec, answered in ((2, 498_000_000, False), (2, 500_000_000, True)):
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.effort = [1.0]
        c._on_cmd(msg)
        assert c.last_sample_answered() is answered
