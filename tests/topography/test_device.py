"""Device model: loading, camera geometry, edge geometry, and the default design rule."""

from __future__ import annotations

import math
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vrr_clinic.errors import UserError
from vrr_clinic.topography.device import (
    device_names,
    edge_point_3d,
    load_device,
    pixel_to_ray,
    project_points,
)
from vrr_clinic.topography.synth.sphere import (
    paraxial_image_height_mm,
    sphere_edge_image_radius_px,
    sphere_reflection_height_mm,
)


def test_bundled_devices_load():
    assert {"default", "smartkc"} <= set(device_names())
    d = load_device("default")
    assert d.n_edges == 24
    assert d.camera.z_mm == -d.working_distance_mm == -80.0
    s = load_device("smartkc")
    assert s.n_edges == 26
    # SmartKC: z = axial - 72 mm, camera 4.76 mm lens on a 4.8 mm-wide 3000 px sensor
    assert s.edge_z_mm[0] == pytest.approx(10.9 - 72.0)
    assert s.edge_radius_mm[0] == pytest.approx(5.7)
    assert s.camera.focal_x_px == pytest.approx(4.76 * 3000 / 4.8)
    for dev in (d, s):
        pol = dev.edge_polarity
        assert pol[0] == 1 and np.all(pol[1:] == -pol[:-1])
        assert np.all(np.diff(dev.edge_s_mm) > 0)


def test_default_design_rule_closed_form():
    """The default cone's edges reflect at rho = 0.2 ... 5.0 mm on the 7.8 mm sphere."""
    d = load_device("default")
    rho = [sphere_reflection_height_mm(7.8, d.camera.z_mm, r, z)[0]
           for r, z in zip(d.edge_radius_mm, d.edge_z_mm, strict=True)]
    np.testing.assert_allclose(rho, 0.2 + np.arange(24) * 4.8 / 23, atol=2e-6)


def test_closed_form_agrees_with_paraxial_mirror_for_small_angles():
    """A target point near the axis far away: exact meridional solution -> paraxial
    convex-mirror image (f = R/2); the reflection height equals the image height to O(h^3)."""
    R = 7.8
    for h, u in [(1.0, 200.0), (2.0, 300.0)]:
        rho, _ = sphere_reflection_height_mm(R, -1e6, h, -u)  # camera at infinity
        hp = paraxial_image_height_mm(R, h, -u)
        assert rho == pytest.approx(hp, rel=2e-3)


def test_pixel_to_ray_conventions():
    d = load_device("default")
    cam = d.camera
    o, v = pixel_to_ray(d, [cam.cx_px, cam.cx_px + 100, cam.cx_px], [cam.cy_px, cam.cy_px,
                                                                     cam.cy_px - 100])
    np.testing.assert_allclose(o, [[0, 0, 0], [0, 0, 0], [-80, -80, -80]])
    np.testing.assert_allclose(v[:, 0], [0, 0, 1])
    assert v[0, 1] > 0 and abs(v[1, 1]) < 1e-15  # right in the image = +x
    assert v[1, 2] > 0  # up in the image (smaller row) = +y
    np.testing.assert_allclose(np.linalg.norm(v, axis=0), 1.0)
    assert v[0, 1] / v[2, 1] == pytest.approx(100 / cam.focal_x_px)


@settings(max_examples=30, deadline=None)
@given(st.floats(0, 1023), st.floats(0, 1023), st.floats(1.0, 200.0))
def test_project_inverts_pixel_to_ray(x, y, t):
    d = load_device("default")
    o, v = pixel_to_ray(d, [x], [y])
    u, w = project_points(d, o + t * v)
    assert u[0] == pytest.approx(x, abs=1e-9) and w[0] == pytest.approx(y, abs=1e-9)


def test_edge_point_3d():
    d = load_device("default")
    p = edge_point_3d(d, [0, 5, 23], math.pi / 2)
    np.testing.assert_allclose(p[0], 0, atol=1e-12)
    np.testing.assert_allclose(p[1], d.edge_radius_mm[[0, 5, 23]])
    np.testing.assert_allclose(p[2], d.edge_z_mm[[0, 5, 23]])
    q = edge_point_3d(d, 3, np.linspace(0, 2 * np.pi, 7))
    np.testing.assert_allclose(np.hypot(q[0], q[1]), d.edge_radius_mm[3])
    with pytest.raises(IndexError):
        edge_point_3d(d, 24, 0.0)


def test_scaled_device_images_the_same_rings():
    d = load_device("default")
    d2 = d.scaled(512)
    r1 = sphere_edge_image_radius_px(d, 7.8)
    r2 = sphere_edge_image_radius_px(d2, 7.8)
    np.testing.assert_allclose(r2, r1 * 0.5, rtol=1e-12)
    assert d2.camera.cx_px == pytest.approx(255.5)


def test_bad_device_files(tmp_path):
    with pytest.raises(UserError, match="unknown device"):
        load_device("no-such-device")
    p = tmp_path / "bad.toml"
    p.write_text("[device]\nworking_distance_mm = 80\n")
    with pytest.raises(UserError, match="camera"):
        load_device(p)
    p.write_text(
        "[device]\nworking_distance_mm = 80\n[camera]\nwidth_px=100\nheight_px=100\nfocal_px=500\n"
        "[placido]\nprofile_mm=[[2,-60],[30,-1]]\n"
        "[[placido.edge]]\nradius_mm=3\nz_mm=-58.5714285714\npolarity='dark_to_bright'\n"
        "[[placido.edge]]\nradius_mm=4\nz_mm=-56.5\npolarity='dark_to_bright'\n")
    with pytest.raises(UserError, match="alternate"):
        load_device(p)
    p.write_text("not toml [")
    with pytest.raises(UserError, match="TOML"):
        load_device(p)


def test_positioning_and_calibration_tolerances(tmp_path):
    """The default device states its tolerances (the uncertainty priors and the synthetic
    exams' positioning); a file may change them, and impossible values are refused."""
    from vrr_clinic.topography.uncertainty.model import NuisancePrior

    d = load_device("default")
    assert (d.positioning_sd_mm, d.calibration_scale_sd) == (0.01, 5e-5)
    pr = NuisancePrior.for_device(d)
    assert (pr.working_distance_sd_mm, pr.camera_scale_sd) == (0.01, 5e-5)
    text = (Path(str(files("vrr_clinic.topography") / "data" / "devices" / "default.toml"))
            .read_text())
    p = tmp_path / "handheld.toml"
    p.write_text(text.replace("positioning_sd_mm = 0.01 ", "positioning_sd_mm = 0.1 "))
    assert load_device(p).positioning_sd_mm == 0.1
    assert NuisancePrior.for_device(load_device(p)).working_distance_sd_mm == 0.1
    p.write_text(text.replace("positioning_sd_mm = 0.01 ", "positioning_sd_mm = -0.01 "))
    with pytest.raises(UserError, match="positioning_sd_mm"):
        load_device(p)
