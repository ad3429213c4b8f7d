"""Runners of the vision stages: the HDR convolution and the predicted acuity."""

from __future__ import annotations

import time

from .common import no_peer, point, section, timed


# --------------------------------------------------------------------------- convolution
def stage_convolve(b, ctx) -> dict:
    """RGB HDR night scene ⊗ PSF with the convolution options; error = max per-pixel relative
    error against a long-double FFT reference; peer = scipy.signal.fftconvolve."""
    from vrr_clinic.bench.vision import run_convolve_benchmark

    w, h, k = b.conv_size
    ctx.tick(f"convolution {w}x{h} ⊗ {k}x{k}")
    t0 = time.perf_counter()
    res = run_convolve_benchmark(w, h, k, b.conv_repeats)
    total = time.perf_counter() - t0
    pts, peers = [], []
    for i, r in enumerate(res["rows"]):
        p = point(r["method"].replace("vrr: ", ""), r["method"], r["median_s"],
                  r["max_rel_error"], default=i == 0, energy_rel_error=r["energy_rel_error"])
        (peers if "scipy" in r["method"] else pts).append(p)
    pa = res["paired"]
    p64 = next(p for p in peers if "float64" in p["label"])
    peer = {"available": True, "name": "scipy.signal.fftconvolve (float64, per channel)",
            "label": "fftconvolve float64", "seconds": pa["fftconvolve64_median_s"],
            "ours_seconds": pa["ours_median_s"], "ratio": pa["speedup_median"],
            "ratio_min": pa["speedup_min"], "ratio_max": pa["speedup_max"],
            "error": p64["error"], "ours_error": pts[0]["error"],
            "other_points": peers,
            "note": f"alternating pairs ({res['repeats']}), ratio per pair, median"}
    return section(
        "convolve", "Convolution (HDR scene ⊗ PSF)", knob="convolution options (HDR split, "
        "FFT precision, threads, PSF-spectrum cache)",
        error_name="max per-pixel relative error (every pixel, darkest included)",
        reference="the same linear convolution in long double (64-bit mantissa FFT), "
                  "same reflecting boundary",
        points=pts, peer=peer, section_seconds=total, ordered=False,
        notes=[f"Night-driving scene {w} × {h} × 3 ({res['dynamic_range_decades']:.1f} decades), "
               f"{k} × {k} PSF (`vrr bench convolve`).",
               "Default operating point: the first row (`convolve` defaults). The options are "
               "categories, not a curve: the plot shows them as separate points."])




def stage_acuity(b, ctx) -> dict:
    """The calibrated acuity observer (``vrr acuity``, wave optics): its trials knob (noise
    draws per letter), the seconds of one whole prediction in-process (eye, polychromatic
    wave PSF, observer, VSOTF) against |ΔlogMAR| from a 16000-trial reference, for the
    Navarro eye (pupil of age 25 at 160 cd/m²) behind +2.00 DS (logMAR about 0.7). The wave
    PSF's pupil samples are no knob here: its sampling rule sets the lattice from the blur.
    ``b.repeats`` timed runs per point."""
    from ...vision.observer import TRIALS, wave_acuity

    def run(n):
        return wave_acuity("navarro", correction="+2.00 DS", trials=n)

    t0 = time.perf_counter()
    run(TRIALS)
    warm = time.perf_counter() - t0
    ref = run(16000)["logmar"]
    pts = []
    for n in (250, 500, 1000, 2000, 4000):
        ctx.tick(f"acuity, {n} trials")
        med, runs, res = timed(lambda n=n: run(n), getattr(b, "repeats", 3))
        pts.append(point(f"{n} trials", n, med, abs(res["logmar"] - ref), default=n == TRIALS,
                         runs=runs, logmar=res["logmar"], evaluations=res["evaluations"]))
    return section(
        "acuity", "Predicted acuity (calibrated observer)",
        knob="noise draws per letter (`--trials`)", error_name="|logMAR − logMAR_ref|",
        reference="the same prediction with 16000 trials", points=pts,
        peer=no_peer("no open-source acuity predictor from wavefronts to compare with; the "
                     "observer's checks against published human data are in "
                     "docs/bench/wave-optics.md"),
        warmup_s=warm,
        notes=["Navarro eye, +2.00 DS, chart at 4 m, 7 wavelengths, Stiles–Crawford; the "
               "first call (imports, numba caches, letter spectra) is the warm-up; the "
               "noise draws are fixed (one seed), so the trials move the figure little and "
               "the wave PSF dominates the time.",
               f"Default operating point: {TRIALS} trials."])
