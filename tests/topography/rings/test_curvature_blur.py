"""The curvature bias of blurred ring edges and the blur behind its correction, against
closed forms and constructed profiles of known blur."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d
from scipy.special import erf, ive

from vrr_clinic.topography.rings.edges import _edges, curvature_bias_px


def _disk_gradient_max_shift(R, sigma, s=0.0, h=0.002):
    """R minus the radius of the steepest point of a disk of radius R blurred by a 2-D
    Gaussian sigma (exact radial gradient: (R / sigma^2) exp(-(r^2 + R^2) / 2 sigma^2)
    I_1(r R / sigma^2)), after a 1-D Gaussian filter s along the radius."""
    r = np.arange(R - 8 * sigma - 6 * s, R + 8 * sigma + 6 * s, h)
    g = (R / sigma**2) * np.exp(-((r - R) ** 2) / (2 * sigma**2)) * ive(1, r * R / sigma**2)
    if s > 0:
        g = gaussian_filter1d(g, s / h)
    i = int(np.argmax(g))
    y0, y1, y2 = g[i - 1: i + 2]
    return R - (r[i] + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) * h)


@pytest.mark.parametrize("sigma", [0.85, 1.5])
@pytest.mark.parametrize("R", [10.0, 20.0, 80.0])
@pytest.mark.parametrize("s", [0.0, 0.8, 1.5])
def test_curvature_bias_is_the_blurred_disk_closed_form(R, sigma, s):
    # the steepest point of the exactly blurred disk moves inward by sigma^2 / (2 R), to
    # first order, whatever the derivative filter's own scale s
    exact = _disk_gradient_max_shift(R, sigma, s)
    assert curvature_bias_px(R, sigma**2) == pytest.approx(exact, rel=0.01)


def _step_train(spacing_px, sigma_px, n_edges=24, M=64, dr=0.5, noise=0.004, seed=1):
    """Polar profiles (M, R) of alternating steps (dark -> bright first) ``spacing_px``
    apart, blurred by ``sigma_px``: the known blur of the constructed image."""
    rng = np.random.default_rng(seed)
    r = 2.0 + dr * np.arange(int((12 + spacing_px * (n_edges + 4)) / dr))
    P = np.zeros((M, r.size))
    for m in range(M):
        e0 = 6.0 + rng.uniform(0, 1)
        for k in range(n_edges):
            pol = 1.0 if k % 2 == 0 else -1.0
            P[m] += pol * 0.5 * (1 + erf((r - e0 - k * spacing_px) / (math.sqrt(2) * sigma_px)))
    P = 0.1 + 0.7 * P + noise * rng.standard_normal(P.shape)
    return P.astype(np.float32), r, dr


@pytest.mark.parametrize(("spacing", "tol"), [(1.8, 0.08), (2.2, 0.05), (2.7, 0.05),
                                              (4.3, 0.02)])
def test_blur_with_neighbours_taken_out_recovers_the_known_blur(spacing, tol):
    # a constructed train of steps blurred by 0.85 px (the half-resolution synthetic
    # exams' 0.8 px blur and pixel box; their rings are 1.8-4.3 px apart from 10 mm farther
    # to 10 mm nearer than nominal): the plain three-point peak width reads 0.0, 0.0, 0.19
    # and 0.82 px; the two-scale response with the neighbours in the model 0.79, 0.84,
    # 0.88 and 0.85 px
    sigma = 0.85
    P, r, dr = _step_train(spacing, sigma)
    valid = np.ones(P.shape, bool)
    cand, _, plain = _edges(P, valid, r, dr, 0.8, 0.004, np.zeros(P.shape, bool), 0.05)
    iso = math.sqrt(cand.blur_var_isolated())
    assert iso == pytest.approx(sigma, abs=tol)
    if spacing < 3.0:
        assert math.sqrt(plain) < sigma - 0.5


def test_isolated_edges_keep_the_plain_blur():
    # 6 px apart at a 1.5 px blur (the SmartKC photographs' rings): no overlap to take out
    P, r, dr = _step_train(6.0, 1.5)
    valid = np.ones(P.shape, bool)
    cand, _, plain = _edges(P, valid, r, dr, 1.0, 0.004, np.zeros(P.shape, bool), 0.05)
    assert math.sqrt(cand.blur_var_isolated()) == pytest.approx(1.5, abs=0.1)
    assert math.sqrt(plain) == pytest.approx(1.5, abs=0.1)
