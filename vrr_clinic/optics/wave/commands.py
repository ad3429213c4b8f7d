"""CLI pieces of the wave optics used by ``vrr psf --optics wave`` and ``vrr refract --metric
vsotf`` (registered from :mod:`vrr_clinic.optics.psf_commands`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import UserError

__all__ = ["wave_psf_output", "geometric_extras", "wave_refract_output"]


def wave_psf_output(eye, wavelength_nm, corr, field_deg, bin_arcmin, size, polychromatic,
                    stiles_crawford, object_distance_m, samples, illuminant, output, pupil,
                    zernike_pupil_mm=None):
    """Run :func:`~vrr_clinic.optics.wave.wave_psf` and return its JSON dict."""
    from .psf import wave_psf

    if not (16 <= samples <= 1024):
        raise UserError(f"--samples must be 16 to 1024, got {samples}")
    res = wave_psf(eye, wavelength_nm=wavelength_nm, correction=corr, field_deg=field_deg,
                   object_distance_m=object_distance_m, bin_arcmin=bin_arcmin,
                   samples=int(samples), polychromatic=polychromatic,
                   illuminant=illuminant, stiles_crawford=stiles_crawford, size_px=size,
                   zernike_pupil_mm=zernike_pupil_mm)
    out = res.summary()
    if output is not None:
        from .plots import save_wave_npz, save_wave_png

        if output.suffix.lower() == ".png":
            save_wave_png(res, output, title=f"{eye.name}, {pupil:g} mm pupil (wave optics)")
        else:
            save_wave_npz(res, output)
        out["output"] = str(output)
    return out


def geometric_extras(eye, res, wavelength_nm, corr, field_deg, object_distance_m,
                     zernike_pupil_mm=None) -> dict:
    """Bounded figures for a geometric PSF: ``strehl`` of the geometric PSF convolved with
    the pupil's diffraction pattern (exact for an aberration-free eye, an approximation
    otherwise), its radial ``mtf`` and the wavefront's ``zernike_um``."""
    from ...blas import single_blas_thread
    from ..airy import airy_image
    from . import fftpsf as F
    from .fftpsf import convolve_full
    from .psf import MTF_CPD, _zernike, wavefront_at

    a = airy_image(float(eye.pupil_mm), float(wavelength_nm), float(res.bin_arcmin))
    g = np.clip(convolve_full(res.psf, a), 0.0, None)
    g /= g.sum()
    strehl = float(g.max() / a.max())
    n = F.fast_size(max(g.shape[0], 64), 2)
    pad = np.zeros((n, n))
    c = (n - g.shape[0]) // 2
    pad[c:c + g.shape[0], c:c + g.shape[1]] = g
    iy, ix = np.unravel_index(int(np.argmax(g)), g.shape)
    otf = F.otf_from_psf(np.roll(pad, (g.shape[0] // 2 - iy, g.shape[1] // 2 - ix), (0, 1)))
    step = 1.0 / (n * res.bin_arcmin / 60.0)
    f_r, m_r = F.radial_average(np.abs(otf), step)
    sel = MTF_CPD <= f_r[-1]
    wf = wavefront_at(eye, wavelength_nm=wavelength_nm, correction=corr, field_deg=field_deg,
                      object_distance_m=object_distance_m)
    zp = float(eye.pupil_mm if zernike_pupil_mm is None else zernike_pupil_mm)
    with single_blas_thread():  # a 28-term normal-equation fit: BLAS threads only wait
        zern, _ = _zernike(wf, 28, zp)
    return {"optics": "geometric", "strehl": min(1.0, strehl),
            "strehl_definition": "peak of (geometric PSF convolved with the Airy pattern) / "
                                 "Airy peak, same bin (<= 1; an approximation)",
            "mtf": {"frequency_cpd": [float(f) for f in MTF_CPD[sel]],
                    "mtf": [float(v) for v in np.interp(MTF_CPD[sel], f_r, m_r)]},
            "zernike_um": {str(j): v for j, v in zern.items()},
            "zernike_pupil_mm": zp}


def wave_refract_output(eye, pupil, wavelength_nm, vertex_mm, contact, polychromatic,
                        samples, through_focus: Path | None) -> dict:
    """Run :func:`~vrr_clinic.optics.wave.search.wave_refract` (VSOTF) for the CLI."""
    from .plots import save_wave_through_focus
    from .search import wave_refract

    res = wave_refract(eye, metric="vsotf", pupil_mm=pupil, wavelength_nm=wavelength_nm,
                       vertex_mm=vertex_mm, kind="contact" if contact else "spectacle",
                       polychromatic=polychromatic, samples=samples,
                       with_through_focus=through_focus is not None)
    out = res.summary()
    out["eye"] = eye.name
    if through_focus is not None:
        save_wave_through_focus(res.through_focus, through_focus,
                                title=f"{eye.name}, {pupil:g} mm pupil, around Rx {res.rx}")
        out["through_focus_file"] = str(through_focus)
        out["depth_of_focus_D"] = res.through_focus["depth_of_focus_D"]
        out.pop("through_focus", None)
    return out
