"""`cartpole reestimate` on a bag built from the ideal simulation (no ROS graph)."""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_analysis_support import T0_NS, BagBuilder, one_line_error, run_cli, run_main, simulated_bag  # noqa: E402

from cartpole_ros.orchestration.bag.reader import open_bag  # noqa: E402
from cartpole_ros.orchestration.bag.reestimate_bag import TOPIC_REESTIMATED, reestimate_bag  # noqa: E402
from cartpole_ros.core.design import design  # noqa: E402
from cartpole_ros.core.gains import write_gains  # noqa: E402
from cartpole_ros.core.rig import RigParams  # noqa: E402
from cartpole_ros.core.simulate import simulate  # noqa: E402

DURATION = 2.0


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory):
    """(design, simulation, bag dir with params.yaml, other-gains params file)."""
    tmp = tmp_path_factory.mktemp("re")
    d = design(RigParams())
    r = simulate(d, DURATION, lambda t: 0.2 if t >= 0.5 - 1e-9 else 0.0)
    bag = simulated_bag(tmp / "sim", d, r, reference=[(0.5, 0.2)])
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    slow = design(RigParams(), observer_poles=(-10, -11, -12, -13))
    other = tmp / "slow.yaml"
    write_gains(slow, other, "config/rig.yaml", "test")
    return d, r, bag, other


def test_same_gains_reproduce_the_recorded_estimates(run) -> None:
    d, r, bag, _ = run
    from test_core_offline import predictor_observer

    res = reestimate_bag(bag, bag / "params.yaml")
    assert res.stamp_ns.size == r.t.size and res.answered == r.t.size and res.predicted_through == 0
    # against an observer written out with numpy matrices from the design (not from the bag's params)
    expected = predictor_observer(d.Ad, d.Bd, d.C, d.Lp, r.measured, np.clip(r.voltage, -12, 12))
    np.testing.assert_allclose(res.estimate, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.estimate, r.estimate, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.voltage, r.voltage, rtol=0, atol=0)
    assert res.matched_recorded == r.t.size and np.all(res.rms_vs_recorded < 1e-9)
    np.testing.assert_allclose(res.rms_vs_true, res.rms_recorded_vs_true, rtol=1e-9)


def test_other_gains_differ(run) -> None:
    _, r, bag, other = run
    res = reestimate_bag(bag, other)
    assert np.max(np.abs(res.estimate - r.estimate)) > 1e-3
    assert res.rms_vs_recorded[3] > 1e-3


def test_cli_prints_rms_and_uses_the_params_beside_the_bag(run) -> None:
    _, _, bag, other = run
    code, out, err = run_main("reestimate", str(bag))
    assert code == 0, err
    assert err == ""  # DIR/params.yaml found: no notice
    assert f"with {bag / 'params.yaml'}" in out
    line = next(ln for ln in out.splitlines() if "new vs recorded estimate" in ln)
    assert [float(v) for v in line.split(")")[1].split()] == [0.0, 0.0, 0.0, 0.0]
    assert "new vs true state" in out and "recorded estimate vs true state" in out
    code, out, err = run_main("reestimate", str(bag), "--params", str(other))
    line = next(ln for ln in out.splitlines() if "new vs recorded estimate" in ln)
    assert code == 0 and max(float(v) for v in line.split(")")[1].split()) > 1.0


def test_csv_output(run, tmp_path: Path) -> None:
    _, r, bag, _ = run
    out = tmp_path / "new.csv"
    code, text, err = run_main("reestimate", str(bag), "-o", str(out))
    assert code == 0, err
    with out.open() as fh:
        rows = list(csv.reader(fh))
    est = ["x_hat_m", "theta_hat_rad", "xdot_hat_m_s", "thetadot_hat_rad_s"]
    true = ["true_x_m", "true_theta_rad", "true_xdot_m_s", "true_thetadot_rad_s"]
    assert rows[0] == ["stamp_ns", "t_s", "x_meas_m", "theta_meas_rad", "voltage_v", *est,
                       *[f"recorded_{c}" for c in est], *true]
    data = np.array([[float(v) for v in row] for row in rows[1:]])
    assert data.shape == (r.t.size, 17)
    np.testing.assert_allclose(data[:, 1], r.t, atol=1e-12)
    np.testing.assert_allclose(data[:, 5:9], r.estimate, atol=1e-9)
    np.testing.assert_allclose(data[:, 9:13], r.estimate, atol=0)
    np.testing.assert_allclose(data[:, 13:17], r.state, atol=0)
    # refuse to overwrite it
    before = out.read_bytes()
    one_line_error(*run_main("reestimate", str(bag), "-o", str(out))[::2], "exists already")
    assert out.read_bytes() == before


def test_bag_output(run, tmp_path: Path) -> None:
    _, r, bag, other = run
    out = tmp_path / "rebag"
    code, text, err = run_main("reestimate", str(bag), "--params", str(other), "-o", str(out))
    assert code == 0, err
    expect = reestimate_bag(bag, other).estimate
    with open_bag(out) as b:
        counts = b.verify()
        got = [(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                [*msg.position, *msg.velocity], list(msg.name))
               for _, _, _, msg in b.messages([TOPIC_REESTIMATED])]
    assert counts[TOPIC_REESTIMATED] == r.t.size
    for topic in ("/cartpole/joint_states", "/cartpole/voltage_cmd", "/cartpole/state_estimate",
                  "/cartpole/true_state", "/cartpole/reference"):
        assert topic in counts
    assert all(names == ["cart", "pendulum"] for _, _, names in got)
    np.testing.assert_allclose(np.array([v for _, v, _ in got]), expect, atol=0)
    assert (out / "params.yaml").read_bytes() == (bag / "params.yaml").read_bytes()
    # an existing directory is refused too, untouched
    one_line_error(*run_main("reestimate", str(bag), "-o", str(out))[::2], "exists already")
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "params.yaml", "rebag.mcap"]


def test_lost_samples_are_predicted_through(run, tmp_path: Path) -> None:
    d, r, _, _ = run
    keep = np.ones(r.t.size, bool)
    keep[300:304] = False  # four samples lost on the way: their stamps are missing
    bag = tmp_path / "lost"
    b = BagBuilder()
    for k in np.flatnonzero(keep):
        st = T0_NS + int(k) * 2_000_000
        b.measurement(st + 1000, st, *r.measured[k])
        b.voltage(st + 2000, st, r.voltage[k])
    b.write(bag)
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    code, out, err = run_main("reestimate", str(bag))
    assert code == 0, err
    assert "4 missing sample(s) predicted through" in out
    assert "nothing to compare with" in out


def test_missing_topic(run, tmp_path: Path) -> None:
    d, r, _, _ = run
    bag = simulated_bag(tmp_path / "novolt", d, r, topics=("joint_states", "state_estimate"))
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    one_line_error(*run_main("reestimate", str(bag))[::2], "no topic /cartpole/voltage_cmd")


def test_corrupt_bag_in_a_process(run, tmp_path: Path) -> None:
    _, _, bag, _ = run
    broken = tmp_path / "broken"
    shutil.copytree(bag, broken)
    (f,) = broken.glob("*.mcap")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])  # truncated
    res = run_cli("reestimate", str(broken))
    one_line_error(res.returncode, res.stderr, str(f.name))


@pytest.mark.parametrize(
    "text, expect",
    [
        ("observer_node: [unclosed\n", "malformed YAML"),
        ("observer_node:\n  ros__parameters: {}\n", "missing"),
        (None, "parameter file not found"),
    ],
)
def test_bad_params(run, tmp_path: Path, text: str | None, expect: str) -> None:
    _, _, bag, _ = run
    params = tmp_path / "bad.yaml"
    if text is not None:
        params.write_text(text)
    one_line_error(*run_main("reestimate", str(bag), "--params", str(params))[::2], expect)


def test_bad_gain_in_params_in_a_process(run, tmp_path: Path) -> None:
    _, _, bag, _ = run
    text = (bag / "params.yaml").read_text()
    params = tmp_path / "unstable.yaml"
    import yaml

    doc = yaml.safe_load(text)
    doc["observer_node"]["ros__parameters"]["L"] = [0.0] * 8  # Ad is unstable: observer diverges
    params.write_text(yaml.safe_dump(doc))
    res = run_cli("reestimate", str(bag), "--params", str(params), "-o", str(tmp_path / "x.csv"))
    one_line_error(res.returncode, res.stderr, "L leaves the observer error unstable")
    assert not (tmp_path / "x.csv").exists()


def test_shipped_params_fallback_notice(run, tmp_path: Path) -> None:
    _, _, bag, _ = run
    bare = tmp_path / "bare"
    shutil.copytree(bag, bare)
    (bare / "params.yaml").unlink()
    code, out, err = run_main("reestimate", str(bare))
    assert code == 0, err
    assert "no params.yaml beside the bag and no --params: using the shipped" in err


@pytest.mark.parametrize(("gains_hz", "warns"), [(500.0, False), (490.0, False), (520.0, False), (460.0, True),
                                                  (250.0, True)])
def test_rate_mismatch_warning(run, tmp_path: Path, gains_hz: float, warns: bool) -> None:
    """docs/bags.md: a warning when the bag's 500 Hz samples differ from the gains' rate_hz by more than 5 %."""
    _, _, bag, _ = run
    params = tmp_path / f"g{gains_hz:g}.yaml"
    write_gains(design(RigParams(), rate_hz=gains_hz), params, "config/rig.yaml", "test")
    code, _out, err = run_main("reestimate", str(bag), "--params", str(params))
    assert code == 0, err
    line = f"the bag's samples are 500.0 Hz but {params} is designed for {gains_hz:g} Hz"
    assert (line in err) == warns, err
