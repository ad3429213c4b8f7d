"""The camera's optics: one core system, packed forward and reversed for the render kernels.

The render stage traces camera rays *backward*, from the film or retina out into the scene,
and light from point emitters *forward*. Both go through the core's single sequential trace:
chunk by chunk from the render's numba kernels with :func:`trace_chunk` (the core's
vectorised block kernel :func:`vrr_clinic.optics.kernel.quadric_block` for runs of quadric
surfaces, its per-ray :func:`~vrr_clinic.optics.kernel.trace_ray` for the rest), and
:func:`~vrr_clinic.optics.kernel.trace_kernel` for batches from Python:

* forward: ``system.pack(λ)`` of the camera system itself, ending with its film / retina
  (the image surface stops the rays and vignettes them outside its semi-diameter);
* backward: ``reversed_system(system).pack(λ)``, the system mirrored z → −z (sags negated,
  general sags through ``surfaces.Flipped``, gradient-index gaps re-expressed from their
  other end). A camera ray at (x, y, z) with direction (dx, dy, dz) in the camera frame is
  (x, y, −z), (dx, dy, −dz) in the reversed frame; the helpers here mirror on the way in and
  out, so the render kernels only ever see the camera frame.

Every surface kind of the core works (planes, conics, biconics, Zernike / bump composite
sags, B-spline measured corneas, ideal sphero-cylindrical lenses, decentred surfaces, GRIN
media) with the core's exact intersections. Render-specific parts stay here: the film /
retina description (:func:`image_sag`), the rear / front element positions for exit-pupil
bounds and forward sampling, and the rotational-symmetry flag. Tilted surfaces and mirrors
raise a one-line UserError (the exit-pupil sampling assumes a refracting, untilted camera).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit, types
from numba.extending import overload

from ..errors import UserError
from ..optics.conic import conic_sag_clamped
from ..optics.kernel import (
    _idx_00,
    _idx_01,
    _idx_10,
    _idx_11,
    quadric_block,
    quadric_only,
    trace_features,
    trace_kernel,
    trace_ray,
    trace_runs,
)
from ..optics.kernel_layout import ALIVE, FAILED, MISSED, TIR, VIGNETTED

__all__ = ["ALIVE", "MISSED", "VIGNETTED", "TIR", "FAILED", "OpticsPath", "optics_path",
           "trace_chunk", "chunk_runs", "build_tag", "image_sag", "trace_back", "trace_forward",
           "trace_back_one", "trace_fwd_one", "no_record"]


def no_record() -> np.ndarray:
    """The kernel's ``rec`` argument for "no per-surface hit record" (numba kernels build
    theirs with ``np.zeros((0, 3, 0))``; it must be a writable array)."""
    return np.zeros((0, 3, 0))


# ======================================================================================
# per-ray and batch helpers around the core kernel (camera frame in, camera frame out)

#: the core's per-ray trace (:data:`vrr_clinic.optics.kernel.trace_ray`, the same Python
#: function) compiled for inlining into the render kernels: identical results, 15-35 % less
#: call overhead per ray than calling the separately compiled dispatcher. NB: numba's cache
#: does not notice edits of kernel.py in the render kernels (this inlined copy and the
#: linked-in ``quadric_block``); delete render/__pycache__/*.nbi/*.nbc after them.
_trace_ray = njit(inline="always", error_model="numpy")(trace_ray.py_func)


@njit(cache=True)
def trace_back_one(system, px, py, pz, dx, dy, dz, rec):
    """Trace one camera ray (camera frame) backward through the reversed system ``system``
    (its ``pack(λ)`` tuple).

    Returns (px, py, pz, dx, dy, dz, status) in the camera frame; a non-finite result
    becomes ``FAILED``; a stopped ray keeps the state it had where it stopped. ``rec``:
    ``np.zeros((0, 3, 0))``."""
    kinds, params, aux, n_med, grin = system
    qx, qy, qz, ex, ey, ez, _, st = _trace_ray(kinds, params, aux, n_med, grin, 0,
                                               kinds.shape[0], px, py, -pz, dx, dy, -dz,
                                               0.0, rec, 0)
    if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)
            and math.isfinite(ex) and math.isfinite(ey) and math.isfinite(ez)):
        return px, py, pz, dx, dy, dz, FAILED
    return qx, qy, -qz, ex, ey, -ez, st


# The per-ray runs of a chunk go through the core's per-ray trace built for what those runs
# contain (kernel.trace_features): a zero-length "build tag" array in the optics tuple says
# which, by its dtype, so numba compiles the render kernels for that build only (a lens
# table of conics: no per-ray code at all; a measured cornea: no GRIN stepper).
_TAG_DTYPES = {None: np.uint8, (False, False): np.int8, (False, True): np.int16,
               (True, False): np.int32, (True, True): np.int64}


def build_tag(packed, runs: np.ndarray) -> np.ndarray:
    """The build tag of a packed system's run table (see :func:`trace_chunk`)."""
    kinds, _, _, _, grin = packed
    slow = [(int(a), int(b)) for a, b, f in runs if not f]
    if not slow:
        return np.zeros(0, _TAG_DTYPES[None])
    feats = [trace_features(kinds, grin, a, b) for a, b in slow]
    key = (any(f[0] for f in feats), any(f[1] for f in feats))
    return np.zeros(0, _TAG_DTYPES[key])


def _per_ray_run(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st,
                 rec):
    """Rays [lo, hi) through surfaces [a, b) by the per-ray trace build ``tag`` names (numba
    only: see the overload below)."""
    raise NotImplementedError("numba-only")


def _run_none(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec):
    return


def _run_00(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec):
    for i in range(lo, hi):
        # int64 whatever the caller's index type (a prange gives uint64): one signature
        _idx_00(np.int64(i), kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec)


def _run_01(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec):
    for i in range(lo, hi):
        _idx_01(np.int64(i), kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec)


def _run_10(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec):
    for i in range(lo, hi):
        _idx_10(np.int64(i), kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec)


def _run_11(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec):
    for i in range(lo, hi):
        _idx_11(np.int64(i), kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st, rec)


@overload(_per_ray_run)
def _per_ray_run_ol(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st,
                    rec):
    return {types.uint8: _run_none, types.int8: _run_00, types.int16: _run_01,
            types.int32: _run_10, types.int64: _run_11}.get(tag.dtype)


@njit(cache=True, inline="always", error_model="numpy")
def trace_chunk(optics, lo, hi, pos, dirs, opl, st):
    """Trace rays [lo, hi) of chunk buffers in place through a packed system, run by run:
    ``optics`` is ``(kinds, params, aux, n_med, grin, runs, tag)``, a system's ``pack(λ)``
    tuple, its (R, 3) int64 run table of surface ranges ``(a, b, fast)`` from
    :func:`chunk_runs` (the core's :func:`vrr_clinic.optics.kernel.trace_runs`) and its
    :func:`build_tag` (:attr:`OpticsPath.back_optics` and friends hold them). Fast runs
    (untilted conics, planes, ideal lenses in homogeneous media) go through the core's
    surface-outer, vectorised block kernel
    (:func:`vrr_clinic.optics.kernel.quadric_block`), the others (GRIN media, general sags
    such as a measured cornea, decentred surfaces ...) through the core's per-ray trace,
    ray by ray, in the build for what they contain. Same results as the per-ray trace
    through the whole system (the core keeps the two bit-identical).

    ``pos``, ``dirs``: (3, N) in the *system's* frame (for the reversed system: camera-frame
    z already mirrored); ``opl`` (N,) accumulates; ``st`` (N,) uint8: only ``ALIVE`` rays
    are traced; a non-finite result becomes ``FAILED``."""
    kinds, params, aux, n_med, grin, runs, tag = optics
    rec = np.zeros((0, 3, 0))
    for r in range(runs.shape[0]):
        a = runs[r, 0]
        b = runs[r, 1]
        if runs[r, 2] != 0:
            quadric_block(kinds, params, n_med, a, b, lo, hi, pos, dirs, opl, st)
            continue
        _per_ray_run(tag, lo, hi, kinds, params, aux, n_med, grin, a, b, pos, dirs, opl, st,
                     rec)


def chunk_runs(packed, start: int = 0, stop: int | None = None) -> np.ndarray:
    """The (R, 3) int64 run table ``(a, b, fast)`` of surfaces [start, stop) of a packed
    system (``system.pack(λ)``) for :func:`trace_chunk`: the core's
    :func:`vrr_clinic.optics.kernel.trace_runs` (ends at the first image surface)."""
    kinds, params, _, _, grin = packed
    stop = kinds.shape[0] if stop is None else stop
    runs = trace_runs(kinds, params, grin, start, stop) if stop > start else []
    out = np.zeros((len(runs), 3), dtype=np.int64)
    for r, (a, b, fast) in enumerate(runs):
        out[r] = (a, b, 1 if fast else 0)
    return out


def quadric_flag(packed, start: int = 0, stop: int | None = None) -> bool:
    """Whether surfaces [start, stop) of a packed system (``system.pack(λ)``) all take the
    core's block kernel (:func:`vrr_clinic.optics.kernel.quadric_only`)."""
    kinds, params, _, _, grin = packed
    stop = kinds.shape[0] if stop is None else stop
    return quadric_only(kinds, params, grin, start, stop)


@njit(cache=True)
def trace_fwd_one(system, stop, px, py, pz, dx, dy, dz, rec):
    """Trace one ray forward through surfaces [0, stop) of the camera system ``system`` (its
    ``pack(λ)`` tuple; ``stop`` = all surfaces including the image: the ray ends on the film
    / retina)."""
    kinds, params, aux, n_med, grin = system
    qx, qy, qz, ex, ey, ez, _, st = _trace_ray(kinds, params, aux, n_med, grin, 0, stop,
                                               px, py, pz, dx, dy, dz, 0.0, rec, 0)
    if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz)
            and math.isfinite(ex) and math.isfinite(ey) and math.isfinite(ez)):
        return px, py, pz, dx, dy, dz, FAILED
    return qx, qy, qz, ex, ey, ez, st


def trace_back(path: OpticsPath, pos: np.ndarray, dirs: np.ndarray):
    """Batch backward trace from Python (core ``trace_kernel`` on the reversed system).

    ``pos``, ``dirs``: (3, N) in the camera frame. Returns (pos, dirs, status) in the
    camera frame (new arrays)."""
    p = np.array(pos, dtype=np.float64, copy=True)
    d = np.array(dirs, dtype=np.float64, copy=True)
    p[2] *= -1.0
    d[2] *= -1.0
    n = p.shape[1]
    st = np.zeros(n, np.uint8)
    trace_kernel(path.back, 0, path.back[0].shape[0], p, d, np.zeros(n), st, no_record())
    p[2] *= -1.0
    d[2] *= -1.0
    return p, d, st


def trace_forward(path: OpticsPath, pos: np.ndarray, dirs: np.ndarray,
                  to_image: bool = True):
    """Batch forward trace from Python through the camera system (to the film / retina with
    ``to_image``, else to just after the last refracting surface)."""
    p = np.array(pos, dtype=np.float64, copy=True)
    d = np.array(dirs, dtype=np.float64, copy=True)
    n = p.shape[1]
    st = np.zeros(n, np.uint8)
    stop = path.n_surfaces + (1 if to_image else 0)
    trace_kernel(path.fwd, 0, stop, p, d, np.zeros(n), st, no_record())
    return p, d, st


@njit(cache=True, inline="always")
def image_sag(c, kk, x, y):
    """Sag of the image surface (conic, clamped at its rim) at (x, y) and its unit normal
    facing the lens."""
    if c == 0.0:
        return 0.0, 0.0, 0.0, -1.0
    z = conic_sag_clamped(c, kk, x * x + y * y)
    nx = c * x
    ny = c * y
    nz = c * kk * z - 1.0
    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    return z, nx * inv, ny * inv, nz * inv


# ======================================================================================
# packing


@dataclass
class OpticsPath:
    """Packed forward and reversed systems plus the film / retina and element geometry."""

    back: tuple                 # reversed_system(system).pack(λ): film side first, no image
    fwd: tuple                  # system.pack(λ): scene -> film, the image surface last
    back_system: object         # the reversed SequentialSystem (camera frame mirrored)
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
    n_surfaces: int             # surfaces before the image surface
    back_quadric: bool = False  # the whole reversed system takes the core's block kernel
    fwd_quadric: bool = False   # the whole forward system (to the image) takes it
    back_runs: np.ndarray | None = None      # trace_chunk run tables: reversed system,
    fwd_runs: np.ndarray | None = None       # forward to the film / retina,
    fwd_exit_runs: np.ndarray | None = None  # forward to just after the last surface

    @property
    def back_optics(self) -> tuple:
        """The reversed system for :func:`trace_chunk`: its packed arrays, run table and
        build tag."""
        return self.back + (self.back_runs, build_tag(self.back, self.back_runs))

    @property
    def fwd_optics(self) -> tuple:
        """The camera system to the film / retina for :func:`trace_chunk`."""
        return self.fwd + (self.fwd_runs, build_tag(self.fwd, self.fwd_runs))

    @property
    def fwd_exit_optics(self) -> tuple:
        """The camera system to just after its last surface for :func:`trace_chunk`."""
        return self.fwd + (self.fwd_exit_runs, build_tag(self.fwd, self.fwd_exit_runs))

    @property
    def film(self) -> tuple:
        """(curvature 1/mm, 1 + conic, vertex z, rear-element z) of the film / retina, the
        tuple the render kernels take."""
        return (self.image_curvature, self.image_kk, self.image_z_mm, self.rear_z_mm)


def _general(surface):
    """A conic as a general sag (Newton intersection path of the kernel), for testing."""
    from ..optics.surfaces import CompositeSag, Conic

    if isinstance(surface, Conic) and surface.radius_mm not in (0, None) and \
            math.isfinite(surface.radius_mm):
        return CompositeSag(surface)
    return surface


def optics_path(system, wavelength_nm: float, general_sags: bool = False) -> OpticsPath:
    """Pack a system ending with its ``image`` surface (film or retina) for the kernels.

    ``general_sags``: trace every curved conic through the kernel's general-sag (Newton)
    path instead of its analytic quadratic — a second method, for tests."""
    from ..optics.surfaces import CompositeSag, Conic, IdealLens, Plane
    from ..optics.system import reversed_system

    ifs = system.interfaces
    if ifs[-1].interaction != "image":
        raise UserError("the camera system must end with its film or retina (an image surface)")
    for itf in ifs:
        if tuple(itf.tilt_deg) != (0.0, 0.0):
            raise UserError(f"surface {itf.name or '?'}: tilted surfaces are not supported by "
                            "the retina tracer yet")
    for itf in ifs[:-1]:
        if itf.interaction not in ("refract", "pass"):
            raise UserError(f"surface {itf.name or '?'}: interaction {itf.interaction!r} is "
                            "not supported by the retina tracer")
    if general_sags:
        system = replace(system, interfaces=tuple(
            replace(i, surface=_general(i.surface)) for i in ifs[:-1]) + (ifs[-1],))
        ifs = system.interfaces
    wl = float(wavelength_nm)
    try:
        back_system = reversed_system(system, include_image=False)
        fwd = system.pack(wl)
        back = back_system.pack(wl)
    except ValueError as exc:
        raise UserError(f"cannot trace {system.name}: {exc}") from None
    media = system.media()
    n = np.array([m.index(wl) for m in media], dtype=np.float64)
    zv = np.asarray(system.vertex_z_mm, dtype=np.float64)
    ns = len(ifs) - 1
    img = ifs[-1]
    if tuple(img.decenter_mm) != (0.0, 0.0):
        raise UserError("the film / retina must be centred and untilted")
    if isinstance(img.surface, Conic) and img.surface.radius_mm not in (0, None) and \
            math.isfinite(img.surface.radius_mm):
        c_img, kk_img = 1.0 / img.surface.radius_mm, 1.0 + img.surface.conic
    elif isinstance(img.surface, (Plane, Conic)):
        c_img, kk_img = 0.0, 1.0
    else:
        raise UserError("the film / retina must be a plane, sphere or conic")

    def symmetric_surface(itf) -> bool:
        s = itf.surface
        if tuple(itf.decenter_mm) != (0.0, 0.0):
            return False
        if isinstance(s, IdealLens):
            return s.power_xy_D == 0.0 and s.power_xx_D == s.power_yy_D
        if isinstance(s, CompositeSag):   # a conic traced as a general sag
            return isinstance(s.base, Conic) and not s.zernike and not s.bumps
        return isinstance(s, (Plane, Conic))

    symmetric = all(symmetric_surface(i) for i in ifs[:-1])

    def sd(i):
        v = float(ifs[i].semi_diameter_mm)
        return v if math.isfinite(v) else 30.0

    return OpticsPath(
        back=back, fwd=fwd, back_system=back_system,
        image_z_mm=float(zv[-1]), image_curvature=float(c_img), image_kk=float(kk_img),
        image_sd_mm=float(img.semi_diameter_mm), n_image=float(n[-1]), n_object=float(n[0]),
        rear_z_mm=float(zv[ns - 1]), rear_sd_mm=sd(ns - 1), front_z_mm=float(zv[0]),
        front_sd_mm=sd(0), symmetric=bool(symmetric), wavelength_nm=wl, n_surfaces=ns,
        back_quadric=quadric_flag(back), fwd_quadric=quadric_flag(fwd),
        back_runs=chunk_runs(back), fwd_runs=chunk_runs(fwd, 0, ns + 1),
        fwd_exit_runs=chunk_runs(fwd, 0, ns))
