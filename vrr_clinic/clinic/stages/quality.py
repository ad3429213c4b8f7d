"""The quality presets (``--quality``): every stage's knob per preset, which knobs each
stage reads and which packages' code each stage runs (both go into its cache key)."""

from __future__ import annotations

from ...errors import UserError

__all__ = ["QUALITY", "STAGE_MODULES", "STAGE_KNOBS", "quality_knobs"]

#: Every stage's quality knob, per preset.
QUALITY: dict[str, dict] = {
    "draft": {
        "topo_knots_mm": (1.2, 0.6), "topo_meridians": 128, "map_step_mm": 0.1,
        "uncertainty_seconds": 3.0, "uncertainty_quality": "fast",
        "uncertainty_draws": 150,
        "refract_stages": ((1024, 4.0), (4096, 2.0), (16384, 1.0)),
        "refract_global_evals": 60, "refract_local_evals": 40, "refract_report_rays": 50_000,
        "tf_step_D": 0.1, "psf_rays": 50_000, "wave_samples": 48,
        "acuity_trials": 1000, "vision_optics": "wave", "chart_arcmin_per_px": 0.5,
        "night_size_px": (640, 320), "night_fov_deg": 40.0,
        "retina_size_px": 96, "retina_spp": 4, "fig_dpi": 150,
    },
    "standard": {
        "topo_knots_mm": (1.2, 0.6, 0.4), "topo_meridians": 256, "map_step_mm": 0.05,
        "uncertainty_seconds": 20.0, "uncertainty_quality": "standard",
        "uncertainty_draws": None,
        "refract_stages": ((2048, 4.0), (8192, 2.0), (32768, 1.0)),
        "refract_global_evals": 150, "refract_local_evals": 80, "refract_report_rays": 200_000,
        "tf_step_D": 0.05, "psf_rays": 200_000, "wave_samples": 64,
        "acuity_trials": 2000, "vision_optics": "wave", "chart_arcmin_per_px": 0.25,
        "night_size_px": (1280, 640), "night_fov_deg": 40.0,
        "retina_size_px": 192, "retina_spp": 16, "fig_dpi": 300,
    },
    "high": {
        "topo_knots_mm": (1.2, 0.6, 0.4, 0.3), "topo_meridians": 360, "map_step_mm": 0.04,
        "uncertainty_seconds": 60.0, "uncertainty_quality": "high",
        "uncertainty_draws": None,
        "refract_stages": ((4096, 4.0), (16384, 2.0), (65536, 1.0)),
        "refract_global_evals": 250, "refract_local_evals": 120,
        "refract_report_rays": 1_000_000,
        "tf_step_D": 0.05, "psf_rays": 1_000_000, "wave_samples": 128,
        "acuity_trials": 4000, "vision_optics": "wave", "chart_arcmin_per_px": 0.2,
        "night_size_px": (2048, 1024), "night_fov_deg": 40.0,
        "retina_size_px": 320, "retina_spp": 32, "fig_dpi": 300,
    },
}


#: Packages whose source code each stage runs (their hash goes into the cache key).
STAGE_MODULES: dict[str, tuple[str, ...]] = {
    "topography": ("vrr_clinic.topography", "vrr_clinic.optics"),
    "eye": ("vrr_clinic.optics",),
    "refraction": ("vrr_clinic.optics",),
    "acuity": ("vrr_clinic.optics", "vrr_clinic.vision"),
    "vision": ("vrr_clinic.optics", "vrr_clinic.vision"),
    "retina": ("vrr_clinic.optics", "vrr_clinic.render"),
}


#: Which knobs each stage reads (so a change in one knob re-runs only its stage).
STAGE_KNOBS: dict[str, tuple[str, ...]] = {
    "topography": ("topo_knots_mm", "topo_meridians", "map_step_mm", "uncertainty_seconds",
                   "uncertainty_quality", "uncertainty_draws"),
    "eye": (),
    "refraction": ("refract_stages", "refract_global_evals", "refract_local_evals",
                   "refract_report_rays", "tf_step_D", "psf_rays", "wave_samples",
                   "vision_optics"),
    "acuity": ("wave_samples", "acuity_trials"),
    "vision": ("psf_rays", "chart_arcmin_per_px", "night_size_px", "night_fov_deg",
               "vision_optics", "wave_samples"),
    "retina": ("retina_size_px", "retina_spp"),
}


def quality_knobs(quality: str) -> dict:
    """A copy of the ``QUALITY`` settings dict for ``quality``; UserError if unknown."""
    if quality not in QUALITY:
        raise UserError(f"--quality must be one of {', '.join(QUALITY)}, got {quality!r}")
    return dict(QUALITY[quality])
