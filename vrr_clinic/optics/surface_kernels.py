"""Numba sag, gradient and ray-surface intersection of every surface kind, and the
surface frames.

Surfaces are rows of the packed arrays of :mod:`vrr_clinic.optics.kernel_layout`: ``kind``,
a parameter row ``prm[si]`` and an ``aux`` vector (Zernike monomials, Gaussian bumps,
B-spline coefficients). Sags are in mm from the vertex in the surface's local frame,
positive toward +z; ``ok`` is False outside a surface's domain. Quadrics intersect
analytically (a numerically stable quadratic), every other shape by safeguarded Newton
iteration from the base conic's hit, falling back to bisection inside a bracket.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bspline import cubic_weights
from .conic import conic_sag_grad
from .kernel_layout import (
    K_BICONIC,
    K_BSPLINE,
    K_COMPOSITE,
    K_CONIC,
    K_IDEAL,
    K_PLANE,
    P_AUX,
    P_BASE,
    P_C,
    P_COS,
    P_CY,
    P_DX,
    P_DY,
    P_FLIP,
    P_K,
    P_KY,
    P_R,
    P_SIN,
    P_TILT,
    P_Z,
    P_ZR,
)

NEWTON_TOL_MM = 1e-13


# ============================================================================ sag functions
@njit(cache=True, inline="always", error_model="numpy")
def _biconic_sag_grad(cx, kx, cy, ky, ca, sa, x, y):
    u = x * ca + y * sa
    v = -x * sa + y * ca
    ax = (1.0 + kx) * cx * cx
    ay = (1.0 + ky) * cy * cy
    arg = 1.0 - ax * u * u - ay * v * v
    if arg < 0.0:
        return 0.0, 0.0, 0.0, False
    s = math.sqrt(arg)
    num = cx * u * u + cy * v * v
    den = 1.0 + s
    z = num / den
    if s == 0.0:
        return z, 0.0, 0.0, False
    dsu = -ax * u / s
    dsv = -ay * v / s
    dzu = (2.0 * cx * u * den - num * dsu) / (den * den)
    dzv = (2.0 * cy * v * den - num * dsv) / (den * den)
    return z, dzu * ca - dzv * sa, dzu * sa + dzv * ca, True


@njit(cache=True, error_model="numpy")
def _bspline_eval(aux, off, x, y):
    """Value and gradient of the B-spline residual; ok=False outside the spline domain."""
    x0 = aux[off]
    y0 = aux[off + 1]
    hx = aux[off + 2]
    hy = aux[off + 3]
    nx = int(aux[off + 4])
    ny = int(aux[off + 5])
    base = off + 6
    fx = (x - x0) / hx
    fy = (y - y0) / hy
    ncx = nx - 3
    ncy = ny - 3
    if fx < 0.0 or fy < 0.0 or fx > ncx or fy > ncy:
        return 0.0, 0.0, 0.0, False
    ix = int(math.floor(fx))
    iy = int(math.floor(fy))
    if ix >= ncx:
        ix = ncx - 1
    if iy >= ncy:
        iy = ncy - 1
    tx = fx - ix
    ty = fy - iy
    ax0, ax1, ax2, ax3, bx0, bx1, bx2, bx3 = cubic_weights(tx)
    ay0, ay1, ay2, ay3, by0, by1, by2, by3 = cubic_weights(ty)
    wx = (ax0, ax1, ax2, ax3)
    dx = (bx0, bx1, bx2, bx3)
    wy = (ay0, ay1, ay2, ay3)
    dy = (by0, by1, by2, by3)
    z = 0.0
    gx = 0.0
    gy = 0.0
    for j in range(4):
        row = base + (iy + j) * nx + ix
        sv = 0.0
        sd = 0.0
        for i in range(4):
            cc = aux[row + i]
            sv += wx[i] * cc
            sd += dx[i] * cc
        z += wy[j] * sv
        gx += wy[j] * sd
        gy += dy[j] * sv
    return z, gx / hx, gy / hy, True


@njit(cache=True, error_model="numpy")
def _composite_extra(aux, off, zr, x, y):
    """Zernike monomials (normalised by zr) plus Gaussian bumps."""
    z = 0.0
    gx = 0.0
    gy = 0.0
    nm = int(aux[off])
    p = off + 1
    if nm > 0:
        xn = x / zr
        yn = y / zr
        for _ in range(nm):
            px = int(aux[p])
            py = int(aux[p + 1])
            cf = aux[p + 2]
            p += 3
            xp = xn**px
            yp = yn**py
            z += cf * xp * yp
            if px > 0:
                gx += cf * px * xn ** (px - 1) * yp / zr
            if py > 0:
                gy += cf * py * xp * yn ** (py - 1) / zr
    nb = int(aux[p])
    p += 1
    for _ in range(nb):
        h = aux[p]
        bx = aux[p + 1]
        by = aux[p + 2]
        inv = aux[p + 3]  # 1 / (2 sigma^2)
        p += 4
        ex = x - bx
        ey = y - by
        e = math.exp(-(ex * ex + ey * ey) * inv)
        z -= h * e
        gx += 2.0 * h * inv * ex * e
        gy += 2.0 * h * inv * ey * e
    return z, gx, gy


@njit(cache=True, error_model="numpy")
def sag_grad(kind, prm, si, aux, x, y):
    """Sag z(x, y) (mm, local frame) and its gradient; ok=False outside the domain."""
    z, gx, gy, ok = _sag_grad_raw(kind, prm, si, aux, x, y)
    if prm[si, P_FLIP] != 0.0:
        return -z, -gx, -gy, ok
    return z, gx, gy, ok


@njit(cache=True, error_model="numpy")
def _sag_grad_raw(kind, prm, si, aux, x, y):
    if kind == K_PLANE or kind == K_IDEAL:
        return 0.0, 0.0, 0.0, True
    if kind == K_CONIC:
        return conic_sag_grad(prm[si, P_C], 1.0 + prm[si, P_K], x, y)
    if kind == K_BICONIC:
        return _biconic_sag_grad(prm[si, P_C], prm[si, P_K], prm[si, P_CY], prm[si, P_KY],
                                 prm[si, P_COS], prm[si, P_SIN], x, y)
    off = int(prm[si, P_AUX])
    if kind == K_COMPOSITE:
        if prm[si, P_BASE] == 2.0:
            z, gx, gy, ok = _biconic_sag_grad(prm[si, P_C], prm[si, P_K], prm[si, P_CY],
                                              prm[si, P_KY], prm[si, P_COS], prm[si, P_SIN],
                                              x, y)
        else:
            z, gx, gy, ok = conic_sag_grad(prm[si, P_C], 1.0 + prm[si, P_K], x, y)
        if not ok:
            return z, gx, gy, False
        ez, egx, egy = _composite_extra(aux, off, prm[si, P_ZR], x, y)
        return z + ez, gx + egx, gy + egy, True
    if kind == K_BSPLINE:
        z, gx, gy, ok = conic_sag_grad(prm[si, P_C], 1.0 + prm[si, P_K], x, y)
        if not ok:
            return z, gx, gy, False
        sz, sgx, sgy, ok2 = _bspline_eval(aux, off, x, y)
        return z + sz, gx + sgx, gy + sgy, ok2
    return 0.0, 0.0, 0.0, False


# ============================================================================ intersections
@njit(cache=True, error_model="numpy")
def conic_intersect(c, k, px, py, pz, dx, dy, dz):
    """Distance t along the ray to a conic's vertex sheet (numerically stable quadratic).

    Solves c(x²+y²+(1+k)z²) − 2z = 0 with q = −(B + sign(B)√(B²−AC)), roots q/A and C/q;
    a root counts only if it lies on the sheet through the vertex (1 − c(1+k)z ≥ 0). Of two
    valid roots the nearest non-negative one is taken. Returns (t, ok).
    """
    if c == 0.0:
        if dz == 0.0:
            return 0.0, False
        return -pz / dz, True
    kk = 1.0 + k
    a = c * (dx * dx + dy * dy + kk * dz * dz)
    b = c * (px * dx + py * dy + kk * pz * dz) - dz
    cc = c * (px * px + py * py + kk * pz * pz) - 2.0 * pz
    disc = b * b - a * cc
    if disc < 0.0:
        return 0.0, False
    sq = math.sqrt(disc)
    q = -(b + math.copysign(sq, b))
    t1 = 0.0
    t2 = 0.0
    v1 = False
    v2 = False
    if q != 0.0:
        t1 = cc / q
        v1 = True
    if a != 0.0:
        t2 = q / a
        v2 = True
    if v1 and 1.0 - c * kk * (pz + t1 * dz) < -1e-9:
        v1 = False
    if v2 and 1.0 - c * kk * (pz + t2 * dz) < -1e-9:
        v2 = False
    if v1 and v2:
        lo = min(t1, t2)
        hi = max(t1, t2)
        if lo >= -1e-9:
            return lo, True
        if hi >= -1e-9:
            return hi, True
        return hi, True
    if v1:
        return t1, True
    if v2:
        return t2, True
    return 0.0, False


@njit(cache=True, error_model="numpy")
def _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, t):
    z, gx, gy, ok = sag_grad(kind, prm, si, aux, px + t * dx, py + t * dy)
    return pz + t * dz - z, dz - gx * dx - gy * dy, ok


@njit(cache=True, error_model="numpy")
def general_intersect(kind, prm, si, aux, px, py, pz, dx, dy, dz):
    """Intersection with a general sag by Newton from the base-conic hit, then bracketing.

    Returns (t, ok). Newton stops when |Δt| < 1e-13 mm; if it fails (leaves the domain,
    stalls or diverges) a bracket is searched outward from the start and bisected.
    """
    if kind == K_BICONIC or (kind == K_COMPOSITE and prm[si, P_BASE] == 2.0):
        cm = 0.5 * (prm[si, P_C] + prm[si, P_CY])
        km = 0.5 * (prm[si, P_K] + prm[si, P_KY])
    else:
        cm = prm[si, P_C]
        km = prm[si, P_K]
    if prm[si, P_FLIP] != 0.0:
        cm = -cm
    t0, ok0 = conic_intersect(cm, km, px, py, pz, dx, dy, dz)
    if not ok0:
        if dz == 0.0:
            return 0.0, False
        t0 = -pz / dz
    t = t0
    for _ in range(60):
        f, fp, ok = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, t)
        if not ok or fp == 0.0 or not math.isfinite(f):
            break
        step = f / fp
        t -= step
        if abs(step) < NEWTON_TOL_MM * (1.0 + abs(t)):
            f2, fp2, ok2 = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, t)
            if ok2 and abs(f2) < 1e-10:
                return t, True
            break
    # fallback: bracket around t0 and bisect
    fa, _, oka = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, t0)
    if not oka:
        return 0.0, False
    if fa == 0.0:
        return t0, True
    delta = 1e-3
    lo = t0
    hi = t0
    found = False
    flo = fa
    for _ in range(40):
        for sgn in (1.0, -1.0):
            tb = t0 + sgn * delta
            fb, _, okb = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, tb)
            if okb and fb * fa <= 0.0:
                if sgn > 0:
                    lo, hi, flo = t0, tb, fa
                else:
                    lo, hi, flo = tb, t0, fb
                found = True
                break
        if found:
            break
        delta *= 2.0
    if not found:
        return 0.0, False
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        fm, _, okm = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, mid)
        if not okm:
            return 0.0, False
        if (fm <= 0.0) == (flo <= 0.0):
            lo, flo = mid, fm
        else:
            hi = mid
        if hi - lo < NEWTON_TOL_MM * (1.0 + abs(mid)):
            break
    return 0.5 * (lo + hi), True


@njit(cache=True, inline="always", error_model="numpy")
def quadric_intersect(kind, prm, si, px, py, pz, dx, dy, dz):
    """(t, ok) to a plane, ideal lens or conic in its local frame (the quadric cases of
    :func:`intersect`, for kernels built without the general sags); any other kind: a miss."""
    if kind == K_PLANE or kind == K_IDEAL:
        if dz == 0.0:
            return 0.0, False
        return -pz / dz, True
    if kind == K_CONIC:
        return conic_intersect(prm[si, P_C], prm[si, P_K], px, py, pz, dx, dy, dz)
    return 0.0, False


@njit(cache=True, error_model="numpy")
def intersect(kind, prm, si, aux, px, py, pz, dx, dy, dz):
    """(t, ok) to the surface of ``kind`` in its local frame."""
    if kind == K_PLANE or kind == K_IDEAL or kind == K_CONIC:
        return quadric_intersect(kind, prm, si, px, py, pz, dx, dy, dz)
    return general_intersect(kind, prm, si, aux, px, py, pz, dx, dy, dz)


# ============================================================================ frames
@njit(cache=True, inline="always", error_model="numpy")
def to_local(prm, si, x, y, z):
    """Global point (mm) -> surface ``si``'s local frame (decentre, then rotation)."""
    lx = x - prm[si, P_DX]
    ly = y - prm[si, P_DY]
    lz = z - prm[si, P_Z]
    if prm[si, P_TILT] != 0.0:
        r = P_R
        return (
            prm[si, r] * lx + prm[si, r + 1] * ly + prm[si, r + 2] * lz,
            prm[si, r + 3] * lx + prm[si, r + 4] * ly + prm[si, r + 5] * lz,
            prm[si, r + 6] * lx + prm[si, r + 7] * ly + prm[si, r + 8] * lz,
        )
    return lx, ly, lz


@njit(cache=True, inline="always", error_model="numpy")
def dir_local(prm, si, x, y, z):
    """Global direction -> surface ``si``'s local frame."""
    if prm[si, P_TILT] != 0.0:
        r = P_R
        return (
            prm[si, r] * x + prm[si, r + 1] * y + prm[si, r + 2] * z,
            prm[si, r + 3] * x + prm[si, r + 4] * y + prm[si, r + 5] * z,
            prm[si, r + 6] * x + prm[si, r + 7] * y + prm[si, r + 8] * z,
        )
    return x, y, z


@njit(cache=True, inline="always", error_model="numpy")
def dir_global(prm, si, x, y, z):
    """Local direction of surface ``si`` -> the global frame."""
    if prm[si, P_TILT] != 0.0:
        r = P_R
        return (
            prm[si, r] * x + prm[si, r + 3] * y + prm[si, r + 6] * z,
            prm[si, r + 1] * x + prm[si, r + 4] * y + prm[si, r + 7] * z,
            prm[si, r + 2] * x + prm[si, r + 5] * y + prm[si, r + 8] * z,
        )
    return x, y, z


@njit(cache=True, inline="always", error_model="numpy")
def pos_global(prm, si, x, y, z):
    """Local point of surface ``si`` -> the global frame (mm)."""
    gx, gy, gz = dir_global(prm, si, x, y, z)
    return gx + prm[si, P_DX], gy + prm[si, P_DY], gz + prm[si, P_Z]


def sag_grad_many(kind, prm, si, aux, x, y):
    """Vectorised sag and gradient (NaN where undefined — for maps and tests, not the tracer).

    ``prm`` is a 2-D parameter table and ``si`` the row of the surface. Planes, ideal lenses
    and conics are evaluated with numpy (the operations of :func:`conic_sag_grad`, the same
    floating-point numbers, and nothing to compile: a camera's lens drawing or a schematic
    eye's sag query never waits for numba); the other kinds by the numba kernel.
    """
    if kind in (K_PLANE, K_IDEAL, K_CONIC):
        return _quadric_sag_grad_np(kind, prm[si], x, y)
    return _sag_grad_many_nb(kind, prm, si, aux, x, y)


def _quadric_sag_grad_np(kind, row, x, y):
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if kind == K_CONIC:
        c = row[P_C]
        kk = 1.0 + row[P_K]
        r2 = x * x + y * y
        arg = 1.0 - kk * c * c * r2
        inside = ~(arg < 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.sqrt(np.where(inside, arg, 0.0))
            z = c * r2 / (1.0 + s)
            g = c / s
            gx = g * x
            gy = g * y
        ok = inside & (s != 0.0)
        z = np.where(ok, z, np.nan)
        gx = np.where(ok, gx, np.nan)
        gy = np.where(ok, gy, np.nan)
    else:
        z = np.zeros_like(x)
        gx = np.zeros_like(x)
        gy = np.zeros_like(x)
    if row[P_FLIP] != 0.0:
        return -z, -gx, -gy
    return z, gx, gy


@njit(cache=True, nogil=True, error_model="numpy")
def _sag_grad_slices(first, nslices, step, kind, prm, si, aux, x, y, z, gx, gy):
    n = x.shape[0]
    chunk = (n + nslices - 1) // nslices
    for t in range(first, nslices, step):
        for i in range(t * chunk, min(n, (t + 1) * chunk)):
            a, b, c, ok = sag_grad(kind, prm, si, aux, x[i], y[i])
            if ok:
                z[i] = a
                gx[i] = b
                gy[i] = c
            else:
                z[i] = np.nan
                gx[i] = np.nan
                gy[i] = np.nan


#: points per slice of :func:`_sag_grad_many_nb`
SAG_SLICE = 4096


def _sag_grad_many_nb(kind, prm, si, aux, x, y):
    """:func:`sag_grad` at every point (x, y) on numba's threads
    (:func:`vrr_clinic.threads.run_chunks`); NaN where undefined."""
    from ..threads import run_chunks

    n = x.shape[0]
    z = np.empty(n)
    gx = np.empty(n)
    gy = np.empty(n)
    nslices = max(1, (n + SAG_SLICE - 1) // SAG_SLICE)
    args = (int(kind), prm, int(si), aux, x, y, z, gx, gy)
    if nslices == 1:
        _sag_grad_slices(0, 1, 1, *args)
    else:
        run_chunks(_sag_grad_slices, nslices, *args)
    return z, gx, gy
