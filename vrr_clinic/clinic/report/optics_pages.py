"""The optics pages: the wave PSFs and their figures, the MTF, the through-focus VSOTF, the
Zernike coefficients and the prescription by both metrics."""

from __future__ import annotations

import numpy as np

from .. import figures
from ..pdf import esc, fmt, line_plot, multi_line_plot
from ..stages import is_ok
from .context import _Report
from .status import _status_row
from .text import _signed


def _optics_section(report: _Report) -> list:
    """Wave-optics PSF, Strehl ratio, MTF and VSOTF before / after the correction, the
    through-focus VSOTF with the depth of focus, the Zernike coefficients and the
    prescription by both metrics."""
    from reportlab.platypus import PageBreak

    refr = report.res.get("refraction")
    story = [PageBreak(), report.title("psf")]
    if not is_ok(refr):
        return story + [_status_row(report, "Refraction, PSF and through-focus", refr)]
    return story + _psf_table(report, refr) + _mtf_plot(report, refr) \
        + _through_focus(report, refr) + _zernike_table(report, refr) \
        + _prescription(report, refr)


def _psf_table(report: _Report, refr: dict) -> list:
    """The polychromatic wave PSFs and their bounded figures, with their error estimates."""
    doc = report.doc
    mm = doc.mm
    b, a = refr["wave_before"], refr["wave_after"]
    rx_text = refr["prescription"]["text"]
    fb = dict(b, caption=f"Strehl ratio {b['strehl']:.3f}, EE50 {b['ee50_arcmin']:.2f}'")
    fa = dict(a, caption=f"Strehl ratio {a['strehl']:.3f}, EE50 {a['ee50_arcmin']:.2f}'")
    pf = figures.psf_figure(report.figure_dir / "psf.png", fb, fa, rx_text, dpi=report.dpi)
    eb, ea = b.get("errors", {}), a.get("errors", {})
    rows = [["", "Uncorrected", f"With {rx_text}"],
            ["Strehl ratio (wave, <= 1)", fmt(b["strehl"], ".3f"), fmt(a["strehl"], ".3f")],
            ["  its lattice error estimate", fmt(eb.get("strehl"), ".4f"),
             fmt(ea.get("strehl"), ".4f")],
            ["Visual Strehl ratio (VSOTF)", fmt(refr["vsotf_uncorrected"], ".3f"),
             fmt(refr["vsotf_corrected"], ".3f")],
            ["50 % encircled energy radius", fmt(b["ee50_arcmin"], ".2f", " arcmin"),
             fmt(a["ee50_arcmin"], ".2f", " arcmin")],
            ["RMS wavefront error (uncorrected)", fmt(b["rms_wavefront_um"], ".3f", " um"),
             ""]]
    for c in ("10", "20", "30"):
        rows.append([f"MTF at {c} c/deg", fmt((b["mtf_at_cpd"] or {}).get(c), ".3f"),
                     fmt((a["mtf_at_cpd"] or {}).get(c), ".3f")])
    return [doc.image(pf, 170), doc.table(rows, [62 * mm, 45 * mm, 55 * mm]),
            report.par(f"Wave optics: the traced wavefront at the exit pupil, FFT to the "
                       f"PSF, 400-700 nm in {len(b['wavelengths_nm'])} bands weighted by "
                       f"the photopic luminosity V(lambda); pupil {refr['pupil_mm']:g} mm "
                       f"(photopic), {refr['wave_samples']} lattice points across the "
                       f"pupil. Strehl ratio: PSF peak over the diffraction-limited peak of "
                       f"the same pupil (at most 1). VSOTF: the OTF weighted by the neural "
                       f"contrast sensitivity over the same for the diffraction-limited "
                       f"eye (Thibos et al. 2004). Error estimate: the difference from the "
                       f"same computation on a lattice 0.7 x as fine.", doc.small)]


def _mtf_plot(report: _Report, refr: dict) -> list:
    """Radial MTF uncorrected, corrected and at the diffraction limit of the pupil."""
    from ...optics.wave.fftpsf import diffraction_mtf

    b, a = refr["wave_before"], refr["wave_after"]
    f = [x for x in a["mtf_cpd"] if x <= 60.0]
    n = len(f)
    dl = [float(v) for v in diffraction_mtf(np.asarray(f), refr["pupil_mm"], 555.0)]
    return [multi_line_plot(report.doc, f, [("uncorrected", b["mtf"][:n]),
                                             ("corrected", a["mtf"][:n]),
                                             ("diffraction limit, 555 nm", dl)],
                            x_label="spatial frequency (c/deg)", y_label="MTF",
                            y_max=1.0),
            report.par("Radial MTF (azimuthal average of the polychromatic OTF's modulus), "
                       "bounded by 1; the diffraction limit is the aberration-free pupil at "
                       "555 nm.", report.doc.small)]


def _through_focus(report: _Report, refr: dict) -> list:
    """VSOTF against sphere added to the recommended lens, with the depth of focus."""
    tf = refr["through_focus"]
    lo, hi = tf["depth_of_focus_range_D"]
    note = (" The curve reaches the edge of the computed range: the depth of focus is at "
            "least this." if tf.get("clipped") else "")
    from reportlab.platypus import KeepTogether

    return [KeepTogether([report.title("through_focus"),
            line_plot(report.doc, tf["added_sphere_D"], tf["vsotf"],
                      x_label="sphere added to the recommended lens (D)",
                      y_label="VSOTF (polychromatic)",
                      marks=((tf["best_added_sphere_D"], "best"), (0.0, "Rx"),
                             (lo, "DoF"), (hi, "DoF"))),
            report.par(f"Visual Strehl ratio against extra sphere in front of the "
                       f"recommended lens; best at {tf['best_added_sphere_D']:+.2f} D. Depth "
                       f"of focus <b>{tf['depth_of_focus_D']:.2f} D</b> "
                       f"({lo:+.2f} to {hi:+.2f} D): the range where the VSOTF stays at or "
                       f"above half its peak (half-maximum criterion; Marcos, Moreno & "
                       f"Navarro 1999, Vision Res. 39:2039).{note}", report.doc.small)])]


def _zernike_table(report: _Report, refr: dict) -> list:
    """The uncorrected eye's Zernike coefficients, OSA/ANSI order, µm, stated pupil."""
    from ...optics.wave.zernike import nm_from_j, zernike_name

    b = refr["wave_before"]
    z = {int(k): v for k, v in b["zernike_um"].items()}
    cells = []
    for j in sorted(z):
        if j < 3:  # piston, tilts: not optical quality
            continue
        n, m = nm_from_j(j)
        cells.append([f"Z{j} ({n}, {m:+d})", zernike_name(j), _signed(z[j], "+.4f")])
    half = (len(cells) + 1) // 2
    rows = [["j (n, m)", "Name", "um", "j (n, m)", "Name", "um"]]
    for i in range(half):
        r = cells[i] + (cells[i + half] if i + half < len(cells) else ["", "", ""])
        rows.append(r)
    mm = report.doc.mm
    return [report.title("zernike"),
            report.doc.table(rows, [23 * mm, 44 * mm, 16 * mm, 23 * mm, 44 * mm, 16 * mm]),
            report.par(f"Wavefront of the uncorrected eye at 555 nm over a "
                       f"{b['zernike_pupil_mm']:g} mm pupil, OSA/ANSI Z80.28 single index "
                       f"j, orthonormal, micrometres (positive: the wavefront leads; myopia "
                       f"gives c(2,0) > 0), comparable with an aberrometer's report at the "
                       f"same pupil. RMS without piston and tilt "
                       f"{b['rms_wavefront_um']:.3f} um.", report.doc.small)]


def _prescription(report: _Report, refr: dict) -> list:
    """The prescription by both metrics (rounded and exact), with the manifest."""
    rec = report.rec
    r, g = refr["recommended"], refr["geometric"]
    rows = [["", "Sphere (D)", "Cylinder (D)", "Axis (deg)", "M (D)", "J0 (D)", "J45 (D)"]]
    for label, d in (("Recommended, VSOTF (0.25 D steps)", r),
                     ("Geometric search (0.25 D steps)", g)):
        ex = d["exact"]
        rows.append([label, fmt(d["sphere_D"], "+.2f"), fmt(d["cylinder_D"], "+.2f"),
                     fmt(d["axis_deg"], ".0f"), _signed(ex["M_D"], "+.3f"),
                     _signed(ex["J0_D"], "+.3f"), _signed(ex["J45_D"], "+.3f")])
        rows.append(["  exact optimum", fmt(ex["sphere_D"], "+.3f"),
                     fmt(ex["cylinder_D"], "+.3f"), fmt(ex["axis_deg"], ".1f"), "", "", ""])
    if rec.manifest is not None:
        from ...optics.correction import SpheroCyl

        mv = SpheroCyl(*(float(v) for v in rec.manifest))
        rows.append(["Manifest (record)", fmt(rec.manifest[0], "+.2f"),
                     fmt(rec.manifest[1], "+.2f"), fmt(rec.manifest[2], ".0f"),
                     _signed(mv.M_D, "+.3f"), _signed(mv.J0_D, "+.3f"),
                     _signed(mv.J45_D, "+.3f")])
    an = (r.get("error_estimate") or {}).get("analytic_vs_traced") or {}
    err = ""
    if an.get("vsotf_traced") is not None and an.get("vsotf_analytic") is not None:
        err = (f" Search error estimate: VSOTF by the analytic lens change "
               f"{an['vsotf_analytic']:.4f} against {an['vsotf_traced']:.4f} traced.")
    return [report.title("prescription"), report.doc.table(rows),
            report.par(f"Spectacle lens at 12 mm vertex, minus-cylinder notation: "
                       f"<b>{esc(r['text'])}</b>, the lens maximising the polychromatic "
                       f"VSOTF ({r['evaluations']} evaluations; VSOTF "
                       f"{r['vsotf_uncorrected']:.3f} uncorrected, "
                       f"{r['vsotf_corrected']:.3f} with the rounded lens). The geometric "
                       f"search of the founding paper (maximising the ray-traced PSF's "
                       f"peak, monochromatic 555 nm) gives {esc(g['text'])}: VSOTF "
                       f"{fmt(g.get('vsotf'), '.3f')} with it.{err} An objective "
                       f"refraction: confirm subjectively before prescribing.")]
