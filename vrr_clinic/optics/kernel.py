"""The sequential trace kernel: one numba function for every optical system in vrr-clinic.

Surfaces are packed into flat arrays (see :mod:`vrr_clinic.optics.surfaces` for the layout):
``kinds`` (S,) int64, ``params`` (S, NPARAM) float64, ``aux`` (flat float64, per-surface data
such as Zernike monomials or B-spline coefficients). Media between surfaces are ``n_med``
(S+1,) indices at the trace wavelength (entry 0 is object space, entry i+1 follows surface i)
and ``grin`` (S+1, NGRIN) gradient-index descriptors (flag 0 = homogeneous).

Every ray carries a status; nothing leaves as NaN with status ALIVE.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# ----------------------------------------------------------------------------- status codes
ALIVE = 0
MISSED = 1
VIGNETTED = 2
TIR = 3
FAILED = 4

# ----------------------------------------------------------------------------- surface kinds
K_PLANE = 0
K_CONIC = 1
K_BICONIC = 2
K_COMPOSITE = 3
K_BSPLINE = 4
K_IDEAL = 5

# interactions
I_REFRACT = 0
I_REFLECT = 1
I_PASS = 2
I_IMAGE = 3

# ----------------------------------------------------------------------------- param layout
P_C = 0  # curvature (1/mm) of the conic, or c_x of a biconic (meridian at the axis)
P_K = 1  # conic constant, or k_x of a biconic
P_CY = 2  # biconic c_y
P_KY = 3  # biconic k_y
P_COS = 4  # cos(axis) of a biconic
P_SIN = 5  # sin(axis)
P_SD = 6  # semi-diameter (mm); inf = none
P_INTER = 7  # interaction code
P_Z = 8  # global z of the vertex (mm)
P_DX = 9  # decentre x (mm)
P_DY = 10  # decentre y (mm)
P_TILT = 11  # 1.0 if the rotation matrix below is used
P_R = 12  # 12..20: rotation matrix (global -> local), row-major
P_AUX = 21  # offset into aux
P_NAUX = 22  # number of aux entries
P_BASE = 23  # base kind of a composite sag: 1 conic, 2 biconic
P_PXX = 24  # ideal lens power matrix (1/mm)
P_PXY = 25
P_PYY = 26
P_ZR = 27  # Zernike normalisation radius (mm)
P_FLIP = 28  # 1.0: sag and gradient negated (the surface seen from behind, reversed traces)
NPARAM = 32

# grin layout: flag, a0..a4 (z polynomial), b2, b4 (r^2, r^4), z_start, step_mm
G_FLAG = 0
G_A0 = 1
G_B2 = 6
G_B4 = 7
G_Z0 = 8
G_STEP = 9
NGRIN = 10

NEWTON_TOL_MM = 1e-13
GRIN_TOL_MM = 1e-12
MAX_GRIN_STEPS = 200000


# ============================================================================ sag functions
@njit(cache=True, inline="always", error_model="numpy")
def _conic_sag_grad(c, k, x, y):
    """Sag and gradient of a conic; ok=False outside its domain (sqrt of a negative)."""
    r2 = x * x + y * y
    arg = 1.0 - (1.0 + k) * c * c * r2
    if arg < 0.0:
        return 0.0, 0.0, 0.0, False
    s = math.sqrt(arg)
    z = c * r2 / (1.0 + s)
    if s == 0.0:
        return z, 0.0, 0.0, False  # vertical tangent: gradient infinite
    g = c / s
    return z, g * x, g * y, True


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


@njit(cache=True, inline="always", error_model="numpy")
def _bspline_weights(t):
    """Uniform cubic B-spline weights and derivatives (w.r.t. t) on one cell."""
    it = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    w0 = it * it * it / 6.0
    w1 = (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0
    w2 = (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0
    w3 = t3 / 6.0
    d0 = -0.5 * it * it
    d1 = 1.5 * t2 - 2.0 * t
    d2 = -1.5 * t2 + t + 0.5
    d3 = 0.5 * t2
    return w0, w1, w2, w3, d0, d1, d2, d3


#: public, numba-callable name (the topography stage's fitting kernels use the same basis)
bspline_weights = _bspline_weights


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
    ax0, ax1, ax2, ax3, bx0, bx1, bx2, bx3 = _bspline_weights(tx)
    ay0, ay1, ay2, ay3, by0, by1, by2, by3 = _bspline_weights(ty)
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
        return _conic_sag_grad(prm[si, P_C], prm[si, P_K], x, y)
    if kind == K_BICONIC:
        return _biconic_sag_grad(
            prm[si, P_C], prm[si, P_K], prm[si, P_CY], prm[si, P_KY], prm[si, P_COS], prm[si, P_SIN], x, y
        )
    off = int(prm[si, P_AUX])
    if kind == K_COMPOSITE:
        if prm[si, P_BASE] == 2.0:
            z, gx, gy, ok = _biconic_sag_grad(
                prm[si, P_C], prm[si, P_K], prm[si, P_CY], prm[si, P_KY], prm[si, P_COS], prm[si, P_SIN], x, y
            )
        else:
            z, gx, gy, ok = _conic_sag_grad(prm[si, P_C], prm[si, P_K], x, y)
        if not ok:
            return z, gx, gy, False
        ez, egx, egy = _composite_extra(aux, off, prm[si, P_ZR], x, y)
        return z + ez, gx + egx, gy + egy, True
    if kind == K_BSPLINE:
        z, gx, gy, ok = _conic_sag_grad(prm[si, P_C], prm[si, P_K], x, y)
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
    fhi = fa
    for _ in range(40):
        for sgn in (1.0, -1.0):
            tb = t0 + sgn * delta
            fb, _, okb = _f(kind, prm, si, aux, px, py, pz, dx, dy, dz, tb)
            if okb and fb * fa <= 0.0:
                if sgn > 0:
                    lo, hi, flo, fhi = t0, tb, fa, fb
                else:
                    lo, hi, flo, fhi = tb, t0, fb, fa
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
            hi, fhi = mid, fm
        if hi - lo < NEWTON_TOL_MM * (1.0 + abs(mid)):
            break
    return 0.5 * (lo + hi), True


@njit(cache=True, error_model="numpy")
def intersect(kind, prm, si, aux, px, py, pz, dx, dy, dz):
    """(t, ok) to the surface of ``kind`` in its local frame."""
    if kind == K_PLANE or kind == K_IDEAL:
        if dz == 0.0:
            return 0.0, False
        return -pz / dz, True
    if kind == K_CONIC:
        return conic_intersect(prm[si, P_C], prm[si, P_K], px, py, pz, dx, dy, dz)
    return general_intersect(kind, prm, si, aux, px, py, pz, dx, dy, dz)


# ============================================================================ GRIN media
@njit(cache=True, inline="always", error_model="numpy")
def _grin_n_grad(g, gi, x, y, z):
    zl = z - g[gi, G_Z0]
    r2 = x * x + y * y
    n = g[gi, 1] + zl * (g[gi, 2] + zl * (g[gi, 3] + zl * (g[gi, 4] + zl * g[gi, 5]))) + g[gi, G_B2] * r2 + g[gi, G_B4] * r2 * r2
    dndz = g[gi, 2] + zl * (2.0 * g[gi, 3] + zl * (3.0 * g[gi, 4] + zl * 4.0 * g[gi, 5]))
    dr = 2.0 * g[gi, G_B2] + 4.0 * g[gi, G_B4] * r2
    return n, dr * x, dr * y, dndz


@njit(cache=True, inline="always", error_model="numpy")
def grin_index(g, gi, x, y, z):
    """Refractive index of GRIN medium row ``gi`` of the packed table ``g`` at (x, y, z) (mm):
    a polynomial in z - z0 plus r^2 and r^4 terms."""
    n, _, _, _ = _grin_n_grad(g, gi, x, y, z)
    return n


@njit(cache=True, inline="always", error_model="numpy")
def _grin_D(g, gi, x, y, z):
    n, gx, gy, gz = _grin_n_grad(g, gi, x, y, z)
    return n * gx, n * gy, n * gz, n


@njit(cache=True, error_model="numpy")
def _grin_step(g, gi, x, y, z, tx, ty, tz, h):
    """One Sharma–Kumar–Ghatak RK step of d²R/dt² = n∇n (dt = ds/n, T = n dR/ds).

    Returns the new state and the optical path of the step (Simpson on n² dt).
    """
    ax, ay, az, n0 = _grin_D(g, gi, x, y, z)
    ax *= h
    ay *= h
    az *= h
    bx, by, bz, nm = _grin_D(
        g, gi, x + 0.5 * h * tx + 0.125 * h * ax, y + 0.5 * h * ty + 0.125 * h * ay,
        z + 0.5 * h * tz + 0.125 * h * az,
    )
    bx *= h
    by *= h
    bz *= h
    cx, cy, cz, n1 = _grin_D(g, gi, x + h * tx + 0.5 * h * bx, y + h * ty + 0.5 * h * by,
                             z + h * tz + 0.5 * h * bz)
    cx *= h
    cy *= h
    cz *= h
    nx_ = x + h * (tx + (ax + 2.0 * bx) / 6.0)
    ny_ = y + h * (ty + (ay + 2.0 * by) / 6.0)
    nz_ = z + h * (tz + (az + 2.0 * bz) / 6.0)
    ntx = tx + (ax + 4.0 * bx + cx) / 6.0
    nty = ty + (ay + 4.0 * by + cy) / 6.0
    ntz = tz + (az + 4.0 * bz + cz) / 6.0
    n_end = grin_index(g, gi, nx_, ny_, nz_)
    opl = h / 6.0 * (n0 * n0 + 4.0 * nm * nm + n_end * n_end)
    return nx_, ny_, nz_, ntx, nty, ntz, opl


@njit(cache=True, inline="always", error_model="numpy")
def _to_local(prm, si, x, y, z):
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
def _dir_local(prm, si, x, y, z):
    if prm[si, P_TILT] != 0.0:
        r = P_R
        return (
            prm[si, r] * x + prm[si, r + 1] * y + prm[si, r + 2] * z,
            prm[si, r + 3] * x + prm[si, r + 4] * y + prm[si, r + 5] * z,
            prm[si, r + 6] * x + prm[si, r + 7] * y + prm[si, r + 8] * z,
        )
    return x, y, z


@njit(cache=True, inline="always", error_model="numpy")
def _dir_global(prm, si, x, y, z):
    if prm[si, P_TILT] != 0.0:
        r = P_R
        return (
            prm[si, r] * x + prm[si, r + 3] * y + prm[si, r + 6] * z,
            prm[si, r + 1] * x + prm[si, r + 4] * y + prm[si, r + 7] * z,
            prm[si, r + 2] * x + prm[si, r + 5] * y + prm[si, r + 8] * z,
        )
    return x, y, z


@njit(cache=True, inline="always", error_model="numpy")
def _pos_global(prm, si, x, y, z):
    gx, gy, gz = _dir_global(prm, si, x, y, z)
    return gx + prm[si, P_DX], gy + prm[si, P_DY], gz + prm[si, P_Z]


@njit(cache=True, error_model="numpy")
def _surface_f(kind, prm, si, aux, x, y, z):
    """Signed distance-like function: local z minus sag (negative before the surface)."""
    lx, ly, lz = _to_local(prm, si, x, y, z)
    s, _, _, ok = sag_grad(kind, prm, si, aux, lx, ly)
    return lz - s, ok


@njit(cache=True, error_model="numpy")
def grin_propagate(g, gi, kind, prm, si, aux, x, y, z, dx, dy, dz):
    """Integrate a ray through a GRIN medium until it meets the next surface.

    Returns (x, y, z, dx, dy, dz, opl, status) in the global frame; the crossing is refined
    by bisection on the last step's length to 1e-12 mm.
    """
    h = g[gi, G_STEP]
    n = grin_index(g, gi, x, y, z)
    tx = n * dx
    ty = n * dy
    tz = n * dz
    opl = 0.0
    f0, ok = _surface_f(kind, prm, si, aux, x, y, z)
    if not ok:
        return x, y, z, dx, dy, dz, opl, MISSED
    sgn0 = 1.0 if f0 > 0.0 else -1.0
    for _ in range(MAX_GRIN_STEPS):
        nx_, ny_, nz_, ntx, nty, ntz, dopl = _grin_step(g, gi, x, y, z, tx, ty, tz, h)
        f1, ok1 = _surface_f(kind, prm, si, aux, nx_, ny_, nz_)
        if ok1 and f1 * sgn0 <= 0.0:
            lo = 0.0
            hi = h
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                mx, my, mz, _, _, _, _ = _grin_step(g, gi, x, y, z, tx, ty, tz, mid)
                fm, okm = _surface_f(kind, prm, si, aux, mx, my, mz)
                if okm and fm * sgn0 > 0.0:
                    lo = mid
                else:
                    hi = mid
                if (hi - lo) * n < GRIN_TOL_MM:
                    break
            x, y, z, tx, ty, tz, dopl = _grin_step(g, gi, x, y, z, tx, ty, tz, hi)
            opl += dopl
            tn = math.sqrt(tx * tx + ty * ty + tz * tz)
            return x, y, z, tx / tn, ty / tn, tz / tn, opl, ALIVE
        if not ok1 and abs(nz_ - prm[si, P_Z]) > 1e3:
            break
        x, y, z, tx, ty, tz = nx_, ny_, nz_, ntx, nty, ntz
        opl += dopl
    tn = math.sqrt(tx * tx + ty * ty + tz * tz)
    return x, y, z, tx / tn, ty / tn, tz / tn, opl, FAILED


# ============================================================================ interactions
@njit(cache=True, inline="always", error_model="numpy")
def _conic_normal(c, kk, hx, hy, hz):
    """Unit normal of a conic at a hit point from the implicit-surface gradient (no second
    square root; valid up to the rim); oriented toward +z near the vertex. kk = 1 + Q."""
    nxv = -c * hx
    nyv = -c * hy
    nzv = 1.0 - c * kk * hz
    inv = 1.0 / math.sqrt(nxv * nxv + nyv * nyv + nzv * nzv)
    return nxv * inv, nyv * inv, nzv * inv


@njit(cache=True, inline="always", error_model="numpy")
def _redirect(ux, uy, uz, nxv, nyv, nzv, mu, reflect):
    """New unit direction after a mirror (``reflect``) or vector Snell with μ = n1/n2.

    Returns (dx, dy, dz, tir); on total internal reflection the input direction comes back
    with ``tir`` True."""
    cosi = ux * nxv + uy * nyv + uz * nzv
    if reflect:
        ndx = ux - 2.0 * cosi * nxv
        ndy = uy - 2.0 * cosi * nyv
        ndz = uz - 2.0 * cosi * nzv
    else:
        if cosi < 0.0:
            nxv, nyv, nzv, cosi = -nxv, -nyv, -nzv, -cosi
        kk = 1.0 - mu * mu * (1.0 - cosi * cosi)
        if kk < 0.0:
            return ux, uy, uz, True
        a = math.sqrt(kk) - mu * cosi
        ndx = mu * ux + a * nxv
        ndy = mu * uy + a * nyv
        ndz = mu * uz + a * nzv
    nn = math.sqrt(ndx * ndx + ndy * ndy + ndz * ndz)
    return ndx / nn, ndy / nn, ndz / nn, False


@njit(cache=True, inline="always", error_model="numpy")
def _ideal_deflect(ux, uy, uz, hx, hy, pxx, pxy, pyy):
    """Perfect thin sphero-cylindrical lens: (u', v') = (u, v) − P (x, y) in direction-tangent
    space; returns the new unit direction and the paraxial phase term ½ hᵀPh (mm)."""
    u = ux / uz - (pxx * hx + pxy * hy)
    v = uy / uz - (pxy * hx + pyy * hy)
    sz = 1.0 if uz > 0.0 else -1.0
    nn = math.sqrt(u * u + v * v + 1.0)
    return (sz * u / nn, sz * v / nn, sz / nn,
            0.5 * (pxx * hx * hx + 2.0 * pxy * hx * hy + pyy * hy * hy))


# ============================================================================ the trace
@njit(cache=True, error_model="numpy")
def _trace_one(kinds, params, aux, n_med, grin, start, stop, px, py, pz, dx, dy, dz, opl,
               rec, ray):
    """Trace one ray through surfaces [start, stop). Returns the new state and status."""
    status = ALIVE
    prm = params
    g = grin
    for s in range(start, stop):
        si = s
        gi = s
        kind = kinds[s]
        if g[gi, G_FLAG] != 0.0:
            gx_, gy_, gz_, gdx, gdy, gdz, gopl, st = grin_propagate(
                g, gi, kind, prm, si, aux, px, py, pz, dx, dy, dz
            )
            opl += gopl
            px, py, pz, dx, dy, dz = gx_, gy_, gz_, gdx, gdy, gdz
            if st != ALIVE:
                status = st
                break
            n1 = grin_index(g, gi, px, py, pz)
            hx, hy, hz = _to_local(prm, si, px, py, pz)
            ldx, ldy, ldz = _dir_local(prm, si, dx, dy, dz)
        else:
            n1 = n_med[s]
            lx, ly, lz = _to_local(prm, si, px, py, pz)
            ldx, ldy, ldz = _dir_local(prm, si, dx, dy, dz)
            t, ok = intersect(kind, prm, si, aux, lx, ly, lz, ldx, ldy, ldz)
            if not ok or not math.isfinite(t):
                status = MISSED
                break
            hx = lx + t * ldx
            hy = ly + t * ldy
            hz = lz + t * ldz
            opl += n1 * t
            px, py, pz = _pos_global(prm, si, hx, hy, hz)
        if rec.shape[0] > 0:
            rec[s, 0, ray] = px
            rec[s, 1, ray] = py
            rec[s, 2, ray] = pz
        if hx * hx + hy * hy > prm[si, P_SD] * prm[si, P_SD]:
            status = VIGNETTED
            break
        inter = prm[si, P_INTER]
        if inter == I_IMAGE:
            break
        if inter == I_PASS:
            continue
        if g[s + 1, G_FLAG] != 0.0:
            n2 = grin_index(g, s + 1, px, py, pz)
        else:
            n2 = n_med[s + 1]
        if kind == K_IDEAL:
            # perfect thin sphero-cylindrical lens: deflection in direction-tangent space
            if ldz == 0.0:
                status = MISSED
                break
            ndx, ndy, ndz, phase = _ideal_deflect(ldx, ldy, ldz, hx, hy, prm[si, P_PXX],
                                                  prm[si, P_PXY], prm[si, P_PYY])
            opl -= n1 * phase
        else:
            if kind == K_CONIC:
                nxv, nyv, nzv = _conic_normal(prm[si, P_C], 1.0 + prm[si, P_K], hx, hy, hz)
            elif kind == K_PLANE:
                nxv = 0.0
                nyv = 0.0
                nzv = 1.0
            else:
                _, gxs, gys, okn = sag_grad(kind, prm, si, aux, hx, hy)
                if not okn:
                    status = MISSED
                    break
                inv = 1.0 / math.sqrt(gxs * gxs + gys * gys + 1.0)
                nxv = -gxs * inv
                nyv = -gys * inv
                nzv = inv
            ndx, ndy, ndz, tir = _redirect(ldx, ldy, ldz, nxv, nyv, nzv, n1 / n2,
                                           inter == I_REFLECT)
            if tir:
                status = TIR
                break
        dx, dy, dz = _dir_global(prm, si, ndx, ndy, ndz)
    return px, py, pz, dx, dy, dz, opl, status


@njit(cache=True, error_model="numpy")
def _trace_index(i, kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status, rec):
    """Trace ray ``i`` of (pos, dirs) in place; a non-finite result becomes ``FAILED``."""
    if status[i] != ALIVE:
        return
    px, py, pz, dx, dy, dz, o, st = _trace_one(
        kinds, params, aux, n_med, grin, start, stop,
        pos[0, i], pos[1, i], pos[2, i], dirs[0, i], dirs[1, i], dirs[2, i], opl[i], rec, i,
    )
    ok = (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)
          and math.isfinite(dx) and math.isfinite(dy) and math.isfinite(dz))
    if st == ALIVE and not ok:
        st = FAILED
    if ok:
        pos[0, i] = px
        pos[1, i] = py
        pos[2, i] = pz
        dirs[0, i] = dx
        dirs[1, i] = dy
        dirs[2, i] = dz
        opl[i] = o
    status[i] = st


#: public name of the per-ray in-place trace of ray ``i`` of (3, N) buffers (numba-callable;
#: skips rays that are not ALIVE, flags a non-finite result ``FAILED``)
trace_index = _trace_index


@njit(parallel=True, cache=True, error_model="numpy")
def _trace_parallel(kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status, rec):
    for i in prange(pos.shape[1]):
        _trace_index(i, kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status,
                     rec)


@njit(cache=True, error_model="numpy")
def _trace_serial(kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status, rec):
    for i in range(pos.shape[1]):
        _trace_index(i, kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status,
                     rec)


#: below this many rays the serial kernel wins: waking the thread pool costs more than it
#: saves (and far more on a loaded machine)
PARALLEL_MIN_RAYS = 32768


BLOCK = 2048


@njit(cache=True, error_model="numpy")
def _conic_lanes(c, kk, z0, ox, oy, sd2, inter, n1, mu, px, py, pz, ux_, uy_, uz_, opl, status):
    """One untilted conic (c = 0: a plane) for every ray of equal-length 1-D views.

    Branch-free over the rays so LLVM vectorises the loop (AVX2/AVX-512 lanes): every
    lane computes the intersection, normal and Snell's law, and selects decide what is
    stored. The arithmetic is that of :func:`conic_intersect`, :func:`_conic_normal` and
    :func:`_redirect` operation for operation, so the results are bit-identical to the
    per-ray path. The views must be contiguous 1-D slices (a ``range(lo, hi)`` loop over
    2-D arrays defeats the vectoriser: numba's negative-index wraparound hides the bounds).
    """
    refl = inter == I_REFLECT
    bend = inter == I_REFRACT or inter == I_REFLECT
    ckk = c * kk
    for i in range(px.shape[0]):
        alive = status[i] == ALIVE
        lx = px[i] - ox
        ly = py[i] - oy
        lz = pz[i] - z0
        ux = ux_[i]
        uy = uy_[i]
        uz = uz_[i]
        # stable quadratic c(x²+y²+(1+k)z²) − 2z = 0 along the ray
        a = c * (ux * ux + uy * uy + kk * uz * uz)
        b = c * (lx * ux + ly * uy + kk * lz * uz) - uz
        cc = c * (lx * lx + ly * ly + kk * lz * lz) - 2.0 * lz
        disc = b * b - a * cc
        sq = math.sqrt(max(disc, 0.0))
        q = -(b + math.copysign(sq, b))
        t1 = cc / q
        t2 = q / a
        v1 = (q != 0.0) & (not (1.0 - ckk * (lz + t1 * uz) < -1e-9))
        v2 = (a != 0.0) & (not (1.0 - ckk * (lz + t2 * uz) < -1e-9))
        tlo = min(t1, t2)
        thi = max(t1, t2)
        t = (tlo if tlo >= -1e-9 else thi) if (v1 & v2) else (t1 if v1 else t2)
        ok = (not (disc < 0.0)) & (v1 | v2) & math.isfinite(t)
        hit = alive & ok
        hx = lx + t * ux
        hy = ly + t * uy
        hz = lz + t * uz
        vig = hx * hx + hy * hy > sd2
        # unit normal from the implicit gradient, then mirror or vector Snell
        nxv = -c * hx
        nyv = -c * hy
        nzv = 1.0 - ckk * hz
        inv = 1.0 / math.sqrt(nxv * nxv + nyv * nyv + nzv * nzv)
        nxv = nxv * inv
        nyv = nyv * inv
        nzv = nzv * inv
        cosi = ux * nxv + uy * nyv + uz * nzv
        tir = False
        if refl:
            ndx = ux - 2.0 * cosi * nxv
            ndy = uy - 2.0 * cosi * nyv
            ndz = uz - 2.0 * cosi * nzv
        else:
            neg = cosi < 0.0
            nxv = -nxv if neg else nxv
            nyv = -nyv if neg else nyv
            nzv = -nzv if neg else nzv
            cosi = -cosi if neg else cosi
            kq = 1.0 - mu * mu * (1.0 - cosi * cosi)
            tir = kq < 0.0
            aa = math.sqrt(max(kq, 0.0)) - mu * cosi
            ndx = mu * ux + aa * nxv
            ndy = mu * uy + aa * nyv
            ndz = mu * uz + aa * nzv
        nn = math.sqrt(ndx * ndx + ndy * ndy + ndz * ndz)
        turn = hit & (not vig) & bend & (not tir)
        px[i] = hx + ox if hit else px[i]
        py[i] = hy + oy if hit else py[i]
        pz[i] = hz + z0 if hit else pz[i]
        opl[i] = opl[i] + n1 * t if hit else opl[i]
        ux_[i] = ndx / nn if turn else ux
        uy_[i] = ndy / nn if turn else uy
        uz_[i] = ndz / nn if turn else uz
        new = MISSED if not ok else (VIGNETTED if vig else (TIR if (bend & tir) else ALIVE))
        status[i] = new if alive else status[i]


@njit(cache=True, error_model="numpy")
def _ideal_lanes(z0, ox, oy, sd2, n1, pxx, pxy, pyy, px, py, pz, ux_, uy_, uz_, opl, status):
    """A perfect thin sphero-cylindrical lens in the plane z = z0 (see :func:`_ideal_deflect`)
    for every ray of equal-length 1-D views; per-ray semantics of :func:`_trace_one`."""
    for i in range(px.shape[0]):
        if status[i] != ALIVE:
            continue
        lx = px[i] - ox
        ly = py[i] - oy
        lz = pz[i] - z0
        ux = ux_[i]
        uy = uy_[i]
        uz = uz_[i]
        if uz == 0.0:
            status[i] = MISSED
            continue
        t = -lz / uz
        if not math.isfinite(t):
            status[i] = MISSED
            continue
        hx = lx + t * ux
        hy = ly + t * uy
        px[i] = hx + ox
        py[i] = hy + oy
        pz[i] = lz + t * uz + z0
        opl[i] += n1 * t
        if hx * hx + hy * hy > sd2:
            status[i] = VIGNETTED
            continue
        ndx, ndy, ndz, phase = _ideal_deflect(ux, uy, uz, hx, hy, pxx, pxy, pyy)
        ux_[i] = ndx
        uy_[i] = ndy
        uz_[i] = ndz
        opl[i] -= n1 * phase


@njit(cache=True, error_model="numpy")
def _quadric_block(kinds, params, n_med, start, stop, lo, hi, pos, dirs, opl, status):
    """Surface-outer trace of rays [lo, hi) through untilted conics/planes/ideal lenses in
    homogeneous media: the formulas of :func:`_trace_one` with the per-surface constants
    hoisted out of the ray loop and the ray loop vectorised (:func:`_conic_lanes`);
    bit-identical results. Non-finite survivors become ``FAILED``."""
    px = pos[0, lo:hi]
    py = pos[1, lo:hi]
    pz = pos[2, lo:hi]
    ux = dirs[0, lo:hi]
    uy = dirs[1, lo:hi]
    uz = dirs[2, lo:hi]
    ob = opl[lo:hi]
    sb = status[lo:hi]
    for s in range(start, stop):
        kind = kinds[s]
        inter = params[s, P_INTER]
        sd2 = params[s, P_SD] * params[s, P_SD]
        if kind == K_IDEAL and inter != I_IMAGE and inter != I_PASS:
            _ideal_lanes(params[s, P_Z], params[s, P_DX], params[s, P_DY], sd2, n_med[s],
                         params[s, P_PXX], params[s, P_PXY], params[s, P_PYY],
                         px, py, pz, ux, uy, uz, ob, sb)
        else:
            c = params[s, P_C] if kind == K_CONIC else 0.0
            _conic_lanes(c, 1.0 + params[s, P_K], params[s, P_Z], params[s, P_DX],
                         params[s, P_DY], sd2, inter, n_med[s], n_med[s] / n_med[s + 1],
                         px, py, pz, ux, uy, uz, ob, sb)
        if inter == I_IMAGE:
            break
    for i in range(sb.shape[0]):
        if sb[i] == ALIVE and not (math.isfinite(px[i]) and math.isfinite(py[i])
                                   and math.isfinite(pz[i]) and math.isfinite(ux[i])
                                   and math.isfinite(uy[i]) and math.isfinite(uz[i])):
            sb[i] = FAILED


#: public, numba-callable name of the block kernel (for other stages' numba loops that trace
#: their own chunk buffers, e.g. the render stage): same signature and contract as
#: :func:`_quadric_block`; callers must check :func:`quadric_only` once, from Python.
quadric_block = _quadric_block


@njit(parallel=True, cache=True, error_model="numpy")
def _quadric_parallel(kinds, params, n_med, start, stop, pos, dirs, opl, status):
    n = pos.shape[1]
    for b in prange((n + BLOCK - 1) // BLOCK):
        _quadric_block(kinds, params, n_med, start, stop, b * BLOCK, min(n, (b + 1) * BLOCK),
                       pos, dirs, opl, status)


@njit(cache=True, error_model="numpy")
def _quadric_serial(kinds, params, n_med, start, stop, pos, dirs, opl, status):
    n = pos.shape[1]
    for b in range((n + BLOCK - 1) // BLOCK):
        _quadric_block(kinds, params, n_med, start, stop, b * BLOCK, min(n, (b + 1) * BLOCK),
                       pos, dirs, opl, status)


def _fast_surfaces(kinds, params, grin, start, stop):
    """Per surface of [start, stop): True where the fast path applies (an untilted,
    unflipped conic, plane or ideal lens with homogeneous media on both sides)."""
    sel = slice(start, stop)
    return (np.isin(kinds[sel], (K_CONIC, K_PLANE, K_IDEAL)) & (params[sel, P_TILT] == 0.0)
            & (params[sel, P_FLIP] == 0.0) & (grin[start:stop, G_FLAG] == 0.0)
            & (grin[start + 1:stop + 1, G_FLAG] == 0.0))


def quadric_only(kinds, params, grin, start, stop) -> bool:
    """True when surfaces [start, stop) are untilted conics, planes or ideal lenses in
    homogeneous media (the fast path)."""
    return bool(_fast_surfaces(kinds, params, grin, start, stop).all())


def trace_runs(kinds, params, grin, start, stop):
    """Split surfaces [start, stop) into maximal runs ``(a, b, fast)`` for the two kernels.

    The run list ends at the first image surface (rays stop there). A measured cornea in a
    schematic eye is one general run (the spline surface, per ray) followed by one fast run
    (posterior cornea, iris, lens, retina)."""
    inter = params[start:stop, P_INTER]
    img = np.nonzero(inter == I_IMAGE)[0]
    if img.size:
        stop = start + int(img[0]) + 1
    fast = _fast_surfaces(kinds, params, grin, start, stop)
    runs = []
    a = start
    for j in range(1, stop - start + 1):
        if j == stop - start or fast[j] != fast[j - 1]:
            runs.append((a, start + j, bool(fast[j - 1])))
            a = start + j
    return runs


def trace_kernel(kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status, rec):
    """Trace every ALIVE ray of (pos, dirs) in place through surfaces [start, stop).

    ``pos``, ``dirs``: (3, N) float64; ``opl`` (N,), ``status`` (N,) uint8 are updated.
    ``rec`` is (S, 3, N) to record each surface hit or (0, 3, 0) for none. Parallel over
    rays for large bundles, serial for small ones. Without recording, runs of fast-path
    surfaces (:func:`trace_runs`) go through the vectorised block kernel and the rest
    through the per-ray kernel; the results are the same bit for bit.
    """
    par = pos.shape[1] >= PARALLEL_MIN_RAYS
    if rec.shape[0] == 0 and stop > start:
        for a, b, fast in trace_runs(kinds, params, grin, start, stop):
            if fast:
                fn = _quadric_parallel if par else _quadric_serial
                fn(kinds, params, n_med, a, b, pos, dirs, opl, status)
            else:
                fn = _trace_parallel if par else _trace_serial
                fn(kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, status, rec)
        return
    fn = _trace_parallel if par else _trace_serial
    fn(kinds, params, aux, n_med, grin, start, stop, pos, dirs, opl, status, rec)


@njit(parallel=True, cache=True, error_model="numpy")
def sag_grad_many(kind, prm, si, aux, x, y):
    """Vectorised sag and gradient (NaN where undefined — for maps and tests, not the tracer).

    ``prm`` is a 2-D parameter table and ``si`` the row of the surface.
    """
    n = x.shape[0]
    z = np.empty(n)
    gx = np.empty(n)
    gy = np.empty(n)
    for i in prange(n):
        a, b, c, ok = sag_grad(kind, prm, si, aux, x[i], y[i])
        if ok:
            z[i] = a
            gx[i] = b
            gy[i] = c
        else:
            z[i] = np.nan
            gx[i] = np.nan
            gy[i] = np.nan
    return z, gx, gy


#: Per-ray entry point for other numba kernels (the retina tracer, the Placido renderer):
#: ``trace_ray(kinds, params, aux, n_med, grin, start, stop, px, py, pz, dx, dy, dz, opl,
#: rec, ray_index) -> (px, py, pz, dx, dy, dz, opl, status)`` with the arrays from
#: ``SequentialSystem.pack(wavelength_nm)`` and ``rec = np.zeros((0, 3, 0))``.
trace_ray = _trace_one
