"""The patient report: the first page, then the requested sections in page order, written
atomically."""

from __future__ import annotations

import tempfile
from pathlib import Path

from ...atomic_write import atomic_path
from ..layout import load_layout
from ..pdf import PdfDoc
from .context import _Report
from .first_page import _summary_section
from .methods import _methods_section
from .optics_pages import _optics_section
from .retina_page import _retina_section
from .topography_pages import _topography_section
from .vision_pages import _vision_section

__all__ = ["write_patient_report", "SECTIONS"]


def write_patient_report(path, rec, res: dict, stages: dict, quality: str, sections,
                         knobs: dict) -> Path:
    """Write the report for one patient atomically; returns the path."""
    layout = load_layout()
    dpi = int(min(layout["figures"]["dpi"], knobs.get("fig_dpi", 300)))
    target = Path(path)
    with tempfile.TemporaryDirectory(prefix="vrr-report-") as td, \
            atomic_path(target, suffix=".pdf") as tmp:
        doc = PdfDoc(layout, f"vrr-clinic report - patient {rec.patient_id}, {rec.eye}",
                     f"patient {rec.patient_id}")
        report = _Report(doc, layout, rec, res, stages, quality, Path(td), dpi)
        story = _summary_section(report)
        for name in ("topography", "optics", "vision", "retina", "methods"):
            if name in sections:
                story += SECTIONS[name](report)
        doc.build(tmp, story)
    return target


#: the report's optional sections, in page order (the summary always comes first)
SECTIONS = {"topography": _topography_section, "optics": _optics_section,
            "vision": _vision_section, "retina": _retina_section,
            "methods": _methods_section}
