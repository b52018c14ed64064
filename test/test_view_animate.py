"""`cartpole animate bags/demo -o demo.gif`: the frame count follows from the requested frame rate
and the run's duration, and a frame at a known instant shows the pendulum at the recorded angle.

The duration and the recorded angles are read here with the independent `mcap` readers
(mcap + mcap_ros2), not with cartpole_ros's bag code; the drawn angle is taken from the
drawing's own data (the rod's Line2D coordinates, the cart's Rectangle).

The GIF is drawn at 2 fps in `make test` (25 frames of the 12.3 s run: ~3 s) and at 10 fps in the
soak tier (124 frames: ~11 s); the count and each frame's duration follow from the rate either way."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from rosgraph import REPO

BAG = REPO / "bags" / "demo"


def _stamps_and_angles(topic):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with (BAG / "demo.mcap").open("rb") as fh:
        for _s, channel, _m, msg in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[topic]):
            st = msg.header.stamp
            names = list(msg.name)
            out.append((st.sec * 1_000_000_000 + st.nanosec, msg.position[names.index("cart")],
                        msg.position[names.index("pendulum")]))
    out.sort()
    return out


@pytest.fixture(scope="module")
def joint_stamps():
    return [s for s, _, _ in _stamps_and_angles("/cartpole/joint_states")]


@pytest.fixture(scope="module")
def truth():
    """The recorded /cartpole/true_state samples (stamp, x, theta), read once for the module."""
    return _stamps_and_angles("/cartpole/true_state")


@pytest.fixture(scope="module")
def demo_run():
    """(rig, the run as animate loads it), loaded once for the module; each test draws its own figure."""
    from cartpole_ros.tools.view.animate import load_run
    from cartpole_ros.tools.view.bridge import rig_from_params_file

    rig, ref0 = rig_from_params_file(BAG / "params.yaml")
    return rig, load_run(BAG, rig, ref0)


@pytest.mark.parametrize("fps", [2, pytest.param(10, marks=pytest.mark.soak)])
def test_gif_frame_count_is_fps_times_duration(tmp_path, joint_stamps, fps):
    from PIL import Image

    out = tmp_path / "demo.gif"
    done = subprocess.run([sys.executable, "-m", "cartpole_ros.cli.main", "animate", str(BAG), "-o", str(out),
                           "--fps", str(fps)], cwd=REPO, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no progress line: stderr is not a terminal here
    duration = (joint_stamps[-1] - joint_stamps[0]) / 1e9
    expected = math.floor(duration * fps) + 1
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        frames = gif.n_frames
        durations = []
        for k in range(frames):
            gif.seek(k)
            durations.append(gif.info["duration"])
    print(f"run {duration:.3f} s at {fps} fps -> {frames} frames (expected {expected}); {out.stat().st_size} bytes")
    assert frames == expected
    assert set(durations) == {1000 / fps}
    assert f"{expected} frames" in done.stdout


@pytest.mark.parametrize("at", [1.0, 3.3, 5.0, 8.75])
def test_frame_shows_the_recorded_angle(at, joint_stamps, truth, demo_run):
    from cartpole_ros.tools.view.animate import RigDrawing
    from cartpole_ros.tools.view.scene import geometry_from_rig

    rig, run = demo_run
    drawing = RigDrawing(run, geometry_from_rig(rig))
    drawing.draw(at)
    (bx0, bx1), (bz0, bz1) = drawing.rod.get_data()
    drawn_theta = math.atan2(bx1 - bx0, bz1 - bz0)  # from vertical, positive towards +x
    drawn_length = math.hypot(bx1 - bx0, bz1 - bz0)
    cart = drawing.cart
    drawn_x = cart.get_x() + cart.get_width() / 2

    # The recorded state at that instant: the latest /cartpole/true_state sample at or before
    # t0 + at, t0 = the first joint-state stamp (mcap's reading of the bag).
    t_abs = joint_stamps[0] + round(at * 1e9)
    stamps = np.array([s for s, _, _ in truth])
    i = int(np.searchsorted(stamps, t_abs, side="right")) - 1
    _, x_rec, theta_rec = truth[i]
    print(f"t = {at} s: drawn theta {drawn_theta:+.6f} rad, recorded {theta_rec:+.6f} rad; "
          f"drawn x {drawn_x:+.6f} m, recorded {x_rec:+.6f} m")
    assert drawn_theta == pytest.approx(theta_rec, abs=1e-9)
    assert drawn_x == pytest.approx(x_rec, abs=1e-9)
    assert drawn_length == pytest.approx(rig.l, abs=1e-12)  # to scale
    assert drawing.rig_ax.get_aspect() == 1.0
    assert bx0 == pytest.approx(drawn_x)  # the rod hangs on the cart
