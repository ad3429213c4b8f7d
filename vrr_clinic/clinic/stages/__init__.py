"""Thin adapters from the clinic pipeline to the other stages' public APIs, one module per
stage runner: ``topography``, ``eye``, ``refraction`` (with its JSON summary in
``refraction_summary``), ``acuity``, ``vision`` and ``retina``; the result records every
runner returns (``ok``, ``failed``, ``unavailable``) are in ``results`` and the quality
presets with each stage's knobs and code in ``quality``.

Every ``stage_*`` function is pure: plain inputs (a record's fields, upstream results,
quality knobs) in, a dict out; no files are written and nothing global changes. The
pipeline (:mod:`..pipeline`) caches their results by a content hash (this package's source
is part of every stage's code version). A stage that cannot compute its result raises (a
:class:`~vrr_clinic.errors.UserError` for an expected condition such as a diverging
reconstruction, any other exception for a bug); the pipeline records it as a failed stage
with its message. A part of a result that does not apply to the record (intervals for a
topographer export, a corrected acuity without a prescription) is
``{"status": "unavailable", "reason": ...}``; no numbers are ever invented for it.

Quality presets (``--quality``) set every stage's knob at once (:data:`QUALITY`).
"""

from __future__ import annotations

from .acuity import OBSERVER_AGE_YEARS as OBSERVER_AGE_YEARS
from .acuity import stage_acuity
from .eye import estimate_axial_length as estimate_axial_length
from .eye import stage_eye
from .quality import QUALITY, STAGE_MODULES, quality_knobs
from .quality import STAGE_KNOBS as STAGE_KNOBS
from .refraction import DOF_CRITERION as DOF_CRITERION
from .refraction import MTF_REPORT_CPD as MTF_REPORT_CPD
from .refraction import TF_RANGE_D as TF_RANGE_D
from .refraction import stage_refraction
from .refraction_summary import refraction_summary
from .results import WAVELENGTH_NM as WAVELENGTH_NM
from .results import error_text, failed, unavailable
from .results import finite_or_none as finite_or_none
from .results import is_ok as is_ok
from .retina import stage_retina
from .topography import _maps_arrays as _maps_arrays
from .topography import measured_radius_mm, stage_topography, topography_options
from .vision import psfs_from_refraction as psfs_from_refraction
from .vision import stage_vision

__all__ = ["QUALITY", "STAGE_MODULES", "stage_topography", "topography_options", "stage_eye",
           "stage_refraction", "refraction_summary", "stage_acuity", "stage_vision",
           "stage_retina", "unavailable", "measured_radius_mm", "failed", "error_text",
           "quality_knobs"]
