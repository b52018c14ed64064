"""``cartpole animate BAG``: the run as a GIF (Pillow) or MP4 (ffmpeg)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    from cartpole_ros.tools.view.animate import DEFAULT_FPS

    p = sub.add_parser(
        "animate",
        help="animate a recorded run: the cart and pendulum to scale, x, theta, u beside it (GIF or MP4)",
        description="Draws the run of a bag frame by frame: the rig to scale (rail, end stops, cart, rod, bob, "
        "reference marker) at the recorded state, and the x, theta and u traces up to that instant. Frame k shows "
        "t = k/FPS after the first joint-state sample: floor(duration x FPS) + 1 frames. GIF needs only Pillow; "
        "MP4 needs ffmpeg.",
    )
    p.add_argument("bag", metavar="BAG", help="bag directory (as written by cartpole record / launch --record)")
    p.add_argument("-o", "--output", metavar="FILE", default=None,
                   help="run.gif or run.mp4 (default: BAG/animation.gif)")
    p.add_argument("--fps", type=float, default=DEFAULT_FPS, help="frames per second (default %(default)g)")
    p.add_argument("--params", metavar="FILE",
                   help="parameter file with the rig.* values (default: BAG/params.yaml, else the package's)")
    p.add_argument("--size", metavar="WxH", default="640x300", help="frame size in pixels (default %(default)s)")
    p.set_defaults(func=run)


def _size(text: str) -> tuple[int, int]:
    from cartpole_ros.tools.view.animate import AnimateError

    w, sep, h = text.lower().partition("x")
    try:
        wi, hi = int(w), int(h)
        if not sep or wi < 100 or hi < 80 or wi > 4000 or hi > 4000:
            raise ValueError
    except ValueError:
        raise AnimateError(f"--size: expected WIDTHxHEIGHT in pixels (100..4000 x 80..4000), got {text!r}") from None
    return wi, hi


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from cartpole_ros.orchestration.progress import Progress
    from cartpole_ros.tools.view.animate import animate_bag, main_line

    w, h = _size(args.size)
    out = args.output or str(Path(args.bag) / "animation.gif")
    with Progress("animate", unit="frames") as bar:
        result = animate_bag(args.bag, out, fps=args.fps, params=args.params, width_px=w, height_px=h,
                             progress=bar.update)
    print(main_line(result))
    return 0
