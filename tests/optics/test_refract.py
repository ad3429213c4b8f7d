"""Correction search: known refractive errors recovered, compared with a paraxial refraction
computed here from the surface list (independent of the package's paraxial code)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.optics.eyes import Eye, load_eye
from vrr_clinic.optics.media import AIR, Constant
from vrr_clinic.optics.refract import refract, through_focus
from vrr_clinic.optics.surfaces import Biconic, Conic, Plane
from vrr_clinic.optics.system import Interface

WL = 555.0
VERTEX_M = 0.012


def meridian_curvature(surface, angle_deg):
    if isinstance(surface, Plane):
        return 0.0
    if isinstance(surface, Conic):
        return 0.0 if not surface.radius_mm else 1.0 / surface.radius_mm
    if isinstance(surface, Biconic):
        t = math.radians(angle_deg - surface.axis_deg)
        return (math.cos(t) ** 2 / surface.radius_x_mm + math.sin(t) ** 2 / surface.radius_y_mm)
    raise TypeError(surface)


def paraxial_far_point_D(eye, angle_deg):
    """Vergence (D) at the corneal vertex that focuses on the retina, in one meridian, by a
    y–nu trace of the surface list: ray (y, nu) = (1, V) through refraction and transfer."""
    res = []
    for v in (0.0, 1e-3):  # y_retina is linear in V: trace V = 0 and V = 1 D
        y, nu = 1.0, -v  # diverging light (V < 0) leaves the axis: reduced slope -V·y
        n1 = 1.0
        for itf in eye.interfaces[:-1]:
            n2 = itf.medium_after.index(WL)
            if itf.interaction == "refract":
                nu = nu - y * (n2 - n1) * meridian_curvature(itf.surface, angle_deg)
            y = y + itf.thickness_mm * nu / n2
            n1 = n2
        res.append(y)
    # y_retina(V) = a + b V = 0 on the axial retina point
    a, b = res[0], (res[1] - res[0]) / 1e-3
    return -a / b * 1000.0


def spectacle_power_vector(eye, axis_deg=0.0):
    fa, fb = (paraxial_far_point_D(eye, a) for a in (axis_deg, axis_deg + 90.0))
    fa, fb = (f / (1 + VERTEX_M * f) for f in (fa, fb))  # lens 12 mm in front
    c = fb - fa  # sphere fa along the axis meridian, fa + c across it
    return np.array([fa + c / 2, -c / 2 * math.cos(math.radians(2 * axis_deg)),
                     -c / 2 * math.sin(math.radians(2 * axis_deg))])


def cartesian_eye(delta_mm=0.0, n=4 / 3, r_mm=5.55, pupil_mm=3.0):
    length = n * r_mm / (n - 1) + delta_mm
    ifs = (Interface(Plane(), 0.0, AIR, 4.0, stop=True, interaction="pass", name="iris"),
           Interface(Conic(r_mm, -1 / n**2), length, Constant(n), 6.0, name="cornea"),
           Interface(Plane(), 0.0, Constant(n), 15.0, interaction="image", name="retina"))
    return Eye("cartesian", ifs, pupil_mm=pupil_mm, reference_wavelength_nm=WL)


@pytest.fixture(scope="module")
def navarro():
    eye = load_eye("navarro", pupil_mm=3.0)
    return eye, refract(eye, pupil_mm=3.0)


def test_navarro_best_focus_is_myopic_of_paraxial(navarro):
    """Spherical aberration: the Strehl focus lies in front of the paraxial focus."""
    eye, r = navarro
    par = spectacle_power_vector(eye)
    assert -0.35 < r.M_D - par[0] < -0.05
    assert abs(r.rx.cylinder_D) < 0.0625
    assert r.strehl_corrected > 10 * r.strehl_uncorrected
    assert r.rx.cylinder_D <= 0.0


@pytest.mark.parametrize("delta_mm", [0.5, -0.5])
def test_axial_ametropia_moves_by_the_paraxial_amount(navarro, delta_mm):
    eye0, r0 = navarro
    eye = eye0.with_vitreous_change(delta_mm)
    r = refract(eye, pupil_mm=3.0)
    expect = spectacle_power_vector(eye) - spectacle_power_vector(eye0)
    got = np.array(r.rx.power_vector()) - np.array(r0.rx.power_vector())
    assert np.abs(got - expect).max() < 0.125
    if delta_mm > 0:  # a myope gets a minus lens
        assert r.rx.sphere_D < 0 and r.rx_rounded.sphere_D < 0
    assert r.rx_rounded.sphere_D % 0.25 == 0 and r.rx_rounded.cylinder_D % 0.25 == 0


@pytest.mark.parametrize("axis_deg, ry_mm", [(30.0, 7.50), (120.0, 7.45), (165.0, 7.95)])
def test_toric_and_mixed_astigmatism(navarro, axis_deg, ry_mm):
    """Toric corneas at several axes (ry = 7.95 mm gives mixed astigmatism)."""
    eye0, r0 = navarro
    eye = eye0.with_cornea(Biconic(7.72, ry_mm, -0.26, -0.26, axis_deg))
    r = refract(eye, pupil_mm=3.0)
    expect = spectacle_power_vector(eye, axis_deg) - spectacle_power_vector(eye0)
    got = np.array(r.rx.power_vector()) - np.array(r0.rx.power_vector())
    assert np.abs(got - expect).max() < 0.125
    c_expect = -2 * math.hypot(expect[1], expect[2])
    assert c_expect <= -0.75
    # the axis of the minus cylinder from the expected power vector
    axis_expect = math.degrees(0.5 * math.atan2(expect[2], expect[1])) % 180
    d = abs(r.rx.axis_deg - axis_expect) % 180
    assert min(d, 180 - d) < 3.0
    assert r.rx.cylinder_D < 0


@pytest.mark.parametrize("delta_mm", [0.0, 0.4])
def test_sa_free_reduced_eye_gets_its_paraxial_refraction(delta_mm):
    eye = cartesian_eye(delta_mm)
    r = refract(eye, pupil_mm=3.0)
    expect = spectacle_power_vector(eye)
    assert np.abs(np.array(r.rx.power_vector()) - expect).max() < 0.125
    if delta_mm == 0.0:
        assert abs(r.M_D) < 0.125 and abs(r.rx.cylinder_D) < 0.125
    # all rays of the corrected SA-free eye land in one 0.25' bin (peak fraction ~1)
    assert r.strehl_corrected > 0.9 / 0.1139


def test_through_focus_peaks_at_the_found_correction(navarro):
    eye, r = navarro
    tf = through_focus(eye, r.rx, range_D=(-0.5, 0.5), step_D=0.05, rays=16384)
    assert abs(tf["best_added_sphere_D"]) <= 0.05
    g = np.array(tf["geometric_strehl"])
    assert g[0] < 0.25 * g.max() and g[-1] < 0.25 * g.max()


@pytest.mark.parametrize("kw", [dict(pupil_mm=0.0), dict(pupil_mm=12.0),
                                dict(wavelength_nm=10.0), dict(vertex_mm=-3.0),
                                dict(kind="glasses"), dict(stages=((10, 1.0),)),
                                dict(stages=((2048, 4.0), (4096, 0.5), (16384, 1.0)))])
def test_bad_input_is_a_user_error(kw):
    with pytest.raises(UserError):
        refract(load_eye("navarro"), **kw)


def run_cli(capsys, args):
    from vrr_clinic.cli import main

    with pytest.raises(SystemExit) as exc:
        main(args)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_cli_json_keys(capsys, tmp_path):
    code, out, _ = run_cli(capsys, ["psf", "navarro", "--pupil", "3", "--rays", "20000",
                                    "--correction", "-0.50 -0.25 x 90", "--field-deg", "1,0",
                                    "-o", str(tmp_path / "p.npz"), "--json"])
    assert code == 0
    d = json.loads(out)
    for k in ("geometric_strehl", "bin_arcmin", "rms_spot_arcmin", "ee50_arcmin",
              "rays_traced", "rays_on_retina", "seconds"):
        assert k in d
    assert d["rays_traced"] == 20000 and 0 < d["rays_on_retina"] <= 20000
    assert (tmp_path / "p.npz").is_file()
    code, out, _ = run_cli(capsys, ["refract", "navarro", "--pupil", "3", "--vertex-mm", "12",
                                    "--json"])
    assert code == 0
    d = json.loads(out)
    for k in ("sphere_D", "cylinder_D", "axis_deg", "M_D", "J0_D", "J45_D",
              "strehl_uncorrected", "strehl_corrected", "evaluations", "seconds"):
        assert k in d
    assert d["cylinder_D"] <= 0
    assert d["M_D"] == pytest.approx(d["sphere_D"] + d["cylinder_D"] / 2)


@pytest.mark.parametrize("args", [["psf", "navarro", "--correction", "-1 x"],
                                  ["psf", "navarro", "--pupil", "0"],
                                  ["psf", "navarro", "--field-deg", "a,b"],
                                  ["refract", "navarro", "--wavelength", "20"],
                                  ["refract", "nosuch-eye"]])
def test_cli_bad_input_is_one_line_exit_2(capsys, args):
    code, out, err = run_cli(capsys, args)
    assert code == 2
    assert err.startswith("vrr: error:") and err.count("\n") == 1
    assert out == ""
