"""The observer on an optics eye: the eye's wave PSF behind a correction (monochromatic
first when that already decides), the age's pupil, veil, noise and blur, and the acuity;
``vrr acuity``'s wave-optics path and the VSOTF of the PSF it used."""

from __future__ import annotations

import math
import time

import numpy as np

from ...errors import UserError
from .age import age_pupil_mm, blur_for_age, noise_for_age, scatter_fraction
from .letters import _neural
from .parameters import (
    AGE_BLUR_PER_DECADE,
    AGE_NOISE_LOG10_PER_DECADE,
    CHART_TOP_LOGMAR,
    CRITERION,
    LARGE_LETTER_ARCMIN,
    NEURAL_BLUR_ARCMIN,
    NOISE_DENSITY,
    TEMPLATES,
    TRIALS,
)
from .search import _Curve, acuity_from_otf

__all__ = ["observer_acuity", "wave_acuity", "psf_vsotf"]


def _wave(eye, pupil_mm, correction, distance_m, polychromatic, samples, stiles_crawford):
    from ...optics.wave import wave_psf

    return wave_psf(eye.with_pupil(float(pupil_mm)), correction=correction,
                    object_distance_m=distance_m, polychromatic=polychromatic,
                    samples=samples, bin_arcmin=0.5, error_estimate=False,
                    stiles_crawford=stiles_crawford, keep_wavefronts=True)


def _blur_radius_arcmin(wave) -> float:
    return 0.5 * wave.sampling.fov_needed_rad * 180 * 60 / math.pi


def observer_acuity(eye, *, pupil_mm: float | None = None, age_years: float | None = None,
                    correction=None, distance_m: float = 4.0, contrast: float = 0.95,
                    polychromatic: bool = True, luminance_cd_m2: float = 160.0,
                    pigmentation: float = 0.5, noise_density: float = NOISE_DENSITY,
                    trials: int = TRIALS, samples: int = 64, wave=None,
                    templates: str = TEMPLATES,
                    neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN,
                    stiles_crawford: bool = True,
                    age_noise_per_decade: float = AGE_NOISE_LOG10_PER_DECADE,
                    age_blur_per_decade: float = AGE_BLUR_PER_DECADE,
                    keep_wave: bool = False) -> dict:
    """Predicted acuity of ``eye`` (optics eye) with ``correction`` for a chart at
    ``distance_m`` (the package docstring). ``pupil_mm`` defaults to :func:`age_pupil_mm` at the
    chart luminance and the age (25 when not given); ``age_years`` also sets the scatter
    veil, the neural noise and the neural blur. ``wave``: a precomputed
    :class:`~vrr_clinic.optics.wave.WavePSFResult` to use instead of tracing (then no
    monochromatic pre-check); ``keep_wave``: return the PSF used under ``"wave"`` (else the
    result is JSON-ready)."""
    t0 = time.perf_counter()
    age = 25.0 if age_years is None else float(age_years)
    if not (5.0 <= age <= 100.0):
        raise UserError(f"age must be between 5 and 100 years, got {age:g}")
    src = "given"
    if pupil_mm is None:
        pupil_mm = age_pupil_mm(age, luminance_cd_m2)
        src = f"Watson & Yellott 2012 at {luminance_cd_m2:g} cd/m2, age {age:g}"
    if not (0.5 <= pupil_mm <= 10.0):
        raise UserError(f"pupil must be 0.5 to 10 mm, got {pupil_mm:g}")
    scat = scatter_fraction(age, pigmentation)
    noise = noise_for_age(age, noise_density, age_noise_per_decade)
    nblur = blur_for_age(age, neural_blur_arcmin, age_blur_per_decade)
    kw = dict(contrast=contrast, scatter=scat, noise_density=noise, trials=trials,
              templates=templates, neural_blur_arcmin=nblur)
    light = "given PSF"
    res = None
    if wave is None:
        light = "7 wavelengths, V(lambda)" if polychromatic else "555 nm"
        if polychromatic:  # monochromatic pre-check: an eye far off the chart stops here
            mono = _wave(eye, pupil_mm, correction, distance_m, False, samples,
                         stiles_crawford)
            c = _Curve(mono.otf, mono.otf_step_cpd, contrast * (1.0 - scat), noise,
                       _blur_radius_arcmin(mono), trials, 0, templates, nblur,
                       LARGE_LETTER_ARCMIN)
            if c(CHART_TOP_LOGMAR + 0.2) < 0.1 + 0.9 * CRITERION:
                res = acuity_from_otf(mono.otf, mono.otf_step_cpd,
                                      blur_radius_arcmin=_blur_radius_arcmin(mono), **kw)
                wave, light = mono, "555 nm (off the chart at 555 nm: the polychromatic " \
                                    "PSF is not needed)"
        if res is None:
            wave = _wave(eye, pupil_mm, correction, distance_m, polychromatic, samples,
                         stiles_crawford)
    if res is None:
        res = acuity_from_otf(wave.otf, wave.otf_step_cpd,
                              blur_radius_arcmin=_blur_radius_arcmin(wave), **kw)
    res.update({"pupil_mm": float(pupil_mm), "pupil_source": src, "age_years": age,
                "scatter_fraction": scat, "neural_blur_arcmin": nblur,
                "strehl": wave.strehl, "light": light,
                "polychromatic": bool(wave.polychromatic), "stiles_crawford":
                bool(wave.stiles_crawford), "distance_m": distance_m,
                "seconds": time.perf_counter() - t0})
    if keep_wave:
        res["wave"] = wave
    return res


def wave_acuity(eye_name: str, *, correction: str | None = None, pupil_mm: float | None = None,
                age_years: float | None = None, distance_m: float = 4.0,
                contrast: float = 0.95, trials: int = TRIALS, templates: str = TEMPLATES
                ) -> dict:
    """``vrr acuity`` with wave optics: load the eye, parse the correction, predict the
    acuity (:func:`observer_acuity`) and the VSOTF of the PSF it used (:func:`psf_vsotf`:
    no second trace)."""
    from ...optics.correction import correction_from_text
    from ...optics.eyes import load_eye

    corr = correction_from_text(correction)
    age = 25.0 if age_years is None else float(age_years)
    p = age_pupil_mm(age) if pupil_mm is None else float(pupil_mm)
    eye = load_eye(eye_name, pupil_mm=p)
    res = observer_acuity(eye, pupil_mm=p, age_years=age, correction=corr,
                          distance_m=distance_m, contrast=contrast, trials=trials,
                          templates=templates, keep_wave=True)
    wave = res.pop("wave")
    if pupil_mm is None:
        res["pupil_source"] = f"Watson & Yellott 2012 at 160 cd/m2, age {age:g}"
    res["vsotf"] = psf_vsotf(wave)
    res["vsotf_definition"] = ("CSF_N-weighted Re OTF over the diffraction-limited OTF of the "
                               "same (Stiles-Crawford apodised) pupil, light as 'light'")
    res["optics"] = "wave"
    return res


def psf_vsotf(wave) -> float:
    """VSOTF (:func:`vrr_clinic.optics.wave.metrics.vsotf`) of a wave PSF computed with
    ``keep_wavefronts``: its OTF against the diffraction-limited OTF of the same pupil
    amplitudes and spectral weights, both cut to the CSF_N's support (60 c/deg)."""
    from ...optics.wave import fftpsf as F
    from ...optics.wave.metrics import NEURAL_CUTOFF_CPD, vsotf

    if not wave.wavefronts:
        raise ValueError("psf_vsotf needs a wave PSF computed with keep_wavefronts=True")
    dl = None
    for wf, wt in zip(wave.wavefronts, wave.weights, strict=True):
        p0 = F.pupil_function(wf.amplitude, np.zeros_like(wf.opd_um), wf.wavelength_nm)
        psf = F.psf_from_field(F.far_field(p0), p0)
        dl = wt * psf if dl is None else dl + wt * psf
    dl_otf = F.otf_from_psf(dl)
    n = wave.otf.shape[0]
    c = n // 2
    half = min(c, int(math.ceil(NEURAL_CUTOFF_CPD / wave.otf_step_cpd)) + 1)
    sl = slice(c - half, c + half + 1)
    f = (np.arange(2 * half + 1) - half) * wave.otf_step_cpd
    weight = _neural(np.hypot(f[:, None], f[None, :]), 0.0)
    return vsotf(wave.otf[sl, sl], dl_otf[sl, sl], wave.otf_step_cpd, weight=weight)
