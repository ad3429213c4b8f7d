"""Surface files and the forward Placido renderer, checked against closed forms."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.topography.device import load_device
from vrr_clinic.topography.synth.render import (
    Scene,
    SynthOptions,
    reflex_center_px,
    render,
    truth_radius_along,
)
from vrr_clinic.topography.synth.sphere import sphere_edge_image_radius_px
from vrr_clinic.topography.synth.surface_file import (
    Bump,
    SurfaceSpec,
    ZernikeTerm,
    parse_surface_file,
    parse_surface_toml,
    surface_spec_to_toml,
)

ISSUE_EXAMPLE = """
[surface]
apex_radius_mm = 7.8
conic = -0.2
[[surface.bump]]
height_um = 30
center_mm = [0.4, -1.0]
sigma_mm = 0.9
[[surface.zernike]]
j = 7
coefficient_um = 2.0
radius_mm = 4.0
"""


def test_parse_issue_example_and_roundtrip():
    s = parse_surface_toml(ISSUE_EXAMPLE)
    assert s.radius_x_mm == s.radius_y_mm == 7.8 and s.conic_x == -0.2
    assert s.bumps == (Bump(30.0, (0.4, -1.0), 0.9),)
    assert s.zernike == (ZernikeTerm(7, 2.0, 4.0),)
    s2 = parse_surface_toml(surface_spec_to_toml(s))
    assert (s2.radius_x_mm, s2.conic_y, s2.bumps, s2.zernike) == (7.8, -0.2, s.bumps, s.zernike)


@pytest.mark.parametrize("spec", [
    SurfaceSpec(7.8, 7.8),
    SurfaceSpec(7.9, 7.5, -0.3, 0.1, 35.0),
    SurfaceSpec(7.5, 7.5, -0.5, -0.5, bumps=(Bump(40.0, (0.4, -1.0), 0.9),)),
    SurfaceSpec(7.8, 7.8, -0.2, -0.2, zernike=(ZernikeTerm(7, 2.0, 4.0), ZernikeTerm(12, -1.5, 4.0),
                                              ZernikeTerm(5, 0.7, 4.0))),
])
def test_core_surface_matches_independent_sag(spec):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-4, 4, (2, 200))
    np.testing.assert_allclose(spec.to_surface().sag(x, y), spec.sag_numpy(x, y), atol=1e-12)


def test_bump_protrudes_toward_camera_and_axis_meridian():
    s = SurfaceSpec(7.8, 7.8, bumps=(Bump(30.0, (0.4, -1.0), 0.9),))
    base = SurfaceSpec(7.8, 7.8)
    assert s.sag_numpy(0.4, -1.0) - base.sag_numpy(0.4, -1.0) == pytest.approx(-0.030)
    t = SurfaceSpec(7.5, 8.0, axis_deg=90.0)  # radius_x (7.5) lies in the 90 deg meridian
    h = 1e-3
    assert t.sag_numpy(0.0, h) == pytest.approx(h * h / (2 * 7.5), rel=1e-6)
    assert t.sag_numpy(h, 0.0) == pytest.approx(h * h / (2 * 8.0), rel=1e-6)


@pytest.mark.parametrize("text, msg", [
    ("[surface]\nconic = 0\n", "apex_radius_mm"),
    ("[surface]\napex_radius_mm = 0.5\n", "plausible"),
    ("[surface]\napex_radius_mm = 7.8\nfoo = 1\n", "unknown key"),
    ("[surface]\napex_radius_mm = 7.8\n[[surface.bump]]\nheight_um = 5\n", "bump"),
    ("[surface]\napex_radius_mm = 7.8\n[[surface.zernike]]\nj = -1\ncoefficient_um = 1\n"
     "radius_mm = 4\n", "Zernike"),
    ("nonsense [", "TOML"),
])
def test_bad_surface_files(text, msg):
    with pytest.raises(UserError, match=msg):
        parse_surface_toml(text)


def test_bundled_example_surfaces_parse():
    from importlib import resources

    root = resources.files("vrr_clinic.topography") / "data" / "surfaces"
    names = sorted(p.name for p in root.iterdir() if p.name.endswith(".toml"))
    assert {"sphere.toml", "toric.toml", "keratoconus.toml", "post_lasik.toml"} <= set(names)
    for n in names:
        spec = parse_surface_file(str(root / n))
        assert 6.0 < spec.apex_radius_mm < 9.5


@pytest.mark.parametrize("R", [7.0, 7.8, 8.6])
def test_renderer_truth_matches_closed_form_sphere(R):
    """Renderer geometry (core reflection + target hit) vs meridional closed form."""
    dev = load_device("default")
    scene = Scene(dev, SurfaceSpec(R, R))
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    c = reflex_center_px(scene)
    assert c == pytest.approx((dev.camera.cx_px, dev.camera.cy_px), abs=1e-6)
    tr = truth_radius_along(scene, np.arange(dev.n_edges), c, ang)
    cf = sphere_edge_image_radius_px(dev, R)
    ok = np.isfinite(tr)
    assert ok[:20].all()
    np.testing.assert_allclose(tr[ok], np.broadcast_to(cf[:, None], tr.shape)[ok], atol=1e-4)


@pytest.fixture(scope="module")
def sphere_image():
    # aligned (vertex on the working plane): the closed form is for the nominal geometry
    return render(SurfaceSpec(7.8, 7.8), "default",
                  SynthOptions(blur_px=0.0, background=False, vertex_offset_um=0.0))


def test_rendered_pixels_integrate_to_closed_form_radii(sphere_image):
    """Image check independent of any detector: along the row through the centre, the
    box-filtered (supersampled) step integrates to the closed-form edge position:
    for a rising edge between two plateaus, e = x_end + 0.5 - sum((I - dark)/(bright - dark))."""
    dev = load_device("default")
    img = sphere_image.image.astype(np.float64)
    cx = dev.camera.cx_px
    lo, hi = dev.placido.dark_level, dev.placido.bright_level
    cf = sphere_edge_image_radius_px(dev, 7.8)
    t = np.linspace(0, 1, 2001)
    errs = []
    for k in range(2, dev.n_edges):
        r = cf[k]
        # row 512 covers offsets 0..1 px below the centre (cy = 511.5): mean edge position
        x_pred = cx + np.mean(np.sqrt(r * r - t * t))
        a = int(round(cx + 0.5 * (cf[k - 1] + r)))  # mid of the band before the edge
        b = int(round(cx + 0.5 * (r + cf[k + 1]))) if k + 1 < dev.n_edges else int(x_pred) + 4
        v = (img[512, a:b + 1] - lo) / (hi - lo)
        if dev.edge_polarity[k] < 0:
            v = 1.0 - v
        errs.append((b + 0.5 - v.sum()) - x_pred)
    assert np.max(np.abs(errs)) < 0.01


def test_decentred_sphere_reflex_centre_closed_form():
    """Camera reflex of a sphere decentred by d: the sphere point on the line from the camera
    to the centre of curvature, projected by the pinhole."""
    dev = load_device("default")
    d, R = (0.5, -0.3), 7.8
    scene = Scene(dev, SurfaceSpec(R, R), decenter_mm=d)
    # aligned exam: the sphere's point on the instrument axis is moved onto the working plane
    # (its sag there is R - sqrt(R^2 - |d|^2), so the sphere moves that much towards the camera)
    sag_axis = R - np.sqrt(R * R - d[0] ** 2 - d[1] ** 2)
    assert scene.vertex_shift_mm == pytest.approx(-sag_axis, abs=1e-9)
    c = np.array([d[0], d[1], R + scene.vertex_shift_mm])
    cam = np.array([0, 0, dev.camera.z_mm])
    u = (cam - c) / np.linalg.norm(cam - c)
    p = c + R * u
    f = dev.camera.focal_x_px
    exp = (dev.camera.cx_px + f * p[0] / (p[2] - cam[2]),
           dev.camera.cy_px - f * p[1] / (p[2] - cam[2]))
    assert reflex_center_px(scene) == pytest.approx(exp, abs=1e-5)


def test_vertex_alignment_and_offset():
    """The eye is placed as an aligned exam places it: the corneal point on the instrument
    axis lies on the working plane (+ the requested offset), whatever the surface's own
    origin -- a decentred cone raises the axis point by the bump's height there."""
    from vrr_clinic.topography.synth.render import scene_for, trace_pixels
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml

    dev = load_device("default")
    spec = parse_surface_toml("[surface]\napex_radius_mm = 7.5\nconic = -0.5\n"
                              "[[surface.bump]]\nheight_um = 40\ncenter_mm = [0.4, -1.0]\n"
                              "sigma_mm = 0.9\n")
    bump_at_axis_mm = 0.040 * np.exp(-(0.4**2 + 1.0**2) / (2 * 0.9**2))
    cam = dev.camera
    for off_um in (0.0, 25.0, -10.0):
        sc = scene_for(dev, spec, SynthOptions(vertex_offset_um=off_um))
        *_, pos = trace_pixels(sc, [cam.cx_px], [cam.cy_px])
        assert pos[2, 0] == pytest.approx(off_um * 1e-3, abs=1e-9)
        assert sc.vertex_shift_mm == pytest.approx(bump_at_axis_mm + off_um * 1e-3, abs=1e-9)


def test_default_vertex_offset_follows_the_device_tolerance():
    """Without --vertex-offset-um each synthetic exam is placed like a real one: the offset
    is drawn from N(0, device.positioning_sd_mm) with the render seed (reproducible), 0
    means a perfect alignment, and the truth file records what was used."""
    from vrr_clinic.topography.synth.render import vertex_offset_mm

    dev = load_device("default")
    offs = np.array([vertex_offset_mm(dev, SynthOptions(seed=s)) for s in range(400)])
    assert np.std(offs) == pytest.approx(dev.positioning_sd_mm, rel=0.12)
    assert abs(np.mean(offs)) < 4 * dev.positioning_sd_mm / np.sqrt(400)
    o7 = vertex_offset_mm(dev, SynthOptions(seed=7))
    assert o7 == vertex_offset_mm(dev, SynthOptions(seed=7)) and o7 != 0.0
    assert vertex_offset_mm(dev, SynthOptions(seed=7, vertex_offset_um=0.0)) == 0.0
    r = render(SurfaceSpec(7.8, 7.8), dev, SynthOptions(size_px=256, seed=7))
    assert r.truth["vertex_offset_um"] == pytest.approx(1e3 * vertex_offset_mm(
        dev, SynthOptions(seed=7)), abs=1e-9)


def test_nuisances_and_truth_visibility():
    spec = SurfaceSpec(7.8, 7.8, -0.2, -0.2)
    r = render(spec, "default", SynthOptions(size_px=512, noise=4.0, lid=True, lashes=True,
                                             seed=3))
    vis = np.array(r.truth["visible"], bool)
    ang = np.radians(r.truth["meridians_deg"])
    upper = (ang > 0.2) & (ang < np.pi - 0.2)
    assert vis[:, upper].mean() < vis[:, ~upper].mean()  # the lid and lashes hide the top
    assert vis[:, (ang > np.pi + 0.3) & (ang < 2 * np.pi - 0.3)].mean() > 0.95
    assert r.image_dn.dtype == np.uint8 and r.image_dn.shape == (512, 512)
    # the added noise: same scene and seed without noise, compare unclipped pixels
    r0 = render(spec, "default", SynthOptions(size_px=512, noise=0.0, lid=True, lashes=True,
                                              seed=3, truth=False))
    a, b = r.image_dn.astype(float), r0.image_dn.astype(float)
    ok = (b > 20) & (b < 235)
    assert (a - b)[ok].std() == pytest.approx(4.0, rel=0.05)
    r16 = render(spec, "default", SynthOptions(size_px=256, bits=16, truth=False))
    assert r16.image_dn.dtype == np.uint16 and r16.image_dn.max() > 255 * 100


def test_cli_synth_and_rings(tmp_path):
    from importlib import resources

    surf = resources.files("vrr_clinic.topography") / "data" / "surfaces" / "toric.toml"
    img = tmp_path / "t.png"
    cmd = [sys.executable, "-m", "vrr_clinic.cli", "topo", "synth", str(surf), "--size", "384",
           "--noise", "2", "--lashes", "--lid", "--decenter-mm", "0.2,-0.1", "--seed", "5",
           "-o", str(img), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    info = json.loads(out.stdout)
    truth = json.loads((tmp_path / "t.truth.json").read_text())
    assert info["n_edges"] == truth["n_edges"] == 24 and truth["image_size_px"] == [384, 384]
    csv = tmp_path / "p.csv"
    out = subprocess.run([sys.executable, "-m", "vrr_clinic.cli", "topo", "rings", str(img),
                          "-o", str(csv), "--json"], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout)
    assert {"center_px", "rings_detected", "meridians", "points", "coverage", "seconds"} <= set(res)
    assert res["meridians"] == 256 and res["rings_detected"] >= 20
    assert np.hypot(*(np.subtract(res["center_px"], truth["center_px"]))) < 1.0
    assert csv.read_text().splitlines()[0].startswith("ring,meridian,angle_deg,x_px,y_px")
    bad = subprocess.run([sys.executable, "-m", "vrr_clinic.cli", "topo", "rings",
                          str(tmp_path / "missing.png")], capture_output=True, text=True)
    assert bad.returncode == 2 and "not found" in bad.stderr and "Traceback" not in bad.stderr
