"""The observer's constants: the calibrated ones (each with its anchor, re-derived by
:mod:`.calibration`), the letter-identification channels and the search's settings."""

from __future__ import annotations

import numpy as np

__all__ = ["NOISE_DENSITY", "NEURAL_BLUR_ARCMIN", "LARGE_LETTER_ARCMIN",
           "AGE_NOISE_LOG10_PER_DECADE", "AGE_BLUR_PER_DECADE", "CHANNELS_C_PER_LETTER",
           "CHANNEL_OCTAVES", "CHART_TOP_LOGMAR", "CHART_BOTTOM_LOGMAR", "SEARCH_CAP_LOGMAR",
           "TRIALS", "CRITERION", "TEMPLATES", "PX_PER_LETTER", "MAX_CANVAS_PX"]

#: observer noise spectral density N₀, contrast² · arcmin² (anchor: Pelli–Robson, young)
NOISE_DENSITY = 4.23e-4
#: σ of the Gaussian neural blur, arcmin (anchor: best-corrected young acuity)
NEURAL_BLUR_ARCMIN = 1.2
#: letter height above which the noise grows as h² (contrast sensitivity levels off)
LARGE_LETTER_ARCMIN = 45.0
#: neural loss with age: log10 of the noise factor per decade above 30 (anchor: Pelli–Robson)
AGE_NOISE_LOG10_PER_DECADE = 0.069
#: neural blur growth with age: fraction of σ added per decade above 30 (anchor: Elliott 1995)
AGE_BLUR_PER_DECADE = 0.082
#: centres of the letter-identification channels, cycles per letter height
CHANNELS_C_PER_LETTER = tuple(float(2.0 ** e) for e in np.arange(0.5, 2.51, 0.25))
#: log2 standard deviation of a channel (1.6 octaves full width at half height)
CHANNEL_OCTAVES = 0.68
CHART_TOP_LOGMAR = 1.0
CHART_BOTTOM_LOGMAR = -0.3
SEARCH_CAP_LOGMAR = 2.5
TRIALS = 2000
CRITERION = 0.5  # chance-corrected proportion correct at threshold
TEMPLATES = "sharp"
PX_PER_LETTER = 40
MAX_CANVAS_PX = 1024
_YOUNG_AGE = 30.0
