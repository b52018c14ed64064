"""The docs' picture of the layout (cartpole_ros/tools/view/layout_preview.py) draws exactly the shipped
layout's panels and series, from the messages given -- checked on a capture made here, against
the layout JSON read here and values computed here."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cartpole_ros.tools.view import layout_preview as lp

REPO = Path(__file__).resolve().parent.parent
LAYOUT = json.loads((REPO / "foxglove" / "cartpole_layout.json").read_text())
L_ROD = 0.4


def _walk(node):
    if node["type"] == "panel":
        return [node]
    return [p for item in node["items"] for p in _walk(item["content"])]


def _stamp(ns):
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def _capture():
    """20 s at 10 Hz: x = 0.01 k, theta = 0.001 k; a scene at the end; three diagnostics."""
    recs = []
    t0 = 1_700_000_000 * 10**9
    for k in range(200):
        t = t0 + k * 100_000_000
        x, th = 0.01 * k, 0.001 * k
        recs.append({"topic": "/cartpole/joint_states", "receiveNs": t,
                     "message": {"header": {"stamp": _stamp(t)}, "name": ["cart", "pendulum"], "position": [x, th]}})
        recs.append({"topic": "/cartpole/state_estimate", "receiveNs": t + 1,
                     "message": {"position": [x + 0.001, th - 0.0005]}})
        recs.append({"topic": "/cartpole/voltage_cmd", "receiveNs": t + 2, "message": {"effort": [math.sin(k / 10)]}})
        recs.append({"topic": "/cartpole/view/derived", "receiveNs": t + 3,
                     "message": {"error_x": -0.001, "error_theta": 0.0005, "voltage_limit": 12.0,
                                 "minus_voltage_limit": -12.0}})
    recs.append({"topic": "/cartpole/reference", "receiveNs": t0 + 15 * 10**9, "message": {"data": 0.3}})
    x, th = 1.99, 0.05
    q = {"x": 0.0, "y": math.sin(th / 2), "z": 0.0, "w": math.cos(th / 2)}
    centre = {"x": x + L_ROD / 2 * math.sin(th), "y": 0.0, "z": 0.1 + L_ROD / 2 * math.cos(th)}
    recs.append({"topic": "/cartpole/scene", "receiveNs": t0 + 199 * 100_000_000 + 5, "message": {"entities": [
        {"id": "cart", "cubes": [{"pose": {"position": {"x": x, "y": 0.0, "z": 0.05},
                                           "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                                  "size": {"x": 0.2, "y": 0.1, "z": 0.1}, "color": {"r": 0, "g": 0, "b": 1, "a": 1}}]},
        {"id": "pendulum", "cylinders": [{"pose": {"position": centre, "orientation": q},
                                          "size": {"x": 0.01, "y": 0.01, "z": L_ROD}}]}]}})
    for level, name in ((0, "plant_node"), (2, "observer_node"), (1, "controller_node")):
        recs.append({"topic": "/diagnostics", "receiveNs": t0 + 10**9 + level,
                     "message": {"status": [{"level": level, "name": name, "message": f"m{level}", "hardware_id": ""}]}})
    return recs


@pytest.fixture(scope="module")
def figure():
    fig = lp.render(LAYOUT, _capture())
    yield fig
    import matplotlib.pyplot as plt

    plt.close(fig)


def _axes(fig, kind, title):
    found = [ax for ax in fig.axes if ax.get_gid() == f"panel:{kind}:{title}"]
    assert len(found) == 1, [ax.get_gid() for ax in fig.axes]
    return found[0]


def test_one_axes_per_panel_of_the_layout(figure):
    panels = _walk(LAYOUT["content"])
    gids = sorted(ax.get_gid() for ax in figure.axes if (ax.get_gid() or "").startswith("panel:"))
    assert gids == sorted(f"panel:{p['panelType']}:{p['title']}" for p in panels)
    assert {p["panelType"] for p in panels} == {"ThreeDee", "Plot", "DiagnosticsSummary"}
    assert any("not a Foxglove screenshot" in t.get_text() for t in figure.texts)


def test_plots_draw_every_series_of_the_layout_over_its_window(figure):
    for panel in (p for p in _walk(LAYOUT["content"]) if p["panelType"] == "Plot"):
        ax = _axes(figure, "Plot", panel["title"])
        labels = [line.get_label() for line in ax.get_lines()]
        assert labels == [s["label"] for s in panel["config"]["paths"]], panel["title"]
    ax = _axes(figure, "Plot", "cart position")
    x_line = ax.get_lines()[0]
    width = 10.0  # the layout's followingViewWidth, checked next
    assert all(p["config"]["followingViewWidth"] == width for p in _walk(LAYOUT["content"]) if p["panelType"] == "Plot")
    # samples k with t >= t_end - 10 s: k = 99 .. 199 (t_end = 19.9 s + 3 ns on the derived channel)
    ys = list(x_line.get_ydata())
    assert ys == pytest.approx([0.01 * k for k in range(100, 200)])
    assert list(x_line.get_xdata()) == pytest.approx([0.1 * k for k in range(100, 200)], abs=1e-6)
    # the reference's one message (at 15 s) lies inside the window: drawn
    assert list(ax.get_lines()[2].get_ydata()) == [0.3]
    volt = _axes(figure, "Plot", "motor voltage").get_lines()
    assert list(volt[1].get_ydata()) == [12.0] * 100 and list(volt[2].get_ydata()) == [-12.0] * 100


def test_scene_panel_draws_the_last_scene_from_the_side(figure):
    from matplotlib.patches import Rectangle

    ax = _axes(figure, "ThreeDee", "rig")
    cart = [p for p in ax.patches if isinstance(p, Rectangle)]
    assert len(cart) == 1
    assert cart[0].get_x() + cart[0].get_width() / 2 == pytest.approx(1.99)
    (rod,) = [line for line in ax.get_lines()]
    (x0, x1), (z0, z1) = rod.get_xdata(), rod.get_ydata()
    assert math.atan2(x1 - x0, z1 - z0) == pytest.approx(0.05, abs=1e-12)  # theta from the drawn rod
    assert math.hypot(x1 - x0, z1 - z0) == pytest.approx(L_ROD)
    assert (x0, z0) == pytest.approx((1.99, 0.1))  # the pivot on the cart


def test_diagnostics_table_sorted_by_level(figure):
    ax = _axes(figure, "DiagnosticsSummary", "diagnostics")
    (table,) = ax.tables
    cells = table.get_celld()
    rows = sorted({r for r, _ in cells if r > 0})
    assert [(cells[r, 0].get_text().get_text(), cells[r, 1].get_text().get_text()) for r in rows] == [
        ("ERROR", "observer_node"), ("WARN", "controller_node"), ("OK", "plant_node")]


def test_bad_capture_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "c.jsonl"
    bad.write_text("{not json\n")
    assert lp.main([str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and "not JSON" in err
    assert lp.main([str(tmp_path / "missing.jsonl")]) == 2
    assert "missing.jsonl" in capsys.readouterr().err


def test_shipped_preview_image_exists():
    from PIL import Image

    with Image.open(REPO / "docs" / "view" / "layout_preview.png") as im:
        assert im.size[0] >= 1000 and im.size[1] >= 600
