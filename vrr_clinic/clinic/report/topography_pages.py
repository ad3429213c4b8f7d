"""The topography pages: power maps, Sim-K by zone with its intervals, keratoconus and
Placido irregularity indices, the exam geometry, the intervals' method and the 3-D view."""

from __future__ import annotations

from .. import figures
from ..pdf import esc, fmt, smallest
from ..stages import is_ok
from .context import _Report
from .status import _credit_row, _status_row, _unreliable_row
from .text import _ci_text


def _topography_section(report: _Report) -> list:
    """Power maps, Sim-K by zone with intervals, indices, classification, the intervals'
    method and the 3-D view."""
    from reportlab.platypus import PageBreak

    if not is_ok(report.topo):
        return []
    doc, topo = report.doc, report.topo
    sk = report.summary.get("simk") or {}
    mp = figures.maps_figure(report.figure_dir / "maps.png", topo["maps"], dpi=report.dpi,
                             simk=sk)
    story = [PageBreak(), report.title("topography")] + _unreliable_row(report) + [
             doc.image(mp, report.layout["figures"]["map_width_mm"]),
             report.par("Power maps on the Smolek-Klyce universal standard (absolute) "
                        "scale: 1.5 D steps from 28.0 to 65.5 D (Ophthalmology "
                        "2002;109:361), the same colours for every eye and visit. Circles "
                        "at 3, 5 and 7 mm diameter." + (
                            " Shown for inspection of the capture only: the measurement is "
                            "unreliable." if report.unreliable else ""), doc.small)]
    if report.unreliable:  # no Sim-K, indices or class from an unreliable measurement
        return story + _credit_row(report) + _cornea_3d(report)
    return (story + _credit_row(report) + _simk_table(report) + _indices_table(report)
            + _paci_rows(report) + _exam_geometry_row(report) + _intervals_note(report)
            + _cornea_3d(report))


def _simk_table(report: _Report) -> list:
    """K1 / K2 and their axes at 3, 5 and 7 mm; the 3 mm Sim-K's two 95 % intervals: exam
    to exam (what a repeat exam would give; the default a clinician reads) and this image
    (the fit's own uncertainty)."""
    ci = report.summary.get("simk_ci95")
    ci_img = report.summary.get("simk_ci95_image")
    rows = [["Zone", "K1 (D)", "axis", "K2 (D)", "axis", "Cyl (D)"]]
    for label, k in (("3 mm (Sim-K)", "simk"), ("5 mm", "simk_5mm"), ("7 mm", "simk_7mm")):
        s = report.summary.get(k)
        if not s:
            continue
        rows.append([label, fmt(s["k1_D"]), fmt(s["k1_axis_deg"], ".0f"),
                     fmt(s["k2_D"]), fmt(s["k2_axis_deg"], ".0f"), fmt(s["cyl_D"])])
    iv = [["Sim-K 95 % interval", "K1 (D)", "K2 (D)", "Cyl (D)"],
          ["exam to exam (repeat exam)", _ci_text(ci, "k1_D"), _ci_text(ci, "k2_D"),
           _ci_text(ci, "cyl_D")],
          ["this image only (fit)", _ci_text(ci_img, "k1_D"), _ci_text(ci_img, "k2_D"),
           _ci_text(ci_img, "cyl_D")]]
    mm = report.doc.mm
    return [report.doc.table(rows), report.doc.table(iv, [50 * mm, 30 * mm, 30 * mm, 30 * mm])]


def _paci_rows(report: _Report) -> list:
    """The Placido irregularity indices (PI1-PI3, SL, AR, GLPI) and their diagnosis."""
    doc = report.doc
    paci = report.summary.get("paci")
    if not paci:
        return [_status_row(report, "Placido irregularity indices",
                            {"status": "unavailable",
                             "reason": "not computed for this exam"})]
    if paci.get("glpi") is None and paci.get("pi1") is None:
        return [_status_row(report, "Placido irregularity indices",
                            {"status": "unavailable", "reason": paci.get("reason")
                             or paci.get("note") or "too few rings"})]
    ar = paci.get("ar") or []
    rows = [["PI1", "PI2", "PI3", "SL", "AR1-AR5", "GLPI", "Diagnosis"],
            [fmt(paci.get("pi1"), ".2f"), fmt(paci.get("pi2"), ".2f"),
             fmt(paci.get("pi3"), ".2f"), fmt(paci.get("sl"), ".2f"),
             " ".join(fmt(v, ".2f") for v in ar[:5]) or "-", fmt(paci.get("glpi"), ".0f"),
             str(paci.get("diagnosis") or "-")]]
    note = ("Placido irregularity indices (normalised as rPACI reports them; GLPI >= 70 "
            "irregular, 30-70 suspect).")
    if not paci.get("calibrated"):
        note += " Not calibrated for this device: GLPI does not enter the class."
    if paci.get("note"):
        note += " " + esc(paci["note"])
    return [doc.table(rows), report.par(note, doc.small)]


def _exam_geometry_row(report: _Report) -> list:
    """For a photograph: the working distance (± SD) and magnification estimated from it."""
    g = report.summary.get("exam_geometry")
    if not g:
        return []
    wd, sd = g.get("working_distance_mm"), g.get("working_distance_sd_mm")
    txt = (f"Exam geometry (estimated from the photograph): working distance "
           f"{fmt(wd, '.1f')} +- {fmt(sd, '.1f')} mm ({esc(g.get('distance_source', ''))}); "
           f"magnification {fmt(g.get('magnification_px_per_mm'), '.1f')} +- "
           f"{fmt(g.get('magnification_sd_px_per_mm'), '.1f')} px/mm "
           f"({esc(g.get('magnification_source', ''))}).")
    return [report.par(txt, report.doc.small)]


def _indices_table(report: _Report) -> list:
    """Keratoconus indices against their cut-offs, the surface fit, the classification and
    what was not measured."""
    from reportlab.platypus import Spacer

    doc, summ = report.doc, report.summary
    mm = doc.mm
    unc = report.topo.get("uncertainty")
    ind = summ.get("indices", {})
    rows = [["Index", "Value", "Suspect", "Keratoconus"],
            ["Central K", fmt(ind.get("central_k_D"), ".2f", " D"), "47.2-48.7 D",
             "> 48.7 D"],
            ["I-S", fmt(ind.get("i_s_D"), ".2f", " D"), "1.4-1.8 D", "> 1.8 D"],
            ["SRAX", fmt(ind.get("srax_deg"), ".0f", " deg"), "> 21 deg", ""],
            ["KISA%", fmt(ind.get("kisa_pct"), ".1f"), "60-100", ">= 100"],
            ["Apex radius", fmt(summ.get("apex_radius_mm"), ".3f", " mm"), "", ""],
            ["Asphericity Q", fmt(summ.get("asphericity_Q"), "+.3f"), "", ""],
            ["Fit RMS", fmt(summ.get("fit_rms_um"), ".3f", " um"), "", ""]]
    story = [Spacer(1, 4), doc.table(rows, [34 * mm, 34 * mm, 34 * mm, 34 * mm])]
    cls = summ.get("classification", "-")
    txt = f"Classification (Rabinowitz / Klyce cut-offs with GLPI): <b>{esc(cls)}</b>."
    if summ.get("classification_reason"):
        txt += f" {esc(summ['classification_reason'])}."
    if is_ok(unc) and unc.get("p_keratoconus") is not None:
        txt += f" Posterior probability of keratoconus {unc['p_keratoconus']:.2f}."
    story.append(report.par(txt))
    unmeasured = summ.get("unmeasured") or {}
    if unmeasured:
        story.append(report.par("Not reported (outside the measured zone, never "
                                "extrapolated): " + "; ".join(
                                    f"{esc(str(k))}: {esc(str(v))}"
                                    for k, v in unmeasured.items()) + ".", doc.small))
    return story


def _intervals_note(report: _Report) -> list:
    """How the 95 % intervals were computed, or the row saying why there are none."""
    unc = report.topo.get("uncertainty")
    if not is_ok(unc):
        return [_status_row(report, "95 % intervals (MCMC uncertainty)", unc)]
    mc = unc.get("mcmc", {})
    ax = unc.get("simk_ci95", {}).get("k2_axis_deg")
    axs = ("suppressed (cylinder < 0.5 D)" if unc.get("axis_suppressed") else
           f"[{ax[0]:.0f}, {ax[1]:.0f}] deg" if ax else "-")
    return [report.par(f"Two 95 % intervals. This image: the MCMC posterior over the "
                       f"edge-noise scale, geometry nuisances and regularisation "
                       f"(emcee; ESS {fmt(smallest(mc.get('ess')), '.0f')}, "
                       f"acceptance {fmt(smallest(mc.get('acceptance')), '.2f')}). Exam to "
                       f"exam: the same plus the device's repeatability (tear film, "
                       f"fixation, focus, working distance, a change of toricity), "
                       f"calibrated to published repeatability; it is the interval a "
                       f"clinician should read. "
                       f"K2 axis interval (exam to exam): {axs}.", report.doc.small)]


def _cornea_3d(report: _Report) -> list:
    """The measured anterior cornea in 3-D, coloured by elevation."""
    from reportlab.platypus import KeepTogether

    p3, note3 = figures.cornea_3d(report.figure_dir / "cornea3d.png", report.topo["maps"],
                                  dpi=report.dpi)
    return [KeepTogether([report.title("cornea3d"), report.doc.image(p3, 120),
                          report.par(f"Measured anterior cornea coloured by elevation "
                                     f"relative to the best-fit sphere; rendered with "
                                     f"{esc(note3)}.", report.doc.small)])]
