"""Quadrilinear lookup in a two-plane (u, v, s, t) light field (numba, used by the scene)."""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def _grid_coord(x, lo, hi, n):
    """Continuous sample index of ``x`` on n nodes spanning [lo, hi]; -1 if outside."""
    if n == 1:
        return 0.0
    g = (x - lo) / (hi - lo) * (n - 1)
    if g < -1e-9 or g > n - 1 + 1e-9:
        return -1.0
    if g < 0.0:
        g = 0.0
    if g > n - 1:
        g = n - 1.0
    return g


@njit(cache=True, inline="always")
def lf_query(ox, oy, oz, dx, dy, dz, lf_meta, lf_n, lf_data):
    """Radiance along a ray from the light field, or -1.0 if the ray misses its planes.

    ``lf_meta`` = (z_uv, z_st, u0, u1, v0, v1, s0, s1, t0, t1) in mm (optics frame);
    ``lf_n`` = (nu, nv, ns, nt); ``lf_data`` float32 flattened [iu, iv, it, is].
    """
    if lf_n[0] == 0 or abs(dz) < 1e-12:
        return -1.0
    ta = (lf_meta[0] - oz) / dz
    tb = (lf_meta[1] - oz) / dz
    u = ox + ta * dx
    v = oy + ta * dy
    s = ox + tb * dx
    t = oy + tb * dy
    nu = lf_n[0]
    nv = lf_n[1]
    ns = lf_n[2]
    nt = lf_n[3]
    gu = _grid_coord(u, lf_meta[2], lf_meta[3], nu)
    gv = _grid_coord(v, lf_meta[4], lf_meta[5], nv)
    gs = _grid_coord(s, lf_meta[6], lf_meta[7], ns)
    gt = _grid_coord(t, lf_meta[8], lf_meta[9], nt)
    if gu < 0.0 or gv < 0.0 or gs < 0.0 or gt < 0.0:
        return -1.0
    iu = min(int(gu), max(nu - 2, 0))
    iv = min(int(gv), max(nv - 2, 0))
    is_ = min(int(gs), max(ns - 2, 0))
    it = min(int(gt), max(nt - 2, 0))
    fu = gu - iu
    fv = gv - iv
    fs = gs - is_
    ft = gt - it
    acc = 0.0
    for a in range(2):
        ju = iu + a
        if ju >= nu:
            continue
        wu = fu if a == 1 else 1.0 - fu
        for b in range(2):
            jv = iv + b
            if jv >= nv:
                continue
            wv = fv if b == 1 else 1.0 - fv
            for c in range(2):
                jt = it + c
                if jt >= nt:
                    continue
                wt = ft if c == 1 else 1.0 - ft
                for d in range(2):
                    js = is_ + d
                    if js >= ns:
                        continue
                    ws = fs if d == 1 else 1.0 - fs
                    w = wu * wv * wt * ws
                    if w != 0.0:
                        acc += w * lf_data[((ju * nv + jv) * nt + jt) * ns + js]
    return acc
