"""The ring centre of a blurred photograph and the refusal of a sector that lost its middle
rings: against constructed geometry (a dark disc, rings numbered about a known offset
origin) and the real keratoconic SmartKC photograph of the sample patient, blurred.

The photograph: ``patients/smartkc-keratoconus/placido.jpg`` (kc_eye_1 cropped; "SmartKC:
A Smartphone-based Corneal Topographer for Keratoconus Detection", Gairola et al., 2021,
CC BY 4.0). Reference: the same photograph unblurred (its reflex, its Sim-K).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.topography.pipeline import analyze_image
from vrr_clinic.topography.rings.detection import (
    DECONV_MAX_GAIN,
    DECONV_TARGET_BLUR_PX,
    MAX_UNMEASURED_SECTOR_DEG,
    _hole_centroid,
    _off_hole,
    deconvolve_gaussian,
    detect_rings,
    load_image,
    unmeasured_sector_deg,
)
from vrr_clinic.topography.validation.variants import blur, make_variant

KC = Path(__file__).resolve().parents[3] / "patients" / "smartkc-keratoconus" / "placido.jpg"


def test_hole_centroid_of_a_dark_disc():
    """A dark disc (radius 9 px) at a non-integer centre in a bright field, searched from a
    point 7 px away: its centroid within 0.1 px."""
    yy, xx = np.mgrid[0:200, 0:200].astype(float)
    cx, cy = 101.3, 97.6
    img = np.where(np.hypot(xx - cx, yy - cy) < 9.0, 0.1, 0.8).astype(np.float32)
    c = _hole_centroid(img, (cx - 7.0, cy + 1.0), 6.0)
    assert c is not None
    assert math.hypot(c[0] - cx, c[1] - cy) < 0.1


def test_off_hole_detects_a_decentred_origin():
    """A circle of radius 10 px seen from its centre is not off; from 1.5 px off neither
    (a quarter of the radius is 2.5 px); from 4 px off it is."""
    M = 256
    a = np.arange(M) * 2 * np.pi / M
    for off, expect in [(0.0, False), (1.5, False), (4.0, True)]:
        ox, oy = 50.0 + off, 50.0  # the origin; the circle is about (50, 50)
        # the radius from the origin along each meridian to the circle (x right, y up)
        dx, dy = np.cos(a), -np.sin(a)
        b = (ox - 50.0) * dx + (oy - 50.0) * dy
        cc = (ox - 50.0) ** 2 + (oy - 50.0) ** 2 - 100.0
        r = -b + np.sqrt(b * b - cc)
        R = np.full((4, M), np.nan)
        R[0] = r
        assert _off_hole(R, ox, oy, a) is expect


def test_unmeasured_sector_closed_form():
    """Meridians without 3 of the middle edges: the widest circular run, in degrees."""
    M = 64
    R = np.tile(np.arange(26, dtype=float)[:, None] * 5 + 10, (1, M))
    assert unmeasured_sector_deg(R) == 0.0
    R2 = R.copy()
    R2[4:16, 60:64] = np.nan  # wraps around meridian 0
    R2[4:16, 0:4] = np.nan
    R2[4:14, 20:22] = np.nan  # 2 of 12 kept: still unmeasured
    assert unmeasured_sector_deg(R2) == pytest.approx(8 * 360 / 64)
    R3 = R.copy()
    R3[4:16] = np.nan
    assert unmeasured_sector_deg(R3) == 360.0


@pytest.fixture(scope="module")
def kc():
    return load_image(KC)


def test_blurred_keratoconic_photograph_is_centred_and_refused(kc):
    """Blurred by 3 px, the inner mires merge: read as it is (no deconvolution), the rings
    are numbered about the reflex of the unblurred photograph (within 1 px; before, 4.7 px
    off, a sector one ring off and K1 4.2 D flat accepted), and the sector that kept only
    the hole's edges (about 130 degrees) is refused in one line instead of read from an
    extrapolated surface."""
    ref = detect_rings(kc, "smartkc")
    assert ref.refusal is None
    assert ref.extra.get("deconvolved_sigma_px") is None
    assert unmeasured_sector_deg(ref.radius_px) < 20.0  # the strut's wedge
    det = detect_rings(make_variant(kc, "blur 3 px"), "smartkc", deconvolve=False)
    assert math.hypot(det.center_px[0] - ref.reflex_px[0],
                      det.center_px[1] - ref.reflex_px[1]) < 1.0
    assert unmeasured_sector_deg(det.radius_px) > MAX_UNMEASURED_SECTOR_DEG
    assert "middle rings are lost" in det.refusal


def test_blurred_keratoconic_photograph_read_after_deconvolution(kc):
    """The same photograph blurred by 3 px, read after undoing its measured blur (2.2 px)
    down to 1 px: every meridian but the strut's measured again, centred on the unblurred
    reflex, and its Sim-K within 0.25 D of the unblurred photograph's (measured: +0.06 /
    -0.06 D)."""
    blurred = make_variant(kc, "blur 3 px")
    det = detect_rings(blurred, "smartkc")
    assert det.refusal is None
    s_d = det.extra["deconvolved_sigma_px"]
    s_b = det.extra["blur_before_deconvolution_px"]
    assert s_d == pytest.approx(math.sqrt(s_b**2 - DECONV_TARGET_BLUR_PX**2))
    assert 1.5 < s_b < 3.2  # the blur measured is the photograph's, not more
    assert unmeasured_sector_deg(det.radius_px) < 20.0
    assert det.rings_detected >= 22 and det.coverage >= 0.5
    ref = detect_rings(kc, "smartkc")
    assert math.hypot(det.reflex_px[0] - ref.reflex_px[0],
                      det.reflex_px[1] - ref.reflex_px[1]) < 1.0
    k0 = analyze_image(kc, "smartkc").to_json()["simk"]
    k3 = analyze_image(blurred, "smartkc").to_json()["simk"]
    assert abs(k3["k1_D"] - k0["k1_D"]) < 0.25
    assert abs(k3["k2_D"] - k0["k2_D"]) < 0.25


def test_blur_between_the_steps_read_deconvolved(kc):
    """Blurred by 2.75 px the crop's mires merge too (refused as it is); deconvolved, its
    two readings agree on every shared point and its Sim-K stays within 0.25 D (measured
    -0.07 / -0.18 D)."""
    x = blur(kc, 2.75)
    assert detect_rings(x, "smartkc", deconvolve=False).refusal is not None
    det = detect_rings(x, "smartkc")
    assert det.refusal is None and det.extra["deconvolved_sigma_px"] > 1.0
    assert det.extra["deconvolution_check"]["slipped_fraction"] <= 0.01
    k0 = analyze_image(kc, "smartkc").to_json()["simk"]
    k = analyze_image(x, "smartkc").to_json()["simk"]
    assert abs(k["k1_D"] - k0["k1_D"]) < 0.25
    assert abs(k["k2_D"] - k0["k2_D"]) < 0.25


def test_blur_beyond_reach_still_refused(kc):
    """Blurred by 3.25 px the crop's pattern is gone even for the deconvolved reading:
    refused in one line, not a surface."""
    with pytest.raises(UserError, match="no concentric ring pattern"):
        analyze_image(blur(kc, 3.25), "smartkc")


def test_deconvolve_gaussian_closed_form():
    """A cosine grating (period 10 px, amplitude 0.2) blurred by 2 px keeps G = exp(-2 pi^2
    s^2 / p^2) = 0.454 of its amplitude; the Wiener filter restores G^2 / (G^2 + lam) of it
    (lam = 1 / (2 * 10)^2: 0.988), to 1 %; the mirrored borders ring only within 4 sigma
    of the frame's edge (the detector's window reaches far beyond the rings)."""
    import cv2

    y, x = np.mgrid[0:256, 0:300].astype(np.float64)
    p, s = 10.0, 2.0
    img = (0.5 + 0.2 * np.cos(2 * np.pi * (x + 0.3 * y) / p)).astype(np.float32)
    b = cv2.GaussianBlur(img, (0, 0), s, borderType=cv2.BORDER_REFLECT)
    k = 2 * np.pi / p * math.hypot(1.0, 0.3)
    G = math.exp(-0.5 * s * s * k * k)
    core = (slice(40, -40), slice(40, -40))
    amp_b = 0.5 * np.ptp(b[core])
    assert amp_b == pytest.approx(0.2 * G, rel=0.02)
    d = deconvolve_gaussian(b, s)
    lam = 1.0 / (2.0 * DECONV_MAX_GAIN) ** 2
    assert d.shape == b.shape and d.dtype == np.float32
    assert 0.5 * np.ptp(d[core]) == pytest.approx(0.2 * G * G / (G * G + lam), rel=0.01)
    assert np.abs(d[8:-8, 8:-8] - 0.5).max() < 0.2 * 1.02


def test_blur_2px_still_read(kc):
    """Blurred by 2 px the same photograph is read (no refusal, every meridian measured
    but the strut) and its Sim-K stays within 0.25 D of the unblurred one's."""
    k0 = analyze_image(kc, "smartkc").to_json()["simk"]
    k2 = analyze_image(make_variant(kc, "blur 2 px"), "smartkc").to_json()["simk"]
    assert abs(k2["k1_D"] - k0["k1_D"]) < 0.25
    assert abs(k2["k2_D"] - k0["k2_D"]) < 0.25


def test_numbering_disagreement_counts_a_sector_one_ring_off():
    """Two readings of the same rings (5 px apart), one with a 45-degree sector numbered one
    ring off: 1/8 of the shared points slip; an origin moved by 0.8 px (first order) none;
    no shared point: 1.0."""
    from vrr_clinic.topography.rings.detection import RingDetection, numbering_disagreement

    M, K = 256, 20
    a = np.arange(M) * 2 * np.pi / M
    R = np.tile(10.0 + 5.0 * np.arange(K, dtype=float)[:, None], (1, M))

    def det(radius, c=(100.0, 100.0)):
        return RingDetection(center_px=c, angles_rad=a, radius_px=radius,
                             confidence=np.ones_like(radius), sigma_px=np.ones_like(radius),
                             polarity=np.ones(K), image_size_px=(200, 200), noise_sigma=0.0)

    off = R.copy()
    off[:-1, :32] = R[1:, :32]  # a sector read one ring further out
    off[-1, :32] = np.nan
    slipped, n = numbering_disagreement(det(off), det(R))
    assert n == K * M - 32
    assert slipped == pytest.approx((K - 1) * 32 / n)
    # the same circles about an origin 0.8 px away
    ox = 0.8
    b = -ox * np.cos(a)
    moved = -b[None, :] + np.sqrt(b[None, :] ** 2 - ox**2 + R**2)
    assert numbering_disagreement(det(moved, (100.0 + ox, 100.0)), det(R)) == (0.0, K * M)
    assert numbering_disagreement(det(np.full_like(R, np.nan)), det(R)) == (1.0, 0)
