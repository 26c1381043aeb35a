"""``flatslip replay RUN_DIR``: watch a ``flatslip run`` output folder.

``--video FILE.mp4`` renders it offscreen (MuJoCo's renderer on EGL: no GPU or display
needed), ``--html FILE.html`` writes a self-contained interactive 3D replay (meshcat), and
``--viewer`` plays it in MuJoCo's passive viewer when a display is present. With none of the
three, ``RUN_DIR/replay.mp4`` and ``RUN_DIR/replay.html`` are written.

Exit status: 0 done; 2 bad input (no run log, bad option values); 3 rendering failed or no
display for ``--viewer``.
"""

from __future__ import annotations

import os

# Before anything imports mujoco: MuJoCo reads MUJOCO_GL at import (see flatslip.core.analysis.replay).
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def add_parser(subparsers) -> None:
    """Register the ``replay`` subcommand."""
    p = subparsers.add_parser(
        "replay",
        help="render a run folder to an mp4 and an interactive HTML page, or watch it live",
        description="Replay a `flatslip run` output folder (its log.npz): an mp4 rendered offscreen, a "
                    "self-contained interactive 3D HTML page, or MuJoCo's live viewer.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a `flatslip run` output folder (or a log.npz file)")
    p.add_argument("--video", metavar="FILE.mp4", default=None, help="write an mp4 rendered offscreen")
    p.add_argument("--html", metavar="FILE.html", default=None, help="write an interactive 3D replay (one HTML file)")
    p.add_argument("--viewer", action="store_true", help="play it in MuJoCo's viewer (needs a display)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second of the video and HTML (default 30)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed, 1 = real time (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress output while rendering")
    p.add_argument("--size", default="640x480", help="video size WIDTHxHEIGHT in pixels (default 640x480)")
    p.set_defaults(func=cmd_replay)


def _size(text: str) -> tuple[int, int]:
    from flatslip.core.errors import InvalidInputError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InvalidInputError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InvalidInputError(f"--size must be between 16x16 and 4096x4096 pixels, got {text!r}")
    return w, h


def _title(run_dir: Path) -> str:
    metrics = run_dir / "metrics.json" if run_dir.is_dir() else run_dir.parent / "metrics.json"
    try:
        m = json.loads(metrics.read_text())
        return f"flatslip replay: {m.get('backend')} / {m.get('scenario')}"
    except (OSError, ValueError):
        return f"flatslip replay: {run_dir}"


def cmd_replay(args: argparse.Namespace) -> int:
    """The ``flatslip replay`` command; returns the exit status."""
    from flatslip.core.analysis import replay as R
    from flatslip.core.errors import InvalidInputError

    if not (args.fps > 0 and args.speed > 0):
        raise InvalidInputError(f"--fps and --speed must be > 0, got {args.fps} and {args.speed}")
    width, height = _size(args.size)
    run_dir = Path(args.run_dir)
    log = R.load_log(run_dir)
    video, html = args.video, args.html
    if not (video or html or args.viewer):
        base = run_dir if run_dir.is_dir() else run_dir.parent
        video, html = base / "replay.mp4", base / "replay.html"
    if args.viewer:
        R.require_display("--viewer")  # before minutes of rendering, not after
    if video:
        t0 = time.perf_counter()
        from flatslip.core.cli._progress import frame_progress

        path = R.render_video(log, video, fps=args.fps, width=width, height=height, speed=args.speed,
                              progress=None if args.quiet else frame_progress("video"))
        if not args.quiet:
            print(file=sys.stderr)
        print(f"video: {path} ({width}x{height}, {args.fps:g} fps, {time.perf_counter() - t0:.1f} s to render)")
    if html:
        path = R.write_html(log, html, fps=args.fps, speed=args.speed, title=_title(run_dir))
        print(f"html: {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained)")
    if args.viewer:
        R.view_log(log, speed=args.speed)
    return 0
