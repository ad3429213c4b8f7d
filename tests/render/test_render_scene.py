"""Scenes: TOML parsing, intersections against closed forms, BVH against brute force."""

import math

import numpy as np
import pytest

from tests.support.meshes import grid_mesh
from vrr_clinic.errors import UserError
from vrr_clinic.imageio import write_exr
from vrr_clinic.render.scene import load_scene, parse_scene
from vrr_clinic.render.shading import HIT_GEOMETRY, HIT_NONE, radiance


def _dirs(v):
    d = np.asarray(v, dtype=float).T
    return d / np.linalg.norm(d, axis=0)


def test_checker_plane_closed_form():
    sc = parse_scene({"plane": [{"distance_m": 2.0, "size_m": [1.0, 1.0], "texture": "checker",
                                 "checks": 4, "luminance": 80.0, "dark": 0.25}],
                      "environment": {"luminance": 3.0}})
    assert sc.accel == "linear"
    rng = np.random.default_rng(0)
    # viewer-frame targets on the plane (x right, y up), optics frame = (-x, y, -z)
    xv = rng.uniform(-0.6, 0.6, 400)
    yv = rng.uniform(-0.6, 0.6, 400)
    d = np.stack([-xv * 1000, yv * 1000, -2000 * np.ones_like(xv)])
    d /= np.linalg.norm(d, axis=0)
    L, hit = radiance(sc, np.zeros((3, 400)), d)
    inside = (np.abs(xv) <= 0.5) & (np.abs(yv) <= 0.5)
    i = np.floor((xv + 0.5) * 4).astype(int)
    j = np.floor((yv + 0.5) * 4).astype(int)
    ref = np.where((i + j) % 2 == 0, 80.0, 0.25 * 80.0)
    ref = np.where(inside, ref, 3.0)
    edge = (np.abs(((xv + 0.5) * 4) % 1 - 0.5) > 0.499) | (np.abs(((yv + 0.5) * 4) % 1 - 0.5)
                                                          > 0.499)
    np.testing.assert_allclose(L[~edge], ref[~edge])
    assert np.all(hit[inside] == HIT_GEOMETRY) and np.all(hit[~inside] == HIT_NONE)


def test_sphere_intersection_matches_geometry():
    sc = parse_scene({"sphere": [{"center_m": [0.0, 0.0, 1.0], "radius_m": 0.1,
                                  "luminance": 7.0}], "environment": {"luminance": 1.0}})
    ang = np.radians(np.linspace(0, 10, 201))
    d = np.stack([np.sin(ang), np.zeros_like(ang), -np.cos(ang)])
    L, _ = radiance(sc, np.zeros((3, ang.size)), d)
    # the sphere subtends asin(0.1 / 1.0) = 5.739 deg
    edge = math.degrees(math.asin(0.1))
    deg = np.degrees(ang)
    assert np.all(L[deg < edge - 0.05] == 7.0) and np.all(L[deg > edge + 0.05] == 1.0)


def test_bvh_matches_brute_force():
    v1, f1 = grid_mesh(12, 0.8)
    data = {"mesh": [{"vertices_m": v1, "faces": f1, "luminance": 5.0}],
            "sphere": [{"center_m": [0.05, 0.02, 0.6], "radius_m": 0.03, "luminance": 9.0}],
            "plane": [{"distance_m": 1.5, "size_m": [1, 1], "texture": "checker"}],
            "environment": {"luminance": 0.5}}
    auto = parse_scene(data)
    assert auto.n_primitives > 32 and auto.accel == "bvh"
    lin = parse_scene(data)
    lin.force_accel = "linear"
    rng = np.random.default_rng(4)
    n = 20000
    d = np.stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), -np.ones(n)])
    d /= np.linalg.norm(d, axis=0)
    o = np.zeros((3, n))
    a, _ = radiance(auto, o, d)
    b, _ = radiance(lin, o, d)
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a)) >= 3


def test_exr_texture_bilinear_is_exact_on_a_ramp(tmp_path):
    ramp = np.tile(np.linspace(0.0, 1.0, 32), (16, 1))
    write_exr(tmp_path / "ramp.exr", ramp)
    (tmp_path / "s.toml").write_text(
        '[[plane]]\ndistance_m = 1.0\nsize_m = [1.0, 0.5]\ntexture = "ramp.exr"\n'
        "luminance = 10.0\n")
    sc = load_scene(tmp_path / "s.toml")
    xv = np.linspace(-0.45, 0.45, 50)      # inside the texel-centre range
    d = np.stack([-xv * 1000, np.zeros_like(xv), -1000 * np.ones_like(xv)])
    d /= np.linalg.norm(d, axis=0)
    L, _ = radiance(sc, np.zeros((3, xv.size)), d)
    # texel k centre at s = (k + 0.5)/32 holds k/31
    s = xv + 0.5
    ref = 10.0 * (s * 32 - 0.5) / 31
    np.testing.assert_allclose(L, ref, rtol=1e-5, atol=1e-5)


def test_png_texture_srgb_decoding(tmp_path):
    import cv2

    img = np.full((4, 4, 3), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), img)
    sc = parse_scene({"plane": [{"distance_m": 1.0, "texture": str(tmp_path / "g.png"),
                                 "luminance": 100.0}]})
    L, _ = radiance(sc, np.zeros((3, 1)), np.array([[0.0], [0.0], [-1.0]]))
    assert L[0] == pytest.approx(100.0 * ((128 / 255 + 0.055) / 1.055) ** 2.4, rel=1e-4)


def test_bundled_scenes_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "charts" / "scenes"
    names = sorted(p.name for p in root.glob("*.toml"))
    assert "checker_1m.toml" in names and "star.toml" in names
    for p in root.glob("*.toml"):
        sc = load_scene(p)
        assert sc.n_primitives + len(sc.points) > 0
    star = load_scene(root / "star.toml")
    assert star.is_single_point_emitter


@pytest.mark.parametrize("text, msg", [
    ("[[plane]]\ndistance_m = -1\n", "distance_m"),
    ("[[plane]]\ndistance_m = 1\ntexture = 'nope.png'\n", "texture"),
    ("[[emitter]]\ntype = 'laser'\n", "type"),
    ("[[plane]\n", "TOML"),
    ("[[wall]]\n", "unknown"),
])
def test_bad_scene_files(tmp_path, text, msg):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(UserError, match=msg):
        load_scene(p)


def test_missing_scene():
    with pytest.raises(UserError, match="not found"):
        load_scene("/nonexistent/scene.toml")


def test_corrupt_exr_texture(tmp_path):
    (tmp_path / "bad.exr").write_bytes(b"not an exr at all")
    with pytest.raises(UserError):
        parse_scene({"plane": [{"distance_m": 1.0, "texture": str(tmp_path / "bad.exr")}]})


def test_vision_stage_chart_as_texture():
    # texture = a chart of the vision stage: sized for its Snellen angles at the plane's
    # distance, white at the chart's luminance
    from vrr_clinic.vision import charts

    spec = charts.ChartSpec.load("snellen")
    sc = parse_scene({"plane": [{"distance_m": 6.0, "texture": "snellen"}]})
    rc = charts.render_chart(spec, distance_m=6.0, arcmin_per_px=0.25)
    w_deg, _ = rc.image.field_deg()
    assert 2 * sc.planes[0, 9] == pytest.approx(2000 * 6.0 * math.tan(math.radians(w_deg) / 2))
    assert sc.planes[0, 11] == pytest.approx(spec.luminance_cd_m2)
    # a ray through the chart's white margin near its top-left corner sees the white
    hx, hy = sc.planes[0, 9], sc.planes[0, 10]
    d = np.array([[0.98 * hx], [0.98 * hy], [-6000.0]])     # optics +x = viewer's left
    d /= np.linalg.norm(d)
    L, _ = radiance(sc, np.zeros((3, 1)), d)
    assert L[0] == pytest.approx(spec.luminance_cd_m2, rel=1e-6)
