"""A half-visible aperture rim on the sample patients' own photographs (two real SmartKC
photographs, CC BY 4.0): why a circle reads it small, and that the device's calibrated
out-of-roundness reads it right. The reference is each photograph's own full rim (its
radius, and its points restricted to the arc an off-centre crop keeps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vrr_clinic.topography.device import load_device
from vrr_clinic.topography.pipeline import measure_rings
from vrr_clinic.topography.rings.aperture import _fit_circle_robust
from vrr_clinic.topography.rings.detection import load_image
from vrr_clinic.topography.validation.variants import crop, rotate, rotate90

FRAC, SHIFT = 0.7, (0.6, -0.5)  # the robustness set's "crop off-centre"


def _window(H, W):
    h, w = int(round(H * FRAC)), int(round(W * FRAC))
    y0 = int(round((H - h) / 2 * (1 + SHIFT[1])))
    x0 = int(round((W - w) / 2 * (1 + SHIFT[0])))
    return x0, y0, w, h


@pytest.fixture(scope="module", params=["normal", "keratoconus"])
def photo(request):
    from vrr_clinic.resources import sample_patient

    img = load_image(sample_patient(f"smartkc-{request.param}") / "placido.jpg")
    full = measure_rings(img, "smartkc").geometry.aperture
    part = measure_rings(crop(img, FRAC, SHIFT), "smartkc").geometry.aperture
    return img, full, part


def _harmonic(ap):
    """Free fit of a circle plus 2nd harmonic to a full rim's points: (amplitude px,
    axis deg, amplitude 1-sigma px, axis 1-sigma deg), one independent point per 10 deg."""
    x, y = ap.x_px, ap.y_px
    cx, cy = ap.center_px
    phi = np.arctan2(-(y - cy), x - cx)
    dr = np.hypot(x - cx, y - cy) - ap.radius_px
    A = np.column_stack([np.ones_like(phi), np.cos(phi), np.sin(phi), np.cos(2 * phi),
                         np.sin(2 * phi)])
    c, *_ = np.linalg.lstsq(A, dr, rcond=None)
    res = dr - A @ c
    s2 = np.sum(res**2) / (res.size - 5) * res.size / (36.0 * ap.arc_fraction)
    sd = math.sqrt(s2 * np.linalg.inv(A.T @ A)[3, 3])
    amp = math.hypot(c[3], c[4])
    return amp, 0.5 * math.degrees(math.atan2(c[4], c[3])) % 180.0, sd, math.degrees(sd / amp / 2)


def test_off_centre_crop_rim_is_the_photographs_own_partial_arc(photo):
    """The crop's rim points lie on the full photograph's rim, and a circle fitted to
    them reads the radius 0.5-1 % short, as a circle fitted to the full rim's own points
    on the same arc does: the rim's out-of-roundness seen on a half arc."""
    img, full, part = photo
    x0, y0, w, h = _window(*img.shape[:2])
    assert full.arc_fraction > 0.95 and 0.4 < part.arc_fraction < 0.6
    res = np.hypot(part.x_px + x0 - full.center_px[0],
                   part.y_px + y0 - full.center_px[1]) - full.radius_px
    assert abs(float(np.median(res))) < 0.5
    x, y = full.x_px, full.y_px
    inside = (x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)
    r_arc = _fit_circle_robust(np.where(inside, x, np.nan), np.where(inside, y, np.nan))[2]
    r_circle = _fit_circle_robust(part.x_px, part.y_px)[2]
    assert r_arc == pytest.approx(r_circle, rel=5e-4)
    short = 1.0 - r_circle / full.radius_px
    assert 0.005 < short < 0.01


def test_the_full_rims_out_of_roundness_is_the_device_files(photo):
    """The device's calibration is these photographs' own: each full rim's free harmonic fit
    agrees with the device file's amplitude and axis within 2 sigma."""
    _, full, _ = photo
    dev = load_device("smartkc")
    amp, axis, amp_sd, axis_sd = _harmonic(full)
    rel = amp / full.radius_px
    assert abs(rel - dev.aperture_out_of_round_rel) < 2 * dev.aperture_out_of_round_rel_sd
    axis_cal = dev.aperture_out_of_round_axis_deg
    axis_cal_sd = dev.aperture_out_of_round_axis_sd_deg
    assert abs(axis - axis_cal) < 2 * axis_cal_sd
    assert amp_sd / full.radius_px < dev.aperture_out_of_round_rel_sd * 1.1  # its own sigma
    assert axis_sd < axis_cal_sd * 1.1


def test_the_half_arc_fitted_with_the_calibrated_shape_gives_the_full_rims_radius(photo):
    """With the out-of-roundness known, the crop's half arc gives the full rim's radius
    (within 0.2 %, against 0.7-0.8 % short as a circle) and its centre within 2 px (a circle
    puts it 5-7 px toward the arc); the stated 1 sigma covers what is left, and is narrower
    than the circle's partial-arc allowance (0.75 % on a half arc)."""
    img, full, part = photo
    x0, y0, _, _ = _window(*img.shape[:2])
    assert part.shape is not None and part.shape.axis_deg == pytest.approx(42.0)
    err = part.radius_px / full.radius_px - 1.0
    assert abs(err) < 0.002
    assert abs(err) * full.radius_px < part.radius_sd_px
    assert 0.001 < part.radius_sd_px / part.radius_px < 0.004
    assert math.hypot(part.center_px[0] + x0 - full.center_px[0],
                      part.center_px[1] + y0 - full.center_px[1]) < 2.0


def test_a_full_rim_reads_the_same_radius_as_a_circle(photo):
    """The harmonic averages out over a full rim: its radius as a circle's within 0.05 %."""
    _, full, _ = photo
    r_circle = _fit_circle_robust(full.x_px, full.y_px)[2]
    assert full.shape is not None
    assert full.radius_px == pytest.approx(r_circle, rel=5e-4)


@pytest.mark.parametrize("turn", ["rotate 90", "rotate +10"])
def test_a_turned_photographs_crop_is_no_worse_than_a_circle(photo, turn):
    """The out-of-roundness is fixed to the camera, so the axis follows the frame: a frame
    turned to landscape takes it turned by 90 deg; one rotated by 10 deg inside the frame
    keeps the capture's axis (10 deg off), which still reads the radius far closer than a
    circle does (docs/bench/topography-rings.md)."""
    img, full, _ = photo
    turned = rotate90(img) if turn == "rotate 90" else rotate(img, 10.0)
    ap = measure_rings(crop(turned, FRAC, SHIFT), "smartkc").geometry.aperture
    assert ap.shape is not None
    assert ap.shape.axis_deg == pytest.approx(132.0 if turn == "rotate 90" else 42.0)
    assert 0.4 < ap.arc_fraction < 0.6
    circle = _fit_circle_robust(ap.x_px, ap.y_px)[2]
    err, err_circle = ap.radius_px / full.radius_px - 1, circle / full.radius_px - 1
    assert abs(err) < 0.5 * abs(err_circle) and abs(err) < 0.0025


def test_a_square_frame_has_no_known_orientation_and_keeps_the_circle(photo):
    """A square crop says nothing of how the photograph lies against the camera: the rim
    is fitted as a circle with the partial-arc allowance, as without a calibration."""
    img, full, _ = photo
    x0, y0, w, h = _window(*img.shape[:2])
    side = min(w, h)
    sq = np.ascontiguousarray(img[y0:y0 + side, x0 + w - side:x0 + w])
    ap = measure_rings(sq, "smartkc").geometry.aperture
    assert ap.shape is None and ap.arc_fraction < 0.6
    n_eff = 36.0 * ap.arc_fraction
    assert ap.radius_sd_px == pytest.approx(
        math.hypot(ap.rms_px / math.sqrt(n_eff), 0.015 * (1 - ap.arc_fraction) * ap.radius_px))
    assert 0.005 < 1.0 - ap.radius_px / full.radius_px < 0.012  # the circle's reading
