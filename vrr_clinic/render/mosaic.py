"""Photoreceptor mosaic: cone positions whose density follows Curcio et al. (1990).

Density (four-meridian mean, closed form fitted to Curcio's data, e in mm from the foveal
centre):  D(e) = 174,389 [0.9633 (1 + e/0.3745)^-2 + 0.0367 exp(-e/27.83)] cones/mm^2.
Local hexagonal spacing s = sqrt(2 / (sqrt(3) D)).

Construction: concentric rings of cones, each ring holding n = round(2 pi r / s) cones and
its radial width fixed by the exact cumulative count N(r) of the closed form, so every ring
holds exactly the cones the density function puts there; adjacent rings are staggered by half
a cone (locally a hexagonal lattice with dislocations, as in a real mosaic) and every cone is
jittered. Rods (optional) fill the gaps outside the rod-free zone at a simple density model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import UserError

#: Closed-form parameters (cones/mm^2, mm).
CURCIO_A = 174_389.0
CURCIO_W1 = 0.9633
CURCIO_E1_MM = 0.3745
CURCIO_W2 = 0.0367
CURCIO_E2_MM = 27.83
#: Rod-free zone radius (Curcio 1990: 0.35 mm diameter ~ 1.25 deg).
ROD_FREE_RADIUS_MM = 0.175


def cone_density_per_mm2(e_mm):
    """Curcio 1990 closed form D(e) in cones/mm^2 (e in mm; scalar or array)."""
    e = np.abs(np.asarray(e_mm, dtype=np.float64))
    return CURCIO_A * (CURCIO_W1 * (1.0 + e / CURCIO_E1_MM) ** -2
                       + CURCIO_W2 * np.exp(-e / CURCIO_E2_MM))


def cone_spacing_mm(e_mm):
    """Hexagonal centre-to-centre spacing s = sqrt(2 / (sqrt(3) D)) in mm."""
    return np.sqrt(2.0 / (math.sqrt(3.0) * cone_density_per_mm2(e_mm)))


def cumulative_cones(r_mm):
    """Exact number of cones inside radius r (integral of D over the disc), closed form."""
    r = np.asarray(r_mm, dtype=np.float64)
    b = CURCIO_E1_MM
    u = 1.0 + r / b
    n1 = 2.0 * math.pi * CURCIO_A * CURCIO_W1 * b * b * (np.log(u) + 1.0 / u - 1.0)
    c = CURCIO_E2_MM
    n2 = 2.0 * math.pi * CURCIO_A * CURCIO_W2 * c * c * (1.0 - (1.0 + r / c) * np.exp(-r / c))
    return n1 + n2


def _radius_for_count(n_target: float, r_guess: float) -> float:
    """Invert the monotone cumulative count by Newton iteration (dN/dr = 2 pi r D)."""
    r = max(r_guess, 1e-6)
    for _ in range(60):
        f = float(cumulative_cones(r)) - n_target
        d = 2.0 * math.pi * r * float(cone_density_per_mm2(r))
        step = f / d
        r_new = r - step
        if r_new <= 0:
            r_new = 0.5 * r
        if abs(r_new - r) < 1e-13 * max(1.0, r):
            return r_new
        r = r_new
    return r


@dataclass(frozen=True)
class Mosaic:
    """Receptor positions on the retina (mm from the foveal centre, retinal projection)."""

    xy_mm: np.ndarray          # (N, 2) float64
    kind: np.ndarray           # (N,) uint8: 0 cone, 1 rod
    radius_mm: float
    seed: int

    @property
    def n(self) -> int:
        """Number of photoreceptors."""
        return int(self.xy_mm.shape[0])

    @property
    def n_cones(self) -> int:
        """Number of cones (``kind == 0``)."""
        return int(np.count_nonzero(self.kind == 0))


def cone_mosaic(radius_mm: float, *, jitter: float = 0.12, seed: int = 0,
                rods: bool = False) -> Mosaic:
    """Build a cone (optionally cone + rod) mosaic over the disc of ``radius_mm``.

    ``jitter`` is the standard deviation of the random displacement of each cone, as a
    fraction of the local spacing. The quality knob is ``jitter`` (0 = perfect rings).
    """
    if not (math.isfinite(radius_mm) and 0 < radius_mm <= 12.0):
        raise UserError(f"mosaic radius must be in (0, 12] mm, got {radius_mm}")
    n_total = float(cumulative_cones(radius_mm))
    if n_total > 3.0e7:
        raise UserError(f"mosaic of {n_total:.3g} cones is too large; use a smaller field")
    rng = np.random.default_rng(seed)
    xs: list[np.ndarray] = [np.zeros(1)]
    ys: list[np.ndarray] = [np.zeros(1)]
    count = 1.0
    b = _radius_for_count(1.0, 0.002)     # outer edge of the central cone's cell
    phase = rng.uniform(0, 2 * math.pi)
    while b < radius_mm:
        s = float(cone_spacing_mm(b))
        mid = b + 0.433 * s
        s_mid = float(cone_spacing_mm(mid))
        n = max(6, int(round(2.0 * math.pi * mid / s_mid)))
        b_next = _radius_for_count(count + n, b + 0.866 * s_mid)
        r_ring = math.sqrt(0.5 * (b * b + b_next * b_next))
        # stagger by half a cone relative to the previous ring: locally hexagonal
        phase += math.pi / n
        ang = phase + 2.0 * math.pi * np.arange(n) / n
        xs.append(r_ring * np.cos(ang))
        ys.append(r_ring * np.sin(ang))
        count += n
        b = b_next
    xy = np.column_stack([np.concatenate(xs), np.concatenate(ys)])
    if jitter > 0:
        s_loc = cone_spacing_mm(np.hypot(xy[:, 0], xy[:, 1]))
        xy = xy + rng.normal(0.0, 1.0, xy.shape) * (jitter * s_loc)[:, None]
    keep = np.hypot(xy[:, 0], xy[:, 1]) <= radius_mm
    xy = xy[keep]
    kind = np.zeros(xy.shape[0], dtype=np.uint8)
    if rods:
        rxy = _rod_positions(radius_mm, xy, rng)
        xy = np.vstack([xy, rxy])
        kind = np.concatenate([kind, np.ones(rxy.shape[0], dtype=np.uint8)])
    return Mosaic(np.ascontiguousarray(xy), kind, float(radius_mm), int(seed))


def rod_density_per_mm2(e_mm):
    """Simple rod density model: zero in the rod-free zone, rising to ~150,000/mm^2 at 5 mm.

    A smooth fit of the shape of Curcio's rod profile (peak 150k/mm^2 around 3-5 mm); optional
    and only used for display, not validated to 5 %.
    """
    e = np.abs(np.asarray(e_mm, dtype=np.float64))
    x = np.clip((e - ROD_FREE_RADIUS_MM) / 4.0, 0.0, None)
    return 150_000.0 * (1.0 - np.exp(-2.5 * x)) * np.exp(-0.02 * np.clip(e - 5.0, 0, None))


def _rod_positions(radius_mm: float, cones: np.ndarray, rng) -> np.ndarray:
    """Rods by rejection: Poisson samples at the rod density, dropped if they hit a cone."""
    from scipy.spatial import cKDTree

    area = math.pi * radius_mm ** 2
    dmax = float(rod_density_per_mm2(np.linspace(0, radius_mm, 200)).max())
    n = rng.poisson(dmax * area)
    if n > 2e7:
        raise UserError("rod mosaic too large; use a smaller field or no rods")
    r = radius_mm * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0, 2 * math.pi, size=n)
    keep = rng.uniform(size=n) * dmax < rod_density_per_mm2(r)
    p = np.column_stack([r * np.cos(a), r * np.sin(a)])[keep]
    if p.shape[0] == 0 or cones.shape[0] == 0:
        return p
    d, _ = cKDTree(cones).query(p)
    return p[d > 0.5 * cone_spacing_mm(np.hypot(p[:, 0], p[:, 1]))]


def density_profile(xy_mm: np.ndarray, edges_mm: np.ndarray) -> np.ndarray:
    """Measured receptor density (per mm^2) in the annuli between ``edges_mm``."""
    r = np.hypot(xy_mm[:, 0], xy_mm[:, 1])
    counts, _ = np.histogram(r, bins=edges_mm)
    area = math.pi * (edges_mm[1:] ** 2 - edges_mm[:-1] ** 2)
    return counts / area


def resample_to_image(xy_mm: np.ndarray, values: np.ndarray, width: int, height: int,
                      half_width_mm: float, half_height_mm: float,
                      method: str = "nearest") -> np.ndarray:
    """Resample per-receptor values to a (height, width) image for display.

    ``nearest`` shows each receptor's Voronoi cell (the sampling as the retina sees it);
    ``linear`` interpolates over the Delaunay triangulation. Pixels outside the mosaic are 0.
    Image row 0 is at +y (top), column 0 at -x.
    """
    from scipy.spatial import cKDTree

    xs = (np.arange(width) + 0.5) / width * 2 * half_width_mm - half_width_mm
    ys = half_height_mm - (np.arange(height) + 0.5) / height * 2 * half_height_mm
    gx, gy = np.meshgrid(xs, ys)
    q = np.column_stack([gx.ravel(), gy.ravel()])
    rmax = float(np.hypot(xy_mm[:, 0], xy_mm[:, 1]).max()) if len(xy_mm) else 0.0
    outside = np.hypot(q[:, 0], q[:, 1]) > rmax
    if method == "linear":
        from scipy.interpolate import LinearNDInterpolator

        out = LinearNDInterpolator(xy_mm, values, fill_value=0.0)(q)
    elif method == "nearest":
        _, idx = cKDTree(xy_mm).query(q, workers=-1)
        out = np.asarray(values)[idx]
    else:
        raise UserError(f"resample method must be 'nearest' or 'linear', got {method!r}")
    out = np.where(outside, 0.0, out)
    return out.reshape(height, width)
