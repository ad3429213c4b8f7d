"""The methods page: methods and limitations of every stage, then the engineering detail
(the stage table and the refraction stage's time split)."""

from __future__ import annotations

from ..pdf import esc, fmt
from ..stages import is_ok
from .context import _Report


def _methods_section(report: _Report) -> list:
    """Methods and limitations of every stage, then the engineering detail: the stage
    table (status, time, cache use) and the refraction stage's time split."""
    from reportlab.platypus import KeepTogether

    return [report.title("methods")] + [
        report.par(t, report.doc.small)
        for t in _methods_text(report.rec, report.res, report.quality)] \
        + [KeepTogether(_stage_table(report) + _refraction_timing(report))]


def _refraction_timing(report: _Report) -> list:
    """How the refraction stage's time was spent (when it ran in this report)."""
    refr = report.res.get("refraction")
    if not is_ok(refr) or not refr.get("timing"):
        return []
    parts = ", ".join(f"{k.replace('_', ' ')} {v:.2f} s" for k, v in refr["timing"].items())
    when = (" (when it was computed; this run read it from the cache)"
            if report.stages.get("refraction", {}).get("cached") else "")
    return [report.par(f"Refraction stage time split{when}: {parts}.", report.doc.small)]


def _stage_table(report: _Report) -> list:
    """Every stage's status, time, cache use and its reason or error."""
    doc = report.doc
    mm = doc.mm
    rows = [["Stage", "Status", "Seconds", "Cached", "Note"]]
    for name, st in report.stages.items():
        note = st.get("reason") or st.get("error") or ""
        rows.append([name, st["status"], fmt(st["seconds"], ".2f"),
                     "yes" if st.get("cached") else "no",
                     report.par(esc(note)[:160], doc.small)])
    return [report.par("Pipeline stages", doc.small),
            doc.table(rows, [28 * mm, 22 * mm, 18 * mm, 14 * mm, doc.width - 82 * mm])]


def _methods_text(rec, res, quality) -> list[str]:
    eye = res.get("eye") or {}
    return [
        "<b>Topography.</b> Placido ring edges detected with sub-pixel accuracy on >= 128 "
        "meridians; the anterior corneal surface reconstructed by fitting a tensor-product "
        "cubic B-spline height field to surface normals recovered from the reflection "
        "geometry (Halstead et al., SIGGRAPH 1996), iterated to convergence. Sim-K is the "
        "axial power 337.5/R on the 3 mm ring; indices and cut-offs after Rabinowitz and "
        "Klyce.",
        "<b>Eye model.</b> The measured cornea replaces the anterior cornea of the "
        f"{esc(rec.eye_model)} schematic eye; axial length "
        f"{esc(eye.get('axial_length_source', 'unknown'))}. Posterior cornea, lens and media "
        "are the model's, not the patient's.",
        "<b>Optics and refraction.</b> Wave optics: the optical path of the traced rays "
        "to the reference sphere at the exit pupil gives the wavefront; the pupil function "
        "is Fourier-transformed to the PSF at 7 wavelengths from 400 to 700 nm (the media's "
        "dispersion gives the eye's chromatic aberration), weighted by the photopic "
        "luminosity. Strehl ratio, MTF and the visual Strehl ratio (VSOTF; Thibos et al. "
        "2004) come from this PSF. The recommended lens maximises the VSOTF (sphere scan, "
        "then nlopt BOBYQA over power vectors M, J0, J45). The founding paper's search "
        "(maximising the ray-traced PSF's peak at 555 nm) is shown beside it.",
        "<b>Vision.</b> HDR charts and night scene convolved with the polychromatic wave PSF "
        "(R, G, B; the geometric PSF with the vision_optics knob) and the "
        "CIE 146 glare spread function (age-dependent). Predicted acuity from a calibrated "
        "observer on the wave PSF (optics, neural transfer, noise; after Watson & Ahumada "
        "2008), with the age's scatter veil.",
        "<b>Limitations.</b> Simulation, not a measurement of vision: a schematic "
        "crystalline lens and posterior cornea, no accommodation; the observer is "
        "calibrated on published average acuity, not on this patient. The prescription is "
        "an objective estimate to be refined subjectively. Synthetic sample patients are "
        "invented.",
        f"<b>Run.</b> Quality preset '{esc(quality)}'. Each stage is cached by a content "
        "hash of its inputs, parameters and code version.",
    ]
