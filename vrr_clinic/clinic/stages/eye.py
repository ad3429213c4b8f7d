"""The eye stage's runner: the measured cornea inside the schematic eye, with the axial
length from the record, the manifest refraction or the model."""

from __future__ import annotations

import time

from .results import WAVELENGTH_NM

__all__ = ["stage_eye", "estimate_axial_length"]


def _optics_surface(surface):
    """The optics stage's surface for a topography result: optics surfaces as they are, the
    reconstruction's spline through its ``to_optics()``."""
    from ...optics.surfaces import Surface

    return surface if isinstance(surface, Surface) else surface.to_optics()


def _mean_refraction_D(eye) -> float:
    info = eye.info(WAVELENGTH_NM)
    return float(info["refraction_D"])


def estimate_axial_length(eye, target_M_D: float, vertex_mm: float = 12.0) -> float:
    """Axial length (mm) at which the eye's paraxial mean refraction at the corneal vertex
    equals the spectacle refraction ``target_M_D`` (vertex-transferred), by the secant
    method on the vitreous depth."""
    from ...optics.correction import vertex_transfer_D

    target = vertex_transfer_D(target_M_D, vertex_mm) if target_M_D else 0.0
    L0 = eye.axial_length_mm
    f0 = _mean_refraction_D(eye) - target
    L1 = L0 - f0 / 2.7  # about 2.7 D per mm of axial length
    for _ in range(12):
        f1 = _mean_refraction_D(eye.with_axial_length(L1)) - target
        if abs(f1) < 1e-4 or f1 == f0:
            break
        L0, L1, f0 = L1, L1 - f1 * (L1 - L0) / (f1 - f0), f1
        L1 = min(max(L1, 18.0), 35.0)
    return float(L1)


def stage_eye(surface, eye_model: str, pupil_mm: float, axial_length_mm: float | None,
              manifest: tuple[float, float, float] | None) -> dict:
    """The measured cornea inside the schematic eye; axial length from the record, else
    estimated from the manifest refraction, else the model's own."""
    from ...optics.eyes import load_eye

    t0 = time.perf_counter()
    base = load_eye(eye_model, pupil_mm=float(pupil_mm))
    surf = _optics_surface(surface)
    eye = base.with_measured_cornea(surf)
    if axial_length_mm is not None:
        al, src = float(axial_length_mm), "biometry (record)"
    elif manifest is not None:
        m = manifest[0] + 0.5 * manifest[1]
        al = estimate_axial_length(eye, m)
        src = f"estimated from the manifest refraction (M = {m:+.2f} D)"
    else:
        al, src = base.axial_length_mm, f"assumed ({eye_model} model default)"
    eye = eye.with_axial_length(al)
    info = eye.info(WAVELENGTH_NM)
    par = {"refraction_D": float(info["refraction_D"]), "power_D": float(info["power_D"])}
    if "refraction_meridians" in info:
        par["meridians"] = {k: float(v) for k, v in info["refraction_meridians"].items()}
    return {"status": "ok", "eye": eye, "axial_length_mm": al, "axial_length_source": src,
            "model": eye_model, "paraxial": par, "seconds": time.perf_counter() - t0}
