"""The render: camera rays from every pixel (or cone) through the optics into the scene.

Each camera ray carries the radiometric weight cos(theta_film) cos(theta_pupil) A_mask / d^2
(= cos^4 theta A / z^2 for a flat film), so the pixel value is the irradiance
E = integral L cos theta d omega, in lux for radiance in cd/m^2 (times (n_image / n_object)^2:
radiance in a medium scales with n^2).

Sampling: jittered strata over the pixel (or receptor aperture) and over the exit-pupil mask
of its film radius (:mod:`vrr_clinic.render.exit_pupil`), paired by a random permutation per
pixel, counter-based random numbers (reproducible per seed, :mod:`vrr_clinic.render.rng`);
an optional second pass adds samples to the pixels whose standard error is highest. Rays are
generated, traced backward through the optics by the core's kernels and shaded chunk by
chunk (:func:`_render_kernel`). Point emitters are light-traced forward and splatted
(:mod:`vrr_clinic.render.light_tracing`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import jitclock
from ..errors import UserError
from ..threads import run_chunks
from .camera import CHUNK_RAYS, Camera
from .exit_pupil import exit_pupil_bounds
from .film import FilmMap, film_map, mosaic_map
from .light_tracing import light_trace_point, splat_film, splat_receptors
from .optics_path import ALIVE, VIGNETTED, image_sag, trace_chunk
from .retinal_spot import spot_figures
from .rng import key_from, key_prefix, uniform
from .scene import Scene
from .shading import shade_chunk

__all__ = ["render"]


@njit(cache=True, inline="always")
def _strata(nsamp):
    """Side g of the largest square grid of strata not above ``nsamp`` (extra samples are
    unstratified)."""
    g = 1
    while (g + 1) * (g + 1) <= nsamp:
        g += 1
    return g


@njit(cache=True, inline="always")
def _shuffle(perm, gg, kp):
    """perm[0:gg] = a random permutation of 0 … gg−1 (Fisher–Yates on the stream ``kp``)."""
    for q in range(gg):
        perm[q] = q
    for q in range(gg - 1, 0, -1):
        r_ = int(uniform(kp, q) * (q + 1))
        if r_ > q:
            r_ = q
        tmp = perm[q]
        perm[q] = perm[r_]
        perm[r_] = tmp


@njit(cache=True, inline="always")
def _gen_chunk(pixels, p0, p1, sampling, film, pupil, pos, dirs, w, st, perm):
    """Camera rays for pixels / receptor boxes [p0, p1) into chunk buffers.

    ``pixels`` = (centers, halfs, ids); ``sampling`` = (samples per pixel, strata side,
    seed, pass, rotate the pupil mask to the film point's azimuth, (n_image/n_object)^2);
    ``film`` = (curvature, 1 + conic, z, rear-element z); ``pupil`` = the exit-pupil mask
    (:meth:`PupilMask.packed`). The film point is jittered over the box, the pupil point
    stratified over the bin's passing cells of the mask. ``pos``, ``dirs`` (3, m) are
    written in the *reversed system's* frame (camera z mirrored), ready for the core kernel;
    ``w`` gets the radiometric weight, ``st`` ALIVE or VIGNETTED (no pupil cell: never
    traced). One function over the whole chunk (inlined into :func:`_render_chunk`) at 88
    lines on purpose: it is the per-sample hot loop, and splitting its body would carry
    its 20 locals through a call."""
    centers, halfs, ids = pixels
    nsamp, g, seed, pass_id, symmetric_rot, n2 = sampling
    img_c, img_k, img_z, rear_z = film
    cells, offs, half, cellmm, gridn, rmax = pupil
    gg = g * g
    nb = offs.shape[0] - 1
    j = 0
    for p in range(p0, p1):
        cx = centers[p, 0]
        cy = centers[p, 1]
        hx = halfs[p, 0]
        hy = halfs[p, 1]
        # pixel strata and pupil strata are paired by a random permutation per pixel and
        # pass (a fixed pairing would sample only gg of the gg^2 stratum pairs: biased)
        kpre = key_prefix(seed, ids[p])
        _shuffle(perm, gg, key_from(kpre, pass_id * 1000003 + 999983))
        for k in range(nsamp):
            kk = key_from(kpre, pass_id * 1000003 + k)
            if k < gg:
                cell = k
                a = ((cell % g) + uniform(kk, 0)) / g
                b = ((cell // g) + uniform(kk, 1)) / g
            else:
                cell = -1
                a = uniform(kk, 0)
                b = uniform(kk, 1)
            fx = cx + (2.0 * a - 1.0) * hx
            fy = cy + (2.0 * b - 1.0) * hy
            fz, nx, ny, nz = image_sag(img_c, img_k, fx, fy)
            fz += img_z
            pos[0, j] = fx
            pos[1, j] = fy
            pos[2, j] = -fz
            dirs[0, j] = 0.0
            dirs[1, j] = 0.0
            dirs[2, j] = 1.0
            w[j] = 0.0
            st[j] = VIGNETTED
            r = math.sqrt(fx * fx + fy * fy)
            ib = int(r / rmax * nb)
            if ib < nb:
                c0 = offs[ib]
                ncell = offs[ib + 1] - c0
                area = ncell * cellmm * cellmm
                if ncell > 0:
                    # the pupil sample: stratified over this bin's passing cells (1-D over
                    # the raster-ordered list), paired with the pixel stratum by ``perm``
                    if cell >= 0:
                        u = (perm[cell] + uniform(kk, 2)) / gg
                    else:
                        u = uniform(kk, 2)
                    ci = int(u * ncell)
                    if ci >= ncell:
                        ci = ncell - 1
                    q = cells[c0 + ci]
                    ex = -half + ((q % gridn) + uniform(kk, 3)) * cellmm
                    ey = -half + ((q // gridn) + uniform(kk, 4)) * cellmm
                    if symmetric_rot and r > 0.0:
                        ca = fx / r
                        sa = fy / r
                        ex, ey = ca * ex - sa * ey, sa * ex + ca * ey
                    ddx = ex - fx
                    ddy = ey - fy
                    ddz = rear_z - fz
                    d2 = ddx * ddx + ddy * ddy + ddz * ddz
                    nn = math.sqrt(d2)
                    ddx /= nn
                    ddy /= nn
                    ddz /= nn
                    dirs[0, j] = ddx
                    dirs[1, j] = ddy
                    dirs[2, j] = -ddz
                    cos_f = abs(ddx * nx + ddy * ny + ddz * nz)
                    w[j] = cos_f * abs(ddz) * area / d2 * n2
                    st[j] = ALIVE
            j += 1


@njit(cache=True, inline="always")
def _accumulate_chunk(p0, p1, nsamp, w, st, L, hit, acc):
    """Accumulate the shaded chunk (radiance ``L`` per ray) per pixel / receptor into
    ``acc`` = (sums, squared sums, counts, vignetted counts, scene-hit counts)."""
    out_sum, out_sum2, out_n, out_vig, out_hit = acc
    j = 0
    for p in range(p0, p1):
        s1 = 0.0
        s2 = 0.0
        vig = 0
        hitc = 0
        for _k in range(nsamp):
            if st[j] != ALIVE:
                vig += 1
            else:
                if hit[j] != 0:
                    hitc += 1
                v = L[j] * w[j]
                s1 += v
                s2 += v * v
            j += 1
        out_sum[p] += s1
        out_sum2[p] += s2
        out_n[p] += nsamp
        out_vig[p] += vig
        out_hit[p] += hitc


@njit(cache=True)
def _render_chunk(p0, p1, pixels, sampling, optics, film, pupil, scene, acc):
    """One chunk of :func:`_render_kernel`: pixels [p0, p1). A separate (serially compiled)
    function: the same code inlined into a ``prange`` body ran 1.8x slower."""
    nsamp, g = sampling[0], sampling[1]
    m = (p1 - p0) * nsamp
    pos = np.empty((3, m))
    dirs = np.empty((3, m))
    opl = np.zeros(m)
    w = np.empty(m)
    st = np.empty(m, np.uint8)
    perm = np.empty(g * g, np.int64)
    _gen_chunk(pixels, p0, p1, sampling, film, pupil, pos, dirs, w, st, perm)
    trace_chunk(optics, np.int64(0), m, pos, dirs, opl, st)  # not a literal: one signature
    L = np.empty(m)
    hit = np.empty(m, np.uint8)
    shade_chunk(scene, np.int64(0), m, pos, dirs, st, True, L, hit)  # one signature
    _accumulate_chunk(p0, p1, nsamp, w, st, L, hit, acc)


@njit(cache=True, nogil=True)
def _render_chunks(first, stop, step, pixels, sampling, optics, film, pupil, scene, acc):
    """Chunks ``range(first, stop, step)`` of :func:`_render_kernel`, serially."""
    nsamp, seed, pass_id, symmetric_rot, n2 = sampling
    chunk_sampling = (nsamp, _strata(nsamp), seed, pass_id, symmetric_rot, n2)
    npx = pixels[0].shape[0]
    chunk = max(1, CHUNK_RAYS // nsamp)
    for ch in range(first, stop, step):
        p0 = ch * chunk
        p1 = min(npx, p0 + chunk)
        _render_chunk(p0, p1, pixels, chunk_sampling, optics, film, pupil, scene, acc)


#: callables run (once each) before the render kernel next runs
#: (:func:`vrr_clinic.render.precompile.start` puts its wait here)
BEFORE_KERNEL: list = []


def _render_kernel(pixels, sampling, optics, film, pupil, scene, acc):
    """Trace ``nsamp`` camera rays for each pixel / receptor box of ``pixels`` = (centers,
    halfs, global ids), accumulating into ``acc`` irradiance sums, squared sums, counts,
    vignetted and scene-hit counts. ``sampling`` = (nsamp, seed, pass, rotate the pupil
    mask, (n_image/n_object)^2); ``optics``: the reversed system and its run table
    (:attr:`OpticsPath.back_optics`); ``film``: :attr:`OpticsPath.film`; ``pupil``:
    :meth:`PupilMask.packed`; ``scene``: :meth:`Scene.packed`.

    Pixels are processed in chunks of about :data:`CHUNK_RAYS` rays (parallel over chunks,
    :func:`vrr_clinic.threads.run_chunks`); each chunk's rays are generated into
    struct-of-arrays buffers, traced backward through the optics by the core (the core's
    surface-outer block kernel for its quadric runs, see :func:`optics_path.trace_chunk`),
    then shaded. A chunk writes only its own pixels' accumulators."""
    while BEFORE_KERNEL:  # e.g. wait for a first run's kernel compiled by a second process
        BEFORE_KERNEL.pop()()
    nsamp = int(sampling[0])
    chunk = max(1, CHUNK_RAYS // nsamp)
    nch = (pixels[0].shape[0] + chunk - 1) // chunk
    run_chunks(_render_chunks, nch, pixels, sampling, optics, film, pupil, scene, acc)


# ======================================================================================
# the render, from Python


def _check_options(cam: Camera, spp: int, mosaic: str) -> None:
    if spp < 1 or spp > 65536:
        raise UserError(f"--spp must be between 1 and 65536, got {spp}")
    if mosaic not in ("grid", "cones"):
        raise UserError(f"--mosaic must be 'cones' or 'grid', got {mosaic!r}")
    if mosaic == "cones" and not cam.is_eye:
        raise UserError("--mosaic cones needs an eye camera (the mosaic is retinal)")


def _missed_shows(scene: Scene) -> str:
    """What a ray that misses every primitive and the light field's window shows."""
    if scene.env_luminance > 0:
        return f"the environment ({scene.env_luminance:g} cd/m2)"
    return "black (the scene has no environment)"


def partial_result_warning(res: dict, scene: Scene, threshold: float = 0.25) -> str | None:
    """The warning for a render most of whose rays found nothing of the scene: more than
    ``threshold`` of them left a light field's window (or, in a scene without an
    environment, missed every primitive); None otherwise (a scene with an environment
    shows it on purpose where there is no geometry)."""
    f = float(res.get("missed_fraction", 0.0))
    if f <= threshold:
        return None
    if scene.light_field is not None:
        return (f"{100 * f:.0f} % of the rays left the light field's window (and missed every "
                f"primitive); they show {_missed_shows(scene)}: widen the light field "
                "(--uv-size-m, --st-size-m) or narrow --fov-deg")
    if not scene.env_luminance > 0:
        return (f"{100 * f:.0f} % of the rays missed every primitive of the scene and show "
                "black")
    return None


def _accumulators(n: int) -> tuple:
    """Zeroed (sums, squared sums, counts, vignetted counts, hit counts) for n pixels."""
    return (np.zeros(n), np.zeros(n), np.zeros(n, np.int64), np.zeros(n, np.int64),
            np.zeros(n, np.int64))


def _stderr(acc: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel mean and standard error of the mean from the accumulators."""
    s_sum, s_sum2, s_n = acc[0], acc[1], acc[2]
    mean = s_sum / np.maximum(s_n, 1)
    var = np.maximum(s_sum2 / np.maximum(s_n, 1) - mean ** 2, 0.0)
    return mean, np.sqrt(var / np.maximum(s_n, 1))


def _trace_pixels(cam: Camera, scene: Scene, centers, halfs, spp: int, seed: int,
                  adaptive: float, pupil: tuple) -> tuple[tuple, int, int]:
    """Both passes of camera rays: (accumulators, passes, pixels of the second pass)."""
    p = cam.path
    n = centers.shape[0]
    acc = _accumulators(n)
    n2 = (p.n_image / p.n_object) ** 2
    sym = True  # bounds are stored at the reference azimuth; always rotate
    packed_scene = scene.packed()
    _render_kernel((np.ascontiguousarray(centers), np.ascontiguousarray(halfs),
                    np.arange(n, dtype=np.int64)), (spp, seed, 0, sym, n2),
                   p.back_optics, p.film, pupil, packed_scene, acc)
    if not (adaptive > 0 and spp >= 2):
        return acc, 1, 0
    _, se = _stderr(acc)
    k = int(round(adaptive * n))
    if k <= 0 or not np.any(se > 0):
        return acc, 1, 0
    sel = np.argsort(se)[-k:]
    sel = sel[se[sel] > 0]
    if not sel.size:
        return acc, 1, 0
    extra = _accumulators(sel.size)
    _render_kernel((np.ascontiguousarray(centers[sel]), np.ascontiguousarray(halfs[sel]),
                    sel.astype(np.int64)), (spp, seed, 1, sym, n2),
                   p.back_optics, p.film, pupil, packed_scene, extra)
    for total, more in zip(acc, extra, strict=True):
        total[sel] += more
    return acc, 2, int(sel.size)


def _point_emitters(cam: Camera, scene: Scene, fm: FilmMap, centers, halfs,
                    point_rays: int, seed: int, mosaic: str):
    """Light-trace every point emitter: (figures per emitter, film splat or None, receptor
    splat, rays traced)."""
    n = centers.shape[0]
    splat = np.zeros(n) if mosaic == "grid" else None
    recep_splat = np.zeros(n)
    stats = []
    rays = 0
    for em in scene.points:
        nside = max(16, int(point_rays))
        hits, wts, flux_unit = light_trace_point(cam, em[0], em[1:4], nside=nside,
                                                 seed=seed + 101)
        rays += nside * nside
        fig = spot_figures(cam, hits, wts)
        stats.append(fig)
        if fig["hits"]:
            flux = wts * flux_unit * float(em[4])
            if splat is not None:
                splat_film(cam, fm, hits, flux, splat)
            else:
                splat_receptors(centers, halfs, hits, flux, recep_splat)
    return stats, splat, recep_splat, rays


def _image(fm: FilmMap, mosaic: str, centers, mean, se, splat, recep_splat, out: dict):
    """The (H, W) irradiance image and its standard error from the per-pixel (or per-cone)
    means; for a mosaic the cone values resampled (nearest cone) and stored in ``out``."""
    width, height = fm.width, fm.height
    if mosaic == "cones":
        from .mosaic import resample_to_image

        vals = mean + recep_splat
        half_w = float(np.abs(fm.centers[:, 0]).max() + fm.halfs[:, 0].max())
        half_h = float(np.abs(fm.centers[:, 1]).max() + fm.halfs[:, 1].max())
        img = resample_to_image(centers, vals, width, height, half_w, half_h)
        # resample_to_image puts +y at row 0; the retina image is inverted in y
        img = img[::-1]
        err = resample_to_image(centers, se, width, height, half_w, half_h)[::-1]
        out["receptors"] = {"n": int(centers.shape[0]), "xy_mm": centers, "values": vals,
                            "stderr": se}
        return img, err
    img = mean.reshape(height, width)
    if splat is not None:
        img = img + splat.reshape(height, width)
    return img, se.reshape(height, width)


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
    _check_options(cam, spp, mosaic)
    t0 = jitclock.mark()
    fm = film_map(cam, width, height, fov_deg)
    if mosaic == "cones":
        _, centers, halfs = mosaic_map(cam, fm, seed=seed)
    else:
        centers, halfs = fm.centers, fm.halfs
    rmax = float(np.hypot(np.abs(centers[:, 0]) + halfs[:, 0],
                          np.abs(centers[:, 1]) + halfs[:, 1]).max()) * 1.001
    bounds, pmask = exit_pupil_bounds(cam, rmax, nbins=bounds_bins, grid=bounds_grid,
                                      return_mask=True)
    cam.bounds, cam.bounds_rmax_mm = bounds, rmax
    t_bounds = jitclock.since(t0)
    n = centers.shape[0]
    t1 = jitclock.mark()
    geometry = scene.n_primitives > 0 or scene.light_field is not None or (
        scene.env_luminance > 0)
    acc, passes, extra_px = _accumulators(n), 1, 0
    if geometry:
        acc, passes, extra_px = _trace_pixels(cam, scene, centers, halfs, spp, seed,
                                              adaptive, pmask.packed(rmax))
    t_trace = jitclock.since(t1)
    mean, se = _stderr(acc)
    s_n, s_vig = acc[2], acc[3]
    trace_rays = int(s_n.sum()) if geometry else 0
    reached = int(s_n.sum() - s_vig.sum()) if geometry else 0  # rays that left the optics
    t2 = jitclock.mark()
    point_stats, splat, recep_splat, point_rays_traced = _point_emitters(
        cam, scene, fm, centers, halfs, point_rays, seed, mosaic)
    t_points = jitclock.since(t2)
    out: dict = {}
    img, err = _image(fm, mosaic, centers, mean, se, splat, recep_splat, out)
    total = jitclock.since(t0)
    rays = trace_rays + point_rays_traced
    out.update({
        "image": img, "stderr": err,
        "seconds": total, "seconds_trace": t_trace, "seconds_bounds": t_bounds,
        "seconds_points": t_points,
        "rays": rays, "camera_rays": trace_rays,
        "rays_per_s": (trace_rays / t_trace if t_trace > 0 and trace_rays else
                       rays / max(total, 1e-9)),
        "vignetted_fraction": float(s_vig.sum() / max(1, s_n.sum())) if geometry else 0.0,
        "samples": {"spp": spp, "passes": passes, "adaptive_pixels": extra_px,
                    "total": trace_rays, "per_pixel_mean": float(s_n.mean()) if n else 0.0},
        "relative_stderr": float(np.sum(se) / max(np.sum(np.abs(mean)), 1e-300)),
        "accel": scene.accel, "primitives": scene.n_primitives,
        "film": fm.scale, "map": fm.kind, "mosaic": mosaic,
        "optics": "core trace kernel (reversed system)",
        "pupil_bounds_bins": int(bounds.shape[0]),
        "pupil_bounds_empty_bins": int(np.sum(bounds[:, 1] <= bounds[:, 0])),
        "points": point_stats,
        # of the rays that left the optics into the scene: those that hit no primitive and
        # no light field (outside its (u, v) or (s, t) window): they see the environment
        "missed_fraction": (float((reached - int(acc[4].sum())) / reached) if reached
                            else 0.0),
        "missed_shows": _missed_shows(scene),
    })
    if scene.is_single_point_emitter and point_stats:
        out["rms_spot_arcmin"] = point_stats[0]["rms_spot_arcmin"]
        out["rms_spot_mm"] = point_stats[0]["rms_spot_mm"]
        out["geometric_strehl"] = point_stats[0]["geometric_strehl_0.25arcmin"]
    return out
