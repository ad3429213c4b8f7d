"""The ceiling: a minimal numba kernel doing one sphere intersection + refraction per ray.

Run beside ``vrr bench trace`` to express the full tracer's throughput as a fraction of what
a bare numba loop reaches on the same machine at the same moment.

    python benchmarks/optics_ceiling.py --rays 1000000
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def sphere_refract(pos, dirs, c, n1, n2, surfaces):
    n = pos.shape[1]
    for i in prange(n):
        px, py, pz = pos[0, i], pos[1, i], pos[2, i]
        dx, dy, dz = dirs[0, i], dirs[1, i], dirs[2, i]
        for s in range(surfaces):
            zs = 1.0 * s
            lz = pz - zs
            a = c
            b = c * (px * dx + py * dy + lz * dz) - dz
            cc = c * (px * px + py * py + lz * lz) - 2.0 * lz
            disc = b * b - a * cc
            if disc < 0:
                break
            q = -(b + math.copysign(math.sqrt(disc), b))
            t = cc / q
            px += t * dx
            py += t * dy
            lz += t * dz
            nx, ny, nz = -c * px, -c * py, 1.0 - c * lz
            cosi = dx * nx + dy * ny + dz * nz
            mu = n1 / n2
            k = 1.0 - mu * mu * (1.0 - cosi * cosi)
            if k < 0:
                break
            g = math.sqrt(k) - mu * cosi
            dx, dy, dz = mu * dx + g * nx, mu * dy + g * ny, mu * dz + g * nz
            pz = lz + zs
        pos[0, i], pos[1, i], pos[2, i] = px, py, pz
        dirs[0, i], dirs[1, i], dirs[2, i] = dx, dy, dz


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=1_000_000)
    ap.add_argument("--surfaces", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    r = np.sqrt(rng.random(a.rays)) * 2.0
    th = rng.random(a.rays) * 2 * math.pi
    pos0 = np.stack([r * np.cos(th), r * np.sin(th), np.full(a.rays, -1.0)])
    dir0 = np.zeros_like(pos0)
    dir0[2] = 1.0
    sphere_refract(pos0[:, :10].copy(), dir0[:, :10].copy(), 1 / 7.8, 1.0, 1.0, a.surfaces)
    ts = []
    for _ in range(a.repeats):
        p, d = pos0.copy(), dir0.copy()
        t0 = time.perf_counter()
        sphere_refract(p, d, 1 / 7.8, 1.0, 1.0, a.surfaces)
        ts.append(time.perf_counter() - t0)
    sec = statistics.median(ts)
    print(json.dumps({"rays": a.rays, "surfaces": a.surfaces, "seconds": sec,
                      "intersections_per_s": a.rays * a.surfaces / sec}))


if __name__ == "__main__":
    main()
