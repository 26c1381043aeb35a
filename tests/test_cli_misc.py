"""Small command-line conveniences: --version, "did you mean", no PyBullet banner, duplicate
registrations listed by `flatslip plugins`."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import metadata

import pytest

from flatslip.core import cli


def flatslip(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-P", "-m", "flatslip.core.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=env)


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"flatslip {metadata.version('flatslip')}"


@pytest.mark.parametrize("args, hint", [
    (["run", "--scenario", "push-laterl"], "did you mean 'push-lateral'"),
    (["run", "--wbc", "tsc_q"], "did you mean 'tsc_qp'"),
    (["run", "--set", "wcb.com_kp=1"], "did you mean 'wbc'"),
    (["check", "tsc_q"], "did you mean 'tsc_qp'"),
    (["check", "tsc_qp", "--kind", "wbcc"], "did you mean 'wbc'"),
    (["plugins", "--kind", "wbcc"], "did you mean 'wbc'"),
    (["template", "--mpc", "srb_convx"], "did you mean 'srb_convex'"),
    (["bench", "--backend", "mujoko"], "did you mean 'mujoco'"),
])
def test_near_miss_names_get_a_suggestion(tmp_path, capsys, args, hint):
    assert cli.main([*args] + (["--out", str(tmp_path / "o")] if args[0] in ("run", "template") else [])) == 2
    assert hint in capsys.readouterr().err


def test_no_pybullet_banner_unless_pybullet_runs_and_not_even_then(tmp_path):
    proc = flatslip("plugins")
    assert proc.returncode == 0 and "pybullet build time" not in proc.stderr + proc.stdout
    proc = flatslip("run", "--backend", "pybullet", "--duration", "0.1", "--no-plots", "--quiet",
                    "--out", str(tmp_path / "pb"))
    assert proc.returncode == 0, proc.stderr
    assert "pybullet build time" not in proc.stderr + proc.stdout
    assert json.loads((tmp_path / "pb" / "metrics.json").read_text())["versions"]["simulator"].startswith("pybullet")


def test_duplicate_registration_warns_and_plugins_still_lists_both(capsys, monkeypatch):
    import types

    import flatslip.core.registry as R
    from flatslip.core.errors import FlatslipWarning
    from flatslip.core.hookspecs import hookimpl

    def plugin(dist):
        module = types.ModuleType(dist)

        @hookimpl
        def flatslip_register_components(register):
            register("estimator", "twin", lambda robot: None, description=f"from {dist}")

        module.flatslip_register_components = flatslip_register_components
        return module

    reg = R.Registry(autoload=False)
    reg.register_plugin(plugin("dist-a"), distribution="dist-a")
    with pytest.warns(FlatslipWarning, match="dist-a.*dist-b|dist-b.*dist-a"):
        reg.register_plugin(plugin("dist-b"), distribution="dist-b")
    monkeypatch.setattr(R, "_default", reg)
    assert cli.main(["plugins"]) == 0
    out = capsys.readouterr().out
    assert "dist-a" in out and "dist-b" in out and "NOT USED" in out
    assert cli.main(["plugins", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["distribution"], r.get("shadowed", False)) for r in rows if r["name"] == "twin"] == \
        [("dist-a", False), ("dist-b", True)]


def test_out_holding_another_run_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "r"
    args = ["run", "--duration", "0.1", "--no-plots", "--quiet", "--out", str(out)]
    assert cli.main(args) == 0
    (out / "push.png").write_bytes(b"old figure")
    (out / "run.mp4").write_bytes(b"old video")
    (out / "notes.txt").write_text("mine")
    before = (out / "metrics.json").read_text()
    capsys.readouterr()
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "holds another run" in err and "--overwrite" in err
    assert (out / "metrics.json").read_text() == before and (out / "push.png").exists()  # untouched
    assert cli.main([*args, "--overwrite"]) == 0
    assert not (out / "push.png").exists() and not (out / "run.mp4").exists()  # the old run's outputs went
    assert (out / "notes.txt").read_text() == "mine"  # anything else stays
    assert (out / "metrics.json").exists() and (out / "log.npz").exists()
    # An empty existing folder is fine without --overwrite.
    (tmp_path / "empty").mkdir()
    assert cli.main(["run", "--duration", "0.1", "--no-plots", "--quiet", "--out", str(tmp_path / "empty")]) == 0


def test_progress_bar_fills_and_shows_an_eta():
    from flatslip.core.cli._progress import BAR_CELLS, frame_progress, progress_line

    mid = progress_line("mujoco fixed-speed", 1.0, 4.0, elapsed=2.0)  # 0.5x real time
    assert "#" * (BAR_CELLS // 4) + "." in mid and "0.5x real time" in mid and "ETA 0:06" in mid
    end = progress_line("mujoco fixed-speed", 4.0, 4.0, elapsed=8.0)
    assert "[" + "#" * BAR_CELLS + "]" in end and "took 0:08" in end
    # 99.9 % rounds to a full bar, not one cell short.
    assert "[" + "#" * BAR_CELLS + "]" in progress_line("x", 3.998, 4.0, elapsed=1.0)
    import io

    stream = io.StringIO()
    draw = frame_progress("video", stream=stream)
    for i in range(1, 11):
        draw(i, 10)
    assert stream.getvalue().rsplit("\r", 1)[-1].startswith("video [" + "#" * BAR_CELLS + "] 10/10 frames")


def test_run_writes_an_html_replay_and_the_video_shows_progress(tmp_path):
    out = tmp_path / "r"
    proc = flatslip("run", "--duration", "0.2", "--no-plots", "--out", str(out), "--html", str(out / "run.html"),
                    "--video", str(out / "run.mp4"))
    assert proc.returncode == 0, proc.stderr
    assert (out / "run.html").stat().st_size > 500_000 and (out / "run.mp4").stat().st_size > 1000
    assert "frames" in proc.stderr and "ETA" in proc.stderr
    assert f"html: {out / 'run.html'}" in proc.stdout
    proc = flatslip("run", "--duration", "0.2", "--out", str(tmp_path / "bad"), "--html", "run.mp4")
    assert proc.returncode == 2 and "--html must name an .html file" in proc.stderr
