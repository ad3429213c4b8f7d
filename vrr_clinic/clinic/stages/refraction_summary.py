"""The ``refraction`` object of the JSON summary, from the refraction stage's result."""

from __future__ import annotations

import numpy as np

from .results import is_ok

__all__ = ["refraction_summary"]


def _jsonable(v):
    """Plain JSON values of ``v`` (arrays dropped: the JSON summary carries figures only)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items() if not isinstance(x, np.ndarray)}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def refraction_summary(refr: dict | None) -> dict | None:
    """The ``refraction`` object of the JSON summary: ``rx`` (recommended, with its
    ``metric``), ``rx_geometric`` (the founding paper's method), ``strehl`` and ``vsotf``
    (uncorrected / corrected; wave Strehl ratios, ≤ 1), ``mtf`` (radial, at a few c/deg),
    ``zernike_um`` (OSA/ANSI, uncorrected eye), ``through_focus`` (VSOTF against added
    sphere with the depth of focus), ``errors`` and the stage's ``timing``; a failed or
    skipped stage as its status."""
    if refr is None:
        return None
    if not is_ok(refr):
        return {k: refr[k] for k in ("status", "error", "reason") if k in refr}
    b, a = refr["wave_before"], refr["wave_after"]
    tf = dict(refr["through_focus"])
    tf.pop("strehl_grid", None)  # an analytic grid value; the Strehl ratio is under strehl
    return _jsonable({
        "rx": refr["recommended"], "rx_geometric": refr["geometric"],
        "strehl": {"uncorrected": b["strehl"], "corrected": a["strehl"],
                   "definition": "wave Strehl ratio: polychromatic PSF peak over the "
                                 "diffraction-limited peak of the same pupil (<= 1)"},
        "vsotf": {"uncorrected": refr["vsotf_uncorrected"],
                  "corrected": refr["vsotf_corrected"]},
        "mtf": {"uncorrected": b["mtf_at_cpd"], "corrected": a["mtf_at_cpd"],
                "unit": "c/deg (radial average of |OTF|)"},
        "ee50_arcmin": {"uncorrected": b["ee50_arcmin"], "corrected": a["ee50_arcmin"]},
        "zernike_um": b["zernike_um"], "zernike_pupil_mm": b["zernike_pupil_mm"],
        "zernike_convention": "OSA/ANSI Z80.28 single index, orthonormal, um, uncorrected "
                              "eye at 555 nm",
        "rms_wavefront_um": b["rms_wavefront_um"],
        "through_focus": tf,
        "errors": {"psf_uncorrected": b["errors"], "psf_corrected": a["errors"]},
        "pupil_mm": refr["pupil_mm"], "wave_samples": refr["wave_samples"],
        "wavelengths_nm": b["wavelengths_nm"], "timing": refr.get("timing", {}),
    })
