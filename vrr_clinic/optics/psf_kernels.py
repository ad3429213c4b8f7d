"""Numba kernels of the geometric PSF: ray launch, centroid, histogram, radial quantiles.

Every kernel works on one chunk of traced rays (``pos`` (3, N), ``status`` (N,) uint8) in
place of a compacted copy, with an optional per-ray weight (Stiles–Crawford) times a scalar
chunk weight (spectral weight), and a sample-index parity ``(base + stride·i) & 1`` that
splits the sample into two interleaved halves for the error estimate. Parallel kernels use
thread-private partials over ``nt`` contiguous slices (no atomics, deterministic sums for a
fixed thread count).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

PARALLEL_MIN = 20_000  # below this many rays the serial kernels are faster (thread wake-up)


@njit(cache=True, inline="always")
def _launch_one(i, u, v, h0x, h0y, l00, l01, l10, l11, point, ax, ay, px, py, pz, z_plane,
                pos, dirs):
    hx = h0x + l00 * u[i] + l01 * v[i]
    hy = h0y + l10 * u[i] + l11 * v[i]
    if point:
        dx = hx - px
        dy = hy - py
        dz = z_plane - pz
        pos[0, i] = px
        pos[1, i] = py
        pos[2, i] = pz
    else:
        dx = ax
        dy = ay
        dz = 1.0
        pos[0, i] = hx - ax
        pos[1, i] = hy - ay
        pos[2, i] = z_plane - 1.0
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    dirs[0, i] = dx * inv
    dirs[1, i] = dy * inv
    dirs[2, i] = dz * inv


@njit(parallel=True, cache=True)
def launch_par(u, v, h0x, h0y, l00, l01, l10, l11, point, ax, ay, px, py, pz, z_plane,
               pos, dirs):
    """Start rays for unit-disc samples (u, v) through h0 + L·(u, v) on ``z_plane``:
    collimated along (ax, ay, 1) from 1 mm in front of the plane, or from the point
    (px, py, pz)."""
    for i in prange(u.shape[0]):
        _launch_one(i, u, v, h0x, h0y, l00, l01, l10, l11, point, ax, ay, px, py, pz,
                    z_plane, pos, dirs)


@njit(cache=True)
def launch_ser(u, v, h0x, h0y, l00, l01, l10, l11, point, ax, ay, px, py, pz, z_plane,
               pos, dirs):
    for i in range(u.shape[0]):
        _launch_one(i, u, v, h0x, h0y, l00, l01, l10, l11, point, ax, ay, px, py, pz,
                    z_plane, pos, dirs)


@njit(parallel=True, cache=True)
def centroid_sums(pos, status, w, use_w, wscale, nt):
    """(Σw, Σw x, Σw y, Σw z, count) over alive rays."""
    n = pos.shape[1]
    part = np.zeros((nt, 5))
    chunk = (n + nt - 1) // nt
    for t in prange(nt):
        lo = t * chunk
        hi = min(n, lo + chunk)
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        a3 = 0.0
        c = 0.0
        for i in range(lo, hi):
            if status[i] != 0:
                continue
            wi = wscale * (w[i] if use_w else 1.0)
            a0 += wi
            a1 += wi * pos[0, i]
            a2 += wi * pos[1, i]
            a3 += wi * pos[2, i]
            c += 1.0
        part[t, 0] = a0
        part[t, 1] = a1
        part[t, 2] = a2
        part[t, 3] = a3
        part[t, 4] = c
    return part.sum(axis=0)


@njit(parallel=True, cache=True)
def spread_stats(pos, status, w, use_w, wscale, origin, e1, e2, base, stride, nt):
    """Per parity p: Σw (out[p]), Σw r² (out[2+p]); out[4] = max |tangent coordinate| (mm)."""
    n = pos.shape[1]
    part = np.zeros((nt, 5))
    chunk = (n + nt - 1) // nt
    for t in prange(nt):
        lo = t * chunk
        hi = min(n, lo + chunk)
        for i in range(lo, hi):
            if status[i] != 0:
                continue
            rx = pos[0, i] - origin[0]
            ry = pos[1, i] - origin[1]
            rz = pos[2, i] - origin[2]
            a = rx * e1[0] + ry * e1[1] + rz * e1[2]
            b = rx * e2[0] + ry * e2[1] + rz * e2[2]
            wi = wscale * (w[i] if use_w else 1.0)
            p = (base + stride * i) & 1
            part[t, p] += wi
            part[t, 2 + p] += wi * (a * a + b * b)
            m = max(abs(a), abs(b))
            if m > part[t, 4]:
                part[t, 4] = m
    out = np.zeros(5)
    for t in range(nt):
        for k in range(4):
            out[k] += part[t, k]
        out[4] = max(out[4], part[t, 4])
    return out


@njit(cache=True, inline="always")
def _deposit(grid, p, fx, fy, s, wi, cic):
    if cic:
        ix = int(math.floor(fx))
        iy = int(math.floor(fy))
        tx = fx - ix
        ty = fy - iy
        for jy in range(2):
            yy = iy + jy
            if yy < 0 or yy >= s:
                continue
            wy = ty if jy == 1 else 1.0 - ty
            for jx in range(2):
                xx = ix + jx
                if xx < 0 or xx >= s:
                    continue
                wx = tx if jx == 1 else 1.0 - tx
                grid[p, yy, xx] += wi * wx * wy
    else:
        ix = int(math.floor(fx + 0.5))
        iy = int(math.floor(fy + 0.5))
        if ix >= 0 and ix < s and iy >= 0 and iy < s:
            grid[p, iy, ix] += wi


@njit(parallel=True, cache=True)
def histogram(pos, status, w, use_w, wscale, origin, e1, e2, base, stride, inv_bin, half,
              cic, nt, out):
    """Add alive rays to ``out`` (2, S, S), S = 2·half + 1, pixel pitch 1/inv_bin mm, pixel
    (half, half) centred on ``origin``; plane = sample parity. ``cic``: bilinear deposit."""
    n = pos.shape[1]
    s = 2 * half + 1
    priv = np.zeros((nt, 2, s, s))
    chunk = (n + nt - 1) // nt
    for t in prange(nt):
        lo = t * chunk
        hi = min(n, lo + chunk)
        g = priv[t]
        for i in range(lo, hi):
            if status[i] != 0:
                continue
            rx = pos[0, i] - origin[0]
            ry = pos[1, i] - origin[1]
            rz = pos[2, i] - origin[2]
            fx = (rx * e1[0] + ry * e1[1] + rz * e1[2]) * inv_bin + half
            fy = (rx * e2[0] + ry * e2[1] + rz * e2[2]) * inv_bin + half
            wi = wscale * (w[i] if use_w else 1.0)
            _deposit(g, (base + stride * i) & 1, fx, fy, s, wi, cic)
    for t in range(nt):
        out += priv[t]


@njit(cache=True)
def histogram_ser(pos, status, w, use_w, wscale, origin, e1, e2, base, stride, inv_bin, half,
                  cic, out):
    """Serial :func:`histogram` for small ray counts (the correction search)."""
    n = pos.shape[1]
    s = 2 * half + 1
    for i in range(n):
        if status[i] != 0:
            continue
        rx = pos[0, i] - origin[0]
        ry = pos[1, i] - origin[1]
        rz = pos[2, i] - origin[2]
        fx = (rx * e1[0] + ry * e1[1] + rz * e1[2]) * inv_bin + half
        fy = (rx * e2[0] + ry * e2[1] + rz * e2[2]) * inv_bin + half
        wi = wscale * (w[i] if use_w else 1.0)
        _deposit(out, (base + stride * i) & 1, fx, fy, s, wi, cic)


@njit(parallel=True, cache=True)
def radial_hist(pos, status, w, use_w, wscale, origin, e1, e2, base, stride, lo_r, hi_r, nb,
                nt, out, below):
    """Radial histogram of tangent-plane radius in [lo_r, hi_r) with ``nb`` bins, added to
    ``out`` (3, nb): row 0 all rays, rows 1, 2 the even / odd halves; ``below`` (3,) gets the
    weight under lo_r (r ≥ hi_r is dropped)."""
    n = pos.shape[1]
    priv = np.zeros((nt, 3, nb))
    pbel = np.zeros((nt, 3))
    chunk = (n + nt - 1) // nt
    scale = nb / (hi_r - lo_r)
    for t in prange(nt):
        lo = t * chunk
        hi = min(n, lo + chunk)
        for i in range(lo, hi):
            if status[i] != 0:
                continue
            rx = pos[0, i] - origin[0]
            ry = pos[1, i] - origin[1]
            rz = pos[2, i] - origin[2]
            a = rx * e1[0] + ry * e1[1] + rz * e1[2]
            b = rx * e2[0] + ry * e2[1] + rz * e2[2]
            r = math.sqrt(a * a + b * b)
            wi = wscale * (w[i] if use_w else 1.0)
            p = 1 + ((base + stride * i) & 1)
            if r < lo_r:
                pbel[t, 0] += wi
                pbel[t, p] += wi
            elif r < hi_r:
                k = int((r - lo_r) * scale)
                if k >= nb:
                    k = nb - 1
                priv[t, 0, k] += wi
                priv[t, p, k] += wi
    for t in range(nt):
        out += priv[t]
        below += pbel[t]
