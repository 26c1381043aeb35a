"""Progress lines on stderr: a bar that fills to the end, the rate and an ETA."""

from __future__ import annotations

import sys
import time

BAR_CELLS = 30


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 60}:{seconds % 60:02d}"


def progress_line(label: str, t: float, duration: float, elapsed: float) -> str:
    """``label [#####.....] 1.50/3.00 s (0.8x real time, ETA 0:02)`` for a run at ``t`` of
    ``duration`` simulated seconds after ``elapsed`` wall seconds. The bar is full at the end
    (rounded, not truncated), and the ETA assumes the rate so far."""
    frac = min(max(t / duration, 0.0), 1.0) if duration > 0 else 1.0
    cells = int(round(BAR_CELLS * frac))
    rate = t / elapsed if elapsed > 0 else 0.0
    eta = (duration - t) / rate if rate > 0 and t < duration else 0.0
    tail = f"ETA {_clock(eta)}" if t < duration else f"took {_clock(elapsed)}"
    return (f"{label} [{'#' * cells}{'.' * (BAR_CELLS - cells)}] {t:5.2f}/{duration:.2f} s "
            f"({rate:.1f}x real time, {tail})")


def frame_progress(label: str, wall: float | None = None, stream=None):
    """A ``progress(done, total)`` callback drawing ``label [####....] 120/300 frames (ETA 0:07)``."""
    start = time.perf_counter() if wall is None else wall
    stream = stream or sys.stderr

    def progress(done: int, total: int) -> None:
        elapsed = time.perf_counter() - start
        frac = done / total if total else 1.0
        cells = int(round(BAR_CELLS * frac))
        eta = elapsed / done * (total - done) if done else 0.0
        print(f"\r{label} [{'#' * cells}{'.' * (BAR_CELLS - cells)}] {done}/{total} frames "
              f"(ETA {_clock(eta)})", end="", file=stream, flush=True)

    return progress
