"""The render kernel's builds for what a scene contains: each scene's build gives the full
build's image bit for bit, and a checker plane's build does not compile the light field,
the environment map, image textures or the other primitive kinds."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit, typeof

from tests.support.meshes import grid_mesh
from vrr_clinic.imageio import write_exr
from vrr_clinic.render import shading
from vrr_clinic.render.camera_setup import make_camera
from vrr_clinic.render.integrator import render
from vrr_clinic.render.lightfield import save_light_field
from vrr_clinic.render.lightfield_capture import build_light_field
from vrr_clinic.render.scene import FEATURES, Scene, full_build, load_scene, parse_scene
from vrr_clinic.resources import charts_dir


def _mesh(n, z_m):
    return grid_mesh(n, z_m, pitch_m=0.03, origin_m=(-0.15, -0.05))


def _scenes(tmp_path) -> dict[str, dict]:
    """Scenes that together use every feature (the first uses all of them at once)."""
    x = np.linspace(0.0, 1.0, 48)
    write_exr(tmp_path / "tex.exr", 0.3 + 0.6 * np.outer(x, x[::-1]))
    write_exr(tmp_path / "env.exr", 0.5 + 0.5 * np.outer(np.sin(6 * x), np.cos(4 * x)))
    src = parse_scene({"plane": [{"distance_m": 2.0, "size_m": [1.2, 1.2],
                                  "texture": str(tmp_path / "tex.exr"), "luminance": 20.0}]})
    save_light_field(build_light_field(src, uv_distance_m=0.5, st_distance_m=2.0,
                                       uv_size_m=(0.06, 0.06), st_size_m=(0.9, 0.9),
                                       n_uv=(3, 3), n_st=(17, 17)), tmp_path / "lf")
    verts, faces = _mesh(6, 0.9)
    everything = {
        "plane": [{"distance_m": 1.0, "size_m": [0.2, 0.2], "offset_m": [-0.12, 0.0],
                   "texture": "checker", "checks": 6, "dark": 0.1},
                  {"distance_m": 1.1, "size_m": [0.2, 0.2], "offset_m": [0.12, 0.1],
                   "texture": "grid", "checks": 4, "rotate_deg": [10, 20, 5]},
                  {"distance_m": 1.2, "size_m": [0.15, 0.15], "offset_m": [0.0, -0.15],
                   "texture": str(tmp_path / "tex.exr"), "luminance": 50.0}],
        "sphere": [{"center_m": [0.05, 0.12, 0.8], "radius_m": 0.04, "luminance": 30.0}],
        "mesh": [{"vertices_m": verts, "faces": faces, "luminance": 7.0}],
        "emitter": [{"type": "disk", "position_m": [-0.1, -0.12, 0.7], "radius_m": 0.03,
                     "radiance": 80.0}],
        "environment": {"luminance": 2.0, "texture": str(tmp_path / "env.exr")},
        "light_field": {"path": str(tmp_path / "lf")},
    }
    return {
        "everything": everything,
        "checker plane": {"plane": [{"distance_m": 1.0, "size_m": [0.3, 0.3],
                                     "texture": "checker", "checks": 8}],
                          "environment": {"luminance": 3.0}},
        "spheres and disks": {"sphere": everything["sphere"], "emitter": everything["emitter"]},
        "light field": {"light_field": everything["light_field"],
                        "environment": {"luminance": 1.0}},
        "environment map": {"environment": everything["environment"]},
        "mesh (BVH)": {"mesh": [{"vertices_m": _mesh(12, 0.9)[0],
                                 "faces": _mesh(12, 0.9)[1], "luminance": 7.0}]},
    }


def _tags(sc: Scene) -> dict[str, bool]:
    return {name: t is not None for name, t in zip(FEATURES, sc.packed()[-1],
                                                        strict=True)}


def _render(cam, sc: Scene, full: bool) -> dict:
    if full:
        sc._packed = full_build(sc.packed())
    return render(cam, sc, width=24, height=16, spp=4, fov_deg=25.0, adaptive=0.3)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    return _scenes(tmp_path_factory.mktemp("builds"))


# Every feature's gate is off in the checker plane's build (planes only) and the planes'
# in the mesh's, so those two and the all-feature scene (the full build itself) run by
# default; scenes with one other feature each compile one more build apiece (5-8 s from an
# empty cache) and run with ``-m slow``.
_SLOW = pytest.mark.slow


@pytest.mark.parametrize("name", ["everything", "checker plane", "mesh (BVH)",
                                  pytest.param("spheres and disks", marks=_SLOW),
                                  pytest.param("light field", marks=_SLOW),
                                  pytest.param("environment map", marks=_SLOW)])
def test_each_scene_build_equals_the_full_build(scenes, name):
    cam = make_camera("dgauss.50mm", focus_m=1.0)
    own = _render(cam, parse_scene(scenes[name]), full=False)
    full = _render(cam, parse_scene(scenes[name]), full=True)
    assert np.array_equal(own["image"], full["image"])
    assert np.array_equal(own["stderr"], full["stderr"])
    assert own["missed_fraction"] == full["missed_fraction"]
    assert own["vignetted_fraction"] == full["vignetted_fraction"]
    assert np.isfinite(own["image"]).all() and own["image"].max() > 0


def test_the_everything_scene_uses_every_feature(scenes):
    sc = parse_scene(scenes["everything"])
    assert all(_tags(sc).values())
    res = _render(make_camera("dgauss.50mm", focus_m=1.0), sc, full=False)
    assert 0.0 < res["missed_fraction"] < 1.0  # rays reach both geometry and background


def test_feature_tags_of_the_bundled_checker_scene():
    sc = load_scene(charts_dir() / "scenes" / "checker_1m.toml")
    assert _tags(sc) == {name: name == "planes" for name in FEATURES}


def _compiled(py_func, args):
    """A fresh (uncached) compilation of ``py_func`` for ``args``: (its LLVM IR, the names
    of its typed variables, inlined callees' included)."""
    d = njit(py_func)
    sig = tuple(typeof(a) for a in args)
    d.compile(sig)
    names = " ".join(str(k) for k in d.overloads[sig].type_annotation.typemap)
    return d.inspect_llvm(sig), names


def test_the_checker_build_does_not_compile_what_the_scene_lacks(scenes):
    """Compiled afresh for the checker plane, the miss shading types neither the light-field
    lookup nor the environment map (no atan2 / asin in its code), and the primitive hits
    only the plane intersection; the full build has all of them."""
    packed = parse_scene(scenes["checker plane"]).packed()
    full = full_build(packed)
    ray = (0.0, 0.0, 0.0, 0.1, 0.2, -0.97)

    def bg_args(p):
        f = p[-1]
        return ((f[4], f[5], f[6]), p[17][0], int(p[17][1]), p[18], p[19], p[20], p[14],
                p[15], p[16], *ray)

    lean, lean_names = _compiled(shading._background.py_func, bg_args(packed))
    rich, rich_names = _compiled(shading._background.py_func, bg_args(full))
    assert "atan2" in rich and "asin" in rich and "lf_query" in rich_names
    assert "atan2" not in lean and "asin" not in lean and "lf_query" not in lean_names
    assert len(lean) < len(rich) / 3

    def hits_args(p):
        f = p[-1]
        m = 4
        return ((f[0], f[1], f[2], f[3]), 0, p[0], 0, 0, m, np.zeros((3, m)),
                np.ones((3, m)), 1.0, np.zeros(m, np.uint8), np.full(m, 1e300),
                np.full(m, -1, np.int64), np.full(m, -1, np.int64))

    _, lean_names = _compiled(shading._prim_hits.py_func, hits_args(packed))
    _, rich_names = _compiled(shading._prim_hits.py_func, hits_args(full))
    others = ("hit_sphere", "hit_triangle", "hit_disk")
    assert "hit_plane" in lean_names and not any(h in lean_names for h in others)
    assert all(h in rich_names for h in others)
