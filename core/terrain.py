"""Uneven ground: the terrain a scenario describes, its geometry, and the height-map interface.

One description, three uses:

* :class:`TerrainSpec` is what a scenario's ``[terrain]`` table holds (docs/scenarios.md):
  steps up and down, slopes, seeded random rough ground and friction patches, laid out along
  the world x axis (the running direction of the built-in scenarios) over a strip of
  ``width`` centred on y = 0.
* :func:`terrain_boxes` turns it into static boxes, the one geometry every backend builds
  (MuJoCo geoms, PyBullet multibodies), so that the engines run exactly the same ground:
  each box's top face is one planar piece of the surface. A box model rather than height
  fields because both engines collide a sphere with a box exactly, while their height fields
  triangulate differently (MuJoCo's prisms, Bullet's triangle meshes) and would make the two
  grounds differ between grid points.
* :class:`HeightMap` is what planners may query: ground height, normal and friction at
  (x, y) in the world frame. :class:`TerrainHeightMap` evaluates a spec exactly (the same
  pieces as the boxes); a perception plugin can supply another one through the ``terrain``
  layer kind (:class:`~flatslip.core.interfaces.TerrainProvider`).

Surface (SI units, world frame, z up):

* the profile p(x) = Σ_steps h_i·[x ≥ x_i] + Σ_slopes tan(θ_j)·clip(x − x_j, 0, L_j): 0 before
  the first feature, piecewise linear, a step a jump of h_i at x_i;
* plus, inside a rough patch, a constant offset per square cell of side ``cell``, drawn
  uniformly in [−amplitude, amplitude] from ``numpy.random.default_rng(seed)``, row by row
  (x outer, y inner), so a seed gives the same ground everywhere;
* over x in [:data:`TERRAIN_X_START`, last feature + :data:`TERRAIN_RUNOUT`] and
  |y| ≤ width / 2. Outside that area the ground is the floor plane, put
  :data:`FLOOR_DROP` below the terrain's lowest point (so that no foot touches the plane and
  a box top at the same height at once: the two engines split coincident contacts differently).

At a step's x the height is the upper side's (the edge belongs to both faces).
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass

import numpy as np

from flatslip.core.errors import InvalidInputError

#: Where the terrain's boxes start along x, m (every run starts at x ≈ 0).
TERRAIN_X_START: float = -5.0
#: How far the terrain's last height continues past its last feature, m.
TERRAIN_RUNOUT: float = 30.0
#: The floor plane's depth below the terrain's lowest point, m.
FLOOR_DROP: float = 0.1
#: Limits against typos, not physics: heights (m), slope angle (deg), box count.
MAX_STEP: float = 0.5
MAX_SLOPE_DEG: float = 30.0
MAX_BOXES: int = 5000

__all__ = ["FrictionPatch", "HeightMap", "LevelGround", "Rough", "Slope", "Step", "TerrainBox", "TerrainHeightMap",
           "TerrainSpec", "floor_height", "terrain_boxes", "terrain_from_dict", "terrain_of_log"]


@dataclass(frozen=True)
class Step:
    """A change of ground height: ``height`` m (positive up) from ``x`` m on."""

    x: float
    height: float


@dataclass(frozen=True)
class Slope:
    """A ramp from ``x`` m over ``length`` m (along x) at ``angle`` rad (positive: uphill in +x);
    the height it gains is kept after it."""

    x: float
    length: float
    angle: float


@dataclass(frozen=True)
class Rough:
    """Random rough ground over x in [x_start, x_end] and |y| ≤ width / 2 (m): square cells of
    side ``cell`` m, each offset by a uniform draw in [−amplitude, amplitude] m."""

    x_start: float
    x_end: float
    amplitude: float
    cell: float = 0.2
    width: float = 1.2
    seed: int = 0


@dataclass(frozen=True)
class FrictionPatch:
    """Ground friction coefficient ``mu`` over x in [x_min, x_max], y in [y_min, y_max] (m).
    Later patches take precedence where patches overlap."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    mu: float


@dataclass(frozen=True)
class TerrainSpec:
    """The uneven ground of a scenario (module docstring).

    Attributes:
        steps: Height changes along x.
        slopes: Ramps along x.
        rough: Rough patches.
        friction_patches: Areas with their own friction coefficient (elsewhere: the run's
            ground friction, the model's ``mu`` or ``--friction``).
        width: Width of the terrain strip across y, centred on y = 0, m.
    """

    steps: tuple[Step, ...] = ()
    slopes: tuple[Slope, ...] = ()
    rough: tuple[Rough, ...] = ()
    friction_patches: tuple[FrictionPatch, ...] = ()
    width: float = 4.0

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def is_flat(self) -> bool:
        """No feature at all: the plain floor at z = 0."""
        return not (self.steps or self.slopes or self.rough or self.friction_patches)

    def x_end(self) -> float:
        """End of the terrain's boxes along x, m."""
        ends = [s.x for s in self.steps] + [s.x + s.length for s in self.slopes]
        ends += [r.x_end for r in self.rough] + [p.x_max for p in self.friction_patches]
        return max([0.0, *ends]) + TERRAIN_RUNOUT

    def as_dict(self) -> dict:
        """JSON-friendly form, the ``[terrain]`` table's keys (slope angles in degrees); what the
        log records (metrics.json ``terrain``, log.npz ``terrain_json``)."""
        out: dict = {"width": self.width}
        if self.steps:
            out["steps"] = [asdict(s) for s in self.steps]
        if self.slopes:
            out["slopes"] = [{"x": s.x, "length": s.length, "angle_deg": math.degrees(s.angle)} for s in self.slopes]
        if self.rough:
            out["rough"] = [asdict(r) for r in self.rough]
        if self.friction_patches:
            out["friction_patches"] = [asdict(p) for p in self.friction_patches]
        return out

    def to_json(self) -> str:
        """:meth:`as_dict` as a JSON string (sorted keys)."""
        return json.dumps(self.as_dict(), sort_keys=True)

    @staticmethod
    def from_json(text: str) -> TerrainSpec:
        """The inverse of :meth:`to_json` (e.g. from a log's ``terrain_json``)."""
        return terrain_from_dict(json.loads(text))


# -- validation ------------------------------------------------------------------------------
def _num(where: str, value, lo: float | None = None, hi: float | None = None, unit: str = "m",
         strict_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)):
        raise InvalidInputError(f"terrain field {where!r} must be a finite number in {unit}, got {value!r}")
    v = float(value)
    bad_lo = lo is not None and (v <= lo if strict_lo else v < lo)
    if bad_lo or (hi is not None and v > hi):
        lo_text = "" if lo is None else (f"> {lo}" if strict_lo else f">= {lo}")
        hi_text = "" if hi is None else f"<= {hi}"
        valid = " and ".join(t for t in (lo_text, hi_text) if t)
        raise InvalidInputError(f"terrain field {where!r} = {v} {unit} is out of range; valid: {valid} {unit}")
    return v


def _validate(spec: TerrainSpec) -> None:
    _num("width", spec.width, 0.0, 100.0, strict_lo=True)
    x0 = TERRAIN_X_START
    for i, s in enumerate(spec.steps):
        _num(f"steps[{i}].x", s.x, x0, 1000.0, strict_lo=True)
        _num(f"steps[{i}].height", s.height, -MAX_STEP, MAX_STEP)
    for i, s in enumerate(spec.slopes):
        _num(f"slopes[{i}].x", s.x, x0, 1000.0, strict_lo=True)
        _num(f"slopes[{i}].length", s.length, 0.0, 100.0, strict_lo=True)
        _num(f"slopes[{i}].angle", s.angle, -math.radians(MAX_SLOPE_DEG), math.radians(MAX_SLOPE_DEG), "rad")
    for i, r in enumerate(spec.rough):
        _num(f"rough[{i}].x_start", r.x_start, x0, 1000.0, strict_lo=True)
        _num(f"rough[{i}].x_end", r.x_end, r.x_start, 1000.0, strict_lo=True)
        _num(f"rough[{i}].amplitude", r.amplitude, 0.0, MAX_STEP)
        _num(f"rough[{i}].cell", r.cell, 0.02, 10.0)
        _num(f"rough[{i}].width", r.width, 0.0, spec.width, strict_lo=True)
        if isinstance(r.seed, bool) or not isinstance(r.seed, (int, np.integer)) or r.seed < 0:
            raise InvalidInputError(f"terrain field 'rough[{i}].seed' must be an integer >= 0, got {r.seed!r}")
    for i, p in enumerate(spec.friction_patches):
        _num(f"friction_patches[{i}].x_min", p.x_min, x0, 1000.0, strict_lo=True)
        _num(f"friction_patches[{i}].x_max", p.x_max, p.x_min, 1000.0, strict_lo=True)
        _num(f"friction_patches[{i}].y_min", p.y_min, -spec.width / 2, spec.width / 2)
        _num(f"friction_patches[{i}].y_max", p.y_max, p.y_min, spec.width / 2, strict_lo=True)
        _num(f"friction_patches[{i}].mu", p.mu, 0.0, 10.0, unit="(friction coefficient)", strict_lo=True)
    n = len(terrain_boxes(spec)) if not spec.is_flat else 0
    if n > MAX_BOXES:
        raise InvalidInputError(f"terrain: {n} boxes needed, more than {MAX_BOXES}; use larger rough cells "
                                f"('rough[].cell') or a narrower rough patch ('rough[].width')")


_TOP_KEYS = {"width", "steps", "slopes", "rough", "friction_patches"}
_KEYS = {
    "steps": ({"x", "height"}, {"x", "height"}),
    "slopes": ({"x", "length", "angle_deg"}, {"x", "length", "angle_deg"}),
    "rough": ({"x_start", "x_end", "amplitude", "cell", "width", "seed"}, {"x_start", "x_end", "amplitude"}),
    "friction_patches": ({"x_min", "x_max", "y_min", "y_max", "mu"}, {"x_min", "x_max", "y_min", "y_max", "mu"}),
}


def terrain_from_dict(data: dict, where: str = "terrain") -> TerrainSpec:
    """A :class:`TerrainSpec` from a ``[terrain]`` table (parsed TOML or :meth:`TerrainSpec.as_dict`).

    Raises:
        InvalidInputError: An unknown or missing key, a value of the wrong type or out of range;
            the message names the field (e.g. ``terrain.steps[1].height``) and what is valid.
    """
    if not isinstance(data, dict):
        raise InvalidInputError(f"{where} must be a table ([terrain]), got {data!r}")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise InvalidInputError(f"unknown field(s) {sorted(unknown)} in [{where}]; valid: {sorted(_TOP_KEYS)}")
    parts: dict[str, list] = {}
    for key, (valid, required) in _KEYS.items():
        items = data.get(key, [])
        if isinstance(items, dict):
            items = [items]
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            raise InvalidInputError(f"{where}.{key} must be an array of tables ([[{where}.{key}]]), got {items!r}")
        parts[key] = []
        for i, item in enumerate(items):
            bad = set(item) - valid
            if bad:
                raise InvalidInputError(f"unknown field(s) {sorted(bad)} in {where}.{key}[{i}]; valid: {sorted(valid)}")
            missing = sorted(required - set(item))
            if missing:
                raise InvalidInputError(f"missing field(s) {missing} in {where}.{key}[{i}]; required: {sorted(required)}")
            parts[key].append(item)
    try:
        steps = tuple(Step(_num(f"steps[{i}].x", s["x"]), _num(f"steps[{i}].height", s["height"]))
                      for i, s in enumerate(parts["steps"]))
        slopes = tuple(Slope(_num(f"slopes[{i}].x", s["x"]), _num(f"slopes[{i}].length", s["length"]),
                             math.radians(_num(f"slopes[{i}].angle_deg", s["angle_deg"], -MAX_SLOPE_DEG,
                                               MAX_SLOPE_DEG, "deg")))
                       for i, s in enumerate(parts["slopes"]))
        rough = tuple(Rough(_num(f"rough[{i}].x_start", r["x_start"]), _num(f"rough[{i}].x_end", r["x_end"]),
                            _num(f"rough[{i}].amplitude", r["amplitude"]), _num(f"rough[{i}].cell", r.get("cell", 0.2)),
                            _num(f"rough[{i}].width", r.get("width", 1.2)), r.get("seed", 0))
                      for i, r in enumerate(parts["rough"]))
        patches = tuple(FrictionPatch(*(_num(f"friction_patches[{i}].{k}", p[k], unit="m" if k != "mu" else "")
                                        for k in ("x_min", "x_max", "y_min", "y_max", "mu")))
                        for i, p in enumerate(parts["friction_patches"]))
        return TerrainSpec(steps, slopes, rough, patches, _num("width", data.get("width", 4.0)))
    except InvalidInputError as exc:
        msg = str(exc).replace("terrain field '", f"field '{where}.")
        raise InvalidInputError(msg) from None


# -- the surface -----------------------------------------------------------------------------
def _profile(spec: TerrainSpec, x: np.ndarray, left: bool = False) -> np.ndarray:
    """p(x) (module docstring), (N,) for x (N,); ``left``: the left limit at a step."""
    x = np.asarray(x, dtype=float)
    h = np.zeros_like(x)
    for s in spec.steps:
        h += s.height * ((x > s.x) if left else (x >= s.x))
    for s in spec.slopes:
        h += math.tan(s.angle) * np.clip(x - s.x, 0.0, s.length)
    return h


def _slope(spec: TerrainSpec, x: np.ndarray) -> np.ndarray:
    """dp/dx (right derivative), (N,)."""
    x = np.asarray(x, dtype=float)
    d = np.zeros_like(x)
    for s in spec.slopes:
        d += math.tan(s.angle) * ((x >= s.x) & (x < s.x + s.length))
    return d


def _rough_cells(r: Rough) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell edges along x (nx + 1,) and y (ny + 1,), and the offsets (nx, ny), m."""
    nx = max(1, int(math.ceil((r.x_end - r.x_start) / r.cell - 1e-9)))
    ny = max(1, int(math.ceil(r.width / r.cell - 1e-9)))
    xs = np.minimum(r.x_start + r.cell * np.arange(nx + 1), r.x_end)
    ys = np.minimum(-r.width / 2 + r.cell * np.arange(ny + 1), r.width / 2)
    offsets = np.random.default_rng(int(r.seed)).uniform(-r.amplitude, r.amplitude, size=(nx, ny))
    return xs, ys, offsets


def _rough_offset(spec: TerrainSpec, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.zeros(np.broadcast(x, y).shape)
    for r in spec.rough:
        xs, ys, off = _rough_cells(r)
        inside = (x >= r.x_start) & (x < r.x_end) & (np.abs(y) <= r.width / 2)
        ix = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, off.shape[0] - 1)
        iy = np.clip(np.searchsorted(ys, y, side="right") - 1, 0, off.shape[1] - 1)
        out = np.where(inside, off[ix, iy], out)
    return out


def _heights(spec: TerrainSpec, x, y, left: bool = False) -> np.ndarray:
    return _profile(spec, x, left) + _rough_offset(spec, x, y)


def floor_height(spec: TerrainSpec) -> float:
    """z of the floor plane under and around the terrain, m (module docstring)."""
    boxes = terrain_boxes(spec)
    low = min([0.0] + [float(min(b.z0, b.z1)) for b in boxes])
    return low - FLOOR_DROP


@dataclass(frozen=True)
class TerrainBox:
    """One static box of the terrain: its top face spans x in [x0, x1] and y in [y0, y1] (m),
    at height z0 at x0 and z1 at x1 (a plane tilted about y only); ``mu`` its friction
    coefficient, or None for the run's ground friction.

    :attr:`center`, :attr:`half_size` and :attr:`quat` give the box to an engine: centre (3,) m,
    half extents (3,) m in the box's axes, orientation (w, x, y, z) in the world.
    ``bottom`` is the world z the box reaches down to at least, m.
    """

    x0: float
    x1: float
    y0: float
    y1: float
    z0: float
    z1: float
    mu: float | None
    bottom: float

    @property
    def pitch(self) -> float:
        """Angle of the top face, rad (positive: rising in +x)."""
        return math.atan2(self.z1 - self.z0, self.x1 - self.x0)

    @property
    def half_size(self) -> np.ndarray:
        theta = self.pitch
        length = math.hypot(self.x1 - self.x0, self.z1 - self.z0)
        # Deep enough that the bottom face lies below ``bottom`` under the whole top face.
        depth = (max(self.z0, self.z1) - self.bottom) / math.cos(theta)
        return np.array([length / 2, (self.y1 - self.y0) / 2, max(depth, 0.01) / 2])

    @property
    def quat(self) -> np.ndarray:
        # A rotation by φ about y takes the x axis to (cos φ, 0, −sin φ): φ = −pitch.
        phi = -self.pitch
        return np.array([math.cos(phi / 2), 0.0, math.sin(phi / 2), 0.0])

    @property
    def center(self) -> np.ndarray:
        theta = self.pitch
        normal = np.array([-math.sin(theta), 0.0, math.cos(theta)])
        top = np.array([(self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2, (self.z0 + self.z1) / 2])
        return top - self.half_size[2] * normal


def terrain_boxes(spec: TerrainSpec) -> list[TerrainBox]:
    """The boxes that realise ``spec`` in an engine (module docstring), in a fixed order.

    The x axis is cut at every feature's edges (and every rough cell's), so that the surface is
    planar over each piece; each piece is cut across y where a rough patch or a friction patch
    begins or ends. Empty for a flat spec (the plain floor).
    """
    if spec.is_flat:
        return []
    w = spec.width / 2
    cuts = {TERRAIN_X_START, spec.x_end()}
    cuts.update(s.x for s in spec.steps)
    for s in spec.slopes:
        cuts.update((s.x, s.x + s.length))
    for r in spec.rough:
        cuts.update(_rough_cells(r)[0].tolist())
    for p in spec.friction_patches:
        cuts.update((p.x_min, p.x_max))
    xs = np.array(sorted(c for c in cuts if TERRAIN_X_START <= c <= spec.x_end()))
    lowest = min(float(np.min(_heights(spec, xs, np.zeros_like(xs)))),
                 float(np.min(_heights(spec, xs, np.zeros_like(xs), left=True))))
    lowest -= max([0.0] + [r.amplitude for r in spec.rough])
    bottom = min(lowest, 0.0) - FLOOR_DROP - 0.05
    boxes: list[TerrainBox] = []
    for a, b in zip(xs[:-1], xs[1:]):
        if b - a < 1e-9:
            continue
        mid = 0.5 * (a + b)
        ycuts = {-w, w}
        for r in spec.rough:
            if r.x_start <= mid < r.x_end:
                ycuts.update(_rough_cells(r)[1].tolist())
        for p in spec.friction_patches:
            if p.x_min <= mid < p.x_max:
                ycuts.update((p.y_min, p.y_max))
        ys = sorted(c for c in ycuts if -w <= c <= w)
        za = float(_profile(spec, np.array([a]))[0])
        zb = float(_profile(spec, np.array([b]), left=True)[0])
        for c, d in zip(ys[:-1], ys[1:]):
            if d - c < 1e-9:
                continue
            ym = 0.5 * (c + d)
            off = float(_rough_offset(spec, np.array(mid), np.array(ym)))
            mu = None
            for p in spec.friction_patches:
                if p.x_min <= mid < p.x_max and p.y_min <= ym < p.y_max:
                    mu = p.mu
            boxes.append(TerrainBox(float(a), float(b), float(c), float(d), za + off, zb + off, mu, bottom))
    return boxes


# -- the height-map interface ----------------------------------------------------------------
class HeightMap(ABC):
    """The ground as a planner may know it: height, normal and friction at world (x, y).

    Every method takes ``x`` and ``y`` in m in the world frame, as floats or arrays of one
    broadcastable shape S, and returns arrays of shape S (``normal``: S + (3,)).
    """

    @abstractmethod
    def height(self, x, y) -> np.ndarray:
        """Ground height z at (x, y), m."""

    @abstractmethod
    def normal(self, x, y) -> np.ndarray:
        """Unit upward surface normal at (x, y), world frame, shape S + (3,)."""

    def friction(self, x, y) -> np.ndarray:
        """Friction coefficient at (x, y), NaN where the map does not know it (the default)."""
        return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, np.nan)


class LevelGround(HeightMap):
    """Level ground at height ``z`` m everywhere (what a blind planner assumes: the ground
    continues at the height of the last touchdown)."""

    def __init__(self, z: float):
        self.z = float(z)

    def height(self, x, y) -> np.ndarray:
        return np.full(np.broadcast(np.asarray(x), np.asarray(y)).shape, self.z)

    def normal(self, x, y) -> np.ndarray:
        shape = np.broadcast(np.asarray(x), np.asarray(y)).shape
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), (*shape, 3)).copy()


class TerrainHeightMap(HeightMap):
    """The exact surface of a :class:`TerrainSpec` (module docstring): known ground truth.

    Args:
        spec: The terrain.
        ground_friction: Friction coefficient outside the friction patches (None: NaN there,
            unknown).
    """

    def __init__(self, spec: TerrainSpec, ground_friction: float | None = None):
        if not isinstance(spec, TerrainSpec):
            raise InvalidInputError(f"TerrainHeightMap: spec must be a TerrainSpec, got {type(spec).__name__}")
        self.spec = spec
        self.ground_friction = ground_friction
        self._floor = floor_height(spec) if not spec.is_flat else 0.0
        self._x_end = spec.x_end()

    def _inside(self, x, y) -> np.ndarray:
        return (x >= TERRAIN_X_START) & (x <= self._x_end) & (np.abs(y) <= self.spec.width / 2)

    def height(self, x, y) -> np.ndarray:
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        if self.spec.is_flat:
            return np.zeros(x.shape)
        h = np.maximum(_heights(self.spec, x, y), _heights(self.spec, x, y, left=True))
        return np.where(self._inside(x, y), h, self._floor)

    def normal(self, x, y) -> np.ndarray:
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        d = np.where(self._inside(x, y), _slope(self.spec, x), 0.0)
        n = np.stack([-d, np.zeros_like(d), np.ones_like(d)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def friction(self, x, y) -> np.ndarray:
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        base = np.nan if self.ground_friction is None else float(self.ground_friction)
        out = np.full(x.shape, base)
        for p in self.spec.friction_patches:
            out = np.where((x >= p.x_min) & (x < p.x_max) & (y >= p.y_min) & (y < p.y_max), p.mu, out)
        return out



def terrain_of_log(log) -> TerrainSpec | None:
    """The terrain a run's log (its arrays, e.g. ``np.load("log.npz")``) ran on, from its
    ``terrain_json``; None for a run on the flat floor (no such array)."""
    if "terrain_json" not in log:
        return None
    return TerrainSpec.from_json(str(np.asarray(log["terrain_json"])[()]))
