"""The cohort summary PDF: counts, distributions, classification, the objective-vs-manifest
agreement, the patients' table and the unreliable and failed records."""

from __future__ import annotations

import tempfile
from pathlib import Path

from ...atomic_write import atomic_path
from .. import figures
from ..layout import load_layout
from ..pdf import PdfDoc, esc, fmt

__all__ = ["write_cohort_report", "HISTOGRAM_COLUMNS"]


def _agreement_section(doc: PdfDoc, rows: list[dict], figure_dir: Path) -> list:
    """Objective vs manifest refraction in power vectors: the table of mean difference and
    95 % limits of agreement, and the Bland-Altman plots (or the line saying why not)."""
    from reportlab.platypus import Paragraph

    from ..agreement import cohort_agreement

    ag = cohort_agreement(rows)
    story = [Paragraph("Objective vs manifest refraction", doc.h2)]
    if ag.get("status") != "ok":
        return story + [Paragraph(f"Agreement: <b>not available</b> - {esc(ag['reason'])} "
                                  f"({ag['n']} now).", doc.warn)]
    t = [["Component", "n", "Mean difference (D)", "SD (D)", "95 % limits of agreement (D)"]]
    for k, name in (("M_D", "M (spherical equivalent)"), ("J0_D", "J0"), ("J45_D", "J45")):
        a = ag[k]
        t.append([name, str(a["n"]), fmt(a["bias"], "+.3f"), fmt(a["sd"], ".3f"),
                  f"{fmt(a['loa_low'], '+.3f')} to {fmt(a['loa_high'], '+.3f')}"])
    bp = figures.bland_altman_figure(figure_dir / "bland_altman.png", ag)
    return story + [doc.table(t), doc.image(bp, 178),
                    Paragraph("Objective: the recommended (VSOTF) prescription's exact optimum; "
                              "difference objective minus manifest per power-vector component "
                              "(Thibos, Wheeler & Horner 1997); limits of agreement mean +- 1.96 "
                              "SD (Bland & Altman 1986).", doc.small)]


def _row_label(r: dict, deidentified: bool) -> str:
    """How the summary names a row: ``ID EYE DATE``, or the pseudonym and the eye."""
    if deidentified:
        return f"{str(r.get('patient_id') or '')[:12]} {r.get('eye') or ''}".strip()
    parts = [r.get("patient_id") or str(r.get("record_key") or "?"), r.get("eye"),
             r.get("exam_date")]
    return " ".join(str(p) for p in parts if p)


def _row_error(r: dict, deidentified: bool) -> str:
    """A failed row's message, or only its code and field when de-identified."""
    if deidentified or not r.get("error"):
        code, field = r.get("error_code") or "error", r.get("error_field")
        return f"{code}: {field}" if field else str(code)
    return str(r["error"])


#: the cohort summary's histograms: title -> results-row column
HISTOGRAM_COLUMNS = {
    "K2 (D)": "k2_D", "K1 (D)": "k1_D", "corneal cylinder (D)": "cyl_D",
    "Strehl uncorrected": "strehl_uncorrected", "Strehl corrected": "strehl_corrected",
    "acuity uncorrected (logMAR)": "acuity_uncorrected",
    "acuity corrected (logMAR)": "acuity_corrected",
    "Rx sphere (D)": "rx_sphere_D", "Rx cylinder (D)": "rx_cylinder_D",
}


def _counts_paragraph(doc: PdfDoc, rows: list[dict], ok: list[dict], unrel: list[dict],
                      bad: list[dict], deidentified: bool):
    """How many records succeeded, were unreliable or failed (and how many uncorrected
    acuities were off the chart)."""
    from reportlab.platypus import Paragraph

    n_off = sum(1 for r in ok if r.get("acuity_uncorrected_off_chart"))
    return Paragraph(f"{len(rows)} records (one per patient, eye and exam): {len(ok)} "
                     f"succeeded, {len(unrel)} unreliable, {len(bad)} failed."
                     + (f" {n_off} uncorrected acuities off the chart (worse than "
                        "20/200; not in the acuity histogram)." if n_off else "")
                     + (" De-identified: pseudonyms (HMAC-SHA256), no dates, paths or "
                        "messages." if deidentified else ""), doc.body)


def _classification_table(doc: PdfDoc, ok: list[dict]) -> list:
    """How many succeeded records fall in each class."""
    from reportlab.platypus import Paragraph

    counts: dict[str, int] = {}
    for r in ok:
        counts[str(r.get("classification"))] = counts.get(str(r.get("classification")), 0) + 1
    return [Paragraph("Classification", doc.h2),
            doc.table([["Class", "Patients"]] + [[k, str(v)] for k, v in
                                                 sorted(counts.items())])]


def _patients_table(doc: PdfDoc, ok: list[dict], deidentified: bool):
    """One line per succeeded record: K, prescription, Strehl ratios, acuities, class."""
    t = [["Record", "K1/K2 (D)", "Rx", "Strehl un/cor", "logMAR un/cor", "class"]]
    for r in ok:
        off_u = "off" if r.get("acuity_uncorrected_off_chart") else None
        off_c = "off" if r.get("acuity_corrected_off_chart") else None
        t.append([_row_label(r, deidentified)[:28],
                  f"{fmt(r.get('k1_D'))}/{fmt(r.get('k2_D'))}",
                  str(r.get("rx_text") or "-"),
                  f"{fmt(r.get('strehl_uncorrected'), '.3f')}/"
                  f"{fmt(r.get('strehl_corrected'), '.3f')}",
                  f"{off_u or fmt(r.get('acuity_uncorrected'), '+.2f')}/"
                  f"{off_c or fmt(r.get('acuity_corrected'), '+.2f')}",
                  str(r.get("classification") or "-")])
    return doc.table(t)


def _succeeded_section(doc: PdfDoc, ok: list[dict], deidentified: bool,
                       figure_dir: Path) -> list:
    """Distributions, classification, agreement and the patients' table of the succeeded
    records."""
    from reportlab.platypus import Paragraph, Spacer

    cols = {title: [r.get(col) for r in ok] for title, col in HISTOGRAM_COLUMNS.items()}
    hp = figures.cohort_histograms(figure_dir / "hist.png", cols)
    return ([Paragraph("Distributions", doc.h2), doc.image(hp, 178)]
            + _classification_table(doc, ok) + _agreement_section(doc, ok, figure_dir)
            + [Spacer(1, 6), Paragraph("Patients", doc.h2),
               _patients_table(doc, ok, deidentified)])


def _unreliable_section(doc: PdfDoc, unrel: list[dict], deidentified: bool) -> list:
    """The records whose topography was marked unreliable, with the reason (not when
    de-identified)."""
    from reportlab.platypus import Paragraph

    return [Paragraph("Unreliable measurements (no prescription, acuity or class)", doc.h2),
            doc.table([["Record", "Reason"]] + [
                [_row_label(r, deidentified)[:28], Paragraph(esc(
                    "topography marked unreliable" if deidentified else
                    (r.get("reliability_reason") or "no reason given")), doc.small)]
                for r in unrel], [50 * doc.mm, doc.width - 50 * doc.mm])]


def _failed_section(doc: PdfDoc, bad: list[dict], deidentified: bool) -> list:
    """The failed records with their errors (code and field when de-identified)."""
    from reportlab.platypus import Paragraph

    return [Paragraph("Failed records", doc.h2),
            doc.table([["Record", "Error"]] + [
                [_row_label(r, deidentified)[:28],
                 Paragraph(esc(_row_error(r, deidentified)), doc.small)]
                for r in bad], [50 * doc.mm, doc.width - 50 * doc.mm])]


def write_cohort_report(path, rows: list[dict], title: str = "Cohort summary",
                        deidentified: bool = False) -> Path:
    """A cohort summary PDF: counts, distributions (K, Strehl, acuity, prescriptions) and a
    table of failures. ``rows`` are the ``results`` rows (de-identified ones with
    ``deidentified``: pseudonyms, errors as code and field, no reliability text)."""
    layout = load_layout()
    target = Path(path)
    ok = [r for r in rows if r.get("status") == "ok"]
    unrel = [r for r in rows if r.get("status") == "unreliable"]
    bad = [r for r in rows if r.get("status") not in ("ok", "unreliable")]
    with tempfile.TemporaryDirectory(prefix="vrr-cohort-") as td, \
            atomic_path(target, suffix=".pdf") as tmp:
        from reportlab.platypus import Paragraph

        doc = PdfDoc(layout, f"vrr-clinic - {title}", "cohort summary")
        story = [Paragraph(title, doc.h1),
                 _counts_paragraph(doc, rows, ok, unrel, bad, deidentified)]
        if ok:
            story += _succeeded_section(doc, ok, deidentified, Path(td))
        if unrel:
            story += _unreliable_section(doc, unrel, deidentified)
        if bad:
            story += _failed_section(doc, bad, deidentified)
        doc.build(tmp, story)
    return target
