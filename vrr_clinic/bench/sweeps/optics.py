"""Runners of the optics stages: the trace kernel, the geometric and wave PSF, the
correction search (geometric and wave)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from .common import no_peer, point, section, timed

# --------------------------------------------------------------------------- trace kernel
TRACE_DEFAULT_RAYS = 1_000_000


def stage_trace(b, ctx) -> dict:
    """Escudero-Sanz eye, 4 mm pupil, N collimated rays on a Fibonacci spiral; error = relative
    error of the RMS spot radius against a high-ray reference; peer = optiland."""
    from vrr_clinic.bench.optics import trace_benchmark

    from ..peers import optiland_trace_side_by_side, probe_optiland

    t0 = time.perf_counter()
    trace_benchmark(rays=1000, repeats=1)
    warm = time.perf_counter() - t0
    ref = trace_benchmark(rays=b.trace_ref_rays, repeats=1)
    r_ref = ref["rms_spot_um"]
    pts = []
    for n in b.trace_rays:
        ctx.tick(f"trace {n:,} rays")
        r = trace_benchmark(rays=n, repeats=b.repeats)
        pts.append(point(f"{n:,} rays", n, r["seconds"], abs(r["rms_spot_um"] - r_ref) / r_ref,
                         default=n == TRACE_DEFAULT_RAYS, rays_per_s=r["rays_per_s"],
                         intersections_per_s=r["intersections_per_s"],
                         rms_spot_um=r["rms_spot_um"]))
    ok, info = probe_optiland(ctx.optiland_python)
    if not ok:
        peer = {"available": False, "name": "optiland (numpy backend)", "note": info}
    else:
        ctx.tick("trace: optiland side by side")
        try:
            s = optiland_trace_side_by_side(ctx.optiland_python, b.peer_rays, b.peer_rounds,
                                            b.peer_repeat)
            peer = {"available": True, "name": f"optiland {info} (numpy backend)",
                    "label": f"optiland, {b.peer_rays:,} rays",
                    "seconds": s["optiland_seconds"], "ours_seconds": s["core_seconds"],
                    "ratio": s["optiland_seconds"] / s["core_seconds"],
                    "cpu_ratio": s["cpu_time_ratio"], "rays": b.peer_rays,
                    "error": abs(s["optiland_rms_spot_um"] - r_ref) / r_ref,
                    "ours_error": abs(s["core_rms_spot_um"] - r_ref) / r_ref,
                    "rounds": s["rounds"], "load_average": list(s["load_average"]),
                    "note": f"same rays, alternating rounds ({b.peer_rounds} x "
                            f"{b.peer_repeat} timed runs each side), trace to the retina only"}
        except Exception as exc:  # noqa: BLE001 - a peer failure must not stop the report
            peer = {"available": False, "name": f"optiland {info}", "note": f"failed: {exc}"}
    return section(
        "trace", "Trace kernel", knob="rays traced (N collimated rays, Fibonacci pupil)",
        error_name="relative error of the RMS spot radius",
        reference=f"{b.trace_ref_rays:,}-ray Fibonacci trace of the same eye "
                  f"(RMS spot {r_ref:.4f} µm)",
        points=pts, peer=peer, warmup_s=warm, reference_value=r_ref,
        notes=["Escudero-Sanz eye, 4 mm pupil, 543 nm, on axis; timed region: "
               "`system.trace` only (`vrr bench trace`).",
               "Default operating point: 1,000,000 rays (`vrr bench trace`, the trace "
               "kernel's speed target)."])


# --------------------------------------------------------------------------- PSF
PSF_DEFAULT_RAYS = 200_000


def stage_psf(b, ctx) -> dict:
    """Navarro eye, 4 mm pupil, 555 nm: L1 distance of the N-ray PSF from a high-ray PSF on
    the same grid; the PSF's own split-half error estimate beside it."""
    from vrr_clinic.optics.eyes import load_eye
    from vrr_clinic.optics.psf import geometric_psf

    eye = load_eye("navarro", pupil_mm=4.0)
    t0 = time.perf_counter()
    geometric_psf(eye, rays=1000)
    warm = time.perf_counter() - t0
    ref = geometric_psf(eye, rays=b.psf_ref_rays)
    size, centre = int(ref.psf.shape[0]), tuple(ref.centroid_mm)
    pts = []
    for n in b.psf_rays:
        ctx.tick(f"PSF {n:,} rays")
        med, runs, res = timed(lambda n=n: geometric_psf(eye, rays=n, size_px=size,
                                                         center_mm=centre), b.repeats)
        l1 = float(np.abs(res.psf - ref.psf).sum())
        pts.append(point(f"{n:,} rays", n, med, l1, default=n == PSF_DEFAULT_RAYS, runs=runs,
                         self_estimate=float(res.error_estimate),
                         geometric_strehl=float(res.geometric_strehl)))
    return section(
        "psf", "Point-spread function", knob="pupil rays (`vrr psf --rays`)",
        error_name="L1 distance of the PSF (sum |p − p_ref| over the grid)",
        reference=f"{b.psf_ref_rays:,}-ray PSF on the same {size} × {size} grid "
                  f"(its own split-half estimate {ref.error_estimate:.2g})",
        points=pts, warmup_s=warm,
        peer=no_peer("no independent geometric-PSF code is installed; the ray trace under it "
                     "is compared with optiland in the trace-kernel section"),
        notes=["Navarro eye, 4 mm pupil, 555 nm, on axis, 0.25′ bins; `self_estimate` is the "
               "PSF's own split-half error estimate (even vs odd rays), what a user sees.",
               "Default operating point: 200,000 rays (`geometric_psf` default)."])


# --------------------------------------------------------------------------- correction search
def stage_refract(b, ctx) -> dict:
    """Correction search per ray budget over the benchmark eyes (axial and toric changes from
    Navarro); error = max |Δ(M, J0, J45)| against the paraxial prediction of the change."""
    from vrr_clinic.bench.psf_refraction import refract_table

    ctx.tick("correction search, 3 budgets x 7 eyes")
    t0 = time.perf_counter()
    tab = refract_table(pupil_mm=3.0, repeats=b.refract_repeats, quick=False)
    total = time.perf_counter() - t0
    pts = []
    for bud in dict.fromkeys(r["budget"] for r in tab["rows"]):
        rows = [r for r in tab["rows"] if r["budget"] == bud]
        pts.append(point(bud, bud, statistics.median(r["seconds"] for r in rows),
                         max(r["max_abs_error_D"] for r in rows), default="default" in bud,
                         cases=len(rows), seconds_sum=sum(r["seconds"] for r in rows),
                         evaluations=int(statistics.median(r["evaluations"] for r in rows))))
    return section(
        "refract", "Correction search", knob="ray budget of the three search stages "
        "(global / local / polish)", error_name="max |Δ(M, J0, J45)| over the eyes (D)",
        reference="paraxial (y–nu) prediction of the change of refraction from the Navarro "
                  "eye (closed form; axial length and corneal toricity changes)",
        points=pts, section_seconds=total,
        peer=no_peer("no open-source subjective-refraction optimiser to compare with; "
                     "the reference is the closed-form paraxial change"),
        notes=[f"`refract_table` (`vrr bench refract`): 3 mm pupil, {len(pts)} budgets × "
               f"{pts[0]['cases'] if pts else 0} eyes, median search time per eye.",
               "Default operating point: 2k/4k/16k rays (`refract` default).",
               "Where the error hardly changes with the budget, it is the gap between the "
               "paraxial prediction and the real-ray best-Strehl optimum, which more rays do "
               "not close."])




def stage_wave(b, ctx) -> dict:
    """The wave-optics PSF: the
    pupil-samples knob of the wave PSF (Navarro 4 mm, 555 nm), time against |ΔStrehl| from a
    384-sample reference, and optiland's FFTPSF as the peer when its interpreter is set up
    (``ctx.optiland_python``). ``b.repeats`` timed runs per point."""
    from ...optics.eyes import load_eye
    from ...optics.wave import wave_psf
    from ..wave import common_l1, peer_check

    eye = load_eye("navarro", pupil_mm=4.0)
    t0 = time.perf_counter()
    wave_psf(eye, error_estimate=False)
    warm = time.perf_counter() - t0
    ref = wave_psf(eye, samples=384, error_estimate=False)
    pts = []
    for s in (32, 64, 128, 256):
        ctx.tick(f"wave PSF, {s} pupil samples")
        med, runs, res = timed(lambda s=s: wave_psf(eye, samples=s, error_estimate=False),
                               getattr(b, "repeats", 3))
        pts.append(point(f"{s} samples", s, med, abs(res.strehl - ref.strehl),
                         default=s == 128, runs=runs, psf_l1=common_l1(res.psf, ref.psf),
                         fft_size=res.sampling.n, strehl=res.strehl))
    py = getattr(ctx, "optiland_python", None)
    peer = no_peer("optiland's interpreter is not set up (benchmarks/peer_optiland.md)")
    if py:
        rows = peer_check(py)
        if rows and "error" not in rows[0]:
            t_peer = float(np.median([r["seconds_optiland"] for r in rows]))
            t_ours = float(np.median([r["seconds"] for r in rows]))
            peer = {"available": True, "name": "optiland 0.6.3 FFTPSF",
                    "label": "256 rays across, 2048 grid; vrr-clinic 256 samples",
                    "note": "Strehl ratio of the same 6 eyes, same (paraxial) aperture; "
                            "each code's error is its largest relative difference from "
                            "vrr-clinic's converged value (512 pupil samples, same "
                            "aperture): agreement for the peer, lattice error for "
                            "vrr-clinic",
                    "error": max(r["error_optiland"] for r in rows),
                    "ours_error": max(r["error_vrr"] for r in rows),
                    "seconds": t_peer, "ours_seconds": t_ours, "ratio": t_peer / t_ours}
    from ..wave import views_geometric_vs_wave

    ctx.tick("simulated chart, geometric against wave PSF")
    views = views_geometric_vs_wave(quick=b.name != "full")
    view_note = ("The vision stage's simulated Snellen chart (0.25′ pixels, CIE glare) with "
                 "the geometric PSF against the polychromatic wave PSF, RMS difference of "
                 "the mean luminance: " + "; ".join(
                     f"{v['pupil_mm']:g} mm, {v['defocus_D']:g} D: "
                     f"{100 * v['rms_difference_rel']:.1f} %" for v in views) + ".")
    return section(
        "wave", "Wave-optics PSF", knob="pupil samples across the diameter (`--samples`)",
        error_name="|Strehl − Strehl_ref| (and PSF L1 in the points)",
        reference="the same eye with 384 pupil samples, Q = 2", points=pts, peer=peer,
        warmup_s=warm,
        notes=["Navarro eye, 4 mm pupil, 555 nm, 0.25′ bins; padding Q beyond 2 changes no "
               "figure (exact bin energies), only the time (docs/bench/wave-optics.md).",
               view_note,
               "Default operating point: 128 samples."], views=views)


def stage_wave_search(b, ctx) -> dict:
    """The polychromatic (7-wavelength) VSOTF correction search against its 2 s target, at
    3, 4 and 6 mm (Navarro): the default coarse-to-fine search and the exact
    single-objective search it replaces (the reference; at 6 mm only in the full report,
    it takes about a minute); error: the largest |ΔM|, |ΔJ0|, |ΔJ45| (D) from the exact
    optimum (:func:`.wave.search_curve` for more eyes). ``b.repeats`` timed runs of the
    default per pupil."""
    from ...optics.eyes import load_eye
    from ...optics.wave.search import wave_refract
    from ..wave import _pv_diff

    t0 = time.perf_counter()
    wave_refract(load_eye("navarro", pupil_mm=3.0), polychromatic=True)
    warm = time.perf_counter() - t0
    pts = []
    for p in (3.0, 4.0, 6.0):
        eye = load_eye("navarro", pupil_mm=p)
        ref = None
        if p < 5.0 or b.name == "full":
            ctx.tick(f"exact VSOTF search, {p:g} mm")
            t_ref, _, ref = timed(lambda e=eye: wave_refract(e, polychromatic=True,
                                                             strategy="exact"), 1)
            pts.append(point(f"exact, {p:g} mm", p, t_ref, 0.0, series="exact search",
                             evaluations=ref.evaluations, rx=str(ref.rx)))
        ctx.tick(f"VSOTF search, {p:g} mm")
        med, runs, res = timed(lambda e=eye: wave_refract(e, polychromatic=True),
                               getattr(b, "repeats", 3))
        pts.append(point(f"coarse to fine, {p:g} mm", p, med,
                         None if ref is None else _pv_diff(res.rx, ref.rx),
                         default=p == 4.0, runs=runs, evaluations=res.evaluations,
                         rx=str(res.rx), target_s=2.0))
    return section(
        "wave_search", "VSOTF correction search (7 wavelengths)",
        knob="pupil (mm) and search strategy",
        error_name="max |ΔM|, |ΔJ0|, |ΔJ45| (D) from the exact search",
        reference="the exact search (7 wavelengths, Q = 2, field of view for ±2 D)",
        points=pts,
        peer=no_peer("no open-source VSOTF refraction to compare with"), warmup_s=warm,
        notes=["Navarro eye, far object, spectacle at 12 mm; target ≤ 2 s in-process per "
               "search (docs/bench/wave-optics.md has the curve for more eyes).",
               "Default operating point: coarse to fine (one wavelength, then 7 near the "
               "optimum)."])
