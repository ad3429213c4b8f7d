"""Photometric weights for polychromatic PSFs and Stiles–Crawford apodisation.

* :func:`photopic_v` — the CIE 1924 photopic luminous efficiency V(λ), tabulated at 5–10 nm
  (CIE 15:2004 values, 380–780 nm) and interpolated linearly; 0 outside the table.
* :func:`cie1931_cmf` — the CIE 1931 2° colour-matching functions x̄, ȳ, z̄ from the
  multi-lobe piecewise-Gaussian fit of Wyman, Sloan & Shirley (JCGT 2(2), 2013), accurate to
  about 1 % of the peak; used only to split a PSF into display R, G, B channels.
* :func:`srgb_channel_weights` — spectral weights of the linear-sRGB channels: the CIE 1931
  CMFs through the XYZ → linear sRGB (D65) matrix of IEC 61966-2-1, negative lobes clipped.
* :func:`stiles_crawford` — the Stiles–Crawford effect of the first kind as an intensity
  apodisation of the entrance pupil, η(r) = 10^(−ρ r²) with ρ = 0.05 mm⁻² (Applegate &
  Lakshminarayanan 1993, the conventional mean), r measured from the pupil centre.
"""

from __future__ import annotations

import numpy as np

__all__ = ["photopic_v", "cie1931_cmf", "srgb_channel_weights", "stiles_crawford",
           "SCE_RHO_PER_MM2", "spectral_grid_nm"]

#: CIE 1924 photopic V(λ) (CIE 15:2004), wavelength nm -> value.
_V_TABLE = np.array([
    (380, 0.000039), (390, 0.000120), (400, 0.000396), (410, 0.001210), (420, 0.004000),
    (430, 0.011600), (440, 0.023000), (450, 0.038000), (460, 0.060000), (470, 0.090980),
    (480, 0.139020), (490, 0.208020), (500, 0.323000), (510, 0.503000), (520, 0.710000),
    (530, 0.862000), (540, 0.954000), (550, 0.994950), (555, 1.000000), (560, 0.995000),
    (570, 0.952000), (580, 0.870000), (590, 0.757000), (600, 0.631000), (610, 0.503000),
    (620, 0.381000), (630, 0.265000), (640, 0.175000), (650, 0.107000), (660, 0.061000),
    (670, 0.032000), (680, 0.017000), (690, 0.008210), (700, 0.004102), (710, 0.002091),
    (720, 0.001047), (730, 0.000520), (740, 0.000249), (750, 0.000120), (760, 0.000060),
    (770, 0.000030), (780, 0.000015),
])

#: Stiles–Crawford directionality (base-10, intensity), mm⁻².
SCE_RHO_PER_MM2 = 0.05

#: XYZ -> linear sRGB (D65), IEC 61966-2-1.
_XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986],
                         [-0.9689, 1.8758, 0.0415],
                         [0.0557, -0.2040, 1.0570]])


def photopic_v(wavelength_nm) -> np.ndarray:
    """CIE 1924 photopic V(λ) at ``wavelength_nm`` (linear interpolation; 0 outside 380–780)."""
    wl = np.asarray(wavelength_nm, dtype=np.float64)
    return np.interp(wl, _V_TABLE[:, 0], _V_TABLE[:, 1], left=0.0, right=0.0)


def _g(x, mu, s1, s2):
    s = np.where(x < mu, s1, s2)
    return np.exp(-0.5 * ((x - mu) / s) ** 2)


def cie1931_cmf(wavelength_nm) -> np.ndarray:
    """(3, N) CIE 1931 x̄, ȳ, z̄ (Wyman–Sloan–Shirley 2013 multi-lobe fit)."""
    x = np.atleast_1d(np.asarray(wavelength_nm, dtype=np.float64))
    xb = (1.056 * _g(x, 599.8, 37.9, 31.0) + 0.362 * _g(x, 442.0, 16.0, 26.7)
          - 0.065 * _g(x, 501.1, 20.4, 26.2))
    yb = 0.821 * _g(x, 568.8, 46.9, 40.5) + 0.286 * _g(x, 530.9, 16.3, 31.1)
    zb = 1.217 * _g(x, 437.0, 11.8, 36.0) + 0.681 * _g(x, 459.0, 26.0, 13.8)
    return np.stack([xb, yb, zb])


def srgb_channel_weights(wavelength_nm) -> np.ndarray:
    """(3, N) non-negative spectral weights of the linear sRGB R, G, B channels."""
    return np.clip(_XYZ_TO_SRGB @ cie1931_cmf(wavelength_nm), 0.0, None)


def stiles_crawford(r_mm, rho_per_mm2: float = SCE_RHO_PER_MM2) -> np.ndarray:
    """Stiles–Crawford intensity weight 10^(−ρ r²) at pupil radius ``r_mm``."""
    r = np.asarray(r_mm, dtype=np.float64)
    return 10.0 ** (-rho_per_mm2 * r * r)


def spectral_grid_nm(step_nm: float = 10.0, lo_nm: float = 400.0,
                     hi_nm: float = 700.0) -> np.ndarray:
    """The wavelengths of a polychromatic PSF: ``lo_nm`` … ``hi_nm`` every ``step_nm``."""
    n = int(round((hi_nm - lo_nm) / step_nm)) + 1
    return np.linspace(lo_nm, hi_nm, n)
