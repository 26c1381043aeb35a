"""The user docs say what the code does: every scenario key is documented, and the documented
stack file loads."""

from __future__ import annotations

import re
from pathlib import Path

from flatslip.core.cli._stack import load_stack_file
from flatslip.core.runtime import scenarios as S

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_every_scenario_key_is_in_the_reference():
    text = (DOCS / "scenarios.md").read_text()
    documented = set(re.findall(r"^\| `([a-z_]+)` \|", text, re.M))
    assert S._TOP_KEYS | S._SPEED_KEYS | S._PUSH_KEYS <= documented, sorted(
        (S._TOP_KEYS | S._SPEED_KEYS | S._PUSH_KEYS) - documented)
    # The documented ranges are the code's.
    for name, (lo, hi) in {"duration": S.DURATION_RANGE, "apex": S.APEX_RANGE, "speed": S.SPEED_RANGE}.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| `{name}` |"))
        assert f"{lo:g} to {hi:g}" in row, row
    assert f"magnitude <= {S.IMPULSE_MAX:g}" in text


def test_the_documented_scenario_and_stack_files_load(tmp_path):
    for doc, fence in (("scenarios.md", 0), ("stack-files.md", 1)):
        text = (DOCS / doc).read_text()
        block = re.findall(r"```toml\n(.*?)```", text, re.S)[0]
        path = tmp_path / f"doc{fence}.toml"
        path.write_text(block)
        if doc == "scenarios.md":
            sc = S.scenario_from_toml(path)
            assert sc.duration == 6.0 and len(sc.pushes) == 1
        else:
            names, options = load_stack_file(path)
            assert names == {"backend": "mujoco", "wbc": "tsc_qp"}
            assert options == {"wbc": {"com_kp": 60.0, "com_kd": 16.0}, "mpc": {"fz_min": 5.0}}
