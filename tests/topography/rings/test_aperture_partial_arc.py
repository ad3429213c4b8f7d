"""Why a half-visible aperture rim reads small: the sample patient's own photograph is the
reference (its rim points, restricted to the arc an off-centre crop keeps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vrr_clinic.topography.pipeline import measure_rings
from vrr_clinic.topography.rings.aperture import _fit_circle_robust
from vrr_clinic.topography.rings.detection import load_image
from vrr_clinic.topography.validation.variants import crop


@pytest.mark.parametrize("kind", ["normal", "keratoconus"])
def test_off_centre_crop_rim_is_the_photographs_own_partial_arc(kind):
    from vrr_clinic.resources import sample_patient

    img = load_image(sample_patient(f"smartkc-{kind}") / "placido.jpg")
    H, W = img.shape[:2]
    frac, shift = 0.7, (0.6, -0.5)  # the robustness set's "crop off-centre"
    h, w = int(round(H * frac)), int(round(W * frac))
    y0 = int(round((H - h) / 2 * (1 + shift[1])))
    x0 = int(round((W - w) / 2 * (1 + shift[0])))
    full = measure_rings(img, "smartkc").geometry.aperture
    part = measure_rings(crop(img, frac, shift), "smartkc").geometry.aperture
    assert full.arc_fraction > 0.95 and 0.4 < part.arc_fraction < 0.6
    # the crop's rim points lie on the full photograph's rim (no bias at the frame border)
    res = np.hypot(part.x_px + x0 - full.center_px[0],
                   part.y_px + y0 - full.center_px[1]) - full.radius_px
    assert abs(float(np.median(res))) < 0.5
    # the full photograph's own points on the same arc give the crop's radius: the 0.7-0.8 %
    # is the rim's out-of-roundness seen on a half arc by a circle with a free centre
    x, y = full.x_px, full.y_px
    inside = (x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)
    r_arc = _fit_circle_robust(np.where(inside, x, np.nan), np.where(inside, y, np.nan))[2]
    assert r_arc == pytest.approx(part.radius_px, rel=5e-4)
    short = 1.0 - part.radius_px / full.radius_px
    assert 0.005 < short < 0.01
    # ... which the partial arc's stated 1 sigma covers
    assert short * full.radius_px < 1.2 * part.radius_sd_px
    phi = np.arctan2(-(y - full.center_px[1]), x - full.center_px[0])
    dr = np.hypot(x - full.center_px[0], y - full.center_px[1]) - full.radius_px
    A = np.column_stack([np.ones_like(phi), np.cos(2 * phi), np.sin(2 * phi)])
    c = np.linalg.lstsq(A, dr, rcond=None)[0]
    assert 2.0 < math.hypot(c[1], c[2]) < 3.5  # px: the rim's ellipticity, 0.45 %
