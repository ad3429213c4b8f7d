"""The clinician's PDF report and the cohort summary (reportlab; imported only inside the
functions).

Sections follow ``reports/layout.toml`` ``[titles]``; each is one function of a
:class:`~.context._Report` context (the record, the stage results, the document, a scratch
folder for figures) returning its flowables, in a module per part of the report:
``first_page`` (the summary a clinician reads first), ``topography_pages``, ``optics_pages``,
``vision_pages``, ``retina_page`` and ``methods`` (methods, limitations and the stage table);
``patient`` assembles them in page order, ``cohort`` writes the cohort summary. A stage that
failed, was skipped or does not apply shows one row saying so and why
(:func:`~.status._status_row`); no section silently disappears. Curves and tables are vector
(reportlab graphics); maps, PSFs and simulated views are PNG images at the layout's print
resolution. The PDF is written to a temporary file and renamed only when complete
(:func:`vrr_clinic.atomic_write.atomic_path`), so a failed run never leaves a broken report.

Health data: the report carries the record's identifier, age, sex, eye and exam date (what
a clinician needs to file it) and nothing else about the person; no folder paths.
"""

from __future__ import annotations

from .cohort import write_cohort_report
from .patient import SECTIONS as SECTIONS
from .patient import write_patient_report
from .text import man_text as man_text

__all__ = ["write_patient_report", "write_cohort_report"]
