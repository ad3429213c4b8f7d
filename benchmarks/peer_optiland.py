"""Peer tracer: the same systems traced by optiland (numpy backend).

Runs under the isolated benchmark environment, NOT the product environment:

    ~/.local/share/vrr-clinic/optiland-venv/bin/python benchmarks/peer_optiland.py \
        --model escudero-sanz --rays 1000000 --pupil 4 --out /tmp/optiland_eye.npz

optiland is an independent implementation used only to validate vrr-clinic's own tracer
(`benchmarks/optics_validate_optiland.py`) and as the speed peer
(`benchmarks/optics_trace_vs_optiland.py`). It is never imported by `vrr_clinic`.

Geometry (identical conventions to vrr_clinic.optics, see docs/architecture.md):
z along the axis in the direction of light, first vertex at z = 0, radius > 0 when the
centre of curvature lies at larger z, conic sag z = c r^2 / (1 + sqrt(1 - (1+Q) c^2 r^2)).

Input rays (``--input rays.npz``): ``pos`` (3, N) and ``dir`` (3, N) float64 in mm, global
frame; optional ``wavelength_nm`` (scalar). Without ``--input`` the script builds N on-axis
collimated rays on a Fibonacci (Vogel) spiral filling the entrance pupil of diameter
``--pupil`` in the plane z = ``--z-start`` (default -1 mm).

Output (``--out result.npz``): ``pos`` (3, N) final positions on the retina / image surface,
``dir`` (3, N), ``alive`` (N,) bool, ``opl`` (N,) optical path from the start (mm),
``surface_pos`` (S, 3, N) per-surface hit points when ``--per-surface`` (default for
N <= 200000), ``surface_names``, ``times_s``. One JSON line on stdout: seconds (median of
--repeat runs after one full-size warm-up; only the trace is timed), rays_per_s, rms_spot_um
(about the centroid on the retina / image surface, alive rays), rays_alive, plus context.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

# numba (used by optiland's numpy backend for the conic root) emits pedantic IR warnings
warnings.filterwarnings("ignore", message=".*is not in scope.*")
try:  # pragma: no cover - depends on numba version
    from numba.core.errors import NumbaIRAssumptionWarning

    warnings.simplefilter("ignore", NumbaIRAssumptionWarning)
except Exception:  # noqa: BLE001
    pass

import optiland  # noqa: E402
import optiland.backend as be  # noqa: E402
from optiland.materials import IdealMaterial  # noqa: E402
from optiland.optic import Optic  # noqa: E402
from optiland.rays import RealRays  # noqa: E402

be.set_backend("numpy")

try:
    from importlib.metadata import version as _pkg_version

    OPTILAND_VERSION = _pkg_version("optiland")
except Exception:  # noqa: BLE001
    OPTILAND_VERSION = getattr(optiland, "__version__", "unknown")

HERE = Path(__file__).resolve().parent
LENS_DIR = HERE.parent / "vrr_clinic" / "optics" / "data" / "lenses"

# Escudero-Sanz & Navarro 1999 at 543 nm (/work/shared/reference/eye-models.md)
ESCUDERO_SANZ_543 = {
    "cornea": 1.3777,
    "aqueous": 1.3391,
    "lens": 1.4222,
    "vitreous": 1.3377,
}
ESCUDERO_SANZ_PUBLISHED = {"power_D": 60.724, "bfd_mm": 16.3203, "axial_length_mm": 23.9203}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------
# Systems
# --------------------------------------------------------------------------------------


class PeerSystem:
    """An optiland Optic plus the bookkeeping the benchmark needs."""

    def __init__(self, optic: Optic, names: list[str], stop_index: int, kind: str):
        self.optic = optic
        self.names = names  # one per traced surface (optiland index 1..)
        self.stop_index = stop_index  # optiland surface index of the stop
        self.kind = kind

    @property
    def surfaces(self):
        return self.optic.surfaces


def build_escudero_sanz(stop_diameter_mm: float | None, indices=None,
                        semi_diameters=None) -> PeerSystem:
    """Escudero-Sanz wide-angle eye at 543 nm, stop at the lens anterior vertex.

    ``indices`` optionally overrides (cornea, aqueous, lens, vitreous); ``semi_diameters``
    optionally clips (cornea anterior, cornea posterior, lens anterior, lens posterior,
    retina) in mm (inf = no aperture)."""
    sd = list(semi_diameters) if semi_diameters is not None else [math.inf] * 5

    def ap(i):
        return {} if not math.isfinite(sd[i]) else {"aperture": 2.0 * float(sd[i])}

    n = dict(ESCUDERO_SANZ_543)
    if indices is not None:
        n.update(zip(("cornea", "aqueous", "lens", "vitreous"), indices, strict=True))
    m = {k: IdealMaterial(v) for k, v in n.items()}
    o = Optic(name="escudero-sanz")
    o.surfaces.add(index=0, radius=be.inf, thickness=be.inf)
    o.surfaces.add(index=1, comment="cornea anterior", radius=7.72, conic=-0.26,
                   thickness=0.55, material=m["cornea"], **ap(0))
    o.surfaces.add(index=2, comment="cornea posterior", radius=6.50, conic=0.0,
                   thickness=3.05, material=m["aqueous"], **ap(1))
    stop_kw = {} if stop_diameter_mm is None else {"aperture": float(stop_diameter_mm)}
    o.surfaces.add(index=3, comment="iris (stop)", radius=be.inf, thickness=0.0,
                   is_stop=True, material=m["aqueous"], **stop_kw)
    o.surfaces.add(index=4, comment="lens anterior", radius=10.20, conic=-3.1316,
                   thickness=4.00, material=m["lens"], **ap(2))
    o.surfaces.add(index=5, comment="lens posterior", radius=-6.00, conic=-1.0,
                   thickness=16.3203, material=m["vitreous"], **ap(3))
    o.surfaces.add(index=6, comment="retina", radius=-12.0, material=m["vitreous"],
                   **ap(4))
    o.set_aperture(aperture_type="float_by_stop_size",
                   value=float(stop_diameter_mm) if stop_diameter_mm else 3.0)
    o.fields.set_type(field_type="angle")
    o.fields.add(y=0.0)
    o.wavelengths.add(0.543, is_primary=True)
    names = ["cornea anterior", "cornea posterior", "iris (stop)", "lens anterior",
             "lens posterior", "retina"]
    return PeerSystem(o, names, stop_index=3, kind="eye")


def read_pbrt_table(path: Path) -> list[tuple[float, float, float, float]]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        r, t, nidx, d = (float(v) for v in line.split()[:4])
        rows.append((r, t, nidx, d))
    return rows


def ynu_lens(rows) -> dict:
    """Independent y-nu paraxial trace of a pbrt table (collimated input, air object)."""
    y, nu, n = 1.0, 0.0, 1.0
    for i, (r, t, nidx, _d) in enumerate(rows):
        n2 = 1.0 if nidx == 0.0 else nidx
        c = 0.0 if r == 0.0 else 1.0 / r
        nu = nu - y * c * (n2 - n)
        n = n2
        if i < len(rows) - 1:
            y = y + t * nu / n
    efl = -1.0 / nu  # y0 = 1, image space air
    bfd = -y * n / nu
    return {"efl_mm": efl, "bfd_mm": bfd}


def build_pbrt_lens(name_or_path: str, clip: bool) -> PeerSystem:
    p = Path(name_or_path)
    if not p.exists():
        p = LENS_DIR / f"{name_or_path}.dat"
    rows = read_pbrt_table(p)
    par = ynu_lens(rows)  # paraxial image plane at the back focal point
    o = Optic(name=p.stem)
    o.surfaces.add(index=0, radius=be.inf, thickness=be.inf)
    names = []
    stop_index = -1
    for i, (r, t, nidx, d) in enumerate(rows):
        is_stop = r == 0.0
        n_after = 1.0 if nidx == 0.0 else nidx
        kw = {"aperture": float(d)} if clip else {}
        if i == len(rows) - 1:
            t = par["bfd_mm"]
        o.surfaces.add(index=i + 1, radius=be.inf if r == 0.0 else r, thickness=t,
                       is_stop=is_stop, material=IdealMaterial(n_after), **kw)
        names.append(f"{'stop' if is_stop else 'surface'} {i}")
        if is_stop:
            stop_index = i + 1
    o.surfaces.add(index=len(rows) + 1, comment="image", radius=be.inf,
                   material=IdealMaterial(1.0))
    names.append("image plane")
    stop_d = [d for (r, _t, _n, d) in rows if r == 0.0]
    o.set_aperture(aperture_type="float_by_stop_size", value=stop_d[0] if stop_d else rows[0][3])
    o.fields.set_type(field_type="angle")
    o.fields.add(y=0.0)
    o.wavelengths.add(0.5876, is_primary=True)
    sysm = PeerSystem(o, names, stop_index=stop_index, kind="lens")
    sysm.ynu = par
    return sysm


def paraxial_check(ps: PeerSystem) -> dict:
    """optiland's own paraxial figures, compared with the published / independent ones."""
    o = ps.optic
    f2 = float(np.asarray(o.paraxial.f2()).ravel()[0])  # image-space focal length
    F2 = float(np.asarray(o.paraxial.F2()).ravel()[0])  # back focus rel. to image surface
    n_img = float(np.asarray(o.surfaces.n(o.primary_wavelength)).ravel()[-1])
    last_t = float(o.surfaces[len(o.surfaces) - 2].thickness)
    out = {
        "efl_mm": f2 / n_img,
        "power_D": 1000.0 * n_img / f2,
        "image_focal_length_mm": f2,
        "bfd_mm": last_t + F2,
    }
    zs = [float(np.asarray(s.geometry.cs.z).ravel()[0]) for s in list(o.surfaces)[1:]]
    out["vertex_z_mm"] = zs
    return out


def entrance_pupil_magnification(ps: PeerSystem, stop_d: float = 2.0) -> float:
    o = ps.optic
    o.set_aperture(aperture_type="float_by_stop_size", value=stop_d)
    return float(np.asarray(o.paraxial.EPD()).ravel()[0]) / stop_d


# --------------------------------------------------------------------------------------
# Rays
# --------------------------------------------------------------------------------------


def fibonacci_pupil(n: int, pupil_mm: float, z_start_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """N collimated on-axis rays on a Vogel spiral filling a disc of diameter pupil_mm."""
    i = np.arange(n, dtype=np.float64)
    rad = 0.5 * pupil_mm * np.sqrt((i + 0.5) / n)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    th = i * golden
    pos = np.empty((3, n))
    pos[0] = rad * np.cos(th)
    pos[1] = rad * np.sin(th)
    pos[2] = z_start_mm
    d = np.zeros((3, n))
    d[2] = 1.0
    return pos, d


def make_rays(pos: np.ndarray, d: np.ndarray, wl_um: float) -> RealRays:
    n = pos.shape[1]
    return RealRays(pos[0], pos[1], pos[2], d[0], d[1], d[2], np.ones(n), np.full(n, wl_um))


def trace(ps: PeerSystem, pos, d, wl_um, record: bool) -> RealRays:
    rays = make_rays(pos, d, wl_um)
    ps.surfaces.trace(rays, skip=1, record=record)
    return rays


def alive_mask(rays: RealRays) -> np.ndarray:
    x, y, z = (np.asarray(a) for a in (rays.x, rays.y, rays.z))
    L, M, N = (np.asarray(a) for a in (rays.L, rays.M, rays.N))
    ok = np.asarray(rays.i) > 0
    for a in (x, y, z, L, M, N):
        ok &= np.isfinite(a)
    return ok


def rms_spot_um(rays: RealRays, alive: np.ndarray) -> float:
    if not alive.any():
        return float("nan")
    x = np.asarray(rays.x)[alive]
    y = np.asarray(rays.y)[alive]
    return 1000.0 * float(np.sqrt(np.mean((x - x.mean()) ** 2 + (y - y.mean()) ** 2)))


def native_trace_timing(ps: PeerSystem, n: int, pupil: float, wl_um: float, repeat: int):
    """optiland's own path: Optic.trace(Hx=0, Hy=0, ...) with its ray generator."""
    o = ps.optic
    o.set_aperture(aperture_type="EPD", value=float(pupil))
    o.trace(0.0, 0.0, wl_um, num_rays=n, distribution="random", record=False)  # warm-up
    times = []
    rays = None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        rays = o.trace(0.0, 0.0, wl_um, num_rays=n, distribution="random", record=False)
        times.append(time.perf_counter() - t0)
    sec = statistics.median(times)
    alive = alive_mask(rays)
    return {"seconds": sec, "seconds_all": times, "rays_per_s": n / sec,
            "rms_spot_um": rms_spot_um(rays, alive), "rays_alive": int(alive.sum()),
            "n_rays": int(np.asarray(rays.x).size)}


# --------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="escudero-sanz",
                    help="escudero-sanz, or a pbrt lens name/path (e.g. dgauss.50mm)")
    ap.add_argument("--rays", type=int, default=100_000)
    ap.add_argument("--pupil", type=float, default=None,
                    help="entrance-pupil diameter in mm (default 4 for the eye, 20 for lenses)")
    ap.add_argument("--z-start", type=float, default=-1.0, help="launch plane z (mm)")
    ap.add_argument("--input", type=Path, default=None, help=".npz with pos (3,N), dir (3,N)")
    ap.add_argument("--out", type=Path, default=None, help="write results .npz here")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-clip", action="store_true",
                    help="no apertures at all (the stop and semi-diameters do not vignette)")
    ap.add_argument("--stop-diameter", type=float, default=None,
                    help="eye: stop (iris) diameter in mm; default from --pupil via the "
                         "paraxial entrance-pupil magnification")
    ps_group = ap.add_mutually_exclusive_group()
    ps_group.add_argument("--per-surface", dest="per_surface", action="store_true", default=None)
    ps_group.add_argument("--no-per-surface", dest="per_surface", action="store_false")
    ap.add_argument("--wavelength-nm", type=float, default=None)
    ap.add_argument("--semi-diameters", default=None,
                    help="eye: comma-separated semi-diameters (mm) of cornea anterior, "
                         "cornea posterior, lens anterior, lens posterior, retina "
                         "(default: none; only the stop clips)")
    ap.add_argument("--indices", default=None,
                    help="eye: comma-separated cornea,aqueous,lens,vitreous indices "
                         "(default: the published 543 nm values)")
    ap.add_argument("--native", action="store_true",
                    help="also time optiland's own end-to-end Optic.trace (its ray "
                         "generator, 'random' pupil distribution, EPD = --pupil)")
    args = ap.parse_args(argv)

    model = args.model.lower()
    is_eye = model in ("escudero-sanz", "escudero_sanz", "navarro-wide")
    pupil = args.pupil if args.pupil is not None else (4.0 if is_eye else 20.0)

    # --- system
    if is_eye:
        idx = [float(v) for v in args.indices.split(",")] if args.indices else None
        probe = build_escudero_sanz(None, idx)
        m_ep = entrance_pupil_magnification(probe)
        if args.no_clip:
            stop_d = None
        else:
            stop_d = args.stop_diameter if args.stop_diameter else pupil / m_ep
        sds = ([float(v) for v in args.semi_diameters.split(",")]
               if args.semi_diameters and not args.no_clip else None)
        ps = build_escudero_sanz(stop_d, idx, sds)
        par = paraxial_check(probe)
        par["ep_magnification"] = m_ep
        par["published"] = ESCUDERO_SANZ_PUBLISHED
        par["stop_diameter_mm"] = stop_d
        par["indices"] = idx or list(ESCUDERO_SANZ_543.values())
        par["semi_diameters_mm"] = sds
    else:
        ps = build_pbrt_lens(args.model, clip=not args.no_clip)
        par = paraxial_check(ps)
        par["independent_ynu"] = ps.ynu
    wl_nm = args.wavelength_nm or (543.0 if is_eye else 587.6)

    # --- rays
    if args.input is not None:
        data = np.load(args.input)
        pos0 = np.ascontiguousarray(data["pos"], dtype=np.float64)
        dir0 = np.ascontiguousarray(data["dir"], dtype=np.float64)
        if "wavelength_nm" in data and args.wavelength_nm is None:
            wl_nm = float(np.asarray(data["wavelength_nm"]).ravel()[0])
    else:
        pos0, dir0 = fibonacci_pupil(args.rays, pupil, args.z_start)
    n = pos0.shape[1]
    wl_um = wl_nm / 1000.0

    # --- timing: one full-size warm-up (numba compile / cache load of optiland's conic
    # root, allocator and page warm-up), then the median of --repeat runs
    trace(ps, pos0.copy(), dir0.copy(), wl_um, record=False)
    # timed region: optic.surfaces.trace only (the RealRays container is built outside,
    # as vrr-clinic's bundle is built outside its timed trace)
    times, cpu = [], []
    rays = None
    for _ in range(max(1, args.repeat)):
        rays = make_rays(pos0.copy(), dir0.copy(), wl_um)
        c0 = time.process_time()
        t0 = time.perf_counter()
        ps.surfaces.trace(rays, skip=1, record=False)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    sec = statistics.median(times)

    alive = alive_mask(rays)
    result = {
        "peer": "optiland",
        "optiland_version": OPTILAND_VERSION,
        "numpy_version": np.__version__,
        "backend": "numpy",
        "model": args.model,
        "n_rays": int(n),
        "pupil_mm": pupil if args.input is None else None,
        "wavelength_nm": wl_nm,
        "seconds": sec,
        "seconds_all": times,
        "cpu_seconds": statistics.median(cpu),
        "rays_per_s": n / sec,
        "surface_intersections_per_s": n * len(ps.names) / sec,
        "rms_spot_um": rms_spot_um(rays, alive),
        "rays_alive": int(alive.sum()),
        "paraxial": par,
        "clip": not args.no_clip,
    }

    if args.native:
        result["native"] = native_trace_timing(ps, n, pupil, wl_um, args.repeat)

    if args.out is not None:
        out = {
            "pos": np.stack([np.asarray(rays.x), np.asarray(rays.y), np.asarray(rays.z)]),
            "dir": np.stack([np.asarray(rays.L), np.asarray(rays.M), np.asarray(rays.N)]),
            "alive": alive,
            "opl": np.asarray(rays.opd),
            "times_s": np.asarray(times),
            "surface_names": np.asarray(ps.names),
        }
        per_surface = args.per_surface if args.per_surface is not None else n <= 200_000
        if per_surface:
            r2 = trace(ps, pos0.copy(), dir0.copy(), wl_um, record=True)
            sp = []
            for s in list(ps.surfaces)[1:]:
                sp.append(np.stack([np.asarray(s.x), np.asarray(s.y), np.asarray(s.z)]))
            out["surface_pos"] = np.stack(sp)
            assert np.array_equal(np.asarray(r2.x), out["pos"][0], equal_nan=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_name(args.out.name + ".tmp.npz")
        np.savez(tmp, **out)
        os.replace(tmp, args.out)

    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
