"""The wheel holds every subpackage and model file, and no generic top-level module leaks."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {"core": "flatslip/core", "plugins": "flatslip/plugins", "backends": "flatslip/backends", "models": "flatslip/models"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
        check=True, capture_output=True,
    )
    (path,) = out.glob("flatslip-*.whl")
    return zipfile.ZipFile(path)


def test_every_source_file_and_model_file_is_in_the_wheel(wheel):
    names = set(wheel.namelist())
    expected = []
    for folder, target in FOLDERS.items():
        for f in (ROOT / folder).rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts and f.suffix in {".py", ".urdf", ".xml", ".toml", ".md", ".typed"}:
                expected.append(f"{target}/{f.relative_to(ROOT / folder).as_posix()}")
    missing = [e for e in expected if e not in names]
    assert not missing, f"missing from the wheel: {missing}"
    assert any(n.endswith(".urdf") for n in names) and any(n.endswith(".xml") for n in names)


def test_no_generic_top_level_module(wheel):
    tops = {n.split("/")[0] for n in wheel.namelist() if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"flatslip"}, tops
    assert not any(n == "flatslip/__init__.py" for n in wheel.namelist()), "flatslip must stay a namespace"


def test_import_core_fails_outside_the_repo(tmp_path):
    proc = subprocess.run([sys.executable, "-P", "-c", "import core"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode != 0 and "ModuleNotFoundError" in proc.stderr
    proc = subprocess.run([sys.executable, "-P", "-c", "import flatslip.core, flatslip.models"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
