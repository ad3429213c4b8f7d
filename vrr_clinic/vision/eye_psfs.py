"""Eye PSFs for the vision stage: from the optics stage (lazily imported) or synthetic.

``eye`` strings understood by :func:`eye_psf`:

* a schematic-eye name or eye TOML file (``navarro``, ``arizona``, ``my-eye.toml`` …): the
  geometric PSF of :func:`vrr_clinic.optics.psf.geometric_psf` (imported only here);
* ``ideal``: a perfect eye (a delta PSF; add ``diffraction`` for the Airy pattern);
* ``defocus:D``: an aberration-free eye with D dioptres of defocus: a uniform disc of angular
  diameter ``3.44 · pupil_mm · |D|`` arcmin (geometric optics, clinical.md §2 rule of thumb);
* ``gaussian:S``: a Gaussian of standard deviation S arcmin.

A spectacle ``correction`` adds to the defocus of synthetic eyes as ``−M`` (a +1.00 D lens
in front of an emmetrope makes 1 D of myopic defocus), a near object subtracts its vergence,
and (``accommodate=True``) a net hyperopic defocus is cleared by accommodation; with optics
eyes everything is traced (their accommodation is the eye model's).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import UserError
from . import sloan

DISC_ARCMIN_PER_D_MM = 3.44  # blur-disc diameter per dioptre per mm of pupil
#: accepted ranges of the synthetic eyes: |D| of ``defocus:D``, S of ``gaussian:S`` (arcmin)
SYNTH_DEFOCUS_MAX_D = 40.0
SYNTH_SIGMA_MAX_ARCMIN = 600.0


def parse_synthetic(name: str) -> tuple[str, float]:
    """(kind, value) of a synthetic eye ``ideal``, ``defocus:D`` (|D| <= 40 D) or
    ``gaussian:S`` (0 <= S <= 600 arcmin); a one-line UserError otherwise."""
    kind, _, arg = str(name).partition(":")
    try:
        val = float(arg) if arg else 0.0
    except ValueError:
        raise UserError(f"bad synthetic eye {name!r}; use defocus:D or gaussian:S") from None
    if kind == "ideal" and arg:
        raise UserError(f"bad synthetic eye {name!r}: 'ideal' takes no value")
    if not math.isfinite(val):
        raise UserError(f"synthetic eye {name!r}: the value must be finite")
    if kind == "defocus" and abs(val) > SYNTH_DEFOCUS_MAX_D:
        raise UserError(f"synthetic eye {name!r}: defocus must be within "
                        f"+-{SYNTH_DEFOCUS_MAX_D:g} D")
    if kind == "gaussian" and not 0.0 <= val <= SYNTH_SIGMA_MAX_ARCMIN:
        raise UserError(f"synthetic eye {name!r}: the Gaussian sigma must be 0 to "
                        f"{SYNTH_SIGMA_MAX_ARCMIN:g} arcmin")
    return kind, val


def _check_kernel(radius_arcmin: float, bin_arcmin: float, what: str) -> None:
    """Refuse a synthetic kernel of ``radius_arcmin`` that would not fit in memory."""
    from ..safeinput import check_memory

    n = 2 * math.ceil(radius_arcmin / bin_arcmin + 2) + 1
    check_memory(6.0 * 8.0 * n * n, f"the {what} PSF ({n} x {n} px)")


@dataclass
class EyePSF:
    """A PSF (sum 1, centre pixel (S//2, S//2)) at ``arcmin_per_px``; ``rgb`` optional."""

    psf: np.ndarray
    arcmin_per_px: float
    rgb: np.ndarray | None = None
    source: str = "synthetic"
    seconds: float = 0.0
    figures: dict = field(default_factory=dict)

    def kernel(self, use_rgb: bool) -> np.ndarray:
        """The RGB PSF if ``use_rgb`` and one exists, else the luminance PSF."""
        return self.rgb if (use_rgb and self.rgb is not None) else self.psf


def _spherical_equivalent(correction: str | None) -> float:
    if not correction:
        return 0.0
    from ..optics.correction import parse_correction

    try:
        rx = parse_correction(correction)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return rx.sphere_D + rx.cylinder_D / 2.0


def disc_psf(diameter_arcmin: float, arcmin_per_px: float) -> np.ndarray:
    """Uniform disc, exact pixel-area coverage (a 512-gon), centred, sum 1."""
    r_px = 0.5 * diameter_arcmin / arcmin_per_px
    if r_px < 0.5:
        k = np.zeros((1, 1))
        k[0, 0] = 1.0
        return k
    half = int(math.ceil(r_px + 1))
    n = 2 * half + 1
    a = np.linspace(0, 2 * math.pi, sloan.ARC_SEGMENTS, endpoint=False)
    ring = np.stack([half + 0.5 + r_px * np.cos(a), half + 0.5 + r_px * np.sin(a)], axis=1)
    k = sloan.rasterize([ring], (n, n))
    return k / k.sum()


def gaussian_psf(sigma_arcmin: float, arcmin_per_px: float, n_sigma: float = 5.0
                 ) -> np.ndarray:
    """Pixel-integrated Gaussian (erf differences), centred, sum 1."""
    from scipy.special import erf

    s = sigma_arcmin / arcmin_per_px
    if s <= 0:
        return np.ones((1, 1))
    half = max(1, int(math.ceil(n_sigma * s)))
    e = np.arange(-half - 0.5, half + 1.0)
    c = np.diff(0.5 * (1 + erf(e / (math.sqrt(2) * s))))
    k = np.outer(c, c)
    return k / k.sum()


def add_diffraction(psf: np.ndarray, arcmin_per_px: float, pupil_mm: float,
                    wavelength_nm: float = 555.0) -> np.ndarray:
    """Convolve a geometric PSF with the pupil's Airy pattern (an approximation that is
    exact for an aberration-free eye), keeping it centred and summing to 1."""
    from ..optics.airy import airy_image
    from ..optics.wave.fftpsf import convolve_full

    a = airy_image(pupil_mm, wavelength_nm, arcmin_per_px)
    out = np.clip(convolve_full(psf, a), 0.0, None)
    return out / out.sum()


def eye_psf(eye: str, *, pupil_mm: float = 3.0, correction: str | None = None,
            rays: int = 200_000, bin_arcmin: float = 0.25, polychromatic: bool = False,
            accommodation_D: float = 0.0, field_deg=(0.0, 0.0), seed: int = 0,
            object_distance_m: float = math.inf, accommodate: bool = True,
            optics: str = "geometric") -> EyePSF:
    """The eye's PSF: synthetic (see the module docstring) or from the optics stage.

    ``object_distance_m``: the distance of the viewed object (a chart at 4 m adds −0.25 D of
    vergence, which an eye without accommodation sees as defocus). ``optics``: for optics
    eyes, ``geometric`` (ray histogram, :func:`vrr_clinic.optics.psf.geometric_psf`) or
    ``wave`` (:func:`vrr_clinic.optics.wave.wave_psf`: diffraction included, per-channel
    PSFs when ``polychromatic``).
    """
    if optics not in ("geometric", "wave"):
        raise UserError(f"optics must be geometric or wave, got {optics!r}")
    t0 = time.perf_counter()
    if not (0.5 <= pupil_mm <= 10.0):
        raise UserError(f"pupil must be 0.5…10 mm, got {pupil_mm}")
    name = str(eye)
    kind = name.partition(":")[0]
    if kind in ("ideal", "defocus", "gaussian"):
        kind, val = parse_synthetic(name)
        m = _spherical_equivalent(correction)
        if kind == "gaussian":
            disc = DISC_ARCMIN_PER_D_MM * pupil_mm * abs(m)
            _check_kernel(5.0 * val + 0.5 * disc, bin_arcmin, name)
            psf = gaussian_psf(val, bin_arcmin) if val > 0 else np.ones((1, 1))
            if m:
                psf = _conv(psf, disc_psf(disc, bin_arcmin))
        else:
            vergence = 0.0 if math.isinf(object_distance_m) else 1.0 / object_distance_m
            defocus = (val if kind == "defocus" else 0.0) - m - vergence  # myopic positive
            if defocus < 0 and accommodate:
                defocus = 0.0  # a young eye accommodates away hyperopic blur
            disc = DISC_ARCMIN_PER_D_MM * pupil_mm * abs(defocus)
            _check_kernel(0.5 * disc, bin_arcmin, name)
            psf = disc_psf(disc, bin_arcmin)
        return EyePSF(psf, bin_arcmin, None, f"synthetic:{name}", time.perf_counter() - t0,
                      {"pupil_mm": pupil_mm})
    from ..optics.correction import correction_from_text
    from ..optics.eyes import load_eye
    from ..optics.psf import geometric_psf

    corr = correction_from_text(correction)
    e = load_eye(name, accommodation_D=accommodation_D, pupil_mm=pupil_mm)
    if optics == "wave":
        from ..optics.wave import wave_psf

        w = wave_psf(e, correction=corr, bin_arcmin=bin_arcmin, polychromatic=polychromatic,
                     field_deg=field_deg, object_distance_m=object_distance_m,
                     error_estimate=False)
        return eye_psf_from_wave(w, time.perf_counter() - t0)
    r = geometric_psf(e, rays=rays, correction=corr, bin_arcmin=bin_arcmin,
                      polychromatic=polychromatic, field_deg=field_deg, seed=seed,
                      object_distance_m=object_distance_m)
    psf = np.asarray(r.psf, dtype=np.float64)
    rgb = None if r.rgb is None else np.asarray(r.rgb, dtype=np.float64)
    if psf.shape[0] % 2 == 0:  # centre pixel S//2: append a zero row/column to make it odd
        psf = np.pad(psf, ((0, 1), (0, 1)))
        if rgb is not None:
            rgb = np.pad(rgb, ((0, 0), (0, 1), (0, 1)))
    figs = {"geometric_strehl": r.geometric_strehl, "rms_spot_arcmin": r.rms_spot_arcmin,
            "ee50_arcmin": r.ee50_arcmin, "rays_traced": r.rays_traced,
            "rays_on_retina": r.rays_on_retina, "pupil_mm": pupil_mm}
    return EyePSF(psf / psf.sum(), float(r.arcmin_per_px), rgb, f"optics:{name}",
                  time.perf_counter() - t0, figs)


def eye_psf_from_wave(w, seconds: float | None = None) -> EyePSF:
    """A wave-optics PSF (:class:`vrr_clinic.optics.wave.WavePSFResult`) as an
    :class:`EyePSF` for the convolution: luminance and, if polychromatic, the R, G, B
    channels."""
    figs = {"strehl": w.strehl, "ee50_arcmin": w.ee50_arcmin,
            "rms_wavefront_um": w.rms_wavefront_um, "pupil_mm": w.pupil_mm,
            "optics": "wave", "polychromatic": w.polychromatic}
    return EyePSF(w.psf, w.arcmin_per_px, w.rgb, f"wave:{w.eye}",
                  w.seconds if seconds is None else seconds, figs)


def _conv(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from ..optics.wave.fftpsf import convolve_full

    out = np.clip(convolve_full(a, b), 0.0, None)
    return out / out.sum()


#: how the vision stage makes a patient's PSF: ``wave`` (polychromatic wave optics, R/G/B
#: channels, diffraction included) or ``geometric`` (ray histogram at 555 nm, faster at
#: large blur, no diffraction; its error against the wave PSF: docs/bench/vision.md)
VISION_OPTICS = ("wave", "geometric")


def image_padding(pupil_mm: float, arcmin_per_px: float, shortest_nm: float = 400.0
                  ) -> float:
    """FFT padding Q for a wave PSF binned at an image's pixels: the OTF kept unaliased up
    to 1 / pixel (the first zero of the pixel's sinc; the bin energies need little
    beyond), Q = 1 + λ/(D · pixel), at most 2 (:func:`~vrr_clinic.optics.wave.fftpsf.
    metric_padding`). For the 0.25′ chart it is 2 (exact bins); for the night road's 1.9′
    pixels at 6 mm, 1.15, which makes the PSF about 2.6 × faster with an L1 difference
    from Q = 2 of 5·10⁻⁵ to 2·10⁻³, below the lattice's own error (tested)."""
    from ..optics.wave.fftpsf import metric_padding

    return metric_padding(shortest_nm * 1e-6 / pupil_mm, 60.0 / arcmin_per_px)


def patient_psf(eye, pupil_mm: float, rx=None, *, arcmin_per_px: float,
                optics: str = "wave", samples: int = 64, rays: int = 200_000,
                label: str = "", wavelength_nm: float = 555.0) -> EyePSF:
    """The PSF a simulated view of ``eye`` (a loaded eye model) is convolved with, behind
    the sphero-cylinder ``rx`` (or none), at the image's own pixel scale
    ``arcmin_per_px`` (the PSF's bins are the image's pixels: no resampling).

    ``optics="wave"``: the polychromatic (7-wavelength, V(λ)) wave PSF with per-channel
    linear-sRGB PSFs (:func:`vrr_clinic.optics.wave.wave_psf`, ``samples`` across the
    pupil, the padding of :func:`image_padding`); ``"geometric"``: the ray-histogram PSF
    (``rays`` rays, ``wavelength_nm``)."""
    if optics not in VISION_OPTICS:
        raise UserError(f"vision optics must be one of {', '.join(VISION_OPTICS)}, "
                        f"got {optics!r}")
    from ..optics.correction import Correction

    t0 = time.perf_counter()
    e = eye.with_pupil(float(pupil_mm))
    corr = None if rx is None else Correction(rx)
    if optics == "wave":
        from ..optics.wave import wave_psf

        w = wave_psf(e, correction=corr, bin_arcmin=float(arcmin_per_px),
                     polychromatic=True, samples=int(samples), error_estimate=False,
                     padding=image_padding(float(pupil_mm), float(arcmin_per_px)))
        out = eye_psf_from_wave(w, time.perf_counter() - t0)
        out.source = f"patient:{label}" if label else out.source
        return out
    from ..optics.psf import geometric_psf

    r = geometric_psf(e, wavelength_nm=wavelength_nm, rays=int(rays), correction=corr,
                      bin_arcmin=float(arcmin_per_px))
    k = np.asarray(r.psf, dtype=np.float64)
    if k.shape[0] % 2 == 0:  # the convolution wants the centre at S // 2 of an odd grid
        k = np.pad(k, ((0, 1), (0, 1)))
    return EyePSF(k / k.sum(), float(r.arcmin_per_px), None, f"patient:{label}",
                  time.perf_counter() - t0,
                  {"geometric_strehl": r.geometric_strehl, "pupil_mm": pupil_mm,
                   "optics": "geometric"})
