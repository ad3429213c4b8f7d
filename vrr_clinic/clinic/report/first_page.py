"""The first page, what a clinician reads first: the record, the prescription, the predicted
acuity, the cornea and the key findings."""

from __future__ import annotations

from pathlib import Path

from .. import figures
from ..pdf import esc, fmt
from ..stages import is_ok
from .context import _Report
from .status import _status_row, _unreliable_row
from .text import _acuity_text, _ci_text, _pv_text, man_text


def _summary_section(report: _Report) -> list:
    """The first page, what a clinician reads first: the record's fields, the prescription
    (recommended and geometric), the predicted acuities, Sim-K with its exam-to-exam 95 %
    interval, the class (and GLPI) and a small axial map. Engineering detail (stage times,
    cache) is on the methods page."""
    from reportlab.platypus import Spacer

    doc, rec = report.doc, report.rec
    eye = report.res.get("eye")
    story = [report.par(f"Vision-realistic clinical report: {rec.eye} "
                        f"({'right' if rec.eye == 'OD' else 'left'} eye)", doc.h1),
             report.title("summary")]
    man = "-" if rec.manifest is None else \
        f"{rec.manifest[0]:+.2f} {rec.manifest[1]:+.2f} x {rec.manifest[2]:.0f}"
    al = "-"
    if is_ok(eye):
        al = f"{eye['axial_length_mm']:.2f} mm ({eye['axial_length_source']})"
    rows = [["Field", "Value", "Field", "Value"],
            ["Patient ID", rec.patient_id, "Exam date", rec.exam_date],
            ["Age", f"{rec.age_years:g} years", "Sex", rec.sex],
            ["Eye", rec.eye, "Topographer", Path(rec.device).stem],
            ["Pupil photopic", f"{rec.pupil_photopic_mm:g} mm", "Pupil mesopic",
             f"{rec.pupil_mesopic_mm:g} mm"],
            ["Manifest refraction", man, "Exam data", f"{rec.topo_kind} ({rec.topo_format})"],
            ["Axial length", report.par(al, doc.small), "Eye model", rec.eye_model]]
    w = doc.width / 4
    story += [doc.table(rows, [w * 0.8, w * 1.2, w * 0.8, w * 1.2]), Spacer(1, 4)]
    story += _unreliable_row(report)
    story += _first_page_prescription(report) + _first_page_acuity(report) \
        + _first_page_cornea(report)
    key = _key_findings(report)
    if key:
        story.append(report.par("; ".join(key) + "."))
    return story


def _first_page_prescription(report: _Report) -> list:
    """The recommended prescription (VSOTF), the geometric one beside it, the manifest."""
    doc, rec = report.doc, report.rec
    refr = report.res.get("refraction")
    story = [report.par("Prescription (objective, spectacle plane 12 mm)", doc.h2)]
    if not is_ok(refr):
        return story + [_status_row(report, "Objective refraction", refr)]
    r, g = refr["recommended"], refr["geometric"]
    rows = [["", "Prescription", "M / J0 / J45 (D)", "VSOTF", "Strehl ratio"],
            ["Recommended (visual Strehl, VSOTF)", report.par(f"<b>{esc(r['text'])}</b>"),
             _pv_text(r["exact"]), fmt(r["vsotf_corrected"], ".3f"),
             fmt(refr["strehl_corrected"], ".3f")],
            ["Geometric search (founding paper)", esc(g["text"]), _pv_text(g["exact"]),
             fmt(g.get("vsotf"), ".3f"), fmt(g.get("strehl"), ".3f")]]
    if rec.manifest is not None:
        rows.append(["Manifest (record)", man_text(rec.manifest), "", "", ""])
    mm = doc.mm
    return story + [doc.table(rows, [58 * mm, 36 * mm, 38 * mm, 18 * mm, 22 * mm]),
                    report.par("Recommended: the lens maximising the polychromatic visual "
                               "Strehl ratio, the metric closest to subjective refraction "
                               "(Thibos et al. 2004). Strehl ratios are wave-optics ratios "
                               "(at most 1) with the rounded lens. An objective refraction: "
                               "confirm subjectively before prescribing.", doc.small)]


def _first_page_acuity(report: _Report) -> list:
    """Predicted acuity uncorrected and with the recommended lens."""
    doc = report.doc
    acu = report.res.get("acuity")
    story = [report.par("Predicted acuity", doc.h2)]
    if not is_ok(acu):
        return story + [_status_row(report, "Predicted acuity", acu)]
    rows = [["", "Snellen (20 ft)", "logMAR", "Note"]]
    for lab, name in (("uncorrected", "Uncorrected"), ("corrected", "With the recommended "
                                                                    "lens")):
        a = acu.get(lab) or {}
        if "logmar" in a:
            note = "beyond the chart's top line" if a.get("off_chart") else ""
            rows.append([name, report.par(f"<b>{esc(a['snellen'])}</b>"),
                         "-" if a.get("off_chart") else fmt(a["logmar"], "+.2f"), note])
        else:
            rows.append([name, _status_row(report, name, a), "", ""])
    mm = doc.mm
    txt = (f"Calibrated observer on the polychromatic wave PSF, pupil {acu['pupil_mm']:g} mm "
           f"({esc(acu.get('pupil_source', ''))}), age {acu.get('age_years', 0):g} years "
           "(intraocular scatter), chart at optical infinity.")
    if acu.get("age_note"):
        txt += " " + esc(acu["age_note"]) + "."
    return story + [doc.table(rows, [58 * mm, 40 * mm, 22 * mm, 52 * mm]),
                    report.par(txt, doc.small)]


def _first_page_cornea(report: _Report) -> list:
    """Sim-K with the exam-to-exam interval, the class (and GLPI) beside a small axial
    map."""
    from reportlab.platypus import Table, TableStyle

    doc, topo, summ = report.doc, report.topo, report.summary
    story = [report.par("Cornea", doc.h2)]
    if not is_ok(topo):
        return story + [_status_row(report, "Corneal topography", topo)]
    if report.unreliable:  # no Sim-K or class from an unreliable measurement (row above)
        return story + [report.par("Sim-K and class: not reported (the measurement is "
                                   "unreliable).", doc.small)]
    sk = summ.get("simk") or {}
    ci = summ.get("simk_ci95")
    paci = summ.get("paci") or {}
    det = summ.get("classification_detail") or {}
    rows = [["", "Value", "95 % CI, exam to exam"],
            ["Sim-K K1 (flat)", f"{fmt(sk.get('k1_D'))} D @ {fmt(sk.get('k1_axis_deg'), '.0f')}",
             _ci_text(ci, "k1_D")],
            ["Sim-K K2 (steep)",
             f"{fmt(sk.get('k2_D'))} D @ {fmt(sk.get('k2_axis_deg'), '.0f')}",
             _ci_text(ci, "k2_D")],
            ["Corneal cylinder", f"{fmt(sk.get('cyl_D'))} D", _ci_text(ci, "cyl_D")],
            ["Classification", report.par(f"<b>{esc(summ.get('classification') or '-')}</b>"),
             ""],
            ["Rabinowitz / Klyce", str(det.get("rabinowitz") or "-"), ""],
            ["GLPI (Placido irregularity)", fmt(paci.get("glpi"), ".0f"),
             str(det.get("glpi") or paci.get("diagnosis") or "-")]]
    mm = doc.mm
    t = doc.table(rows, [40 * mm, 30 * mm, 36 * mm])
    cells = [t]
    maps = topo.get("maps")
    if maps is not None:
        mp = figures.axial_map_small(report.figure_dir / "axial_small.png", maps,
                                     dpi=min(report.dpi, 200), simk=sk)
        cells.append(doc.image(mp, 62))
    grid = Table([cells], colWidths=[108 * mm, 66 * mm][:len(cells)], hAlign="LEFT")
    grid.setStyle(TableStyle([("VALIGN", (0, 0), (-1, -1), "TOP"),
                              ("LEFTPADDING", (0, 0), (-1, -1), 0)]))
    note = ("The exam-to-exam interval is where a repeat exam's Sim-K falls 95 % of the time "
            "(this image's fit uncertainty plus the device's published repeatability); the "
            "this-image interval is on the topography page.")
    if ci is None:
        note = ("No 95 % interval: " + esc(summ.get("intervals_reason") or "not computed")
                + ".")
    credit = summ.get("credit") or getattr(report.rec, "topo_credit", "")
    if credit:
        note += " Exam image: " + esc(credit) + "."
    return story + [grid, report.par(note, doc.small)]


def _key_findings(report: _Report) -> list[str]:
    """Prescription, predicted acuity and Sim-K, each when its stage succeeded."""
    refr, acu = report.res.get("refraction"), report.res.get("acuity")
    key = []
    if is_ok(refr):
        key.append(f"Recommended prescription <b>{esc(refr['prescription']['text'])}</b>")
    if is_ok(acu):
        u = acu.get("uncorrected", {})
        c = acu.get("corrected", {})
        if "logmar" in u:
            key.append(f"predicted acuity uncorrected <b>{_acuity_text(u)}</b>")
        if "logmar" in c:
            key.append(f"corrected <b>{_acuity_text(c)}</b>")
    sk = report.summary.get("simk") or {}
    if sk and not report.unreliable:
        key.append(f"Sim-K {fmt(sk.get('k1_D'))} / {fmt(sk.get('k2_D'))} D, cylinder "
                   f"{fmt(sk.get('cyl_D'))} D at {fmt(sk.get('k2_axis_deg'), '.0f')} deg")
    return key
