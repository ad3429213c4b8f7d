"""The aperture rim fitted with a known out-of-roundness: closed forms on synthetic rims, the
frame's orientation, and the device file's calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.topography.device import load_device
from vrr_clinic.topography.rings.aperture import (
    RimShape,
    _fit_circle_robust,
    _shape_radius_sd,
    _shape_residual,
    rim_shape_for_frame,
)

R, A, TH = 600.0, 0.0046, 42.0
CX, CY = 800.0, 700.0
#: a circle fitted (linearised least squares on 1, cos, sin) to the radial profile
#: cos 2(phi - phi_c) over the half circle centred on phi_c moves its radius by -K:
#: (int cos2 sin) / (pi/2 - (int sin)^2 / (pi/2) ... ) over [0, pi] -> K = (4 / (3 pi)) /
#: (pi / 2 - 4 / pi)
K = (4.0 / (3.0 * math.pi)) / (math.pi / 2.0 - 4.0 / math.pi)


def _rim(phi, radius):
    return CX + radius * np.cos(phi), CY - radius * np.sin(phi)  # image y down


def _half_arc(centre_deg, n=181):
    return np.radians(centre_deg) + np.linspace(-math.pi / 2, math.pi / 2, n)


@pytest.mark.parametrize("centre_deg", [42.0, 87.0, 132.0, 200.0])
def test_half_arc_of_a_harmonic_rim_closed_form(centre_deg):
    """r = R (1 + a cos 2(phi - axis)) seen on a half arc centred at phi_c: a circle with a
    free centre reads R (1 - K a cos 2(phi_c - axis)), K = 1.426 (to O(a^2)); the rim's
    own shape recovers R and the centre exactly."""
    phi = _half_arc(centre_deg)
    x, y = _rim(phi, R * (1 + A * np.cos(2 * (phi - math.radians(TH)))))
    r_circle = _fit_circle_robust(x, y)[2]
    expect = -K * A * math.cos(2 * math.radians(centre_deg - TH))
    assert r_circle / R - 1 == pytest.approx(expect, abs=10 * A * A)
    cx, cy, r, keep = _fit_circle_robust(x, y, shape=RimShape(A, TH))
    assert keep.all()
    assert r == pytest.approx(R, rel=1e-9)
    assert cx == pytest.approx(CX, abs=1e-6) and cy == pytest.approx(CY, abs=1e-6)


def test_half_arc_of_an_ellipse():
    """An ellipse of semi-axes R (1 +- a) at the axis (the rim's 2nd harmonic to first order)
    on the half arc centred on its long axis: the circle reads R 0.66 % short (the arc
    curves more than a circle of radius R: its middle is the longest radius), the shape
    recovers R to a^2 R; the residual is the ellipse's O(a^2) departure."""
    t = np.linspace(0, 2 * math.pi, 3601)
    th = math.radians(TH)
    u, v = R * (1 + A) * np.cos(t), R * (1 - A) * np.sin(t)
    px, py = u * math.cos(th) - v * math.sin(th), u * math.sin(th) + v * math.cos(th)
    phi = np.arctan2(py, px)
    on = np.abs(np.angle(np.exp(1j * (phi - th)))) <= math.pi / 2
    x, y = CX + px[on], CY - py[on]
    r_circle = _fit_circle_robust(x, y)[2]
    assert r_circle / R - 1 == pytest.approx(-K * A, rel=0.02)
    r = _fit_circle_robust(x, y, shape=RimShape(A, TH))[2]
    assert abs(r / R - 1) < A * A


def test_full_rim_averages_the_harmonic_out():
    """Over a full, evenly sampled rim the circle and the shape give the same radius (to
    a^2 / 2) and the calibration's sigma adds nothing to it."""
    phi = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    x, y = _rim(phi, R * (1 + A * np.cos(2 * (phi - math.radians(TH)))))
    shape = RimShape(A, TH, 0.00075, 5.0)
    r_circle = _fit_circle_robust(x, y)[2]
    cx, cy, r, _ = _fit_circle_robust(x, y, shape=shape)
    assert r_circle == pytest.approx(R, rel=A * A) and r == pytest.approx(R, rel=1e-9)
    J = _shape_residual(x, y, cx, cy, r, shape)[1]
    assert _shape_radius_sd(J, x, y, cx, cy, r, shape) < 1e-5 * R  # a half arc: 1e-3 R


def test_calibration_sigma_on_a_half_arc_closed_form():
    """The radius' sigma from the calibration on a half arc: centred on the axis, K times the
    amplitude's sigma (the axis' sigma moves only the centre); centred 45 deg off it, K times
    2 a times the axis' sigma (the amplitude's moves only the centre)."""
    shape = RimShape(A, TH, 0.00075, 5.0)
    for centre, expect in ((TH, K * 0.00075 * R),
                           (TH + 45.0, K * 2 * A * math.radians(5.0) * R)):
        phi = _half_arc(centre, 721)
        x, y = _rim(phi, R * (1 + A * np.cos(2 * (phi - math.radians(TH)))))
        cx, cy, r, _ = _fit_circle_robust(x, y, shape=shape)
        J = _shape_residual(x, y, cx, cy, r, shape)[1]
        assert _shape_radius_sd(J, x, y, cx, cy, r, shape) == pytest.approx(expect, rel=0.02)


def test_the_axis_follows_the_frames_orientation():
    """Stated in the capture's frame (SmartKC: portrait): kept for a portrait image of any
    size, turned by 90 deg for a landscape one, unknown (None) for a square one; a device
    without a calibration has none."""
    dev = load_device("smartkc")
    assert dev.camera.height_px > dev.camera.width_px
    s = rim_shape_for_frame(dev, 1500, 1600)
    assert s == RimShape(0.0046, 42.0, 0.00075, 5.0)
    assert rim_shape_for_frame(dev, 3000, 4000) == s
    assert rim_shape_for_frame(dev, 1600, 1500).axis_deg == pytest.approx(132.0)
    assert rim_shape_for_frame(dev, 1500, 1510) is None
    assert s.turned(-90.0) == s.turned(90.0)  # a 2nd harmonic: +90 and -90 alike
    assert rim_shape_for_frame(load_device("default"), 1500, 1600) is None


def test_device_file_out_of_roundness_is_checked(tmp_path):
    """The device file's [aperture] out_of_round_* are read, and refused in one line when
    out of range."""
    from importlib import resources

    text = (resources.files("vrr_clinic.topography") / "data" / "devices"
            / "smartkc.toml").read_text()
    assert "out_of_round_rel = 0.0046" in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace("out_of_round_rel = 0.0046", "out_of_round_rel = 0.2"))
    with pytest.raises(UserError, match="out_of_round_rel"):
        load_device(p)
    p.write_text(text.replace("out_of_round_axis_deg = 42.0", "out_of_round_axis_deg = 222.0"))
    assert load_device(p).aperture_out_of_round_axis_deg == pytest.approx(42.0)
