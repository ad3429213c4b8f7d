"""The topography stage's runner: the topography package's own pipeline with the preset's
options, reduced to what the clinic keeps (summary, surface, map arrays, intervals)."""

from __future__ import annotations

import math
import time

import numpy as np

from .results import unavailable

__all__ = ["stage_topography", "topography_options", "measured_radius_mm"]


def _maps_arrays(surface, step_mm: float, maps=None) -> dict:
    """The report's map arrays (float32, NaN outside the measured zone) from ``maps`` (a
    :class:`~vrr_clinic.topography.analysis.maps.TopoMaps`), computed here when None."""
    from ...topography.reconstruct.normals_fit import inside_zone

    if maps is None:
        from ...topography.analysis.maps import compute_maps

        maps = compute_maps(surface, half_width_mm=5.0, step_mm=step_mm)
    m = maps
    x_grid, y_grid = np.meshgrid(m.x_mm, m.y_mm)
    inside = inside_zone(surface, x_grid, y_grid)
    out = {"x_mm": m.x_mm, "y_mm": m.y_mm, "bfs_radius_mm": float(m.bfs_radius_mm),
           "bfs_zone_mm": float(m.bfs_zone_mm)}
    for k in ("sag_mm", "axial_D", "tangential_D", "refractive_D", "elevation_um"):
        a = np.array(getattr(m, k), dtype=np.float32)
        a[~inside] = np.nan
        out[k] = a
    return out


def topography_options(knobs: dict):
    """The topography stage's :class:`~vrr_clinic.topography.pipeline.AnalysisOptions` for a
    quality preset's knobs (:data:`QUALITY`): knot spacings, meridians, the uncertainty
    (always asked for; its quality, time budget and draws) and the map grid."""
    from ...topography.pipeline import AnalysisOptions

    return AnalysisOptions(knots_mm=tuple(knobs["topo_knots_mm"]),
                           n_meridians=int(knobs["topo_meridians"]), uncertainty=True,
                           uncertainty_quality=knobs["uncertainty_quality"], uncertainty_seed=0,
                           uncertainty_seconds=float(knobs["uncertainty_seconds"]),
                           uncertainty_draws=knobs.get("uncertainty_draws"),
                           maps_step_mm=float(knobs["map_step_mm"]))


#: uncertainty keys the clinic keeps (its report and JSON)
_UNCERTAINTY_KEYS = ("simk_ci95", "simk_sd", "simk_ci95_image", "simk_sd_image",
                     "repeatability", "simk_median", "p_keratoconus", "p_suspect",
                     "p_normal", "axis_suppressed", "indices_ci95", "apex_radius_mm",
                     "asphericity_Q")


#: summary keys the clinic keeps
_SUMMARY_KEYS = ("simk", "simk_5mm", "simk_7mm", "apex_radius_mm", "asphericity_Q", "indices",
                 "classification", "fit_rms_um", "rings_detected", "points", "method",
                 "unmeasured", "reliable", "reliability_reason", "classification_reason",
                 "index_notes", "paci", "cone_apex", "simk_ci95", "simk_ci95_image",
                 "intervals_reason", "classification_detail", "exam_geometry",
                 "working_distance_mm", "credit")


def stage_topography(topo_kind: str, topo_file: str, topo_format: str, device: str,
                     knobs: dict) -> dict:
    """Placido image (or export) -> surface, Sim-K, indices, classification, maps and the
    95 % intervals, by the topography stage's own pipeline
    (:func:`~vrr_clinic.topography.pipeline.analyze_image` / ``analyze_export``) with the
    options of the quality preset (:func:`topography_options`)."""
    from ...topography.pipeline import analyze_export, analyze_image

    t0 = time.perf_counter()
    opts = topography_options(knobs)
    if topo_kind == "export":
        r = analyze_export(topo_file, format=topo_format, options=opts)
    else:
        r = analyze_image(topo_file, device, options=opts)
    if r.uncertainty is None:
        unc = unavailable(r.steps["uncertainty"].message)
    else:
        u = r.uncertainty
        unc = {k: u[k] for k in _UNCERTAINTY_KEYS if k in u}
        unc["mcmc"] = {k: u["mcmc"][k] for k in ("ess", "tau", "acceptance", "seconds")
                       if k in u.get("mcmc", {})}
        unc["status"] = "ok"
    out = r.to_json()
    summ = {k: out[k] for k in _SUMMARY_KEYS if k in out}
    maps = _maps_arrays(r.surface, opts.maps_step_mm, r.maps)
    return {"status": "ok", "summary": summ, "surface": r.surface, "maps": maps,
            "uncertainty": unc, "seconds": time.perf_counter() - t0}


def measured_radius_mm(surface) -> float:
    """Radius (mm) of the largest disc about the apex inside the measured zone of a
    topography surface: the smallest radius of the zone over all azimuths (0 where a wedge
    is missing). A surface without a recorded zone counts as measured out to its domain (an
    optics surface: infinite)."""
    meta = getattr(surface, "meta", None) or {}
    if "zone_radius_mm" in meta:
        rz = np.asarray(meta["zone_radius_mm"], dtype=float)
        return float(np.nanmin(rz)) if rz.size and np.isfinite(rz).any() else 0.0
    r = getattr(surface, "domain_radius_mm", None)
    return math.inf if r is None else float(r)
