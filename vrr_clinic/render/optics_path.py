"""The camera's optics: a sequential system traced in either direction from numba.

The render stage traces rays *backward*, from the film or retina out into the scene, and
light from point emitters *forward*. Both use one loop here over the core's packed surface
arrays (:meth:`SequentialSystem.pack`), walked in either order: a ray going backward meets
surface i from the medium after it and leaves into the medium before it. Quadrics (plane,
sphere, conic) are intersected analytically here; other shapes (biconic, Zernike, B-spline
corneas) call the core's Newton intersection; an ideal thin lens (spectacles) deflects by
-P h forward and +P h backward. Gradient-index media fall back to the core kernel on a
reversed pack (built here: surfaces and media in reverse order, ideal-lens power negated).

Status codes are the core's (ALIVE, MISSED, VIGNETTED, TIR, FAILED).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import UserError
from ..optics import kernel as K

ALIVE = K.ALIVE
MISSED = K.MISSED
VIGNETTED = K.VIGNETTED
TIR = K.TIR
FAILED = K.FAILED


@njit(cache=True, inline="always")
def _conic_hit(c, k, px, py, pz, dx, dy, dz):
    """Nearest t >= 0 to the vertex sheet of c(x^2+y^2+(1+k)z^2) - 2z = 0 (local frame)."""
    if c == 0.0:
        if dz == 0.0:
            return -1.0
        t = -pz / dz
        return t if t >= -1e-9 else -1.0
    kk = 1.0 + k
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


@njit(cache=True)
def trace_path(kinds, params, aux, n_med, backward, px, py, pz, dx, dy, dz):
    """Trace one ray through the surfaces of a packed system, skipping ``image`` surfaces.

    ``backward``: walk from the last surface to the first (film -> scene), else first to last.
    Returns (px, py, pz, dx, dy, dz, status, n_exit) with the final medium's index.
    """
    ns = kinds.shape[0]
    sgn = -1.0 if backward else 1.0
    n_cur = n_med[ns] if backward else n_med[0]
    for j in range(ns):
        s = ns - 1 - j if backward else j
        prm = params[s]
        inter = prm[K.P_INTER]
        if inter == K.I_IMAGE:
            continue
        kind = kinds[s]
        n_next = n_med[s] if backward else n_med[s + 1]
        # to the surface frame
        lx = px - prm[K.P_DX]
        ly = py - prm[K.P_DY]
        lz = pz - prm[K.P_Z]
        ldx = dx
        ldy = dy
        ldz = dz
        tilt = prm[K.P_TILT] != 0.0
        if tilt:
            r = prm[K.P_R:K.P_R + 9]
            ax = r[0] * lx + r[1] * ly + r[2] * lz
            ay = r[3] * lx + r[4] * ly + r[5] * lz
            az = r[6] * lx + r[7] * ly + r[8] * lz
            lx, ly, lz = ax, ay, az
            ax = r[0] * ldx + r[1] * ldy + r[2] * ldz
            ay = r[3] * ldx + r[4] * ldy + r[5] * ldz
            az = r[6] * ldx + r[7] * ldy + r[8] * ldz
            ldx, ldy, ldz = ax, ay, az
        if kind == K.K_PLANE or kind == K.K_IDEAL or kind == K.K_CONIC:
            c = prm[K.P_C] if kind == K.K_CONIC else 0.0
            t = _conic_hit(c, prm[K.P_K], lx, ly, lz, ldx, ldy, ldz)
            if t < 0.0:
                return px, py, pz, dx, dy, dz, MISSED, n_cur
        else:
            t, ok = K.intersect(kind, prm, aux, lx, ly, lz, ldx, ldy, ldz)
            if not ok or not math.isfinite(t) or t < -1e-9:
                return px, py, pz, dx, dy, dz, MISSED, n_cur
        hx = lx + t * ldx
        hy = ly + t * ldy
        hz = lz + t * ldz
        # global hit position
        if tilt:
            r = prm[K.P_R:K.P_R + 9]
            gx = r[0] * hx + r[3] * hy + r[6] * hz
            gy = r[1] * hx + r[4] * hy + r[7] * hz
            gz = r[2] * hx + r[5] * hy + r[8] * hz
        else:
            gx, gy, gz = hx, hy, hz
        px = gx + prm[K.P_DX]
        py = gy + prm[K.P_DY]
        pz = gz + prm[K.P_Z]
        if hx * hx + hy * hy > prm[K.P_SD] * prm[K.P_SD]:
            return px, py, pz, dx, dy, dz, VIGNETTED, n_cur
        if inter == K.I_PASS:
            continue
        if kind == K.K_IDEAL:
            if ldz == 0.0:
                return px, py, pz, dx, dy, dz, MISSED, n_cur
            u = ldx / ldz - sgn * (prm[K.P_PXX] * hx + prm[K.P_PXY] * hy)
            v = ldy / ldz - sgn * (prm[K.P_PXY] * hx + prm[K.P_PYY] * hy)
            sz = 1.0 if ldz > 0.0 else -1.0
            nn = math.sqrt(u * u + v * v + 1.0)
            ndx, ndy, ndz = sz * u / nn, sz * v / nn, sz / nn
        else:
            if kind == K.K_PLANE:
                nx, ny, nz = 0.0, 0.0, 1.0
            elif kind == K.K_CONIC:
                c = prm[K.P_C]
                nx = c * hx
                ny = c * hy
                nz = c * (1.0 + prm[K.P_K]) * hz - 1.0
                inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
                nx *= -inv
                ny *= -inv
                nz *= -inv
            else:
                _, gxs, gys, okn = K.sag_grad(kind, prm, aux, hx, hy)
                if not okn:
                    return px, py, pz, dx, dy, dz, MISSED, n_cur
                inv = 1.0 / math.sqrt(gxs * gxs + gys * gys + 1.0)
                nx, ny, nz = -gxs * inv, -gys * inv, inv
            cosi = ldx * nx + ldy * ny + ldz * nz
            if inter == K.I_REFLECT:
                ndx = ldx - 2.0 * cosi * nx
                ndy = ldy - 2.0 * cosi * ny
                ndz = ldz - 2.0 * cosi * nz
            else:
                if cosi < 0.0:
                    nx, ny, nz, cosi = -nx, -ny, -nz, -cosi
                mu = n_cur / n_next
                kk = 1.0 - mu * mu * (1.0 - cosi * cosi)
                if kk < 0.0:
                    return px, py, pz, dx, dy, dz, TIR, n_cur
                a = math.sqrt(kk) - mu * cosi
                ndx = mu * ldx + a * nx
                ndy = mu * ldy + a * ny
                ndz = mu * ldz + a * nz
                nn = 1.0 / math.sqrt(ndx * ndx + ndy * ndy + ndz * ndz)
                ndx *= nn
                ndy *= nn
                ndz *= nn
            n_cur = n_next
        if tilt:
            r = prm[K.P_R:K.P_R + 9]
            dx = r[0] * ndx + r[3] * ndy + r[6] * ndz
            dy = r[1] * ndx + r[4] * ndy + r[7] * ndz
            dz = r[2] * ndx + r[5] * ndy + r[8] * ndz
        else:
            dx, dy, dz = ndx, ndy, ndz
    return px, py, pz, dx, dy, dz, ALIVE, n_cur


@njit(cache=True)
def trace_path_core(kinds, params, aux, n_med, grin, px, py, pz, dx, dy, dz):
    """Backward trace through a *reversed* pack with the core kernel (GRIN media)."""
    rec = np.zeros((0, 3, 0))
    ns = kinds.shape[0]
    px, py, pz, dx, dy, dz, _, st = K._trace_one(kinds, params, aux, n_med, grin, 0, ns,
                                                  px, py, pz, dx, dy, dz, 0.0, rec, 0)
    return px, py, pz, dx, dy, dz, st, n_med[ns]


@dataclass
class OpticsPath:
    """A packed system for the render kernels, with its image surface (film / retina)."""

    kinds: np.ndarray
    params: np.ndarray
    aux: np.ndarray
    n_med: np.ndarray
    grin: np.ndarray
    rev: tuple            # reversed pack for the core fallback (GRIN)
    use_core: bool
    image_index: int
    image_z_mm: float
    image_curvature: float      # 1/mm of the image surface (0 = flat film)
    image_conic: float
    n_image: float
    n_object: float
    rear_index: int              # last surface before the image that limits rays
    rear_z_mm: float
    rear_sd_mm: float
    front_z_mm: float
    front_sd_mm: float
    symmetric: bool
    wavelength_nm: float

    @property
    def backward_arrays(self):
        if self.use_core:
            k, p, a, n, g = self.rev
            return k, p, a, n, g, 1
        return self.kinds, self.params, self.aux, self.n_med, self.grin, 0


def _reversed_pack(kinds, params, aux, n_med, grin, image_index):
    """Surfaces [0, image_index) reversed, media reversed, ideal-lens powers negated."""
    idx = np.arange(image_index)[::-1]
    k = np.ascontiguousarray(kinds[idx])
    p = np.ascontiguousarray(params[idx].copy())
    ideal = k == K.K_IDEAL
    p[ideal, K.P_PXX:K.P_PYY + 1] *= -1.0
    n = np.ascontiguousarray(n_med[: image_index + 1][::-1])
    g = np.ascontiguousarray(grin[: image_index + 1][::-1])
    return k, p, aux, n, g


def optics_path(system, wavelength_nm: float) -> OpticsPath:
    """Pack a :class:`~vrr_clinic.optics.system.SequentialSystem` that ends with its
    ``image`` surface (film or retina) for the render kernels."""
    ifs = system.interfaces
    if ifs[-1].interaction != "image":
        raise UserError("the camera system must end with its film or retina (an image surface)")
    kinds, params, aux, n_med, grin = system.pack(float(wavelength_nm))
    ns = len(ifs)
    img = ns - 1
    surf = ifs[img].surface
    kind_img = kinds[img]
    if kind_img not in (K.K_PLANE, K.K_CONIC) or params[img, K.P_TILT] != 0.0 or (
            params[img, K.P_DX] != 0.0 or params[img, K.P_DY] != 0.0):
        raise UserError("the film / retina must be a centred plane, sphere or conic")
    c_img = float(params[img, K.P_C]) if kind_img == K.K_CONIC else 0.0
    use_core = bool(np.any(grin[:, K.G_FLAG] != 0.0))
    rev = _reversed_pack(kinds, params, aux, n_med, grin, img)
    # rear limiting element: the last refracting (or stop) surface before the image
    rear = img - 1
    front = 0
    symmetric = True
    for i in range(img):
        prm = params[i]
        if prm[K.P_TILT] != 0.0 or prm[K.P_DX] != 0.0 or prm[K.P_DY] != 0.0:
            symmetric = False
        if kinds[i] not in (K.K_PLANE, K.K_CONIC):
            symmetric = False
        if kinds[i] == K.K_IDEAL:
            pm = prm[K.P_PXX:K.P_PYY + 1]
            if abs(pm[1]) > 1e-15 or abs(pm[0] - pm[2]) > 1e-15:
                symmetric = False
    sd_rear = float(params[rear, K.P_SD])
    if not math.isfinite(sd_rear):
        sd_rear = 30.0
    sd_front = float(params[front, K.P_SD])
    if not math.isfinite(sd_front):
        sd_front = 30.0
    del surf
    return OpticsPath(
        kinds=kinds, params=params, aux=aux, n_med=n_med, grin=grin, rev=rev,
        use_core=use_core, image_index=img, image_z_mm=float(params[img, K.P_Z]),
        image_curvature=c_img, image_conic=float(params[img, K.P_K]),
        n_image=float(n_med[img]), n_object=float(n_med[0]), rear_index=rear,
        rear_z_mm=float(params[rear, K.P_Z]), rear_sd_mm=sd_rear,
        front_z_mm=float(params[front, K.P_Z]), front_sd_mm=sd_front,
        symmetric=symmetric, wavelength_nm=float(wavelength_nm))


@njit(cache=True, inline="always")
def image_sag(c, k, x, y):
    """Sag of the image surface (conic) at (x, y) and its unit normal toward -z (the lens)."""
    if c == 0.0:
        return 0.0, 0.0, 0.0, -1.0
    r2 = x * x + y * y
    arg = 1.0 - (1.0 + k) * c * c * r2
    if arg < 0.0:
        arg = 0.0
    z = c * r2 / (1.0 + math.sqrt(arg))
    nx = c * x
    ny = c * y
    nz = c * (1.0 + k) * z - 1.0
    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    # gradient of F points to -z at the vertex (nz = -1): the side facing the lens
    return z, nx * inv, ny * inv, nz * inv


@njit(cache=True)
def backward_one(arr, use_core, px, py, pz, dx, dy, dz):
    """Trace a ray from the image side out into object space."""
    if use_core:
        return trace_path_core(arr[0], arr[1], arr[2], arr[3], arr[4], px, py, pz, dx, dy, dz)
    return trace_path(arr[0], arr[1], arr[2], arr[3], True, px, py, pz, dx, dy, dz)
