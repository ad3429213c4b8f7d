"""Shading of the render scenes: the radiance along a ray and what it hit.

Surfaces are self-luminous Lambertian emitters: a primitive's ``luminance`` (cd/m^2) times
its texture's relative value (:mod:`vrr_clinic.render.textures`). A ray that misses all
geometry queries the optional two-plane light field (:mod:`vrr_clinic.render.lfkernel`),
then the environment (a constant, or an equirectangular texture). :func:`shade_chunk` shades
a chunk of camera rays at once (the render kernel's call), :func:`shade_ray` one ray,
:func:`radiance` a batch from Python.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import overload

from .intersect import BVH_STACK, hit_disk, hit_plane, hit_sphere, hit_triangle, nearest_hit
from .lfkernel import lf_query
from .textures import tex_lookup

__all__ = ["HIT_NONE", "HIT_GEOMETRY", "HIT_LIGHT_FIELD", "shade_ray", "shade_chunk",
           "nearest_hit_of", "radiance"]

HIT_NONE = 0
HIT_GEOMETRY = 1
HIT_LIGHT_FIELD = 2


@njit(cache=True, inline="always")
def _unpack(scene):
    """The arrays of a packed scene (:meth:`Scene.packed`), unpacked once per chunk or ray:
    the per-ray functions take them one by one (see :mod:`vrr_clinic.render.intersect`)."""
    return (scene[0], scene[1], scene[2], scene[3], scene[4], scene[5], scene[6], scene[7],
            scene[8], scene[9], scene[10], scene[11], scene[12], scene[13][0] != 0,
            scene[14], scene[15], scene[16], scene[17][0], int(scene[17][1]), scene[18],
            scene[19], scene[20])


# ------------------------------------------------------------------- feature gates
# A packed scene ends with its feature tags (:func:`vrr_clinic.render.scene.scene_features`:
# True when the scene has the feature, None when not). Each gate below
# is a numba-only function whose overload compiles to the feature's code for a present tag
# and to a constant for an absent one, so the render kernel is typed and compiled for what
# the scene contains. An absent feature's code is never reached (no primitive of that
# kind, no light field, no environment map), so every build gives the full build's numbers.


def _hit_gate(hit):
    """A gate for one primitive kind's intersection ``hit`` (distance, -1 for no hit)."""

    def gate(tag, A, i, ox, oy, oz, dx, dy, dz):
        raise NotImplementedError("numba-only")

    def some(tag, A, i, ox, oy, oz, dx, dy, dz):
        return hit(A, i, ox, oy, oz, dx, dy, dz)

    def none(tag, A, i, ox, oy, oz, dx, dy, dz):
        return -1.0

    @overload(gate, inline="always")
    def _ol(tag, A, i, ox, oy, oz, dx, dy, dz):
        return some if not isinstance(tag, types.NoneType) else none

    return gate


_hit_plane, _hit_sphere, _hit_triangle, _hit_disk = (
    _hit_gate(h) for h in (hit_plane, hit_sphere, hit_triangle, hit_disk))


def _light_field(tag, ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data):
    """:func:`lf_query` for a scene with a light field, -1.0 (missed) otherwise."""
    raise NotImplementedError("numba-only")


def _lf_some(tag, ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data):
    return lf_query(ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data)


def _lf_none(tag, ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data):
    return -1.0


@overload(_light_field, inline="always")
def _light_field_ol(tag, ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data):
    return _lf_some if not isinstance(tag, types.NoneType) else _lf_none


def _env_map(tag, image, env_L, env_tex, dx, dy, dz, tex_meta, tex_dark, tex_pix):
    """The equirectangular environment map's radiance for a scene that has one (numba only:
    see the overload)."""
    raise NotImplementedError("numba-only")


def _env_some(tag, image, env_L, env_tex, dx, dy, dz, tex_meta, tex_dark, tex_pix):
    # equirectangular: centre of the map straight ahead, longitude to the viewer's right
    vx = -dx
    vz = -dz
    lon = np.arctan2(vx, vz)
    lat = np.arcsin(max(-1.0, min(1.0, dy)))
    return env_L * tex_lookup(image, env_tex, 0.5 + lon / (2 * np.pi), 0.5 + lat / np.pi,
                              tex_meta, tex_dark, tex_pix)


def _env_none(tag, image, env_L, env_tex, dx, dy, dz, tex_meta, tex_dark, tex_pix):
    return env_L  # not reached: a scene without a map has env_tex < 0


@overload(_env_map, inline="always")
def _env_map_ol(tag, image, env_L, env_tex, dx, dy, dz, tex_meta, tex_dark, tex_pix):
    return _env_some if not isinstance(tag, types.NoneType) else _env_none


def _plane_hit_radiance(tag, image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta,
                        tex_dark, tex_pix):
    """:func:`_plane_radiance` for a scene with planes (numba only: see the overload)."""
    raise NotImplementedError("numba-only")


def _plane_some(tag, image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta, tex_dark,
                tex_pix):
    return _plane_radiance(image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta,
                           tex_dark, tex_pix)


def _plane_none(tag, image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta, tex_dark,
                tex_pix):
    return 0.0  # not reached: the scene has no plane


@overload(_plane_hit_radiance, inline="always")
def _plane_hit_radiance_ol(tag, image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta,
                           tex_dark, tex_pix):
    return _plane_some if not isinstance(tag, types.NoneType) else _plane_none


# ------------------------------------------------------------------- shading


@njit(cache=True)
def _plane_radiance(image, planes, ptex, i, t, ox, oy, oz, dx, dy, dz, tex_meta, tex_dark,
                    tex_pix):
    """Radiance of textured plane ``i`` where the ray meets it at distance ``t`` (``image``:
    the scene's image-texture tag)."""
    qx = ox + t * dx - planes[i, 0]
    qy = oy + t * dy - planes[i, 1]
    qz = oz + t * dz - planes[i, 2]
    a = qx * planes[i, 3] + qy * planes[i, 4] + qz * planes[i, 5]
    b = qx * planes[i, 6] + qy * planes[i, 7] + qz * planes[i, 8]
    s = 0.5 * (a / planes[i, 9] + 1.0)
    tt = 0.5 * (b / planes[i, 10] + 1.0)
    return planes[i, 11] * tex_lookup(image, ptex[i], s, tt, tex_meta, tex_dark, tex_pix)


@njit(cache=True)
def _background(feat, env_L, env_tex, lf_meta, lf_n, lf_data, tex_meta, tex_dark, tex_pix,
                ox, oy, oz, dx, dy, dz):
    """Radiance of a ray that misses the geometry: the light field, else the environment.
    ``feat``: the scene's (light field, environment map, image textures) tags; for a scene
    with neither a light field nor a map this compiles to the constant environment."""
    L = _light_field(feat[0], ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data)
    if L >= 0.0:
        return L, 2
    if env_tex < 0:
        return env_L, 0
    return _env_map(feat[1], feat[2], env_L, env_tex, dx, dy, dz, tex_meta, tex_dark,
                    tex_pix), 0


@njit(cache=True, inline="always")
def _bg_tags(feat):
    """The (light field, environment map, image textures) tags of a scene's feature tags."""
    return (feat[4], feat[5], feat[6])


@njit(cache=True, inline="always")
def _shade(planes, ptex, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right, start,
           count, use_bvh, tex_meta, tex_dark, tex_pix, env_L, env_tex, lf_meta, lf_n,
           lf_data, feat, ox, oy, oz, dx, dy, dz, stack):
    """Radiance (cd/m^2) along a world-space ray, and what it hit (HIT_*). The scene's
    arrays one by one, as :func:`_unpack` gives them (see :mod:`.intersect` for why), and
    its feature tags ``feat``."""
    t, typ, i = nearest_hit(planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                            start, count, use_bvh, ox, oy, oz, dx, dy, dz, stack)
    if typ == 0:
        return _plane_hit_radiance(feat[0], feat[6], planes, ptex, i, t, ox, oy, oz, dx, dy,
                                   dz, tex_meta, tex_dark, tex_pix), 1
    if typ == 1:
        return spheres[i, 4], 1
    if typ == 2:
        return tris[i, 9], 1
    if typ == 3:
        return disks[i, 7], 1
    return _background(_bg_tags(feat), env_L, env_tex, lf_meta, lf_n, lf_data, tex_meta,
                       tex_dark, tex_pix, ox, oy, oz, dx, dy, dz)


@njit(cache=True)
def nearest_hit_of(scene, ox, oy, oz, dx, dy, dz):
    """Nearest primitive hit of packed ``scene``: (t, type, index); type -1 if nothing is
    hit."""
    (planes, _, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right, start, count, use_bvh,
     _, _, _, _, _, _, _, _) = _unpack(scene)
    return nearest_hit(planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                       start, count, use_bvh, ox, oy, oz, dx, dy, dz,
                       np.empty(BVH_STACK, dtype=np.int64))


@njit(cache=True)
def shade_ray(scene, ox, oy, oz, dx, dy, dz):
    """Radiance (cd/m^2) along a world-space ray, and what it hit (HIT_*)."""
    (planes, ptex, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right, start, count, use_bvh,
     tm, td, tp, env_L, env_tex, lfm, lfn, lfd) = _unpack(scene)
    return _shade(planes, ptex, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                  start, count, use_bvh, tm, td, tp, env_L, env_tex, lfm, lfn, lfd, scene[21],
                  ox, oy, oz, dx, dy, dz, np.empty(BVH_STACK, dtype=np.int64))


@njit(cache=True)
def _prim_hits(kinds, kind, A, i, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i):
    """Intersect primitive ``i`` of kind ``kind`` (its table ``A``) with every alive ray of
    the chunk, keeping the nearest hit per ray (primitive-outer: the arrays stay put
    while the rays stream through). ``kinds``: the scene's (plane, sphere, triangle, disk)
    tags: only the kinds it has are compiled."""
    for j in range(lo, hi):
        if st[j] != 0:
            continue
        ox = pos[0, j]
        oy = pos[1, j]
        oz = zs * pos[2, j]
        dx = dirs[0, j]
        dy = dirs[1, j]
        dz = zs * dirs[2, j]
        if kind == 0:
            t = _hit_plane(kinds[0], A, i, ox, oy, oz, dx, dy, dz)
        elif kind == 1:
            t = _hit_sphere(kinds[1], A, i, ox, oy, oz, dx, dy, dz)
        elif kind == 2:
            t = _hit_triangle(kinds[2], A, i, ox, oy, oz, dx, dy, dz)
        else:
            t = _hit_disk(kinds[3], A, i, ox, oy, oz, dx, dy, dz)
        q = j - lo
        if t > 0.0 and t < best_t[q]:
            best_t[q] = t
            best_typ[q] = kind
            best_i[q] = i


def _bvh_hits(flag, planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
              start, count, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i):
    """Nearest hits of the alive rays [lo, hi) by BVH traversal (numba only: the overload
    below compiles it for BVH scenes, whose flag array is int64, and to nothing for the
    others, int8)."""
    raise NotImplementedError("numba-only")


def _bvh_hits_none(flag, planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                   start, count, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i):
    return


def _bvh_hits_impl(flag, planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                   start, count, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i):
    stack = np.empty(BVH_STACK, dtype=np.int64)
    for j in range(lo, hi):
        if st[j] != 0:
            continue
        t, typ, i = nearest_hit(planes, spheres, tris, disks, ptyp, pidx, bmin, bmax,
                                left, right, start, count, True, pos[0, j], pos[1, j],
                                zs * pos[2, j], dirs[0, j], dirs[1, j],
                                zs * dirs[2, j], stack)
        best_t[j - lo] = t
        best_typ[j - lo] = typ
        best_i[j - lo] = i


@overload(_bvh_hits)
def _bvh_hits_ol(flag, planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right,
                 start, count, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i):
    return _bvh_hits_impl if flag.dtype == types.int64 else _bvh_hits_none


@njit(cache=True)
def shade_chunk(scene, lo, hi, pos, dirs, st, flip_z, L_out, hit_out):
    """Shade rays [lo, hi) of (3, N) chunk buffers whose status ``st`` is ALIVE (0) into
    ``L_out`` (radiance, cd/m^2) and ``hit_out`` (HIT_*); rays not alive get 0, 0.
    ``flip_z``: the buffers hold z mirrored (the reversed system's frame of the camera
    tracer). One call per chunk: the scene is unpacked once; small scenes are intersected
    primitive by primitive over the whole chunk, BVH scenes ray by ray. Same results as
    :func:`shade_ray` on each ray."""
    (planes, ptex, spheres, tris, disks, ptyp, pidx, bmin, bmax, left, right, start, count, use_bvh,
     tm, td, tp, env_L, env_tex, lfm, lfn, lfd) = _unpack(scene)
    feat = scene[21]
    zs = -1.0 if flip_z else 1.0
    m = hi - lo
    best_t = np.full(m, 1e300)
    best_typ = np.full(m, -1, dtype=np.int64)
    best_i = np.full(m, -1, dtype=np.int64)
    if not use_bvh:
        # the same order of tests as nearest_hit (first nearest hit wins ties)
        for k in range(ptyp.shape[0]):
            kind = ptyp[k]
            if kind == 0:
                table = planes
            elif kind == 1:
                table = spheres
            elif kind == 2:
                table = tris
            else:
                table = disks
            # one call site with a run-time kind: one compiled _prim_hits, not four
            _prim_hits((feat[0], feat[1], feat[2], feat[3]), kind, table, pidx[k], lo, hi, pos,
                       dirs, zs, st, best_t, best_typ, best_i)
    else:
        _bvh_hits(scene[13], planes, spheres, tris, disks, ptyp, pidx, bmin, bmax, left,
                  right, start, count, lo, hi, pos, dirs, zs, st, best_t, best_typ, best_i)
    for j in range(lo, hi):
        q = j - lo
        typ = best_typ[q]
        if st[j] != 0:
            L_out[j] = 0.0
            hit_out[j] = 0
        elif typ == 0:
            i = best_i[q]
            t = best_t[q]
            L_out[j] = _plane_hit_radiance(feat[0], feat[6], planes, ptex, i, t, pos[0, j],
                                           pos[1, j], zs * pos[2, j], dirs[0, j], dirs[1, j],
                                           zs * dirs[2, j], tm, td, tp)
            hit_out[j] = 1
        elif typ > 0:
            i = best_i[q]
            if typ == 1:
                L_out[j] = spheres[i, 4]
            elif typ == 2:
                L_out[j] = tris[i, 9]
            else:
                L_out[j] = disks[i, 7]
            hit_out[j] = 1
        else:
            L, h = _background(_bg_tags(feat), env_L, env_tex, lfm, lfn, lfd, tm, td, tp,
                               pos[0, j], pos[1, j], zs * pos[2, j], dirs[0, j], dirs[1, j],
                               zs * dirs[2, j])
            L_out[j] = L
            hit_out[j] = h


@njit(cache=True, nogil=True)
def _shade_blocks(first, nblocks, step, scene, o, d, st, out, hit):
    n = o.shape[1]
    blk = 1024
    for b in range(first, nblocks, step):
        lo = b * blk
        shade_chunk(scene, lo, min(n, lo + blk), o, d, st, False, out, hit)


def _shade_batch(scene, o, d, out, hit):
    from ..threads import run_chunks

    n = o.shape[1]
    run_chunks(_shade_blocks, (n + 1023) // 1024, scene, o, d, np.zeros(n, np.uint8), out,
               hit)


def radiance(scene, origins_mm: np.ndarray, dirs: np.ndarray):
    """Radiance (cd/m^2) along rays of a :class:`~vrr_clinic.render.scene.Scene`, given as
    (3, N) origins (mm) and unit directions; and what each hit (HIT_*)."""
    o = np.ascontiguousarray(origins_mm, dtype=np.float64)
    d = np.ascontiguousarray(dirs, dtype=np.float64)
    if o.ndim != 2 or o.shape[0] != 3 or d.shape != o.shape:
        raise ValueError("origins and dirs must both be (3, N)")
    out = np.empty(o.shape[1])
    hit = np.empty(o.shape[1], np.uint8)
    _shade_batch(scene.packed(), o, d, out, hit)
    return out, hit
