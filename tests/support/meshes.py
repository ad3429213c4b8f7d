"""Small triangle meshes for the render tests."""

from __future__ import annotations

import math


def grid_mesh(n: int, z_m: float, pitch_m: float = 0.02,
              origin_m: tuple[float, float] = (-0.1, -0.1)) -> tuple[list, list]:
    """An n × n grid of vertices ``pitch_m`` apart from ``origin_m`` (x, y), rippled in depth
    about ``z_m`` by 0.01 m · sin(i + j), as two triangles per cell: (vertices, faces)."""
    verts, faces = [], []
    for i in range(n):
        for j in range(n):
            verts.append([i * pitch_m + origin_m[0], j * pitch_m + origin_m[1],
                          z_m + 0.01 * math.sin(i + j)])
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]
    return verts, faces
