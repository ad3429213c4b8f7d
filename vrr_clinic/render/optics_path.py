"""The camera's optics: a sequential system packed for the render kernels, both directions.

The render stage traces rays *backward*, from the film or retina out into the scene, and
light from point emitters *forward*. The system (a core
:class:`~vrr_clinic.optics.system.SequentialSystem` ending with its film / retina) is read
through its public attributes only (interfaces, surfaces, media) and packed into a compact
table per direction, in trace order: a ray going backward meets surface i from the medium
after it and leaves into the medium before it, so the reversed table holds the surfaces in
reverse order with n_before / n_after swapped and ideal-lens powers negated (a thin lens
deflects by -P h forward, so by +P h backward). This is the reversed system the camera
needs; the core's own kernel stays the independent forward reference.

Supported here: planes, spheres and conics (analytic intersection: the nearest root on the
sheet through the vertex), ideal sphero-cylindrical thin lenses (spectacles / contact lenses),
decentred surfaces, homogeneous media, and any other core surface (biconic, Zernike, B-spline:
a measured cornea) *tabulated*: its sag and gradient minus a base sphere (the vertex mean
curvature) are sampled on a 0.02 mm grid through the public ``sag_gradient`` protocol and
interpolated bilinearly; the hit is found by Newton iteration from the base-sphere hit.
Gradient-index media (Liou-Brennan lens) are integrated with RK4 on the ray equation
d/dt (r, T) = (T, n grad n) (T = n dr/ds, dt = ds/n) at the medium's step, the crossing with
the next surface found by bisection of the last step. Tilts raise a one-line UserError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import UserError

ALIVE = 0
MISSED = 1
VIGNETTED = 2
TIR = 3
FAILED = 4

# table columns
T_KIND = 0      # 0 plane, 1 conic, 2 ideal thin lens
T_Z = 1
T_DX = 2
T_DY = 3
T_C = 4
T_KK = 5        # 1 + conic constant
T_SD2 = 6       # semi-diameter squared
T_PASS = 7      # 1 = aperture only (stop / iris)
T_MU = 8        # n_current / n_next in the trace direction
T_PXX = 9       # ideal lens power matrix (1/mm), sign for the trace direction
T_PXY = 10
T_PYY = 11
T_GOFF = 12     # tabulated surfaces: offset of the residual-sag grid in G
T_GB = 13       # 13..22: gradient-index medium *before* the surface in trace direction
T_GA = 23       # 23..32: gradient-index medium *after* it
#   each block: flag, a0..a4 (axial polynomial in z - z0, dispersion shift in a0), b2, b4,
#   z0 (global z where the medium starts), step (mm)
NCOL = 33

#: grid spacing (mm) of tabulated sags (residual from the base sphere, bilinear)
TAB_STEP_MM = 0.02


@njit(cache=True, inline="always")
def conic_hit(c, kk, px, py, pz, dx, dy, dz):
    """Nearest t >= 0 to the vertex sheet of c(x^2 + y^2 + kk z^2) - 2z = 0 (local frame,
    kk = 1 + Q); -1 if there is none. Stable quadratic: roots C/q and q/A."""
    if c == 0.0:
        if dz == 0.0:
            return -1.0
        t = -pz / dz
        return t if t >= -1e-9 else -1.0
    a = c * (dx * dx + dy * dy + kk * dz * dz)
    b = c * (px * dx + py * dy + kk * pz * dz) - dz
    cc = c * (px * px + py * py + kk * pz * pz) - 2.0 * pz
    disc = b * b - a * cc
    if disc < 0.0:
        return -1.0
    sq = math.sqrt(disc)
    q = -(b + sq) if b >= 0.0 else -(b - sq)
    best = -1.0
    if q != 0.0:
        t1 = cc / q
        if t1 >= -1e-9 and 1.0 - c * kk * (pz + t1 * dz) >= -1e-9:
            best = t1
    if a != 0.0:
        t2 = q / a
        if t2 >= -1e-9 and 1.0 - c * kk * (pz + t2 * dz) >= -1e-9:
            if best < 0.0 or t2 < best:
                best = t2
    return best


@njit(cache=True, inline="always")
def _tab_eval(G, off, c0, x, y):
    """Tabulated sag and gradient at (x, y): base sphere c0 + bilinear residual grid."""
    x0 = G[off]
    h = G[off + 1]
    n = int(G[off + 2])
    gx_ = (x - x0) / h
    gy_ = (y - x0) / h
    if gx_ < 0.0 or gy_ < 0.0 or gx_ > n - 1 or gy_ > n - 1:
        return 0.0, 0.0, 0.0, False
    r2 = x * x + y * y
    arg = 1.0 - c0 * c0 * r2
    if arg <= 0.0:
        return 0.0, 0.0, 0.0, False
    sq = math.sqrt(arg)
    z = c0 * r2 / (1.0 + sq)
    dzx = c0 * x / sq
    dzy = c0 * y / sq
    i = min(int(gx_), n - 2)
    j = min(int(gy_), n - 2)
    fx = gx_ - i
    fy = gy_ - j
    w00 = (1 - fx) * (1 - fy)
    w10 = fx * (1 - fy)
    w01 = (1 - fx) * fy
    w11 = fx * fy
    nn = n * n
    b = off + 3 + j * n + i
    zr = w00 * G[b] + w10 * G[b + 1] + w01 * G[b + n] + w11 * G[b + n + 1]
    if not math.isfinite(zr):
        return 0.0, 0.0, 0.0, False
    z += zr
    b += nn
    dzx += w00 * G[b] + w10 * G[b + 1] + w01 * G[b + n] + w11 * G[b + n + 1]
    b += nn
    dzy += w00 * G[b] + w10 * G[b + 1] + w01 * G[b + n] + w11 * G[b + n + 1]
    return z, dzx, dzy, True


@njit(cache=True)
def tab_hit(G, off, c0, ox, oy, lz, dx, dy, dz):
    """Newton intersection with a tabulated sag, started at the base-sphere hit.
    Returns (t, dz/dx, dz/dy); t < 0 if there is no hit inside the grid."""
    t = conic_hit(c0, 1.0, ox, oy, lz, dx, dy, dz)
    if t < 0.0:
        t = 0.0 if dz == 0.0 else -lz / dz
    for _ in range(30):
        z, gx, gy, ok = _tab_eval(G, off, c0, ox + t * dx, oy + t * dy)
        if not ok:
            return -1.0, 0.0, 0.0
        f = lz + t * dz - z
        fp = dz - gx * dx - gy * dy
        if fp == 0.0:
            return -1.0, 0.0, 0.0
        step = f / fp
        t -= step
        if abs(step) < 1e-12:
            z, gx, gy, ok = _tab_eval(G, off, c0, ox + t * dx, oy + t * dy)
            if not ok or t < -1e-9:
                return -1.0, 0.0, 0.0
            return t, gx, gy
    return -1.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _grin_n(T, col, x, y, z):
    """Index and gradient of the GRIN block at ``col`` at a global point."""
    zeta = z - T[col + 8]
    a0 = T[col + 1]
    a1 = T[col + 2]
    a2 = T[col + 3]
    a3 = T[col + 4]
    a4 = T[col + 5]
    b2 = T[col + 6]
    b4 = T[col + 7]
    r2 = x * x + y * y
    n = a0 + zeta * (a1 + zeta * (a2 + zeta * (a3 + zeta * a4))) + b2 * r2 + b4 * r2 * r2
    gr = 2.0 * b2 + 4.0 * b4 * r2
    return n, gr * x, gr * y, a1 + zeta * (2.0 * a2 + zeta * (3.0 * a3 + zeta * 4.0 * a4))


@njit(cache=True, inline="always")
def _grin_rk4(T, col, x, y, z, tx, ty, tz, h):
    """One RK4 step of dr/dt = T, dT/dt = n grad n."""
    n, gx, gy, gz = _grin_n(T, col, x, y, z)
    k1x, k1y, k1z = tx, ty, tz
    l1x, l1y, l1z = n * gx, n * gy, n * gz
    n, gx, gy, gz = _grin_n(T, col, x + 0.5 * h * k1x, y + 0.5 * h * k1y, z + 0.5 * h * k1z)
    k2x, k2y, k2z = tx + 0.5 * h * l1x, ty + 0.5 * h * l1y, tz + 0.5 * h * l1z
    l2x, l2y, l2z = n * gx, n * gy, n * gz
    n, gx, gy, gz = _grin_n(T, col, x + 0.5 * h * k2x, y + 0.5 * h * k2y, z + 0.5 * h * k2z)
    k3x, k3y, k3z = tx + 0.5 * h * l2x, ty + 0.5 * h * l2y, tz + 0.5 * h * l2z
    l3x, l3y, l3z = n * gx, n * gy, n * gz
    n, gx, gy, gz = _grin_n(T, col, x + h * k3x, y + h * k3y, z + h * k3z)
    k4x, k4y, k4z = tx + h * l3x, ty + h * l3y, tz + h * l3z
    l4x, l4y, l4z = n * gx, n * gy, n * gz
    h6 = h / 6.0
    return (x + h6 * (k1x + 2 * k2x + 2 * k3x + k4x), y + h6 * (k1y + 2 * k2y + 2 * k3y + k4y),
            z + h6 * (k1z + 2 * k2z + 2 * k3z + k4z), tx + h6 * (l1x + 2 * l2x + 2 * l3x + l4x),
            ty + h6 * (l1y + 2 * l2y + 2 * l3y + l4y), tz + h6 * (l1z + 2 * l2z + 2 * l3z + l4z))


@njit(cache=True, inline="always")
def _surf_f(T, G, s, x, y, z):
    """Signed distance-like function z_local - sag(x_local, y_local) of row ``s``; ok flag."""
    ox = x - T[s, T_DX]
    oy = y - T[s, T_DY]
    lz = z - T[s, T_Z]
    kind = T[s, T_KIND]
    if kind == 3.0:
        zs, _, _, ok = _tab_eval(G, int(T[s, T_GOFF]), T[s, T_C], ox, oy)
        return lz - zs, ok
    c = T[s, T_C]
    if c == 0.0:
        return lz, True
    r2 = ox * ox + oy * oy
    arg = 1.0 - T[s, T_KK] * c * c * r2
    if arg < 0.0:
        return 0.0, False
    return lz - c * r2 / (1.0 + math.sqrt(arg)), True


@njit(cache=True)
def grin_to_surface(T, G, s, px, py, pz, dx, dy, dz):
    """Integrate a ray through the GRIN medium before row ``s`` up to surface ``s``.
    Returns (x, y, z, dx, dy, dz, n_at_hit, ok)."""
    col = T_GB
    n0, _, _, _ = _grin_n(T[s], col, px, py, pz)
    tx, ty, tz = n0 * dx, n0 * dy, n0 * dz
    f0, ok0 = _surf_f(T, G, s, px, py, pz)
    if not ok0:
        return px, py, pz, dx, dy, dz, n0, False
    sgn0 = f0 > 0.0
    h = T[s, col + 9] / n0
    for _ in range(200000):
        x1, y1, z1, u1, v1, w1 = _grin_rk4(T[s], col, px, py, pz, tx, ty, tz, h)
        f1, ok1 = _surf_f(T, G, s, x1, y1, z1)
        if ok1 and ((f1 > 0.0) != sgn0 or f1 == 0.0):
            lo = 0.0
            hi = h
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                xm, ym, zm, _, _, _ = _grin_rk4(T[s], col, px, py, pz, tx, ty, tz, mid)
                fm, okm = _surf_f(T, G, s, xm, ym, zm)
                if okm and (fm > 0.0) == sgn0 and fm != 0.0:
                    lo = mid
                else:
                    hi = mid
            x1, y1, z1, u1, v1, w1 = _grin_rk4(T[s], col, px, py, pz, tx, ty, tz, hi)
            nn = math.sqrt(u1 * u1 + v1 * v1 + w1 * w1)
            n1, _, _, _ = _grin_n(T[s], col, x1, y1, z1)
            return x1, y1, z1, u1 / nn, v1 / nn, w1 / nn, n1, True
        if abs(z1 - pz) == 0.0 and abs(x1 - px) == 0.0:
            break
        px, py, pz, tx, ty, tz = x1, y1, z1, u1, v1, w1
        if abs(pz - T[s, T_Z]) > 1e3:
            break
    return px, py, pz, dx, dy, dz, n0, False


@njit(cache=True)
def grin_row(T, G, s, px, py, pz, dx, dy, dz):
    """Propagate to surface ``s`` through its GRIN medium (if any), test the aperture and
    refract. Returns (px, py, pz, dx, dy, dz, status)."""
    if T[s, T_GB] != 0.0:
        px, py, pz, dx, dy, dz, n1, ok = grin_to_surface(T, G, s, px, py, pz, dx, dy, dz)
        if not ok:
            return px, py, pz, dx, dy, dz, MISSED
    else:
        ox = px - T[s, T_DX]
        oy = py - T[s, T_DY]
        lz = pz - T[s, T_Z]
        if T[s, T_KIND] == 3.0:
            t, _, _ = tab_hit(G, int(T[s, T_GOFF]), T[s, T_C], ox, oy, lz, dx, dy, dz)
        else:
            t = conic_hit(T[s, T_C], T[s, T_KK], ox, oy, lz, dx, dy, dz)
        if t < 0.0:
            return px, py, pz, dx, dy, dz, MISSED
        px += t * dx
        py += t * dy
        pz += t * dz
        n1 = T[s, T_GB + 1]    # constant medium before: its index
    ox = px - T[s, T_DX]
    oy = py - T[s, T_DY]
    lz = pz - T[s, T_Z]
    if ox * ox + oy * oy > T[s, T_SD2]:
        return px, py, pz, dx, dy, dz, VIGNETTED
    if T[s, T_PASS] != 0.0:
        return px, py, pz, dx, dy, dz, ALIVE
    if T[s, T_GA] != 0.0:
        n2, _, _, _ = _grin_n(T[s], T_GA, px, py, pz)
    else:
        n2 = T[s, T_GA + 1]
    if T[s, T_KIND] == 3.0:
        _, gx, gy, okt = _tab_eval(G, int(T[s, T_GOFF]), T[s, T_C], ox, oy)
        if not okt:
            return px, py, pz, dx, dy, dz, MISSED
        inv = 1.0 / math.sqrt(gx * gx + gy * gy + 1.0)
        nx, ny, nz = -gx * inv, -gy * inv, inv
    elif T[s, T_C] == 0.0:
        nx, ny, nz = 0.0, 0.0, 1.0
    else:
        c = T[s, T_C]
        nx = c * ox
        ny = c * oy
        nz = c * T[s, T_KK] * lz - 1.0
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        nx *= inv
        ny *= inv
        nz *= inv
    cosi = dx * nx + dy * ny + dz * nz
    if cosi < 0.0:
        nx, ny, nz, cosi = -nx, -ny, -nz, -cosi
    mu = n1 / n2
    kq = 1.0 - mu * mu * (1.0 - cosi * cosi)
    if kq < 0.0:
        return px, py, pz, dx, dy, dz, TIR
    a2 = math.sqrt(kq) - mu * cosi
    ex = mu * dx + a2 * nx
    ey = mu * dy + a2 * ny
    ez = mu * dz + a2 * nz
    inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
    return px, py, pz, ex * inv, ey * inv, ez * inv, ALIVE


@njit(cache=True)
def trace_table(T, G, px, py, pz, dx, dy, dz):
    """Trace one ray through the rows of ``T`` in order. Returns the final position,
    direction and status (a stopped ray keeps the state it had where it stopped)."""
    for s in range(T.shape[0]):
        if T[s, T_GB] != 0.0 or T[s, T_GA] != 0.0:
            px, py, pz, dx, dy, dz, stg = grin_row(T, G, s, px, py, pz, dx, dy, dz)
            if stg != ALIVE:
                return px, py, pz, dx, dy, dz, stg
            continue
        ox = px - T[s, T_DX]
        oy = py - T[s, T_DY]
        lz = pz - T[s, T_Z]
        c = T[s, T_C]
        kk = T[s, T_KK]
        tab = T[s, T_KIND] == 3.0
        tgx = 0.0
        tgy = 0.0
        if tab:
            t, tgx, tgy = tab_hit(G, int(T[s, T_GOFF]), c, ox, oy, lz, dx, dy, dz)
        else:
            t = conic_hit(c, kk, ox, oy, lz, dx, dy, dz)
        if t < 0.0:
            return px, py, pz, dx, dy, dz, MISSED
        ox += t * dx
        oy += t * dy
        lz += t * dz
        px = ox + T[s, T_DX]
        py = oy + T[s, T_DY]
        pz = lz + T[s, T_Z]
        if ox * ox + oy * oy > T[s, T_SD2]:
            return px, py, pz, dx, dy, dz, VIGNETTED
        if T[s, T_PASS] != 0.0:
            continue
        if T[s, T_KIND] == 2.0:
            if dz == 0.0:
                return px, py, pz, dx, dy, dz, MISSED
            u = dx / dz - (T[s, T_PXX] * ox + T[s, T_PXY] * oy)
            v = dy / dz - (T[s, T_PXY] * ox + T[s, T_PYY] * oy)
            sz = 1.0 if dz > 0.0 else -1.0
            inv = 1.0 / math.sqrt(u * u + v * v + 1.0)
            dx = sz * u * inv
            dy = sz * v * inv
            dz = sz * inv
            continue
        if tab:
            inv = 1.0 / math.sqrt(tgx * tgx + tgy * tgy + 1.0)
            nx = -tgx * inv
            ny = -tgy * inv
            nz = inv
        elif c == 0.0:
            nx = 0.0
            ny = 0.0
            nz = 1.0
        else:
            nx = c * ox
            ny = c * oy
            nz = c * kk * lz - 1.0
            inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
            nx *= inv
            ny *= inv
            nz *= inv
        cosi = dx * nx + dy * ny + dz * nz
        if cosi < 0.0:
            nx = -nx
            ny = -ny
            nz = -nz
            cosi = -cosi
        mu = T[s, T_MU]
        kq = 1.0 - mu * mu * (1.0 - cosi * cosi)
        if kq < 0.0:
            return px, py, pz, dx, dy, dz, TIR
        a2 = math.sqrt(kq) - mu * cosi
        dx = mu * dx + a2 * nx
        dy = mu * dy + a2 * ny
        dz = mu * dz + a2 * nz
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        dx *= inv
        dy *= inv
        dz *= inv
    return px, py, pz, dx, dy, dz, ALIVE


@njit(cache=True, inline="always")
def image_sag(c, kk, x, y):
    """Sag of the image surface (conic) at (x, y) and its unit normal facing the lens."""
    if c == 0.0:
        return 0.0, 0.0, 0.0, -1.0
    r2 = x * x + y * y
    arg = 1.0 - kk * c * c * r2
    if arg < 0.0:
        arg = 0.0
    z = c * r2 / (1.0 + math.sqrt(arg))
    nx = c * x
    ny = c * y
    nz = c * kk * z - 1.0
    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    return z, nx * inv, ny * inv, nz * inv


@dataclass
class OpticsPath:
    """Backward and forward tables of a system plus its image surface (film / retina)."""

    back: np.ndarray            # (S, NCOL) film -> scene
    fwd: np.ndarray             # (S, NCOL) scene -> film
    grid: np.ndarray            # tabulated residual sags (flat float64)
    image_z_mm: float
    image_curvature: float      # 1/mm (0 = flat film)
    image_kk: float             # 1 + conic of the image surface
    image_sd_mm: float
    n_image: float
    n_object: float
    rear_z_mm: float
    rear_sd_mm: float
    front_z_mm: float
    front_sd_mm: float
    symmetric: bool
    wavelength_nm: float
    n_surfaces: int


def _tabulate(surface, sd_mm: float, name: str):
    """Residual sag / gradient of ``surface`` minus its base sphere on a square grid."""
    cm = np.asarray(surface.curvature_matrix(), dtype=np.float64)
    c0 = 0.5 * float(cm[0, 0] + cm[1, 1])
    half = sd_mm * 1.02 + 2 * TAB_STEP_MM
    if c0 != 0.0 and half >= 1.0 / abs(c0):
        c0 = 0.0
    n = int(math.ceil(2 * half / TAB_STEP_MM)) + 1
    if n > 4001:
        raise UserError(f"surface {name or '?'} is too large to tabulate (semi-diameter "
                        f"{sd_mm:g} mm)")
    x = -half + TAB_STEP_MM * np.arange(n)
    X, Y = np.meshgrid(x, x)              # row j = y, column i = x
    z, gx, gy = surface.sag_gradient(X, Y)
    r2 = X * X + Y * Y
    sq = np.sqrt(np.clip(1.0 - c0 * c0 * r2, 1e-300, None))
    zs = c0 * r2 / (1.0 + sq)
    bad = ~(np.isfinite(z) & np.isfinite(gx) & np.isfinite(gy))
    if bad[r2 <= (2.0 * TAB_STEP_MM) ** 2].any():
        raise UserError(f"surface {name or '?'} is undefined at its vertex")
    # outside its domain of definition (e.g. a B-spline cornea's patch) rays are MISSED
    # cells touching an undefined node are outside the surface's domain (NaN: a miss)
    z = np.where(bad, np.nan, z - zs)
    gx = np.where(bad, np.nan, gx - c0 * X / sq)
    gy = np.where(bad, np.nan, gy - c0 * Y / sq)
    grid = np.concatenate([[float(x[0]), TAB_STEP_MM, float(n)], z.ravel(), gx.ravel(),
                           gy.ravel()])
    return c0, grid


def _surface_row(itf, z: float, wl: float, grids: list, tabulate: bool = False):
    from ..optics import surfaces as SF

    s = itf.surface
    if tuple(getattr(itf, "tilt_deg", (0.0, 0.0))) != (0.0, 0.0):
        raise UserError(f"surface {itf.name or '?'}: tilted surfaces are not supported by the "
                        "retina tracer yet")
    row = np.zeros(NCOL)
    row[T_Z] = z
    row[T_DX], row[T_DY] = (float(v) for v in itf.decenter_mm)
    sd = float(itf.semi_diameter_mm)
    row[T_SD2] = sd * sd if math.isfinite(sd) else 1e300
    row[T_KK] = 1.0
    if isinstance(s, SF.IdealLens):
        row[T_KIND] = 2.0
        p = s.power_matrix_per_mm()
        row[T_PXX], row[T_PXY], row[T_PYY] = p[0, 0], p[0, 1], p[1, 1]
    elif isinstance(s, SF.Conic):
        r = s.radius_mm
        c = 0.0 if (r is None or r == 0 or math.isinf(r)) else 1.0 / float(r)
        row[T_KIND] = 1.0 if c != 0.0 else 0.0
        row[T_C] = c
        row[T_KK] = 1.0 + float(s.conic)
    elif isinstance(s, SF.Plane):
        row[T_KIND] = 0.0
    else:
        row[T_KIND] = 3.0
    if tabulate and row[T_KIND] in (0.0, 1.0) and not isinstance(s, SF.Plane):
        row[T_KIND] = 3.0
    if row[T_KIND] == 3.0:
        c0, grid = _tabulate(s, sd if math.isfinite(sd) else 8.0, itf.name)
        row[T_C] = c0
        row[T_KK] = 1.0
        row[T_GOFF] = sum(g.size for g in grids)
        grids.append(grid)
    if itf.interaction == "pass":
        row[T_PASS] = 1.0
    elif itf.interaction != "refract":
        raise UserError(f"surface {itf.name or '?'}: interaction {itf.interaction!r} is not "
                        "supported by the retina tracer")
    return row


def _media_block(row: np.ndarray, col: int, media: list, m: int, zv: np.ndarray, wl: float,
                 n: np.ndarray) -> None:
    """Fill a medium block of a table row: constant index, or the GRIN polynomial."""
    med = media[m]
    g = getattr(med, "grin", None)
    row[col:col + 10] = 0.0
    row[col + 1] = n[m]
    if g is None:
        return
    a = list(g.a) + [0.0] * (5 - len(g.a))
    if len(g.a) > 5:
        raise UserError("GRIN axial polynomial is limited to degree 4")
    row[col] = 1.0
    row[col + 1:col + 6] = a
    row[col + 1] += g.shift(wl)
    row[col + 6] = g.b2
    row[col + 7] = g.b4
    row[col + 8] = float(zv[m - 1]) if m > 0 else float(zv[0])
    step = float(g.step_mm)
    if not (step > 0 and math.isfinite(step)):
        raise UserError("GRIN integration step must be positive")
    row[col + 9] = step


def optics_path(system, wavelength_nm: float, tabulate: bool = False) -> OpticsPath:
    """Pack a system ending with its ``image`` surface (film or retina) for the kernels."""
    from ..optics import surfaces as SF

    ifs = system.interfaces
    if ifs[-1].interaction != "image":
        raise UserError("the camera system must end with its film or retina (an image surface)")
    wl = float(wavelength_nm)
    media = system.media()
    n = np.array([m.index(wl) for m in media], dtype=np.float64)
    zv = np.asarray(system.vertex_z_mm, dtype=np.float64)
    ns = len(ifs) - 1
    grids: list = []
    rows = [_surface_row(ifs[i], float(zv[i]), wl, grids, tabulate) for i in range(ns)]
    grid = np.ascontiguousarray(np.concatenate(grids) if grids else np.zeros(1),
                                dtype=np.float64)
    fwd = np.array(rows).reshape(ns, NCOL)
    back = fwd[::-1].copy()
    for j in range(ns):
        i = ns - 1 - j
        fwd[i, T_MU] = n[i] / n[i + 1]
        back[j, T_MU] = n[i + 1] / n[i]
    back[:, T_PXX:T_PYY + 1] *= -1.0
    # media blocks (index of constant media; GRIN parameters)
    for i in range(ns):
        j = ns - 1 - i
        _media_block(fwd[i], T_GB, media, i, zv, wl, n)
        _media_block(fwd[i], T_GA, media, i + 1, zv, wl, n)
        _media_block(back[j], T_GB, media, i + 1, zv, wl, n)
        _media_block(back[j], T_GA, media, i, zv, wl, n)
    img = ifs[-1]
    if tuple(getattr(img, "tilt_deg", (0.0, 0.0))) != (0.0, 0.0) or tuple(img.decenter_mm) != (
            0.0, 0.0):
        raise UserError("the film / retina must be centred and untilted")
    if isinstance(img.surface, SF.Conic) and img.surface.radius_mm not in (0, None) and \
            math.isfinite(img.surface.radius_mm):
        c_img, kk_img = 1.0 / img.surface.radius_mm, 1.0 + img.surface.conic
    elif isinstance(img.surface, (SF.Plane, SF.Conic)):
        c_img, kk_img = 0.0, 1.0
    else:
        raise UserError("the film / retina must be a plane, sphere or conic")
    symmetric = bool(np.all(fwd[:, T_KIND] != 3.0)
                     and np.all(fwd[:, T_DX] == 0) and np.all(fwd[:, T_DY] == 0)
                     and np.all(fwd[:, T_PXY] == 0) and np.all(fwd[:, T_PXX] == fwd[:, T_PYY]))

    def sd(i):
        v = float(ifs[i].semi_diameter_mm)
        return v if math.isfinite(v) else 30.0

    return OpticsPath(
        back=np.ascontiguousarray(back), fwd=np.ascontiguousarray(fwd), grid=grid,
        image_z_mm=float(zv[-1]), image_curvature=float(c_img), image_kk=float(kk_img),
        image_sd_mm=float(img.semi_diameter_mm), n_image=float(n[-1]), n_object=float(n[0]),
        rear_z_mm=float(zv[ns - 1]), rear_sd_mm=sd(ns - 1), front_z_mm=float(zv[0]),
        front_sd_mm=sd(0), symmetric=symmetric, wavelength_nm=wl, n_surfaces=ns)


@njit(cache=True)
def trace_table_batch(T, G, px, py, pz, dx, dy, dz, st):
    """Struct-of-arrays version of :func:`trace_table`: surfaces outer, rays inner (the
    independent iterations overlap in the CPU pipeline). Only rays with ``st == ALIVE`` are
    advanced; arrays are updated in place."""
    m = px.shape[0]
    for s in range(T.shape[0]):
        zs = T[s, T_Z]
        cdx = T[s, T_DX]
        cdy = T[s, T_DY]
        c = T[s, T_C]
        kk = T[s, T_KK]
        sd2 = T[s, T_SD2]
        is_pass = T[s, T_PASS] != 0.0
        is_ideal = T[s, T_KIND] == 2.0
        mu = T[s, T_MU]
        pxx = T[s, T_PXX]
        pxy = T[s, T_PXY]
        pyy = T[s, T_PYY]
        is_tab = T[s, T_KIND] == 3.0
        goff = int(T[s, T_GOFF])
        if T[s, T_GB] != 0.0 or T[s, T_GA] != 0.0:
            for i in range(m):
                if st[i] != ALIVE:
                    continue
                r = grin_row(T, G, s, px[i], py[i], pz[i], dx[i], dy[i], dz[i])
                px[i], py[i], pz[i], dx[i], dy[i], dz[i], st[i] = r
            continue
        for i in range(m):
            if st[i] != ALIVE:
                continue
            ox = px[i] - cdx
            oy = py[i] - cdy
            lz = pz[i] - zs
            ddx = dx[i]
            ddy = dy[i]
            ddz = dz[i]
            tgx = 0.0
            tgy = 0.0
            if is_tab:
                t, tgx, tgy = tab_hit(G, goff, c, ox, oy, lz, ddx, ddy, ddz)
            else:
                t = conic_hit(c, kk, ox, oy, lz, ddx, ddy, ddz)
            if t < 0.0:
                st[i] = MISSED
                continue
            ox += t * ddx
            oy += t * ddy
            lz += t * ddz
            px[i] = ox + cdx
            py[i] = oy + cdy
            pz[i] = lz + zs
            if ox * ox + oy * oy > sd2:
                st[i] = VIGNETTED
                continue
            if is_pass:
                continue
            if is_ideal:
                if ddz == 0.0:
                    st[i] = MISSED
                    continue
                u = ddx / ddz - (pxx * ox + pxy * oy)
                v = ddy / ddz - (pxy * ox + pyy * oy)
                sz = 1.0 if ddz > 0.0 else -1.0
                inv = 1.0 / math.sqrt(u * u + v * v + 1.0)
                dx[i] = sz * u * inv
                dy[i] = sz * v * inv
                dz[i] = sz * inv
                continue
            if is_tab:
                inv = 1.0 / math.sqrt(tgx * tgx + tgy * tgy + 1.0)
                nx = -tgx * inv
                ny = -tgy * inv
                nz = inv
            elif c == 0.0:
                nx = 0.0
                ny = 0.0
                nz = 1.0
            else:
                nx = c * ox
                ny = c * oy
                nz = c * kk * lz - 1.0
                inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
                nx *= inv
                ny *= inv
                nz *= inv
            cosi = ddx * nx + ddy * ny + ddz * nz
            if cosi < 0.0:
                nx = -nx
                ny = -ny
                nz = -nz
                cosi = -cosi
            kq = 1.0 - mu * mu * (1.0 - cosi * cosi)
            if kq < 0.0:
                st[i] = TIR
                continue
            a2 = math.sqrt(kq) - mu * cosi
            # vector Snell keeps |d| = 1 exactly (|n| = |d| = 1): no renormalisation needed
            dx[i] = mu * ddx + a2 * nx
            dy[i] = mu * ddy + a2 * ny
            dz[i] = mu * ddz + a2 * nz
