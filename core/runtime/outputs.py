"""Writing run outputs: atomic file replacement, JSON encoding of numpy values, and a
headless pyplot.

Every file a run or a tool writes goes through :func:`atomic_write`, so a reader (or a run
killed mid-write) only ever sees the old or the new complete file.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """``write(fileobj)`` into a temporary file next to ``path``, then replace ``path`` by it.

    The temporary file lives in the same folder (same filesystem, so ``os.replace`` is atomic)
    and is fsynced before the replace, so a crash cannot leave a renamed but empty or
    half-written file. The file gets the process's usual permissions (umask), like any
    other file it writes.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_write` of a UTF-8 text."""
    data = text.encode("utf-8")
    atomic_write(path, lambda fh: fh.write(data))


def _umask() -> int:
    # os.umask can only be read by setting it; set it back at once.
    mask = os.umask(0)
    os.umask(mask)
    return mask


def json_default(value: Any) -> Any:
    """``default=`` for :func:`json.dumps`: numpy scalars and arrays as Python values."""
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def to_jsonable(value: Any, nonfinite_as_none: bool = False) -> Any:
    """``value`` with dict keys as strings, tuples as lists and numpy values as Python ones.

    Args:
        value: Nested dicts, lists, tuples, numpy arrays and scalars.
        nonfinite_as_none: Replace nan and ±inf floats by ``None`` (strict JSON has no
            such numbers).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v, nonfinite_as_none) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, nonfinite_as_none) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), nonfinite_as_none) if nonfinite_as_none else value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if nonfinite_as_none and isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
