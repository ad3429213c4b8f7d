"""The photograph-to-cornea path on a real Placido photograph, without an assumed scale.

The image is a committed excerpt of a real SmartKC sample photograph
(``tests/topography/data/smartkc_nokc_crop.jpg``: nokc_eye_1, a normal eye, cropped to the
cone's front opening and reduced to 0.8x; "SmartKC: A Smartphone-based Corneal Topographer
for Keratoconus Detection", Gairola et al., 2021, CC BY 4.0 -- see ``data/CREDIT.txt``).
References: the physiological ranges of a normal cornea (K 40-47 D), the same photograph
analysed unmodified (its variants must agree with it), and the exact numbers of the full
3000 x 4000 original (``docs/topography-rings.md``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.topography.pipeline import analyze_image, measure_rings
from vrr_clinic.topography.rings.detection import load_image
from vrr_clinic.topography.validation.variants import make_variant

CROP = Path(__file__).resolve().parents[1] / "data" / "smartkc_nokc_crop.jpg"


@pytest.fixture(scope="module")
def photo():
    return load_image(CROP)


@pytest.fixture(scope="module")
def result(photo):
    return analyze_image(photo, "smartkc")


def test_rings_and_exam_geometry_from_the_photograph(photo):
    """All 26 edges numbered from the image alone (its scale is 0.8x the device file's);
    the cone's opening (15 mm at 74 mm) found as a full circle of 0.8 x 612 px (the
    original's radius); the eye-to-cone distance fitted with its uncertainty."""
    m = measure_rings(photo, "smartkc")
    det, geo = m.detection, m.geometry
    assert det.rings_detected == 26 and det.coverage > 0.7
    assert 0.6 < det.overall_confidence <= 1.0
    assert det.ring_confidence.shape == (26,) and np.all(det.ring_confidence[:20] > 0.5)
    assert geo.magnification_source == "aperture" and geo.distance_source == "parallax"
    assert geo.aperture.radius_px == pytest.approx(0.8 * 612.1, rel=0.003)
    assert geo.aperture.arc_fraction > 0.95
    # focal length from the aperture: 0.8 x 3020 px (the nominal 2975 px plus focus
    # breathing), the eye 2-3 mm nearer than SmartKC's nominal 76 mm
    assert geo.focal_px == pytest.approx(0.8 * 3020.0, rel=0.01)
    assert 72.0 < geo.working_distance_mm < 75.0 and 0.05 < geo.eye_shift_sd_mm < 1.0
    # the cone is tilted about the camera centre by the reflex's offset from its axis
    tilt = np.degrees(np.arctan(geo.axis_tilt))
    assert abs(tilt[0] + 0.64) < 0.1 and abs(tilt[1] + 0.46) < 0.1
    out = m.to_json()
    assert {"rings_detected", "coverage", "working_distance_mm", "confidence"} <= set(out)


def test_a_normal_cornea(result):
    """A normal eye gives a physiological cornea: Sim-K 40-47 D (about 43.1 / 45.6 D),
    its steep meridian near vertical (with-the-rule), not keratoconus; the JSON carries the
    exam geometry and every step's status."""
    s = result.simk
    assert 40.0 < s["k1_D"] < s["k2_D"] < 47.0
    assert abs(s["k2_axis_deg"] - 90.0) < 15.0
    assert result.classification != "keratoconus"
    assert 7.0 < result.summary["apex_radius_mm"] < 8.2
    out = result.to_json()
    assert out["exam_geometry"]["magnification_source"] == "aperture"
    assert out["steps"]["geometry"]["status"] == "ok"


@pytest.mark.parametrize("variant", [
    "rotate 90", "rotate -10", "zoom 0.8", "zoom 1.25", "rescale 0.6", "blur 1 px", "blur 2 px",
    "jpeg 40",
    "noise 6", "gamma 0.6",
    # a known limit: on this 0.8x reduction the tone curve moves the distance fit's band
    # centres enough for 0.32 D (the full-resolution photograph: 0.22 D); why: the test
    # below
    pytest.param("gamma 1.6", marks=pytest.mark.xfail(strict=True, reason="0.32 D > 0.25"))])
def test_variants_of_the_photograph_agree(photo, result, variant):
    """The same photograph rotated by 90 deg, zoomed in and out (its rings then 4 px apart
    at 0.6x), re-toned, blurred, re-compressed or noisier: >= 22 of 26 edges, coverage >= 0.5
    and both Sim-K within 0.25 D of the original's (a 90 deg turn: within 0.05 D)."""
    r = analyze_image(make_variant(photo, variant), "smartkc")
    assert r.detection.rings_detected >= 22 and r.detection.coverage >= 0.5
    tol = 0.05 if variant == "rotate 90" else 0.25
    assert abs(r.simk["k1_D"] - result.simk["k1_D"]) <= tol
    assert abs(r.simk["k2_D"] - result.simk["k2_D"]) <= tol


def test_a_frame_without_the_cones_aperture_states_where_its_scale_came_from(photo, result):
    """Zoomed 1.6x and 2x the crop loses the cone's opening. Its scale then comes from the
    rings (a cornea of the population's radius, 1-sigma 10 %), which the JSON says; the
    focal lengths found for the two zooms stand as the zooms do (2.0 / 1.6), and the
    Sim-K lies within 2 sigma of the measured one (a scale that knows nothing of this eye's
    curvature, but says so)."""
    runs = [analyze_image(make_variant(photo, v), "smartkc") for v in ("zoom 1.6", "zoom 2.0")]
    for r in runs:
        g = r.geometry
        assert g.aperture is None and g.magnification_source == "rings"
        assert g.focal_rel_sd == pytest.approx(0.10)
        assert r.to_json()["exam_geometry"]["magnification_source"] == "rings"
        # a curvature scaled from a population cornea is no diagnosis
        assert not r.reliable and r.summary["classification"] is None
        assert "aperture is not in the frame" in r.reliability["reason"]
        assert abs(r.simk["k2_D"] - result.simk["k2_D"]) < 2 * 0.10 * result.simk["k2_D"]
    assert runs[1].geometry.focal_px / runs[0].geometry.focal_px == pytest.approx(1.25,
                                                                                  rel=0.01)
    assert runs[1].simk["k2_D"] == pytest.approx(runs[0].simk["k2_D"], abs=0.25)


@pytest.mark.parametrize("variant", ["zoom 1.25", "rescale 1.6"])
def test_an_enlarged_keratoconic_photograph_keeps_its_sim_k(variant):
    """The keratoconic sample patient's real photograph (kc_eye_1; its cornea 1.3 deg off
    the cone's axis) enlarged: the same Sim-K within 0.25 D, the same eye distance within
    0.05 mm (the enlargement once dropped the outer rings' tilt correction: +0.07 to +0.3
    mm, up to 1 D)."""
    from vrr_clinic.resources import sample_patient

    img = load_image(sample_patient("smartkc-keratoconus") / "placido.jpg")
    base = analyze_image(img, "smartkc")
    r = analyze_image(make_variant(img, variant), "smartkc")
    assert r.geometry.magnification_source == "aperture"
    assert abs(r.simk["k1_D"] - base.simk["k1_D"]) <= 0.25
    assert abs(r.simk["k2_D"] - base.simk["k2_D"]) <= 0.25
    assert abs(r.geometry.working_distance_mm - base.geometry.working_distance_mm) < 0.05


def test_no_usable_rings_is_refused_in_one_line(photo):
    """A black frame, noise, and a photograph's corner without the rings: one UserError."""
    rng = np.random.default_rng(1)
    for img, why in [(np.zeros((600, 800, 3), np.uint8), "blank"),
                     ((rng.random((600, 800)) * 255).astype(np.uint8), "no concentric"),
                     (np.ascontiguousarray(photo[:200, :200]), "no concentric")]:
        with pytest.raises(UserError, match=why):
            measure_rings(img, "smartkc")


def test_cli_refusal_exits_2(tmp_path, capsys):
    """``vrr topo rings`` / ``analyze`` on a frame without rings: one stderr line, exit 2."""
    import cv2

    from vrr_clinic.cli import main

    p = tmp_path / "black.png"
    cv2.imwrite(str(p), np.zeros((400, 300), np.uint8))
    for cmd in (["topo", "rings", str(p), "--device", "smartkc", "--json"],
                ["topo", "analyze", str(p), "--device", "smartkc", "--json"]):
        with pytest.raises(SystemExit) as ex:
            main(cmd)
        assert ex.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "blank" in err[0] and "Traceback" not in err[0]


@pytest.mark.parametrize("variant", ["zoom 1.25", "jpeg 40"])
def test_an_outlier_after_the_last_iteration_does_not_set_the_error_estimate(variant):
    """The normal sample patient's real photograph zoomed 1.25x or re-compressed at JPEG 40:
    a handful of points kept by the last iteration land on another ring's slope when the
    rays are re-intersected (slope RMS 44-51 mrad against 0.9). Rejected again at the
    converged geometry, the error estimate stays that of the original (0.25 um; it read
    5.9-8.1 um, over the device's 3 um limit, and marked a good Sim-K unreliable)."""
    from vrr_clinic.resources import sample_patient

    img = load_image(sample_patient("smartkc-normal") / "placido.jpg")
    r = analyze_image(make_variant(img, variant), "smartkc")
    assert r.reconstruction.info["slope_rms_mrad"] < 2.0
    assert r.fit_rms_um < 1.0 and r.reliable


def test_why_a_tone_curve_moves_the_sim_k(photo, result):
    """Gamma 1.6 on this crop moves the Sim-K by about +0.3 D, in two parts measured here:
    the cone's opening, a soft dark -> bright edge whose steepest point the tone curve moves
    toward its bright side, reads 0.1-0.3 % larger (the focal length with it: about +0.1 D);
    and the narrow bright mires' edges move toward their centres by 0.03-0.17 px, the
    mires being asymmetric, so the band centres move inward by about 0.02 px and the
    distance fit puts the eye 0.04-0.12 mm nearer (2.3 D/mm: about +0.2 D)."""
    g = analyze_image(make_variant(photo, "gamma 1.6"), "smartkc")
    df = g.geometry.focal_px / result.geometry.focal_px - 1.0
    assert 0.001 < df < 0.003
    dd = g.geometry.working_distance_mm - result.geometry.working_distance_mm
    assert -0.12 < dd < -0.04
    R0, R1 = result.detection.radius_px, g.detection.radius_px
    bc = np.nanmedian(0.5 * (R1[:-1] + R1[1:]) - 0.5 * (R0[:-1] + R0[1:]), axis=1)[1:21]
    assert -0.04 < float(np.median(bc)) < -0.005
    edge = np.nanmedian(R1 - R0, axis=1)[1:21]
    assert np.all(edge[1::2] > 0.0) and np.all(edge[0::2] < 0.0)  # the mires narrow
    dk = 0.5 * (g.simk["k1_D"] + g.simk["k2_D"] - result.simk["k1_D"] - result.simk["k2_D"])
    assert 0.2 < dk < 0.4
