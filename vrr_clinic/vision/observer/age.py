"""What an observer's age changes: the pupil for a luminance, the scatter veil, the neural
noise and the neural blur."""

from __future__ import annotations

from .parameters import (
    _YOUNG_AGE,
    AGE_BLUR_PER_DECADE,
    AGE_NOISE_LOG10_PER_DECADE,
    NEURAL_BLUR_ARCMIN,
    NOISE_DENSITY,
)

__all__ = ["age_pupil_mm", "scatter_fraction", "noise_for_age", "blur_for_age"]


def age_pupil_mm(age_years: float, luminance_cd_m2: float = 160.0,
                 field_deg: float = 20.0) -> float:
    """Pupil diameter (mm): Watson & Yellott (2012) unified formula, the Stanley–Davies
    formula for the field's luminance × area (deg²) plus the age term
    (y − 28.58)(0.02132 − 0.009562 D_SD)."""
    f = luminance_cd_m2 * field_deg * field_deg
    x = (f / 846.0) ** 0.41
    d_sd = 7.75 - 5.75 * x / (x + 2.0)
    return float(d_sd + (age_years - 28.58) * (0.02132 - 0.009562 * d_sd))


def scatter_fraction(age_years: float, pigmentation: float = 0.5,
                     chart_field_deg: float = 10.0) -> float:
    """Fraction of the light the CIE 146 glare spread function spreads beyond 0.1° within
    ``chart_field_deg`` of the line of sight (the veil over a uniform chart)."""
    from ..glare import cie_gsf, solid_angle_integral

    return float(solid_angle_integral(lambda t: cie_gsf(t, age_years, pigmentation), 0.1,
                                      chart_field_deg))


def noise_for_age(age_years: float, noise_density: float = NOISE_DENSITY,
                  per_decade: float = AGE_NOISE_LOG10_PER_DECADE) -> float:
    """N₀ · k(age): the neural noise of an observer of ``age_years``."""
    return float(noise_density * 10.0 ** (per_decade * max(0.0, age_years - _YOUNG_AGE) / 10.0))


def blur_for_age(age_years: float, neural_blur_arcmin: float = NEURAL_BLUR_ARCMIN,
                 per_decade: float = AGE_BLUR_PER_DECADE) -> float:
    """σ of the neural blur (arcmin) of an observer of ``age_years``:
    σ₀ (1 + g · max(0, age − 30)/10), g = ``per_decade``."""
    return float(neural_blur_arcmin * (1.0 + per_decade * max(0.0, age_years - _YOUNG_AGE)
                                       / 10.0))
