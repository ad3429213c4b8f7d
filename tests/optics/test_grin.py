"""Liou–Brennan gradient-index lens: paraxial GRIN power and real-ray convergence."""

import numpy as np
import pytest

from vrr_clinic.optics import eyes
from vrr_clinic.optics.rays import RayBundle


def _trace_lb(step_mm, heights):
    eye = eyes._liou_brennan(grin_step_mm=step_mm).with_pupil(5.0)
    sys_ = eye.system(555.0)
    b = RayBundle.collimated(np.zeros_like(heights), heights, -1.0, wavelength_nm=555.0)
    return sys_.trace(b)


def test_grin_step_convergence_is_fourth_order():
    """Halving the RK step reduces the retinal-position error ~16× (4th-order method)."""
    h = np.array([0.5, 1.0, 1.5, 2.0])
    ref = _trace_lb(0.005, h).pos[1]
    errs = [np.abs(_trace_lb(s, h).pos[1] - ref).max() for s in (0.4, 0.2, 0.1)]
    assert errs[-1] < 1e-6
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert (ratios > 8).all()


def test_real_grin_rays_approach_paraxial_focus():
    """Small-height real rays through the GRIN lens cross the axis at the paraxial BFD."""
    eye = eyes.load_eye("liou-brennan", pupil_mm=5.0)
    sys_ = eye.system(555.0)
    bfd = eye.info(555.0)["bfd_mm"]
    assert bfd == pytest.approx(16.270, abs=1e-3)
    z_post = sys_.vertex_z_mm[-2]
    b = RayBundle.collimated(np.array([0.0]), np.array([0.02]), -1.0, wavelength_nm=555.0)
    out, hits = sys_.trace(b, record=True)
    p, d = hits[-2, :, 0], out.dir[:, 0]
    z_cross = p[2] - p[1] / d[1] * d[2]
    assert z_cross - z_post == pytest.approx(bfd, abs=2e-3)


def test_grin_index_is_continuous_at_the_equator():
    from vrr_clinic.optics.media import GradientIndex

    front = GradientIndex((1.368, 0.049057, -0.015427), b2=-0.001978)
    back = GradientIndex((1.407, 0.0, -0.006605), b2=-0.001978)
    assert front.axial_index(1.59, 555) == pytest.approx(back.axial_index(0.0, 555), abs=1e-5)
    assert back.axial_index(2.43, 555) == pytest.approx(1.368, abs=1e-4)
