"""Numba kernels of the ring detector (centre voting, 1-D edge peak picking)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def radial_votes(gx, gy, mag, thr, stride, r_min, r_max, acc):
    """Fast radial-symmetry voting: each strong-gradient pixel votes along its gradient line.

    Concentric ring edges all vote for their common centre; lashes, lid margins and other
    straight-ish edges spread their votes. ``acc`` (H, W) float32 is incremented in place.
    """
    H, W = gx.shape
    for y in range(0, H, stride):
        for x in range(0, W, stride):
            m = mag[y, x]
            if m < thr:
                continue
            ux = gx[y, x] / m
            uy = gy[y, x] / m
            for sgn in (-1.0, 1.0):
                for r in range(r_min, r_max):
                    px = int(x + sgn * r * ux + 0.5)
                    py = int(y + sgn * r * uy + 0.5)
                    if px < 0 or py < 0 or px >= W or py >= H:
                        break
                    acc[py, px] += 1.0


@njit(cache=True)
def edge_peaks(D, valid, thr, rel, win, out_j, out_off, out_val, out_curv):
    """Local extrema of |D| along axis 1 (radius), with sub-sample offsets.

    ``D`` (M, R) smoothed derivative; a peak at (m, j) counts if |D| >= thr[m], is a local
    maximum of |D|, has the sign of D constant over the 3 samples and is at least ``rel``
    times the largest |D| within ``win`` samples. Sub-sample offset from a Gaussian (log-
    parabola) fit, falling back to a parabola. Returns the number of peaks per meridian in
    a (M,) array; peaks are written row-wise into out_* of shape (M, P).
    """
    M, R = D.shape
    P = out_j.shape[1]
    counts = np.zeros(M, dtype=np.int64)
    for m in range(M):
        c = 0
        for j in range(1, R - 1):
            if not (valid[m, j - 1] and valid[m, j] and valid[m, j + 1]):
                continue
            b = D[m, j]
            ab = abs(b)
            if ab < thr[m]:
                continue
            a = D[m, j - 1]
            cc = D[m, j + 1]
            if a * b <= 0.0 or cc * b <= 0.0:
                continue
            if not (ab > abs(a) and ab >= abs(cc)):
                continue
            lo = max(0, j - win)
            hi = min(R, j + win + 1)
            mx = 0.0
            for k in range(lo, hi):
                v = abs(D[m, k])
                if v > mx:
                    mx = v
            if ab < rel * mx:
                continue
            la = math.log(abs(a))
            lb = math.log(ab)
            lc = math.log(abs(cc))
            den = la - 2.0 * lb + lc
            if den < 0.0:
                off = 0.5 * (la - lc) / den
            else:
                den2 = abs(a) - 2.0 * ab + abs(cc)
                off = 0.5 * (abs(a) - abs(cc)) / den2 if den2 != 0.0 else 0.0
            if off > 0.5:
                off = 0.5
            elif off < -0.5:
                off = -0.5
            if c < P:
                out_j[m, c] = j
                out_off[m, c] = off
                out_val[m, c] = b
                out_curv[m, c] = abs(a) - 2.0 * ab + abs(cc)
                c += 1
        counts[m] = c
    return counts
