"""Recording the real graph (issue 4), checked from outside.

1. Regression (a recorder beside `cartpole launch` got 0 messages): the cause was
   a recorder on other discovery settings than the launched graph -- `cartpole
   launch` defaults ROS_AUTOMATIC_DISCOVERY_RANGE to LOCALHOST, `cartpole record`
   did not, and a recorder on another ROS_DOMAIN_ID than the graph wrote an empty
   bag without a word.  Now the recorder (and the player) apply the same default,
   name the domain and range on start-up, and warn when no publisher is found.
   Tested: `cartpole record` beside a real `cartpole launch` records every loop
   topic; a recorder on an empty domain warns (after 5 s and at the end).
2. `cartpole launch --duration D --record DIR` in real time, watched by an
   independent subscriber (plain rclpy in its own process: this file run as a
   script, no cartpole_ros import); the bag is read with the independent MCAP
   readers (`mcap` + `mcap_ros2`, not rosbags, not the project's code): every
   message the subscriber saw, per topic, finite values; `cartpole analyze --json`
   has the metric keys; `cartpole play DIR` watched from outside (the plant gone)
   delivers the bag from the first message received on, >= 98 % of its
   /cartpole/joint_states.

Both observe one launch (issue 24: tests that only observe a running graph share it): the
free-standing recorder and the outside subscriber are started before `cartpole launch
--duration D --summary --record DIR`, the recorder on an empty domain beside them.  `make
test`: D = 6 s (~3000 messages a loop topic, > 1000 seen from outside); `make soak`: D = 15 s
(~7500, > 5000 seen), and the replay of the bag (`cartpole play DIR`) to the same subscriber
(the player's rule is checked in `make test` by test_bag_play.py).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

LOOP_TOPICS = ("/cartpole/joint_states", "/cartpole/true_state", "/cartpole/state_estimate",
               "/cartpole/voltage_cmd")


# --------------------------------------------------------------------------- the outside watcher
def watch_main(argv: list[str]) -> int:
    """``python test/test_record_graph.py --watch OUT.json [TOPIC ...]``: count until SIGINT.

    Plain rclpy and standard messages only.  Prints ``ready`` once subscribed;
    writes {"counts": {topic: n}, "nonfinite": {topic: n}, "stamps": [header stamps (ns) of the first
    topic's messages, in the order received]} to OUT.json on SIGUSR1
    (a snapshot; it goes on) and on SIGINT (then exits), each once the watched topics
    have no publisher left and nothing more is queued (no fixed wait for messages in flight).
    """
    out = Path(argv[0])
    topics = argv[1:] or list(LOOP_TOPICS)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState

    stop = {"flag": False, "snapshot": False, "now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=stop["flag"], flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True, now=True))
    signal.signal(signal.SIGUSR1, lambda *_: stop.update(snapshot=True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"outside_watcher_{os.getpid()}")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    counts = {t: 0 for t in topics}
    nonfinite = {t: 0 for t in topics}
    stamps: list[int] = []  # header stamps of the first topic's messages, in the order received

    def write() -> None:
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps({"counts": counts, "nonfinite": nonfinite, "stamps": stamps}))
        os.replace(tmp, out)

    def callback(topic):
        def on_msg(msg):
            counts[topic] += 1
            if topic == topics[0]:
                stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            values = list(msg.position) + list(msg.velocity) + list(msg.effort)
            if not values or not all(math.isfinite(v) for v in values):
                nonfinite[topic] += 1
        return on_msg

    subs = [node.create_subscription(JointState, t, callback(t), qos) for t in topics]
    try:
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    except ImportError:  # pragma: no cover
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
    executor.add_node(node)
    def drained() -> bool:
        """A spin took nothing more and the publishers are gone (their last messages were sent before)."""
        before = dict(counts)
        executor.spin_once(timeout_sec=0.05)
        return counts == before and not any(sub.get_publisher_count() for sub in subs)

    print("ready", flush=True)
    while not stop["flag"]:
        executor.spin_once(timeout_sec=0.05)
        if stop["snapshot"] and drained():
            stop["snapshot"] = False
            write()
    while not drained() and not stop["now"]:  # a second SIGINT: write what there is
        pass
    write()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "--watch":
    sys.exit(watch_main(sys.argv[2:]))


# --------------------------------------------------------------------------- the tests
import pytest  # noqa: E402

from rosgraph import REPO, PYTHON, processes, ros_env, start, stop, unique_domain_id, wait_until  # noqa: E402

pytestmark = pytest.mark.slow
CARTPOLE = [PYTHON, "-m", "cartpole_ros.cli.main"]


def _why(out: str) -> str:
    """A failed launch: the [launch] lines and every line of a node that exited badly."""
    lines = out.splitlines()
    bad = {ln.split("[launch] ", 1)[1].split()[0] for ln in lines if "[launch]" in ln and "exited with status" in ln}
    keep = [ln for ln in lines if ln.startswith("[launch]") or any(ln.startswith(f"[{b}]") for b in bad)]
    return "\n".join(keep[-200:])


def _watcher(env, out: Path, *topics: str) -> subprocess.Popen:
    proc = start([PYTHON, str(Path(__file__).resolve()), "--watch", str(out), *topics], env)
    line = proc.stdout.readline()
    assert line.strip() == "ready", f"watcher did not start: {line!r}"
    return proc


def _end_watcher(proc: subprocess.Popen, out: Path) -> dict:
    """SIGINT: the watcher writes once the publishers are gone and its queue is drained."""
    stop(proc, grace=30.0)
    assert out.is_file(), f"watcher wrote no result ({proc.returncode})"
    return json.loads(out.read_text())


def _snapshot(proc: subprocess.Popen, out: Path) -> dict:
    """The watcher's counts once the publishers are gone and its queue is drained."""
    out.unlink(missing_ok=True)
    os.kill(proc.pid, signal.SIGUSR1)
    wait_until(out.is_file, 30.0, what="the watcher's snapshot (publishers gone, queue drained)")
    return json.loads(out.read_text())


def _mcap_read(bagdir: Path) -> tuple[dict[str, int], dict[str, int]]:
    """Per-topic counts and non-finite counts with the independent MCAP readers."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(bagdir.glob("*.mcap"))
    assert len(files) == 1, files
    counts: dict[str, int] = {}
    nonfinite: dict[str, int] = {}
    with files[0].open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic in LOOP_TOPICS:
                values = list(msg.position) + list(msg.velocity) + list(msg.effort)
                if not values or not all(math.isfinite(v) for v in values):
                    nonfinite[topic] = nonfinite.get(topic, 0) + 1
            elif topic == "/cartpole/reference" and not math.isfinite(msg.data):
                nonfinite[topic] = nonfinite.get(topic, 0) + 1
    return counts, nonfinite


def _mcap_stamps(bagdir: Path, topic: str) -> list[int]:
    """The header stamps (ns) of ``topic``'s messages in the bag, in the file's order (the MCAP readers)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (file,) = sorted(bagdir.glob("*.mcap"))
    with file.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[topic])]


def test_ros_environment_defaults_to_localhost() -> None:
    from cartpole_ros.orchestration.bag.common import ros_environment

    env: dict[str, str] = {}
    assert ros_environment(env) == "ROS_DOMAIN_ID=0 (unset), discovery LOCALHOST"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    env = {"ROS_DOMAIN_ID": "57", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert ros_environment(env) == "ROS_DOMAIN_ID=57, discovery LOCALHOST"


# Seconds of the shared launch: `make test` 6 s, the soak 15 s.  6 s is the least the free-standing
# recorder needs: a topic such a recorder finds later loses its start (docs/bags.md), and discovery of a
# new process takes up to 2.5 s plus the 0.5 s rescan; with 4 s a CI run's state_estimate joined 2.55 s
# late and had 952 of the 1000 asked for (joint_states 2225).
LAUNCH_S = [pytest.param(6.0, id="6s"), pytest.param(15.0, id="15s", marks=pytest.mark.soak)]
# Messages the outside subscriber must have seen on each loop topic (the check that the bag holds all it saw
# means something with thousands).  It finds the loop's topics by discovery, so it misses the start: the
# 15 s run asks > 5000 of ~7500 (up to 5 s missed), as before; the 6 s run > 1000 of ~3000, as the
# free-standing recorder is asked (up to 4 s missed: beside other developers' graphs and CPU-bound
# processes, load average 11-17, one run's subscriber saw 1884 of the bag's 2989 joint states).
MIN_SEEN = {6.0: 1000, 15.0: 5000}


def _shm_maps(pid: int) -> int | None:
    """Fast DDS shared-memory segments (``/dev/shm/fastrtps_*``) mapped by process ``pid``; None if gone."""
    try:
        with open(f"/proc/{pid}/maps") as f:
            return sum(1 for line in f if "/dev/shm/fastrtps_" in line)
    except OSError:
        return None


def _has_participant(pid: int) -> bool:
    """Process ``pid`` runs Fast DDS threads (``dds.*``, made with its participant)."""
    import psutil

    try:
        for t in psutil.Process(pid).threads():
            with open(f"/proc/{pid}/task/{t.id}/comm") as f:
                if f.read().startswith("dds."):
                    return True
    except (psutil.Error, OSError):
        pass
    return False


def _look_for_shared_memory(launch, rec, shm: dict, duration: float) -> None:
    """Once each process has its participant (Fast DDS threads running), the Fast DDS shared-memory
    segments it has mapped, read from /proc: the launcher (its watcher), its recorder, the plant, and
    the free-standing recorder."""
    import psutil

    deadline = time.monotonic() + 30 + duration
    wanted = {"launcher": launch.pid, "free recorder": rec.pid}
    while time.monotonic() < deadline and launch.poll() is None:
        try:
            for child in psutil.Process(launch.pid).children():
                cmd = child.cmdline()
                if "record" in cmd:
                    wanted.setdefault("launch's recorder", child.pid)
                elif any("plant_node" in a for a in cmd):
                    wanted.setdefault("plant_node", child.pid)
        except psutil.Error:
            pass
        for name, pid in wanted.items():
            if name not in shm and _has_participant(pid):
                shm[name] = _shm_maps(pid)
        if len(shm) == 4:
            return
        time.sleep(0.1)


@pytest.fixture(scope="module", params=LAUNCH_S)
def recorded_launch(request, tmp_path_factory):
    """One real-time ``cartpole launch --duration D --summary --record BAG`` observed from outside, before
    and while it runs: a free-standing ``cartpole record`` on its domain, an outside subscriber (this file
    as a script, kept running for the replay of the soak: ``replayed``), and a ``cartpole record
    --duration 6.5`` on an empty domain.  Yields what each of them said and wrote.

    Load: real time.  Beside other developers' graphs and two CPU-bound processes (load average 5-11)
    the 6 s run recorded 2888-3002 of its ~3000 samples a topic and passed; in one run beside their
    real-time soak runs (load average 5-9) the bag held ~1100 joint states of the 3000 periods and the
    > 1000 asked failed, as the 15 s run's > 5000 would have at that rate."""
    duration = request.param
    tmp_path = tmp_path_factory.mktemp(f"record_{duration:g}s")
    domain, other = unique_domain_id(), unique_domain_id()
    env, env_other = ros_env(domain), ros_env(other)
    free_bag, empty, bag = tmp_path / "free", tmp_path / "empty", tmp_path / "run"
    seen_path = tmp_path / "seen.json"
    r: dict = {"duration": duration, "domain": domain, "other": other, "env": env, "free_bag": free_bag,
               "bag": bag}
    with processes() as procs:
        # one outside watcher for both halves: the run, then the replay
        watcher = _watcher(env, seen_path)
        procs.append(watcher)
        rec = start([*CARTPOLE, "record", "-o", str(free_bag)], env, stderr=subprocess.PIPE)
        procs.append(rec)
        lonely = start([*CARTPOLE, "record", "-o", str(empty), "--duration", "6.5"], env_other,
                       stderr=subprocess.PIPE)
        procs.append(lonely)
        err_lines: list[str] = []
        reader = threading.Thread(target=lambda: err_lines.extend(iter(rec.stderr.readline, "")), daemon=True)
        reader.start()
        # --summary: the duration counts from the loop closing (a slow start does not eat it).
        t0 = time.monotonic()
        launch = start([*CARTPOLE, "launch", "--duration", f"{duration:g}", "--summary", "--record", str(bag)], env)
        procs.append(launch)
        shm: dict = {}
        looker = threading.Thread(target=_look_for_shared_memory, args=(launch, rec, shm, duration), daemon=True)
        looker.start()
        out, _ = launch.communicate(timeout=60 + 2 * duration)
        looker.join(timeout=10)
        r["shm_maps"] = shm
        r["launch_s"] = time.monotonic() - t0
        assert launch.returncode == 0, _why(out)
        r["out"] = out

        def publishers_gone() -> bool:
            """The recorder's own report: every loop topic matched to 0 publishers (all sent)."""
            last = {}
            for line in list(err_lines):
                for t in LOOP_TOPICS:
                    if f"matched {t}: " in line:
                        last[t] = line.split(f"matched {t}: ", 1)[1].split()[0]
            return all(last.get(t) == "0" for t in LOOP_TOPICS)

        wait_until(publishers_gone, 30, what="the recorder to see the loop's publishers gone")
        stop(rec, grace=10.0)  # before any replay: it records the launch only
        reader.join(timeout=10)
        r["rec_returncode"], r["rec_err"] = rec.returncode, "".join(err_lines)
        r["seen"] = _snapshot(watcher, seen_path)
        lonely_out, lonely_err = lonely.communicate(timeout=30)
        r["lonely"] = (lonely.returncode, lonely_out, lonely_err)
        r["procs"], r["watcher"], r["seen_path"] = procs, watcher, seen_path  # for the replay (soak)
        yield r


@pytest.fixture(scope="module")
def replayed(recorded_launch: dict) -> dict:
    """The launch over, ``cartpole play BAG`` watched by the same outside subscriber (then ended)."""
    r = recorded_launch
    t0 = time.monotonic()
    play = start([*CARTPOLE, "play", str(r["bag"])], r["env"])
    r["procs"].append(play)
    play_out, _ = play.communicate(timeout=60 + 2 * r["duration"])
    play_s = time.monotonic() - t0
    assert play.returncode == 0, play_out
    return {"play_out": play_out, "play_s": play_s, "after": _end_watcher(r["watcher"], r["seen_path"])}


def test_project_participants_use_no_shared_memory(recorded_launch: dict) -> None:
    """The launcher's watcher, its recorder and a free-standing `cartpole record` join the graph with
    the nodes' transport (UDP on loopback): no Fast DDS shared-memory segment mapped, so no 333 ms
    port check under their send lock when a CLI participant joins (docs/reliability.md).  With
    rmw's own LOCALHOST set-up (CARTPOLE_DDS_TRANSPORT=rmw) they mapped 3 each, the plant 7."""
    shm = recorded_launch["shm_maps"]
    assert set(shm) == {"launcher", "free recorder", "launch's recorder", "plant_node"}, shm
    assert all(n == 0 for n in shm.values()), shm


def test_record_beside_launch(recorded_launch: dict) -> None:
    """`cartpole record` beside a real `cartpole launch` records every loop topic; a
    recorder on another (empty) domain says so instead of writing an empty bag silently."""
    r = recorded_launch
    rec_err, other = r["rec_err"], r["other"]
    assert r["rec_returncode"] == 0, rec_err
    assert f"on ROS_DOMAIN_ID={r['domain']}, discovery LOCALHOST" in rec_err
    counts, nonfinite = _mcap_read(r["free_bag"])
    # A free-standing recorder finds topics by periodic discovery, and the launcher starts
    # the observer last, so a topic can join up to ~3 s after the loop closes: > 1000 of the
    # ~3000 samples of 6 s asks for the topic to have joined within ~4 s
    # (`cartpole launch --record` is the lossless way: see the next test).
    print(f"\nfree-standing recorder beside a {r['duration']:g} s launch: {counts}")
    assert counts.get("/cartpole/joint_states", 0) > 1000, (counts, rec_err)
    for topic in LOOP_TOPICS:
        assert counts.get(topic, 0) > 1000, (topic, counts, rec_err)
    assert not nonfinite
    # the recorder on the empty domain: a warning naming its domain, and at the end
    returncode, lonely_out, lonely_err = r["lonely"]
    assert returncode == 0, lonely_err
    assert f"no publisher of a recorded topic found after 5 s on ROS_DOMAIN_ID={other}" in lonely_err
    assert "warning: no messages recorded" in lonely_err
    assert "recorded 0 messages" in lonely_out


def test_launch_record_checked_from_outside(recorded_launch: dict) -> None:
    r = recorded_launch
    out, bag, env, seen = r["out"], r["bag"], r["env"], r["seen"]
    launch_s, duration = r["launch_s"], r["duration"]
    counts, nonfinite = _mcap_read(bag)
    assert "plant released" in out
    assert (bag / "metadata.yaml").is_file() and (bag / "params.yaml").is_file()
    assert f"[launch] bag {bag} closed (mcap)" in out

    report = {t: (counts.get(t, 0), seen["counts"][t]) for t in LOOP_TOPICS}
    print(f"launch --duration {duration:g} --record: {launch_s:.1f} s wall; bag vs outside subscriber: {report}")
    # docs/bags.md: the bag holds every message the subscriber saw, and the recorder's own count
    # is what its file holds (a message counted but not written, or dropped, turns this red)
    rows = (line.split() for line in out.splitlines() if line.startswith("[recorder]"))
    said = {row[1]: int(row[2]) for row in rows if len(row) == 3 and row[1] in LOOP_TOPICS}
    for topic, (in_bag, outside) in report.items():
        assert outside > MIN_SEEN[duration], (topic, report)  # D s at 500 Hz: ~3000 (6 s), ~7500 (15 s)
        assert in_bag >= outside, (topic, report)
        assert said.get(topic) == in_bag, (topic, said, report)
    assert not nonfinite and not any(seen["nonfinite"].values()), (nonfinite, seen["nonfinite"])

    res = subprocess.run([*CARTPOLE, "analyze", str(bag), "--json"], env=env, cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    metrics = json.loads(res.stdout)
    for key in ("settling_time_s", "overshoot_pct", "steady_state_error_m", "max_abs_theta_rad",
                "max_abs_voltage_v"):
        assert key in metrics, key
    assert metrics["params"].endswith("params.yaml")
    assert 0 < metrics["max_abs_theta_rad"] < 0.1 and 0 < metrics["max_abs_voltage_v"] <= 12.0


@pytest.mark.soak
def test_play_of_the_recorded_bag_checked_from_outside(recorded_launch: dict, replayed: dict) -> None:
    """`cartpole play` of the launch's bag, the plant gone, to the same outside subscriber: the bag from the
    first message received on.  Soak tier (issue 24): the player's rule (every message from the first
    received on, in order; the start may be lost to discovery) is checked in `make test` by
    test_bag_play.py on a synthetic bag; this replays a real recording, 500 Hz on six topics."""
    r = recorded_launch
    bag, seen = r["bag"], r["seen"]
    after, play_out, play_s = replayed["after"], replayed["play_out"], replayed["play_s"]
    counts, _nonfinite = _mcap_read(bag)
    topic = "/cartpole/joint_states"
    got, recorded = after["counts"][topic] - seen["counts"][topic], counts[topic]
    # What the player delivered, in order, against the bag: docs/bags.md says the first messages can
    # still be lost to discovery (the player cannot see when the subscriber's reader has matched its
    # writer) and that nothing after the first message the subscriber gets is ever lost (reliable).
    bag_stamps, played = _mcap_stamps(bag, topic), after["stamps"][len(seen["stamps"]):]
    assert len(bag_stamps) == recorded and len(played) == got and played, (len(bag_stamps), got, recorded)
    lost_first = bag_stamps.index(played[0]) if played[0] in bag_stamps else None
    print(f"cartpole play ({play_s:.1f} s wall): outside subscriber got {got} of {recorded} joint_states "
          f"({100 * got / recorded:.2f} %; the first {lost_first} not received)")
    assert lost_first is not None and played == bag_stamps[lost_first:], (lost_first, got, recorded, play_out)
    # the start lost to discovery: docs/bags.md asks >= 98 % delivered (README's one run: 7624 of 7624)
    assert got >= 0.98 * recorded, (got, recorded, play_out)


# --------------------------------------------------------------------------- --record plumbing (no ROS)
def test_launch_record_plumbing(tmp_path: Path) -> None:
    """What `--record` passes to the nodes and writes to DIR/params.yaml."""
    import yaml

    from cartpole_ros.orchestration.bag.analysis import initial_reference
    from cartpole_ros.core.gains import load_gains
    from cartpole_ros.orchestration.launch import Launcher

    launcher = Launcher(record=tmp_path / "bag", lockstep=True, duration=3.0,
                        node_params={"controller": {"reference": 1.0, "Nbar": 1.0},
                                     "plant": {"initial_state": [0.0, 0.0, 0.0, 0.0]}},
                        remaps={"controller": {"/cartpole/state_estimate": "/cartpole/true_state"}})
    plant = launcher.node_argv("plant")
    assert "paused:=true" in plant and "duration_s:=3.0" in plant
    for topic in ("/cartpole/joint_states", "/cartpole/true_state", "/cartpole/applied_voltage", "/clock"):
        assert f"qos_overrides.{topic}.publisher.depth:=2000" in plant
    ctl = launcher.node_argv("controller")
    assert "qos_overrides./cartpole/voltage_cmd.publisher.depth:=2000" in ctl
    assert ctl[ctl.index("-r") + 1] == "/cartpole/state_estimate:=/cartpole/true_state"
    launcher._record_ready = tmp_path / "ready.json"
    rec = launcher.recorder_argv()
    assert rec[rec.index("--ready-when") + 1] == "matched"
    assert set(rec[rec.index("--wait-for") + 1].split(",")) == {*LOOP_TOPICS, "/cartpole/applied_voltage", "/clock"}

    params = launcher.write_params(tmp_path / "params.yaml")
    doc = yaml.safe_load(params.read_text())
    assert list(doc)[-1] == "/**"  # node sections first, as config/gains.yaml
    ctl_p, plant_p = doc["controller_node"]["ros__parameters"], doc["plant_node"]["ros__parameters"]
    assert ctl_p["reference"] == 1.0 and ctl_p["Nbar"] == 1.0 and ctl_p["lockstep"] is True
    assert plant_p["initial_state"] == [0.0, 0.0, 0.0, 0.0] and plant_p["duration_s"] == 3.0
    assert "paused" not in plant_p and "qos_overrides" not in plant_p  # recording plumbing stays out
    assert "topic remaps" in params.read_text()
    assert params.read_text().splitlines()[1] == "# gains.yaml"  # the name only, no machine path
    assert load_gains(params)["Nbar"] == 1.0 and initial_reference(params) == 1.0


@pytest.mark.parametrize("how", ["main", pytest.param("process", marks=pytest.mark.soak)])
def test_launch_record_refusals(tmp_path: Path, monkeypatch, how: str) -> None:
    """Refused before anything starts: through the CLI's own main() in this process (`make test`), as
    a process (the soak)."""
    from test_analysis_support import main_result

    (tmp_path / "exists").mkdir()
    for args, expect in (
        (["--record", str(tmp_path / "exists")], "already exists"),
        (["--record", str(tmp_path / "no" / "bag")], "parent directory"),
        (["--record", str(tmp_path / "bag"), "--nodes", "observer,controller"], "needs the plant"),
        (["--remap", "controller:state_estimate"], "NODE:FROM:=TO"),
    ):
        env = ros_env(unique_domain_id())
        if how == "main":  # were anything started after all, on a domain of its own
            for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
                monkeypatch.setenv(key, env[key])
            res = main_result("launch", "--duration", "1", *args)
        else:
            res = subprocess.run([*CARTPOLE, "launch", "--duration", "1", *args], cwd=REPO, capture_output=True,
                                 text=True, timeout=60, env=env)
        assert res.returncode == 2 and expect in res.stderr and "Traceback" not in res.stderr, (args, res.stderr)
    assert not (tmp_path / "bag").exists() and list((tmp_path / "exists").iterdir()) == []
