"""Rig profiles, cart encoder forms, gains-for-rig checks, design report per rig, gentle start.

Independent figures: the IP02's c1, c2, resolution and the paper rig's resolution are
computed here from the constants the issue quotes, not taken from the code under test.

`cartpole design` and the refused `cartpole launch` lines (refused before anything starts) run
through the CLI's own ``main()`` in this process in `make test` (python-control is imported once,
not once a command: ~2 s of CPU each) and as real processes in the soak tier (issue 24): the
:func:`cli` fixture.  `design --json` (nothing on stderr) and one refused launch run as processes
in both tiers.
"""

import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams, load_rig, validate_rig_dict
from rosgraph import REPO
from test_analysis_support import main_result

RIGS = REPO / "config" / "rigs"
IP02 = RIGS / "quanser_ip02.yaml"
PAPER = RIGS / "paper_table1.yaml"


def cartpole(*args, env=None, timeout=120):
    """The CLI in its own process group and ROS domain (a launch that is wrongly not refused
    starts its graph there, and is ended with its group)."""
    from rosgraph import ros_env, stop, unique_domain_id

    proc = subprocess.Popen([sys.executable, "-m", "cartpole_ros.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, start_new_session=True,
                            env=ros_env(unique_domain_id(), **(env or {})))
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        stop(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(params=["main", pytest.param("process", marks=pytest.mark.soak)])
def cli(request, monkeypatch):
    """Runs ``cartpole ARGS`` -> CompletedProcess: through main() in this process (`make test`; its
    environment is os.environ, which :func:`isolated` sets, with a ROS domain of its own should a launch
    wrongly start a graph), or as a process (soak)."""
    if request.param == "process":
        return cartpole
    from rosgraph import unique_domain_id

    monkeypatch.setenv("ROS_DOMAIN_ID", str(unique_domain_id()))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return lambda *args, env=None: main_result(*args)


@pytest.fixture
def isolated(tmp_path, monkeypatch):
    """User rig folder and gains cache of this test only."""
    env = {"CARTPOLE_RIGS": str(tmp_path / "rigs"), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    (tmp_path / "rigs").mkdir()
    return env


# --------------------------------------------------------------------------- the profiles

def test_ip02_profile_is_the_issue_constants():
    rig = load_rig(IP02)
    # the issue: cart 0.38 kg, pole 0.23 kg of 0.641 m, R_m 2.6, k_m 7.67e-3, gear 3.71, pinion 6.35 mm,
    # 0.814 m of travel, r_1 = r_mp/K_g, K_t = K_b = k_m, l = 2/3 of the rod, 6 V
    assert (rig.M, rig.m, rig.R_a, rig.K_t, rig.K_b, rig.voltage_limit) == (0.38, 0.23, 2.6, 7.67e-3, 7.67e-3, 6.0)
    assert math.isclose(rig.l, 2 / 3 * 0.641, rel_tol=1e-9)
    assert math.isclose(rig.r_1, 6.35e-3 / 3.71, rel_tol=1e-7)
    assert math.isclose(rig.rail_half_length, 0.814 / 2)
    assert math.isclose(rig.c2, 7.67e-3 / (2.6 * 6.35e-3 / 3.71), rel_tol=1e-6) and round(rig.c2, 2) == 1.72
    assert math.isclose(rig.x_resolution, 22.75e-6, rel_tol=1e-8)  # the real IP02 cart encoder
    text = IP02.read_text()
    assert "SimuRLacra" in text and "config_ip02.m" in text  # sources cited


def test_paper_profile_keeps_its_resolution_and_old_path():
    rig = load_rig(PAPER)
    assert rig == RigParams()
    assert rig.x_resolution == 2 * math.pi * 0.1 / 4096
    assert load_rig(REPO / "config" / "rig.yaml") == rig  # the old path still names Table 1


def _paper_dict():
    return yaml.safe_load(PAPER.read_text())


def test_cart_encoder_on_its_own_pinion():
    d = {**_paper_dict(), "cart_encoder_pinion_radius": 0.0148}
    rig = validate_rig_dict(d, "t")
    assert rig.x_resolution == 2 * math.pi * 0.0148 / 4096
    assert rig.theta_resolution == 2 * math.pi / 4096


@pytest.mark.parametrize("change,words", [
    ({"cart_encoder_counts_per_metre": 1000.0}, "do not go together"),
    ({"cart_encoder_pinion_radius": 0.01, "encoder_counts_cart": None}, "do not go together"),
    ({"encoder_counts_cart": None}, "missing key(s) encoder_counts_cart (or cart_encoder_counts_per_metre)"),
    ({"encoder_counts_cart": None, "cart_encoder_counts_per_metre": 0.0}, "must be > 0"),
    ({"cart_encoder_pinion_radius": -0.01}, "must be > 0"),
    ({"cart_encoder_counts_per_meter": 5.0}, "unknown key(s) cart_encoder_counts_per_meter"),
])
def test_cart_encoder_forms_are_strict(tmp_path, change, words):
    d = _paper_dict()
    for k, v in change.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(CartpoleError) as exc:
        load_rig(path)
    assert words in str(exc.value) and str(path) in str(exc.value)


def test_rig_names_user_folder_and_files(isolated, tmp_path):
    from cartpole_ros.core.rigs import available_rigs, resolve_rig

    assert resolve_rig(None).name == "paper_table1" and resolve_rig(None).source == "package"
    assert resolve_rig("quanser_ip02").path == IP02.resolve()
    mine = tmp_path / "rigs" / "quanser_ip02.yaml"  # a user rig shadows the shipped one of that name
    d = yaml.safe_load(IP02.read_text())
    d["voltage_limit"] = 5.0
    mine.write_text(yaml.safe_dump(d))
    ref = resolve_rig("quanser_ip02")
    assert ref.source == "user" and ref.rig.voltage_limit == 5.0
    assert resolve_rig(str(IP02)).source == "file"
    assert set(available_rigs()) >= {"paper_table1", "quanser_ip02"}
    with pytest.raises(CartpoleError, match="no rig of that name .*available: paper_table1, quanser_ip02"):
        resolve_rig("ip03")


# --------------------------------------------------------------------------- design report

def test_ip02_report_has_its_own_figures_and_nothing_of_table_1(cli):
    proc = cli("design", "--rig", "quanser_ip02")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    c1 = 7.67e-3 * 7.67e-3 / (2.6 * (6.35e-3 / 3.71) ** 2)
    c2 = 7.67e-3 / (2.6 * 6.35e-3 / 3.71)
    assert f"c1 = K_t K_b / (R_a r_1^2) = {c1:.4g} N*s/m" in out
    assert f"c2 = K_t / (R_a r_1) = {c2:.4g} N/V" in out
    assert f"sqrt(g/l) = {math.sqrt(9.81 / (2 / 3 * 0.641)):.4f} rad/s" in out
    assert "22.75 um/count" in out and "voltage limit 6 V" in out and "time constants" in out
    for banned in ("Table 1", "paper", "0.1 N/V", "m/M = 0.183", "l = 0.4 m", "q1 =", "43.164", "5.3622"):
        assert banned not in out, banned


def test_default_report_still_compares_with_the_paper(cli):
    out = cli("design").stdout
    for needle in ("Open-loop poles          computed     paper", "Eq. (74) O", "q1 =   15", "c2 = K_t / (R_a r_1) = 0.1 N/V"):
        assert needle in out, needle
    forced = cli("design", "--rig", "quanser_ip02", "--paper").stdout
    assert "paper (Eq. 73)" in forced and "the paper's rig is Table 1, not this one" in forced


def test_design_json_stays_clean_for_any_rig():
    proc = cartpole("design", "--rig", "quanser_ip02", "--json")
    assert proc.returncode == 0 and proc.stderr == ""
    doc = json.loads(proc.stdout)
    assert doc["rate_hz"] == 500.0 and len(doc["Kd"][0]) == 4


def test_design_output_names_the_rig(tmp_path, cli):
    out = tmp_path / "g.yaml"
    proc = cli("design", "--rig", "quanser_ip02", "-o", str(out))
    assert proc.returncode == 0
    assert "gains for rig quanser_ip02" in proc.stderr
    rec = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]
    assert rec["design"]["rig_name"] == "quanser_ip02" and rec["rig"]["cart_encoder_counts_per_metre"] > 0
    assert "encoder_counts_cart" not in rec["rig"]
    import hashlib

    assert rec["design"]["rig_sha256"] == "sha256:" + hashlib.sha256(IP02.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- refused before anything starts

def _refused(proc):
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "_node]" not in proc.stdout and "[recorder]" not in proc.stdout  # nothing started
    return lines[0]


def test_gains_from_another_rig_refused(isolated, tmp_path, cli):
    gains = tmp_path / "ip02.yaml"
    assert cli("design", "--rig", "quanser_ip02", "-o", str(gains), env=isolated).returncode == 0
    line = _refused(cartpole("launch", "--rig", "paper_table1", "--params", str(gains), "--lockstep",
                             "--duration", "1", env=isolated))
    assert "designed for rig config/rigs/quanser_ip02.yaml" in line and "not for paper_table1" in line


def test_stale_gains_after_editing_the_rig_refused(isolated, tmp_path, cli):
    rig = tmp_path / "myrig.yaml"
    shutil.copy(IP02, rig)
    gains = tmp_path / "g.yaml"
    assert cli("design", "--rig", str(rig), "-o", str(gains), env=isolated).returncode == 0
    rig.write_text(rig.read_text().replace("M: 0.38 ", "M: 0.40 "))
    line = _refused(cli("launch", "--params", str(gains), "--lockstep", "--duration", "1", env=isolated))
    assert "stale gains" in line and str(rig) in line


def test_gains_for_another_rate_refused(isolated, tmp_path, cli):
    gains = tmp_path / "g250.yaml"
    assert cli("design", "--rate", "250", "-o", str(gains), env=isolated).returncode == 0
    line = _refused(cli("launch", "--params", str(gains), "--rate", "500", "--lockstep", "--duration", "1",
                             env=isolated))
    assert "designed for 250 Hz, not --rate 500 Hz" in line


def test_partial_params_file_refused_naming_the_keys(isolated, tmp_path, cli):
    doc = yaml.safe_load((REPO / "config" / "gains.yaml").read_text())
    del doc["controller_node"]["ros__parameters"]["K"]
    del doc["/**"]["ros__parameters"]["rig"]["voltage_limit"]
    del doc["/**"]["ros__parameters"]["design"]  # a hand-made file: no design record to check
    path = tmp_path / "partial.yaml"
    path.write_text(yaml.safe_dump(doc))
    line = _refused(cli("launch", "--params", str(path), "--lockstep", "--duration", "1", env=isolated))
    assert "incomplete parameter file" in line and "controller_node: K" in line
    assert "rig.voltage_limit" in line and "not filled from the package's Table 1" in line


def test_reference_beyond_the_rail_refused(isolated, cli):
    line = _refused(cli("launch", "--rig", "quanser_ip02", "--lockstep", "--duration", "5",
                             "--reference-step", "0.39@1", env=isolated))
    assert "--reference-step 0.39@1" in line and "beyond the rail" in line and "|r| must be <= 0.207 m" in line
    line = _refused(cli("launch", "--rig", "quanser_ip02", "-p", "controller:reference:=-0.5",
                             "--duration", "5", env=isolated))
    assert "controller reference: -0.5 m is beyond the rail" in line


def test_launch_designs_then_caches_and_says_which(isolated):
    from cartpole_ros.core.rigs import select_gains

    first = select_gains("quanser_ip02", None, None)
    assert "designed now" in first.how and first.path.is_file()
    second = select_gains("quanser_ip02", None, None)
    assert "cached design" in second.how and second.path == first.path
    assert "package's design" in select_gains(None, None, None).how
    # a cache entry left from before the rig was edited is not used
    doc = yaml.safe_load(first.path.read_text())
    doc["/**"]["ros__parameters"]["design"]["rig_sha256"] = "sha256:" + "0" * 64
    first.path.write_text(yaml.safe_dump(doc))
    assert "designed now" in select_gains("quanser_ip02", None, None).how


# --------------------------------------------------------------------------- gentle start

def test_observer_starts_from_the_first_measurement():
    from cartpole_ros.core.design import design
    from cartpole_ros.core.observer import DiscreteObserver

    d = design(RigParams())
    obs = DiscreteObserver(d.Ad, d.Bd, d.M_d)
    assert obs.update(0.01, 0.02) == (0.01, 0.02, 0.0, 0.0)
    given = DiscreteObserver(d.Ad, d.Bd, d.M_d, (0.0, 0.0, 0.0, 0.0))
    assert given.update(0.01, 0.02) != (0.01, 0.02, 0.0, 0.0)


@pytest.mark.parametrize("rig_path", [PAPER, IP02], ids=["paper", "ip02"])
def test_gentle_start_keeps_the_first_second_well_below_the_limit(rig_path):
    from cartpole_ros.core.design import design
    from cartpole_ros.core.simulate import simulate

    d = design(load_rig(rig_path))
    x0 = (0.0, 0.02, 0.0, 0.0)  # the shipped plant's initial state
    gentle = simulate(d, 1.0, 0.0, initial_state=x0)
    kick = simulate(d, 1.0, 0.0, initial_state=x0, initial_estimate=(0.0, 0.0, 0.0, 0.0))
    vlim = d.rig.voltage_limit
    if rig_path == PAPER:
        assert np.max(np.abs(kick.voltage)) >= 0.99 * vlim  # the old start saturates (the jolt)
    assert np.max(np.abs(gentle.voltage)) < 0.5 * np.max(np.abs(kick.voltage))
    assert np.max(np.abs(gentle.voltage)) < 0.5 * vlim  # paper: K_theta * 0.02 rad = 5.6 V of 12 V
    assert np.max(np.abs(gentle.state[:, 1])) < 0.03


def test_bench_takes_the_rig_of_the_params(isolated):
    import argparse

    from cartpole_ros.tools.bench.core import measure
    from cartpole_ros.cli.commands.bench import _gains, _rig

    args = argparse.Namespace(rig="quanser_ip02", params=None, rate=500.0)
    rig = _rig(args)
    assert rig.voltage_limit == 6.0 and rig.rail_half_length == 0.407
    doc = yaml.safe_load(_gains(args, 200.0, lockstep=True).read_text())
    assert doc["/**"]["ros__parameters"]["rate_hz"] == 200.0
    assert doc["/**"]["ros__parameters"]["design"]["rig_name"] == "quanser_ip02"
    assert _gains(argparse.Namespace(rig=None, params=None, rate=500.0), 500.0) is None  # the bench's own default
    assert measure(steps=20, repeats=1, rig=rig)["core_step_us"] > 0


def test_launch_margin_is_the_controllers():
    from cartpole_ros.orchestration.experiment import DEFAULT_REFERENCE_MARGIN_M
    from cartpole_ros.ros.nodes.controller_params import controller_params

    spec = next(p for p in controller_params() if p.name == "reference_margin_m")
    assert spec.default == DEFAULT_REFERENCE_MARGIN_M
