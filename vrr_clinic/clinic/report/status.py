"""The visible rows that stand where a result is not there: a stage that failed, was skipped
or does not apply, an unreliable topography, and the exam image's credit."""

from __future__ import annotations

from ..pdf import esc
from .context import _Report


def _status_row(report: _Report, what: str, res: dict | None):
    """The one row a report shows for a result that is not there: ``failed`` with the
    stage's error, ``skipped`` or ``not available`` with the reason."""
    if res is None:
        state, why = "not available", "not computed for this report"
    elif res.get("status") == "failed":
        state, why = "failed", res.get("error") or "no message"
    elif res.get("status") == "skipped":
        state, why = "skipped", res.get("reason") or "no reason given"
    else:
        state, why = "not available", res.get("reason") or res.get("status", "no reason given")
    return report.par(f"{what}: <b>{state}</b> - {esc(why)}", report.doc.warn)


def _unreliable_row(report: _Report) -> list:
    """The visible row of an unreliable topography: why, and what was therefore not
    computed."""
    if not report.unreliable:
        return []
    return [report.par(f"Topography: <b>unreliable</b> - {esc(report.unreliable)}. No "
                       "prescription, predicted acuity or classification is computed from "
                       "this measurement; repeat the exam.", report.doc.warn)]


def _credit_row(report: _Report) -> list:
    """The exam image's credit (a CC BY licence requires it wherever the image is used)."""
    credit = report.summary.get("credit") or getattr(report.rec, "topo_credit", "")
    return [report.par("Exam image: " + esc(credit), report.doc.small)] if credit else []
