"""`cartpole analyze` on synthetic bags whose metrics are known exactly (no ROS graph)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_analysis_support import T0_NS, BagBuilder, one_line_error, run_main  # noqa: E402

from cartpole_ros.orchestration.bag.analysis import analyze_bag  # noqa: E402

HZ = 500
PERIOD_NS = 2_000_000
TAU = 0.2
R = 0.2
T_STEP = 1.0
T_END = 4.0  # 15 tau after the step: the response is at R to 3e-7
THETA_AMP = 0.05
U_PEAK = -7.5
LAT_NS = 2_000_000  # voltage_cmd log time - stamp
LAT_OUTLIER_NS = 7_000_000
JS_DELAY_NS = 500_000
DROPPED = range(1500, 1505)  # joint_states samples lost: a 12 ms gap
OFFSET = np.array([1e-3, -2e-3, 1e-2, 2e-2])  # estimate - true


def first_order(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.clip(t - T_STEP, 0.0, None)
    x = np.where(t >= T_STEP, R * (1.0 - np.exp(-s / TAU)), 0.0)
    xdot = np.where(t >= T_STEP, R / TAU * np.exp(-s / TAU), 0.0)
    return x, xdot


def params_file(path: Path, reference: float = 0.0) -> Path:
    path.write_text(
        "controller_node:\n  ros__parameters:\n"
        f"    reference: {reference!r}\n"
        "/**:\n  ros__parameters:\n    rig: {voltage_limit: 12.0}\n"
    )
    return path


def write_step_bag(path: Path, *, t0_ns: int = T0_NS, lockstep: bool = False, storage: str = "mcap") -> Path:
    n = int(round(T_END * HZ)) + 1
    k = np.arange(n)
    t = k / HZ
    x, xdot = first_order(t)
    theta = THETA_AMP * np.sin(2 * np.pi * t)
    thetadot = THETA_AMP * 2 * np.pi * np.cos(2 * np.pi * t)
    b = BagBuilder()
    wall0 = T0_NS
    for i in range(n):
        st = t0_ns + i * PERIOD_NS
        wall = wall0 + i * PERIOD_NS  # log times are wall time in both modes
        true = np.array([x[i], theta[i], xdot[i], thetadot[i]])
        if i not in DROPPED:
            b.measurement(wall + JS_DELAY_NS, st, x[i], theta[i])
        b.state("/cartpole/true_state", wall + JS_DELAY_NS, st, true)
        if i % 10 != 5:  # 10 % of the estimates are missing: matched by stamp
            b.state("/cartpole/state_estimate", wall + JS_DELAY_NS + 100_000, st, true + OFFSET)
        u = U_PEAK if i == 300 else 1.0
        b.voltage(wall + (LAT_OUTLIER_NS if i == 700 else LAT_NS), st, u)
        if lockstep and i % 5 == 0:
            b.clock(wall, st)
    b.reference(wall0 + int(0.1 * 1e9), 0.0)  # no change from the parameter (0)
    b.reference(wall0 + int(T_STEP * 1e9) - 200_000, R)  # the step: just before sample t = 1 s
    b.write(path, storage)
    params_file(path / "params.yaml")
    return path


@pytest.fixture(scope="module")
def step_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_step_bag(tmp_path_factory.mktemp("an") / "step")


@pytest.fixture(scope="module")
def report(step_bag: Path) -> dict:
    return analyze_bag(step_bag)


def test_step_is_the_last_reference_change(report: dict) -> None:
    assert report["step"] == {"t_s": T_STEP, "from_m": 0.0, "to_m": R, "source": "/cartpole/reference"}
    assert report["response_topic"] == "/cartpole/true_state"


def test_first_order_step_metrics(report: dict) -> None:
    assert report["rise_time_s"] == pytest.approx(TAU * math.log(9), abs=1e-4)
    assert report["settling_time_s"] == pytest.approx(TAU * math.log(50), abs=1e-4)
    assert report["overshoot_pct"] == pytest.approx(0.0, abs=1e-3)
    assert abs(report["steady_state_error_m"]) < 1e-6
    assert report["final_value_m"] == pytest.approx(R, abs=1e-6)
    assert "step_note" not in report


def test_extremes(report: dict) -> None:
    assert report["max_abs_theta_rad"] == pytest.approx(THETA_AMP, abs=1e-12)
    assert report["max_abs_voltage_v"] == pytest.approx(abs(U_PEAK))


def test_estimation_rms_matched_by_stamp(report: dict) -> None:
    rms = report["estimation_rms"]
    n = int(round(T_END * HZ)) + 1
    assert rms["matched"] == n - len([i for i in range(n) if i % 10 == 5])
    got = [rms[k] for k in ("x_m", "theta_rad", "xdot_m_s", "thetadot_rad_s")]
    np.testing.assert_allclose(got, np.abs(OFFSET), rtol=1e-9)


def test_latency_from_stamps(report: dict) -> None:
    lat = report["latency_ms"]
    assert report["mode"] == "real-time" and lat["applicable"] is True
    assert lat["p50"] == pytest.approx(LAT_NS / 1e6)
    assert lat["p99"] == pytest.approx(LAT_NS / 1e6)
    assert lat["max"] == pytest.approx(LAT_OUTLIER_NS / 1e6)
    assert lat["count"] == int(round(T_END * HZ)) + 1


def test_rates_and_gaps(report: dict) -> None:
    js = report["topics"]["/cartpole/joint_states"]
    n = int(round(T_END * HZ)) + 1
    assert js["count"] == n - len(DROPPED)
    assert js["max_gap_s"] == pytest.approx((len(DROPPED) + 1) * PERIOD_NS / 1e9, abs=1e-9)
    assert js["gaps"] == 1 and js["stamp_gaps"] == 1
    assert js["rate_hz"] == pytest.approx((js["count"] - 1) / T_END)
    ts = report["topics"]["/cartpole/true_state"]
    assert ts["rate_hz"] == pytest.approx(HZ) and ts["gaps"] == 0
    assert report["topics"]["/cartpole/reference"]["count"] == 2


def test_json_output_has_the_keys(step_bag: Path) -> None:
    code, out, err = run_main("analyze", str(step_bag), "--json")
    assert code == 0, err
    data = json.loads(out)  # strict JSON: no NaN
    for key in ("settling_time_s", "overshoot_pct", "steady_state_error_m", "max_abs_theta_rad",
                "max_abs_voltage_v", "rise_time_s", "latency_ms", "topics", "estimation_rms"):
        assert key in data, key
    assert set(data["latency_ms"]) >= {"p50", "p99", "max"}
    assert set(data["topics"]["/cartpole/voltage_cmd"]) >= {"count", "rate_hz", "max_gap_s"}


def test_table_output(step_bag: Path) -> None:
    code, out, err = run_main("analyze", str(step_bag))
    assert code == 0, err
    assert err == ""  # params.yaml beside the bag: no notice
    assert "settling time (2 %)" in out and f"{TAU * math.log(50):.4g} s" in out
    assert "p50 2.000 ms" in out and "/cartpole/joint_states" in out


def test_lockstep_latency_not_applicable(tmp_path: Path) -> None:
    bag = write_step_bag(tmp_path / "lock", t0_ns=0, lockstep=True, storage="sqlite3")
    r = analyze_bag(bag)
    assert r["mode"] == "lockstep"
    assert r["latency_ms"]["applicable"] is False and r["latency_ms"]["p50"] is None
    assert "/clock" in r["latency_ms"]["note"]
    assert r["settling_time_s"] == pytest.approx(TAU * math.log(50), abs=1e-4)  # simulated seconds
    assert "/clock" in r["topics"]
    # no /clock recorded, but stamps from 0 against wall-clock log times: still not applicable
    r2 = analyze_bag(write_step_bag(tmp_path / "simtime", t0_ns=0))
    assert r2["mode"] == "lockstep" and r2["latency_ms"]["applicable"] is False
    assert "not wall-clock" in r2["latency_ms"]["note"]


def test_regulation_run_has_no_step(tmp_path: Path) -> None:
    b = BagBuilder()
    for i in range(200):
        st = T0_NS + i * PERIOD_NS
        b.measurement(st + JS_DELAY_NS, st, 1e-5 * math.sin(i), 0.01 * math.cos(i / 10))
        b.voltage(st + LAT_NS, st, 0.5)
    bag = b.write(tmp_path / "reg")
    params_file(bag / "params.yaml")
    code, out, err = run_main("analyze", str(bag), "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["step"] is None and r["settling_time_s"] is None and r["overshoot_pct"] is None
    assert "no reference step" in r["step_note"]
    assert r["response_topic"] == "/cartpole/joint_states"
    assert r["max_abs_theta_rad"] == pytest.approx(0.01)
    assert r["estimation_rms"] is None


def test_step_from_the_reference_parameter(tmp_path: Path) -> None:
    """No /cartpole/reference: the step is from x(0) to the controller's reference at t = 0."""
    b = BagBuilder()
    t = np.arange(0, 3.0 + 1e-9, 1 / HZ)  # 15 tau
    x = R * (1 - np.exp(-t / TAU))
    for i, ti in enumerate(t):
        st = T0_NS + i * PERIOD_NS
        b.measurement(st + JS_DELAY_NS, st, x[i], 0.0)
    bag = b.write(tmp_path / "param")
    other = params_file(tmp_path / "run_params.yaml", reference=R)
    r = analyze_bag(bag, other)
    assert r["step"] == {"t_s": 0.0, "from_m": 0.0, "to_m": R, "source": "reference parameter"}
    assert r["rise_time_s"] == pytest.approx(TAU * math.log(9), abs=1e-4)
    assert r["params"] == str(other)


def test_fallback_to_the_shipped_params_with_a_notice(tmp_path: Path) -> None:
    b = BagBuilder()
    for i in range(50):
        st = T0_NS + i * PERIOD_NS
        b.measurement(st, st, 0.0, 0.0)
    bag = b.write(tmp_path / "bare")
    code, out, err = run_main("analyze", str(bag))
    assert code == 0
    assert "no params.yaml beside the bag" in err and "gains.yaml" in err


def test_bad_inputs(tmp_path: Path) -> None:
    one_line_error(*run_main("analyze", str(tmp_path / "nope"))[::2], "no such bag directory")
    b = BagBuilder()
    b.reference(T0_NS, 1.0)
    bag = b.write(tmp_path / "norefs")
    one_line_error(*run_main("analyze", str(bag))[::2], "no topic /cartpole/joint_states")
    bag2 = write_step_bag(tmp_path / "bp")
    (bag2 / "params.yaml").write_text("controller_node: [unclosed\n")
    one_line_error(*run_main("analyze", str(bag2))[::2], "malformed YAML")
