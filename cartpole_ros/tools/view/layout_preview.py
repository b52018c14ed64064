"""A picture of the shipped Foxglove layout's panels, drawn with matplotlib -- not a Foxglove screenshot.

The Foxglove app (or Lichtblick) cannot run on the machine the docs were made on, so the docs'
picture of the layout is this rendering: it walks the layout JSON (splits with their
proportions, panels with their configs) and draws each panel from messages a Foxglove client
decoded from the live view (the JSON lines of test/js/foxglove_client.mjs):

* ``Plot``: every series of the panel's ``paths`` (message path ``/topic.field[index]``, its
  label and colour), against the messages' log time (the layout asks for ``receiveTime``), over
  the panel's sliding window (``followingViewWidth`` s) ending at the last message;
* ``ThreeDee``: the entities of the last ``foxglove.SceneUpdate`` on the panel's visible scene
  topics, seen from the side (the x-z plane of the ``rail`` frame; Foxglove draws them in 3D);
* ``DiagnosticsSummary``: the newest status of each (hardware id, name) on ``topicToRender``,
  sorted by level when ``sortByLevel`` says so.

Only what the layout defines is drawn, so the picture shows what importing the layout gives,
in matplotlib's style.  Foxglove's own panels look different; the image says so in its banner.

    python -m cartpole_ros.tools.view.layout_preview CAPTURE.jsonl [-o layout.png] [--layout FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path
from typing import Any, Iterable

from cartpole_ros.core.errors import CartpoleError

BANNER = ("matplotlib rendering of the panels defined in foxglove/cartpole_layout.json, drawn from messages "
          "served by `cartpole view` (not a Foxglove screenshot)")
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
_PATH = re.compile(r"^(?P<field>[A-Za-z_][A-Za-z0-9_]*)(?:\[(?P<index>\d+)\])?$")


class LayoutPreviewError(CartpoleError):
    """A capture or layout that cannot be drawn (names the file and what is wrong)."""


# --------------------------------------------------------------------------- functional core
def load_capture(path: str | os.PathLike) -> list[dict]:
    """The decoded messages of a capture: {"topic", "receiveNs", "message"} per JSON line."""
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        raise LayoutPreviewError(f"{p}: cannot read the capture: {exc.strerror or exc}") from None
    out = []
    for n, line in enumerate(lines, 1):
        if not line.startswith("{"):
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise LayoutPreviewError(f"{p}:{n}: not JSON: {exc.msg}") from None
        if "topic" in rec and "message" in rec:
            out.append(rec)
    if not out:
        raise LayoutPreviewError(f"{p}: no decoded messages (expected foxglove_client.mjs JSON lines)")
    return out


def panels(node: dict, box=(0.0, 0.0, 1.0, 1.0)) -> Iterable[tuple[dict, tuple[float, float, float, float]]]:
    """(panel, (left, bottom, width, height) in figure fractions) for every panel of a layout tree,
    splits divided by their items' proportions ("row": side by side, "column": top to bottom)."""
    if node.get("type") == "panel":
        yield node, box
        return
    if node.get("type") != "split":
        raise LayoutPreviewError(f"layout: unknown node type {node.get('type')!r}")
    items = node["items"]
    total = sum(float(i.get("proportion", 1.0)) for i in items)
    left, bottom, width, height = box
    offset = 0.0
    for item in items:
        share = float(item.get("proportion", 1.0)) / total
        if node["direction"] == "row":
            sub = (left + offset * width, bottom, share * width, height)
        else:  # column: the first item on top
            sub = (left, bottom + height - (offset + share) * height, width, share * height)
        offset += share
        yield from panels(item["content"], sub)


def split_path(path: str, topics: Iterable[str]) -> tuple[str, list[tuple[str, int | None]]]:
    """'/a/b.field[2].sub' -> ('/a/b', [('field', 2), ('sub', None)]), the topic being the longest
    known topic name the path starts with."""
    best = max((t for t in topics if path.startswith(t + ".")), key=len, default=None)
    if best is None:
        raise LayoutPreviewError(f"layout: series {path!r}: its topic is not in the capture")
    fields = []
    for part in path[len(best) + 1:].split("."):
        m = _PATH.match(part)
        if not m:
            raise LayoutPreviewError(f"layout: series {path!r}: cannot read the message path part {part!r}")
        fields.append((m["field"], int(m["index"]) if m["index"] is not None else None))
    return best, fields


def resolve(message: Any, fields: list[tuple[str, int | None]]) -> float | None:
    value = message
    for name, index in fields:
        if not isinstance(value, dict) or name not in value:
            return None
        value = value[name]
        if index is not None:
            if not isinstance(value, list) or index >= len(value):
                return None
            value = value[index]
    return float(value) if isinstance(value, (int, float)) else None


def series(records: list[dict], path: str) -> tuple[list[int], list[float]]:
    """(log times ns, values) of one plot series."""
    topics = {r["topic"] for r in records}
    topic, fields = split_path(path, topics)
    t, v = [], []
    for r in records:
        if r["topic"] == topic:
            value = resolve(r["message"], fields)
            if value is not None:
                t.append(int(r["receiveNs"]))
                v.append(value)
    return t, v


def rotate(q: dict, v: tuple[float, float, float]) -> tuple[float, float, float]:
    """v rotated by the unit quaternion q ({x, y, z, w})."""
    x, y, z, w = (float(q.get(k, 0.0)) for k in "xyzw")
    vx, vy, vz = v
    # t = 2 q_vec x v; v' = v + w t + q_vec x t
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def _xz(p: dict) -> tuple[float, float]:
    return float(p.get("x", 0.0)), float(p.get("z", 0.0))


def _rgba(c: dict | None) -> tuple[float, float, float, float]:
    c = c or {}
    return (float(c.get("r", 0.5)), float(c.get("g", 0.5)), float(c.get("b", 0.5)), float(c.get("a", 1.0)) or 1.0)


# --------------------------------------------------------------------------- drawing
def _draw_plot(ax, panel: dict, records: list[dict], t0_ns: int) -> None:
    cfg = panel.get("config", {})
    t_end = max(int(r["receiveNs"]) for r in records)
    width = float(cfg.get("followingViewWidth", 0) or 0)
    start = t_end - int(width * 1e9) if width else None
    for s in cfg.get("paths", []):
        t, v = series(records, s["value"])
        keep = [(a, b) for a, b in zip(t, v) if start is None or a >= start]
        ax.plot([(a - t0_ns) / 1e9 for a, _ in keep], [b for _, b in keep], color=s.get("color"),
                label=s.get("label", s["value"]), lw=1.2, marker="o" if len(keep) < 5 else None, ms=3)
    if start is not None:
        ax.set_xlim((start - t0_ns) / 1e9, (t_end - t0_ns) / 1e9)
    ax.set_ylabel(cfg.get("yAxisLabel", ""))
    ax.set_xlabel("receive time, s", fontsize=7)
    if cfg.get("showLegend", True):
        ax.legend(loc="upper left", fontsize=7, ncol=3, frameon=False)
    ax.grid(alpha=0.3)


def _last(records: list[dict], topics: Iterable[str]) -> dict | None:
    topics = set(topics)
    found = [r for r in records if r["topic"] in topics]
    return found[-1] if found else None


def _draw_scene(ax, panel: dict, records: list[dict]) -> None:
    from matplotlib import patches

    cfg = panel.get("config", {})
    visible = [t for t, s in cfg.get("topics", {}).items() if s.get("visible", True)]
    rec = _last(records, visible)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"x in frame {cfg.get('followTf', '?')!r}, m (side view)")
    ax.set_ylabel("z, m")
    if rec is None:
        ax.text(0.5, 0.5, f"no message on {visible}", ha="center", transform=ax.transAxes)
        return
    for ent in rec["message"].get("entities", []):
        for cube in ent.get("cubes", []):
            cx, cz = _xz(cube["pose"]["position"])
            sx, sz = float(cube["size"]["x"]), float(cube["size"]["z"])
            ax.add_patch(patches.Rectangle((cx - sx / 2, cz - sz / 2), sx, sz, color=_rgba(cube.get("color"))))
        for cyl in ent.get("cylinders", []):
            cx, cz = _xz(cyl["pose"]["position"])
            ax_x, _, ax_z = rotate(cyl["pose"]["orientation"], (0.0, 0.0, 1.0))  # a cylinder's axis is its local z
            h = float(cyl["size"]["z"]) / 2
            ax.plot([cx - h * ax_x, cx + h * ax_x], [cz - h * ax_z, cz + h * ax_z], color="0.35",
                    lw=max(1.5, 200 * float(cyl["size"]["x"])), solid_capstyle="butt")
        for sph in ent.get("spheres", []):
            cx, cz = _xz(sph["pose"]["position"])
            ax.add_patch(patches.Circle((cx, cz), float(sph["size"]["x"]) / 2, color=_rgba(sph.get("color"))))
        for arr in ent.get("arrows", []):
            px, pz = _xz(arr["pose"]["position"])
            dx, _, dz = rotate(arr["pose"]["orientation"], (1.0, 0.0, 0.0))  # an arrow points along its local x
            length = float(arr.get("shaftLength", 0)) + float(arr.get("headLength", 0))
            ax.annotate("", xy=(px + length * dx, pz + length * dz), xytext=(px, pz),
                        arrowprops=dict(arrowstyle="-|>", color=_rgba(arr.get("color")), lw=2))
        for txt in ent.get("texts", []):
            px, pz = _xz(txt["pose"]["position"])
            ax.text(px, pz, txt.get("text", ""), color=_rgba(txt.get("color")), ha="center", fontsize=8)
    ax.autoscale_view()
    ax.margins(0.05)
    ax.grid(alpha=0.2)


def _draw_diagnostics(ax, panel: dict, records: list[dict]) -> None:
    cfg = panel.get("config", {})
    ax.axis("off")
    topic = cfg.get("topicToRender", "/diagnostics")
    latest: dict[tuple[str, str], dict] = {}  # as the panel does: the newest status of each (hardware id, name)
    for r in records:
        if r["topic"] == topic:
            for st in r["message"].get("status", []):
                latest[(st.get("hardware_id", ""), st.get("name", ""))] = st
    if not latest:
        ax.text(0.5, 0.5, "no diagnostics", ha="center", transform=ax.transAxes)
        return
    status = sorted(latest.values(), key=lambda s: s.get("name", ""))
    if cfg.get("sortByLevel"):
        status.sort(key=lambda s: -int(s.get("level", 0)))
    rows = [[LEVELS.get(int(s.get("level", 0)), str(s.get("level"))), s.get("name", ""), s.get("message", "")[:48]]
            for s in status]
    if rows:
        table = ax.table(cellText=rows, colLabels=["level", "name", "message"], loc="upper center",
                         cellLoc="left", colWidths=[0.12, 0.36, 0.52])
        table.auto_set_font_size(False)
        table.set_fontsize(7)
        table.scale(1.0, 1.1)


DRAWERS = {"Plot": "_draw_plot", "ThreeDee": "_draw_scene", "DiagnosticsSummary": "_draw_diagnostics"}


def render(layout: dict, records: list[dict], size=(16.0, 10.0), banner: str = BANNER):
    """The figure: one axes per panel of ``layout`` at its place, titled with the panel's title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=size)
    fig.text(0.5, 0.985, banner, ha="center", va="top", fontsize=9, style="italic", color="0.3")
    t0 = min(int(r["receiveNs"]) for r in records)
    pad_x, pad_y, top = 0.045, 0.05, 0.95
    for panel, (left, bottom, width, height) in panels(layout["content"]):
        kind = panel.get("panelType")
        if kind not in DRAWERS:
            raise LayoutPreviewError(f"layout: panel type {kind!r} cannot be drawn (known: {', '.join(DRAWERS)})")
        ax = fig.add_axes([left + pad_x, bottom * top + pad_y, width - 1.4 * pad_x, height * top - 1.7 * pad_y])
        ax.set_title(f"{panel.get('title', kind)}  [{kind}]", fontsize=9, loc="left")
        ax.set_gid(f"panel:{kind}:{panel.get('title', '')}")
        if kind == "Plot":
            _draw_plot(ax, panel, records, t0)
        elif kind == "ThreeDee":
            _draw_scene(ax, panel, records)
        else:
            _draw_diagnostics(ax, panel, records)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cartpole_ros.tools.view.layout_preview",
                                 description="draw the shipped layout's panels from a Foxglove client's capture")
    ap.add_argument("capture", help="JSON lines of test/js/foxglove_client.mjs")
    ap.add_argument("-o", "--output", default="layout.png")
    ap.add_argument("--layout", default=None, help="layout JSON (default: the shipped one)")
    args = ap.parse_args(argv)
    try:
        from cartpole_ros.tools.view.layout import shipped_layout_path

        layout_path = Path(args.layout) if args.layout else shipped_layout_path()
        try:
            layout = json.loads(layout_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise LayoutPreviewError(f"--layout {layout_path}: cannot read it: {getattr(exc, 'strerror', None) or exc}") \
                from None
        fig = render(layout, load_capture(args.capture))
        try:
            fig.savefig(args.output, dpi=90)
        except OSError as exc:
            raise LayoutPreviewError(f"-o {args.output}: cannot write: {exc.strerror or exc}") from None
    except CartpoleError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
