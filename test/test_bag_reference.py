"""The shipped reference bag `bags/demo` (issue 4): the `make demo` scenario recorded by
the project (`cartpole launch --duration 12 --reference-step 0.5@3 --summary --record
bags/demo`, real time, MCAP), with its plot `bags/demo.png` beside it.

Read with the project's reader (full verification, counts against metadata.yaml) and
with the independent `mcap` readers; values finite; `cartpole analyze` metrics in sane
ranges for a 0.5 m step at t = 3 s.  No ROS process is started.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rosgraph import PYTHON, REPO

from cartpole_ros.bag.analysis import analyze_bag
from cartpole_ros.bag.reader import load_series, open_bag

BAG = REPO / "bags" / "demo"
LOOP = ("/cartpole/joint_states", "/cartpole/true_state", "/cartpole/state_estimate", "/cartpole/voltage_cmd")


def test_reference_bag_files() -> None:
    assert (BAG / "metadata.yaml").is_file() and (BAG / "params.yaml").is_file()
    size = sum(p.stat().st_size for p in BAG.iterdir())
    assert size <= 5 * 1024 * 1024, size
    assert (REPO / "bags" / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reference_bag_reads_back() -> None:
    with open_bag(BAG) as bag:
        assert bag.info.storage == "mcap"
        counts = bag.verify()  # every record read, counts equal metadata.yaml
    for topic in LOOP:
        assert counts[topic] >= 0.95 * 12 * 500, (topic, counts)  # ~12 s of closed loop at 500 Hz
    assert counts["/cartpole/reference"] == 1
    s = load_series(BAG)
    for arr in (s.joint_states.x, s.joint_states.theta, s.voltage_cmd.v, s.state_estimate.states, s.true_state.states):
        assert arr.size and np.all(np.isfinite(arr))
    assert np.all(np.diff(np.sort(s.joint_states.t_stamp)) > 0)  # one message per sample
    assert float(s.reference.value[0]) == 0.5
    assert np.max(np.abs(s.voltage_cmd.v)) <= 12.0


def test_reference_bag_independent_mcap_reader() -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open_bag(BAG) as bag:
        expected = {t: i.count for t, i in bag.info.topics.items()}
    counts: dict[str, int] = {}
    with (BAG / "demo.mcap").open("rb") as fh:
        for _s, channel, _m, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in LOOP:
                assert all(math.isfinite(v) for v in [*msg.position, *msg.velocity, *msg.effort])
    assert counts == {t: n for t, n in expected.items() if n}


def test_reference_bag_metrics() -> None:
    r = analyze_bag(BAG, notify=pytest.fail)  # params.yaml is beside the bag: no fallback notice
    assert r["mode"] == "real-time" and r["response_topic"] == "/cartpole/true_state"
    assert r["step"]["source"] == "/cartpole/reference" and r["step"]["to_m"] == 0.5
    assert 2.9 <= r["step"]["t_s"] <= 3.2
    assert 1.0 <= r["rise_time_s"] <= 6.0
    assert 2.0 <= r["settling_time_s"] <= 9.0
    assert 0.0 <= r["overshoot_pct"] <= 15.0
    assert abs(r["steady_state_error_m"]) <= 0.03  # the encoder-quantisation wander (docs/design.md)
    assert 0.005 <= r["max_abs_theta_rad"] <= 0.05
    assert 1.0 <= r["max_abs_voltage_v"] <= 12.0
    assert r["estimation_rms"]["x_m"] < 0.005
    lat = r["latency_ms"]
    assert lat["applicable"] and 0 < lat["p50"] < 5.0


def test_reference_bag_cli_analyze_json() -> None:
    res = subprocess.run([PYTHON, "-m", "cartpole_ros.cli", "analyze", str(BAG), "--json"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    r = json.loads(res.stdout)
    for key in ("settling_time_s", "overshoot_pct", "steady_state_error_m", "max_abs_theta_rad", "max_abs_voltage_v"):
        assert isinstance(r[key], float), key
