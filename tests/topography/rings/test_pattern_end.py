"""Where the ring pattern ends early: the boundary that ends it is no mire's edge.

An eye 10 mm nearer than nominal to the SmartKC cone reflects its outer mires beyond the
cornea's rim (the renderer's cornea ends at 6 mm); on the toric sample the rim falls
between edges 21 and 22 in the flat meridian's sectors. The detector numbers the rim as the
next mire's edge where its polarity fits. References: the renderer's exact ray-traced edge
positions (NaN where a mire is not imaged) and the rendered surface's own Sim-K.
"""

from __future__ import annotations

import numpy as np
import pytest

from vrr_clinic.topography.analysis.indices import summarize
from vrr_clinic.topography.device import load_device
from vrr_clinic.topography.pipeline import analyze_image
from vrr_clinic.topography.reconstruct.exam import (
    END_BAND_NARROWER,
    feature_edges,
    pattern_end_mask,
)
from vrr_clinic.topography.synth.render import SynthOptions, render, scene_for, truth_radius_along
from vrr_clinic.topography.synth.surface_file import SurfaceSpec

DEV = load_device("smartkc").scaled(1500)
TORIC = SurfaceSpec(7.9, 7.6, -0.2, -0.2, 30.0)


def test_pattern_end_mask_flags_a_last_band_cut_short():
    # bands alternate 4 / 6 px wide (band 0 between edges 0 and 1: 4 px); 8 device edges,
    # 5 meridians
    widths = np.array([4.0, 6.0] * 4)[:7]
    R = np.tile(10.0 + np.concatenate([[0.0], np.cumsum(widths)])[:, None], (1, 5))
    R[6:, 1] = np.nan  # ends after edge 5 on a full band: kept
    R[6:, 2] = np.nan
    R[5, 2] = R[4, 2] + 0.8 * 4.0  # ...on a band cut to 0.8 of its parity's: flagged
    R[5:, 3] = np.nan
    R[4, 3] = R[3, 3] + 0.9 * 6.0  # cut to 0.9: kept (above END_BAND_NARROWER)
    R[7:, 4] = np.nan
    R[6, 4] = R[5, 4] + 2.0  # a 2 px band where 6 px are due: flagged
    m = pattern_end_mask(R)  # meridian 0: the whole pattern, nothing flagged
    expect = np.zeros(R.shape, bool)
    expect[5, 2] = expect[6, 4] = True
    np.testing.assert_array_equal(m, expect)
    assert 0.8 < END_BAND_NARROWER < 0.9


@pytest.fixture(scope="module")
def near_toric():
    opts = SynthOptions(noise=2.0, blur_px=0.8, vertex_offset_um=-10000.0, seed=3,
                        truth=False, supersample=3)
    img = render(TORIC, DEV, opts).image_dn
    res = analyze_image(img, DEV)
    det = res.detection
    truth = truth_radius_along(scene_for(DEV, TORIC, opts), np.arange(DEV.n_edges),
                               det.center_px, det.angles_rad)
    return res, det, truth


def test_the_corneal_rim_is_found_as_an_edge_and_left_out_of_the_features(near_toric):
    _, det, truth = near_toric
    rim = det.found & ~np.isfinite(truth)  # a detected "edge" where no mire is imaged
    assert rim.sum() > 100  # the rim, numbered as edge 21 or 22 (202 points measured)
    end = pattern_end_mask(det.radius_px)
    # every rim point ends its meridian's pattern on a band cut short, and nearly all are
    # flagged (measured: 201 of 202)
    assert end[rim].mean() > 0.97
    # the mires' own edges inside the pattern are left alone
    inner = det.found & np.isfinite(truth)
    inner[20:] = False
    assert not end[inner].any()
    # the features the fits use: the flagged points' bands are gone
    kept = det.found & ~end
    both = kept[:-1] & kept[1:]
    both[: DEV.first_feature] = False
    fe = feature_edges(det, DEV)
    assert fe.n == int(both.sum())
    bad = both & ~(np.isfinite(truth[:-1]) & np.isfinite(truth[1:]))
    assert bad.sum() <= 3  # (measured: 1; 110 + 92 rim points made bands before)


def test_the_near_toric_exam_gets_its_distance_and_sim_k(near_toric):
    # with the rim's band in the distance fit: -10.06 mm and 0.17 D off; without: -10.003 mm
    # and 0.01 D (the fit fed the renderer's exact edges: -9.9996 mm)
    res, _, _ = near_toric
    g = res.geometry
    assert g.eye_shift_mm == pytest.approx(-10.0, abs=0.025)
    truth = summarize(TORIC.to_surface())["simk"]
    assert res.simk["k1_D"] == pytest.approx(truth["k1_D"], abs=0.06)
    assert res.simk["k2_D"] == pytest.approx(truth["k2_D"], abs=0.06)
