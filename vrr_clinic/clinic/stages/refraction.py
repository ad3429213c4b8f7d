"""The refraction stage's runner: the VSOTF refraction on wave optics (the recommended
lens), the founding paper's geometric search beside it, the wave PSFs with and without the
lens, the through-focus curve, and the geometric PSFs a geometric vision stage reuses."""

from __future__ import annotations

import time

import numpy as np

from .results import WAVELENGTH_NM

__all__ = ["stage_refraction", "MTF_REPORT_CPD", "DOF_CRITERION", "TF_RANGE_D"]

#: radial MTF frequencies the clinic reports (c/deg)
MTF_REPORT_CPD = (5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0)


#: depth of focus: the dioptric range where the VSOTF stays at or above this fraction of its
#: peak (the half-maximum criterion of Marcos, Moreno & Navarro 1999, Vision Res. 39:2039,
#: applied to the VSOTF as in Cheng, Bradley & Thibos 2004, J. Vision 4(4):7)
DOF_CRITERION = 0.5


#: the through-focus range (sphere added to the prescription, D)
TF_RANGE_D = (-1.5, 1.5)


def _psf_summary(r) -> dict:
    """A geometric PSF (ray histogram) for the vision stage's convolution; its peak ratio is
    the geometric image-quality ratio (not a Strehl ratio: it can exceed 1)."""
    return {"psf": np.asarray(r.psf, dtype=np.float32), "arcmin_per_px": float(r.arcmin_per_px),
            "geometric_image_quality_ratio": float(r.geometric_strehl),
            "bin_arcmin": float(r.bin_arcmin), "rms_spot_arcmin": float(r.rms_spot_arcmin),
            "ee50_arcmin": float(r.ee50_arcmin), "error_estimate": float(r.error_estimate),
            "rays": int(r.rays_traced)}


def _rx_dict(rx, exact=None) -> dict:
    """A prescription (rounded ``rx``) and, when given, its exact optimum's power vector."""
    out = {"sphere_D": rx.sphere_D, "cylinder_D": rx.cylinder_D, "axis_deg": rx.axis_deg,
           "text": str(rx)}
    if exact is not None:
        out["exact"] = {"sphere_D": exact.sphere_D, "cylinder_D": exact.cylinder_D,
                        "axis_deg": exact.axis_deg, "M_D": exact.M_D, "J0_D": exact.J0_D,
                        "J45_D": exact.J45_D}
    return out


def _wave_summary(w) -> dict:
    """What the clinic keeps of a polychromatic wave PSF
    (:class:`~vrr_clinic.optics.wave.psf.WavePSFResult`): the Strehl ratio (≤ 1), the
    radial MTF (full curve and at :data:`MTF_REPORT_CPD`), EE50, the Zernike coefficients
    (OSA/ANSI, µm, stated pupil), the lattice-error estimate and the PSF image."""
    f = np.asarray(w.mtf_cpd, dtype=np.float64)
    m = np.asarray(w.mtf, dtype=np.float64)
    at = {f"{c:g}": (float(np.interp(c, f, m)) if c <= f[-1] else None)
          for c in MTF_REPORT_CPD}
    return {"strehl": float(w.strehl), "ee50_arcmin": float(w.ee50_arcmin),
            "mtf_cpd": f.tolist(), "mtf": m.tolist(), "mtf_at_cpd": at,
            "zernike_um": {str(j): float(v) for j, v in w.zernike_um.items()},
            "zernike_pupil_mm": float(w.zernike_pupil_mm),
            "rms_wavefront_um": float(w.rms_wavefront_um),
            "errors": {k: v for k, v in w.errors.items()},
            "wavelengths_nm": [float(x) for x in w.wavelengths_nm],
            "psf": np.asarray(w.psf, dtype=np.float32), "arcmin_per_px": float(w.arcmin_per_px),
            "seconds": float(w.seconds)}


def _geometric_refraction(e, knobs: dict) -> dict:
    """The founding paper's search: the sphero-cylinder maximising the geometric
    image-quality ratio of the ray-traced PSF (555 nm)."""
    from ...optics.refract import refract

    t0 = time.perf_counter()
    r = refract(e, wavelength_nm=WAVELENGTH_NM, stages=tuple(knobs["refract_stages"]),
                global_evals=int(knobs["refract_global_evals"]),
                local_evals=int(knobs["refract_local_evals"]),
                report_rays=int(knobs["refract_report_rays"]))
    s = r.summary()
    out = _rx_dict(r.rx_rounded, r.rx)
    out.update({"metric": "geometric image-quality ratio (ray histogram peak over the "
                          "diffraction-limited energy in the same bin; can exceed 1, not a "
                          "Strehl ratio)",
                "image_quality_ratio_uncorrected": s["strehl_uncorrected"],
                "image_quality_ratio_corrected": s["rounded"]["strehl"],
                "evaluations": s["evaluations"], "wavelength_nm": WAVELENGTH_NM,
                "seconds": time.perf_counter() - t0})
    return out


def stage_refraction(eye, pupil_mm: float, knobs: dict) -> dict:
    """Objective refraction on wave optics, with the founding paper's method beside it.

    Recommended prescription: the sphero-cylinder maximising the polychromatic visual
    Strehl ratio (VSOTF, :func:`~vrr_clinic.optics.wave.search.wave_refract`), the metric
    that predicts subjective refraction best (Thibos, Hong, Bradley & Applegate 2004, J.
    Vision 4(4):9; Cheng et al. 2004). Beside it the geometric search of the founding
    paper (:func:`_geometric_refraction`). Wave PSFs (7 wavelengths, photopic weights)
    uncorrected and with the rounded recommended lens give the Strehl ratio (≤ 1), MTF,
    EE50 and Zernike coefficients; the through-focus VSOTF around the lens gives the depth
    of focus (:data:`DOF_CRITERION`). The wave sampling is the quality knob
    ``wave_samples`` (lattice points across the pupil); each figure carries the wave
    module's own error estimate (the same computation on a lattice 0.7 x as fine, and the
    analytic-vs-traced lens change of the search). Geometric PSFs with the recommended lens
    are kept for the vision stage's convolution."""
    from ...optics.correction import Correction
    from ...optics.wave.psf import wave_psf
    from ...optics.wave.search import wave_refract

    t0 = time.perf_counter()
    e = eye.with_pupil(float(pupil_mm))
    samples = int(knobs["wave_samples"])
    timing: dict[str, float] = {}
    tw = time.perf_counter()
    w = wave_refract(e, metric="vsotf", polychromatic=True, samples=samples,
                     wavelength_nm=WAVELENGTH_NM)
    timing["vsotf_search"] = time.perf_counter() - tw
    rx = w.rx_rounded
    tg = time.perf_counter()
    geo = _geometric_refraction(e, knobs)
    timing["geometric_search"] = time.perf_counter() - tg
    tp = time.perf_counter()
    kw = dict(polychromatic=True, samples=samples, wavelength_nm=WAVELENGTH_NM,
              bin_arcmin=0.25)
    wb = wave_psf(e, **kw)
    wa = wave_psf(e, correction=Correction(rx), **kw)
    timing["wave_psfs"] = time.perf_counter() - tp
    tt = time.perf_counter()
    ws = w.summary()
    tf = _through_focus_and_geometric_figures(e, rx, geo, ws, wa, samples, knobs, kw)
    timing["through_focus"] = time.perf_counter() - tt
    geo_psfs = {}
    if knobs.get("vision_optics", "wave") == "geometric":  # only then does vision reuse them
        tv = time.perf_counter()
        geo_psfs = _geometric_psfs(e, rx, int(knobs["psf_rays"]))
        timing["geometric_psfs_for_vision"] = time.perf_counter() - tv
    rec = _recommended(rx, w, ws)
    return {"status": "ok", "rx": w.rx, "rx_rounded": rx,
            "prescription": _rx_dict(rx),
            "prescription_exact": rec["exact"],
            "recommended": rec, "geometric": geo,
            "strehl_uncorrected": float(wb.strehl), "strehl_corrected": float(wa.strehl),
            "vsotf_uncorrected": ws["vsotf_uncorrected"],
            "vsotf_corrected": ws["rounded"]["vsotf"],
            "wave_before": _wave_summary(wb), "wave_after": _wave_summary(wa),
            "pupil_mm": float(pupil_mm), "wave_samples": samples,
            "through_focus": tf, **geo_psfs, "timing": timing,
            "seconds": time.perf_counter() - t0}


def _through_focus_and_geometric_figures(e, rx, geo: dict, ws: dict, wa, samples: int,
                                         knobs: dict, kw: dict) -> dict:
    """The through-focus VSOTF around the recommended lens ``rx`` (returned), on one
    analytic objective whose box also reaches the geometric lens; the geometric lens's
    VSOTF and wave Strehl ratio are added to ``geo`` (the recommended lens's own figures
    when both round to the same lens)."""
    from ...optics.correction import Correction, SpheroCyl
    from ...optics.wave.psf import wave_psf
    from ...optics.wave.search import WaveObjective, wave_through_focus

    geo_rx = SpheroCyl(geo["sphere_D"], geo["cylinder_D"], geo["axis_deg"])
    pv_rx = np.array(rx.power_vector())
    pv_geo = np.array(geo_rx.power_vector())
    reach = float(np.abs(pv_geo - pv_rx).max())
    box = max(abs(TF_RANGE_D[0]), abs(TF_RANGE_D[1]), reach + 0.25)
    obj = WaveObjective(e, start_pv=pv_rx, wavelength_nm=WAVELENGTH_NM, polychromatic=True,
                        samples=samples, box_D=box, padding=None)  # VSOTF's padding
    tf = wave_through_focus(e, rx, objective=obj, range_D=TF_RANGE_D,
                            step_D=float(knobs["tf_step_D"]), criterion=DOF_CRITERION)
    tf["criterion_reference"] = ("half-maximum criterion (Marcos, Moreno & Navarro 1999, "
                                 "Vision Res. 39:2039) on the VSOTF")
    if str(geo_rx) == str(rx):  # the same rounded lens: the same figures
        v_geo, s_geo = ws["rounded"]["vsotf"], float(wa.strehl)
        how = "the same rounded lens as the recommended one"
    else:
        v_geo = obj.metrics(pv_geo)[0]
        s_geo = float(wave_psf(e, correction=Correction(geo_rx), error_estimate=False,
                               **kw).strehl)
        how = ("Strehl ratio from its wave PSF; VSOTF by the analytic lens change around "
               f"the recommended lens ({reach:.2f} D away)")
    geo.update({"vsotf": float(v_geo), "strehl": float(s_geo),
                "wave_figures": f"polychromatic, with the geometric lens: {how}"})
    return tf


def _geometric_psfs(e, rx, rays: int) -> dict:
    """Geometric PSFs (555 nm) without and with ``rx``, for a geometric vision stage."""
    from ...optics.correction import Correction
    from ...optics.psf import geometric_psf

    before = geometric_psf(e, wavelength_nm=WAVELENGTH_NM, rays=rays)
    after = geometric_psf(e, wavelength_nm=WAVELENGTH_NM, rays=rays,
                          correction=Correction(rx))
    return {"psf_before": _psf_summary(before), "psf_after": _psf_summary(after)}


def _recommended(rx, w, ws: dict) -> dict:
    """The recommended (VSOTF) prescription: rounded and exact, its VSOTF uncorrected and
    corrected, the search's evaluations and error estimate."""
    rec = _rx_dict(rx, w.rx)
    rec.update({"metric": "vsotf", "metric_name": "visual Strehl ratio (VSOTF), "
                "polychromatic 400-700 nm, photopic weights",
                "vsotf_uncorrected": ws["vsotf_uncorrected"],
                "vsotf_corrected": ws["rounded"]["vsotf"],
                "evaluations": ws["evaluations"],
                "error_estimate": {"analytic_vs_traced": ws["analytic_vs_traced"]}})
    return rec
