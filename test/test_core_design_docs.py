"""docs/design.md's quantisation table and "Kalman observer: 4x less voltage chatter" (no ROS).

The rows for the shipped 4096-count encoders (both observers) are simulated again with
scripts/quantisation_sweep.py, from the committed gains files (config/gains.yaml,
config/gains_kalman.yaml: the same on every machine), and must equal the committed table to the
printed digit; the
chatter claim is the ratio of the two rows' std u.  (The other six rows are the same code
with other encoder counts; the script prints all eight in about 10 s.)
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _sweep():
    spec = importlib.util.spec_from_file_location("quantisation_sweep", REPO / "scripts" / "quantisation_sweep.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _doc_rows() -> dict[tuple[str, str], str]:
    rows = {}
    for line in (REPO / "docs" / "design.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.strip().startswith("|") and len(cells) == 5 and cells[1] in ("place", "kalman"):
            rows[(cells[0], cells[1])] = ("| " + " | ".join(cells) + " |").replace("\u2212", "-")  # the doc prints a minus sign
    return rows


@pytest.mark.parametrize("observer", ["place", "kalman"])
def test_quantisation_table_rows(observer: str) -> None:
    doc = _doc_rows()
    assert len(doc) == 8, doc  # the table is still there, all eight rows
    assert _sweep().sweep_row(4096, observer) == doc[("4096", observer)]


def test_kalman_has_four_times_less_chatter() -> None:
    doc = _doc_rows()
    std_u = {obs: float(doc[("4096", obs)].strip("|").split("|")[4]) for obs in ("place", "kalman")}
    assert round(std_u["place"] / std_u["kalman"]) == 4  # "4x less voltage chatter" (0.679 / 0.170)
    text = " ".join((REPO / "docs" / "design.md").read_text().split())
    assert "Kalman observer (4× less voltage chatter)" in text
