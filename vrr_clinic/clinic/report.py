"""The clinician's PDF report (reportlab; imported only inside the functions).

Sections follow ``reports/layout.toml`` ``[titles]``. Curves and tables are vector
(reportlab graphics); maps, PSFs and simulated views are PNG images at the layout's print
resolution. The PDF is written to a temporary file and renamed only when complete
(:func:`vrr_clinic.errors.atomic_path`), so a failed run never leaves a broken report.

Health data: the report carries the record's identifier, age, sex, eye and exam date (what
a clinician needs to file it) and nothing else about the person; no folder paths.
"""

from __future__ import annotations

import datetime as _dt
import math
import tempfile
from pathlib import Path

from .. import __version__
from ..errors import atomic_path
from . import figures as F
from .layout import load_layout
from .stages import is_ok

__all__ = ["write_patient_report", "write_cohort_report"]


# ------------------------------------------------------------------------------- helpers
def _fmt(v, spec: str = ".2f", unit: str = "") -> str:
    if v is None:
        return "-"
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(f):
        return "-"
    return f"{f:{spec}}{unit}"


class _Doc:
    """Styles, page template (header, footer with page N of M, time, version)."""

    def __init__(self, layout: dict, title: str, footer_left: str) -> None:
        from reportlab.lib import colors
        from reportlab.lib.enums import TA_LEFT
        from reportlab.lib.pagesizes import A4, letter
        from reportlab.lib.styles import ParagraphStyle, getSampleStyleSheet
        from reportlab.lib.units import mm

        self.L = layout
        self.mm = mm
        self.colors = colors
        self.pagesize = A4 if str(layout["page"]["size"]).lower() == "a4" else letter
        self.margin = float(layout["page"]["margin_mm"]) * mm
        self.width = self.pagesize[0] - 2 * self.margin
        f = layout["fonts"]
        c = layout["colours"]
        self.accent = colors.HexColor(c["accent"])
        self.muted = colors.HexColor(c["muted"])
        ss = getSampleStyleSheet()
        self.body = ParagraphStyle("body", parent=ss["BodyText"], fontName=f["body"],
                                   fontSize=f["body_size"], leading=f["body_size"] * 1.3,
                                   alignment=TA_LEFT, spaceAfter=3)
        self.small = ParagraphStyle("small", parent=self.body, fontSize=f["small_size"],
                                    leading=f["small_size"] * 1.3, textColor=self.muted)
        self.h1 = ParagraphStyle("h1", parent=self.body, fontName=f["bold"],
                                 fontSize=f["h1_size"], leading=f["h1_size"] * 1.25,
                                 textColor=self.accent, spaceAfter=6)
        self.h2 = ParagraphStyle("h2", parent=self.body, fontName=f["bold"],
                                 fontSize=f["h2_size"], leading=f["h2_size"] * 1.3,
                                 textColor=self.accent, spaceBefore=8, spaceAfter=4)
        self.warn = ParagraphStyle("warn", parent=self.body,
                                   textColor=colors.HexColor(c["warn"]))
        self.title = title
        self.footer_left = footer_left
        self.generated = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")

    def table(self, rows, col_widths=None, header=True):
        from reportlab.platypus import Table, TableStyle

        c = self.L["colours"]
        f = self.L["fonts"]
        t = Table(rows, colWidths=col_widths, hAlign="LEFT")
        st = [("FONT", (0, 0), (-1, -1), f["body"], f["body_size"] - 0.5),
              ("GRID", (0, 0), (-1, -1), 0.4, self.colors.HexColor(c["table_grid"])),
              ("VALIGN", (0, 0), (-1, -1), "MIDDLE"),
              ("TOPPADDING", (0, 0), (-1, -1), 1.5), ("BOTTOMPADDING", (0, 0), (-1, -1), 1.5)]
        if header:
            st += [("BACKGROUND", (0, 0), (-1, 0), self.colors.HexColor(c["table_header"])),
                   ("FONT", (0, 0), (-1, 0), f["bold"], f["body_size"] - 0.5)]
        t.setStyle(TableStyle(st))
        return t

    def image(self, path: Path, width_mm: float):
        import cv2
        from reportlab.platypus import Image

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        h, w = img.shape[:2]
        wd = min(width_mm * self.mm, self.width)
        return Image(str(path), width=wd, height=wd * h / w)

    def build(self, target: Path, story) -> None:
        from reportlab.pdfgen import canvas as cv
        from reportlab.platypus import SimpleDocTemplate

        doc_ = self

        class Numbered(cv.Canvas):
            def __init__(self, *a, **k):
                super().__init__(*a, **k)
                self._pages = []

            def showPage(self):  # noqa: N802 - reportlab API
                self._pages.append(dict(self.__dict__))
                self._startPage()

            def save(self):
                n = len(self._pages)
                for st in self._pages:
                    self.__dict__.update(st)
                    doc_._decorate(self, n)
                    super().showPage()
                super().save()

        doc = SimpleDocTemplate(str(target), pagesize=self.pagesize, leftMargin=self.margin,
                                rightMargin=self.margin, topMargin=self.margin + 6,
                                bottomMargin=self.margin + 4, title=self.title,
                                author=f"vrr-clinic {__version__}",
                                subject="vrr-clinic report", creator=f"vrr-clinic {__version__}")
        doc.build(story, canvasmaker=Numbered)

    def _decorate(self, c, n_pages: int) -> None:
        f = self.L["fonts"]
        w, h = self.pagesize
        m = self.margin
        c.saveState()
        c.setStrokeColor(self.colors.HexColor(self.L["page"]["header_rule"]))
        c.setLineWidth(0.6)
        c.line(m, h - m + 2, w - m, h - m + 2)
        c.setFont(f["bold"], f["small_size"])
        c.setFillColor(self.accent)
        c.drawString(m, h - m + 5, self.title)
        c.setFont(f["body"], f["small_size"])
        c.setFillColor(self.muted)
        c.drawRightString(w - m, h - m + 5, "Simulation-based report - not a diagnosis")
        c.line(m, m - 2, w - m, m - 2)
        c.drawString(m, m - 10, f"{self.footer_left} | generated {self.generated} | "
                     f"vrr-clinic {__version__}")
        c.drawRightString(w - m, m - 10, f"page {c.getPageNumber()} of {n_pages}")
        c.restoreState()


def _line_plot(doc: _Doc, xs, ys, *, width_mm=120.0, height_mm=55.0, x_label="", y_label="",
               marks=()):
    """A vector line plot (reportlab graphics)."""
    from reportlab.graphics.charts.lineplots import LinePlot
    from reportlab.graphics.shapes import Drawing, Line, String

    mm = doc.mm
    W, H = width_mm * mm, height_mm * mm
    d = Drawing(W, H)
    lp = LinePlot()
    lp.x, lp.y = 34, 24
    lp.width, lp.height = W - 44, H - 34
    pts = [(float(a), float(b)) for a, b in zip(xs, ys, strict=True)
           if b is not None and math.isfinite(b)]
    lp.data = [pts]
    lp.lines[0].strokeColor = doc.accent
    lp.lines[0].strokeWidth = 1.0
    x0, x1 = min(p[0] for p in pts), max(p[0] for p in pts)
    y1 = max(p[1] for p in pts)
    lp.xValueAxis.valueMin, lp.xValueAxis.valueMax = x0, x1
    lp.yValueAxis.valueMin, lp.yValueAxis.valueMax = 0.0, (y1 * 1.08 if y1 > 0 else 1.0)
    lp.xValueAxis.labels.fontSize = 6
    lp.yValueAxis.labels.fontSize = 6
    lp.xValueAxis.labelTextFormat = "%+.1f"
    lp.yValueAxis.labelTextFormat = "%.2f"
    lp.xValueAxis.visibleGrid = lp.yValueAxis.visibleGrid = True
    lp.xValueAxis.gridStrokeColor = lp.yValueAxis.gridStrokeColor = doc.colors.HexColor(
        "#dddddd")
    d.add(lp)
    for xm, label in marks:
        if x0 <= xm <= x1:
            px = lp.x + (xm - x0) / (x1 - x0) * lp.width
            d.add(Line(px, lp.y, px, lp.y + lp.height, strokeColor=doc.muted,
                       strokeDashArray=[2, 2], strokeWidth=0.6))
            d.add(String(px + 2, lp.y + lp.height - 8, label, fontSize=6,
                         fillColor=doc.muted))
    d.add(String(lp.x + lp.width / 2, 4, x_label, fontSize=7, textAnchor="middle"))
    d.add(String(2, lp.y + lp.height + 4, y_label, fontSize=7))
    return d


def _unavailable_par(doc: _Doc, what: str, res: dict | None):
    from reportlab.platypus import Paragraph

    if res is None:
        reason = "not computed for this report"
    else:
        reason = res.get("reason") or res.get("error") or res.get("status", "not available")
    return Paragraph(f"{what}: <b>not available</b> - {_esc(reason)}", doc.warn)


def _first(v):
    """A scalar from a scalar, a list (its minimum) or a dict of scalars (their minimum)."""
    if isinstance(v, dict):
        v = [x for x in v.values() if isinstance(x, (int, float))]
    if isinstance(v, (list, tuple)):
        v = [x for x in v if isinstance(x, (int, float))]
        return min(v) if v else None
    return v


def _esc(text) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))


# ---------------------------------------------------------------------- patient report
def write_patient_report(path, rec, res: dict, stages: dict, quality: str, sections,
                         knobs: dict) -> Path:
    """Write the report for one patient atomically; returns the path."""
    layout = load_layout()
    dpi = int(min(layout["figures"]["dpi"], knobs.get("fig_dpi", 300)))
    target = Path(path)
    with tempfile.TemporaryDirectory(prefix="vrr-report-") as td, \
            atomic_path(target, suffix=".pdf") as tmp:
        story = _patient_story(Path(td), layout, rec, res, stages, quality, sections, dpi)
        doc = _Doc(layout, f"vrr-clinic report - patient {rec.patient_id}, {rec.eye}",
                   f"patient {rec.patient_id}")
        doc_story = story(doc)
        doc.build(tmp, doc_story)
    return target


def _patient_story(td: Path, layout, rec, res, stages, quality, sections, dpi):
    def make(doc: _Doc):
        from reportlab.platypus import KeepTogether, PageBreak, Paragraph, Spacer

        T = layout["titles"]
        mm = doc.mm
        story = []
        topo = res.get("topography") or {}
        summ = topo.get("summary", {})
        eye = res.get("eye")
        refr = res.get("refraction")
        acu = res.get("acuity")
        vis = res.get("vision")
        ret = res.get("retina")
        unc = topo.get("uncertainty")
        P = lambda t, st=None: Paragraph(t, st or doc.body)  # noqa: E731

        # --- 1. summary --------------------------------------------------------------
        story.append(P(f"Vision-realistic clinical report: {rec.eye} "
                       f"({'right' if rec.eye == 'OD' else 'left'} eye)", doc.h1))
        story.append(P(T["summary"], doc.h2))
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
                ["Axial length", P(al, doc.small), "Eye model", rec.eye_model],
                ["Report quality", quality, "Classification",
                 str(summ.get("classification", "-"))]]
        w = doc.width / 4
        story.append(doc.table(rows, [w * 0.8, w * 1.2, w * 0.8, w * 1.2]))
        story.append(Spacer(1, 4))
        key = []
        if is_ok(refr):
            key.append(f"Recommended prescription <b>{_esc(refr['prescription']['text'])}</b>")
        if is_ok(acu):
            u = acu.get("uncorrected", {})
            c = acu.get("corrected", {})
            if "logmar" in u:
                key.append(f"predicted acuity uncorrected <b>{u['snellen']}</b> "
                           f"(logMAR {u['logmar']:+.2f})")
            if "logmar" in c:
                key.append(f"corrected <b>{c['snellen']}</b> (logMAR {c['logmar']:+.2f})")
        sk = summ.get("simk") or {}
        if sk:
            key.append(f"Sim-K {_fmt(sk.get('k1_D'))} / {_fmt(sk.get('k2_D'))} D, cylinder "
                       f"{_fmt(sk.get('cyl_D'))} D at {_fmt(sk.get('k2_axis_deg'), '.0f')} deg")
        if key:
            story.append(P("; ".join(key) + "."))
        st_rows = [["Stage", "Status", "Seconds", "Cached", "Note"]]
        for name, st in stages.items():
            note = st.get("reason") or st.get("error") or ""
            st_rows.append([name, st["status"], _fmt(st["seconds"], ".2f"),
                            "yes" if st.get("cached") else "no", P(_esc(note)[:160], doc.small)])
        story.append(P("Pipeline stages", doc.small))
        story.append(doc.table(st_rows, [28 * mm, 22 * mm, 18 * mm, 14 * mm,
                                         doc.width - 82 * mm]))

        # --- 2. topography -----------------------------------------------------------
        if "topography" in sections and is_ok(topo):
            story.append(PageBreak())
            story.append(P(T["topography"], doc.h2))
            mp = F.maps_figure(td / "maps.png", topo["maps"], dpi=dpi, simk=sk)
            story.append(doc.image(mp, layout["figures"]["map_width_mm"]))
            story.append(P("Power maps on the Smolek-Klyce universal standard (absolute) "
                           "scale: 1.5 D steps from 28.0 to 65.5 D (Ophthalmology "
                           "2002;109:361), the same colours for every eye and visit. Circles "
                           "at 3, 5 and 7 mm diameter.", doc.small))
            ci = unc.get("simk_ci95", {}) if is_ok(unc) else {}

            def civ(k):
                v = ci.get(k)
                return f"[{v[0]:.2f}, {v[1]:.2f}]" if v else "-"

            rows = [["Zone", "K1 (D)", "axis", "K2 (D)", "axis", "Cyl (D)", "K1 95% CI",
                     "K2 95% CI"]]
            for label, k in (("3 mm (Sim-K)", "simk"), ("5 mm", "simk_5mm"),
                             ("7 mm", "simk_7mm")):
                s = summ.get(k)
                if not s:
                    continue
                rows.append([label, _fmt(s["k1_D"]), _fmt(s["k1_axis_deg"], ".0f"),
                             _fmt(s["k2_D"]), _fmt(s["k2_axis_deg"], ".0f"), _fmt(s["cyl_D"]),
                             civ("k1_D") if k == "simk" else "", civ("k2_D") if k == "simk"
                             else ""])
            story.append(doc.table(rows))
            ind = summ.get("indices", {})
            story.append(Spacer(1, 4))
            rows = [["Index", "Value", "Suspect", "Keratoconus"],
                    ["Central K", _fmt(ind.get("central_k_D"), ".2f", " D"), "47.2-48.7 D",
                     "> 48.7 D"],
                    ["I-S", _fmt(ind.get("i_s_D"), ".2f", " D"), "1.4-1.8 D", "> 1.8 D"],
                    ["SRAX", _fmt(ind.get("srax_deg"), ".0f", " deg"), "> 21 deg", ""],
                    ["KISA%", _fmt(ind.get("kisa_pct"), ".1f"), "60-100", ">= 100"],
                    ["Apex radius", _fmt(summ.get("apex_radius_mm"), ".3f", " mm"), "", ""],
                    ["Asphericity Q", _fmt(summ.get("asphericity_Q"), "+.3f"), "", ""],
                    ["Fit RMS", _fmt(summ.get("fit_rms_um"), ".3f", " um"), "", ""]]
            story.append(doc.table(rows, [34 * mm, 34 * mm, 34 * mm, 34 * mm]))
            cls = summ.get("classification", "-")
            txt = f"Classification (Rabinowitz / Klyce cut-offs): <b>{_esc(cls)}</b>."
            if is_ok(unc) and unc.get("p_keratoconus") is not None:
                txt += f" Posterior probability of keratoconus {unc['p_keratoconus']:.2f}."
            story.append(P(txt))
            unmeasured = summ.get("unmeasured") or {}
            if unmeasured:
                story.append(P("Not reported (outside the measured zone, never extrapolated): "
                               + "; ".join(f"{_esc(str(k))}: {_esc(str(v))}"
                                           for k, v in unmeasured.items()) + ".", doc.small))
            if not is_ok(unc):
                story.append(_unavailable_par(doc, "95 % intervals (MCMC uncertainty)", unc))
            else:
                mc = unc.get("mcmc", {})
                ax = unc.get("simk_ci95", {}).get("k2_axis_deg")
                axs = ("suppressed (cylinder < 0.5 D)" if unc.get("axis_suppressed") else
                       f"[{ax[0]:.0f}, {ax[1]:.0f}] deg" if ax else "-")
                story.append(P(f"95 % credible intervals from the MCMC posterior over the "
                               f"edge-noise scale, geometry nuisances and regularisation "
                               f"(emcee; ESS {_fmt(_first(mc.get('ess')), '.0f')}, "
                               f"acceptance {_fmt(_first(mc.get('acceptance')), '.2f')}). "
                               f"K2 axis interval: {axs}.", doc.small))
            # 3-D view
            p3, note3 = F.cornea_3d(td / "cornea3d.png", topo["maps"], dpi=dpi)
            story.append(KeepTogether([P(T["cornea3d"], doc.h2),
                                       doc.image(p3, 120),
                                       P(f"Measured anterior cornea coloured by elevation "
                                         f"relative to the best-fit sphere; rendered with "
                                         f"{_esc(note3)}.", doc.small)]))

        # --- 3. optics ---------------------------------------------------------------
        if "optics" in sections:
            story.append(PageBreak())
            story.append(P(T["psf"], doc.h2))
            if is_ok(refr):
                pf = F.psf_figure(td / "psf.png", refr["psf_before"], refr["psf_after"],
                                  refr["prescription"]["text"], dpi=dpi)
                story.append(doc.image(pf, 170))
                b, a = refr["psf_before"], refr["psf_after"]
                rows = [["", "Uncorrected", f"With {refr['prescription']['text']}"],
                        ["Geometric Strehl ratio", _fmt(b["geometric_strehl"], ".3f"),
                         _fmt(a["geometric_strehl"], ".3f")],
                        ["RMS spot radius", _fmt(b["rms_spot_arcmin"], ".2f", " arcmin"),
                         _fmt(a["rms_spot_arcmin"], ".2f", " arcmin")],
                        ["50 % encircled energy radius", _fmt(b["ee50_arcmin"], ".2f",
                                                              " arcmin"),
                         _fmt(a["ee50_arcmin"], ".2f", " arcmin")],
                        ["PSF error estimate (L1)", _fmt(b["error_estimate"], ".3f"),
                         _fmt(a["error_estimate"], ".3f")]]
                story.append(doc.table(rows, [60 * mm, 45 * mm, 55 * mm]))
                story.append(P(f"Pupil {refr['pupil_mm']:g} mm (photopic), 555 nm, "
                               f"{b['rays']:,} rays. The geometric Strehl ratio is the peak "
                               f"bin of the ray histogram over the diffraction-limited PSF's "
                               f"energy in the same {b['bin_arcmin']:g} arcmin bin; a purely "
                               f"geometric PSF has no diffraction floor, so it can exceed 1 "
                               f"for a well-corrected eye.", doc.small))
                tf = refr["through_focus"]
                story.append(P(T["through_focus"], doc.h2))
                story.append(_line_plot(doc, tf["added_sphere_D"], tf["geometric_strehl"],
                                        x_label="sphere added to the prescription (D)",
                                        y_label="geometric Strehl",
                                        marks=((tf["best_added_sphere_D"], "best"),
                                               (0.0, "Rx"))))
                story.append(P(f"Geometric Strehl against extra sphere in front of the "
                               f"recommended correction; best at "
                               f"{tf['best_added_sphere_D']:+.2f} D. Depth of focus is the "
                               f"width of the peak.", doc.small))
                story.append(P(T["prescription"], doc.h2))
                ex = refr["prescription_exact"]
                rows = [["", "Sphere (D)", "Cylinder (D)", "Axis (deg)", "M (D)", "J0 (D)",
                         "J45 (D)"],
                        ["Recommended (0.25 D steps)", _fmt(refr["prescription"]["sphere_D"],
                                                            "+.2f"),
                         _fmt(refr["prescription"]["cylinder_D"], "+.2f"),
                         _fmt(refr["prescription"]["axis_deg"], ".0f"), "", "", ""],
                        ["Exact optimum", _fmt(ex["sphere_D"], "+.3f"),
                         _fmt(ex["cylinder_D"], "+.3f"), _fmt(ex["axis_deg"], ".1f"),
                         _fmt(ex["M_D"], "+.3f"), _fmt(ex["J0_D"], "+.3f"),
                         _fmt(ex["J45_D"], "+.3f")]]
                if rec.manifest is not None:
                    rows.append(["Manifest (record)", _fmt(rec.manifest[0], "+.2f"),
                                 _fmt(rec.manifest[1], "+.2f"), _fmt(rec.manifest[2], ".0f"),
                                 "", "", ""])
                story.append(doc.table(rows))
                story.append(P(f"Spectacle lens at 12 mm vertex, minus-cylinder notation: "
                               f"<b>{_esc(refr['prescription']['text'])}</b>. Strehl "
                               f"{refr['strehl_uncorrected']:.3f} uncorrected, "
                               f"{refr['strehl_rounded']:.3f} with the rounded lens, "
                               f"{refr['strehl_corrected']:.3f} with the exact optimum "
                               f"({refr['evaluations']} evaluations). An objective "
                               f"refraction: confirm subjectively before prescribing.",
                               doc.body))
            else:
                story.append(_unavailable_par(doc, "Refraction, PSF and through-focus", refr))

        # --- 4. vision ---------------------------------------------------------------
        if "vision" in sections:
            story.append(PageBreak())
            story.append(P(T["vision"], doc.h2))
            if is_ok(acu):
                rows = [["", "Predicted acuity", "logMAR", "Smallest line read"]]
                for lab in ("uncorrected", "corrected"):
                    a = acu.get(lab, {})
                    if "logmar" in a:
                        rows.append([lab, a["snellen"], _fmt(a["logmar"], "+.2f"),
                                     a["line_snellen"]])
                story.append(doc.table(rows, [40 * mm, 40 * mm, 30 * mm, 40 * mm]))
                story.append(P(f"Ideal-observer letter identification on a simulated ETDRS "
                               f"chart at the photopic pupil ({acu['pupil_mm']:g} mm).",
                               doc.small))
            else:
                story.append(_unavailable_par(doc, "Predicted acuity", acu))
            if is_ok(vis):
                im = vis["images"]
                iw = layout["figures"]["image_width_mm"]
                for kind, label in (("chart", "Snellen chart at 6 m (photopic pupil "
                                              f"{rec.pupil_photopic_mm:g} mm)"),
                                    ("night", "Night road with oncoming headlamps "
                                              f"(mesopic pupil {rec.pupil_mesopic_mm:g} mm, "
                                              f"{_esc(vis['glare'])} glare)")):
                    cells = []
                    for lab in ("uncorrected", "corrected"):
                        k = f"{kind}_{lab}"
                        if k in im:
                            pth = F.write_rgb(td / f"{k}.png", im[k])
                            cells.append([doc.image(pth, iw), P(f"{lab}", doc.small)])
                    if cells:
                        from reportlab.platypus import Table

                        t = Table([[c[0] for c in cells], [c[1] for c in cells]],
                                  hAlign="LEFT")
                        story.append(KeepTogether([P(label, doc.body), t]))
                        story.append(Spacer(1, 4))
                story.append(P("Simulated views: the HDR stimulus (cd/m2) convolved with the "
                               "patient's geometric PSF plus the CIE 146 wide-angle glare tail "
                               "for the patient's age, then tone-mapped with one exposure per "
                               "scene, so uncorrected and corrected can be compared.",
                               doc.small))
            else:
                story.append(_unavailable_par(doc, "Simulated views", vis))

        # --- 5. retina ---------------------------------------------------------------
        if "retina" in sections:
            story.append(P(T["retina"], doc.h2))
            if is_ok(ret):
                rp = F.retina_png(td / "retina.png", ret["image"])
                lens_txt = "and the recommended spectacle lens " if ret["corrected"] else ""
                story.append(doc.image(rp, 80))
                story.append(P(f"Retinal irradiance of the central {ret['fov_deg']:.1f} deg of "
                               f"a Snellen chart at 6 m, traced from the retina through the eye "
                               f"{lens_txt}"
                               f"into the scene (issue 8 tracer); cornea: {_esc(ret['note'])}.",
                               doc.small))
            else:
                story.append(_unavailable_par(doc, "Retina view", ret))

        # --- 6. methods --------------------------------------------------------------
        if "methods" in sections:
            story.append(P(T["methods"], doc.h2))
            for t in _methods_text(rec, res, quality):
                story.append(P(t, doc.small))
        return story

    return make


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
        f"{_esc(rec.eye_model)} schematic eye; axial length "
        f"{_esc(eye.get('axial_length_source', 'unknown'))}. Posterior cornea, lens and media "
        "are the model's, not the patient's.",
        "<b>Refraction.</b> Geometric PSF by ray tracing; correction search over power "
        "vectors (M, J0, J45) with nlopt (DIRECT-L, then Nelder-Mead) maximising the "
        "geometric Strehl ratio at the photopic pupil and 555 nm.",
        "<b>Vision.</b> HDR charts and night scene convolved with the PSF and the CIE 146 "
        "glare spread function (age-dependent); predicted acuity from an ideal observer.",
        "<b>Limitations.</b> Simulation, not a measurement of vision: monochromatic "
        "geometric optics (no diffraction in the PSF, no chromatic aberration unless "
        "stated), a schematic crystalline lens and posterior cornea, no accommodation, no "
        "neural factors. The prescription is an objective estimate to be refined "
        "subjectively. Synthetic sample patients are invented.",
        f"<b>Run.</b> Quality preset '{_esc(quality)}'. Each stage is cached by a content "
        "hash of its inputs, parameters and code version.",
    ]


# ----------------------------------------------------------------------- cohort report
def write_cohort_report(path, rows: list[dict], title: str = "Cohort summary") -> Path:
    """A cohort summary PDF: counts, distributions (K, Strehl, acuity, prescriptions) and a
    table of failures. ``rows`` are the ``results`` rows (de-identified ids if wanted)."""
    layout = load_layout()
    target = Path(path)
    ok = [r for r in rows if r.get("status") == "ok"]
    bad = [r for r in rows if r.get("status") != "ok"]
    cols = {
        "K2 (D)": [r.get("k2_D") for r in ok], "K1 (D)": [r.get("k1_D") for r in ok],
        "corneal cylinder (D)": [r.get("cyl_D") for r in ok],
        "Strehl uncorrected": [r.get("strehl_uncorrected") for r in ok],
        "Strehl corrected": [r.get("strehl_corrected") for r in ok],
        "acuity uncorrected (logMAR)": [r.get("acuity_uncorrected") for r in ok],
        "acuity corrected (logMAR)": [r.get("acuity_corrected") for r in ok],
        "Rx sphere (D)": [r.get("rx_sphere_D") for r in ok],
        "Rx cylinder (D)": [r.get("rx_cylinder_D") for r in ok],
    }
    with tempfile.TemporaryDirectory(prefix="vrr-cohort-") as td, \
            atomic_path(target, suffix=".pdf") as tmp:
        from reportlab.platypus import Paragraph, Spacer

        doc = _Doc(layout, f"vrr-clinic - {title}", "cohort summary")
        story = [Paragraph(title, doc.h1),
                 Paragraph(f"{len(rows)} patients: {len(ok)} succeeded, {len(bad)} failed.",
                           doc.body)]
        if ok:
            hp = F.cohort_histograms(Path(td) / "hist.png", cols)
            story += [Paragraph("Distributions", doc.h2), doc.image(hp, 178)]
            counts: dict[str, int] = {}
            for r in ok:
                counts[str(r.get("classification"))] = counts.get(
                    str(r.get("classification")), 0) + 1
            story += [Paragraph("Classification", doc.h2),
                      doc.table([["Class", "Patients"]] + [[k, str(v)] for k, v in
                                                           sorted(counts.items())])]
            t = [["Patient", "K1/K2 (D)", "Rx", "Strehl un/cor", "logMAR un/cor", "class"]]
            for r in ok:
                t.append([str(r["patient_id"])[:18],
                          f"{_fmt(r.get('k1_D'))}/{_fmt(r.get('k2_D'))}",
                          str(r.get("rx_text") or "-"),
                          f"{_fmt(r.get('strehl_uncorrected'), '.3f')}/"
                          f"{_fmt(r.get('strehl_corrected'), '.3f')}",
                          f"{_fmt(r.get('acuity_uncorrected'), '+.2f')}/"
                          f"{_fmt(r.get('acuity_corrected'), '+.2f')}",
                          str(r.get("classification") or "-")])
            story += [Spacer(1, 6), Paragraph("Patients", doc.h2), doc.table(t)]
        if bad:
            story += [Paragraph("Failed records", doc.h2),
                      doc.table([["Patient", "Error"]] + [
                          [str(r["patient_id"])[:24], Paragraph(_esc(r.get("error") or ""),
                                                                 doc.small)] for r in bad],
                          [45 * doc.mm, doc.width - 45 * doc.mm])]
        doc.build(tmp, story)
    return target
