"""`cartpole design`: report, JSON, gains file; config/gains.yaml must not be stale.

Each command line runs through the CLI's own ``main()`` in this process in `make test` (python-control is
imported once, not once a command: ~2 s of CPU each) and as a real process in the soak tier (issue 24):
the :func:`cartpole` fixture.  test_core_rig.py runs `cartpole design` as a process in `make test` (exit
2, one line, no traceback), test_rigs.py its ``--json`` (nothing on stderr).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cartpole_ros.cli.main import build_parser
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.gains import load_gains
from rosgraph import REPO
from test_analysis_support import main_result


def in_a_process(*args):
    return subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", *args], capture_output=True, text=True, cwd=REPO)


@pytest.fixture(params=["main", pytest.param("process", marks=pytest.mark.soak)])
def cartpole(request):
    """Runs ``cartpole ARGS`` -> CompletedProcess: in this process (`make test`), as a process (soak)."""
    return main_result if request.param == "main" else in_a_process


# How close a design made here must be to the committed file (docs/design.md, "Gains made on
# another machine"): place_poles' YT iteration for the two-output observer stops at a tolerance and
# the BLAS kernels differ by CPU, so L moves in the 6th digit (1.8e-6 relative measured between the
# machine that wrote config/gains.yaml and an AMD EPYC) and K, Nbar in the 11th.  Any change of the
# rig, weights, poles or rate moves them by far more.
REL_TOL = {"L": 1e-5, "L_continuous": 1e-5}
DEFAULT_REL_TOL = 1e-9


def _leaves(node, path=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, path + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaves(value, path + (i,))
    else:
        yield path, node


def _key(path) -> str:
    return next(p for p in reversed(path) if isinstance(p, str))


@pytest.mark.parametrize("name,options", [("gains.yaml", ()), ("gains_kalman.yaml", ("--observer", "kalman"))])
def test_shipped_gains_file_is_the_default_design(tmp_path, name, options, cartpole):
    out = tmp_path / name
    proc = cartpole("design", *options, "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    stale = f"config/{name} is stale: run `{' '.join(('cartpole', 'design', *options, '-o', 'config/' + name))}`"
    shipped_text = (REPO / "config" / name).read_text()
    comments = [line for line in shipped_text.splitlines() if line.startswith("#")]
    assert comments and comments == [line for line in out.read_text().splitlines() if line.startswith("#")], stale
    made, shipped = dict(_leaves(yaml.safe_load(out.read_text()))), dict(_leaves(yaml.safe_load(shipped_text)))
    assert made.keys() == shipped.keys(), stale
    for path, value in shipped.items():
        if isinstance(value, float):
            tol = REL_TOL.get(_key(path), DEFAULT_REL_TOL)
            assert math.isclose(made[path], value, rel_tol=tol, abs_tol=1e-15), (stale, path, made[path], value)
        else:
            assert made[path] == value, (stale, path, made[path], value)
    # independent of the design code: the committed L places exp(p Ts) for the recorded poles (to
    # 3e-9 measured: eigenvalues 1.8e-3 apart are that sensitive to L's last digits; 1e-7 allowed)
    g = load_gains(REPO / "config" / name)
    poles = yaml.safe_load(shipped_text)["/**"]["ros__parameters"]["design"]["observer_poles"]
    placed = np.sort(np.linalg.eigvals(g["Ad"] - g["L"] @ g["C"]).real)
    if not options:  # (the Kalman observer's poles are the LQE's, not the recorded ones)
        assert np.allclose(placed, np.sort(np.exp(np.array(poles) / g["rate_hz"])), rtol=0, atol=1e-7), placed


def test_gains_file_content(tmp_path, cartpole):
    out = tmp_path / "g.yaml"
    assert cartpole("design", "--q", "5,1,0,0", "--rate", "250", "-o", str(out)).returncode == 0
    doc = yaml.safe_load(out.read_text())
    assert set(doc) == {"/**", "plant_node", "observer_node", "controller_node"}
    common = doc["/**"]["ros__parameters"]
    assert common["rate_hz"] == 250.0 and common["design"]["q"] == [5.0, 1.0, 0.0, 0.0]
    assert common["design"]["observer_poles"] == [-40.0, -41.0, -42.0, -43.0]
    assert common["design"]["rig_sha256"].startswith("sha256:") and len(common["design"]["rig_sha256"]) == 71
    assert len(doc["controller_node"]["ros__parameters"]["K"]) == 4
    g = load_gains(out)
    assert g["rate_hz"] == 250.0 and g["L"].shape == (4, 2)
    assert np.max(np.abs(np.linalg.eigvals(g["Ad"] - g["Bd"] @ g["K"].reshape(1, 4)))) < 1


def _mutated(tmp_path, fn):
    doc = yaml.safe_load((REPO / "config" / "gains.yaml").read_text())
    fn(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize(
    "mutate,words",
    [
        (lambda d: d["controller_node"]["ros__parameters"].update(K=[1.0, 2.0, 3.0]), "'K' must be a list of 4"),
        (lambda d: d["controller_node"]["ros__parameters"].update(K=[0.0, 0.0, 0.0, 0.0]), "K leaves the discrete closed loop unstable"),
        (lambda d: d["observer_node"]["ros__parameters"].update(L=[0.0] * 8), "L leaves the observer error unstable"),
        (lambda d: d["controller_node"]["ros__parameters"].update(Nbar=float("nan")), "'Nbar' must be a finite number"),
        (lambda d: d.pop("observer_node"), "observer_node"),
    ],
)
def test_bad_gains_file(tmp_path, mutate, words):
    with pytest.raises(CartpoleError, match=words):
        load_gains(_mutated(tmp_path, mutate))


def test_malformed_gains_yaml(tmp_path):
    path = tmp_path / "g.yaml"
    path.write_text("controller_node: {ros__parameters: {K: [1, 2\n")
    with pytest.raises(CartpoleError, match="malformed YAML"):
        load_gains(path)


@pytest.mark.parametrize(
    "args,words",
    [
        (["--q", "1,1,0"], "--q: expected 4 numbers"),
        (["--q", "1,a,0,0"], "--q: expected comma-separated numbers"),
        (["--observer-poles=-40,-41,-42"], "--observer-poles: expected 4"),
        (["--observer-poles=-40,-41,-42,5"], "observer poles must be 4 finite negative"),
        (["--r", "0"], "R must be"),
        (["--rate", "-5"], "loop rate"),
        (["--rig", "/nonexistent/rig.yaml"], "--rig /nonexistent/rig.yaml: no such rig file"),
        (["--rig", "no_such_rig"], "--rig no_such_rig: no rig of that name (available: paper_table1, quanser_ip02"),
    ],
)
def test_design_cli_bad_arguments(args, words, cartpole):
    proc = cartpole("design", *args)
    assert proc.returncode == 2
    assert words in proc.stderr and "Traceback" not in proc.stderr


def test_report_names_the_misprints(cartpole):
    proc = cartpole("design")
    assert proc.returncode == 0
    out = proc.stdout
    for needle in ("Open-loop poles", "5.3573", "5.3622", "Eq. (74) O", "l = 0.25 m", "q1 =   15", "eig(A - LC)"):
        assert needle in out, needle


def test_every_subcommand_has_help(cartpole):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert "design" in sub.choices
    for name in sub.choices:
        proc = cartpole(name, "--help")
        assert proc.returncode == 0 and "usage: cartpole " + name in proc.stdout, name


def test_cli_defaults_are_the_documented_ones(cartpole):
    """README/design.md: default q = (15, 1, 0, 0), R = 1, observer poles -40...-43, 500 Hz.

    Behaviour, not constants: `cartpole design --json` without options gives the same design as
    the documented values spelled out, and as the design module's own defaults (the CLI keeps a
    copy of them so that building the parser does not import python-control).
    """
    from cartpole_ros.core import design as core
    from cartpole_ros.core.rig import default_rig_path, load_rig

    plain = cartpole("design", "--json")
    spelled = cartpole("design", "--json", "--q", "15,1,0,0", "--r", "1", "--observer-poles=-40,-41,-42,-43",
                       "--rate", "500")
    assert plain.returncode == 0 and spelled.returncode == 0, plain.stderr + spelled.stderr
    a, b = json.loads(plain.stdout), json.loads(spelled.stdout)
    assert a == b
    other = json.loads(cartpole("design", "--json", "--q", "5,1,0,0").stdout)
    assert other["K"] != a["K"]  # the comparison can fail: another q gives another K
    d = core.design(load_rig(default_rig_path()))  # the module's defaults
    assert np.allclose(np.ravel(a["K"]), np.ravel(d.K), rtol=1e-12, atol=0)
