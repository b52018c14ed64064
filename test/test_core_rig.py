"""config/rig.yaml loading: every bad input is refused naming the key and the file."""

import math
import subprocess
import sys

import pytest
import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import FIELDS, RigParams, load_rig
from rosgraph import REPO

RIG = REPO / "config" / "rigs" / "paper_table1.yaml"


def _write(tmp_path, data, name="rig.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def _good():
    return yaml.safe_load(RIG.read_text())


def test_shipped_rig_is_table_1():
    p = load_rig(RIG)
    assert (p.M, p.m, p.l, p.K_t, p.R_a, p.r_1, p.K_b, p.g) == (1.04, 0.19, 0.4, 0.01, 1.0, 0.1, 0.407, 9.81)
    assert p.voltage_limit == 12.0 and p.encoder_counts_cart == 4096 and p.encoder_counts_pendulum == 4096
    assert p.cart_viscous_friction == p.cart_coulomb_friction == p.noise_std_x == 0.0
    assert p == RigParams()
    # Eqs. (37)-(38)
    assert math.isclose(p.c1, 0.01 * 0.407 / (1.0 * 0.1**2)) and math.isclose(p.c2, 0.01 / (1.0 * 0.1))


def test_every_key_is_documented_in_the_file():
    text = RIG.read_text()
    for key in FIELDS:
        line = next(l for l in text.splitlines() if l.startswith(key + ":"))
        assert "#" in line, f"{key} has no comment"


@pytest.mark.parametrize(
    "key,value,words",
    [
        ("M", 0.0, "must be > 0"),
        ("m", -0.19, "must be > 0"),
        ("l", 0, "must be > 0"),
        ("R_a", -1.0, "must be > 0"),
        ("K_t", ".nan", "finite"),
        ("g", ".inf", "finite"),
        ("r_1", "'ten'", "must be a number"),
        ("encoder_counts_cart", 10.5, "whole number"),
        ("cart_viscous_friction", -0.1, ">= 0"),
        ("voltage_limit", "true", "must be a number"),
    ],
)
def test_bad_value_names_key_and_file(tmp_path, key, value, words):
    text = "\n".join(f"{k}: {value if k == key else v}" for k, v in _good().items())
    path = _write(tmp_path, text)
    with pytest.raises(CartpoleError) as err:
        load_rig(path)
    msg = str(err.value)
    assert str(path) in msg and f"'{key}'" in msg and words in msg


def test_unknown_key(tmp_path):
    data = _good() | {"mass_cart": 1.0}
    with pytest.raises(CartpoleError, match=r"unknown key\(s\) mass_cart"):
        load_rig(_write(tmp_path, data))


def test_missing_key(tmp_path):
    data = _good()
    del data["K_b"]
    with pytest.raises(CartpoleError, match=r"missing key\(s\) K_b"):
        load_rig(_write(tmp_path, data))


def test_malformed_yaml_and_missing_file(tmp_path):
    path = _write(tmp_path, "M: [1.04\nm: 0.19\n")
    with pytest.raises(CartpoleError, match="malformed YAML") as err:
        load_rig(path)
    assert str(path) in str(err.value)
    with pytest.raises(CartpoleError, match="cannot read rig file"):
        load_rig(tmp_path / "nope.yaml")
    with pytest.raises(CartpoleError, match="expected a mapping"):
        load_rig(_write(tmp_path, "- 1\n- 2\n", "list.yaml"))


def test_cli_exits_2_without_traceback(tmp_path):
    data = _good() | {"l": -0.4}
    path = _write(tmp_path, data)
    proc = subprocess.run(
        [sys.executable, "-m", "cartpole_ros.cli.main", "design", "--rig", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "'l'" in proc.stderr and str(path) in proc.stderr
