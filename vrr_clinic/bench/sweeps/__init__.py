"""One runner per stage: a sweep of the stage's quality knob, timed, with the error against an
independent reference, and the stage's peer measured side by side in the same run.

Every runner returns a *section* dict (see :func:`section`): ``points`` (one per knob value:
``label``, ``knob``, ``series``, ``seconds`` = median wall time of the repeats, ``error``,
``default``), ``peer`` (``available``, ``name``, ``note``, and when measured ``seconds``,
``error``, ``ours_seconds``, ``ratio``) and text naming the knob, the error and its
reference. The runners call the stages' public (benchmark) functions.

One module per subject: :mod:`.common` (the section and point records, the timing helper),
:mod:`.optics` (trace kernel, PSF, wave PSF, correction searches), :mod:`.topography` (ring
detection, the real photograph and its variants, reconstruction, uncertainty), :mod:`.vision`
(convolution, acuity), :mod:`.render` (the retina ray tracer) and :mod:`.clinic` (the patient
report, start-up); :data:`STAGES` maps each key of ``vrr bench all`` to its runner.
"""

from __future__ import annotations

from collections.abc import Callable

from .clinic import STARTUP_CASES as STARTUP_CASES
from .clinic import stage_patient
from .clinic import stage_startup as stage_startup
from .common import no_peer, point, section, timed
from .optics import PSF_DEFAULT_RAYS as PSF_DEFAULT_RAYS
from .optics import TRACE_DEFAULT_RAYS as TRACE_DEFAULT_RAYS
from .optics import (
    stage_psf,
    stage_refract,
    stage_trace,
    stage_wave,
    stage_wave_search,
)
from .render import stage_render
from .topography import stage_distance as stage_distance
from .topography import (
    stage_photo,
    stage_reconstruct,
    stage_rings,
    stage_uncertainty,
)
from .topography import stage_robustness as stage_robustness
from .vision import stage_acuity, stage_convolve

__all__ = ["STAGES", "point", "section", "timed", "no_peer", "stage_trace", "stage_psf",
           "stage_refract", "stage_rings", "stage_photo", "stage_reconstruct",
           "stage_uncertainty", "stage_convolve", "stage_render", "stage_patient", "stage_wave",
           "stage_wave_search",
           "stage_acuity"]

#: report order: key -> the stage's runner
STAGES: dict[str, Callable] = {
    "trace": stage_trace,
    "psf": stage_psf,
    "wave": stage_wave,
    "wave_search": stage_wave_search,
    "acuity": stage_acuity,
    "refract": stage_refract,
    "rings": stage_rings,
    "photo": stage_photo,
    "robustness": stage_robustness,
    "distance": stage_distance,
    "reconstruct": stage_reconstruct,
    "uncertainty": stage_uncertainty,
    "convolve": stage_convolve,
    "render": stage_render,
    "patient": stage_patient,
    "startup": stage_startup,
}
