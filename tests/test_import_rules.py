"""The import rules of flatslip's packages, enforced on the source by an AST scan.

Every ``.py`` file under ``core/``, ``plugins/``, ``backends/`` and ``models/`` is parsed, and
every import in it is collected, those inside functions included (``import``, ``from ... import``,
relative imports resolved, and ``importlib.import_module`` / ``__import__`` of a constant name):

(a) ``flatslip.core`` never imports ``flatslip.plugins`` or ``flatslip.backends``: the benchmarks,
    the conformance kit and the CLI get reference components through the registry.
(b) ``flatslip.plugins`` never imports ``flatslip.backends``: controllers do not know the
    simulator.
(c) No module imports a private name (leading underscore) from a flatslip module outside its
    own package. A module of ``core/`` or ``models/`` may take private names from modules of
    its own package (and its subpackages); each module of ``plugins/`` and ``backends/`` is one
    plugin, registered on its own as a third-party distribution would be, so it takes no private
    name from another: a helper plugins share is public in a module both import.
(d) Nothing imports ``core``, ``plugins``, ``backends`` or ``models`` as top-level names (they
    exist only as ``flatslip.*``; tests and examples are scanned too).

Each rule is also shown failing on a small synthetic source checked by the same functions.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The folders mapped to ``flatslip.<folder>`` (pyproject.toml, [tool.setuptools.package-dir]).
PACKAGES = ("core", "plugins", "backends", "models")
#: Folders whose imports rule (d) scans as well.
OTHER_SOURCES = ("tests", "examples")
BARE_TOP_LEVEL = frozenset(PACKAGES)

#: Known violations of rule (c), as (importing module, imported module, name); each entry is
#: "mended by the lead" and removed once mended (a listed import that no longer exists fails).
ALLOWED_PRIVATE_IMPORTS: frozenset[tuple[str, str, str]] = frozenset()


@dataclass(frozen=True)
class Import:
    """One import in a module.

    Attributes:
        line: Line number.
        module: The imported module, absolute (``from a.b import c`` -> ``a.b``).
        name: The name taken from it (``c``), or ``None`` for ``import a.b``.
        bare: True when written as an absolute import (not relative), so its first component is
            what the interpreter looks up at top level.
    """

    line: int
    module: str
    name: str | None = None
    bare: bool = True

    @property
    def target(self) -> str:
        """The dotted name this import reaches: ``module``, or ``module.name`` (which may be a
        submodule, as in ``from flatslip import plugins``)."""
        return self.module if self.name is None else f"{self.module}.{self.name}"


def module_name(path: Path) -> tuple[str, bool]:
    """``(dotted module name, is_package)`` of a file under one of :data:`PACKAGES`."""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(["flatslip", *parts]), is_package


def imports(source: str, module: str = "flatslip.core.x", is_package: bool = False) -> list[Import]:
    """Every import in ``source`` as the module ``module`` runs it (relative ones resolved)."""
    package = module if is_package else module.rpartition(".")[0]
    out: list[Import] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [Import(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out += [
                Import(node.lineno, target, alias.name, bare=not node.level) for alias in node.names
            ]
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            fn = node.func
            called = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
            if called in ("import_module", "__import__") and not node.args[0].value.startswith("."):
                out.append(Import(node.lineno, node.args[0].value))
    return out


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def layer_violations(module: str, found: list[Import]) -> list[str]:
    """Rules (a) and (b): what ``module`` may not import, by the folder it lives in."""
    if _within(module, "flatslip.core"):
        banned = ("flatslip.plugins", "flatslip.backends")
    elif _within(module, "flatslip.plugins"):
        banned = ("flatslip.backends",)
    else:
        return []
    return [
        f"{module}:{imp.line} imports {imp.target}"
        for imp in found
        if any(_within(imp.target, b) for b in banned)
    ]


def _owner(module: str, is_package: bool) -> str:
    """The package whose private names ``module`` may use (rule (c))."""
    if _within(module, "flatslip.plugins") or _within(module, "flatslip.backends"):
        return module
    return module if is_package else module.rpartition(".")[0]


def private_violations(
    module: str, found: list[Import], is_package: bool = False
) -> list[tuple[str, str, str, int]]:
    """Rule (c): ``(module, imported module, private name, line)`` for each private name taken
    from a flatslip module outside ``module``'s own package."""
    owner = _owner(module, is_package)
    out = []
    for imp in found:
        name = imp.name
        if (
            name is None
            or not name.startswith("_")
            or (name.startswith("__") and name.endswith("__"))
        ):
            continue
        if _within(imp.module, "flatslip") and not _within(imp.module, owner):
            out.append((module, imp.module, name, imp.line))
    return out


def bare_violations(module: str, found: list[Import]) -> list[str]:
    """Rule (d): imports of ``core``, ``plugins``, ``backends`` or ``models`` as top-level names."""
    return [
        f"{module}:{imp.line} imports {imp.module}"
        for imp in found
        if imp.bare and imp.module.split(".")[0] in BARE_TOP_LEVEL
    ]


def _package_files() -> list[Path]:
    return sorted(p for folder in PACKAGES for p in (REPO / folder).rglob("*.py"))


def _scanned() -> list[tuple[str, bool, list[Import]]]:
    out = []
    for path in _package_files():
        module, is_package = module_name(path)
        out.append(
            (module, is_package, imports(path.read_text(encoding="utf-8"), module, is_package))
        )
    return out


SCANNED = _scanned()


# ---------------------------------------------------------------------------------------------
# The rules on flatslip's own source
# ---------------------------------------------------------------------------------------------
def test_every_package_is_scanned():
    modules = {m for m, _, _ in SCANNED}
    assert {
        "flatslip.core",
        "flatslip.core.conformance",
        "flatslip.core.benchmark.mpc",
        "flatslip.core.cli.slip",
        "flatslip.plugins.planners.raibert",
        "flatslip.backends.mujoco_backend",
        "flatslip.models",
    } <= modules
    assert sum(len(found) for _, _, found in SCANNED) > 500


def test_core_imports_no_plugin_or_backend_and_plugins_no_backend():
    bad = [v for module, _, found in SCANNED for v in layer_violations(module, found)]
    assert not bad, "get reference components through the registry instead:\n" + "\n".join(bad)


def test_no_private_name_is_imported_from_another_package():
    found = {
        v[:3]: v[3]
        for module, is_package, imps in SCANNED
        for v in private_violations(module, imps, is_package)
    }
    bad = [
        f"{m}:{line} imports {name} from {src}"
        for (m, src, name), line in found.items()
        if (m, src, name) not in ALLOWED_PRIVATE_IMPORTS
    ]
    assert not bad, "make the name public in a module both import:\n" + "\n".join(bad)
    stale = sorted(ALLOWED_PRIVATE_IMPORTS - set(found))
    assert not stale, f"mended: remove from ALLOWED_PRIVATE_IMPORTS: {stale}"


def test_no_bare_top_level_package_names():
    bad = [v for module, _, found in SCANNED for v in bare_violations(module, found)]
    for folder in OTHER_SOURCES:
        for path in sorted((REPO / folder).rglob("*.py")):
            name = str(path.relative_to(REPO))
            bad += bare_violations(name, imports(path.read_text(encoding="utf-8"), "tests.x"))
    assert not bad, "import flatslip.<package>, never the bare folder name:\n" + "\n".join(bad)


# ---------------------------------------------------------------------------------------------
# Each rule can fail: synthetic sources through the same scan
# ---------------------------------------------------------------------------------------------
IN_A_FUNCTION = """
def run():
    from flatslip.plugins.planners.flat_slip import FlatSlipPlanner
    return FlatSlipPlanner()
"""


@pytest.mark.parametrize(
    "source",
    [
        IN_A_FUNCTION,
        "import flatslip.backends.mujoco_backend as mj",
        "from flatslip import plugins",
        "from flatslip.backends import mujoco_backend",
        "import importlib\nimportlib.import_module('flatslip.plugins.mpc.srb_convex')",
        "from ...plugins.mpc import srb_convex",  # relative, from flatslip.core.benchmark.mpc
    ],
)
def test_rule_a_fails_on_core_importing_a_plugin_or_backend(source):
    module = "flatslip.core.benchmark.mpc"
    assert layer_violations(module, imports(source, module))


def test_rule_b_fails_on_a_plugin_importing_a_backend():
    source = "def f():\n    from flatslip.backends.mujoco_backend import MujocoBackend\n"
    assert layer_violations(
        "flatslip.plugins.wbc.tsc_qp", imports(source, "flatslip.plugins.wbc.tsc_qp")
    )
    # What the rules allow: plugins use plugins, core and models; core uses core and models.
    allowed = (
        "from flatslip.plugins.planners.flat_slip import FlatSlipPlanner\n"
        "from flatslip.core.types import RobotState"
    )
    assert not layer_violations("flatslip.plugins.planners.raibert", imports(allowed))
    assert not layer_violations(
        "flatslip.core.cli.slip", imports("from flatslip.models import load_robot")
    )
    assert not layer_violations(
        "flatslip.backends.mujoco_backend", imports("import flatslip.plugins")
    )


def test_rule_c_fails_on_a_private_name_from_another_package():
    raibert = "flatslip.plugins.planners.raibert"
    source = (
        "def foothold():\n"
        "    from flatslip.plugins.planners.flat_slip_value import _validate, predict_flight\n"
    )
    assert private_violations(raibert, imports(source, raibert)) == [
        (raibert, "flatslip.plugins.planners.flat_slip_value", "_validate", 2)
    ]
    kit = "flatslip.core.conformance"
    assert private_violations(
        kit, imports("from flatslip.core.registry import _accepted_options", kit, True), True
    )
    assert private_violations(
        "flatslip.core.cli.slip",
        imports("from ..runtime.runner import _sensor_model", "flatslip.core.cli.slip"),
    )
    # Allowed: within its own package, dunders, public names, other projects' private names.
    assert not private_violations(
        "flatslip.core.runtime.session",
        imports("from flatslip.core.runtime.runner import _sensor_model"),
    )
    assert not private_violations(
        "flatslip.core.runtime.session",
        imports("from .runner import _sensor_model", "flatslip.core.runtime.session"),
    )
    assert not private_violations(
        raibert,
        imports(
            "from flatslip.plugins.planners.raibert import _x\n"
            "from __future__ import annotations\n"
            "from flatslip.core.registry import get_registry\n"
            "from numpy.linalg import _umath_linalg"
        ),
    )


@pytest.mark.parametrize(
    "source",
    [
        "import core",
        "import core.types",
        "from models import load_robot",
        "def f():\n    from plugins.wbc import tsc_qp",
        "from backends import mujoco_backend",
        "import importlib\nimportlib.import_module('core.registry')",
    ],
)
def test_rule_d_fails_on_a_bare_top_level_name(source):
    assert bare_violations("flatslip.plugins.x", imports(source, "flatslip.plugins.x"))


def test_rule_d_allows_the_flatslip_names_and_relative_imports():
    source = (
        "import flatslip.core\nfrom flatslip.models import load_robot\n"
        "from . import core\nimport coreutils"
    )
    assert not bare_violations("flatslip.plugins.x", imports(source, "flatslip.plugins.x"))
