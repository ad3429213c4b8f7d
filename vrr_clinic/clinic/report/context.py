"""The context every section of a patient report reads: the record, the stage results, the
document, the layout and a scratch folder for figures."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..pdf import PdfDoc


@dataclass
class _Report:
    """What every section of a patient report reads."""

    doc: PdfDoc
    layout: dict
    rec: object            # the PatientRecord
    res: dict              # stage name -> stage result
    stages: dict           # stage name -> {"status", "seconds", "cached", "reason"|"error"}
    quality: str
    figure_dir: Path       # scratch folder for the PNG figures
    dpi: int

    def par(self, text: str, style=None):
        """A paragraph in ``style`` (default: body text)."""
        from reportlab.platypus import Paragraph

        return Paragraph(text, style or self.doc.body)

    def title(self, key: str):
        """The section heading ``[titles] key`` of the layout."""
        return self.par(self.layout["titles"][key], self.doc.h2)

    @property
    def topo(self) -> dict:
        return self.res.get("topography") or {}

    @property
    def summary(self) -> dict:
        return self.topo.get("summary", {})

    @property
    def unreliable(self) -> str | None:
        """The topography's reason when it is marked unreliable, else None."""
        if self.summary.get("reliable") is False:
            return self.summary.get("reliability_reason") or "no reason given"
        return None
