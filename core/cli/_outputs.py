"""Output folders of the commands that write one run (``run``, ``template``, ``compare``): a
folder that already holds a run is refused unless ``--overwrite`` is given, which first removes
that run's outputs, so that a new metrics.json never sits next to an old run's figures or video.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from flatslip.core.errors import InvalidInputError

#: Files that mark a folder as holding a run (any one of them).
RUN_MARKERS = ("metrics.json", "log.npz", "compare.json", "report.md")
#: What ``--overwrite`` removes from the folder: flatslip's outputs, nothing else.
OUTPUT_PATTERNS = ("metrics.json", "log.npz", "*.png", "*.mp4", "*.html", ".*.tmp", "compare.json", "report.md",
                   "open_loop.npz")


def add_overwrite_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="write into an --out folder that holds another run, removing that run's outputs first "
                        "(without it such a folder is refused, exit status 2)")


def prepare_out(out: Path, overwrite: bool, subfolders: tuple[str, ...] = ()) -> Path:
    """Create ``out``; refuse (or, with ``overwrite``, clear) a folder holding another run.

    Args:
        out: The output folder.
        overwrite: Remove the old run's outputs (:data:`OUTPUT_PATTERNS`, and the
            ``subfolders`` a compare writes per backend) instead of refusing.
        subfolders: Sub-folders that belong to the run (removed with ``overwrite``).

    Raises:
        InvalidInputError: The folder holds a run and ``overwrite`` is false, or it cannot be
            created.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {str(out)!r} is a file; give a folder")
    held = [m for m in RUN_MARKERS if (out / m).exists()] if out.is_dir() else []
    if held and not overwrite:
        raise InvalidInputError(f"--out {str(out)!r} holds another run ({held[0]}); give a new folder, or "
                                f"--overwrite to replace that run (its outputs are removed first)")
    if held:
        for pattern in OUTPUT_PATTERNS:
            for path in out.glob(pattern):
                if path.is_file():
                    path.unlink()
        for name in subfolders:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"--out {str(out)!r} cannot be created: {exc}") from None
    return out
