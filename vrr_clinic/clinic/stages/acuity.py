"""The acuity stage's runner: the calibrated observer's predicted letter acuity,
uncorrected and with the prescription."""

from __future__ import annotations

import math
import time

from .results import unavailable

__all__ = ["stage_acuity", "OBSERVER_AGE_YEARS"]

#: the observer's age range (years); a record's age outside it is clamped, and said so
OBSERVER_AGE_YEARS = (5.0, 100.0)


def stage_acuity(eye, rx, pupil_mm: float, age_years: float, knobs: dict) -> dict:
    """Predicted letter acuity, uncorrected and with ``rx`` (only uncorrected when there is
    no prescription), by the calibrated observer
    (:func:`~vrr_clinic.vision.observer.observer_acuity`) on the polychromatic wave PSF of
    the eye at the record's photopic pupil, with the age's intraocular scatter veil. The
    chart is at optical infinity, where the refraction was made (the model eye does not
    accommodate; a 6 m chart's 0.17 D is within any patient's accommodation). Each result:
    ``logmar``, ``snellen``, ``off_chart`` (beyond the chart's top line: "worse than
    20/200", never an extrapolated 20/x)."""
    from ...optics.correction import Correction
    from ...vision.observer import observer_acuity

    t0 = time.perf_counter()
    lo, hi = OBSERVER_AGE_YEARS
    age = float(min(max(float(age_years), lo), hi))
    out = {"status": "ok", "pupil_mm": float(pupil_mm), "pupil_source": "record (photopic)",
           "age_years": age, "model": "calibrated observer on the polychromatic wave PSF",
           "chart_distance": "optical infinity"}
    if age != float(age_years):
        out["age_note"] = f"age {age_years:g} outside the observer's {lo:g}-{hi:g} years: " \
                          f"{age:g} used"
    for label, corr in (("uncorrected", None), ("corrected", rx)):
        if label == "corrected" and corr is None:
            out[label] = unavailable("no prescription (the refraction stage did not run)")
            continue
        a = observer_acuity(eye, pupil_mm=float(pupil_mm), age_years=age,
                            correction=None if corr is None else Correction(corr),
                            distance_m=math.inf, polychromatic=True,
                            samples=int(knobs["wave_samples"]),
                            trials=int(knobs["acuity_trials"]))
        out[label] = {"logmar": float(a["logmar"]), "snellen": a["snellen"],
                      "off_chart": bool(a["off_chart"]), "strehl": float(a["strehl"]),
                      "scatter_fraction": float(a["scatter_fraction"]),
                      "rx": None if corr is None else str(corr)}
    out["seconds"] = time.perf_counter() - t0
    return out
