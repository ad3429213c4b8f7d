"""Sloan optotypes (C D H K N O R S V Z) as vector shapes on their 5 × 5 stroke grid, and an
exact area-coverage rasteriser.

Each letter is a list of closed polygons in grid units (x to the right, y UP, the letter
occupying 0…5 × 0…5, stroke width 1). Curved strokes are circular or elliptical arcs
flattened to :data:`ARC_SEGMENTS` segments per full turn (sagitta < 2·10⁻⁴ of a stroke). A
letter's polygons never overlap (they may share edges), and holes are rings of opposite
orientation, so the signed area of the set is the letter's area.

:func:`rasterize` computes, for every pixel, the exact area of the polygon set inside that
pixel (signed-area accumulation along each edge, the method of font rasterisers such as
font-rs / stb_truetype, followed by a running sum along each row), in a numba kernel.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

LETTERS = "CDHKNORSVZ"
ARC_SEGMENTS = 512


def _arc(cx: float, cy: float, rx: float, ry: float, a0_deg: float, a1_deg: float
         ) -> list[tuple[float, float]]:
    """Points on an elliptical arc from a0 to a1 (degrees, CCW if a1 > a0), both included."""
    n = max(2, int(math.ceil(abs(a1_deg - a0_deg) / 360.0 * ARC_SEGMENTS)) + 1)
    a = np.radians(np.linspace(a0_deg, a1_deg, n))
    return list(zip(cx + rx * np.cos(a), cy + ry * np.sin(a), strict=False))


def _ring_arc(cx, cy, ro_x, ro_y, ri_x, ri_y, a0, a1) -> list[tuple[float, float]]:
    """A stroke along an arc: outer edge a0→a1, inner edge back a1→a0."""
    return _arc(cx, cy, ro_x, ro_y, a0, a1) + _arc(cx, cy, ri_x, ri_y, a1, a0)


def _line_at_x(p, q, x):
    """Point on the line p–q at abscissa x."""
    t = (x - p[0]) / (q[0] - p[0])
    return (x, p[1] + t * (q[1] - p[1]))


def _build() -> dict[str, list[np.ndarray]]:
    L: dict[str, list[list[tuple[float, float]]]] = {}
    # C: Landolt-like ring (outer r 2.5, inner 1.5) with a gap of one stroke on the right
    ao = math.degrees(math.asin(0.5 / 2.5))
    ai = math.degrees(math.asin(0.5 / 1.5))
    L["C"] = [_arc(2.5, 2.5, 2.5, 2.5, ao, 360 - ao) + _arc(2.5, 2.5, 1.5, 1.5, 360 - ai, ai)]
    # O: full ring = outer CCW + inner CW (hole)
    L["O"] = [_arc(2.5, 2.5, 2.5, 2.5, 0, 360)[:-1], _arc(2.5, 2.5, 1.5, 1.5, 360, 0)[:-1]]
    # D: stem + bars + half ring on the right (outer r 2.5, inner 1.5 about (2.5, 2.5))
    outer = [(0.0, 0.0)] + _arc(2.5, 2.5, 2.5, 2.5, -90, 90) + [(0.0, 5.0)]
    hole = [(1.0, 1.0), (1.0, 4.0)] + _arc(2.5, 2.5, 1.5, 1.5, 90, -90)
    L["D"] = [outer, hole]
    # H
    L["H"] = [[(0, 0), (1, 0), (1, 2), (4, 2), (4, 0), (5, 0), (5, 5), (4, 5), (4, 3), (1, 3),
               (1, 5), (0, 5)]]
    # K: stem; upper arm (a parallelogram) from the stem to the top right; leg from the
    # arm's lower edge to the bottom right. Pieces meet along shared edges only.
    t_lo, t_hi = (5.0, 5.0), (3.5, 5.0)
    slope = 3.25 / 4.0
    a_lo, a_hi = (1.0, 1.75), (1.0, 5.0 - 2.5 * slope)
    p1 = _line_at_x(a_lo, t_lo, 2.3)
    p2 = _line_at_x(a_lo, t_lo, 3.5)
    L["K"] = [[(0, 0), (1, 0), (1, 5), (0, 5)],
              [a_lo, t_lo, t_hi, a_hi],
              [p1, (3.75, 0.0), (5.0, 0.0), p2]]
    # N: two stems and a diagonal band of vertical thickness h (perpendicular width 1)
    h = 1.0
    for _ in range(50):
        h = math.sqrt(1.0 + ((5.0 - h) / 3.0) ** 2)
    L["N"] = [[(0, 0), (1, 0), (1, 5), (0, 5)],
              [(4, 0), (5, 0), (5, 5), (4, 5)],
              [(1, 5), (1, 5 - h), (4, 0), (4, h)]]
    # R: stem; bowl (bars y 2…3 and 4…5, half ring about (3.5, 3.5), r 1.5 / 0.5); leg
    bowl = [(1.0, 2.0), (3.5, 2.0)] + _arc(3.5, 3.5, 1.5, 1.5, -90, 90)[1:-1] + [
        (3.5, 5.0), (1.0, 5.0), (1.0, 4.0), (3.5, 4.0)] + _arc(3.5, 3.5, 0.5, 0.5, 90, -90)[1:-1] \
        + [(3.5, 3.0), (1.0, 3.0)]
    L["R"] = [[(0, 0), (1, 0), (1, 5), (0, 5)], bowl,
              [(2.2, 2.0), (3.6, 0.0), (5.0, 0.0), (3.5, 2.0)]]
    # S: two elliptical half rings (outer semi-axes 2.5 × 1.5, inner 1.5 × 0.5) meeting at
    # the middle stroke, with terminals cut at 35 degrees past vertical.
    upper = _ring_arc(2.5, 3.5, 2.5, 1.5, 1.5, 0.5, 20, 270)
    lower = _ring_arc(2.5, 1.5, 2.5, 1.5, 1.5, 0.5, 90, -160)
    L["S"] = [upper, lower[::-1]]
    # V: one simple polygon; strokes of perpendicular width 1, a flat foot 2·bx wide
    bx = 0.6
    phi = math.atan((2.5 - bx) / 5.0)
    t = 1.0 / math.cos(phi)
    y_in = 5.0 - (2.5 - t) * 5.0 / (2.5 - bx)
    L["V"] = [[(0.0, 5.0), (2.5 - bx, 0.0), (2.5 + bx, 0.0), (5.0, 5.0), (5.0 - t, 5.0),
               (2.5, y_in), (t, 5.0)]]
    # Z: top bar, bottom bar, diagonal band between them
    L["Z"] = [[(0, 4), (5, 4), (5, 5), (0, 5)], [(0, 0), (5, 0), (5, 1), (0, 1)],
              [(3.55, 4.0), (5.0, 4.0), (1.45, 1.0), (0.0, 1.0)]]
    out: dict[str, list[np.ndarray]] = {}
    for k, polys in L.items():
        rings = []
        for p in polys:
            a = np.asarray(p, dtype=np.float64)
            if np.allclose(a[0], a[-1]):
                a = a[:-1]
            rings.append(a)
        out[k] = rings
    return out


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


SHAPES = _build()


def _fix_orientation() -> None:
    """Make outer rings CCW (+) and holes CW (−); a hole is a ring inside another ring."""
    for k, rings in SHAPES.items():
        if k in ("O", "D"):
            outer, hole = rings
            if _signed_area(outer) < 0:
                outer = outer[::-1]
            if _signed_area(hole) > 0:
                hole = hole[::-1]
            SHAPES[k] = [outer, hole]
        else:
            SHAPES[k] = [r if _signed_area(r) > 0 else r[::-1] for r in rings]


_fix_orientation()


def letter_area(letter: str) -> float:
    """Ink area of a letter in grid units² (of 25)."""
    return sum(_signed_area(r) for r in SHAPES[letter.upper()])


# --------------------------------------------------------------------------- rasteriser

@nb.njit(cache=True)
def _accumulate_edge(acc, x0, y0, x1, y1):  # pragma: no cover - numba
    """Signed-area accumulation of one edge into acc (H, W+2); y down, pixel rows/cols."""
    H = acc.shape[0]
    if y0 == y1:
        return
    d = 1.0
    if y0 > y1:
        d = -1.0
        x0, y0, x1, y1 = x1, y1, x0, y0
    dxdy = (x1 - x0) / (y1 - y0)
    x = x0
    if y0 < 0.0:
        x -= y0 * dxdy
    ystart = max(0, int(math.floor(y0)))
    yend = min(H, int(math.ceil(y1)))
    for yi in range(ystart, yend):
        dy = min(yi + 1.0, y1) - max(float(yi), y0)
        xnext = x + dxdy * dy
        dd = dy * d
        xa = min(x, xnext)
        xb = max(x, xnext)
        xa_floor = math.floor(xa)
        xa_i = int(xa_floor)
        xb_ceil = math.ceil(xb)
        xb_i = int(xb_ceil)
        if xb_i <= xa_i + 1:
            xmf = 0.5 * (x + xnext) - xa_floor
            acc[yi, xa_i] += dd - dd * xmf
            acc[yi, xa_i + 1] += dd * xmf
        else:
            s = 1.0 / (xb - xa)
            x0f = xa - xa_floor
            a0 = 0.5 * s * (1.0 - x0f) * (1.0 - x0f)
            x1f = xb - xb_ceil + 1.0
            am = 0.5 * s * x1f * x1f
            acc[yi, xa_i] += dd * a0
            if xb_i == xa_i + 2:
                acc[yi, xa_i + 1] += dd * (1.0 - a0 - am)
            else:
                a1 = s * (1.5 - x0f)
                acc[yi, xa_i + 1] += dd * (a1 - a0)
                for xi in range(xa_i + 2, xb_i - 1):
                    acc[yi, xi] += dd * s
                a2 = a1 + (xb_i - xa_i - 3) * s
                acc[yi, xb_i - 1] += dd * (1.0 - a2 - am)
            acc[yi, xb_i] += dd * am
        x = xnext


@nb.njit(cache=True)
def _rasterize_rings(xs, ys, starts, H, W):  # pragma: no cover - numba
    acc = np.zeros((H, W + 2))
    nr = starts.shape[0] - 1
    for r in range(nr):
        a = starts[r]
        b = starts[r + 1]
        for i in range(a, b):
            j = i + 1 if i + 1 < b else a
            _accumulate_edge(acc, xs[i], ys[i], xs[j], ys[j])
    out = np.empty((H, W))
    for yi in range(H):
        s = 0.0
        for xi in range(W):
            s += acc[yi, xi]
            out[yi, xi] = s
    return out


def rasterize(rings: list[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Exact pixel coverage (0…1) of polygons given in PIXEL coordinates (x right, y down).

    Pixel (i, j) covers x ∈ [j, j+1), y ∈ [i, i+1). Polygons must lie inside
    0 ≤ x ≤ W (they may leave the top or bottom, which is clipped); coverage is the signed
    area of the ring set (outer rings one orientation, holes the other).
    """
    H, W = shape
    pts = [np.asarray(r, dtype=np.float64) for r in rings if len(r) >= 3]
    if not pts:
        return np.zeros((H, W))
    for p in pts:
        if p[:, 0].min() < 0 or p[:, 0].max() > W:
            raise ValueError("polygon leaves the raster horizontally")
    xs = np.concatenate([p[:, 0] for p in pts])
    ys = np.concatenate([p[:, 1] for p in pts])
    starts = np.cumsum([0] + [len(p) for p in pts]).astype(np.int64)
    cov = _rasterize_rings(xs, ys, starts, H, W)
    cov = np.abs(cov)  # orientation-independent
    return np.clip(cov, 0.0, 1.0)


def letter_rings(letter: str, x0_px: float, y0_px: float, size_px: float) -> list[np.ndarray]:
    """A letter's rings in pixel coordinates: top-left corner (x0, y0), height = width = size."""
    u = size_px / 5.0
    out = []
    for r in SHAPES[letter.upper()]:
        p = np.empty_like(r)
        p[:, 0] = x0_px + r[:, 0] * u
        p[:, 1] = y0_px + (5.0 - r[:, 1]) * u
        out.append(p)
    return out


def render_letter(letter: str, size_px: float, pad_px: int = 1, offset=(0.0, 0.0)
                  ) -> np.ndarray:
    """Coverage image of one letter of height ``size_px`` with ``pad_px`` blank pixels around."""
    n = int(math.ceil(size_px + abs(offset[0]) + abs(offset[1]))) + 2 * pad_px
    rings = letter_rings(letter, pad_px + offset[0], pad_px + offset[1], size_px)
    return rasterize(rings, (n, n))
