"""The conformance suite against real driver processes, as a user runs it (`cartpole conformance` in its own
process against a running driver), parametrised over drivers; and the mutation tests: one deliberately
broken driver per fault, each failing the matching named check.

Every check is asserted.  Timing: the suite runs with ``--loaded-host`` here (these tests run on shared and
CI machines): ``rate_jitter`` then holds the median sample period to 10 % of the declared one and lets the mean
rate fall to half, for the periods a loaded host drops (docs/hardware.md#the-conformance-suite); the
``wrong_rate`` mutation shows that it still fails a driver running at the wrong rate.

Two tiers (issue 24): each suite run is a real-time run of ~6 s (its phases take 5 s).  `make test` runs two
clean drivers (the mutations' own test driver, whose passing makes each mutation's failure mean something, and
plant_node over the serial link, as on a rig) and the two mutations whose checks have thresholds to get wrong
(rate statistics under ``--loaded-host``, the watchdog's timing); the soak tier runs the rest of the mutation
set (each fails its own check; ``wrong_clock`` alone takes ~50 s: with the stamps on the wrong clock the
suite's phases wait out their caps), the other three drivers (driver code already run, over another backend)
and the second declared-parameter case (another rule over the same transport).
"""

from __future__ import annotations

import json
import math
import sys

import pytest
from rosgraph import BIN, PYTHON, REPO, processes, ros_env, start, unique_domain_id, wait_until

from cartpole_ros.tools.conformance.checks import CHECKS

HANGING = "0.0,3.141592653589793,0.0,0.0"  # the pendulum hanging: the sign pulse moves only the cart


def _emulator(procs, env, tmp_path):
    link = str(tmp_path / "rig")
    em = start([PYTHON, "-m", "cartpole_ros.cli.commands.device_emulator", "--link", link, "--initial-state", HANGING],
               env)
    procs.append(em)
    wait_until(lambda: (tmp_path / "rig").exists(), 60, what="the device emulator's pty link")
    return link


def _plant(backend):
    return [PYTHON, "-m", "cartpole_ros.ros.nodes.plant_node", "--ros-args", "-p", f"rig_backend:={backend}",
            "-p", f"initial_state:=[{HANGING}]"]


def _test_driver(backend, fault="none", declare=()):
    return [PYTHON, str(REPO / "test" / "conformance_driver.py"), "--backend", backend, "--break", fault,
            *(f"--declare={d}" for d in declare)]


def run_suite(tmp_path, driver, serial=False):
    env = ros_env(unique_domain_id())
    with processes() as procs:
        link = _emulator(procs, env, tmp_path) if serial else None
        cmd = driver(link)
        drv = start(cmd, env)
        procs.append(drv)
        conf = start([str(BIN / "cartpole"), "conformance", "--sign-pulse", "--json", "--loaded-host",
                      "--discovery-timeout", "60"], env)
        procs.append(conf)
        try:
            out, _ = conf.communicate(timeout=240)
        except Exception:
            conf.kill()
            out, _ = conf.communicate()
        print(out)
        assert drv.poll() is None, f"driver died: {drv.communicate()[0] if drv.poll() is not None else ''}"
    assert "Traceback" not in out
    line = [ln for ln in out.splitlines() if ln.startswith("{")]
    assert line, f"no JSON result from cartpole conformance:\n{out}"
    return json.loads(line[-1]), out


DRIVERS = {
    "test-driver-example": (lambda link: _test_driver("example"), False),
    "test-driver-serial": (lambda link: _test_driver(f"serial:{link}"), True),
    "plant-sim": (lambda link: _plant("sim"), False),
    "plant-serial": (lambda link: _plant(f"serial:{link}"), True),
    "plant-example": (lambda link: _plant("example"), False),
}
SOAK_DRIVERS = ("test-driver-serial", "plant-sim", "plant-example")  # a driver kept, over another backend


def _tiered(names, soak):
    """``names`` as parameters, the ones in ``soak`` marked for the soak tier."""
    return [pytest.param(n, marks=pytest.mark.soak) if n in soak else n for n in names]


@pytest.mark.alone
@pytest.mark.parametrize("name", _tiered(DRIVERS, SOAK_DRIVERS))
def test_driver_passes_the_suite(tmp_path, name):
    """Marked ``alone`` (issue 25, open): in a fresh-clone `make test` beside the other pytest-xdist worker's
    tests the serial plant's readback of a -24 V command was 0 V (the clamp check: "-24 V -> +0 V"; 70
    gaps over 1.5 periods, 478.7 Hz): `make test` runs it after the others."""
    driver, serial = DRIVERS[name]
    results, out = run_suite(tmp_path, driver, serial)
    failed = {k: v["figure"] for k, v in results.items() if v["passed"] is not True}
    assert not failed, f"{name} failed: {failed}"
    assert set(results) == set(CHECKS)


MUTATIONS = {
    "no_watchdog": "watchdog",
    "accepts_nan": "refuse_nonfinite",
    "accepts_stale": "refuse_stale",
    "accepts_future": "refuse_future",
    "wrong_sign": "sign_convention",
    "no_clamp": "clamp",
    "wrong_clock": "stamps_clock",
    "wrong_rate": "rate_jitter",
}
# `make test`: the checks with a threshold that could be set too loose -- statistics (rate_jitter, loosened by
# --loaded-host) and timing (watchdog); the rules that refuse a command are plain comparisons. Soak: the full set.
MAKE_TEST_MUTATIONS = ("wrong_rate", "no_watchdog")


@pytest.mark.parametrize("fault", _tiered(MUTATIONS, set(MUTATIONS) - set(MAKE_TEST_MUTATIONS)))
def test_each_mutation_fails_its_check(tmp_path, fault):
    results, out = run_suite(tmp_path, lambda link: _test_driver("example", fault))
    check = MUTATIONS[fault]
    assert results[check]["passed"] is False, f"--break {fault}: {check} passed: {results[check]['figure']}"


def test_cli_errors_are_one_line(tmp_path):
    env = ros_env(unique_domain_id())
    p = start([str(BIN / "cartpole"), "conformance", "--sign-pulse-v", "-1"], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and out.strip().count("\n") == 0 and "--sign-pulse-v" in out
    p = start([str(BIN / "cartpole"), "conformance", "--discovery-timeout", "2"], env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 2 and "no publisher on /cartpole/joint_states" in out and "Traceback" not in out


@pytest.mark.parametrize("declare, words", [
    (('sensor_rate_hz="fast"',), "/conformance_driver: parameter sensor_rate_hz must be a number, got str 'fast'"),
    pytest.param(("rig.encoder_counts_cart=0",), "/conformance_driver: no cart encoder declared",
                 marks=pytest.mark.soak),
])
def test_unusable_declared_parameters_are_one_line(tmp_path, declare, words):
    """What a driver declares reaches the suite over GetParameters as a user's driver sends it: a value the
    suite cannot use is one line naming the parameter, exit 2 (the pure rules: test_conformance_declared.py;
    the second case, soak tier, is another rule over the same transport)."""
    env = ros_env(unique_domain_id())
    with processes() as procs:
        drv = start(_test_driver("example", declare=declare), env)
        procs.append(drv)
        conf = start([str(BIN / "cartpole"), "conformance", "--discovery-timeout", "60"], env)
        procs.append(conf)
        out, _ = conf.communicate(timeout=120)
    assert conf.returncode == 2, out
    assert out.strip().startswith(f"cartpole conformance: error: {words}") and out.strip().count("\n") == 0, out


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
