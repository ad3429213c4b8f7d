"""A calibrated observer: predicted letter acuity from the wave OTF.

One module per step: ``parameters`` (the calibrated constants), ``age`` (pupil, scatter
veil, neural noise and blur of an age), ``letters`` (the Sloan letters, their templates and
the template-matching decision in the frequency domain), ``search`` (the psychometric
curve and the top-down threshold search: acuity and letter contrast sensitivity from an
OTF), ``eye`` (the observer on an optics eye: :func:`observer_acuity`, ``vrr acuity``) and
``calibration`` (each constant re-derived from its anchor).

The structure is that of Watson & Ahumada (2008, "Predicting visual acuity from wavefront
aberrations", J. Vision 8(4):17): optical filtering by the eye's polychromatic OTF, neural
filtering, additive neural noise and a template-matching decision on the 10 Sloan letters.
For a letter of height h (arcmin):

1. **Optics.** The polychromatic wave OTF (7 wavelengths, V(λ), Stiles–Crawford apodisation
   ρ = 0.05 mm⁻² by default) of the eye behind the correction, for the chart's distance. The
   chart's letter contrast C is lowered to C (1 − f) by the veil of the age's intraocular
   scatter (f: the CIE 146:2002 glare spread function integrated from 0.1° to 10°).
2. **Neural transfer.** NTF(f) = CSF_N(f) · exp(−2π²σ²f²): CSF_N is
   :func:`vrr_clinic.optics.wave.metrics.neural_csf` (the Mannos–Sakrison CSF over Watson's
   mean optical MTF, cut at 60 c/deg — the same neural weighting as the VSOTF) and σ
   :data:`NEURAL_BLUR_ARCMIN` a Gaussian neural blur.
3. **Noise.** White Gaussian noise of spectral density N(h) = N₀ · k(age) · (1 + (h/h₀)²)
   (contrast² · arcmin²) after the neural transfer. N₀ = :data:`NOISE_DENSITY`; the size term,
   h₀ = :data:`LARGE_LETTER_ARCMIN` = 45′, makes letter contrast sensitivity level off for
   large letters as human letter contrast sensitivity does (Watson & Ahumada 2015,
   J. Vision 15(2):15: sensitivity "asymptotes at a symbol size of about 1 degree");
   k(age) = 10^(a · max(0, age − 30)/10), a = :data:`AGE_NOISE_LOG10_PER_DECADE`, the
   neural loss of letter contrast sensitivity with age. The neural blur also grows with
   age: σ(age) = σ₀ (1 + g · max(0, age − 30)/10), g = :data:`AGE_BLUR_PER_DECADE`
   (:func:`blur_for_age`; the loss of foveal neural resolution, not the optics).
4. **Decision.** The observer remembers the sharp letters (it does not know the blur) and
   reads them through one spatial-frequency channel — log-Gaussian bands of 1.6 octaves full
   width (σ = 0.68 octave; Solomon & Pelli 1994, Nature 369:395) centred on
   :data:`CHANNELS_C_PER_LETTER` (1.4 … 5.7 cycles per letter) — and uses the channel that
   serves it best (channel switching: Oruç & Landy 2009, J. Vision 9(9):4). With a template
   τ_jk = F⁻¹[L_j · NTF · G_k] (unit norm) per letter j and channel k, the decision variable
   is ⟨r, τ_jk⟩ for the neural image r; its noise part z = ⟨n, τ_jk⟩ ~ N(0, N Γ_k) (Γ_k the
   templates' Gram matrix) is drawn once with a fixed seed, so predictions vary smoothly.
   All inner products are sums over frequency (Parseval) of the letters' spectra: no
   images are synthesised. ``templates="blurred"`` is the ideal observer of Watson & Ahumada
   instead (it knows the blurred letters; broadband).
5. **Acuity.** The proportion correct P(h) is found top-down from the chart's top line
   (coarse steps of 0.3 logMAR, then bisection to 0.005), and the acuity is the letter size
   where the chance-corrected score (P − 0.1)/0.9 is ½. An ETDRS letter-by-letter score on
   0.1 logMAR lines is on average 0.05 above this threshold (the smallest line fully read).
   ``off_chart`` is true when the threshold lies beyond the chart's top line (20/200); the
   search then continues above the top (the estimate is reported in ``logmar``), and the
   Snellen figure is "worse than 20/200", never an extrapolated 20/x.

Anchors (each parameter set on one published figure; ``docs/bench/wave-optics.md`` lists
them with the checks):

- N₀ (:func:`calibrate_noise`): the Pelli–Robson contrast sensitivity of young adults,
  monocular log CS 1.84 at ages 20–39 (Mäntyjärvi & Laitinen 2001, J. Cataract Refract.
  Surg. 27:261) — 2.8° Sloan letters at 1 m, 85 cd/m², the Navarro eye of 30 focused by its
  VSOTF refraction, per-letter P = ½ (a triplet passed with probability ½).
- σ₀ = :data:`NEURAL_BLUR_ARCMIN` = 1.2′: best-corrected acuity of the young Navarro eye
  (3–4 mm) at logMAR −0.05, the middle of the 20/16–20/20 that best-corrected young eyes
  read — so that range is an anchor here, not a check.
- a (:func:`calibrate_age_noise`): the Pelli–Robson loss to log CS 1.68 at 60 and over (same
  source; taken at 65), after the optical part of age (pupil, scatter veil).
- g (:func:`calibrate_age_blur`): best-corrected acuity 0.14 logMAR worse at 77 than at 27
  (Elliott, Yang & Whitaker 1995, Optom. Vis. Sci. 72:186: −0.16 at 25–29, −0.02 over 75),
  after the pupil, the scatter veil and the neural noise of the age.
- h₀ has no quantitative anchor: Watson & Ahumada (2015) put the knee at about 1°; 45′ and
  60′ both fit that statement, and 45′ was kept (with 60′ the 4 D point of the blur curve
  moves from −0.09 to −0.11 logMAR against Blendowske) — so the 4 D check is not fully
  independent of this choice.

Checks (not fitted): logMAR against spherical blur from 0 to 4 D relative to the best
correction at 3.5 mm against Blendowske (2015, Optom. Vis. Sci. 92:e121), MAR = 1 + b²
arcmin; acuity against pupil size under ±2 D of blur (worse with the pupil: Smith 1991,
Optom. Vis. Sci. 68:591); the age effect against a second study (a Journal of Vision study of
12 healthy observers of mean age 26.9 at −0.125 and 12 of mean age 72.7 at −0.046 logMAR
best-corrected, jov.arvojournals.org article 2121422: +0.08); the demo patient's 3.2 D
myopia (about 20/200 expected).

Age (:func:`age_pupil_mm`): the pupil for the chart's luminance and age by the unified
formula of Watson & Yellott (2012, J. Vision 12(10):12); the scatter veil above; the neural
noise k(age) and blur σ(age). The lens's yellowing is not modelled (it lowers retinal
illuminance, not contrast, at photopic chart luminances).

Speed: the observer first traces the eye at the reference wavelength only; if even letters
0.2 logMAR above the top line are unreadable there, the eye is off the chart and the
estimate above the chart is that of the 555 nm PSF (``light`` in the result) — chromatic
blur only adds to a large defocus. Otherwise the polychromatic PSF is computed.
"""

from __future__ import annotations

from .age import age_pupil_mm, blur_for_age, noise_for_age, scatter_fraction
from .calibration import _pelli_robson_cs as _pelli_robson_cs
from .calibration import calibrate_age_blur, calibrate_age_noise, calibrate_noise
from .eye import observer_acuity, psf_vsotf, wave_acuity
from .parameters import (
    AGE_BLUR_PER_DECADE,
    AGE_NOISE_LOG10_PER_DECADE,
    CHANNEL_OCTAVES,
    CHANNELS_C_PER_LETTER,
    CHART_TOP_LOGMAR,
    LARGE_LETTER_ARCMIN,
    NEURAL_BLUR_ARCMIN,
    NOISE_DENSITY,
)
from .parameters import CHART_BOTTOM_LOGMAR as CHART_BOTTOM_LOGMAR
from .parameters import CRITERION as CRITERION
from .parameters import MAX_CANVAS_PX as MAX_CANVAS_PX
from .parameters import PX_PER_LETTER as PX_PER_LETTER
from .parameters import SEARCH_CAP_LOGMAR as SEARCH_CAP_LOGMAR
from .parameters import TEMPLATES as TEMPLATES
from .parameters import TRIALS as TRIALS
from .search import acuity_from_otf, letter_contrast_sensitivity, snellen_text

__all__ = ["NOISE_DENSITY", "NEURAL_BLUR_ARCMIN", "LARGE_LETTER_ARCMIN",
           "AGE_NOISE_LOG10_PER_DECADE", "CHANNELS_C_PER_LETTER", "CHANNEL_OCTAVES",
           "observer_acuity", "wave_acuity", "acuity_from_otf", "letter_contrast_sensitivity",
           "age_pupil_mm", "scatter_fraction", "calibrate_noise", "calibrate_age_noise",
           "calibrate_age_blur", "noise_for_age", "blur_for_age", "AGE_BLUR_PER_DECADE",
           "CHART_TOP_LOGMAR", "snellen_text", "psf_vsotf"]
