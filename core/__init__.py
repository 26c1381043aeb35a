"""flatslip's core: interfaces, data types, conventions, the plugin registry and the CLI."""

from flatslip.core.errors import (
    DuplicateComponentError,
    FlatslipError,
    FlatslipWarning,
    InvalidInputError,
    SimulationError,
    SolverError,
    UnknownComponentError,
)
from flatslip.core.registry import Registry, get_registry

__version__ = "0.1.0"

__all__ = [
    "DuplicateComponentError",
    "FlatslipError",
    "FlatslipWarning",
    "InvalidInputError",
    "Registry",
    "SimulationError",
    "SolverError",
    "UnknownComponentError",
    "get_registry",
    "__version__",
]
