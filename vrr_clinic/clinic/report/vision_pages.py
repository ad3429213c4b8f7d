"""The vision pages: the predicted acuity and the simulated chart and night road,
uncorrected and corrected."""

from __future__ import annotations

from .. import figures
from ..pdf import esc, fmt
from ..stages import is_ok
from .context import _Report
from .status import _status_row


def _vision_section(report: _Report) -> list:
    """Predicted acuity and the simulated chart and night road, uncorrected and
    corrected."""
    from reportlab.platypus import PageBreak

    return [PageBreak(), report.title("vision")] + _acuity_table(report) \
        + _simulated_views(report)


def _acuity_table(report: _Report) -> list:
    doc = report.doc
    mm = doc.mm
    acu = report.res.get("acuity")
    if not is_ok(acu):
        return [_status_row(report, "Predicted acuity", acu)]
    rows = [["", "Predicted acuity", "logMAR", "Off the chart"]]
    for lab in ("uncorrected", "corrected"):
        a = acu.get(lab, {})
        if "logmar" in a and a.get("off_chart"):  # no line read: not a 20/x figure
            rows.append([lab, f"off chart ({a['snellen']})", "-", "yes"])
        elif "logmar" in a:
            rows.append([lab, a["snellen"], fmt(a["logmar"], "+.2f"), "no"])
    return [doc.table(rows, [40 * mm, 40 * mm, 30 * mm, 40 * mm]),
            report.par(f"Calibrated observer (optical filtering by the polychromatic wave "
                       f"PSF, neural transfer and noise, template matching on Sloan "
                       f"letters; after Watson & Ahumada 2008) at the photopic pupil "
                       f"({acu['pupil_mm']:g} mm), age {acu.get('age_years', 0):g}; "
                       f"predicted acuity is the letter size read at the ETDRS "
                       f"letter-by-letter threshold.", doc.small)]


def _simulated_views(report: _Report) -> list:
    from reportlab.platypus import KeepTogether, Spacer, Table

    doc, rec = report.doc, report.rec
    vis = report.res.get("vision")
    if not is_ok(vis):
        return [_status_row(report, "Simulated views", vis)]
    im = vis["images"]
    iw = report.layout["figures"]["image_width_mm"]
    story = []
    if isinstance(vis.get("night"), dict):
        story.append(_status_row(report, "Night road", vis["night"]))
    for kind, label in (("chart", "Snellen chart at 6 m (photopic pupil "
                                  f"{rec.pupil_photopic_mm:g} mm)"),
                        ("night", "Night road with oncoming headlamps "
                                  f"(mesopic pupil {rec.pupil_mesopic_mm:g} mm, "
                                  f"{esc(vis['glare'])} glare)")):
        cells = []
        for lab in ("uncorrected", "corrected"):
            k = f"{kind}_{lab}"
            if k in im:
                pth = figures.write_rgb(report.figure_dir / f"{k}.png", im[k])
                cells.append([doc.image(pth, iw), report.par(f"{lab}", doc.small)])
        if cells:
            t = Table([[c[0] for c in cells], [c[1] for c in cells]], hAlign="LEFT")
            story += [KeepTogether([report.par(label, doc.body), t]), Spacer(1, 4)]
    psf = vis.get("psf_optics", "geometric (ray histogram, 555 nm)")
    story.append(report.par("Simulated views: the HDR stimulus (cd/m2) convolved with the "
                            f"patient's PSF ({psf}) plus the CIE 146 wide-angle glare tail "
                            "for the patient's age, then tone-mapped with one exposure per "
                            "scene, so uncorrected and corrected can be compared.", doc.small))
    return story
