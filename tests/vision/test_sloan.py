import numpy as np
import pytest
from matplotlib.path import Path as MPath

from vrr_clinic.vision import sloan


def _supersampled(rings, shape, n=24):
    """Independent coverage: point-in-polygon tests on an n x n sub-grid (even-odd rule)."""
    H, W = shape
    sub = (np.arange(n) + 0.5) / n
    ys, xs = np.meshgrid(np.arange(H)[:, None] + sub[None, :], np.arange(W)[:, None] +
                         sub[None, :], indexing="ij")
    pts = np.stack([xs.reshape(H, n, W, n), ys.reshape(H, n, W, n)], -1)
    inside = np.zeros(pts.shape[:-1], bool)
    for r in rings:
        inside ^= MPath(r).contains_points(pts.reshape(-1, 2)).reshape(inside.shape)
    return inside.mean(axis=(1, 3))


@pytest.mark.parametrize("letter", list(sloan.LETTERS))
def test_coverage_sum_is_the_polygon_area_exactly(letter):
    area = sloan.letter_area(letter)
    assert 8.0 < area < 17.0  # of the 25 grid units
    for size, off in ((7.3, (0.31, 0.77)), (23.0, (0.5, 0.0)), (61.7, (0.13, 0.91))):
        cov = sloan.render_letter(letter, size, pad_px=2, offset=off)
        assert cov.sum() == pytest.approx(area * (size / 5.0) ** 2, rel=1e-10)
        assert cov.min() >= 0.0 and cov.max() <= 1.0 + 1e-12


@pytest.mark.parametrize("letter", list(sloan.LETTERS))
def test_pixel_coverage_matches_supersampling(letter):
    size, pad = 9.4, 2
    rings = sloan.letter_rings(letter, pad + 0.37, pad + 0.61, size)
    n = int(np.ceil(size + 1)) + 2 * pad
    exact = sloan.rasterize(rings, (n, n))
    ss = _supersampled(rings, (n, n))
    assert np.abs(exact - ss).max() < 0.06  # sub-sample quantisation of the reference
    assert np.abs(exact - ss).mean() < 0.004


def test_letters_fill_the_5x5_grid_with_unit_strokes():
    for letter in sloan.LETTERS:
        pts = np.concatenate(sloan.SHAPES[letter])
        assert pts.min() >= -1e-9 and pts.max() <= 5 + 1e-9
        # C: the gap (one stroke tall) cuts the ring's rightmost point
        width = 2.5 + 2.5 * np.cos(np.arcsin(0.2)) if letter == "C" else 5.0
        assert pts[:, 0].max() - pts[:, 0].min() == pytest.approx(width, abs=1e-4)
        assert pts[:, 1].max() - pts[:, 1].min() == pytest.approx(5.0, abs=1e-4)  # arc sagitta
    # H: stems 1 wide, crossbar 1 tall -> area 2*5 + 3*1
    assert sloan.letter_area("H") == pytest.approx(13.0)
    # O: annulus 2.5 / 1.5 (polygonal arcs, 512 segments per turn)
    assert sloan.letter_area("O") == pytest.approx(np.pi * (2.5**2 - 1.5**2), rel=1e-4)
    # rasterised H at 50 px: a column through a stem is fully inked over the letter height
    cov = sloan.render_letter("H", 50.0, pad_px=0)
    assert cov[:, 5].sum() == pytest.approx(50.0)
    assert cov[:, 25].sum() == pytest.approx(10.0)  # crossbar: 1 stroke = 10 px


def test_letters_are_distinct():
    imgs = [sloan.render_letter(c, 20.0, pad_px=1).ravel() for c in sloan.LETTERS]
    for i in range(len(imgs)):
        for j in range(i + 1, len(imgs)):
            assert np.abs(imgs[i] - imgs[j]).sum() > 10.0  # > 10 px² of 400
