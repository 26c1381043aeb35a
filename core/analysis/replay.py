"""Replays people can watch: an mp4 rendered offscreen, an interactive 3D HTML page, a live viewer.

Everything here is drawn from a run's ``log.npz`` (see the README): ``t`` (T,) s, ``base_pos``
(T, 3) m world frame, ``base_quat`` (T, 4) wxyz, ``q`` (T, 6) rad in canonical joint order,
optionally ``com_pos`` (T, 3) m (the tracking camera follows it). The robot's pose at a sample
is set on the MuJoCo model of the robot (``robot.mjcf_path``); no dynamics is run.

Offscreen rendering and ``MUJOCO_GL``
-------------------------------------
MuJoCo picks its OpenGL platform when ``mujoco`` is *imported*, from ``MUJOCO_GL``: unset
means GLFW, which needs a display. This module sets ``MUJOCO_GL=egl`` (``setdefault``: a value
the user chose wins) when it is imported, which helps only if that happens before anything
imports ``mujoco`` (the MuJoCo backend does). The ``flatslip`` command sets it too: its
``compare`` and ``replay`` modules do at import, and the CLI imports every command module to
build its parser before any command runs (checked: ``mujoco`` is not imported by then). When
``mujoco`` was already imported with GLFW and there is no display (measured on
this machine: ``mujoco.Renderer`` then fails with "an OpenGL platform library has not been
loaded into this process"), :func:`open_renderer` builds the renderer with MuJoCo's own EGL
context class instead (``mujoco.egl.GLContext``), so a Python session that ran a simulation
first can still render. An EGL that cannot start raises a :class:`FlatslipError` suggesting
``MUJOCO_GL=osmesa``.

The HTML replay
---------------
:func:`write_html` sends the robot's visual geoms (boxes, cylinders, spheres of the MJCF's
visual geoms) and one animation track per geom to a meshcat server and saves
``Visualizer.static_html()``: one file with meshcat's viewer (three.js) inlined and the scene
as base64 msgpack commands. It needs no network (measured: the only URL in meshcat 0.3.2's
``main.min.js`` is the XHTML namespace, ``http://www.w3.org/1999/xhtml``, an identifier that
is never fetched). meshcat builds the page in a server subprocess on 127.0.0.1 (ZeroMQ and
Tornado on free local ports); this module starts it and kills it when the page is written.
meshcat's cylinders lie along their local y axis and MuJoCo's along z: each cylinder carries
a fixed +90° rotation about x. A log with a terrain (``terrain_json``) gets its boxes
(:func:`~flatslip.core.terrain.terrain_boxes`, what the backends simulate and the video
draws) as static boxes under ``/flatslip/terrain`` (with the floor's stripes across their top
faces, ``/flatslip/terrain_stripes``), the floor plate lowered under them; the live viewer
draws them too.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402 - MUJOCO_GL must be set before anything below imports mujoco
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Iterator, Mapping  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from flatslip.core.errors import FlatslipError, InvalidInputError  # noqa: E402

#: Log arrays a replay needs, with their per-sample shapes.
REQUIRED_ARRAYS: dict[str, tuple[int, ...]] = {"t": (), "base_pos": (3,), "base_quat": (4,), "q": (6,)}

#: Default video settings: 640 x 480 (multiples of 16, as H.264 encoders want), 30 frames/s.
VIDEO_WIDTH, VIDEO_HEIGHT, VIDEO_FPS = 640, 480, 30


class DisplayUnavailableError(InvalidInputError):
    """A live viewer was asked for on a machine with no display: bad input for this machine
    (exit status 2), with a suggestion that works without one."""


@dataclass(frozen=True)
class TrackingCamera:
    """A camera that follows the robot's CoM (m) horizontally, looking at a fixed height.

    Attributes:
        distance: Camera distance from the look-at point, m.
        azimuth: MuJoCo azimuth in degrees (90: the camera on the robot's left, looking at
            its sagittal plane).
        elevation: Degrees, negative looks down.
        lookat_height: Height of the look-at point, m.
    """

    distance: float = 1.7
    azimuth: float = 90.0
    elevation: float = -12.0
    lookat_height: float = 0.3


def load_log(run_dir_or_log) -> dict[str, np.ndarray]:
    """The arrays of a run: from a run folder (its ``log.npz``), a ``.npz`` path or a mapping.

    Raises:
        InvalidInputError: the folder has no ``log.npz``, or an array a replay needs is
            missing, has the wrong shape or is empty.
    """
    if isinstance(run_dir_or_log, Mapping):
        log = {k: np.asarray(v) for k, v in run_dir_or_log.items()}
        where = "run log"
    else:
        path = Path(run_dir_or_log)
        if path.is_dir():
            path = path / "log.npz"
        if not path.is_file():
            raise InvalidInputError(f"replay: no run log at {str(path)!r}; expected a `flatslip run` output folder "
                                    f"(with log.npz) or a log.npz file")
        try:
            with np.load(path) as data:
                log = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"replay: {str(path)!r} is not a readable .npz log: {exc}") from None
        where = str(path)
    n = None
    for name, shape in REQUIRED_ARRAYS.items():
        if name not in log:
            raise InvalidInputError(f"replay: {where} has no array {name!r}; a replay needs {sorted(REQUIRED_ARRAYS)}")
        arr = np.asarray(log[name], dtype=float)
        n = arr.shape[0] if n is None and arr.ndim >= 1 else n
        if arr.ndim < 1 or arr.shape != (n, *shape):
            raise InvalidInputError(f"replay: {where} array {name!r} must have shape (T, {', '.join(map(str, shape))})"
                                    f" with T = {n}, got {arr.shape}".replace(", )", ")"))
        log[name] = arr
    if not n:
        raise InvalidInputError(f"replay: {where} is empty (no samples)")
    if not np.all(np.diff(log["t"]) > 0):
        raise InvalidInputError(f"replay: {where} times 't' must increase strictly")
    return log


def frame_indices(t: np.ndarray, fps: float, speed: float = 1.0) -> np.ndarray:
    """Log sample shown at each video frame: the last sample at or before each frame's time.

    Args:
        t: Sample times (T,), s, increasing.
        fps: Frames per second of the output.
        speed: Playback speed (2: twice real time).
    """
    if not (fps > 0 and speed > 0):
        raise InvalidInputError(f"replay: fps and speed must be > 0, got fps={fps!r}, speed={speed!r}")
    times = np.arange(t[0], t[-1] + 1e-9, speed / fps)
    return np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(t) - 1)


class PoseModel:
    """The robot's MuJoCo model, posed from log samples (kinematics only).

    Args:
        robot: Robot description (default: ``flatslip.models.load_robot()``).
        terrain: The run's :class:`~flatslip.core.terrain.TerrainSpec` (from the log,
            :func:`~flatslip.core.terrain.terrain_of_log`), drawn as its boxes; None: the flat floor.
    """

    def __init__(self, robot=None, terrain=None):
        import mujoco

        if robot is None:
            from flatslip.models import load_robot

            robot = load_robot()
        self.robot = robot
        try:
            spec = mujoco.MjSpec.from_file(str(robot.mjcf_path))
            if not any(t.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX for t in spec.textures):
                # A sky for the video: the model's own scene has none, which renders black.
                spec.add_texture(name="flatslip_replay_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                                 builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.75, 0.9],
                                 rgb2=[0.2, 0.25, 0.32], width=64, height=384)
            if terrain is not None and not terrain.is_flat:
                _draw_terrain(spec, terrain)
            self.m = spec.compile()
        except Exception as exc:  # noqa: BLE001 - MuJoCo's errors as flatslip's
            raise FlatslipError(f"replay: cannot load MJCF {robot.mjcf_path}: {exc}") from exc
        self.d = mujoco.MjData(self.m)
        base = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, robot.base_link)
        free = [j for j in range(self.m.njnt) if self.m.jnt_bodyid[j] == base
                and self.m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if base < 0 or len(free) != 1:
            raise FlatslipError(f"replay: MJCF {robot.mjcf_path} has no free-floating body {robot.base_link!r}")
        self.base_body = base
        self._free = int(self.m.jnt_qposadr[free[0]])
        adr = []
        for name in robot.joint_names:
            j = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise FlatslipError(f"replay: MJCF {robot.mjcf_path} has no joint {name!r}")
            adr.append(int(self.m.jnt_qposadr[j]))
        self._joints = np.array(adr)

    def set_pose(self, base_pos, base_quat, q) -> None:
        """Pose the model: base position (3,) m, quaternion (4,) wxyz, joints (6,) rad."""
        import mujoco

        quat = np.asarray(base_quat, dtype=float)
        self.d.qpos[self._free:self._free + 3] = base_pos
        self.d.qpos[self._free + 3:self._free + 7] = quat / np.linalg.norm(quat)
        self.d.qpos[self._joints] = q
        mujoco.mj_kinematics(self.m, self.d)

    def set_sample(self, log: Mapping[str, np.ndarray], i: int) -> None:
        """Pose the model at log sample ``i``."""
        self.set_pose(log["base_pos"][i], log["base_quat"][i], log["q"][i])

    def visual_geoms(self) -> list[int]:
        """Geom ids of the robot's visual geoms (not colliding, visible), in model order."""
        m = self.m
        return [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and not (m.geom_contype[g] or m.geom_conaffinity[g])
                and m.geom_rgba[g, 3] > 0]


def _draw_terrain(spec, terrain) -> None:
    """The terrain's boxes (:func:`~flatslip.core.terrain.terrain_boxes`, the geometry the
    backends simulate) as visual geoms of an ``MjSpec``, the floor plane lowered under them."""
    import mujoco

    from flatslip.core.terrain import floor_height, terrain_boxes

    for g in spec.worldbody.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_PLANE:
            g.pos = [g.pos[0], g.pos[1], floor_height(terrain)]
    for box in terrain_boxes(terrain):
        geom = spec.worldbody.add_geom()
        geom.type, geom.size, geom.pos, geom.quat = mujoco.mjtGeom.mjGEOM_BOX, box.half_size, box.center, box.quat
        geom.contype = geom.conaffinity = 0
        geom.rgba = [0.55, 0.5, 0.45, 1.0] if box.mu is None else [0.35, 0.45, 0.7, 1.0]


def _display_present() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_renderer(model, width: int, height: int):
    """A ``mujoco.Renderer`` of ``width`` x ``height`` pixels, offscreen.

    Grows the model's offscreen framebuffer when needed. When ``mujoco`` was imported with
    GLFW and no display exists (see the module docstring) the renderer is built on MuJoCo's
    EGL context instead.
    """
    import mujoco
    from mujoco.rendering.classic import gl_context

    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), int(width))
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), int(height))
    chosen = getattr(gl_context, "GLContext", None)
    needs_egl = chosen is not None and chosen.__module__.startswith("mujoco.glfw") and not _display_present()
    try:
        if not needs_egl:
            return mujoco.Renderer(model, height=int(height), width=int(width))
        from mujoco.egl import GLContext as EGLContext

        # Renderer reads gl_context.GLContext when it is constructed and keeps its own
        # instance afterwards, so swapping the class for the constructor call is enough.
        with _swapped_gl_context(gl_context, EGLContext):
            return mujoco.Renderer(model, height=int(height), width=int(width))
    except Exception as exc:  # noqa: BLE001 - any GL failure is reported the same way
        raise FlatslipError(
            f"replay: cannot open an offscreen OpenGL context ({type(exc).__name__}: {exc}); "
            f"MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r}. On a machine without a GPU try MUJOCO_GL=osmesa "
            f"(needs libosmesa), set before Python starts") from exc


@contextlib.contextmanager
def _swapped_gl_context(module, cls):
    saved = module.GLContext
    module.GLContext = cls
    try:
        yield
    finally:
        module.GLContext = saved


def render_frames(run_dir_or_log, width: int = VIDEO_WIDTH, height: int = VIDEO_HEIGHT, fps: float = VIDEO_FPS,
                  speed: float = 1.0, camera: TrackingCamera | None = None, max_frames: int | None = None,
                  robot=None, antialias: bool = False) -> Iterator[np.ndarray]:
    """RGB frames of a run, uint8 (height, width, 3), one per ``1/fps`` s of playback.

    Args:
        run_dir_or_log: A run folder, a ``log.npz`` path or the log's arrays.
        width, height: Image size in pixels.
        fps: Frames per second of playback.
        speed: Playback speed (2: twice real time).
        camera: The tracking camera (default :class:`TrackingCamera`).
        max_frames: Stop after this many frames (None: the whole run).
        robot: Robot description (default ``load_robot()``).
        antialias: 4x multisampling. Off by default: on a machine without a GPU (EGL on
            llvmpipe) it doubles the render time (measured: 75 against 36 ms per 640 x 480
            frame) for edges that H.264 blurs anyway.
    """
    import mujoco

    log = load_log(run_dir_or_log)
    if int(width) < 16 or int(height) < 16:
        raise InvalidInputError(f"replay: image size must be at least 16 x 16 pixels, got {width} x {height}")
    camera = camera or TrackingCamera()
    from flatslip.core.terrain import terrain_of_log

    pose = PoseModel(robot, terrain=terrain_of_log(log))
    idx = frame_indices(log["t"], fps, speed)
    if max_frames is not None:
        idx = idx[: int(max_frames)]
    follow = np.asarray(log["com_pos"] if "com_pos" in log else log["base_pos"], dtype=float)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = camera.distance, camera.azimuth, camera.elevation
    # The model's default headlight (ambient 0.1, diffuse 0.4) leaves the robot dark against
    # the floor; a brighter one makes the legs readable in a small video.
    pose.m.vis.headlight.ambient[:] = 0.35
    pose.m.vis.headlight.diffuse[:] = 0.6
    pose.m.vis.quality.offsamples = 4 if antialias else 0
    renderer = open_renderer(pose.m, width, height)
    try:
        for i in idx:
            pose.set_sample(log, int(i))
            cam.lookat[:] = (follow[i, 0], follow[i, 1], camera.lookat_height)
            renderer.update_scene(pose.d, camera=cam)
            yield renderer.render().copy()
    finally:
        renderer.close()


def render_video(run_dir_or_log, path, fps: float = VIDEO_FPS, width: int = VIDEO_WIDTH, height: int = VIDEO_HEIGHT,
                 speed: float = 1.0, camera: TrackingCamera | None = None, max_frames: int | None = None,
                 robot=None, antialias: bool = False, progress=None) -> Path:
    """Render a run to an H.264 mp4 at ``path`` (offscreen; no display or GPU needed).

    Arguments as in :func:`render_frames`; ``progress(done, total)`` is called after each
    frame (rendering on a CPU takes ~40 ms per frame, half a minute for a 10 s run). Returns the
    path written. Width and height should be multiples of 16 (the encoder's macro block); other
    sizes are padded by imageio-ffmpeg.
    """
    import imageio.v2 as imageio

    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise InvalidInputError(f"replay: the video file must end in .mp4, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = render_frames(run_dir_or_log, width, height, fps, speed, camera, max_frames, robot, antialias)
    try:
        writer = imageio.get_writer(str(path), fps=fps, codec="libx264", quality=7, pixelformat="yuv420p",
                                    macro_block_size=16, ffmpeg_log_level="error")
    except Exception as exc:  # noqa: BLE001
        raise FlatslipError(f"replay: cannot open the video writer for {str(path)!r}: {exc}") from exc
    log = load_log(run_dir_or_log)
    total = len(frame_indices(log["t"], fps, speed))
    total = min(total, int(max_frames)) if max_frames is not None else total
    with writer:
        for done, frame in enumerate(frames, start=1):
            writer.append_data(frame)
            if progress is not None:
                progress(done, total)
    return path


# -- HTML -----------------------------------------------------------------------------------

def _meshcat_geometry(model, g: int):
    import meshcat.geometry as mg
    import mujoco

    kind, size = int(model.geom_type[g]), model.geom_size[g]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        shape, fix = mg.Box(list(2.0 * size)), np.eye(4)
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        shape, fix = mg.Sphere(float(size[0])), np.eye(4)
    elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
        shape = mg.Cylinder(height=float(2.0 * size[1]), radius=float(size[0]))
        fix = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # y (meshcat) -> z (MuJoCo)
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        shape, fix = mg.Ellipsoid(list(size)), np.eye(4)
    else:
        return None, None
    r, gr, b, a = (float(c) for c in model.geom_rgba[g])
    color = (int(round(r * 255)) << 16) | (int(round(gr * 255)) << 8) | int(round(b * 255))
    material = mg.MeshLambertMaterial(color=color, opacity=a, transparent=a < 1.0)
    return (shape, material), fix


def _geom_transform(d, g: int, fix: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = d.geom_xmat[g].reshape(3, 3)
    T[:3, 3] = d.geom_xpos[g]
    return T @ fix


def _import_meshcat():
    with warnings.catch_warnings():
        # meshcat 0.3.2 imports pyzmq's deprecated zmq.eventloop.ioloop; not ours to fix.
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.servers.zmqserver  # noqa: F401
    return meshcat


@contextlib.contextmanager
def _meshcat_visualizer():
    meshcat = _import_meshcat()

    # meshcat prints the server's URL on stdout; a CLI's stdout is for its own report.
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            vis = meshcat.Visualizer()
        except Exception as exc:  # noqa: BLE001
            raise FlatslipError(f"replay: cannot start the meshcat server for the HTML replay: {exc}") from exc
    try:
        yield vis
    finally:
        proc = getattr(vis.window, "server_proc", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()


def write_html(run_dir_or_log, path, fps: float = VIDEO_FPS, speed: float = 1.0, title: str | None = None,
               robot=None) -> Path:
    """Write a self-contained interactive 3D replay of a run as one HTML file (meshcat).

    The page plays the run once at ``speed`` on load (meshcat's controls replay, pause and
    scrub it) with the camera following the CoM horizontally. Returns the path written.
    """
    _import_meshcat()
    from meshcat.animation import Animation

    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InvalidInputError(f"replay: the HTML file must end in .html, got {str(path)!r}")
    log = load_log(run_dir_or_log)
    from flatslip.core.terrain import floor_height, terrain_boxes, terrain_of_log

    terrain = terrain_of_log(log)
    # The run's ground as the backends built it (the video draws the same boxes).
    boxes = terrain_boxes(terrain) if terrain is not None else []
    pose = PoseModel(robot)
    geoms = []
    for g in pose.visual_geoms():
        obj, fix = _meshcat_geometry(pose.m, g)
        if obj is not None:
            geoms.append((g, obj, fix))
    if not geoms:
        raise FlatslipError(f"replay: the MJCF {pose.robot.mjcf_path} has no visual box, sphere or cylinder geoms")
    idx = frame_indices(log["t"], fps, speed)
    follow = np.asarray(log["com_pos"] if "com_pos" in log else log["base_pos"], dtype=float)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _meshcat_visualizer() as vis:
        # three.js' orbit controls keep looking at a fixed target, so a moving camera would turn
        # away from the robot: the page moves the world instead (the "flatslip" node follows
        # -CoM horizontally) and draws its own floor stripes in it, since meshcat's grid and
        # axes would stay put and make the robot look like it runs in place.
        vis["/Grid"].set_property("visible", False)
        vis["/Axes"].set_property("visible", False)
        world = vis["flatslip"]
        robot_node = world["robot"]
        pose.set_sample(log, int(idx[0]))
        for k, (g, (shape, material), fix) in enumerate(geoms):
            node = robot_node[f"geom{k:02d}"]
            node.set_object(shape, material)
            node.set_transform(_geom_transform(pose.d, g, fix))
        _floor(world["floor"], follow, z=floor_height(terrain) if boxes else 0.0)
        _terrain(world["terrain"], boxes)
        _terrain_stripes(world["terrain_stripes"], boxes, follow)
        # The camera sits under meshcat's y-up "rotated" node: (x, y, z) there is (x, -z, y) in
        # the world, so this is 1.8 m to the robot's left and 0.45 m up, a side view.
        vis["/Cameras/default/rotated/<object>"].set_property("position", [0.0, 0.45, -1.8])
        world.set_transform(_translation(-follow[idx[0], 0], -follow[idx[0], 1], 0.0))
        anim = Animation(default_framerate=fps)
        for frame, i in enumerate(idx):
            pose.set_sample(log, int(i))
            with anim.at_frame(vis, frame) as f:
                fw = f["flatslip"]
                fw.set_transform(_translation(-follow[i, 0], -follow[i, 1], 0.0))
                for k, (g, _, fix) in enumerate(geoms):
                    fw["robot"][f"geom{k:02d}"].set_transform(_geom_transform(pose.d, g, fix))
        vis.set_animation(anim, play=True, repetitions=1)
        html = vis.static_html()
    if title:
        html = html.replace("<title>MeshCat</title>", f"<title>{_html_escape(title)}</title>", 1)
    meta = {"generator": "flatslip replay", "samples": int(len(log["t"])), "frames": int(len(idx)), "fps": fps,
            "speed": speed, "t0": float(log["t"][0]), "t1": float(log["t"][-1]), "geoms": len(geoms),
            "terrain_boxes": len(boxes)}
    html = html.replace("</head>", f"<meta name=\"flatslip-replay\" content='{json.dumps(meta)}'></head>", 1)
    path.write_text(html, encoding="utf-8")
    return path


def _floor(node, follow: np.ndarray, spacing: float = 0.5, margin: float = 3.0, z: float = 0.0) -> None:
    """A floor plate at height ``z`` m with a stripe every ``spacing`` m across and along the
    run's extent."""
    import meshcat.geometry as mg

    lo = np.floor((follow[:, :2].min(axis=0) - margin) / spacing) * spacing
    hi = np.ceil((follow[:, :2].max(axis=0) + margin) / spacing) * spacing
    centre, extent = 0.5 * (lo + hi), hi - lo
    node["plate"].set_object(mg.Box([extent[0], extent[1], 0.002]), mg.MeshLambertMaterial(color=0x5f6b78))
    node["plate"].set_transform(_translation(centre[0], centre[1], z - 0.0012))
    line = mg.MeshLambertMaterial(color=0xb8c2cc)
    for k, x in enumerate(np.arange(lo[0], hi[0] + 1e-9, spacing)):
        node[f"x{k:03d}"].set_object(mg.Box([0.01, extent[1], 0.001]), line)
        node[f"x{k:03d}"].set_transform(_translation(x, centre[1], z))
    for k, y in enumerate(np.arange(lo[1], hi[1] + 1e-9, spacing)):
        node[f"y{k:03d}"].set_object(mg.Box([extent[0], 0.01, 0.001]), line)
        node[f"y{k:03d}"].set_transform(_translation(centre[0], y, z))


def _terrain(node, boxes) -> None:
    """Terrain boxes (:class:`~flatslip.core.terrain.TerrainBox`) as meshcat boxes, coloured as
    in the video (friction patches blue)."""
    import meshcat.geometry as mg

    from flatslip.core.conventions import quat_to_matrix

    ground = mg.MeshLambertMaterial(color=0x8c8073)
    patch = mg.MeshLambertMaterial(color=0x5973b3)
    for k, box in enumerate(boxes):
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(box.quat)
        T[:3, 3] = box.center
        node[f"box{k:04d}"].set_object(mg.Box(list(2.0 * box.half_size)), ground if box.mu is None else patch)
        node[f"box{k:04d}"].set_transform(T)


def _terrain_stripes(node, boxes, follow: np.ndarray, spacing: float = 0.5, margin: float = 3.0) -> None:
    """Stripes across the terrain's top faces every ``spacing`` m of x, as the floor plate has
    (the terrain covers it): without them the page's ground moves with nothing to see and the
    robot seems to run in place. Each lies on its box's top face, tilted with it, over the run's
    extent along x."""
    import meshcat.geometry as mg

    from flatslip.core.conventions import quat_to_matrix

    lo = math.floor((float(follow[:, 0].min()) - margin) / spacing) * spacing
    hi = math.ceil((float(follow[:, 0].max()) + margin) / spacing) * spacing
    line = mg.MeshLambertMaterial(color=0xb8c2cc)
    n = 0
    for box in boxes:
        xs = np.arange(max(lo, math.ceil(box.x0 / spacing) * spacing), min(hi, box.x1) + 1e-9, spacing)
        if not xs.size:
            continue
        R = quat_to_matrix(box.quat)
        half = box.half_size
        for x in xs:
            T = np.eye(4)
            T[:3, :3] = R
            # Along the box's own x axis (the top face's slope) from its centre, on its top.
            u = (x - 0.5 * (box.x0 + box.x1)) / math.cos(box.pitch)
            T[:3, 3] = box.center + R @ np.array([u, 0.0, half[2] + 0.0005])
            node[f"s{n:05d}"].set_object(mg.Box([0.01, 2.0 * half[1], 0.001]), line)
            node[f"s{n:05d}"].set_transform(T)
            n += 1


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _html_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


# -- live viewer ----------------------------------------------------------------------------

def require_display(what: str = "the live viewer") -> None:
    """Raise :class:`DisplayUnavailableError` with a clear message when no display exists."""
    if not _display_present():
        raise DisplayUnavailableError(
            f"{what} needs a display, and this session has none (DISPLAY and WAYLAND_DISPLAY are unset). "
            f"Write a video instead (--video run.mp4) or an interactive HTML replay to open in a browser "
            f"(--html run.html; both work on `flatslip run` and `flatslip replay RUN_DIR`), or run with a "
            f"display (e.g. `xvfb-run -a flatslip ...` with a virtual one)")


def view_log(run_dir_or_log, speed: float = 1.0, robot=None, loop: bool = False, close_at_end: bool = False) -> float:
    """Play a run in MuJoCo's passive viewer at ``speed`` (1: real time), camera tracking the base.

    Args:
        loop: Start again at the end until the window is closed.
        close_at_end: Close the window after one playback instead of waiting for the user.

    Returns:
        Wall time of the playback, s.

    Raises:
        DisplayUnavailableError: no display (checked before anything opens).
    """
    require_display("the MuJoCo viewer (--viewer)")
    if not speed > 0:
        raise InvalidInputError(f"replay: speed must be > 0, got {speed!r}")
    import mujoco.viewer

    log = load_log(run_dir_or_log)
    from flatslip.core.terrain import terrain_of_log

    pose = PoseModel(robot, terrain=terrain_of_log(log))
    threads_before = set(threading.enumerate())
    try:
        viewer = mujoco.viewer.launch_passive(pose.m, pose.d, show_left_ui=False, show_right_ui=False)
    except Exception as exc:  # noqa: BLE001
        raise DisplayUnavailableError(f"the MuJoCo viewer could not open a window: {exc}") from exc
    # The viewer runs in a daemon thread that is still tearing its window down when close()
    # returns; a process that exits then crashes in GLFW (measured under Xvfb: a segmentation
    # fault at exit in 1 of 5 runs). Waiting for the thread to end avoids it.
    viewer_threads = set(threading.enumerate()) - threads_before
    try:
        return _play(viewer, pose, log, speed, loop, close_at_end)
    finally:
        viewer.close()
        for thread in viewer_threads:
            thread.join(timeout=5.0)


def _play(viewer, pose: PoseModel, log: dict, speed: float, loop: bool, close_at_end: bool) -> float:
    """Pace the log's samples into an open passive viewer; returns the last playback's wall time."""
    import mujoco

    t = log["t"] - log["t"][0]
    viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    viewer.cam.trackbodyid = pose.base_body
    viewer.cam.distance = TrackingCamera.distance
    viewer.cam.azimuth = TrackingCamera.azimuth
    viewer.cam.elevation = TrackingCamera.elevation
    played = 0.0
    while viewer.is_running():
        wall0 = time.perf_counter()
        for i in range(len(t)):
            if not viewer.is_running():
                return time.perf_counter() - wall0
            lag = t[i] / speed - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)
            elif i + 1 < len(t) and t[i + 1] / speed < time.perf_counter() - wall0:
                continue  # behind real time: skip samples rather than slow down
            with viewer.lock():
                pose.set_sample(log, i)
            viewer.sync()
        played = time.perf_counter() - wall0
        if close_at_end:
            return played
        if not loop:
            while viewer.is_running():
                time.sleep(0.05)
    return played
