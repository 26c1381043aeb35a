"""The linter is part of the test command: ruff with the rule set of pyproject.toml
([tool.ruff.lint]) over the whole repository, so CI fails on a lint error as on a test."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_passes():
    pytest.importorskip("ruff", reason="ruff is in the [test] extra: pip install -e '.[test]'")
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_rule_set_includes_the_banned_imports():
    """The banned top-level imports (TID251) fire: a bare ``import core`` is an error."""
    pytest.importorskip("ruff")
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--stdin-filename",
                           str(ROOT / "plugins" / "example.py"), "-"],
                          input="import core\n\nprint(core)\n", capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 1 and "TID251" in proc.stdout, proc.stdout + proc.stderr
