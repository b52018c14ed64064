"""The view's functional core, checked against independent sources: the URDF with a real URDF
parser (urdf_parser_py, the ROS parser's Python port) against the rig file read as plain YAML;
the scene's geometry against the model's convention x_bob = x + l sin(theta); the shipped layout;
the progress line; one-line errors of `cartpole view` / `cartpole animate`."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys

import pytest
import yaml

from rosgraph import REPO

from cartpole_ros.core.rig import load_rig
from cartpole_ros.tools.view import scene
from cartpole_ros.ros.urdf import urdf_from_rig

RIG_FILE = REPO / "config" / "rig.yaml"
URDF_FILE = REPO / "urdf" / "cartpole.urdf"


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120, env=env)


# --------------------------------------------------------------------------- URDF

def test_shipped_urdf_is_generated_from_the_rig_file():
    assert URDF_FILE.read_text() == urdf_from_rig(load_rig(RIG_FILE))


def test_urdf_parses_and_matches_the_rig_file():
    from urdf_parser_py.urdf import URDF

    rig = yaml.safe_load(RIG_FILE.read_text())  # the rig file itself, not our loader
    robot = URDF.from_xml_string(URDF_FILE.read_bytes())
    joints = {j.name: j for j in robot.joints}
    links = {link.name: link for link in robot.links}
    assert set(joints) == {"cart", "pendulum"}  # the joint names of /cartpole/joint_states
    assert robot.get_root() == "rail"

    cart = joints["cart"]
    assert cart.type == "prismatic" and (cart.parent, cart.child) == ("rail", "cart_link")
    assert list(cart.axis) == [1.0, 0.0, 0.0]
    assert (cart.limit.lower, cart.limit.upper) == (-rig["rail_half_length"], rig["rail_half_length"])

    pend = joints["pendulum"]
    assert pend.type == "revolute" and (pend.parent, pend.child) == ("cart_link", "pendulum_link")
    assert list(pend.axis) == [0.0, 1.0, 0.0]  # theta > 0 leans towards +x

    assert links["cart_link"].inertial.mass == rig["M"]
    bob = links["pendulum_link"].inertial
    assert bob.mass == rig["m"]
    assert bob.origin.xyz == [0.0, 0.0, rig["l"]]  # point mass at the rod's end: length l
    rod = [v.geometry for v in links["pendulum_link"].visuals if type(v.geometry).__name__ == "Cylinder"][0]
    assert rod.length == rig["l"]
    rail = [v.geometry for v in links["rail"].visuals][0]
    assert rail.size[0] > 2 * rig["rail_half_length"]  # the rail spans both end stops

    # Forward kinematics from the parsed URDF at a pose (x, theta): the bob where the model puts it.
    x, theta = 0.3, 0.2
    pivot_z = pend.origin.xyz[2]
    bob_x = x + bob.origin.xyz[2] * math.sin(theta)  # rotation about +y of (0, 0, l)
    bob_z = pivot_z + bob.origin.xyz[2] * math.cos(theta)
    geom = scene.geometry_from_rig(load_rig(RIG_FILE))
    assert scene.bob_position(geom, x, theta) == pytest.approx((bob_x, 0.0, bob_z), abs=1e-12)
    assert bob_x == pytest.approx(x + rig["l"] * math.sin(theta))  # model.py: x_theta = x + l sin(theta)


# --------------------------------------------------------------------------- scene

@pytest.mark.parametrize("theta", [0.0, 0.02, -0.3, 1.5, -3.0])
def test_scene_quaternion_round_trip(theta):
    q = scene.pendulum_quaternion(theta)
    assert math.isclose(math.hypot(*q), 1.0)
    assert scene.theta_from_quaternion(q) == pytest.approx(theta, abs=1e-12)


def _decode_with_protobufjs(messages):
    """Foxglove messages -> dicts, decoded by protobufjs from their own schema (test/js)."""
    import base64
    import shutil

    node = shutil.which("node")
    assert node and (REPO / "test" / "js" / "node_modules" / "protobufjs").is_dir(), "run `make setup` (npm ci)"
    schema = type(messages[0]).get_schema()
    payload = {"schemaName": schema.name, "schema": base64.b64encode(schema.data).decode(),
               "messages": [base64.b64encode(m.encode()).decode() for m in messages]}
    done = subprocess.run([node, "decode_protobuf.mjs"], cwd=REPO / "test" / "js", input=json.dumps(payload),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_scene_update_carries_x_and_theta():
    geom = scene.geometry_from_rig(load_rig(RIG_FILE))
    (msg, tf) = _decode_with_protobufjs([scene.scene_update(geom, 1_500_000_000, 0.25, 0.1, 0.5)]) + \
        _decode_with_protobufjs([scene.frame_transforms(geom, 1_500_000_000, 0.25, 0.1)])
    ents = {e["id"]: e for e in msg["entities"]}
    assert set(ents) == {"rail", "cart", "pendulum", "reference"}
    assert all(e["frameId"] == "rail" for e in ents.values())
    assert ents["cart"]["cubes"][0]["pose"]["position"]["x"] == 0.25
    q = ents["pendulum"]["cylinders"][0]["pose"]["orientation"]
    assert 2 * math.atan2(q["y"], q["w"]) == pytest.approx(0.1)
    bob = ents["pendulum"]["spheres"][0]["pose"]["position"]
    assert bob["x"] == pytest.approx(0.25 + geom.rod_length * math.sin(0.1))  # x + l sin(theta)
    assert ents["reference"]["arrows"][0]["pose"]["position"]["x"] == 0.5
    assert ents["cart"]["timestamp"] == {"seconds": 1, "nanos": 500_000_000}
    xs = sorted(c["pose"]["position"]["x"] for c in ents["rail"]["cubes"])  # rail + 2 end stops
    half = geom.rail_half_length
    assert xs == pytest.approx([-(half + geom.stop_size[0] / 2), 0.0, half + geom.stop_size[0] / 2])
    tfs = {t["childFrameId"]: t for t in tf["transforms"]}
    assert tfs["cart_link"]["parentFrameId"] == "rail" and tfs["cart_link"]["translation"]["x"] == 0.25
    q = tfs["pendulum_link"]["rotation"]
    assert 2 * math.atan2(q["y"], q["w"]) == pytest.approx(0.1)


def test_cdr_header_stamp_reads_the_serialized_header():
    from rclpy.serialization import serialize_message

    from cartpole_ros.ros import topics
    from cartpole_ros.tools.view.bridge import cdr_header_stamp

    msg = topics.write_measurement(topics.make_joint_states(), 1_797_000_123_456_789_012, 0.1, 0.2)
    assert cdr_header_stamp(serialize_message(msg)) == 1_797_000_123_456_789_012
    assert cdr_header_stamp(b"\x00\x00\x00") is None


def test_estimation_error_pairs_by_stamp():
    from cartpole_ros.tools.view.bridge import EstimationError

    e = EstimationError(keep=4)  # partners stored as (x, theta); identity decode
    e.measurement(10, (1.0, 0.1))
    got = e.estimate(10, (0.9, 0.05))
    assert got["against"] == "joint_states"
    assert (got["error_x"], got["error_theta"]) == pytest.approx((0.1, 0.05), abs=1e-12)
    e.true_state(10, (1.2, 0.2))
    got = e.estimate(10, (0.9, 0.05))
    assert got["against"] == "true_state" and got["error_x"] == pytest.approx(0.3)
    assert e.estimate(11, (0.0, 0.0)) is None
    for k in range(20):
        e.true_state(100 + k, (0.0, 0.0))
    assert len(e.truth) == 4


# --------------------------------------------------------------------------- layout

def test_shipped_layout_is_current_and_complete():
    from cartpole_ros.tools.view.bridge import DERIVED_TOPIC, SERVED_TOPICS
    from cartpole_ros.tools.view.layout import layout_json

    shipped = (REPO / "foxglove" / "cartpole_layout.json").read_text()
    assert shipped == layout_json(), "regenerate: python -m cartpole_ros.tools.view.layout"
    doc = json.loads(shipped)
    panels = []

    def walk(node):
        if node.get("type") == "panel":
            panels.append(node)
        for item in node.get("items", []):
            walk(item["content"])

    walk(doc["content"])
    kinds = [p["panelType"] for p in panels]
    assert kinds.count("ThreeDee") == 1 and kinds.count("Plot") == 4 and "DiagnosticsSummary" in kinds
    served = {t for t, _ in SERVED_TOPICS} | {DERIVED_TOPIC}
    paths = [s["value"] for p in panels if p["panelType"] == "Plot" for s in p["config"]["paths"]]
    for path in paths:
        assert path.split(".")[0] in served, path
    for wanted in ("/cartpole/joint_states.position[0]", "/cartpole/state_estimate.position[0]",
                   "/cartpole/joint_states.position[1]", "/cartpole/state_estimate.position[1]",
                   "/cartpole/voltage_cmd.effort[0]", f"{DERIVED_TOPIC}.voltage_limit", f"{DERIVED_TOPIC}.error_x"):
        assert wanted in paths
    three_d = panels[kinds.index("ThreeDee")]
    assert "/cartpole/scene" in three_d["config"]["topics"]


# --------------------------------------------------------------------------- progress

class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_line_and_time_left():
    from cartpole_ros.orchestration.progress import format_progress

    assert format_progress("paper", 3, 9, 60.0, "runs") == "paper:  33% (3/9 runs) 1:00 elapsed, ~2:00 left"
    assert format_progress("play", 9, 9, 61.0) == "play: 100% (9/9) 1:01 elapsed"
    assert format_progress("record", 5, None, 3.0, "MB") == "record: 5 MB 0:03 elapsed"


def test_progress_only_on_a_terminal(monkeypatch):
    from cartpole_ros.orchestration.progress import Progress, progress_enabled

    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("CARTPOLE_PROGRESS", raising=False)
    monkeypatch.setenv("TERM", "xterm")
    pipe, tty = io.StringIO(), _Tty()
    assert not progress_enabled(pipe) and progress_enabled(tty)
    assert not progress_enabled(tty, {"CI": "true", "TERM": "xterm"})
    assert progress_enabled(pipe, {"CARTPOLE_PROGRESS": "1"})
    for stream in (pipe, tty):
        with Progress("bench", total=4, unit="runs", stream=stream, min_interval=0) as p:
            for k in range(1, 5):
                p.update(k)
    assert pipe.getvalue() == ""
    out = tty.getvalue()
    assert "\rbench:  25% (1/4 runs)" in out and "100% (4/4 runs)" in out
    assert out.endswith("\r")  # the line is erased at the end


# --------------------------------------------------------------------------- errors

def test_view_and_animate_errors_are_one_line(tmp_path):
    bad = _cli("view", "--port", "70000")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "70000" in bad.stderr, bad.stderr
    bad = _cli("animate", str(REPO / "bags" / "demo"), "-o", str(tmp_path / "run.avi"))
    assert bad.returncode == 2 and "run.avi" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
    bad = _cli("animate", str(tmp_path / "nope"), "-o", str(tmp_path / "run.gif"))
    assert bad.returncode == 2 and "nope" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path)}  # no ffmpeg on this PATH
    bad = _cli("animate", str(REPO / "bags" / "demo"), "-o", str(tmp_path / "run.mp4"), env=env)
    assert bad.returncode == 2 and "ffmpeg" in bad.stderr and bad.stderr.count("\n") == 1, bad.stderr


def test_recover_shows_progress_on_a_terminal_only(tmp_path):
    """`cartpole record --recover` of the first 400 kB of bags/demo: the progress line (with the
    time left) on a pseudo-terminal, nothing of it in a pipe."""
    import os
    import pty
    import select

    def truncated(name):
        bag = tmp_path / name
        bag.mkdir()
        data = (REPO / "bags" / "demo" / "demo.mcap").read_bytes()
        (bag / "demo.mcap").write_bytes(data[:400_000])  # small: salvaging costs ~10 s of CPU per MB
        return bag

    env = {k: v for k, v in os.environ.items() if k not in ("CI", "CARTPOLE_PROGRESS")}
    env["TERM"] = "xterm"
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "cartpole_ros.cli.main", "record", "--recover", str(truncated("a"))],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    seen = b""
    while True:
        ready, _, _ = select.select([master], [], [], 120)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, seen.decode(errors="replace")
    text = seen.decode(errors="replace")
    assert "\rrecover:" in text and "MB)" in text and "elapsed" in text, text
    assert b"recovered" in out
    piped = _cli("record", "--recover", str(truncated("b")), env=env)
    assert piped.returncode == 0 and "\r" not in piped.stderr and "recover:" not in piped.stderr, piped.stderr
