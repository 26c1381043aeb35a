"""Plugin options from the command line (--set, --stack) on every command, and strict runs.

The closed-loop runs are 0.3-0.5 s of simulated time: enough for the WBC's gains to change the
torques from the first tick, and for a push scheduled later to be missed.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from flatslip.core import cli
from flatslip.core.cli._stack import load_stack_file
from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.session import EXIT_STATUS, STRICT_STATUS

QUICK = ["--duration", "0.3", "--no-plots", "--quiet"]


def flatslip(*args, cwd=None):
    return subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_run_set_changes_the_run_and_records_the_option(tmp_path):
    assert cli.main(["run", *QUICK, "--out", str(tmp_path / "ref")]) == 0
    assert cli.main(["run", *QUICK, "--set", "wbc.com_kp=40", "--set", "wbc.com_kd=12.5",
                     "--out", str(tmp_path / "soft")]) == 0
    ref, soft = (np.load(tmp_path / d / "log.npz") for d in ("ref", "soft"))
    assert len(ref["t"]) == len(soft["t"])
    assert np.abs(ref["tau"] - soft["tau"]).max() > 1e-3  # the gains reached the controller
    metrics = json.loads((tmp_path / "soft" / "metrics.json").read_text())
    assert metrics["plugin_options"] == {"wbc": {"com_kp": 40, "com_kd": 12.5}}
    assert json.loads((tmp_path / "ref" / "metrics.json").read_text())["plugin_options"] == {}


def test_a_stack_file_is_the_same_run_as_its_set_options(tmp_path):
    stack = tmp_path / "stack.toml"
    stack.write_text('backend = "mujoco"\n[wbc]\nname = "tsc_qp"\noptions = { com_kp = 40, com_kd = 30.0 }\n')
    # --set overrides the file's com_kd; the result is bitwise the run given by --set alone.
    assert cli.main(["run", *QUICK, "--stack", str(stack), "--set", "wbc.com_kd=12.5",
                     "--out", str(tmp_path / "file")]) == 0
    assert cli.main(["run", *QUICK, "--set", "wbc.com_kp=40", "--set", "wbc.com_kd=12.5",
                     "--out", str(tmp_path / "set")]) == 0
    a, b = (np.load(tmp_path / d / "log.npz") for d in ("file", "set"))
    np.testing.assert_array_equal(a["tau"], b["tau"])
    metrics = json.loads((tmp_path / "file" / "metrics.json").read_text())
    assert metrics["plugin_options"] == {"wbc": {"com_kp": 40, "com_kd": 12.5}}
    assert metrics["plugins"]["wbc"] == "tsc_qp"


@pytest.mark.parametrize("command", [
    ["run", "--duration", "0.3"],
    ["check", "tsc_qp", "--no-smoke"],
    ["bench", "--duration", "0.3", "--qp-duration", "0"],
    ["compare", "--duration", "0.3", "--no-open-loop"],
])
@pytest.mark.parametrize("option, words", [
    ("wbc.com_kpp=80", ["no option 'com_kpp'", "did you mean 'com_kp'", "accepted options", "com_kd"]),
    ("wbc.com_kp=\"fast\"", ["'com_kp' must be a float", "'fast'", "accepted options", "com_kd"]),
    ("wbc.fixed_base=1", ["'fixed_base' must be a bool", "accepted options"]),
    ("wcb.com_kp=80", ["unknown layer kind 'wcb'", "did you mean 'wbc'"]),
])
def test_bad_options_exit_2_naming_the_accepted_ones(tmp_path, capsys, command, option, words):
    out = tmp_path / "out"
    assert cli.main([*command, "--set", option, "--out", str(out)] if command[0] != "check"
                    else [*command, "--set", option]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not out.exists()  # nothing run, nothing written


def test_template_takes_options_and_refuses_layers_it_does_not_run(tmp_path, capsys):
    assert cli.main(["template", "--duration", "0.5", "--quiet", "--set", "mpc.fz_min=5.0",
                     "--out", str(tmp_path / "t")]) == 0
    assert json.loads((tmp_path / "t" / "metrics.json").read_text())["plugin_options"] == {"mpc": {"fz_min": 5.0}}
    assert cli.main(["template", "--set", "wbc.com_kp=1", "--out", str(tmp_path / "u")]) == 2
    assert "takes no wbc options" in capsys.readouterr().err
    assert cli.main(["template", "--set", "mpc.fz_min=\"x\"", "--out", str(tmp_path / "u")]) == 2
    assert "accepted options: state_weights" in capsys.readouterr().err


def test_stack_file_errors_are_bad_input(tmp_path):
    bad = tmp_path / "bad.toml"
    for text, words in [
        ("[wcb]\nname = 'x'\n", ["unknown layer kind 'wcb'", "did you mean 'wbc'"]),
        ("[wbc]\nnam = 'x'\n", ["no key 'nam'", "did you mean 'name'"]),
        ("[wbc]\noptions = 3\n", ["options must be a table"]),
        ("wbc = [1]\n", ["component name (string) or a table"]),
        ("[wbc\n", ["not valid TOML"]),
    ]:
        bad.write_text(text)
        with pytest.raises(InvalidInputError) as exc:
            load_stack_file(bad)
        assert all(w in str(exc.value) for w in words), str(exc.value)
    with pytest.raises(InvalidInputError, match="no such file"):
        load_stack_file(tmp_path / "missing.toml")


def test_strict_turns_a_failed_criterion_into_its_own_exit_status(tmp_path, capsys):
    # push-lateral pushes at 1.2 s: a 0.5 s run never applies it, a failed criterion.
    args = ["run", "--scenario", "push-lateral", "--duration", "0.5", "--no-plots", "--quiet"]
    assert cli.main([*args, "--out", str(tmp_path / "lax")]) == 0
    lax = json.loads((tmp_path / "lax" / "metrics.json").read_text())
    assert not lax["passed"] and not lax["strict"] and lax["status"] == 0
    assert any(not c["passed"] for c in lax["criteria"])
    capsys.readouterr()
    assert cli.main([*args, "--strict", "--out", str(tmp_path / "strict")]) == STRICT_STATUS == 5
    strict = json.loads((tmp_path / "strict" / "metrics.json").read_text())
    assert strict["status"] == 5 and strict["strict"] and strict["status_meaning"] == EXIT_STATUS[5]
    out = capsys.readouterr().out
    assert "[FAIL]" in out and "exit status 5" in out
    # A run whose criteria all pass (1.6 s: stances alternate, and flights 1 s after the start are
    # settled enough to judge) is 0 under --strict too.
    assert cli.main(["run", "--duration", "1.6", "--no-plots", "--quiet", "--strict",
                     "--out", str(tmp_path / "ok")]) == 0
    assert json.loads((tmp_path / "ok" / "metrics.json").read_text())["passed"]


def test_summary_reads_naturally(tmp_path, capsys):
    assert cli.main(["run", "--duration", "0.3", "--no-plots", "--quiet", "--out", str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "did not fall" in out and "[pass] no fall\n" in out
    assert "False" not in out and "fell == false" not in out
    assert "over the last 0.3 s" in out  # not "last 5 s" for a 0.3 s run


def test_run_help_documents_strict_and_the_stack_file():
    proc = flatslip("run", "--help")
    assert proc.returncode == 0
    assert "--strict" in proc.stdout and "--stack" in proc.stdout and "  5  a pass criterion failed" in proc.stdout


def test_check_takes_the_stack_files_options_of_its_kind(tmp_path, capsys):
    stack = tmp_path / "stack.toml"
    stack.write_text('[wbc]\nname = "tsc_qp"\noptions = { com_kp = 80.0 }\n[mpc.options]\nfz_min = 1.0\n')
    assert cli.main(["check", "tsc_qp", "--no-smoke", "--stack", str(stack)]) == 0
    assert "options com_kp=80.0" in capsys.readouterr().out  # the mpc's options are not the checked wbc's
    stack.write_text('[wbc.options]\ncom_kp = "stiff"\n')
    assert cli.main(["check", "tsc_qp", "--no-smoke", "--stack", str(stack)]) == 2
    assert "'com_kp' must be a float" in capsys.readouterr().err
    assert cli.main(["check", "tsc_qp", "--no-smoke", "--set", "mpc.fz_min=1"]) == 2
    assert "checks a wbc" in capsys.readouterr().err
