"""3-D scenes for the retina / film tracer: the :class:`Scene`, its TOML file format, and
the packed arrays the kernels take (intersection: :mod:`vrr_clinic.render.intersect`,
shading: :mod:`vrr_clinic.render.shading`, BVH: :mod:`vrr_clinic.render.bvh`, OBJ meshes:
:mod:`vrr_clinic.render.obj_mesh`).

Frames. A scene file uses the *viewer's* frame in metres: x to the viewer's (patient's)
right, y up, and distance straight ahead. The optics core uses mm with x to the examiner's
right, y up and z into the eye, so a scene point (x, y, d) m sits at (-1000 x, 1000 y,
-1000 d) mm; the origin is the front vertex of the optical system (corneal apex or first
lens vertex). Both frames have the same handedness, so rotations carry over unchanged.

Radiometry. Surfaces are self-luminous Lambertian emitters: ``luminance`` (cd/m^2) times
the texture's relative value; disk emitters give ``radiance`` (cd/m^2). Point emitters
cannot be hit by rays traced from the film, so they are handled by light tracing
(:mod:`vrr_clinic.render.light_tracing`): a point at infinity gives ``illuminance_lux`` at
the eye (``radiance`` is accepted as an alias), a point at a position gives
``intensity_cd`` (alias ``radiance``).
Rays that miss all geometry query the optional two-plane light field, then the environment.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserError
from .bvh import BVH_THRESHOLD, build_bvh
from .intersect import PRIM_DISK, PRIM_PLANE, PRIM_SPHERE, PRIM_TRI
from .obj_mesh import MAX_TRIANGLES, read_obj
from .textures import KIND_IMAGE, TextureTable

__all__ = ["Scene", "load_scene", "parse_scene", "scene_features", "full_build", "FEATURES",
           "MAX_SCENE_NUMBER", "MAX_SCENE_COORD_M", "MAX_TRIANGLES"]


def _view_to_optics(v) -> np.ndarray:
    """Viewer-frame vector (right, up, forward) -> optics-frame (examiner right, up, +z in)."""
    v = np.asarray(v, dtype=np.float64)
    return np.array([-v[0], v[1], -v[2]])


def _rotation(deg) -> np.ndarray:
    """Rotation matrix (viewer frame) from Euler angles [about x, about y, about z] in deg."""
    ax, ay, az = (math.radians(float(a)) for a in deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


#: limits of a scene file: magnitude of any number and of any coordinate (m); the
#: triangle cap is :data:`vrr_clinic.render.obj_mesh.MAX_TRIANGLES`
MAX_SCENE_NUMBER = 1e30
MAX_SCENE_COORD_M = 1e7


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _num(d: dict, key: str, what: str, default=None, positive=False) -> float:
    if key not in d:
        if default is None:
            raise UserError(f"{what}: missing '{key}'")
        return float(default)
    try:
        v = float(d[key])
    except (TypeError, ValueError, OverflowError):
        raise UserError(f"{what}: '{key}' must be a number, got {_short(d[key])}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (not positive and v < 0
                                                           and key not in ("offset",)):
        raise UserError(f"{what}: '{key}' must be a {'positive' if positive else 'non-negative'}"
                        f" finite number, got {_short(d[key])}")
    if abs(v) > MAX_SCENE_NUMBER:
        raise UserError(f"{what}: '{key}' = {v:g} is implausibly large")
    return v


def _vec(d: dict, key: str, n: int, what: str, default=None) -> np.ndarray:
    if key not in d:
        if default is None:
            raise UserError(f"{what}: missing '{key}'")
        return np.asarray(default, dtype=np.float64)
    try:
        v = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise UserError(f"{what}: '{key}' must be a list of {n} numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise UserError(f"{what}: '{key}' must be a list of {n} finite numbers, "
                        f"got {_short(d[key])}")
    if np.any(np.abs(v) > MAX_SCENE_COORD_M):
        raise UserError(f"{what}: '{key}' has a value beyond {MAX_SCENE_COORD_M:g}")
    return v


@dataclass
class Scene:
    """A packed scene (optics frame, mm). Build with :func:`load_scene` or :func:`parse_scene`."""

    planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 12)))
    plane_tex: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    spheres: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    tris: np.ndarray = field(default_factory=lambda: np.zeros((0, 10)))
    disks: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))
    #: point emitters (K, 5): kind (0 at a position, 1 at infinity), xyz (mm or the unit
    #: direction light travels, optics frame), strength (cd, or lux at the eye)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    env_luminance: float = 0.0
    env_tex: int = -1
    textures: TextureTable = field(default_factory=TextureTable)
    light_field: object | None = None     # a lightfield.LightField
    source: str = "<dict>"
    #: None = automatic (BVH above BVH_THRESHOLD primitives), or "bvh" / "linear"
    force_accel: str | None = None
    _packed: tuple | None = None

    @property
    def n_primitives(self) -> int:
        """Number of planes, spheres, triangles and disks."""
        return (self.planes.shape[0] + self.spheres.shape[0] + self.tris.shape[0]
                + self.disks.shape[0])

    @property
    def uses_bvh(self) -> bool:
        """Whether tracing uses a BVH: ``force_accel`` if set, else more than BVH_THRESHOLD
        primitives."""
        if self.force_accel is not None:
            return self.force_accel == "bvh" and self.n_primitives > 0
        return self.n_primitives > BVH_THRESHOLD

    @property
    def accel(self) -> str:
        """``"bvh"`` or ``"linear"``."""
        return "bvh" if self.uses_bvh else "linear"

    @property
    def is_single_point_emitter(self) -> bool:
        """True for a scene of exactly one point source and nothing else."""
        return (self.points.shape[0] == 1 and self.n_primitives == 0
                and self.light_field is None)

    def packed(self) -> tuple:
        """The tuple of arrays the numba kernels take (cached)."""
        if self._packed is None:
            self._packed = _pack(self)
        return self._packed


def _prim_bounds(sc: Scene):
    lo, hi, typ, idx = [], [], [], []
    for i, p in enumerate(sc.planes):
        c, u, v = p[0:3], p[3:6], p[6:9]
        corners = np.array([c + a * p[9] * u + b * p[10] * v for a in (-1, 1) for b in (-1, 1)])
        lo.append(corners.min(0) - 1e-6)
        hi.append(corners.max(0) + 1e-6)
        typ.append(PRIM_PLANE)
        idx.append(i)
    for i, s in enumerate(sc.spheres):
        lo.append(s[0:3] - s[3])
        hi.append(s[0:3] + s[3])
        typ.append(PRIM_SPHERE)
        idx.append(i)
    for i, t in enumerate(sc.tris):
        v0 = t[0:3]
        pts = np.array([v0, v0 + t[3:6], v0 + t[6:9]])
        lo.append(pts.min(0) - 1e-6)
        hi.append(pts.max(0) + 1e-6)
        typ.append(PRIM_TRI)
        idx.append(i)
    for i, d in enumerate(sc.disks):
        lo.append(d[0:3] - d[6])
        hi.append(d[0:3] + d[6])
        typ.append(PRIM_DISK)
        idx.append(i)
    n = len(typ)
    return (np.array(lo).reshape(n, 3), np.array(hi).reshape(n, 3),
            np.array(typ, dtype=np.int64), np.array(idx, dtype=np.int64))


def _pack(sc: Scene) -> tuple:
    lo, hi, typ, idx = _prim_bounds(sc)
    if sc.uses_bvh:
        order, nmin, nmax, left, right, start, count = build_bvh(lo, hi)
        typ, idx = typ[order], idx[order]
        use = 1
    else:
        nmin = np.zeros((1, 3))
        nmax = np.zeros((1, 3))
        left = right = start = count = np.zeros(1, np.int64)
        use = 0
    tex_meta, tex_dark, tex_pix = sc.textures.packed()
    env = np.array([sc.env_luminance, float(sc.env_tex)])
    if sc.light_field is not None:
        lf_meta, lf_n, lf_data = sc.light_field.packed()
    else:
        lf_meta, lf_n, lf_data = np.zeros(10), np.zeros(4, np.int64), np.zeros(1, np.float32)
    c = np.ascontiguousarray
    return (c(sc.planes, dtype=np.float64).reshape(-1, 12), c(sc.plane_tex, dtype=np.int64),
            c(sc.spheres, dtype=np.float64).reshape(-1, 5),
            c(sc.tris, dtype=np.float64).reshape(-1, 10),
            c(sc.disks, dtype=np.float64).reshape(-1, 8),
            c(typ), c(idx), c(nmin, dtype=np.float64), c(nmax, dtype=np.float64),
            c(left), c(right), c(start), c(count),
            # the BVH flag; its dtype tells the shading kernels whether to compile the BVH
            # traversal at all (int64: a BVH scene, int8: primitives tested one by one)
            np.array([use], np.int64 if use else np.int8),
            tex_meta, tex_dark, tex_pix, env, c(lf_meta, dtype=np.float64),
            c(lf_n, dtype=np.int64), c(lf_data, dtype=np.float32),
            scene_features(sc))


#: what a packed scene's feature tags name, in order (see :func:`scene_features`)
FEATURES = ("planes", "spheres", "triangles", "disks", "light field", "environment map",
            "image textures")


def _tag(present: bool) -> bool | None:
    return True if present else None


def scene_features(sc: Scene) -> tuple:
    """The scene's feature tags: one per :data:`FEATURES` entry, True when the scene has
    it, None when not. The shading kernels dispatch on their numba types, boolean or none
    (:mod:`vrr_clinic.render.shading`; no data to carry, unlike zero-length arrays), so
    numba compiles the render kernel for what the scene contains: a checker plane in a
    constant environment types neither the light field, the environment map, image
    textures nor spheres, triangles and disks. Each combination is its own signature of
    the same kernels, cached by numba."""
    image = any(m[0] == KIND_IMAGE for m in sc.textures.meta)
    return (_tag(sc.planes.shape[0] > 0), _tag(sc.spheres.shape[0] > 0),
            _tag(sc.tris.shape[0] > 0), _tag(sc.disks.shape[0] > 0),
            _tag(sc.light_field is not None), _tag(sc.env_tex >= 0), _tag(image))


def full_build(packed: tuple) -> tuple:
    """A packed scene with every feature tag set: the render kernel's full build (every
    primitive kind, light field, environment map, image textures), for tests comparing it
    with the scene's own build."""
    return packed[:-1] + (tuple(_tag(True) for _ in FEATURES),)


# --------------------------------------------------------------------------------------
# parsing


def load_scene(path: str | Path) -> Scene:
    """Read a scene TOML file (see ``docs/render.md``)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"scene file not found: {p}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"scene file {p} is not valid TOML: {exc}") from None
    sc = parse_scene(data, base_dir=p.parent)
    sc.source = str(p)
    if sc.n_primitives == 0 and len(sc.points) == 0 and sc.light_field is None and \
            not sc.env_luminance > 0:
        raise UserError(f"scene file {p} has nothing to see: no plane, sphere, mesh, emitter "
                        "or light field, and no environment luminance")
    return sc


def parse_scene(data: dict, base_dir: Path | None = None) -> Scene:
    """Build a :class:`Scene` from the parsed TOML dictionary."""
    known = {"plane", "sphere", "mesh", "emitter", "environment", "light_field", "name",
             "description"}
    unknown = set(data) - known
    if unknown:
        raise UserError(f"scene: unknown section(s) {_short(sorted(map(str, unknown)))}; "
                        f"expected {sorted(known)}")
    sc = Scene()
    _parse_planes(sc, data, base_dir)
    spheres = [_sphere_row(s, f"sphere {k + 1}") for k, s in enumerate(_list(data, "sphere"))]
    if spheres:
        sc.spheres = np.array(spheres)
    tris = []
    for k, m in enumerate(_list(data, "mesh")):
        tris.extend(_mesh_triangles(m, f"mesh {k + 1}", base_dir))
        if len(tris) > MAX_TRIANGLES:
            raise UserError(f"scene: more than {MAX_TRIANGLES:,} triangles")
    if tris:
        sc.tris = np.array(tris)
    _parse_emitters(sc, data)
    env = data.get("environment", {})
    if env:
        if not isinstance(env, dict):
            raise UserError("environment must be a table")
        sc.env_luminance = _num(env, "luminance", "environment", default=1.0)
        if "texture" in env:
            sc.env_tex = sc.textures.add_spec(str(env["texture"]), base_dir)
    lf = data.get("light_field")
    if lf:
        from .lightfield import load_light_field

        if not isinstance(lf, dict) or "path" not in lf:
            raise UserError("light_field needs a 'path'")
        lp = Path(str(lf["path"]))
        if not lp.is_absolute() and base_dir is not None:
            lp = base_dir / lp
        sc.light_field = load_light_field(lp)
    return sc


def _parse_planes(sc: Scene, data: dict, base_dir: Path | None) -> None:
    """The ``[[plane]]`` tables: textured rectangles (their textures added in order)."""
    tex = sc.textures
    planes, ptex = [], []
    for k, pl in enumerate(_list(data, "plane")):
        what = f"plane {k + 1}"
        dist = _num(pl, "distance_m", what, positive=True)
        spec = str(pl.get("texture", "white"))
        chart = _vision_chart(spec, dist, base_dir)
        default_size = [1.0, 1.0] if chart is None else chart[1]
        size = _vec(pl, "size_m", 2, what, default=default_size)
        if np.any(size <= 0):
            raise UserError(f"{what}: size_m must be positive")
        off = _vec(pl, "offset_m", 2, what, default=[0.0, 0.0])
        rot = _rotation(_vec(pl, "rotate_deg", 3, what, default=[0, 0, 0]))
        lum = _num(pl, "luminance", what, default=100.0 if chart is None else chart[2])
        c = _view_to_optics([off[0], off[1], dist]) * 1000.0
        u = _view_to_optics(rot @ np.array([1.0, 0, 0]))
        v = _view_to_optics(rot @ np.array([0, 1.0, 0]))
        planes.append(np.concatenate([c, u, v, [size[0] * 500.0, size[1] * 500.0, lum]]))
        if chart is not None:
            ptex.append(tex.add_image(chart[0], f"chart {spec}"))
        else:
            checks = pl.get("checks", 8)
            if isinstance(checks, bool) or not isinstance(checks, int) or not 1 <= checks <= 4096:
                raise UserError(f"{what}: checks must be an integer 1..4096, got {_short(checks)}")
            ptex.append(tex.add_spec(spec, base_dir, checks=checks,
                                     dark=_num(pl, "dark", what, default=0.0)))
    if planes:
        sc.planes = np.array(planes)
        sc.plane_tex = np.array(ptex, dtype=np.int64)


def _sphere_row(s: dict, what: str) -> list:
    """A ``[[sphere]]`` table as its packed row (centre mm, radius mm, luminance)."""
    c = _view_to_optics(_vec(s, "center_m", 3, what)) * 1000.0
    r = _num(s, "radius_m", what, positive=True) * 1000.0
    return [c[0], c[1], c[2], r, _num(s, "luminance", what, default=100.0)]


def _point_emitter_row(e: dict, what: str) -> list:
    """A point ``[[emitter]]`` as (kind, xyz, strength): at infinity from ``direction_deg``
    (illuminance at the eye), or at ``position_m`` (intensity)."""
    if "direction_deg" in e:
        az, el = _vec(e, "direction_deg", 2, what)
        az, el = math.radians(az), math.radians(el)
        to_src = _view_to_optics([math.sin(az) * math.cos(el), math.sin(el),
                                  math.cos(az) * math.cos(el)])
        val = e.get("illuminance_lux", e.get("radiance", 1.0))
        return [1.0, *(-to_src), _num({"v": val}, "v", what)]
    if "position_m" in e:
        p = _view_to_optics(_vec(e, "position_m", 3, what)) * 1000.0
        if p[2] >= 0:
            raise UserError(f"{what}: position_m must be in front of the eye (z > 0)")
        val = e.get("intensity_cd", e.get("radiance", 1.0))
        return [0.0, *p, _num({"v": val}, "v", what)]
    raise UserError(f"{what}: a point emitter needs direction_deg or position_m")


def _disk_emitter_row(e: dict, what: str) -> list:
    """A disk ``[[emitter]]`` as (centre mm, unit normal, radius mm, radiance)."""
    p = _view_to_optics(_vec(e, "position_m", 3, what)) * 1000.0
    nrm = _view_to_optics(_vec(e, "normal", 3, what, default=[0.0, 0.0, -1.0]))
    nn = float(np.linalg.norm(nrm))
    if nn == 0:
        raise UserError(f"{what}: normal must be non-zero")
    r = _num(e, "radius_m", what, positive=True) * 1000.0
    return [*p, *(nrm / nn), r, _num(e, "radiance", what, default=1.0)]


def _parse_emitters(sc: Scene, data: dict) -> None:
    """The ``[[emitter]]`` tables: disks (geometry) and point sources (light traced)."""
    disks, points = [], []
    for k, e in enumerate(_list(data, "emitter")):
        what = f"emitter {k + 1}"
        typ = str(e.get("type", "point"))
        if typ == "point":
            points.append(_point_emitter_row(e, what))
        elif typ == "disk":
            disks.append(_disk_emitter_row(e, what))
        else:
            raise UserError(f"{what}: type must be 'point' or 'disk', got {_short(typ)}")
    if disks:
        sc.disks = np.array(disks)
    if points:
        sc.points = np.array(points)


def _vision_chart(spec: str, distance_m: float, base_dir: Path | None):
    """An acuity chart of the vision stage (``charts/NAME.toml``, e.g. ``snellen``) rendered
    for viewing at ``distance_m``: (relative luminance image, size_m, white luminance), or
    None if ``spec`` is not such a chart (procedural textures and image files win)."""
    from .textures import IMAGE_SUFFIXES, PROCEDURAL

    if spec.lower() in PROCEDURAL or Path(spec).suffix.lower() in IMAGE_SUFFIXES:
        return None
    if base_dir is not None and (base_dir / spec).is_file():
        return None
    from ..vision.charts import ChartSpec, charts_dir, render_chart

    if not (charts_dir() / f"{spec}.toml").is_file():
        return None
    cs = ChartSpec.load(spec)
    rc = render_chart(cs, distance_m=distance_m, arcmin_per_px=0.25)
    lum = rc.image.luminance()
    white = float(cs.luminance_cd_m2)
    w_deg, h_deg = rc.image.field_deg()
    size = [2 * distance_m * math.tan(math.radians(w_deg) / 2),
            2 * distance_m * math.tan(math.radians(h_deg) / 2)]
    return lum / white, size, white


def _list(data: dict, key: str) -> list:
    v = data.get(key, [])
    if isinstance(v, dict):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise UserError(f"scene: '{key}' must be an array of tables ([[{key}]])")
    return v


def _mesh_triangles(m: dict, what: str, base_dir: Path | None) -> list:
    if "path" in m:
        p = Path(str(m["path"]))
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        verts, faces = read_obj(p)
    elif not isinstance(m.get("vertices_m"), list) or not isinstance(m.get("faces"), list):
        raise UserError(f"{what}: needs 'path' (OBJ) or 'vertices_m' and 'faces' lists")
    else:
        try:
            verts = np.asarray(m["vertices_m"], dtype=np.float64)
            faces = np.asarray(m["faces"], dtype=np.int64)
        except KeyError as exc:
            raise UserError(f"{what}: needs 'path' (OBJ) or 'vertices_m' and 'faces'"
                            f" (missing {exc})") from None
        except (TypeError, ValueError, OverflowError):
            raise UserError(f"{what}: vertices_m / faces are malformed") from None
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise UserError(f"{what}: vertices must be N x 3 and faces M x 3")
    if not np.isfinite(verts).all() or np.abs(verts).max(initial=0.0) > MAX_SCENE_COORD_M:
        raise UserError(f"{what}: vertices must be finite and within {MAX_SCENE_COORD_M:g} m")
    if len(faces) > MAX_TRIANGLES:
        raise UserError(f"{what}: more than {MAX_TRIANGLES:,} triangles")
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise UserError(f"{what}: a face index is out of range")
    scale = _num(m, "scale", what, default=1.0, positive=True)
    off = _vec(m, "offset_m", 3, what, default=[0.0, 0.0, 0.0])
    rot = _rotation(_vec(m, "rotate_deg", 3, what, default=[0, 0, 0]))
    lum = _num(m, "luminance", what, default=100.0)
    vw = (verts * scale) @ rot.T + off
    vo = np.column_stack([-vw[:, 0], vw[:, 1], -vw[:, 2]]) * 1000.0
    out = []
    for f in faces:
        a, b, c = vo[f[0]], vo[f[1]], vo[f[2]]
        out.append(np.concatenate([a, b - a, c - a, [lum]]))
    return out
