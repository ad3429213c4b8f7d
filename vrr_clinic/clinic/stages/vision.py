"""The vision stage's runner: the simulated Snellen chart and night road, uncorrected and
corrected, with the patient's PSFs (or those the refraction stage already traced)."""

from __future__ import annotations

import time

import numpy as np

from .results import WAVELENGTH_NM, is_ok, unavailable

__all__ = ["stage_vision", "psfs_from_refraction"]


def _eye_psf(eye, pupil_mm: float, rx, knobs: dict, label: str, arcmin_per_px: float):
    from ...vision.eye_psfs import patient_psf

    return patient_psf(eye, pupil_mm, rx, arcmin_per_px=arcmin_per_px,
                       optics=knobs.get("vision_optics", "wave"),
                       samples=int(knobs["wave_samples"]), rays=int(knobs["psf_rays"]),
                       label=label, wavelength_nm=WAVELENGTH_NM)


def psfs_from_refraction(refr: dict | None) -> dict:
    """The photopic PSFs the refraction stage already traced (same eye, pupil, wavelength
    and ray count), as vision-stage EyePSFs: {"uncorrected": ..., "corrected": ...}."""
    if not is_ok(refr) or "psf_before" not in refr:  # traced only for geometric vision
        return {}
    from ...vision.eye_psfs import EyePSF

    out = {}
    for label, key in (("uncorrected", "psf_before"), ("corrected", "psf_after")):
        d = refr[key]
        k = np.asarray(d["psf"], dtype=np.float64)
        if k.shape[0] % 2 == 0:
            k = np.pad(k, ((0, 1), (0, 1)))
        out[label] = EyePSF(k / k.sum(), float(d["arcmin_per_px"]), None, f"patient:{label}",
                            0.0, {"geometric_image_quality_ratio":
                                  d["geometric_image_quality_ratio"]})
    return out


def stage_vision(eye, rx, pupil_photopic_mm: float, pupil_mesopic_mm: float,
                 age_years: float, knobs: dict, psfs: dict | None = None,
                 night_unavailable: str | None = None) -> dict:
    """What the patient sees: Snellen chart (photopic pupil) and the night road (mesopic
    pupil, CIE 146 glare for the patient's age), uncorrected and corrected, tone-mapped to
    8-bit sRGB for the report. ``night_unavailable``: why the night road cannot be shown
    (e.g. the measured cornea does not cover the mesopic pupil); it is then
    ``{"night": unavailable}``."""
    from ...vision.charts import ChartSpec, render_chart
    from ...vision.glare import GlareModel
    from ...vision.night_driving import night_driving
    from ...vision.simulate import simulate
    from ...vision.tonemap import tonemap

    t0 = time.perf_counter()
    age = float(min(max(age_years, 1.0), 100.0))
    glare = GlareModel("cie", age, 0.5)
    chart = render_chart(ChartSpec.load("snellen"),
                         arcmin_per_px=float(knobs["chart_arcmin_per_px"])).image
    w, h = knobs["night_size_px"]
    night = None if night_unavailable else night_driving(int(w), int(h),
                                                          float(knobs["night_fov_deg"]))
    la_chart = float(np.median(chart.luminance()))
    out = {"status": "ok", "chart_arcmin_per_px": chart.arcmin_per_px,
           "night_arcmin_per_px": None if night is None else night.arcmin_per_px,
           "glare": f"CIE 146, age {age:g}", "images": {}, "info": {},
           "psf_optics": ("polychromatic wave optics (R, G, B PSFs)"
                          if knobs.get("vision_optics", "wave") == "wave"
                          else "geometric (ray histogram, 555 nm)")}
    if night_unavailable:
        out["night"] = unavailable(night_unavailable)
    out["images"]["chart_original"] = tonemap(chart, la_chart)
    if night is not None:
        out["images"]["night_original"] = tonemap(night)
    for label, corr in (("uncorrected", None), ("corrected", rx)):
        if label == "corrected" and corr is None:
            continue
        geo = knobs.get("vision_optics", "wave") == "geometric"
        pc = ((psfs or {}).get(label) if geo else None) or _eye_psf(
            eye, pupil_photopic_mm, corr, knobs, label, chart.arcmin_per_px)
        sc = simulate(chart, pc, glare=glare)
        out["images"][f"chart_{label}"] = tonemap(sc.image, la_chart)
        out["info"][label] = {"chart_energy_in": sc.info.get("energy_in"),
                              "chart_energy_out": sc.info.get("energy_out")}
        if night is not None:
            pn = _eye_psf(eye, pupil_mesopic_mm, corr, knobs, label, night.arcmin_per_px)
            sn = simulate(night, pn, glare=glare)
            out["images"][f"night_{label}"] = tonemap(sn.image, None)
            out["info"][label].update(night_bright_sources=sn.info.get("bright_sources"),
                                      glare_fraction=sn.info.get("glare_fraction"))
    out["seconds"] = time.perf_counter() - t0
    return out
