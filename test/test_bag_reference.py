"""The shipped reference bag `bags/demo` (issue 4): the `make demo` scenario recorded by
the project (`cartpole launch --duration 12 --reference-step 0.5@3 --summary --record
bags/demo`, real time, MCAP), with its plot `bags/demo.png` beside it.

Read with the project's reader (full verification, counts against metadata.yaml) and
with the independent `mcap` readers; values finite.  The exact figures bags/README.md
gives (message counts, rise/settling time, overshoot, steady-state error, max |θ|, max |u|,
latency p50/p99) are parsed from the README and computed independently here from the raw
MCAP records, to the printed digit; `cartpole analyze` must give the same.  No ROS process
is started.
"""

from __future__ import annotations

import functools
import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rosgraph import PYTHON, REPO

from cartpole_ros.orchestration.bag.analysis import analyze_bag
from cartpole_ros.orchestration.bag.reader import open_bag
from cartpole_ros.orchestration.bag.series import load_series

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
    doc = _readme_figures()
    for topic in LOOP:
        want = doc["answered"] if topic in ("/cartpole/state_estimate", "/cartpole/voltage_cmd") else doc["messages"]
        assert counts[topic] == want, (topic, counts)
    assert counts["/cartpole/reference"] == 1
    s = load_series(BAG)
    for arr in (s.joint_states.x, s.joint_states.theta, s.voltage_cmd.v, s.state_estimate.states, s.true_state.states):
        assert arr.size and np.all(np.isfinite(arr))
    assert np.all(np.diff(np.sort(s.joint_states.t_stamp)) > 0)  # one message per sample
    assert float(s.reference.value[0]) == 0.5
    assert np.max(np.abs(s.voltage_cmd.v)) <= 12.0


@functools.lru_cache(maxsize=1)
def _decoded() -> dict[str, list]:
    """topic -> [(log time, decoded message)] of every record of the bag, read once with the independent
    mcap readers (no project code)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows: dict[str, list] = {}
    with (BAG / "demo.mcap").open("rb") as fh:
        for _s, channel, message, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            rows.setdefault(channel.topic, []).append((message.log_time, msg))
    return rows


def test_reference_bag_independent_mcap_reader() -> None:
    with open_bag(BAG) as bag:
        expected = {t: i.count for t, i in bag.info.topics.items()}
    rows = _decoded()
    counts = {topic: len(msgs) for topic, msgs in rows.items()}
    for topic in LOOP:
        for _log, msg in rows[topic]:
            assert all(math.isfinite(v) for v in [*msg.position, *msg.velocity, *msg.effort])
    assert counts == {t: n for t, n in expected.items() if n}


def _readme_figures() -> dict[str, float]:
    """The figures bags/README.md prints for the bag (parsed, so the doc and the test cannot drift)."""
    text = " ".join((REPO / "bags" / "README.md").read_text().split())
    pat = {
        "messages": r"([0-9]+) messages on each of", "answered": r"([0-9]+) answered on each of",
        "reference": r"([0-9]+) on `/cartpole/reference`",
        "diagnostics": r"([0-9]+) on `/diagnostics`", "rise": r"rise time ([0-9.]+) s",
        "settling": r"2 % settling ([0-9.]+) s", "overshoot": r"overshoot ([0-9.]+) %",
        "sse_mm": r"steady-state error (-?[0-9.]+) mm", "theta": r"max \|θ\| ([0-9.]+) rad",
        "u": r"max \|u\| ([0-9.]+) V", "p50": r"p50 ([0-9.]+) ms", "p99": r"p99 ([0-9.]+) ms",
    }
    out = {}
    for key, rx in pat.items():
        m = re.search(rx, text)
        assert m, f"bags/README.md no longer states {key} ({rx})"
        out[key] = float(m.group(1))
        _PRINTED[key] = m.group(1)
    return out


_PRINTED: dict[str, str] = {}  # the figures as printed, for their number of digits


def _half_digit(key: str) -> float:
    """Half a unit of the last printed digit of a README figure ("3.70" -> 0.005, "12" -> 0.5)."""
    text = _PRINTED[key]
    return 0.5 * 10 ** -(len(text.split(".")[1]) if "." in text else 0)


@functools.lru_cache(maxsize=1)
def _independent() -> dict[str, float]:
    """The README's figures computed here from the raw MCAP records (mcap readers, numpy): no project code."""
    rows = _decoded()
    out: dict[str, float] = {f"count:{t}": len(v) for t, v in rows.items()}

    def stamp(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    js = sorted(rows["/cartpole/joint_states"], key=lambda r: r[0])
    js_log = np.array([r[0] for r in js])
    js_stamp = np.array([stamp(r[1]) for r in js])
    origin = js_stamp.min()
    # the step: the reference message's log time -> the first sample logged at or after it
    (ref_log, ref_msg), = rows["/cartpole/reference"]
    t_step = (js_stamp[np.argmax(js_log >= ref_log)] - origin) / 1e9
    target = ref_msg.data
    true = sorted(((stamp(m), m.position[0], m.position[1]) for _l, m in rows["/cartpole/true_state"]))
    t = np.array([(r[0] - origin) / 1e9 for r in true])
    x = np.array([r[1] for r in true])
    after = t >= t_step
    ta, xa = t[after], x[after]
    y0 = xa[0]
    final = xa[-max(1, round(0.05 * xa.size)):].mean()  # the mean of the last 5 % of the samples
    delta = final - y0

    def crossing(level: float) -> float:  # first time (x - y0) / delta reaches level, linear between samples
        f = (xa - y0) / delta
        k = int(np.argmax(f >= level))
        return ta[k - 1] + (ta[k] - ta[k - 1]) * (level - f[k - 1]) / (f[k] - f[k - 1])

    outside = np.abs(xa - final) > 0.02 * abs(delta)
    k = int(np.flatnonzero(outside)[-1])  # the last sample outside the band; the next is inside for good
    e0, e1 = abs(xa[k] - final) - 0.02 * abs(delta), abs(xa[k + 1] - final) - 0.02 * abs(delta)
    settling = ta[k] + (ta[k + 1] - ta[k]) * e0 / (e0 - e1) - t_step
    vc = rows["/cartpole/voltage_cmd"]
    latency_ms = np.array([(log - stamp(m)) / 1e6 for log, m in vc])
    out.update(
        rise=crossing(0.9) - crossing(0.1), settling=settling,
        overshoot=100 * max(0.0, float(np.max(np.sign(delta) * (xa - final)))) / abs(delta),
        sse_mm=1e3 * (target - final), theta=max(abs(r[2]) for r in true),
        u=max(abs(m.effort[0]) for _l, m in vc), p50=float(np.percentile(latency_ms, 50)),
        p99=float(np.percentile(latency_ms, 99)), t_step=t_step,
    )
    return out


def test_reference_bag_figures_are_the_readme_figures() -> None:
    """bags/README.md's exact figures, computed independently from the raw records, to the printed digit."""
    doc, ind = _readme_figures(), _independent()
    for topic in ("/cartpole/joint_states", "/cartpole/true_state"):
        assert ind[f"count:{topic}"] == doc["messages"], topic
    for topic in ("/cartpole/state_estimate", "/cartpole/voltage_cmd"):
        assert ind[f"count:{topic}"] == doc["answered"], topic
    assert ind["count:/cartpole/reference"] == doc["reference"]
    assert ind["count:/diagnostics"] == doc["diagnostics"]
    for key in ("rise", "settling", "overshoot", "sse_mm", "theta", "u", "p50", "p99"):
        assert abs(ind[key] - doc[key]) <= _half_digit(key) + 1e-12, (key, ind[key], doc[key])


def test_reference_bag_analyze_equals_the_independent_figures() -> None:
    """`cartpole analyze` (the code under test) gives the figures computed independently above."""
    r = analyze_bag(BAG, notify=pytest.fail)  # params.yaml is beside the bag: no fallback notice
    ind = _independent()
    assert r["mode"] == "real-time" and r["response_topic"] == "/cartpole/true_state"
    assert r["step"]["source"] == "/cartpole/reference" and r["step"]["to_m"] == 0.5
    assert r["step"]["t_s"] == pytest.approx(ind["t_step"], abs=1e-9)
    assert r["rise_time_s"] == pytest.approx(ind["rise"], abs=1e-6)
    assert r["settling_time_s"] == pytest.approx(ind["settling"], abs=1e-6)
    assert r["overshoot_pct"] == pytest.approx(ind["overshoot"], abs=1e-6)
    assert 1e3 * r["steady_state_error_m"] == pytest.approx(ind["sse_mm"], abs=1e-6)
    assert r["max_abs_theta_rad"] == pytest.approx(ind["theta"], abs=1e-12)
    assert r["max_abs_voltage_v"] == pytest.approx(ind["u"], abs=1e-12)
    lat = r["latency_ms"]
    assert lat["applicable"] and lat["p50"] == pytest.approx(ind["p50"], abs=1e-6)
    assert lat["p99"] == pytest.approx(ind["p99"], abs=1e-6)
    assert r["estimation_rms"]["x_m"] < 0.005


@pytest.mark.parametrize("how", ["main", pytest.param("process", marks=pytest.mark.soak)])
def test_reference_bag_cli_analyze_json(how: str) -> None:
    """`cartpole analyze --json` through the CLI's own main() in this process (`make test`), as a process
    (the soak; test_record_graph runs it as a process in both tiers)."""
    from test_analysis_support import main_result

    if how == "main":
        res = main_result("analyze", str(BAG), "--json")
    else:
        res = subprocess.run([PYTHON, "-m", "cartpole_ros.cli.main", "analyze", str(BAG), "--json"], cwd=REPO,
                             capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    r = json.loads(res.stdout)
    for key in ("settling_time_s", "overshoot_pct", "steady_state_error_m", "max_abs_theta_rad", "max_abs_voltage_v"):
        assert isinstance(r[key], float), key
