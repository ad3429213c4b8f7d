"""The psychometric curve of one observer on one OTF and the top-down threshold search:
acuity (threshold logMAR) and letter contrast sensitivity from an OTF."""

from __future__ import annotations

import math

import numpy as np

from ...errors import UserError
from .letters import _draws, _letter_stats, _p_correct
from .parameters import (
    CHANNELS_C_PER_LETTER,
    CHART_TOP_LOGMAR,
    CRITERION,
    LARGE_LETTER_ARCMIN,
    NEURAL_BLUR_ARCMIN,
    NOISE_DENSITY,
    SEARCH_CAP_LOGMAR,
    TEMPLATES,
    TRIALS,
)

__all__ = ["acuity_from_otf", "letter_contrast_sensitivity", "snellen_text"]


def snellen_text(logmar: float, off_chart: bool) -> str:
    """20/x of the nearest chart line, or 'worse than 20/200' off the chart."""
    from ..charts import logmar_to_snellen

    if off_chart:
        return f"worse than {logmar_to_snellen(CHART_TOP_LOGMAR)}"
    return logmar_to_snellen(logmar)


class _Curve:
    """P(logMAR) of one observer on one OTF, memoised."""

    def __init__(self, otf, step_cpd, contrast, noise_density, blur_radius_arcmin, trials,
                 seed, templates, neural_blur, large_letter_arcmin):
        self.args = (otf, step_cpd, blur_radius_arcmin, neural_blur, templates)
        self.contrast = contrast
        self.noise = noise_density
        self.large = large_letter_arcmin
        self.draws = _draws(int(trials), int(seed))
        self.templates = templates
        self.points: dict[float, float] = {}
        self.channel: dict[float, float] = {}

    def __call__(self, lm: float) -> float:
        key = round(float(lm), 4)
        if key not in self.points:
            h = 5.0 * 10.0**key
            otf, step, br, nb, tm = self.args
            bias, gram = _letter_stats(otf, step, h, br, nb, tm)
            noise = self.noise * (1.0 + (h / self.large) ** 2) if self.large else self.noise
            p, k = _p_correct(bias, gram, noise, self.contrast, self.draws, self.templates)
            self.points[key] = p
            self.channel[key] = (float(CHANNELS_C_PER_LETTER[k]) if tm != "blurred"
                                 else float("nan"))
        return self.points[key]


def _threshold(curve: _Curve, target: float, top: float, cap: float = SEARCH_CAP_LOGMAR,
               bottom: float = -0.6) -> tuple[float, bool]:
    """Top-down search: the threshold logMAR (P crosses ``target``) and whether it was found
    (False: not read even at ``cap``, or read even at ``bottom``)."""
    if curve(top) >= target:  # read at the top: step down until a size is not read
        hi = top
        lo = hi - 0.3
        while curve(lo) >= target:
            hi, lo = lo, lo - 0.3
            if lo < bottom:
                return bottom, False
    else:  # off the chart: step up until a size is read
        lo = top
        hi = lo + 0.3
        while curve(hi) < target:
            lo, hi = hi, hi + 0.3
            if hi > cap:
                return cap, False
    for _ in range(6):  # bisection to 0.3/64 ≈ 0.005
        mid = 0.5 * (lo + hi)
        if curve(mid) >= target:
            hi = mid
        else:
            lo = mid
    plo, phi = curve(lo), curve(hi)
    t = lo + (target - plo) * (hi - lo) / (phi - plo) if phi > plo else hi
    return float(t), True


def acuity_from_otf(otf: np.ndarray, step_cpd: float, *, contrast: float = 0.95,
                    scatter: float = 0.0, noise_density: float = NOISE_DENSITY,
                    blur_radius_arcmin: float = 10.0, trials: int = TRIALS, seed: int = 0,
                    chart_top_logmar: float = CHART_TOP_LOGMAR, templates: str = TEMPLATES,
                    neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN,
                    large_letter_arcmin: float = LARGE_LETTER_ARCMIN) -> dict:
    """Threshold logMAR of the observer (the package docstring) for a centred OTF of frequency
    step ``step_cpd`` (c/deg). ``noise_density`` is N₀ · k(age); ``blur_radius_arcmin`` the
    PSF's radius (sets the canvas so blurred letters do not wrap)."""
    if not (0 < contrast <= 1):
        raise UserError(f"contrast must be in (0, 1], got {contrast}")
    if templates not in ("sharp", "blurred"):
        raise UserError(f"templates must be sharp or blurred, got {templates!r}")
    from ...blas import single_blas_thread

    c_eff = contrast * (1.0 - scatter)
    curve = _Curve(otf, step_cpd, c_eff, noise_density, blur_radius_arcmin, trials, seed,
                   templates, neural_blur_arcmin, large_letter_arcmin)
    target = 0.1 + 0.9 * CRITERION
    with single_blas_thread():  # small products: BLAS threads only wait on a busy machine
        lm_thr, found = _threshold(curve, target, chart_top_logmar)
    off = lm_thr > chart_top_logmar + 1e-9
    near = min(curve.points, key=lambda k: abs(k - lm_thr))
    return {"logmar": round(float(lm_thr), 3), "off_chart": bool(off),
            "snellen": snellen_text(lm_thr, off), "threshold_found": bool(found),
            "psychometric": {f"{k:.3f}": v for k, v in sorted(curve.points.items())},
            "channel_c_per_letter": curve.channel.get(near),
            "criterion": "chance-corrected proportion correct 0.5 (an ETDRS letter-by-letter "
                         "score is on average 0.05 higher)",
            "contrast_retinal": c_eff, "noise_density": noise_density,
            "evaluations": len(curve.points)}


def letter_contrast_sensitivity(otf: np.ndarray, step_cpd: float, size_arcmin: float, *,
                                noise_density: float = NOISE_DENSITY, scatter: float = 0.0,
                                criterion_p: float = 0.5, blur_radius_arcmin: float = 10.0,
                                trials: int = TRIALS, templates: str = TEMPLATES,
                                neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN,
                                large_letter_arcmin: float = LARGE_LETTER_ARCMIN) -> float:
    """log10 contrast sensitivity (chart contrast) for identifying letters of height
    ``size_arcmin``: the contrast where the proportion correct is ``criterion_p`` (½ is the
    Pelli–Robson 2-of-3 rule at its 50 % point)."""
    from scipy.optimize import brentq

    from ...blas import single_blas_thread

    with single_blas_thread():
        return _letter_cs(otf, step_cpd, size_arcmin, noise_density, scatter, criterion_p,
                          blur_radius_arcmin, trials, templates, neural_blur_arcmin,
                          large_letter_arcmin, brentq)


def _letter_cs(otf, step_cpd, size_arcmin, noise_density, scatter, criterion_p,
               blur_radius_arcmin, trials, templates, neural_blur_arcmin,
               large_letter_arcmin, brentq) -> float:
    bias, gram = _letter_stats(otf, step_cpd, size_arcmin, blur_radius_arcmin,
                               neural_blur_arcmin, templates)
    h = float(size_arcmin)
    noise = noise_density * (1.0 + (h / large_letter_arcmin) ** 2)
    draws = _draws(int(trials), 0)

    def f(log_c):
        return _p_correct(bias, gram, noise, 10.0**log_c, draws, templates)[0] - criterion_p

    if f(0.0) < 0:
        return float("-inf")
    lc = brentq(f, -5.0, 0.0, xtol=1e-3)
    return float(-(lc - math.log10(1.0 - scatter)))
