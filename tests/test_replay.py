"""Replays: offscreen frames show the robot where a pinhole camera says it is, the pose drawn
matches each simulator's own kinematics, the mp4 decodes, the HTML holds the scene, and (when
Chromium is installed) the page renders the robot.

References never come from the code under test: the robot's image position comes from a
pinhole projection written here from MuJoCo's documented free-camera parameters, foot
positions from the simulators themselves (PyBullet reads the URDF, not the MJCF drawn), and
the HTML scene from decoding its msgpack commands with ``umsgpack``.
"""

from __future__ import annotations

import base64
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from flatslip.core.analysis import replay as R  # first: sets MUJOCO_GL before mujoco is imported
from flatslip.core.cli import main as cli_main
from flatslip.core.errors import InvalidInputError
from flatslip.core.types import RobotState
from flatslip.models import load_robot

ROBOT = load_robot()
W, H = 160, 128
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)


def synthetic_log(duration: float = 0.5, rate: float = 500.0, speed: float = 0.6) -> dict:
    """The robot at its nominal posture, base level at its standing height, gliding forward."""
    t = np.arange(0.0, duration, 1.0 / rate)
    n = len(t)
    base = np.zeros((n, 3))
    base[:, 0] = speed * t
    base[:, 2] = ROBOT.nominal_base_height
    q = np.tile(ROBOT.nominal_q, (n, 1))
    q[:, 2] += 0.3 * np.sin(2 * np.pi * 2.0 * t)  # left knee moves, so frames differ
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return {"t": t, "base_pos": base, "base_quat": quat, "q": q, "com_pos": base.copy(),
            "contact": np.ones((n, 2), bool)}


def project(point, cam: R.TrackingCamera, lookat, width: int, height: int, fovy_deg: float = 45.0):
    """Pixel (column, row) of a world point seen by MuJoCo's free camera (pinhole model).

    MuJoCo's free camera looks along (cos e cos a, cos e sin a, sin e) from ``distance`` behind
    ``lookat`` (azimuth a, elevation e), with the world z axis up and vertical field of view
    ``fovy`` (the model's visual/global default, 45°).
    """
    a, e = math.radians(cam.azimuth), math.radians(cam.elevation)
    forward = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    eye = np.asarray(lookat) - cam.distance * forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(point) - eye
    x, y, z = rel @ right, rel @ up, rel @ forward
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
    return width / 2 + f * x / z, height / 2 - f * y / z


@pytest.fixture(scope="module")
def log():
    return synthetic_log()


@pytest.fixture(scope="module")
def frames(log):
    return list(R.render_frames(log, W, H, fps=20, max_frames=10))


def test_frames_are_images_that_change(frames):
    assert len(frames) == 10
    for img in frames:
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert img.std() > 10.0, "a rendered frame is blank (uniform colour)"
    # The knee moves between frames: consecutive images are not all the same.
    assert max(np.abs(a.astype(int) - b).mean() for a, b in zip(frames, frames[1:])) > 0.1


def test_robot_is_drawn_where_the_camera_projects_it(log, frames):
    # Background: the same camera (it follows com_pos) with the robot 50 m away.
    empty = dict(log)
    empty["base_pos"] = log["base_pos"] + [50.0, 0.0, 0.0]
    background = next(R.render_frames(empty, W, H, fps=20, max_frames=1))
    diff = np.abs(frames[0].astype(int) - background.astype(int)).sum(axis=2) > 30
    assert diff.mean() > 0.02, f"only {diff.mean():.1%} of the pixels change when the robot is in view"
    cam = R.TrackingCamera()
    lookat = (log["com_pos"][0, 0], log["com_pos"][0, 1], cam.lookat_height)
    # The base box centre (0.02 m above the base origin in the MJCF) and the two feet.
    base_centre = log["base_pos"][0] + [0.0, 0.0, 0.02]
    u, v = project(base_centre, cam, lookat, W, H)
    assert 0 <= u < W and 0 <= v < H
    window = diff[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]
    assert window.mean() > 0.8, f"the base is not drawn at its projection ({u:.0f}, {v:.0f})"
    rows, cols = np.nonzero(diff)
    # Everything that changed lies around the robot's projection: the robot spans ~0.45 m
    # vertically and ~0.3 m along x; projected at 1.7 m that is about 40 pixels by 30.
    foot_z = 0.0
    _, v_foot = project([base_centre[0], 0.0, foot_z], cam, lookat, W, H)
    assert rows.min() < v < rows.max() and cols.min() < u < cols.max()
    assert rows.max() >= v_foot - 6, "the legs are not drawn down to the floor"
    # The floor reflection (reflectance 0.1) adds a faint mirror image below the feet.
    assert cols.max() - cols.min() < W / 2


@pytest.mark.parametrize("backend_name", ["mujoco", "pybullet"])
def test_pose_matches_the_simulators_kinematics(backend_name):
    from flatslip.core.registry import Registry

    registry = Registry()
    if backend_name not in registry.names("backend"):
        registry.register_plugin(f"flatslip.backends.{backend_name}_backend")
    backend = registry.create("backend", backend_name, ROBOT)
    rng = np.random.default_rng(3)
    pose = R.PoseModel(ROBOT)
    import mujoco

    feet = [mujoco.mj_name2id(pose.m, mujoco.mjtObj.mjOBJ_BODY, name) for name in ROBOT.foot_links]
    try:
        for _ in range(3):
            quat = rng.normal(size=4)
            q = ROBOT.nominal_q + rng.uniform(-0.4, 0.4, 6)
            state = RobotState.make(base_pos=rng.uniform(-1, 1, 3) + [0, 0, 1.0], base_quat=quat / np.linalg.norm(quat),
                                    q=q)
            backend.reset(state)
            s = backend.get_state()
            pose.set_pose(s.base_pos, s.base_quat, s.q)
            np.testing.assert_allclose(pose.d.xpos[feet], backend.foot_positions(), atol=1e-6)
    finally:
        backend.close()


def test_video_decodes_with_the_frames_asked_for(tmp_path, log):
    import imageio.v3 as iio

    path = R.render_video(log, tmp_path / "run.mp4", fps=20, width=W, height=H, max_frames=10)
    video = iio.imread(path, plugin="pyav") if _has_pyav() else np.stack(list(_read_ffmpeg(path)))
    assert video.shape[0] == 10 and video.shape[1:3] == (H, W)
    assert video[0].std() > 10.0
    # H.264 is lossy: the decoded first frame is close to the rendered one, not equal.
    first = next(R.render_frames(log, W, H, fps=20, max_frames=1))
    assert np.abs(video[0].astype(int) - first).mean() < 8.0


def _has_pyav() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def _read_ffmpeg(path):
    import imageio.v2 as imageio

    with imageio.get_reader(str(path), "ffmpeg") as reader:
        yield from reader


def _html_commands(html: str) -> list[dict]:
    import umsgpack

    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


@pytest.fixture(scope="module")
def html_file(tmp_path_factory, log):
    return R.write_html(log, tmp_path_factory.mktemp("html") / "run.html", fps=20, title="a <test> run")


def test_html_holds_the_robot_and_its_animation(html_file, log):
    html = html_file.read_text()
    commands = _html_commands(html)
    objects = {c["path"]: c for c in commands if c["type"] == "set_object"}
    robot_geoms = {p: c for p, c in objects.items() if "/flatslip/robot/" in p}
    import xml.etree.ElementTree as ET

    visual = [g for g in ET.parse(ROBOT.mjcf_path).iter("geom") if g.get("class") == "visual"]
    assert len(robot_geoms) == len(visual) == 9  # base box, 2 hips, 2 thighs, 2 shanks, 2 feet
    types = sorted(c["object"]["geometries"][0]["type"] for c in robot_geoms.values())
    assert types.count("CylinderGeometry") == 6 and types.count("SphereGeometry") == 2
    assert types.count("BoxGeometry") == 1
    anims = [c for c in commands if c["type"] == "set_animation"]
    assert len(anims) == 1 and anims[0]["options"]["play"]
    clips = {a["path"]: a["clip"] for a in anims[0]["animations"]}
    n_frames = len(R.frame_indices(log["t"], 20))
    assert n_frames == 10
    for path in robot_geoms:
        tracks = {t["name"]: t for t in clips[path]["tracks"]}
        assert set(tracks) == {".position", ".quaternion"}
        assert [k["time"] for k in tracks[".position"]["keys"]] == list(range(n_frames))
    # The box (the base) follows the logged base: its animated position minus the logged base
    # position is the box's fixed offset (0, 0, 0.02) m in the level base frame.
    box = next(p for p, c in robot_geoms.items() if c["object"]["geometries"][0]["type"] == "BoxGeometry")
    keys = {t["name"]: t for t in clips[box]["tracks"]}[".position"]["keys"]
    for k in keys:
        i = R.frame_indices(log["t"], 20)[k["time"]]
        np.testing.assert_allclose(np.array(k["value"]) - log["base_pos"][i], [0.0, 0.0, 0.02], atol=1e-9)
    assert "<title>a &lt;test&gt; run</title>" in html


def test_html_draws_the_logs_terrain(tmp_path, log):
    """A log with a terrain: its boxes (what the backends simulate) are in the scene, at the
    heights the [terrain] table gives, the friction patch in its own colour; the floor plate
    lies under them. A log without one has no terrain node (the fixture's)."""
    from flatslip.core.terrain import floor_height, terrain_boxes, terrain_from_dict

    terrain = terrain_from_dict({"steps": [{"x": 1.0, "height": 0.05}, {"x": 2.0, "height": -0.05}],
                                 "friction_patches": [{"x_min": 2.5, "x_max": 3.0, "y_min": -0.5, "y_max": 0.5,
                                                       "mu": 0.3}]})
    page = R.write_html({**log, "terrain_json": np.array(terrain.to_json())}, tmp_path / "terrain.html", fps=20)
    commands = _html_commands(page.read_text())
    objects = {c["path"]: c for c in commands if c["type"] == "set_object" and "/flatslip/terrain/" in c["path"]}
    poses = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in commands
             if c["type"] == "set_transform" and "/flatslip/terrain/" in c["path"]}
    assert len(objects) == len(poses) == len(terrain_boxes(terrain)) > 3
    tops = []
    for path, c in objects.items():
        geometry = c["object"]["geometries"][0]
        assert geometry["type"] == "BoxGeometry"
        T = poses[path]
        half = np.array([geometry["width"], geometry["height"], geometry["depth"]]) / 2
        top = T[:3, 3] + T[:3, :3] @ np.array([0.0, 0.0, half[2]])  # centre of the top face
        color = c["object"]["materials"][0]["color"]
        tops.append((top, half, color))
    # On the step (1 <= x < 2) the top is 0.05 m up; before and after it, z = 0.
    on_step = [z for (x, _, z), half, _ in tops if x - half[0] >= 1.0 - 1e-9 and x + half[0] <= 2.0 + 1e-9]
    assert on_step and np.allclose(on_step, 0.05, atol=1e-9)
    level = [z for (x, _, z), half, _ in tops if x + half[0] <= 1.0 + 1e-9 or x - half[0] >= 2.0 - 1e-9]
    assert level and np.allclose(level, 0.0, atol=1e-9)
    colours = {col for (x, y, _), _, col in tops if 2.5 <= x <= 3.0 and abs(y) < 0.5}
    others = {col for (x, y, _), _, col in tops if not (2.5 <= x <= 3.0)}
    assert len(colours) == 1 and colours.isdisjoint(others)
    # The floor's stripes across the terrain, on its top faces: at x = 1.5 m on the step.
    stripes = [np.array(c["matrix"]).reshape(4, 4).T[:3, 3] for c in commands
               if c["type"] == "set_transform" and "/flatslip/terrain_stripes/" in c["path"]]
    on = [p for p in stripes if abs(p[0] - 1.5) < 1e-9]
    assert on and all(p[2] == pytest.approx(0.05 + 0.0005, abs=1e-9) for p in on)
    plate = next(np.array(c["matrix"]).reshape(4, 4).T for c in commands
                 if c["type"] == "set_transform" and c["path"].endswith("/flatslip/floor/plate"))
    assert plate[2, 3] == pytest.approx(floor_height(terrain) - 0.0012)
    # No terrain, no terrain node.
    flat = _html_commands(R.write_html(log, tmp_path / "flat.html", fps=20).read_text())
    assert not any("/flatslip/terrain" in c.get("path", "") for c in flat)


def test_html_is_self_contained(html_file):
    html = html_file.read_text()
    assert "MeshCat.Viewer" in html and len(html) > 500_000  # the viewer's code is inlined
    assert not re.search(r"<script[^>]+src=", html) and not re.search(r"<link[^>]+href=", html)
    urls = set(re.findall(r"(?:https?|wss?|ftp)://[^\s\"'<>)]*", html))
    # meshcat's bundle holds two: the XHTML namespace, an identifier never fetched, and the
    # websocket of its live mode, built from the page's own host and opened only by
    # viewer.connect(), which the static page's own script never calls.
    assert urls == {"http://www.w3.org/1999/xhtml", "ws://${location.host}`"}, urls
    page_script = html.split("new MeshCat.Viewer", 1)[1]
    assert "connect(" not in page_script


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install chromium); "
                                             "the headless page check needs it")
def test_html_renders_the_robot_in_headless_chromium(html_file, tmp_path):
    import imageio.v2 as imageio

    shot = tmp_path / "shot.png"
    # No network: every host name fails to resolve and the proxy is a closed port, so the page
    # can only draw what the file itself holds.
    proc = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--window-size=480,360",
                           "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
                           "--virtual-time-budget=1500", f"--screenshot={shot}", html_file.as_uri()],
                          capture_output=True, timeout=120)
    assert shot.exists(), proc.stderr.decode()[-2000:]
    img = imageio.imread(shot)[..., :3].astype(int)
    assert img.std() > 10.0, "the page rendered blank"
    # The legs' colour (MJCF rgba 0.8 0.45 0.1) lit by three.js: orange pixels are the robot.
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 90) & (r > g + 25) & (g > b + 15)
    assert orange.sum() > 40, f"no robot-coloured pixels on the page ({orange.sum()})"


def test_render_works_when_mujoco_was_imported_first(tmp_path):
    # A Python session that simulated first has imported mujoco with GLFW (MUJOCO_GL unset).
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    code = ("import mujoco, os; assert 'MUJOCO_GL' not in os.environ\n"
            "from mujoco.rendering.classic import gl_context\n"
            "assert gl_context.GLContext.__module__.startswith('mujoco.glfw')\n"
            f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r})\n"
            "from test_replay import synthetic_log\n"
            "from flatslip.core.analysis import replay as R\n"
            "img = next(R.render_frames(synthetic_log(0.1), 64, 48, max_frames=1))\n"
            "print(img.shape, img.std())\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("(48, 64, 3)")


def test_bad_logs_are_named(tmp_path, log):
    with pytest.raises(InvalidInputError, match="no run log"):
        R.load_log(tmp_path)
    broken = {k: v for k, v in log.items() if k != "q"}
    with pytest.raises(InvalidInputError, match="'q'"):
        R.load_log(broken)
    short = dict(log, base_quat=log["base_quat"][:, :3])
    with pytest.raises(InvalidInputError, match="base_quat.*shape"):
        R.load_log(short)
    with pytest.raises(InvalidInputError, match=r"\.mp4"):
        R.render_video(log, tmp_path / "x.avi")


def test_cli_replay_writes_both_files(tmp_path, log, capsys):
    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "log.npz", **synthetic_log(0.2))
    status = cli_main(["replay", str(run), "--video", str(tmp_path / "v.mp4"), "--html", str(tmp_path / "p.html"),
                       "--size", "96x64", "--fps", "20"])
    assert status == 0
    assert (tmp_path / "v.mp4").stat().st_size > 1000 and (tmp_path / "p.html").stat().st_size > 500_000
    assert cli_main(["replay", str(tmp_path / "nothing")]) == 2
    assert "no run log" in capsys.readouterr().err


def test_viewer_without_display_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "log.npz", **synthetic_log(0.1))
    assert cli_main(["replay", str(run), "--viewer"]) == 2  # bad input for this machine, not a plugin failure
    err = capsys.readouterr().err
    assert "needs a display" in err and "--video" in err and "--html" in err
    # `flatslip run --viewer` too, before anything runs; its suggestion (--html) is an option of run.
    out = tmp_path / "r"
    assert cli_main(["run", "--viewer", "--duration", "0.1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "needs a display" in err and "--html" in err and not out.exists()
    with pytest.raises(R.DisplayUnavailableError):
        R.view_log(run)


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed (apt-get install xvfb); "
                                                             "the live-viewer check needs a virtual display")
def test_viewer_plays_the_log_in_real_time_on_a_virtual_display():
    code = (f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r})\n"
            "from test_replay import synthetic_log\n"
            "from flatslip.core.analysis import replay as R\n"
            "print('played', R.view_log(synthetic_log(1.0), speed=2.0, close_at_end=True))\n")
    proc = subprocess.run(["xvfb-run", "-a", sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    played = float(proc.stdout.split("played")[1])
    # 1 s of log at twice real time: half a second of wall time, paced (not as fast as possible).
    assert 0.45 < played < 1.5, played
