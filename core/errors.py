"""Exceptions and warnings raised by flatslip.

Every error flatslip raises derives from :class:`FlatslipError`, so callers can
catch the library's failures without catching unrelated ones. Backend and
solver exceptions are re-raised as flatslip errors so that no third-party
exception type leaks through the public API.
"""

from __future__ import annotations


class FlatslipError(Exception):
    """Base class of every error raised by flatslip."""


class InvalidInputError(FlatslipError, ValueError):
    """An argument has the wrong shape, type, units or range.

    The message names the argument, what was received and what would be valid.
    """


class UnknownComponentError(FlatslipError, KeyError):
    """A component name is not registered for the requested layer kind."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class UnknownOptionError(InvalidInputError):
    """A component was given an option its factory does not accept (bad input)."""


def did_you_mean(name: str, choices) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``choices`` to ``name``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


class DuplicateComponentError(FlatslipError):
    """Two plugins registered the same (kind, name)."""


class SolverError(FlatslipError):
    """A numerical solver failed (infeasible QP, non-convergence, ...)."""


class SimulationError(FlatslipError):
    """A simulator backend failed or diverged."""


class FlatslipWarning(UserWarning):
    """Warnings issued by flatslip (for example a plugin that failed to load)."""


def check_shape(name: str, value, shape: tuple[int, ...], owner: str = ""):
    """Return ``value`` as a float array of ``shape`` or raise :class:`InvalidInputError`.

    Args:
        name: Argument name used in the message.
        value: Array-like to check.
        shape: Expected shape.
        owner: Optional component or function name prefixed to the message.
    """
    import numpy as np

    prefix = f"{owner}: " if owner else ""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{prefix}{name} must be a float array of shape {shape}, got {value!r}") from exc
    if arr.shape != tuple(shape):
        raise InvalidInputError(f"{prefix}{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{prefix}{name} must be finite, got {arr}")
    return arr


class PluginError(FlatslipError):
    """A plugin broke its contract during a run: it raised, or returned non-finite values or
    wrong shapes.

    Attributes:
        layer: ``"stance_planner"``, ``"foothold_planner"``, ``"mpc"``, ``"wbc"``,
            ``"estimator"``, ``"controller"`` or ``"backend"``.
        kind: ``"exception"``, ``"non_finite"`` or ``"bad_shape"``.
    """

    def __init__(self, layer: str, kind: str, message: str):
        super().__init__(message)
        self.layer = layer
        self.kind = kind


def check_output(layer: str, name: str, value, shape: tuple[int, ...] | None = None):
    """Return a plugin's output ``value`` as a float array, or raise :class:`PluginError`.

    Used on the outputs of plugins during a run: a wrong shape is kind ``"bad_shape"``, a NaN
    or infinite entry kind ``"non_finite"``.

    Args:
        layer: The plugin's layer (``"mpc"``, ``"wbc"``, ...), for the message and the event.
        name: What the value is (``"MPCSolution.forces"``).
        value: Array-like.
        shape: Expected shape, or None to check finiteness only.
    """
    import numpy as np

    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PluginError(layer, "bad_shape", f"{layer} returned {name} = {value!r}, not a float array") from None
    if shape is not None and arr.shape != tuple(shape):
        raise PluginError(layer, "bad_shape", f"{layer} returned {name} of shape {arr.shape}; expected {tuple(shape)}")
    if not np.all(np.isfinite(arr)):
        raise PluginError(layer, "non_finite", f"{layer} returned non-finite {name}: {arr}")
    return arr
