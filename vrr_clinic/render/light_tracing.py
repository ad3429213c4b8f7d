"""Light tracing: point emitters traced forward through the camera's optics and splatted.

Point sources cannot be hit by rays traced from the film, so they are traced the other way:
a stratified bundle from the source (or a direction at infinity) through a disk a little
larger than the entrance pupil, through the camera system by the core's trace
(:func:`vrr_clinic.optics.kernel.trace_kernel`, the one every stage calls), onto the film
or retina. The hits carry flux weights, so :func:`splat_film` / :func:`splat_receptors`
turn them into irradiance (lux) on pixels or cone apertures.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..optics.kernel import trace_kernel
from .camera import Camera
from .optics_path import ALIVE, MISSED, no_record
from .rng import key, uniform

__all__ = ["light_trace_point", "forward_state", "sampling_disk", "splat_film",
           "splat_receptors"]


@njit(cache=True, inline="always")
def _disk_point(a, b, disk_r, concentric):
    """A point of the disk of radius ``disk_r`` from (a, b) in the unit square: Shirley-Chiu
    concentric (equal-area, keeps the strata) or polar."""
    if concentric:
        sa = 2.0 * a - 1.0
        sb = 2.0 * b - 1.0
        if sa == 0.0 and sb == 0.0:
            rr = 0.0
            th = 0.0
        elif abs(sa) > abs(sb):
            rr = sa
            th = 0.25 * math.pi * sb / sa
        else:
            rr = sb
            th = 0.5 * math.pi - 0.25 * math.pi * sa / sb
        return disk_r * rr * math.cos(th), disk_r * rr * math.sin(th)
    rr = disk_r * math.sqrt(a)
    th = 2.0 * math.pi * b
    return rr * math.cos(th), rr * math.sin(th)


@njit(cache=True, inline="always")
def _forward_ray(k, source, disk, sampling):
    """Ray ``k`` of a forward (light) bundle from ``source`` = (xyz or direction, at
    infinity) through ``disk`` = (z, radius, back_mm) on the plane z, stratified on the
    nside x nside grid of ``sampling`` = (nside, seed, stream, concentric).
    Returns (px, py, pz, dx, dy, dz, weight, ok); weight: flux share of the ray (cos of the
    disk plane over d^2 for a point source, 1 at infinity)."""
    src, at_inf = source
    disk_z, disk_r, back_mm = disk
    nside, seed, stream, concentric = sampling
    kk = key(seed, k, stream)
    a = (k % nside + uniform(kk, 0)) / nside
    b = (k // nside + uniform(kk, 1)) / nside
    tx, ty = _disk_point(a, b, disk_r, concentric)
    if at_inf:
        dx, dy, dz = src[0], src[1], src[2]
        if concentric and dz <= 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, False
        px = tx - dx / dz * back_mm
        py = ty - dy / dz * back_mm
        pz = disk_z - back_mm
        return px, py, pz, dx, dy, dz, 1.0, True
    px, py, pz = src[0], src[1], src[2]
    dx = tx - px
    dy = ty - py
    dz = disk_z - pz
    nn = math.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= nn
    dy /= nn
    dz /= nn
    return px, py, pz, dx, dy, dz, abs(dz) / (nn * nn), True


@njit(cache=True)
def _forward_rays(source, disk, sampling, pos, dirs, w, st):
    """Every ray of a forward bundle (:func:`_forward_ray`) into (3, N) buffers ``pos``,
    ``dirs``, flux weights ``w`` and statuses ``st`` (ALIVE, or MISSED for a ray that
    cannot start)."""
    for q in range(pos.shape[1]):
        px, py, pz, dx, dy, dz, wt, ok = _forward_ray(q, source, disk, sampling)
        pos[0, q] = px
        pos[1, q] = py
        pos[2, q] = pz
        dirs[0, q] = dx
        dirs[1, q] = dy
        dirs[2, q] = dz
        w[q] = wt
        st[q] = ALIVE if ok else MISSED


def _forward_kernel(system, stop, source, disk, sampling, out, wts):
    """A forward (light-traced) bundle of nside^2 rays (see :func:`_forward_ray`) through
    surfaces [0, stop) of the packed camera system ``system`` (``pack(λ)``) by the core's
    :func:`~vrr_clinic.optics.kernel.trace_kernel`, the compiled trace every stage calls
    (block kernel for conic runs, parallel for large bundles); ``out`` (>= 2, N) gets the
    end positions (and, when it has 6 rows, directions) of the rays that arrive, NaN for the
    others; ``wts`` (N,) the flux weights (0 for lost rays)."""
    n = int(sampling[0]) ** 2
    pos = np.empty((3, n))
    dirs = np.empty((3, n))
    w = np.empty(n)
    st = np.empty(n, np.uint8)
    _forward_rays(source, disk, sampling, pos, dirs, w, st)
    trace_kernel(system, 0, stop, pos, dirs, np.zeros(n), st, no_record())
    ok = st == ALIVE
    rows = out.shape[0]
    out[:min(rows, 3)] = np.where(ok, pos[:min(rows, 3)], np.nan)
    if rows > 3:
        out[3:rows] = np.where(ok, dirs[:rows - 3], np.nan)
    wts[:] = np.where(ok, w, 0.0)


def forward_state(cam: Camera, src, at_inf: bool, nside: int, seed: int) -> np.ndarray:
    """Forward-trace an axial bundle from ``src`` to just after the last surface: image-space
    positions and directions (6, nside²), NaN for lost rays."""
    p = cam.path
    disk_z, disk_r = sampling_disk(cam)
    n = nside * nside
    out = np.full((6, n), np.nan)
    _forward_kernel(p.fwd, p.n_surfaces, (np.asarray(src, dtype=np.float64), bool(at_inf)),
                    (disk_z, disk_r, disk_z - p.front_z_mm + 5.0), (nside, seed, 11, False),
                    out, np.empty(n))
    return out


def sampling_disk(cam: Camera) -> tuple[float, float]:
    """Plane and radius to aim forward rays at: the paraxial entrance pupil, enlarged by 25 %
    (80 % without rotational symmetry; rays outside the real pupil are stopped by the stop),
    else the front element."""
    p = cam.path
    try:
        ep = cam.paraxial().entrance_pupil
    except (ValueError, ZeroDivisionError):
        ep = None
    if ep is None or not (ep.diameter_mm > 0 and math.isfinite(ep.diameter_mm)):
        return p.front_z_mm, p.front_sd_mm
    # decentred stops (e.g. the Liou-Brennan iris) shift the real pupil: a wider margin
    r = 0.5 * ep.diameter_mm * (1.25 if p.symmetric else 1.8)
    return float(ep.position_mm + cam.system.z_first_mm), float(min(r, 4 * p.front_sd_mm))


def light_trace_point(cam: Camera, src_kind: float, src_xyz, nside: int = 256,
                      seed: int = 0):
    """Light-trace a point emitter: (hits (2, N) mm on the image surface, NaN where lost,
    weights (N,), flux_per_unit (lm per unit strength per unit weight))."""
    p = cam.path
    at_inf = src_kind == 1.0
    src = np.asarray(src_xyz, dtype=np.float64)
    if at_inf:
        src = src / np.linalg.norm(src)
    disk_z, disk_r = sampling_disk(cam)
    hits = np.empty((2, nside * nside))
    wts = np.empty(nside * nside)
    _forward_kernel(p.fwd, p.n_surfaces + 1, (src, bool(at_inf)),
                    (disk_z, disk_r, disk_z - p.front_z_mm + 5.0), (nside, seed, 7, True),
                    hits, wts)
    area_mm2 = math.pi * disk_r ** 2
    n = nside * nside
    if at_inf:
        # illuminance E (lux) on a plane normal to the beam: flux = E * area * |dz| / N
        flux_unit = area_mm2 * 1e-6 * abs(src[2]) / n
    else:
        # intensity I (cd): flux = I * solid angle; d omega = cos dA / d^2 (weights carry it)
        flux_unit = area_mm2 / n
    return hits, wts, flux_unit


def splat_receptors(centers: np.ndarray, halfs: np.ndarray, hits: np.ndarray,
                    flux_lm: np.ndarray, out: np.ndarray) -> None:
    """Add light-traced flux to the receptor whose aperture box contains each hit (lux)."""
    from scipy.spatial import cKDTree

    ok = np.isfinite(hits[0]) & (flux_lm > 0)
    if not ok.any():
        return
    q = np.column_stack([hits[0, ok], hits[1, ok]])
    _, idx = cKDTree(centers).query(q)
    inside = (np.abs(q[:, 0] - centers[idx, 0]) <= halfs[idx, 0]) & (
        np.abs(q[:, 1] - centers[idx, 1]) <= halfs[idx, 1])
    idx = idx[inside]
    area_m2 = 4.0 * halfs[idx, 0] * halfs[idx, 1] * 1e-6
    np.add.at(out, idx, flux_lm[ok][inside] / area_m2)


def splat_film(cam: Camera, fm, hits: np.ndarray, flux_lm: np.ndarray,
               out: np.ndarray) -> None:
    """Add light-traced flux (lm) to the pixels of the film map ``fm`` as irradiance
    (lux = lm / m^2)."""
    from ..optics.conic import conic_sag_array

    ok = np.isfinite(hits[0]) & (flux_lm > 0)
    x, y, f = hits[0, ok], hits[1, ok], flux_lm[ok]
    if fm.kind == "film":
        pitch = fm.scale["pitch_mm"]
        j = np.floor(x / pitch + fm.width / 2).astype(np.int64)
        i = np.floor(y / pitch + fm.height / 2).astype(np.int64)
    else:
        p = cam.path
        z = p.image_z_mm + conic_sag_array(x * x + y * y, p.image_curvature, p.image_kk,
                                           clamp=True)
        dz = z - cam.rear_nodal_z_mm
        dth = math.radians(fm.scale["deg_per_px"])
        j = np.floor(np.arctan2(x, dz) / dth + fm.width / 2).astype(np.int64)
        i = np.floor(np.arctan2(y, dz) / dth + fm.height / 2).astype(np.int64)
    inside = (j >= 0) & (j < fm.width) & (i >= 0) & (i < fm.height)
    idx = i[inside] * fm.width + j[inside]
    area_m2 = (4.0 * fm.halfs[idx, 0] * fm.halfs[idx, 1]) * 1e-6
    np.add.at(out, idx, f[inside] / area_m2)
