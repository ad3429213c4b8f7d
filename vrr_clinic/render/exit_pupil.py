"""Exit-pupil bounds: where rays from each film radius get out through the rear element.

pbrt-style. For each film (retina) radius bin a grid of rays from film points to the plane
of the rear element is traced backward through the optics; the grid cells they get out
through form the bin's mask (rotated to the reference azimuth, +x), and camera rays are then
drawn only inside it (:class:`PupilMask`), which removes most of the zero-weight samples a
bounding box wastes on its corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..optics.kernel import trace_kernel
from .camera import Camera
from .optics_path import ALIVE, image_sag, no_record

__all__ = ["PupilMask", "exit_pupil_bounds"]


@njit(cache=True)
def _bounds_rays(b0, b1, film, half, rmax, nbins, nrad, angles, grid, pos, dirs):
    """The rays of film-radius bins [b0, b1) of :func:`_bounds_kernel` into (3, N) buffers,
    in the reversed system's frame (z mirrored): per bin, per film radius (``nrad`` per
    bin) and azimuth (``angles``), a ``grid`` x ``grid`` grid of rays from the film point
    to the rear-element plane over [-half, half]^2. ``film``: (curvature, 1 + conic, z,
    rear-element z)."""
    img_c, img_k, img_z, rear_z = film
    m = grid * grid
    cell = 2.0 * half / grid
    j = 0
    for b in range(b0, b1):
        for ir in range(nrad):
            r = rmax * (b + (ir + 0.5) / nrad) / nbins
            for ia in range(angles.shape[0]):
                fx = r * math.cos(angles[ia])
                fy = r * math.sin(angles[ia])
                fz, _, _, _ = image_sag(img_c, img_k, fx, fy)
                fz += img_z
                for q in range(m):
                    ex = -half + (q % grid + 0.5) * cell
                    ey = -half + (q // grid + 0.5) * cell
                    ddx = ex - fx
                    ddy = ey - fy
                    ddz = rear_z - fz
                    nn = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
                    pos[0, j] = fx
                    pos[1, j] = fy
                    pos[2, j] = -fz
                    dirs[0, j] = ddx / nn
                    dirs[1, j] = ddy / nn
                    dirs[2, j] = -ddz / nn
                    j += 1


@njit(cache=True)
def _bounds_collect(b0, b1, half, nrad, angles, grid, st, out, mask):
    """Bounds ``out`` (x0, x1, y0, y1) and ``mask`` cells of bins [b0, b1) from the statuses
    ``st`` of their traced rays (:func:`_bounds_rays` order): the grid cells the rays that
    get out pass through, rotated back to the reference azimuth (+x)."""
    m = grid * grid
    cell = 2.0 * half / grid
    j = 0
    for b in range(b0, b1):
        x0 = 1e300
        x1 = -1e300
        y0 = 1e300
        y1 = -1e300
        for _ in range(nrad):
            for ia in range(angles.shape[0]):
                ca = math.cos(angles[ia])
                sa = math.sin(angles[ia])
                for q in range(m):
                    if st[j] == ALIVE:
                        ex = -half + (q % grid + 0.5) * cell
                        ey = -half + (q // grid + 0.5) * cell
                        rx = ca * ex + sa * ey
                        ry = -sa * ex + ca * ey
                        mi = int((rx + half) / cell)
                        mj = int((ry + half) / cell)
                        if 0 <= mi < grid and 0 <= mj < grid:
                            mask[b, mj, mi] = 1
                        x0 = min(x0, rx - cell)
                        x1 = max(x1, rx + cell)
                        y0 = min(y0, ry - cell)
                        y1 = max(y1, ry + cell)
                    j += 1
        out[b, 0] = x0
        out[b, 1] = x1
        out[b, 2] = y0
        out[b, 3] = y1


#: rays per batch of bins of the exit-pupil bounds (bounds the buffers to about 15 MB; the
#: core's trace runs a batch on numba's threads from 32,768 rays)
BOUNDS_BATCH_RAYS = 1 << 18


def _bounds_kernel(system, film, half, rmax, nbins, nrad, angles, grid, out, mask):
    """Every film-radius bin, in batches of bins: their rays (:func:`_bounds_rays`) traced
    backward through the reversed system ``system`` (``pack(λ)``) by the core's
    :func:`~vrr_clinic.optics.kernel.trace_kernel` (the compiled trace every stage calls,
    parallel for large batches), then their bounds and mask (:func:`_bounds_collect`)."""
    per_bin = nrad * angles.shape[0] * grid * grid
    batch = max(1, BOUNDS_BATCH_RAYS // per_bin)
    for b0 in range(0, nbins, batch):
        b1 = min(nbins, b0 + batch)
        n = (b1 - b0) * per_bin
        pos = np.empty((3, n))
        dirs = np.empty((3, n))
        st = np.zeros(n, np.uint8)
        _bounds_rays(b0, b1, film, half, rmax, nbins, nrad, angles, grid, pos, dirs)
        trace_kernel(system, 0, system[0].shape[0], pos, dirs, np.zeros(n), st, no_record())
        _bounds_collect(b0, b1, half, nrad, angles, grid, st, out, mask)


def exit_pupil_bounds(cam: Camera, rmax_mm: float, nbins: int = 64, grid: int = 64,
                      nrad: int = 3, return_mask: bool = False):
    """(nbins, 4) bounds (x0, x1, y0, y1) on the rear-element plane, for film points on +x
    at radii in each bin (all azimuths folded in when the system is not symmetric); with
    ``return_mask`` also the :class:`PupilMask` of passing cells."""
    p = cam.path
    half = 1.5 * p.rear_sd_mm
    if cam.is_eye:
        half = min(half, 8.0)
    angles = (np.array([0.0]) if p.symmetric
              else np.linspace(0, 2 * np.pi, 12, endpoint=False))
    rmax_mm = max(rmax_mm, 1e-6)
    # pass 1: a coarse grid over 1.5 x the rear element finds where rays get out at all
    out = np.zeros((nbins, 4))
    g1 = 32
    mask = np.zeros((nbins, g1, g1), np.uint8)
    _bounds_kernel(p.back, p.film, half, rmax_mm, nbins, nrad, angles, g1, out, mask)
    ok = out[:, 0] <= out[:, 1]
    if ok.any():
        ext = float(np.max(np.abs(out[ok])))
        half = min(half, ext + 2.0 * half / g1)
    # pass 2: the requested grid over that region only (fine cells: a tight mask)
    out = np.zeros((nbins, 4))
    mask = np.zeros((nbins, grid, grid), np.uint8)
    _bounds_kernel(p.back, p.film, half, rmax_mm, nbins, nrad, angles, grid, out,
                   mask)
    empty = out[:, 0] > out[:, 1]
    out[empty] = 0.0
    if return_mask:
        return out, PupilMask.from_mask(mask, half)
    return out


@dataclass
class PupilMask:
    """Per film-radius bin, the cells of a grid on the rear-element plane through which rays
    from that bin get out (dilated by one cell so the partly covered edge cells are kept):
    camera rays are sampled uniformly over these cells only, which removes most of the
    zero-weight samples a bounding box wastes on its corners."""

    cells: np.ndarray      # flat cell indices (row-major, row = y) of all bins, concatenated
    offsets: np.ndarray    # (nbins + 1,) start of each bin's cells
    half_mm: float
    grid: int

    @property
    def cell_mm(self) -> float:
        """Grid cell size (mm): 2 half_mm / grid."""
        return 2.0 * self.half_mm / self.grid

    def packed(self, rmax_mm: float) -> tuple:
        """(cells, offsets, half_mm, cell_mm, grid, rmax_mm): the tuple the render kernel
        takes (``rmax_mm``: the film radius the bins span)."""
        grid = int(round(2.0 * self.half_mm / self.cell_mm))
        return (self.cells, self.offsets, float(self.half_mm), float(self.cell_mm), grid,
                float(rmax_mm))

    @classmethod
    def from_mask(cls, mask: np.ndarray, half: float) -> PupilMask:
        """Build from a boolean (bins, grid, grid) mask with half-width ``half`` (mm), each
        bin's cells dilated by one cell (4-neighbour) and stored as flat indices with offsets."""
        nb, g, _ = mask.shape
        m = mask.astype(bool)
        d = m.copy()
        d[:, 1:, :] |= m[:, :-1, :]
        d[:, :-1, :] |= m[:, 1:, :]
        e = d.copy()
        e[:, :, 1:] |= d[:, :, :-1]
        e[:, :, :-1] |= d[:, :, 1:]
        cells, offs = [], [0]
        for b in range(nb):
            idx = np.flatnonzero(e[b].ravel())
            cells.append(idx)
            offs.append(offs[-1] + idx.size)
        return cls(np.ascontiguousarray(np.concatenate(cells).astype(np.int64)),
                   np.array(offs, dtype=np.int64), float(half), int(g))
