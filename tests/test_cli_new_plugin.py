"""`flatslip new-plugin KIND NAME [DIR]`: the skeleton installs, registers and conforms as generated.

The installed test follows tests/test_example_plugin.py: pip install (no deps) into the test
environment from the written folder, the installed `flatslip` command in a subprocess (entry
points read afresh), uninstall at the end. The other kinds are checked in-process on the
generated module (imported from its src folder, registered on a private registry).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from flatslip.core import cli
from flatslip.core.cli.new_plugin import SKELETON_KINDS, write_skeleton
from flatslip.core.conformance import check_component
from flatslip.core.registry import Registry

BIN = Path(sys.executable).parent


def _env() -> dict:
    env = dict(os.environ)
    for var in ("FLATSLIP_DISABLE_PLUGIN_AUTOLOAD", "FLATSLIP_LOAD_PLUGINS", "PYTHONPATH"):
        env.pop(var, None)
    return env


def _run(args, cwd, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def test_generated_skeleton_installs_and_passes_flatslip_check(tmp_path):
    name = "skeleton_wbc_under_test"
    dist = "flatslip-" + name.replace("_", "-")
    proc = _run([str(BIN / "flatslip"), "new-plugin", "wbc", name, str(tmp_path)], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    root = tmp_path / dist
    assert {p.name for p in root.iterdir()} >= {"pyproject.toml", "README.md", "src", "tests"}
    assert f'{name} = "flatslip_{name}.plugin"' in (root / "pyproject.toml").read_text()
    assert "parametrize_with_checks" in (root / "tests" / f"test_{name}.py").read_text()
    try:
        metadata.distribution(dist)
        pytest.fail(f"{dist} is installed before the test")
    except metadata.PackageNotFoundError:
        pass
    proc = _run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", str(root)], cwd=root)
    assert proc.returncode == 0, f"pip install failed:\n{proc.stdout}\n{proc.stderr}"
    try:
        proc = _run([str(BIN / "flatslip"), "plugins", "--json", "--kind", "wbc"], cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        rows = [r for r in json.loads(proc.stdout) if r["name"] == name]
        assert rows == [{"kind": "wbc", "name": name, "distribution": dist, "version": "0.1.0"}]
        proc = _run([str(BIN / "flatslip"), "check", name, "--backends", "mujoco"], cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "conforms" in proc.stdout and "check_closed_loop[mujoco]" in proc.stdout and "FAIL" not in proc.stdout
        # The generated test (the kit without the closed loop) passes too.
        proc = _run([sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider", "tests"],
                    cwd=root)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    finally:
        proc = _run([sys.executable, "-m", "pip", "uninstall", "--yes", "--quiet", dist], cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("kind", [k for k in SKELETON_KINDS if k != "wbc"])
def test_every_kind_skeleton_conforms(tmp_path, kind, monkeypatch):
    name = f"skel_{kind}"
    root = write_skeleton(kind, name, tmp_path)
    monkeypatch.syspath_prepend(str(root / "src"))
    module = importlib.import_module(f"flatslip_{name}.plugin")
    reg = Registry(autoload=False)
    reg.register_plugin(module, distribution=root.name, version="0.1.0")
    info = reg.get(kind, name)
    results = check_component(info, smoke=False, registry=reg)
    assert results and all(r.ok for r in results), [(r.check, r.message) for r in results if not r.ok]


def test_bad_input_exits_2(tmp_path, capsys):
    assert cli.main(["new-plugin", "wcb", "x", str(tmp_path)]) == 2
    assert "did you mean 'wbc'" in capsys.readouterr().err
    assert cli.main(["new-plugin", "backend", "x", str(tmp_path)]) == 2
    assert "mujoco_backend" in capsys.readouterr().err
    assert cli.main(["new-plugin", "wbc", "My-WBC", str(tmp_path)]) == 2
    assert "Python identifier" in capsys.readouterr().err
    assert cli.main(["new-plugin", "wbc", "tsc_qp", str(tmp_path)]) == 2  # taken
    assert "already registered" in capsys.readouterr().err
    assert cli.main(["new-plugin", "wbc", "fresh", str(tmp_path)]) == 0
    assert cli.main(["new-plugin", "wbc", "fresh", str(tmp_path)]) == 2  # exists: nothing overwritten
    assert "exists already" in capsys.readouterr().err
