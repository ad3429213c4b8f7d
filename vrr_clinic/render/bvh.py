"""A flat bounding-volume hierarchy over scene primitives (median split, leaves of <= 4).

Used only when a scene has more than :data:`BVH_THRESHOLD` primitives; below that a plain
loop over the few planes and spheres is faster than any traversal.
"""

from __future__ import annotations

import numpy as np

BVH_THRESHOLD = 32
LEAF_SIZE = 4


def build_bvh(lo: np.ndarray, hi: np.ndarray):
    """Build from per-primitive bounds (N, 3). Returns (order, nmin, nmax, left, right,
    start, count): ``order`` permutes the primitives into leaf order; a node with
    ``left < 0`` is a leaf holding ``order[start:start + count]``."""
    n = lo.shape[0]
    cen = 0.5 * (lo + hi)
    order = np.arange(n)
    nmin, nmax, left, right, start, count = [], [], [], [], [], []

    def new_node():
        nmin.append(np.zeros(3))
        nmax.append(np.zeros(3))
        left.append(-1)
        right.append(-1)
        start.append(0)
        count.append(0)
        return len(nmin) - 1

    root = new_node()
    stack = [(root, 0, n)]
    while stack:
        node, a, b = stack.pop()
        idx = order[a:b]
        nmin[node] = lo[idx].min(axis=0)
        nmax[node] = hi[idx].max(axis=0)
        if b - a <= LEAF_SIZE:
            start[node] = a
            count[node] = b - a
            continue
        c = cen[idx]
        ext = c.max(axis=0) - c.min(axis=0)
        ax = int(np.argmax(ext))
        if ext[ax] <= 0:
            start[node] = a
            count[node] = b - a
            continue
        srt = idx[np.argsort(c[:, ax], kind="stable")]
        order[a:b] = srt
        m = (a + b) // 2
        lc = new_node()
        rc = new_node()
        left[node] = lc
        right[node] = rc
        stack.append((lc, a, m))
        stack.append((rc, m, b))
    return (order, np.array(nmin), np.array(nmax), np.array(left, dtype=np.int64),
            np.array(right, dtype=np.int64), np.array(start, dtype=np.int64),
            np.array(count, dtype=np.int64))
