"""`cartpole plot`: the figure's content, checked on the matplotlib Figure object
(`bag_figure`), against values computed here from the simulation the bag was made from;
and the PNG it writes, for a simulated run and for a bag without simulator topics."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_analysis_support import T0_NS, BagBuilder, one_line_error, run_main, simulated_bag  # noqa: E402

from cartpole_ros.core.design import design  # noqa: E402
from cartpole_ros.core.gains import write_gains  # noqa: E402
from cartpole_ros.core.rig import RigParams  # noqa: E402
from cartpole_ros.core.simulate import simulate  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> None:
    """A PNG of the documented size: 11 x 12.5 in at 150 dpi (read back with Pillow)."""
    from PIL import Image

    assert path.read_bytes()[:8] == PNG_MAGIC, path
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (1650, 1875), im.size


def test_figure_content(tmp_path: Path) -> None:
    """docs/bags.md: four panels; x with the 2 % band after the step and the settling time; the
    voltage with its ±limit; the estimation error with a short initial transient clipped and its
    peak noted."""
    import numpy as np
    from matplotlib.collections import PolyCollection

    from cartpole_ros.orchestration.bag.plotting import bag_figure

    d = design(RigParams())
    r = simulate(d, 8.0, lambda t: 0.2 if t >= 0.5 - 1e-9 else 0.0)  # settles within 8 s
    r.estimate[:5, 0] += 0.05  # a 50 mm estimation transient over the first 5 samples (10 ms)
    bag = simulated_bag(tmp_path / "sim", d, r, reference=[(0.5, 0.2)])
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    fig = bag_figure(bag)
    ax_x, ax_th, ax_u, ax_e = fig.axes  # four panels, nothing else
    assert len(fig.axes) == 4

    t = np.arange(r.t.size) / d.rate_hz
    lines = {ln.get_label(): ln for ln in ax_x.get_lines()}
    assert np.array_equal(lines["true x"].get_ydata(), r.state[:, 0])
    assert np.allclose(lines["true x"].get_xdata(), t, atol=1e-12)
    assert np.array_equal(lines["measured x (encoder)"].get_ydata(), r.measured[:, 0])
    # the 2 % band: from the step (t = 0.5 s) to the end, final value +- 2 % of the step
    after = t >= 0.5 - 1e-12
    xa = r.state[after, 0]
    final = xa[-round(0.05 * xa.size):].mean()
    half = 0.02 * abs(final - xa[0])
    (band,) = [c for c in ax_x.collections if isinstance(c, PolyCollection)]
    assert band.get_label() == "2 % band of the final value"
    verts = band.get_paths()[0].vertices
    assert verts[:, 1].min() == pytest.approx(final - half, abs=1e-12)
    assert verts[:, 1].max() == pytest.approx(final + half, abs=1e-12)
    assert verts[:, 0].min() == pytest.approx(0.5, abs=1e-9) and verts[:, 0].max() == pytest.approx(t[-1])
    # the settling line: after it the true x stays inside the band, just before it it was outside
    (settle,) = [ln for ln in ax_x.get_lines() if ln.get_linestyle() == ":"]
    ts = float(settle.get_xdata()[0])
    assert np.all(np.abs(r.state[t > ts, 0] - final) <= half)
    assert abs(r.state[t <= ts, 0][-1] - final) > half
    assert [tx.get_text() for tx in ax_x.texts] == [f"settled {ts - 0.5:.2f} s after the step"]

    # the voltage panel: the command and the rig's +-12 V limit
    ulines = {ln.get_label(): ln for ln in ax_u.get_lines()}
    assert np.array_equal(ulines["voltage command u"].get_ydata()[:-1], r.voltage)
    limits = sorted(float(ln.get_ydata()[0]) for ln in ax_u.get_lines() if ln.get_linestyle() == "--")
    assert limits == [-12.0, 12.0]

    # the estimation error panel: clipped to the rest, the transient's peak written out
    err_mm = (r.estimate[:, 0] - r.state[:, 0]) * 1e3
    lo, hi = ax_e.get_ylim()
    assert hi < 0.5 * abs(err_mm).max() and -lo < 0.5 * abs(err_mm).max()  # the 50 mm peak is off scale
    assert hi >= np.abs(err_mm[5:]).max() and -lo >= np.abs(err_mm[5:]).max()  # the rest is on scale
    (note,) = [tx.get_text() for tx in ax_e.texts if "off scale" in tx.get_text()]
    assert f"x error {err_mm[np.argmax(np.abs(err_mm))]:.3g} mm" in note
    # the pendulum panel: the true angle
    th = {ln.get_label(): ln for ln in ax_th.get_lines()}
    assert np.array_equal(th[r"true $\theta$"].get_ydata(), r.state[:, 1])


def test_no_clipping_without_a_transient(tmp_path: Path) -> None:
    """The same run without the transient: the error panel keeps matplotlib's own limits, no note."""
    from cartpole_ros.orchestration.bag.plotting import bag_figure

    d = design(RigParams())
    r = simulate(d, 2.0, lambda t: 0.2 if t >= 0.5 - 1e-9 else 0.0, initial_state=(0.0, 0.0, 0.0, 0.0))
    bag = simulated_bag(tmp_path / "sim", d, r, reference=[(0.5, 0.2)])
    write_gains(d, bag / "params.yaml", "config/rig.yaml", "test")
    ax_e = bag_figure(bag).axes[3]
    assert not [tx for tx in ax_e.texts if "off scale" in tx.get_text()]
    err_mm = (r.estimate[:, 0] - r.state[:, 0]) * 1e3
    lo, hi = ax_e.get_ylim()
    assert lo <= err_mm.min() and hi >= err_mm.max()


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
