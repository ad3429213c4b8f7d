"""Cone mosaic: density against Curcio's closed form (independent numerical integration)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial import cKDTree

from vrr_clinic.errors import UserError
from vrr_clinic.render.mosaic import (
    cone_density_per_mm2,
    cone_mosaic,
    cone_spacing_mm,
    cumulative_cones,
    density_profile,
    resample_to_image,
)


def _annulus_mean_density(a, b):
    n, _ = quad(lambda r: 2 * math.pi * r * float(cone_density_per_mm2(r)), a, b)
    return n / (math.pi * (b * b - a * a))


def test_closed_form_figures():
    # Curcio 1990 closed form: 174,389 cones/mm2 at e = 0 (the fit; the measured peak is
    # 199k), about ten times less at 1 mm
    assert cone_density_per_mm2(0.0) == pytest.approx(174_389.0)
    d1 = float(cone_density_per_mm2(1.0))
    manual = 174_389 * (0.9633 * (1 + 1 / 0.3745) ** -2 + 0.0367 * math.exp(-1 / 27.83))
    assert d1 == pytest.approx(manual, rel=1e-12)
    assert 8.0 < 174_389.0 / d1 < 12.0
    # hexagonal spacing s = sqrt(2 / (sqrt(3) D)): ~2.6 um at the centre of the fit
    assert float(cone_spacing_mm(0.0)) * 1000 == pytest.approx(2.573, abs=0.01)


@pytest.mark.parametrize("r", [0.05, 0.3, 1.0, 2.0])
def test_cumulative_count_matches_quadrature(r):
    n, _ = quad(lambda e: 2 * math.pi * e * float(cone_density_per_mm2(e)), 0, r)
    assert float(cumulative_cones(r)) == pytest.approx(n, rel=1e-9)


def test_density_against_eccentricity_within_5_percent():
    m = cone_mosaic(1.2, seed=3)
    edges = np.array([0.02, 0.05, 0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.15])
    meas = density_profile(m.xy_mm, edges)
    ref = np.array([_annulus_mean_density(a, b) for a, b in zip(edges[:-1], edges[1:],
                                                                  strict=True)])
    assert np.max(np.abs(meas / ref - 1)) < 0.05
    # and the total number of cones
    assert m.n_cones == pytest.approx(float(cumulative_cones(1.2)), rel=0.01)


def test_nearest_neighbour_spacing_is_hexagonal():
    m = cone_mosaic(0.8, seed=1)
    d, _ = cKDTree(m.xy_mm).query(m.xy_mm, k=7)
    r = np.hypot(m.xy_mm[:, 0], m.xy_mm[:, 1])
    for a, b in [(0.05, 0.1), (0.3, 0.35), (0.6, 0.7)]:
        sel = (r > a) & (r < b)
        measured = np.median(d[sel, 1:].mean(axis=1))
        assert measured == pytest.approx(float(cone_spacing_mm(0.5 * (a + b))), rel=0.05)


def test_jitter_and_seed():
    a = cone_mosaic(0.2, seed=1)
    b = cone_mosaic(0.2, seed=1)
    c = cone_mosaic(0.2, seed=2)
    np.testing.assert_array_equal(a.xy_mm, b.xy_mm)
    assert not np.array_equal(a.xy_mm[:50], c.xy_mm[:50])


def test_rods_outside_rod_free_zone():
    m = cone_mosaic(0.6, seed=0, rods=True)
    rods = m.xy_mm[m.kind == 1]
    assert len(rods) > 0
    assert np.hypot(rods[:, 0], rods[:, 1]).min() > 0.175


def test_resample_nearest_returns_receptor_values():
    xy = np.array([[-0.5, 0.0], [0.5, 0.0]])
    img = resample_to_image(xy, np.array([1.0, 3.0]), 4, 2, 0.5, 0.5)
    np.testing.assert_array_equal(img[:, :2], 1.0)
    np.testing.assert_array_equal(img[:, 2:], 3.0)


def test_bad_radius():
    with pytest.raises(UserError):
        cone_mosaic(-1.0)
