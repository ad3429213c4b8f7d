"""Sizes of every sweep for the three report modes: ``tiny`` (tests), ``quick``, ``full``."""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Budget:
    """How much each section measures. ``repeats``: timed runs per point (median quoted)."""

    name: str
    repeats: int
    # trace kernel: rays per point, reference rays, optiland peer (rays, rounds, repeats)
    trace_rays: tuple[int, ...]
    trace_ref_rays: int
    peer_rays: int
    peer_rounds: int
    peer_repeat: int
    # PSF
    psf_rays: tuple[int, ...]
    psf_ref_rays: int
    # correction search (repeats per case)
    refract_repeats: int
    # ring detection: image size, surfaces, (meridians, radial step px) points
    rings_size: int
    rings_surfaces: tuple[str, ...]
    rings_points: tuple[tuple[int, float], ...]
    # reconstruction: surfaces (keys of bench.topography.reconstruction.SURFACES), timed repeats
    recon_surfaces: tuple[str, ...]
    recon_repeat: int
    # uncertainty: quality presets per point, reference chain (walkers, steps, draws)
    unc_presets: tuple[str, ...]
    unc_ref: tuple[int, int, int]
    unc_seeds: int
    # uncertainty: synthetic re-exams for the exam-to-exam coverage (0 = skip)
    unc_reexams: int
    # convolution: width, height, PSF size, repeats
    conv_size: tuple[int, int, int]
    conv_repeats: int
    # ray tracer (render): image size, reference spp, spp points
    render_size: int
    render_ref_spp: int
    render_spps: tuple[int, ...]
    # full patient report: presets
    patient_qualities: tuple[str, ...]
    # skip rules
    glare_arcmin_per_px: float
    skip_render_size: int
    skip_render_spp: int
    skip_ref_spp: int
    bvh_big_spheres: int
    skip_repeats: int
    extra: dict = field(default_factory=dict)
    # real photograph (SmartKC sample patient): image variants compared with the original
    photo_variants: tuple[str, ...] = ("zoom 0.8", "zoom 1.6", "rotate 90", "gamma 1.6",
                                       "blur 1 px", "jpeg 40")
    # robustness table: variants of both sample patients' real photographs (None = all)
    robust_variants: tuple[str, ...] | None = ("zoom 0.8", "zoom 1.25", "zoom 1.6",
                                               "rescale 1.6", "crop off-centre", "gamma 1.6",
                                               "blur 2 px", "jpeg 40")
    # synthetic exams at working distances off the nominal: eye shifts (mm), image width (px)
    distance_shifts_mm: tuple[float, ...] = (-10.0, 0.0, 10.0)
    distance_size_px: int = 1500


QUICK = Budget(
    name="quick", repeats=3,
    trace_rays=(10_000, 100_000, 1_000_000), trace_ref_rays=4_000_000,
    peer_rays=1_000_000, peer_rounds=2, peer_repeat=3,
    psf_rays=(10_000, 50_000, 200_000, 1_000_000), psf_ref_rays=4_000_000,
    refract_repeats=1,
    rings_size=1024, rings_surfaces=("normal", "keratoconus"),
    rings_points=((128, 1.0), (256, 0.5), (256, 0.25)),
    recon_surfaces=("toric30", "keratoconus", "post_lasik"), recon_repeat=1,
    unc_presets=("fast", "standard"), unc_ref=(32, 8000, 3000), unc_seeds=2,
    unc_reexams=10,
    conv_size=(2048, 1024, 256), conv_repeats=3,  # the convolution's target size
    render_size=64, render_ref_spp=256, render_spps=(1, 4, 16, 64),
    patient_qualities=("draft", "standard"),
    glare_arcmin_per_px=0.5, skip_render_size=64, skip_render_spp=16, skip_ref_spp=256,
    bvh_big_spheres=256, skip_repeats=5,
)

FULL = Budget(
    name="full", repeats=5,
    trace_rays=(1_000, 10_000, 100_000, 1_000_000, 4_000_000), trace_ref_rays=16_000_000,
    peer_rays=1_000_000, peer_rounds=5, peer_repeat=5,
    psf_rays=(10_000, 50_000, 200_000, 1_000_000, 4_000_000), psf_ref_rays=16_000_000,
    refract_repeats=3,
    rings_size=1024, rings_surfaces=("normal", "toric", "keratoconus", "post_lasik"),
    rings_points=((128, 1.0), (256, 0.5), (256, 0.25), (512, 0.25)),
    recon_surfaces=("sphere", "conic", "toric30", "toric105_4D", "keratoconus", "post_lasik",
                    "zernike"), recon_repeat=3,
    unc_presets=("fast", "standard", "high"), unc_ref=(48, 20000, 5000), unc_seeds=3,
    unc_reexams=40,
    conv_size=(2048, 1024, 256), conv_repeats=5,
    render_size=128, render_ref_spp=1024, render_spps=(1, 4, 16, 64, 256),
    patient_qualities=("draft", "standard", "high"),
    glare_arcmin_per_px=0.25, skip_render_size=128, skip_render_spp=16, skip_ref_spp=1024,
    bvh_big_spheres=512, skip_repeats=7,
    photo_variants=("zoom 0.6", "zoom 0.8", "zoom 1.25", "zoom 1.6", "zoom 2.0", "rotate 90",
                    "rotate +10", "rotate -10", "crop off-centre", "gamma 0.6", "gamma 1.6",
                    "blur 1 px", "blur 2 px", "blur 3 px", "jpeg 40", "noise 6"),
    robust_variants=None,
    distance_shifts_mm=(-10.0, -5.0, 0.0, 5.0, 10.0),
)

#: seconds, not minutes: for the test of the report machinery
TINY = Budget(
    name="tiny", repeats=1,
    trace_rays=(1_000, 10_000), trace_ref_rays=100_000,
    peer_rays=10_000, peer_rounds=1, peer_repeat=1,
    psf_rays=(2_000, 10_000), psf_ref_rays=50_000,
    refract_repeats=1,
    rings_size=512, rings_surfaces=("normal",), rings_points=((128, 1.0), (256, 0.5)),
    recon_surfaces=("toric30",), recon_repeat=1,
    unc_presets=("fast",), unc_ref=(16, 1500, 400), unc_seeds=1,
    unc_reexams=0,
    conv_size=(192, 96, 33), conv_repeats=1,
    render_size=24, render_ref_spp=32, render_spps=(1, 4),
    patient_qualities=("draft",),
    glare_arcmin_per_px=3.0, skip_render_size=24, skip_render_spp=4, skip_ref_spp=32,
    bvh_big_spheres=64, skip_repeats=1,
    photo_variants=("rotate 90",),
    robust_variants=("rotate 90",),
    distance_shifts_mm=(5.0,),
)

BUDGETS = {"tiny": TINY, "quick": QUICK, "full": FULL}


def get_budget(name: str, **overrides) -> Budget:
    """The named budget (``tiny``, ``quick`` or ``full``), with fields overridden."""
    from vrr_clinic.errors import UserError

    if name not in BUDGETS:
        raise UserError(f"unknown benchmark budget {name!r}; use {', '.join(BUDGETS)}")
    return replace(BUDGETS[name], **overrides) if overrides else BUDGETS[name]
