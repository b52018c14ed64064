"""``cartpole animate BAG``: the run as an animation (GIF with Pillow, MP4 with ffmpeg).

Left: the rig drawn to scale (rail and end stops, the cart, the rod of length l and the bob,
the reference as a marker) at the state of the run; right: x, theta and u, each drawn in full
(faint) with the part up to the frame's instant in colour and a cursor.

Time: t = 0 is the first /cartpole/joint_states sample (header stamp).  The run lasts
D = last stamp - first stamp; frame k shows t_k = k / fps for k = 0 .. floor(D * fps), so
``floor(D * fps) + 1`` frames, each 1/fps long.  Frame k draws the latest sample with
stamp <= t_k: the simulator's exact state (/cartpole/true_state) when the bag has it, else the
encoder readings.  (GIF stores frame durations in 1/100 s: an fps that does not divide 100 plays
slightly off; 10, 20, 25 and 50 are exact.)

Matplotlib draws each frame (Agg, no display); Pillow writes the GIF (one palette for the whole
run, so colours do not flicker); an MP4 is piped frame by frame to ``ffmpeg`` (libx264) when it
is installed.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.core.rig import RigParams
from cartpole_ros.tools.view.scene import RigGeometry, geometry_from_rig

DEFAULT_FPS = 20.0
FORMATS = (".gif", ".mp4")


class AnimateError(CartpoleError):
    """A bad option of ``cartpole animate``, a bag without joint states, no ffmpeg for MP4."""


@dataclass(frozen=True)
class RunData:
    """What is drawn, with t in seconds from the first joint-state sample."""

    t: np.ndarray  # drawn state's stamps
    x: np.ndarray
    theta: np.ndarray
    source: str  # topic the drawn state comes from
    t_u: np.ndarray
    u: np.ndarray
    t_r: np.ndarray  # reference changes (log time)
    r: np.ndarray
    duration: float  # s, last - first joint-state stamp
    voltage_limit: float


def frame_times(duration: float, fps: float) -> np.ndarray:
    """t_k = k / fps, k = 0 .. floor(duration * fps) (a tiny tolerance for float noise)."""
    n = int(math.floor(duration * fps + 1e-9)) + 1
    return np.arange(n, dtype=np.float64) / fps


def load_run(bagdir: str | os.PathLike, rig: RigParams, reference0: float | None = 0.0) -> RunData:
    from cartpole_ros.orchestration.bag.series import load_series

    s = load_series(bagdir)
    js = s.joint_states
    if len(js.t_stamp) < 2:
        raise AnimateError(f"{bagdir}: no /cartpole/joint_states to animate (need at least 2 samples)")
    t0 = int(js.t_stamp[0])
    if len(s.true_state.t_stamp) >= 2:
        ts, x, th, source = s.true_state.t_stamp, s.true_state.x, s.true_state.theta, "/cartpole/true_state"
    else:
        ts, x, th, source = js.t_stamp, js.x, js.theta, "/cartpole/joint_states"
    order = np.argsort(ts, kind="stable")
    vt = s.voltage_cmd.t_stamp
    vorder = np.argsort(vt, kind="stable")
    # The reference has no header: place its changes by log time relative to the first sample's log time.
    r_t = (s.reference.t_log - int(js.t_log[0])) / 1e9 if len(s.reference.t_log) else np.zeros(0)
    r_t = np.concatenate([[-np.inf], r_t]) if reference0 is not None else r_t
    r_v = np.concatenate([[reference0], s.reference.value]) if reference0 is not None else s.reference.value
    return RunData(
        t=(ts[order] - t0) / 1e9, x=x[order], theta=th[order], source=source,
        t_u=(vt[vorder] - t0) / 1e9, u=s.voltage_cmd.v[vorder],
        t_r=np.asarray(r_t, dtype=np.float64), r=np.asarray(r_v, dtype=np.float64),
        duration=(int(js.t_stamp.max()) - t0) / 1e9, voltage_limit=rig.voltage_limit,
    )


def _latest(t: np.ndarray, at: float) -> int:
    """Index of the latest sample with t <= at (0 before the first)."""
    return max(int(np.searchsorted(t, at, side="right")) - 1, 0)


class RigDrawing:
    """The figure and its artists; :meth:`draw` moves them to an instant."""

    def __init__(self, run: RunData, geom: RigGeometry, width_px: int = 640, height_px: int = 300, dpi: int = 80):
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.patches import Circle, Rectangle

        self.run, self.geom = run, geom
        self.fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        grid = self.fig.add_gridspec(3, 2, width_ratios=(1.35, 1.0), left=0.04, right=0.98, top=0.93, bottom=0.1,
                                     wspace=0.22, hspace=0.15)
        ax = self.rig_ax = self.fig.add_subplot(grid[:, 0])
        half = geom.rail_half_length
        top = geom.pivot_height + geom.rod_length
        ax.set_xlim(-half - 0.15, half + 0.15)
        ax.set_ylim(-0.25, top + 0.2)
        ax.set_aspect("equal")  # to scale: 1 m is 1 m in both directions
        ax.set_yticks([])
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x [m]", fontsize=7, labelpad=1)
        w, h = geom.rail_section
        ax.add_patch(Rectangle((-half - geom.stop_size[0], -h / 2), geom.rail_length, h, color="#8c9196"))
        for sign in (-1, 1):
            x0 = sign * half if sign > 0 else -half - geom.stop_size[0]
            ax.add_patch(Rectangle((x0, -h / 2), geom.stop_size[0], geom.stop_size[2], color="#cc3326"))
        cs = geom.cart_size
        self.cart = Rectangle((-cs[0] / 2, h / 2), cs[0], cs[2], color="#2673cc")
        ax.add_patch(self.cart)
        (self.rod,) = ax.plot([0, 0], [geom.pivot_height, top], color="#333333", lw=2.0, solid_capstyle="round")
        self.bob = Circle((0, top), geom.bob_diameter / 2, color="#f28c1a", zorder=5)
        ax.add_patch(self.bob)
        (self.ref_marker,) = ax.plot([0], [-0.12], marker="^", ms=8, color="#33bf4d", ls="none")
        self.clock = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=8, va="top")
        ax.set_title(f"cart-pole, to scale (l = {geom.rod_length:g} m)", fontsize=8)

        self.trace_axes = []
        self.traces = []
        self.cursors = []
        specs = ((run.t, run.x, "x [m]", "#2673cc"), (run.t, run.theta, "θ [rad]", "#f28c1a"),
                 (run.t_u, run.u, "u [V]", "#cc3326"))
        for row, (t, y, label, color) in enumerate(specs):
            tax = self.fig.add_subplot(grid[row, 1])
            tax.plot(t, y, color=color, alpha=0.2, lw=0.8)
            (trace,) = tax.plot([], [], color=color, lw=1.0)
            cursor = tax.axvline(0.0, color="#555555", lw=0.7)
            tax.set_xlim(0.0, max(run.duration, 1e-3))
            if len(y):
                lo, hi = float(np.min(y)), float(np.max(y))
                pad = 0.1 * (hi - lo) or 0.01
                tax.set_ylim(lo - pad, hi + pad)
            tax.set_ylabel(label, fontsize=7, labelpad=1)
            tax.tick_params(labelsize=6)
            if row < 2:
                tax.tick_params(labelbottom=False)
            else:
                tax.set_xlabel("t [s]", fontsize=7, labelpad=1)
            self.trace_axes.append(tax)
            self.traces.append((trace, t, y))
            self.cursors.append(cursor)

    def state_at(self, at: float) -> tuple[float, float, float]:
        """(x, theta, r) drawn at time ``at``."""
        i = _latest(self.run.t, at)
        j = _latest(self.run.t_r, at) if len(self.run.t_r) else None
        r = float(self.run.r[j]) if j is not None and len(self.run.r) else float("nan")
        return float(self.run.x[i]), float(self.run.theta[i]), r

    def draw(self, at: float) -> None:
        g = self.geom
        x, theta, r = self.state_at(at)
        cs = g.cart_size
        self.cart.set_x(x - cs[0] / 2)
        px, pz = x, g.pivot_height
        bx, bz = px + g.rod_length * math.sin(theta), pz + g.rod_length * math.cos(theta)
        self.rod.set_data([px, bx], [pz, bz])
        self.bob.center = (bx, bz)
        self.ref_marker.set_data([r], [-0.12])
        self.clock.set_text(f"t = {at:5.2f} s   x = {x:+.3f} m   θ = {theta:+.3f} rad")
        for (trace, t, y), cursor in zip(self.traces, self.cursors):
            n = int(np.searchsorted(t, at, side="right"))
            trace.set_data(t[:n], y[:n])
            cursor.set_xdata([at, at])
        self.canvas.draw()

    def rgb(self) -> tuple[bytes, int, int]:
        buf = np.asarray(self.canvas.buffer_rgba())
        h, w = buf.shape[:2]
        return buf[:, :, :3].tobytes(), w, h


@dataclass(frozen=True)
class AnimationResult:
    path: Path
    frames: int
    fps: float
    duration: float
    bytes: int
    source: str


def check_output(out: str | os.PathLike) -> Path:
    p = Path(out)
    if p.suffix.lower() not in FORMATS:
        raise AnimateError(f"-o {p}: unknown format {p.suffix or '(none)'!r} (use .gif or .mp4)")
    if p.suffix.lower() == ".mp4" and shutil.which("ffmpeg") is None:
        raise AnimateError(f"-o {p}: MP4 needs ffmpeg, which is not installed (e.g. apt-get install ffmpeg); "
                           "-o run.gif needs only Pillow")
    if not p.parent.is_dir():
        raise AnimateError(f"-o {p}: directory {p.parent} does not exist")
    return p


def animate_bag(bagdir: str | os.PathLike, out: str | os.PathLike, fps: float = DEFAULT_FPS,
                params: str | os.PathLike | None = None, width_px: int = 640, height_px: int = 300,
                progress=None) -> AnimationResult:
    if not (math.isfinite(fps) and 0 < fps <= 100):
        raise AnimateError(f"--fps: must be in (0, 100], got {fps!r}")
    out = check_output(out)
    bag = Path(bagdir)
    if not bag.is_dir():
        raise AnimateError(f"{bag}: not a bag directory")
    from cartpole_ros.tools.view.bridge import rig_from_params_file

    if params is None and (bag / "params.yaml").is_file():
        params = bag / "params.yaml"
    rig, ref0 = rig_from_params_file(params)
    run = load_run(bag, rig, ref0)
    drawing = RigDrawing(run, geometry_from_rig(rig), width_px, height_px)
    times = frame_times(run.duration, fps)
    if out.suffix.lower() == ".gif":
        _write_gif(drawing, times, fps, out, progress)
    else:
        _write_mp4(drawing, times, fps, out, progress)
    return AnimationResult(out, len(times), fps, run.duration, out.stat().st_size, run.source)


def _write_gif(drawing: RigDrawing, times, fps, out: Path, progress) -> None:
    from PIL import Image

    frames = []
    # One palette for the run, from the last frame (every trace drawn in full colour there).
    drawing.draw(float(times[-1]))
    data, w, h = drawing.rgb()
    palette = Image.frombytes("RGB", (w, h), data).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
    for k, at in enumerate(times):
        drawing.draw(float(at))
        data, w, h = drawing.rgb()
        img = Image.frombytes("RGB", (w, h), data)
        frames.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
        if progress:
            progress(k + 1, len(times))
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=1000.0 / fps, loop=0, optimize=False)


def _write_mp4(drawing: RigDrawing, times, fps, out: Path, progress) -> None:
    drawing.draw(float(times[0]))
    _, w, h = drawing.rgb()
    # libx264 with yuv420p needs even sizes.
    cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p",
           "-c:v", "libx264", str(out)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for k, at in enumerate(times):
            drawing.draw(float(at))
            proc.stdin.write(drawing.rgb()[0])
            if progress:
                progress(k + 1, len(times))
        proc.stdin.close()
    except BrokenPipeError:
        pass
    err = proc.stderr.read().decode(errors="replace")
    if proc.wait() != 0:
        raise AnimateError(f"-o {out}: ffmpeg failed: {' '.join(err.split())[:300]}")


def main_line(result: AnimationResult) -> str:
    return (f"wrote {result.path}: {result.frames} frames at {result.fps:g} fps ({result.duration:.2f} s of run, "
            f"{result.bytes / 1e6:.2f} MB; drawn from {result.source})")


if __name__ == "__main__":  # pragma: no cover
    print(main_line(animate_bag(sys.argv[1], sys.argv[2])))
