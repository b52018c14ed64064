"""`cartpole paper` (issue 4): the paper's runs through the graph, figures and the table.

A short version of the real thing (q1 = 15 only, 2 simulated seconds: three recorded
lockstep runs): every figure is a PNG, the table has one row per run with the
metric columns, the graph equals the ideal loop `simulate()` exactly (lockstep), the
run without N-bar moves the cart the wrong way (towards r / K_x < 0), and the
observer run differs from the state-feedback run.  `--reuse` re-draws from the
bags without running anything; an existing bag without `--reuse` is refused.
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest

from rosgraph import PYTHON, REPO, ros_env, unique_domain_id

pytestmark = pytest.mark.slow
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGS = ("fig8_cart_position_no_nbar.png", "fig9_pendulum_angle_no_nbar.png", "fig10_cart_position_nbar.png",
        "fig11_pendulum_angle_nbar.png")


def _paper(out: Path, *extra: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, "-m", "cartpole_ros.cli", "paper", "-o", str(out), "--q1", "15",
                           "--duration", "2", *extra], cwd=REPO, env=env or ros_env(unique_domain_id()),
                          capture_output=True, text=True, timeout=180)


def test_paper_short(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    res = _paper(out)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    for name in FIGS:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    runs = json.loads((out / "runs.json").read_text())["runs"]
    assert [r["name"] for r in runs] == ["q1-15_sf-nonbar", "q1-15_sf-nbar", "q1-15_obs-nbar"]
    for r in runs:
        assert r["samples"] == 1001  # 2 s at 500 Hz, both ends
        assert r["max_dev_vs_simulate"] == {"x_m": 0.0, "theta_rad": 0.0, "u_v": 0.0}, r
        assert (out / r["bag"] / "metadata.yaml").is_file() and (out / r["bag"] / "params.yaml").is_file()
    nonbar, nbar, obs = (r["metrics"] for r in runs)
    assert nonbar["final_value_m"] < 0 < nbar["final_value_m"]  # without N-bar: the wrong side
    assert abs(nbar["final_value_m"] - obs["final_value_m"]) > 1e-6  # the observer makes a difference
    # the table: one row per run, the metric columns, parseable CSV with the same numbers
    md = (out / "metrics.md").read_text().splitlines()
    assert len(md) == 2 + 3 and "settling time" in md[0] and "max \\|θ\\|" in md[0]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["run"] for r in rows] == [r["name"] for r in runs]
    for row, r in zip(rows, runs):
        for key in ("overshoot_pct", "steady_state_error_m", "max_abs_theta_rad", "max_abs_voltage_v"):
            assert float(row[key]) == pytest.approx(r["metrics"][key]), key
    assert "| q1-15_sf-nonbar | 15 | no (Nbar = 1) | true state (no observer) |" in res.stdout

    # again: refused without --reuse (nothing overwritten), re-drawn with it
    again = _paper(out)
    assert again.returncode == 2 and "--reuse" in again.stderr and "Traceback" not in again.stderr
    (out / FIGS[0]).unlink()
    reused = _paper(out, "--reuse")
    assert reused.returncode == 0, reused.stderr
    assert reused.stdout.count("reusing") == 3 and (out / FIGS[0]).is_file()


@pytest.mark.parametrize(("args", "expect"), [
    (["--q1", "1,x"], "--q1"),
    (["--q1", "-1"], "positive"),
    (["--step", "2"], "inside the rail"),
    (["--duration", "0"], "--duration"),
])
def test_paper_bad_arguments(tmp_path: Path, args: list[str], expect: str) -> None:
    res = subprocess.run([PYTHON, "-m", "cartpole_ros.cli", "paper", "-o", str(tmp_path / "p"), *args], cwd=REPO,
                         env=ros_env(unique_domain_id()), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert expect in res.stderr and "Traceback" not in res.stderr
