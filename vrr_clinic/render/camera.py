"""Realistic camera and eye: film or retina + a sequential system, traced backward.

pbrt-style. For each film (retina) radius bin the exit-pupil bounds are precomputed by
tracing a grid of rays from film points to the plane of the rear element and keeping the
bounding box of those that get out; samples are then drawn only inside those bounds (rotated
to the film point's azimuth). Each camera ray carries the radiometric weight
cos(theta_film) cos(theta_pupil) A_bounds / d^2 (= cos^4 theta A / z^2 for a flat film), so the
pixel value is the irradiance E = integral L cos theta d omega, in lux for radiance in cd/m^2
(times (n_image / n_object)^2: radiance in a medium scales with n^2).

Sampling: jittered strata over the pixel (or receptor aperture) and over the pupil bounds,
counter-based random numbers (reproducible per seed); an optional second pass adds samples
to the pixels whose standard error is highest. Point emitters are light-traced forward from
the source through the same optics and splatted onto the film / retina.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit, prange

from ..errors import UserError
from . import optics_path as OP
from .rng import key, uniform
from .scene import Scene, shade_ray

#: default wavelengths: photopic peak for eyes, d-line for lens tables
EYE_WAVELENGTH_NM = 555.0
LENS_WAVELENGTH_NM = 587.6
#: retina radius used when an eye model has a flat retina (Escudero-Sanz & Navarro 1999)
DEFAULT_RETINA_RADIUS_MM = -12.0


@dataclass
class Camera:
    """A film or retina behind a sequential system (``system`` ends with the image surface)."""

    system: object
    name: str
    is_eye: bool
    wavelength_nm: float
    path: OP.OpticsPath = field(repr=False)
    eye: object | None = None
    focus_m: float | None = None
    focus_method: str = "none"
    film_diag_mm: float = 35.0
    bounds: np.ndarray | None = field(default=None, repr=False)
    bounds_rmax_mm: float = 0.0
    notes: list = field(default_factory=list)

    # -- paraxial ------------------------------------------------------------------------
    def paraxial(self):
        return self.system.paraxial(self.wavelength_nm)

    @property
    def rear_nodal_z_mm(self) -> float:
        p = self.paraxial()
        return float(p.rear_nodal_mm + self.system.z_first_mm)

    @property
    def nodal_to_image_mm(self) -> float:
        """Distance from the rear nodal point to the image surface vertex (mm)."""
        return self.path.image_z_mm - self.rear_nodal_z_mm

    def mm_per_deg(self) -> float:
        """Image-plane scale near the axis (mm per degree of field)."""
        if self.is_eye:
            return self.nodal_to_image_mm * math.pi / 180.0
        return abs(self.paraxial().efl_mm) * math.pi / 180.0


# ======================================================================================
# construction


def make_camera(spec: str, *, eye_file: str | None = None, focus_m: float | None = None,
                pupil_mm: float | None = None, aperture_mm: float | None = None,
                wavelength_nm: float | None = None, curved_retina: bool = True,
                correction=None, film_diag_mm: float = 35.0, refine_focus: bool = True
                ) -> Camera:
    """A camera from a lens name/file (``dgauss.50mm``, ...) or an eye (``navarro``, ...,
    ``eye`` with ``eye_file``). ``focus_m``: focus distance (film moved for lenses, the eye
    accommodates); ``pupil_mm``: eye entrance pupil; ``aperture_mm``: lens stop diameter."""
    from ..optics.eyes import MODELS, load_eye
    from ..optics.lenses import BUNDLED_LENSES, load_lens

    if focus_m is not None and not (math.isfinite(focus_m) and focus_m > 0):
        raise UserError(f"--focus-m must be a positive distance in metres, got {focus_m}")
    key_ = str(spec).strip().lower()
    is_eye = eye_file is not None or key_ in MODELS or key_ in ("eye", "escudero", "legrand",
                                                                "liou") or key_.endswith(".toml")
    if is_eye:
        if aperture_mm is not None:
            raise UserError("--aperture-mm is for camera lenses; use --pupil for an eye")
        src = eye_file if eye_file is not None else spec
        pup = 4.0 if pupil_mm is None else float(pupil_mm)
        wl = EYE_WAVELENGTH_NM if wavelength_nm is None else float(wavelength_nm)
        eye = load_eye(src, 0.0, pup)
        cam = _eye_camera(eye, wl, curved_retina, correction)
        if focus_m is not None:
            cam = focus_eye(cam, src, focus_m, pup, curved_retina, correction, refine_focus)
        return cam
    if pupil_mm is not None:
        raise UserError("--pupil is for eyes; use --aperture-mm for a camera lens")
    if key_ not in BUNDLED_LENSES and not key_.endswith((".dat", ".txt", ".lens")):
        from pathlib import Path

        if not Path(spec).is_file():
            raise UserError(f"unknown camera {spec!r}: a lens ({', '.join(BUNDLED_LENSES)}),"
                            f" a lens file, an eye ({', '.join(MODELS)}) or an eye file")
    if aperture_mm is not None and not (math.isfinite(aperture_mm) and aperture_mm > 0):
        raise UserError(f"--aperture-mm must be positive, got {aperture_mm}")
    wl = LENS_WAVELENGTH_NM if wavelength_nm is None else float(wavelength_nm)
    system = load_lens(spec, aperture_mm=aperture_mm)
    if aperture_mm is not None:
        s = system.stop_index
        max_sd = min(i.semi_diameter_mm for i in system.interfaces[:-1] if not i.stop)
        if aperture_mm / 2 > 3 * max_sd:
            raise UserError(f"--aperture-mm {aperture_mm:g} is far larger than the lens")
        del s
    cam = Camera(system, str(spec), False, wl, OP.optics_path(system, wl),
                 film_diag_mm=film_diag_mm)
    if focus_m is not None:
        cam = focus_lens(cam, focus_m, refine=refine_focus)
    else:
        cam.focus_method = "infinity (paraxial back focal distance)"
    return cam


def camera_from_system(system, wavelength_nm: float, *, is_eye: bool = False,
                       name: str = "system", film_diag_mm: float = 35.0) -> Camera:
    """Wrap any :class:`SequentialSystem` ending with an image surface as a camera."""
    return Camera(system, name, is_eye, float(wavelength_nm),
                  OP.optics_path(system, wavelength_nm), film_diag_mm=film_diag_mm)


def _eye_camera(eye, wl: float, curved_retina: bool, correction) -> Camera:
    from ..optics.surfaces import Conic, Plane

    system = eye.system(wl, correction=correction)
    notes = []
    last = system.interfaces[-1]
    if curved_retina and isinstance(last.surface, Plane):
        system = system.with_interface(len(system.interfaces) - 1,
                                       surface=Conic(DEFAULT_RETINA_RADIUS_MM),
                                       semi_diameter_mm=abs(DEFAULT_RETINA_RADIUS_MM))
        notes.append(f"flat model retina replaced by a sphere R = {DEFAULT_RETINA_RADIUS_MM} mm")
    cam = Camera(system, eye.name, True, wl, OP.optics_path(system, wl), eye=eye, notes=notes)
    cam.focus_method = "relaxed eye"
    return cam


# ======================================================================================
# forward (light) tracing: point emitters, focusing, spot sizes


@njit(cache=True, parallel=True)
def _forward_kernel(kinds, params, aux, n_med, img_c, img_k, img_z, img_sd, src, at_inf,
                    disk_z, disk_r, nside, seed, hits, wts):
    """Rays from a point source (or a direction at infinity) through a disk on the plane
    z = disk_z, stratified on an nside x nside grid mapped to the disk; record image hits."""
    n = nside * nside
    for k in prange(n):
        kk = key(seed, k, 7)
        i = k % nside
        j = k // nside
        a = (i + uniform(kk, 0)) / nside
        b = (j + uniform(kk, 1)) / nside
        # concentric (Shirley-Chiu) square -> disk map: equal-area, keeps the strata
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
        tx = disk_r * rr * math.cos(th)
        ty = disk_r * rr * math.sin(th)
        if at_inf:
            dx, dy, dz = src[0], src[1], src[2]
            if dz <= 0.0:
                wts[k] = 0.0
                hits[0, k] = np.nan
                hits[1, k] = np.nan
                continue
            px = tx - dx / dz * 1.0
            py = ty - dy / dz * 1.0
            pz = disk_z - 1.0
        else:
            px, py, pz = src[0], src[1], src[2]
            dx = tx - px
            dy = ty - py
            dz = disk_z - pz
            nn = math.sqrt(dx * dx + dy * dy + dz * dz)
            dx /= nn
            dy /= nn
            dz /= nn
        qx, qy, qz, ex, ey, ez, st, _ = OP.trace_path(kinds, params, aux, n_med, False,
                                                      px, py, pz, dx, dy, dz)
        ok = st == OP.ALIVE
        if ok:
            t = OP._conic_hit(img_c, img_k, qx, qy, qz - img_z, ex, ey, ez)
            if t < 0.0:
                ok = False
            else:
                qx += t * ex
                qy += t * ey
                if qx * qx + qy * qy > img_sd * img_sd:
                    ok = False
        if ok:
            hits[0, k] = qx
            hits[1, k] = qy
            # weight: flux share of this ray (cos of the disk plane for a point source)
            wts[k] = 1.0 if at_inf else abs(dz) / (nn * nn)
        else:
            hits[0, k] = np.nan
            hits[1, k] = np.nan
            wts[k] = 0.0


def _forward_state(kinds, params, aux, n_med, src, at_inf, disk_z, disk_r, nside, seed,
                   stop_before_image: bool):
    """Forward-trace; return image-space positions+directions after the last surface."""
    n = nside * nside
    out = np.full((6, n), np.nan)
    _forward_state_kernel(kinds, params, aux, n_med, src, at_inf, disk_z, disk_r, nside,
                          seed, out)
    return out


@njit(cache=True, parallel=True)
def _forward_state_kernel(kinds, params, aux, n_med, src, at_inf, disk_z, disk_r, nside,
                          seed, out):
    n = nside * nside
    for k in prange(n):
        kk = key(seed, k, 11)
        a = ((k % nside) + uniform(kk, 0)) / nside
        b = ((k // nside) + uniform(kk, 1)) / nside
        rr = disk_r * math.sqrt(a)
        th = 2.0 * math.pi * b
        tx = rr * math.cos(th)
        ty = rr * math.sin(th)
        if at_inf:
            dx, dy, dz = src[0], src[1], src[2]
            px = tx - dx / dz
            py = ty - dy / dz
            pz = disk_z - 1.0
        else:
            px, py, pz = src[0], src[1], src[2]
            dx = tx - px
            dy = ty - py
            dz = disk_z - pz
            nn = math.sqrt(dx * dx + dy * dy + dz * dz)
            dx /= nn
            dy /= nn
            dz /= nn
        qx, qy, qz, ex, ey, ez, st, _ = OP.trace_path(kinds, params, aux, n_med, False,
                                                      px, py, pz, dx, dy, dz)
        if st == OP.ALIVE:
            out[0, k] = qx
            out[1, k] = qy
            out[2, k] = qz
            out[3, k] = ex
            out[4, k] = ey
            out[5, k] = ez


def light_trace_point(cam: Camera, src_kind: float, src_xyz, nside: int = 256,
                      seed: int = 0):
    """Light-trace a point emitter: (hits (2, N) mm on the image surface, NaN where lost,
    weights (N,), flux_per_unit (lm per unit strength per unit weight))."""
    p = cam.path
    at_inf = src_kind == 1.0
    src = np.asarray(src_xyz, dtype=np.float64)
    if at_inf:
        src = src / np.linalg.norm(src)
    # sampling disk on the plane of the first vertex: the front element's clear aperture
    disk_z = p.front_z_mm
    disk_r = p.front_sd_mm
    hits = np.empty((2, nside * nside))
    wts = np.empty(nside * nside)
    _forward_kernel(p.kinds, p.params, p.aux, p.n_med, p.image_curvature, p.image_conic,
                    p.image_z_mm, float(p.params[p.image_index, 6]), src, at_inf, disk_z,
                    disk_r, nside, seed, hits, wts)
    area_mm2 = math.pi * disk_r ** 2
    n = nside * nside
    if at_inf:
        # illuminance E (lux) on a plane normal to the beam: flux = E * area * |dz| / N
        flux_unit = area_mm2 * 1e-6 * abs(src[2]) / n
    else:
        # intensity I (cd): flux = I * solid angle; d omega = cos dA / d^2 (weights carry it)
        flux_unit = area_mm2 / n
    return hits, wts, flux_unit


def rms_spot(hits: np.ndarray, wts: np.ndarray) -> tuple[float, np.ndarray, int]:
    """Weighted RMS radius (mm) about the centroid, the centroid, and the number of hits."""
    ok = np.isfinite(hits[0]) & (wts > 0)
    if not ok.any():
        return math.nan, np.array([math.nan, math.nan]), 0
    w = wts[ok]
    x, y = hits[0, ok], hits[1, ok]
    cx, cy = np.average(x, weights=w), np.average(y, weights=w)
    r2 = np.average((x - cx) ** 2 + (y - cy) ** 2, weights=w)
    return float(math.sqrt(r2)), np.array([cx, cy]), int(ok.sum())


def mm_to_arcmin(cam: Camera, r_mm: float) -> float:
    """Image-plane distance near the axis -> field angle in arcmin."""
    return r_mm / cam.mm_per_deg() * 60.0


def best_focus_z(cam: Camera, object_z_mm: float, nside: int = 64, seed: int = 3) -> float:
    """Least-squares best image plane (global z) for an axial point at ``object_z_mm``
    (``-inf`` = at infinity): minimises the RMS spot of forward-traced rays."""
    p = cam.path
    at_inf = not math.isfinite(object_z_mm)
    src = np.array([0.0, 0.0, 1.0]) if at_inf else np.array([0.0, 0.0, object_z_mm])
    st = _forward_state(p.kinds, p.params, p.aux, p.n_med, src, at_inf, p.front_z_mm,
                        p.front_sd_mm, nside, seed, True)
    ok = np.all(np.isfinite(st), axis=0) & (st[5] > 0)
    if ok.sum() < 8:
        raise UserError("no ray from the focus point gets through the optics")
    x0, y0, z0, ex, ey, ez = st[:, ok]
    tx, ty = ex / ez, ey / ez
    zr = float(np.median(z0))
    xa, ya = x0 + (zr - z0) * tx, y0 + (zr - z0) * ty
    xa, ya, tx, ty = xa - xa.mean(), ya - ya.mean(), tx - tx.mean(), ty - ty.mean()
    delta = -float(np.sum(xa * tx + ya * ty) / np.sum(tx * tx + ty * ty))
    return zr + delta


def focus_lens(cam: Camera, focus_m: float, refine: bool = True) -> Camera:
    """Move the film so an object ``focus_m`` in front of the first vertex is sharp:
    thick-lens (paraxial) estimate, then refined to the least-squares best focus."""
    sysm = cam.system
    n = len(sysm.interfaces)
    obj_mm = focus_m * 1000.0
    try:
        img_dist = sysm.image_distance_for_object(obj_mm, cam.wavelength_nm)
    except ValueError as exc:
        raise UserError(f"cannot focus {cam.name}: {exc}") from None
    if not (math.isfinite(img_dist) and img_dist > 0):
        raise UserError(f"{cam.name} cannot focus at {focus_m:g} m (virtual image)")
    s2 = sysm.with_interface(n - 2, thickness_mm=float(img_dist))
    c2 = replace(cam, system=s2, path=OP.optics_path(s2, cam.wavelength_nm), bounds=None)
    c2.focus_m = focus_m
    c2.focus_method = "thick-lens (paraxial)"
    if refine:
        z_last = float(s2.vertex_z_mm[n - 2])
        zf = best_focus_z(c2, -obj_mm)
        if math.isfinite(zf) and zf > z_last:
            s3 = s2.with_interface(n - 2, thickness_mm=zf - z_last)
            c2 = replace(c2, system=s3, path=OP.optics_path(s3, cam.wavelength_nm))
            c2.focus_method = "thick-lens estimate refined to least-squares best focus"
    return c2


def _spot_on_image(cam: Camera, object_z_mm: float, nside: int = 48) -> float:
    at_inf = not math.isfinite(object_z_mm)
    src = (1.0, (0.0, 0.0, 1.0)) if at_inf else (0.0, (0.0, 0.0, object_z_mm))
    h, w, _ = light_trace_point(cam, src[0], src[1], nside=nside, seed=5)
    return rms_spot(h, w)[0]


def focus_eye(cam: Camera, src: str, focus_m: float, pupil_mm: float, curved_retina: bool,
              correction, refine: bool = True) -> Camera:
    """Accommodate the eye to ``focus_m``: start at 1/focus_m diopters (the thick-lens
    estimate), refine by a golden-section search on the retinal RMS spot."""
    from ..optics.eyes import load_eye

    obj_mm = -focus_m * 1000.0
    a0 = 1.0 / focus_m

    def build(a_D: float) -> Camera:
        e = load_eye(src, a_D, pupil_mm)
        return _eye_camera(e, cam.wavelength_nm, curved_retina, correction)

    try:
        best = build(min(a0, 10.0))
    except UserError as exc:
        raise UserError(f"cannot accommodate {cam.name} to {focus_m:g} m: {exc}") from None
    best_a = min(a0, 10.0)
    method = "accommodation 1/distance"
    if refine:
        lo, hi = max(0.0, a0 - 1.5), min(10.0, a0 + 1.5)
        g = (math.sqrt(5) - 1) / 2
        f = lambda a: _spot_on_image(build(a), obj_mm)  # noqa: E731
        x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
        f1, f2 = f(x1), f(x2)
        for _ in range(18):
            if f1 < f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - g * (hi - lo)
                f1 = f(x1)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + g * (hi - lo)
                f2 = f(x2)
        best_a = 0.5 * (lo + hi)
        best = build(best_a)
        method = "accommodation refined to the smallest retinal RMS spot"
    best.focus_m = focus_m
    best.focus_method = f"{method} ({best_a:.3f} D)"
    return best


# ======================================================================================
# exit-pupil bounds


@njit(cache=True, parallel=True)
def _bounds_kernel(arr, use_core, img_c, img_k, img_z, rear_z, half, rmax, nbins, nrad,
                   angles, grid, out):
    for b in prange(nbins):
        x0 = 1e300
        x1 = -1e300
        y0 = 1e300
        y1 = -1e300
        cell = 2.0 * half / grid
        for ir in range(nrad):
            r = rmax * (b + (ir + 0.5) / nrad) / nbins
            for ia in range(angles.shape[0]):
                ca = math.cos(angles[ia])
                sa = math.sin(angles[ia])
                fx = r * ca
                fy = r * sa
                fz, _, _, _ = OP.image_sag(img_c, img_k, fx, fy)
                fz += img_z
                for gi in range(grid):
                    for gj in range(grid):
                        ex = -half + (gi + 0.5) * cell
                        ey = -half + (gj + 0.5) * cell
                        dx = ex - fx
                        dy = ey - fy
                        dz = rear_z - fz
                        nn = math.sqrt(dx * dx + dy * dy + dz * dz)
                        res = OP.backward_one(arr, use_core, fx, fy, fz, dx / nn, dy / nn,
                                              dz / nn)
                        if res[6] != OP.ALIVE:
                            continue
                        # rotate the pupil point back to the reference azimuth (+x)
                        rx = ca * ex + sa * ey
                        ry = -sa * ex + ca * ey
                        x0 = min(x0, rx - cell)
                        x1 = max(x1, rx + cell)
                        y0 = min(y0, ry - cell)
                        y1 = max(y1, ry + cell)
        out[b, 0] = x0
        out[b, 1] = x1
        out[b, 2] = y0
        out[b, 3] = y1


def exit_pupil_bounds(cam: Camera, rmax_mm: float, nbins: int = 64, grid: int = 64,
                      nrad: int = 3) -> np.ndarray:
    """(nbins, 4) bounds (x0, x1, y0, y1) on the rear-element plane, for film points on +x
    at radii in each bin (all azimuths folded in when the system is not symmetric)."""
    p = cam.path
    arr = p.backward_arrays
    use_core = bool(arr[5])
    arr = arr[:5]
    half = 1.5 * p.rear_sd_mm
    if cam.is_eye:
        half = min(half, 8.0)
    angles = (np.array([0.0]) if p.symmetric
              else np.linspace(0, 2 * np.pi, 12, endpoint=False))
    out = np.zeros((nbins, 4))
    _bounds_kernel(arr, use_core, p.image_curvature, p.image_conic, p.image_z_mm,
                   p.rear_z_mm, half, max(rmax_mm, 1e-6), nbins, nrad, angles, grid, out)
    empty = out[:, 0] > out[:, 1]
    out[empty] = 0.0
    return out


# ======================================================================================
# the render kernel


@njit(cache=True, parallel=True)
def _render_kernel(centers, halfs, first, nsamp, seed, pass_id, arr, use_core, img_c, img_k,
                   img_z, rear_z, bounds, rmax, symmetric_rot, n2, S, out_sum, out_sum2,
                   out_n, out_vig, out_hit):
    npx = centers.shape[0]
    nb = bounds.shape[0]
    g = 1
    while g * g < nsamp:
        g += 1
    gg = g * g
    for p in prange(npx):
        cx = centers[p, 0]
        cy = centers[p, 1]
        hx = halfs[p, 0]
        hy = halfs[p, 1]
        s1 = 0.0
        s2 = 0.0
        vig = 0
        hitc = 0
        for k in range(nsamp):
            kk = key(seed, first + p, pass_id * 1000003 + k)
            cell = k % gg
            a = ((cell % g) + uniform(kk, 0)) / g
            b = ((cell // g) + uniform(kk, 1)) / g
            fx = cx + (2.0 * a - 1.0) * hx
            fy = cy + (2.0 * b - 1.0) * hy
            fz, nx, ny, nz = OP.image_sag(img_c, img_k, fx, fy)
            fz += img_z
            r = math.sqrt(fx * fx + fy * fy)
            ib = int(r / rmax * nb)
            if ib >= nb:
                vig += 1
                continue
            x0 = bounds[ib, 0]
            x1 = bounds[ib, 1]
            y0 = bounds[ib, 2]
            y1 = bounds[ib, 3]
            area = (x1 - x0) * (y1 - y0)
            if area <= 0.0:
                vig += 1
                continue
            # pupil stratum paired with the pixel stratum by a fixed odd permutation
            pc = (cell * 7919 + 17) % gg
            ua = ((pc % g) + uniform(kk, 2)) / g
            ub = ((pc // g) + uniform(kk, 3)) / g
            ex = x0 + ua * (x1 - x0)
            ey = y0 + ub * (y1 - y0)
            if symmetric_rot and r > 0.0:
                ca = fx / r
                sa = fy / r
                ex, ey = ca * ex - sa * ey, sa * ex + ca * ey
            dx = ex - fx
            dy = ey - fy
            dz = rear_z - fz
            d2 = dx * dx + dy * dy + dz * dz
            nn = math.sqrt(d2)
            dx /= nn
            dy /= nn
            dz /= nn
            res = OP.backward_one(arr, use_core, fx, fy, fz, dx, dy, dz)
            if res[6] != OP.ALIVE:
                vig += 1
                continue
            cos_f = abs(dx * nx + dy * ny + dz * nz)
            w = cos_f * abs(dz) * area / d2
            L, h = shade_ray(S, res[0], res[1], res[2], res[3], res[4], res[5])
            if h != 0:
                hitc += 1
            v = L * w * n2
            s1 += v
            s2 += v * v
        out_sum[p] += s1
        out_sum2[p] += s2
        out_n[p] += nsamp
        out_vig[p] += vig
        out_hit[p] += hitc


@dataclass
class FilmMap:
    """Where pixels (or receptors) sit on the image surface (projected x, y in mm)."""

    centers: np.ndarray        # (N, 2)
    halfs: np.ndarray          # (N, 2) half-size of the sampling box
    width: int
    height: int
    kind: str                  # "film", "retina-angle" or "mosaic"
    scale: dict


def film_map(cam: Camera, width: int, height: int, fov_deg: float | None) -> FilmMap:
    """Pixel grid on the film (flat, linear in mm) or the retina (linear in visual angle).

    Image orientation: column 0 on the viewer's left, row 0 at the top (the film image is
    inverted by the optics, this map undoes it)."""
    if width < 1 or height < 1 or width * height > 16_777_216:
        raise UserError(f"image size {width}x{height} must be between 1x1 and 4096x4096")
    if cam.is_eye:
        fov = 10.0 if fov_deg is None else float(fov_deg)
        if not (0 < fov < 120):
            raise UserError(f"--fov-deg for an eye must be in (0, 120), got {fov}")
        dth = math.radians(fov) / width
        j = np.arange(width) + 0.5 - width / 2
        i = np.arange(height) + 0.5 - height / 2
        tx = np.tan(j * dth)
        ty = np.tan(i * dth)
        TX, TY = np.meshgrid(tx, ty)
        xy = _retina_from_tan(cam, TX.ravel(), TY.ravel())
        # half-sizes from the local pixel spacing of the map
        hx = np.empty(width * height)
        hy = np.empty(width * height)
        xa = _retina_from_tan(cam, np.tan(np.arctan(TX.ravel()) + dth / 2), TY.ravel())
        xb = _retina_from_tan(cam, np.tan(np.arctan(TX.ravel()) - dth / 2), TY.ravel())
        ya = _retina_from_tan(cam, TX.ravel(), np.tan(np.arctan(TY.ravel()) + dth / 2))
        yb = _retina_from_tan(cam, TX.ravel(), np.tan(np.arctan(TY.ravel()) - dth / 2))
        hx[:] = 0.5 * np.abs(xa[:, 0] - xb[:, 0])
        hy[:] = 0.5 * np.abs(ya[:, 1] - yb[:, 1])
        return FilmMap(xy, np.column_stack([hx, hy]), width, height, "retina-angle",
                       {"deg_per_px": fov / width, "fov_deg": fov,
                        "mm_per_deg": cam.mm_per_deg()})
    efl = abs(cam.paraxial().efl_mm)
    if fov_deg is not None:
        if not (0 < fov_deg < 170):
            raise UserError(f"--fov-deg must be in (0, 170), got {fov_deg}")
        film_w = 2.0 * efl * math.tan(math.radians(fov_deg) / 2)
    else:
        film_w = cam.film_diag_mm * width / math.hypot(width, height)
    pitch = film_w / width
    j = (np.arange(width) + 0.5 - width / 2) * pitch
    i = (np.arange(height) + 0.5 - height / 2) * pitch
    X, Y = np.meshgrid(j, i)
    centers = np.column_stack([X.ravel(), Y.ravel()])
    halfs = np.full_like(centers, 0.5 * pitch)
    return FilmMap(centers, halfs, width, height, "film",
                   {"pitch_mm": pitch, "film_width_mm": film_w,
                    "fov_deg": 2 * math.degrees(math.atan(film_w / 2 / efl))})


def _retina_from_tan(cam: Camera, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """Retinal point (projected x, y) on the line from the rear nodal point with slopes."""
    p = cam.path
    nz = cam.rear_nodal_z_mm
    c, k = p.image_curvature, p.image_conic
    tx = np.asarray(tx, dtype=np.float64)
    ty = np.asarray(ty, dtype=np.float64)
    d = np.stack([tx, ty, np.ones_like(tx)])
    d /= np.linalg.norm(d, axis=0)
    oz = nz - p.image_z_mm
    out = np.empty((tx.size, 2))
    for m in range(tx.size):
        t = OP._conic_hit(c, k, 0.0, 0.0, oz, d[0, m], d[1, m], d[2, m])
        if t < 0:
            t = -oz / d[2, m]
        out[m, 0] = t * d[0, m]
        out[m, 1] = t * d[1, m]
    return out


def mosaic_map(cam: Camera, fm: FilmMap, seed: int = 0, jitter: float = 0.12):
    """Receptor sample boxes for a cone mosaic covering the field of ``fm``."""
    from .mosaic import cone_mosaic, cone_spacing_mm

    rmax = float(np.hypot(np.abs(fm.centers[:, 0]) + fm.halfs[:, 0],
                          np.abs(fm.centers[:, 1]) + fm.halfs[:, 1]).max())
    m = cone_mosaic(rmax, seed=seed, jitter=jitter)
    s = cone_spacing_mm(np.hypot(m.xy_mm[:, 0], m.xy_mm[:, 1]))
    # a cone's inner-segment aperture: a box of ~ half the spacing (equal-area to a disc of
    # diameter ~ 0.56 s)
    halfs = np.column_stack([0.25 * s, 0.25 * s])
    return m, np.ascontiguousarray(m.xy_mm), np.ascontiguousarray(halfs)


def render(cam: Camera, scene: Scene, *, width: int = 256, height: int = 256,
           spp: int = 16, fov_deg: float | None = None, seed: int = 0,
           adaptive: float = 0.25, mosaic: str = "grid", bounds_bins: int = 64,
           bounds_grid: int = 64, point_rays: int = 512, progress=None) -> dict:
    """Render ``scene`` through ``cam``. Returns a dict with ``image`` (H, W) irradiance
    (lux), ``stderr`` (per-pixel standard error), statistics and timings.

    ``adaptive``: fraction of pixels (highest standard error) that get a second pass of
    ``spp`` samples (0 disables). ``mosaic``: ``grid`` (pixels) or ``cones`` (one sample
    group per cone of a Curcio mosaic, resampled to the image).
    """
    if spp < 1 or spp > 65536:
        raise UserError(f"--spp must be between 1 and 65536, got {spp}")
    if mosaic not in ("grid", "cones"):
        raise UserError(f"--mosaic must be 'cones' or 'grid', got {mosaic!r}")
    if mosaic == "cones" and not cam.is_eye:
        raise UserError("--mosaic cones needs an eye camera (the mosaic is retinal)")
    t0 = time.perf_counter()
    fm = film_map(cam, width, height, fov_deg)
    if mosaic == "cones":
        mos, centers, halfs = mosaic_map(cam, fm, seed=seed)
    else:
        mos, centers, halfs = None, fm.centers, fm.halfs
    rmax = float(np.hypot(np.abs(centers[:, 0]) + halfs[:, 0],
                          np.abs(centers[:, 1]) + halfs[:, 1]).max()) * 1.001
    bounds = exit_pupil_bounds(cam, rmax, nbins=bounds_bins, grid=bounds_grid)
    cam.bounds, cam.bounds_rmax_mm = bounds, rmax
    t_bounds = time.perf_counter() - t0
    p = cam.path
    arr = p.backward_arrays
    use_core = bool(arr[5])
    arr5 = arr[:5]
    S = scene.packed()
    n = centers.shape[0]
    s_sum = np.zeros(n)
    s_sum2 = np.zeros(n)
    s_n = np.zeros(n, np.int64)
    s_vig = np.zeros(n, np.int64)
    s_hit = np.zeros(n, np.int64)
    n2 = (p.n_image / p.n_object) ** 2
    sym = True  # bounds are stored at the reference azimuth; always rotate
    t1 = time.perf_counter()
    geometry = scene.n_primitives > 0 or scene.light_field is not None or (
        scene.env_luminance > 0)
    if geometry:
        _render_kernel(np.ascontiguousarray(centers), np.ascontiguousarray(halfs), 0, spp,
                       seed, 0, arr5, use_core, p.image_curvature, p.image_conic, p.image_z_mm,
                       p.rear_z_mm, bounds, rmax, sym, n2, S, s_sum, s_sum2, s_n, s_vig, s_hit)
    passes = 1
    extra_px = 0
    if geometry and adaptive > 0 and spp >= 2:
        mean = s_sum / np.maximum(s_n, 1)
        var = np.maximum(s_sum2 / np.maximum(s_n, 1) - mean ** 2, 0.0)
        se = np.sqrt(var / np.maximum(s_n, 1))
        k = int(round(adaptive * n))
        if k > 0 and np.any(se > 0):
            sel = np.argsort(se)[-k:]
            sel = sel[se[sel] > 0]
            if sel.size:
                sub_c = np.ascontiguousarray(centers[sel])
                sub_h = np.ascontiguousarray(halfs[sel])
                a1 = np.zeros(sel.size)
                a2 = np.zeros(sel.size)
                an = np.zeros(sel.size, np.int64)
                av = np.zeros(sel.size, np.int64)
                ah = np.zeros(sel.size, np.int64)
                _render_kernel_indexed(sub_c, sub_h, sel.astype(np.int64), spp, seed, 1, arr5,
                                       use_core, p.image_curvature, p.image_conic,
                                       p.image_z_mm, p.rear_z_mm, bounds, rmax, sym, n2, S,
                                       a1, a2, an, av, ah)
                s_sum[sel] += a1
                s_sum2[sel] += a2
                s_n[sel] += an
                s_vig[sel] += av
                s_hit[sel] += ah
                passes = 2
                extra_px = int(sel.size)
    t_trace = time.perf_counter() - t1
    mean = s_sum / np.maximum(s_n, 1)
    var = np.maximum(s_sum2 / np.maximum(s_n, 1) - mean ** 2, 0.0)
    se = np.sqrt(var / np.maximum(s_n, 1))
    rays = int(s_n.sum()) if geometry else 0
    # point emitters: light tracing, splatted
    point_stats = []
    splat = np.zeros(n) if mosaic == "grid" else None
    t2 = time.perf_counter()
    spot = None
    for em in scene.points:
        nside = max(16, int(point_rays))
        hits, wts, flux_unit = light_trace_point(cam, em[0], em[1:4], nside=nside,
                                                 seed=seed + 101)
        rays += nside * nside
        r_mm, cen, nh = rms_spot(hits, wts)
        point_stats.append({"rms_spot_mm": r_mm, "centroid_mm": cen.tolist(), "hits": nh,
                            "rms_spot_arcmin": mm_to_arcmin(cam, r_mm) if nh else None})
        if spot is None:
            spot = (r_mm, hits, wts)
        if splat is not None and nh:
            flux = wts * flux_unit * float(em[4])
            _splat(cam, fm, hits, flux, splat)
    t_points = time.perf_counter() - t2
    out = {}
    if mosaic == "cones":
        from .mosaic import resample_to_image

        vals = mean
        half_w = float(np.abs(fm.centers[:, 0]).max() + fm.halfs[:, 0].max())
        half_h = float(np.abs(fm.centers[:, 1]).max() + fm.halfs[:, 1].max())
        img = resample_to_image(centers, vals, width, height, half_w, half_h)
        # resample_to_image puts +y at row 0; the retina image is inverted in y
        img = img[::-1]
        err = resample_to_image(centers, se, width, height, half_w, half_h)[::-1]
        out["receptors"] = {"n": int(centers.shape[0]), "xy_mm": centers, "values": vals,
                            "stderr": se}
    else:
        img = mean.reshape(height, width)
        if splat is not None:
            img = img + splat.reshape(height, width)
        err = se.reshape(height, width)
    total = time.perf_counter() - t0
    vig_frac = float(s_vig.sum() / max(1, s_n.sum())) if geometry else 0.0
    trace_rays = int(s_n.sum()) if geometry else 0
    out.update({
        "image": img, "stderr": err,
        "seconds": total, "seconds_trace": t_trace, "seconds_bounds": t_bounds,
        "seconds_points": t_points,
        "rays": rays, "camera_rays": trace_rays,
        "rays_per_s": (trace_rays / t_trace if t_trace > 0 and trace_rays else
                       rays / max(total, 1e-9)),
        "vignetted_fraction": vig_frac,
        "samples": {"spp": spp, "passes": passes, "adaptive_pixels": extra_px,
                    "total": trace_rays, "per_pixel_mean": float(s_n.mean()) if n else 0.0},
        "relative_stderr": float(np.sum(se) / max(np.sum(np.abs(mean)), 1e-300)),
        "accel": scene.accel, "primitives": scene.n_primitives,
        "film": fm.scale, "map": fm.kind, "mosaic": mosaic,
        "optics": "core-kernel (GRIN)" if use_core else "render kernel",
        "pupil_bounds_bins": int(bounds.shape[0]),
        "pupil_bounds_empty_bins": int(np.sum(bounds[:, 1] <= bounds[:, 0])),
        "points": point_stats,
    })
    if scene.is_single_point_emitter and point_stats:
        out["rms_spot_arcmin"] = point_stats[0]["rms_spot_arcmin"]
        out["rms_spot_mm"] = point_stats[0]["rms_spot_mm"]
    return out


@njit(cache=True, parallel=True)
def _render_kernel_indexed(centers, halfs, ids, nsamp, seed, pass_id, arr, use_core, img_c,
                           img_k, img_z, rear_z, bounds, rmax, symmetric_rot, n2, S, out_sum,
                           out_sum2, out_n, out_vig, out_hit):
    """Like :func:`_render_kernel` for a subset of pixels with global ids ``ids``."""
    nb = bounds.shape[0]
    g = 1
    while g * g < nsamp:
        g += 1
    gg = g * g
    for p in prange(centers.shape[0]):
        cx = centers[p, 0]
        cy = centers[p, 1]
        hx = halfs[p, 0]
        hy = halfs[p, 1]
        s1 = 0.0
        s2 = 0.0
        vig = 0
        hitc = 0
        for k in range(nsamp):
            kk = key(seed, ids[p], pass_id * 1000003 + k)
            cell = k % gg
            a = ((cell % g) + uniform(kk, 0)) / g
            b = ((cell // g) + uniform(kk, 1)) / g
            fx = cx + (2.0 * a - 1.0) * hx
            fy = cy + (2.0 * b - 1.0) * hy
            fz, nx, ny, nz = OP.image_sag(img_c, img_k, fx, fy)
            fz += img_z
            r = math.sqrt(fx * fx + fy * fy)
            ib = int(r / rmax * nb)
            if ib >= nb:
                vig += 1
                continue
            x0 = bounds[ib, 0]
            x1 = bounds[ib, 1]
            y0 = bounds[ib, 2]
            y1 = bounds[ib, 3]
            area = (x1 - x0) * (y1 - y0)
            if area <= 0.0:
                vig += 1
                continue
            pc = (cell * 7919 + 17) % gg
            ua = ((pc % g) + uniform(kk, 2)) / g
            ub = ((pc // g) + uniform(kk, 3)) / g
            ex = x0 + ua * (x1 - x0)
            ey = y0 + ub * (y1 - y0)
            if symmetric_rot and r > 0.0:
                ca = fx / r
                sa = fy / r
                ex, ey = ca * ex - sa * ey, sa * ex + ca * ey
            dx = ex - fx
            dy = ey - fy
            dz = rear_z - fz
            d2 = dx * dx + dy * dy + dz * dz
            nn = math.sqrt(d2)
            dx /= nn
            dy /= nn
            dz /= nn
            res = OP.backward_one(arr, use_core, fx, fy, fz, dx, dy, dz)
            if res[6] != OP.ALIVE:
                vig += 1
                continue
            cos_f = abs(dx * nx + dy * ny + dz * nz)
            w = cos_f * abs(dz) * area / d2
            L, h = shade_ray(S, res[0], res[1], res[2], res[3], res[4], res[5])
            if h != 0:
                hitc += 1
            v = L * w * n2
            s1 += v
            s2 += v * v
        out_sum[p] += s1
        out_sum2[p] += s2
        out_n[p] += nsamp
        out_vig[p] += vig
        out_hit[p] += hitc


def _splat(cam: Camera, fm: FilmMap, hits: np.ndarray, flux_lm: np.ndarray,
           out: np.ndarray) -> None:
    """Add light-traced flux (lm) to pixels as irradiance (lux = lm / m^2)."""
    ok = np.isfinite(hits[0]) & (flux_lm > 0)
    x, y, f = hits[0, ok], hits[1, ok], flux_lm[ok]
    if fm.kind == "film":
        pitch = fm.scale["pitch_mm"]
        j = np.floor(x / pitch + fm.width / 2).astype(np.int64)
        i = np.floor(y / pitch + fm.height / 2).astype(np.int64)
    else:
        p = cam.path
        c, k = p.image_curvature, p.image_conic
        r2 = x * x + y * y
        arg = np.clip(1 - (1 + k) * c * c * r2, 0, None)
        z = p.image_z_mm + c * r2 / (1 + np.sqrt(arg))
        dz = z - cam.rear_nodal_z_mm
        dth = math.radians(fm.scale["deg_per_px"])
        j = np.floor(np.arctan2(x, dz) / dth + fm.width / 2).astype(np.int64)
        i = np.floor(np.arctan2(y, dz) / dth + fm.height / 2).astype(np.int64)
    inside = (j >= 0) & (j < fm.width) & (i >= 0) & (i < fm.height)
    idx = i[inside] * fm.width + j[inside]
    area_m2 = (4.0 * fm.halfs[idx, 0] * fm.halfs[idx, 1]) * 1e-6
    np.add.at(out, idx, f[inside] / area_m2)
