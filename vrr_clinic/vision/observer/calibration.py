"""Each calibrated constant re-derived from its published anchor (the package docstring
lists them): the neural noise, its growth with age and the neural blur's growth with age."""

from __future__ import annotations

from .age import age_pupil_mm, blur_for_age, noise_for_age, scatter_fraction
from .eye import _blur_radius_arcmin, _wave
from .parameters import NEURAL_BLUR_ARCMIN, NOISE_DENSITY, TRIALS
from .search import acuity_from_otf, letter_contrast_sensitivity

__all__ = ["calibrate_noise", "calibrate_age_noise", "calibrate_age_blur"]


def _pelli_robson_cs(age_years: float, noise_density: float, per_decade: float,
                     neural_blur_arcmin: float, letter_deg: float = 2.8,
                     distance_m: float = 1.0, luminance_cd_m2: float = 85.0,
                     trials: int = TRIALS) -> float:
    """Monocular Pelli–Robson log CS of the Navarro eye at ``age_years`` (pupil of the age at
    the chart's luminance, scatter veil of the age, focused by its VSOTF refraction for the
    chart's distance), per-letter P = ½ (a triplet passed with probability ½)."""
    from ...optics.correction import Correction
    from ...optics.eyes import load_eye
    from ...optics.wave.search import wave_refract

    p = age_pupil_mm(age_years, luminance_cd_m2)
    eye = load_eye("navarro", pupil_mm=p)
    rx = wave_refract(eye, polychromatic=True, object_distance_m=distance_m).rx
    w = _wave(eye, p, Correction(rx), distance_m, True, 64, True)
    return letter_contrast_sensitivity(
        w.otf, w.otf_step_cpd, letter_deg * 60.0,
        noise_density=noise_for_age(age_years, noise_density, per_decade),
        scatter=scatter_fraction(age_years), blur_radius_arcmin=_blur_radius_arcmin(w),
        trials=trials, neural_blur_arcmin=blur_for_age(age_years, neural_blur_arcmin))


def _bisect(f, lo: float, hi: float, n: int) -> float:
    """The root of a decreasing ``f`` in [lo, hi] by ``n`` bisections."""
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def calibrate_noise(target_log_cs: float = 1.84, age_years: float = 30.0,
                    letter_deg: float = 2.8, distance_m: float = 1.0,
                    luminance_cd_m2: float = 85.0, trials: int = TRIALS,
                    neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN) -> float:
    """Re-derive :data:`NOISE_DENSITY` from its anchor (the package docstring): the noise at which
    the Navarro eye, focused on a Pelli–Robson chart at 1 m (85 cd/m², pupil of the age),
    identifies 2.8° Sloan letters at log CS ``target_log_cs`` (bisection in log N₀)."""
    log_n = _bisect(lambda x: _pelli_robson_cs(age_years, 10**x, 0.0, neural_blur_arcmin,
                                               letter_deg, distance_m, luminance_cd_m2,
                                               trials) - target_log_cs, -6.0, -1.0, 16)
    return float(10**log_n)


def calibrate_age_noise(target_log_cs: float = 1.68, age_years: float = 65.0,
                        noise_density: float = NOISE_DENSITY, trials: int = TRIALS,
                        neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN) -> float:
    """Re-derive :data:`AGE_NOISE_LOG10_PER_DECADE` from its anchor: the neural noise growth
    per decade above 30 at which the Navarro eye of ``age_years`` (its pupil and scatter
    veil included) reads the Pelli–Robson chart at ``target_log_cs`` (monocular 1.68 at 60
    and over, Mäntyjärvi & Laitinen 2001)."""
    return float(_bisect(lambda a: _pelli_robson_cs(age_years, noise_density, a,
                                                    neural_blur_arcmin, trials=trials)
                         - target_log_cs, 0.0, 1.0, 14))


def _young_old_eyes(ages, distance_m: float = 4.0, luminance_cd_m2: float = 160.0):
    """(age, wave PSF) of the Navarro eye at each age: pupil of the age, VSOTF refraction."""
    from ...optics.correction import Correction
    from ...optics.eyes import load_eye
    from ...optics.wave.search import wave_refract

    out = []
    for a in ages:
        p = age_pupil_mm(a, luminance_cd_m2)
        eye = load_eye("navarro", pupil_mm=p)
        rx = wave_refract(eye, polychromatic=True, object_distance_m=distance_m).rx
        out.append((a, _wave(eye, p, Correction(rx), distance_m, True, 64, True)))
    return out


def calibrate_age_blur(target_delta_logmar: float = 0.14, ages=(27.0, 77.0),
                       trials: int = TRIALS) -> float:
    """Re-derive :data:`AGE_BLUR_PER_DECADE` from its anchor: the neural-blur growth per
    decade at which best-corrected acuity (Navarro eye, pupil of the age at 160 cd/m²,
    scatter and neural noise of the age) worsens by ``target_delta_logmar`` from the first
    to the second age — Elliott, Yang & Whitaker (1995): −0.16 at 25–29, −0.02 over 75."""
    eyes = _young_old_eyes(ages)

    def delta(g):
        lm = [acuity_from_otf(w.otf, w.otf_step_cpd, scatter=scatter_fraction(a),
                              noise_density=noise_for_age(a),
                              blur_radius_arcmin=_blur_radius_arcmin(w), trials=trials,
                              neural_blur_arcmin=blur_for_age(a, per_decade=g))["logmar"]
              for a, w in eyes]
        return lm[1] - lm[0]

    return float(_bisect(lambda g: target_delta_logmar - delta(g), 0.0, 1.0, 12))
