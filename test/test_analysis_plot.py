"""`cartpole plot` writes a PNG for a simulated run and for a bag without simulator topics."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_analysis_support import T0_NS, BagBuilder, one_line_error, run_main, simulated_bag  # noqa: E402

from cartpole_ros.design import design  # noqa: E402
from cartpole_ros.gains import write_gains  # noqa: E402
from cartpole_ros.rig import RigParams  # noqa: E402
from cartpole_ros.simulate import simulate  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 20_000, (path, len(data))


def test_plot_default_output(tmp_path: Path) -> None:
    d = design(RigParams())
    r = simulate(d, 2.0, lambda t: 0.2 if t >= 0.5 - 1e-9 else 0.0)
    bag = simulated_bag(tmp_path / "sim", d, r, reference=[(0.5, 0.2)])
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    code, out, err = run_main("plot", str(bag))
    assert code == 0, err
    assert out.strip() == f"wrote {bag / 'plot.png'}"
    _is_png(bag / "plot.png")


def test_plot_measurements_only(tmp_path: Path) -> None:
    """A real-rig bag (no true state, no estimate): still a figure, with -o."""
    b = BagBuilder()
    for i in range(500):
        st = T0_NS + i * 2_000_000
        b.measurement(st + 300_000, st, 0.1 * min(1.0, i / 200), 0.001)
        b.voltage(st + 900_000, st, 1.0)
    bag = b.write(tmp_path / "rig")
    out = tmp_path / "fig.png"
    code, text, err = run_main("plot", str(bag), "-o", str(out))
    assert code == 0, err
    assert "using the shipped" in err  # no params.yaml beside this bag
    _is_png(out)


@pytest.mark.parametrize("name, expect", [("fig.pdf", "PNG"), ("missing/fig.png", "does not exist")])
def test_plot_bad_output(tmp_path: Path, name: str, expect: str) -> None:
    b = BagBuilder()
    for i in range(10):
        b.measurement(T0_NS + i, T0_NS + i, 0.0, 0.0)
    bag = b.write(tmp_path / "b")
    one_line_error(*run_main("plot", str(bag), "-o", str(tmp_path / name))[::2], expect)
