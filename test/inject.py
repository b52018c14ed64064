"""A stray / hostile publisher as its own process (what `ros2 topic pub -r 200 ...` does).

    python test/inject.py CASE RATE_HZ DURATION_S [NAMESPACE [MIN_SUBSCRIBERS]]

Waits until its publisher is matched to MIN_SUBSCRIBERS subscribers (default 1; discovery), publishes CASE at RATE_HZ for DURATION_S
(or once when DURATION_S is 0), prints ``sent N`` and exits.  Stamps are taken from the wall
clock at each send (+ the case's offset).  Cases: see CASES.

    python test/inject.py --serve [NAMESPACE]

The same publisher process kept for many cases (one process start and one discovery, not one a
case): it makes a publisher on every case's topic, prints ``ready``, then for each line
``CASE RATE_HZ DURATION_S MIN_SUBSCRIBERS`` read from stdin does what one run above does (the
match wait, the sends, the acknowledgements) and prints ``sent N`` (or the line saying why not),
until stdin closes.
"""

from __future__ import annotations

import os
import sys
import time

from cartpole_ros.ros import topics

S = 1_000_000_000

# name -> (topic, kind, stamp offset ns, values)
CASES = {
    "joint_states_future10": (topics.JOINT_STATES, "meas", 10 * S, (0.0, 0.02)),
    "joint_states_future2000": (topics.JOINT_STATES, "meas", 2000 * S, (0.0, 0.02)),
    "joint_states_jump": (topics.JOINT_STATES, "meas", 0, (1.0, 0.02)),  # +1 m in one period
    "joint_states_nan": (topics.JOINT_STATES, "meas", 0, (float("nan"), 0.0)),
    "state_estimate_future10": (topics.STATE_ESTIMATE, "state", 10 * S, (0.0, 0.0, 0.0, 0.0)),
    "state_estimate_future2000": (topics.STATE_ESTIMATE, "state", 2000 * S, (0.0, 0.0, 0.0, 0.0)),
    "state_estimate_jump": (topics.STATE_ESTIMATE, "state", 0, (1.0, 1.0, 0.0, 0.0)),  # would trip
    "voltage_cmd_future10": (topics.VOLTAGE_CMD, "cmd", 10 * S, (12.0,)),
    "voltage_cmd_future2000": (topics.VOLTAGE_CMD, "cmd", 2000 * S, (12.0,)),
    "voltage_cmd_1e9": (topics.VOLTAGE_CMD, "cmd", 0, (1e9,)),  # foreign command stamped now
    "reference_100": (topics.REFERENCE, "ref", 0, (100.0,)),
    "reference_1e9": (topics.REFERENCE, "ref", 0, (1e9, -1e9)),  # alternating
}


def _publisher(node, topic: str, namespace: str):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    msg_type = Float64 if topic == topics.REFERENCE else JointState
    return node.create_publisher(msg_type, topics.in_namespace(topic, namespace), topics.qos_profile())


def _run_case(pub, case: str, rate: float, duration: float, min_subs: int) -> tuple[int, str]:
    """Publish ``case`` on ``pub`` as one run of this script does; (exit status, the line to print)."""
    from rclpy.duration import Duration
    from std_msgs.msg import Float64

    _topic, kind, offset, values = CASES[case]
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() < min_subs and time.monotonic() < deadline:
        time.sleep(0.05)
    if pub.get_subscription_count() < min_subs:
        return 1, "no subscriber matched"
    sent = 0
    t0 = time.monotonic()
    n = 1 if duration == 0 else int(rate * duration)
    for i in range(n):
        target = t0 + i / rate
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        stamp = time.time_ns() + offset
        if kind == "meas":
            m = topics.write_measurement(topics.make_joint_states(), stamp, *values)
        elif kind == "state":
            m = topics.write_state(topics.make_state_estimate(), stamp, values)
        elif kind == "cmd":
            m = topics.write_voltage(topics.make_voltage_cmd(), stamp, values[0])
        else:
            m = Float64(data=values[i % len(values)])
        pub.publish(m)
        sent += 1
    # reliable delivery of the last ones before the publisher goes away (or the next case comes):
    # every matched subscriber has acknowledged every message (rmw's own wait), within a deadline
    if not pub.wait_for_all_acked(Duration(seconds=10)):
        return 1, f"sent {sent}, not all acknowledged within 10 s"
    return 0, f"sent {sent}"


def main() -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # The nodes' own transport set-up (the same reach as LOCALHOST): their profile's reliable writers
    # announce what they sent every 100 ms, so the wait for every reader's acknowledgement after a case
    # takes ~0.1 s instead of up to Fast DDS' default heartbeat period (3 s: 1-3 s a case measured).
    from cartpole_ros.ros import dds_transport

    dds_transport.apply(os.environ)
    serve = sys.argv[1] == "--serve"
    if serve:
        namespace = sys.argv[2] if len(sys.argv) > 2 else "/"
    else:
        case, rate, duration = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
        namespace = sys.argv[4] if len(sys.argv) > 4 else "/"
        min_subs = int(sys.argv[5]) if len(sys.argv) > 5 else 1
    import rclpy

    rclpy.init(args=[])
    node = rclpy.create_node("inject_serve" if serve else f"inject_{case}")
    if not serve:
        status, line = _run_case(_publisher(node, CASES[case][0], namespace), case, rate, duration, min_subs)
        print(line, flush=True)
    else:
        pubs = {t: _publisher(node, t, namespace) for t in {c[0] for c in CASES.values()}}
        print("ready", flush=True)
        status = 0
        for request in sys.stdin:
            if not request.strip():
                continue
            case, rate_s, duration_s, subs_s = request.split()
            status, line = _run_case(pubs[CASES[case][0]], case, float(rate_s), float(duration_s), int(subs_s))
            print(line, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
