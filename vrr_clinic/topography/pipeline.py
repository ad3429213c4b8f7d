"""The topography stage's analysis sequence, in one place.

:func:`analyze_image`: a Placido image -> ring edges (:mod:`.rings`) -> the exam's geometry
(magnification from the target's aperture, keratoscopic axis, the eye's distance from the
mires' parallax: :mod:`.reconstruct.exam`) -> corneal surface (:mod:`.reconstruct`) ->
Sim-K, indices and classification (:mod:`.analysis`) -> optionally the posterior
uncertainty (:mod:`.uncertainty`) and the gridded maps. :func:`measure_rings` is its first
half (what ``vrr topo rings`` reports).
:func:`analyze_export`: a topographer export -> the surface fitted to its heights -> the same
tail. Both return a :class:`TopographyResult`; ``vrr topo analyze`` / ``vrr topo import``
print its :meth:`~TopographyResult.to_json`, the clinic's topography stage keeps its parts.
Every knob is one :class:`AnalysisOptions` (the CLI fills it from its flags, the clinic from
its quality preset).

Failures of the steps the result needs (too few ring edges, a reconstruction that diverges,
an unreadable export) raise :class:`~vrr_clinic.errors.UserError` with one line; optional
steps not asked for, or not possible for the input, are ``skipped`` with the reason.

Every result passes the plausibility gates (:mod:`.analysis.plausibility`): a topography
that is nonsense outright is refused (one UserError line), one outside physiological or
device limits is returned with ``reliable = False`` and no classification.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vrr_clinic.errors import UserError

if TYPE_CHECKING:
    from .analysis.cso import CSOExam
    from .analysis.maps import TopoMaps
    from .device import Device
    from .reconstruct.exam import ExamGeometry
    from .reconstruct.normals_fit import EdgeData, Reconstruction
    from .rings.aperture import ApertureCircle
    from .rings.detection import RingDetection

__all__ = ["AnalysisOptions", "StepStatus", "TopographyResult", "RingMeasurement",
           "analyze_image", "analyze_export", "measure_rings", "METHODS", "BASES",
           "EXPORT_FORMATS", "GEOMETRY_MODES"]

#: reconstruction methods: the B-spline fit of normals, or the arc-step baseline
METHODS = ("spline", "arcstep")
#: base surfaces the spline is regularised against
BASES = ("auto", "toric", "biconic", "conic")
#: topographer export formats :func:`analyze_export` reads
EXPORT_FORMATS = ("cso",)
#: fewer detected ring-edge points than this: not a usable Placido image
MIN_EDGE_POINTS = 50
#: how the exam's geometry is found: "auto" (aperture and parallax where the device allows)
#: or "nominal" (the device file's values, scaled to the image)
GEOMETRY_MODES = ("auto", "nominal")


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of one topography analysis (the defaults are ``vrr topo analyze``'s).

    ``knots_mm``: B-spline knot spacings coarse -> fine (the reconstruction's quality knob);
    ``method``: ``spline`` | ``arcstep``; ``n_meridians``: ring-detection meridians;
    ``z_apex_mm``: measured axial offset of the corneal vertex from the working plane (+ into
    the eye); ``base``: ``auto`` | ``toric`` | ``biconic`` | ``conic``.
    ``uncertainty``: also the emcee posterior (spline method, Placido images only), with its
    ``uncertainty_quality`` (fast | standard | high), ``uncertainty_seed``,
    ``uncertainty_seconds`` (time budget, None = none) and ``uncertainty_draws`` (None = the
    preset's). ``maps_step_mm``: grid step of the maps (None = no maps) over
    +-``maps_half_width_mm``. ``export_knot_mm``: knot spacing of the height fit of an
    export. ``export_interval_draws``: re-exams drawn for an export's exam-to-exam Sim-K
    interval (0 = none). ``geometry``: the exam geometry, ``auto`` (magnification from the
    device's aperture when it is in the frame, the eye's distance from the mires' parallax) or
    ``nominal`` (the device file's values); ``eye_shift_mm``: a known eye position (mm
    further than the device's nominal working distance; skips the parallax fit).
    """
    knots_mm: tuple[float, ...] = (1.2, 0.5)
    method: str = "spline"
    n_meridians: int = 256
    z_apex_mm: float = 0.0
    base: str = "auto"
    uncertainty: bool = False
    uncertainty_quality: str = "standard"
    uncertainty_seed: int = 0
    uncertainty_seconds: float | None = None
    uncertainty_draws: int | None = None
    maps_step_mm: float | None = None
    maps_half_width_mm: float = 5.0
    export_knot_mm: float = 0.6
    export_interval_draws: int = 500
    geometry: str = "auto"
    eye_shift_mm: float | None = None

    def __post_init__(self) -> None:
        if self.knots_mm is not None:  # the arc-step method takes no knots
            object.__setattr__(self, "knots_mm", tuple(float(h) for h in self.knots_mm))
        if self.method not in METHODS:
            raise UserError(f"method must be {' or '.join(METHODS)}, got {self.method!r}")
        if self.base not in BASES:
            raise UserError(f"base must be one of {', '.join(BASES)}, got {self.base!r}")
        if self.n_meridians < 8:
            raise UserError(f"n_meridians must be >= 8, got {self.n_meridians}")
        if self.uncertainty:
            if self.method != "spline":
                raise UserError("the uncertainty needs the spline method")
            from .uncertainty.posterior import QUALITY

            if self.uncertainty_quality not in QUALITY:
                raise UserError(f"unknown uncertainty quality {self.uncertainty_quality!r}; "
                                f"use {', '.join(QUALITY)}")
        if self.maps_step_mm is not None and not self.maps_step_mm > 0:
            raise UserError(f"maps_step_mm must be > 0, got {self.maps_step_mm}")
        if not 0 <= int(self.export_interval_draws) <= 20000:
            raise UserError("export_interval_draws must be in 0..20000, got "
                            f"{self.export_interval_draws}")
        if self.geometry not in GEOMETRY_MODES:
            raise UserError(f"geometry must be {' or '.join(GEOMETRY_MODES)}, "
                            f"got {self.geometry!r}")
        if self.eye_shift_mm is not None and not abs(self.eye_shift_mm) <= 30:
            raise UserError(f"eye_shift_mm must be within +-30 mm, got {self.eye_shift_mm}")

    def replace(self, **changes) -> AnalysisOptions:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass
class StepStatus:
    """One step of an analysis: ``status`` ``ok`` | ``skipped``, its wall time and, when
    skipped, why."""
    status: str
    seconds: float = 0.0
    message: str = ""


@dataclass
class TopographyResult:
    """What one analysis produced.

    ``source``: ``image`` | ``export``. ``surface``: the fitted cornea (``sag``,
    ``gradient``, ``to_optics``, measured zone in its ``meta``). ``summary``: the result of
    :func:`~vrr_clinic.topography.analysis.indices.summarize` (Sim-K at 3/5/7 mm, apex radius
    and Q, indices, classification, cone apex, unmeasured zones with their reasons).
    ``fit_rms_um``: the fit's own error estimate; ``rings_detected``, ``points``: the data
    used. ``seconds`` / ``cpu_seconds``: wall / CPU time from the input to the summary.
    ``steps``: :class:`StepStatus` per step, in order. Image analyses keep the ``device``
    (the exam's: its magnification, axis, eye position and the features it fits),
    ``detection``, ``edges`` (the fitted features), ``reconstruction`` and the exam
    ``geometry``; exports the ``exam``. ``credit``: the image's source, when the device or
    the caller names one (e.g. a published photograph's licence credit). ``maps``: gridded
    maps (``options.maps_step_mm``) or None; ``uncertainty``: the
    :func:`~vrr_clinic.topography.uncertainty.posterior.analyze_uncertainty` result or None.
    ``paci``: the Placido irregularity indices the classification uses
    (:func:`~vrr_clinic.topography.analysis.paci.paci_indices`: an export's own rings, or for
    a photograph the CSO-equivalent rings of its surface); ``paci_device_rings``: for a
    photograph, the same indices from its own ring points (``calibrated: false``).
    ``intervals``: an export's exam-to-exam Sim-K interval (images carry theirs in
    ``uncertainty``).

    **Reliability contract.** ``reliable`` is True when every plausibility gate
    (:mod:`~vrr_clinic.topography.analysis.plausibility`) passed. When it is False,
    ``reliability_reason`` says why in one line, ``classification`` is None and no
    posterior was computed: downstream stages must not prescribe, simulate or classify from
    this surface (the clinic reports the topography as unreliable with the reason). A
    topography that is nonsense outright never reaches a result: the analysis raises a
    one-line :class:`~vrr_clinic.errors.UserError` instead.
    """
    source: str
    options: AnalysisOptions
    surface: Any
    summary: dict
    fit_rms_um: float | None
    rings_detected: int
    points: int
    seconds: float
    steps: dict[str, StepStatus] = field(default_factory=dict)
    cpu_seconds: float | None = None
    device: Device | None = None
    detection: RingDetection | None = None
    edges: EdgeData | None = None
    reconstruction: Reconstruction | None = None
    exam: CSOExam | None = None
    maps: TopoMaps | None = None
    uncertainty: dict | None = None
    paci: dict | None = None
    paci_device_rings: dict | None = None
    reliability: dict = field(default_factory=lambda: {"reliable": True, "reason": None,
                                                       "checks": []})
    intervals: dict | None = None
    geometry: ExamGeometry | None = None
    credit: str | None = None

    @property
    def simk(self) -> dict:
        """Sim-K at 3 mm: ``k1_D``, ``k1_axis_deg``, ``k2_D``, ``k2_axis_deg``, ``cyl_D``."""
        return self.summary["simk"]

    @property
    def indices(self) -> dict:
        """Keratoconus indices: ``central_k_D``, ``i_s_D``, ``srax_deg``, ``kisa_pct``."""
        return self.summary["indices"]

    @property
    def classification(self) -> str | None:
        """``normal`` | ``suspect`` | ``keratoconus`` | ``undetermined``; None when the
        topography is unreliable."""
        return self.summary["classification"]

    @property
    def reliable(self) -> bool:
        """False when a plausibility gate failed (see the class docstring)."""
        return bool(self.reliability["reliable"])

    @property
    def timings(self) -> dict[str, float]:
        """Wall seconds per step."""
        return {name: s.seconds for name, s in self.steps.items()}

    def _common_json(self) -> dict:
        s = self.summary
        rel = self.reliability
        return {
            "reliable": bool(rel["reliable"]),
            "reliability_reason": rel["reason"],
            "reliability_checks": rel["checks"],
            "classification": s["classification"],
            "classification_reason": s.get("classification_reason"),
            "classification_detail": s.get("classification_detail"),
            "index_notes": s.get("index_notes", {}),
            "paci": self.paci,
        }

    def to_json(self) -> dict:
        """The JSON object ``vrr topo analyze --json`` / ``vrr topo import --json`` print
        (without the output-file keys the CLI adds): the summary, the reliability verdict,
        the fit's bookkeeping and the intervals: ``simk_ci95`` (exam to exam) and
        ``simk_ci95_image`` (this image), null with ``intervals_reason`` when not computed
        (posterior summaries of numbers already reported go under ``posterior``, so the
        plain keys stay the point estimates)."""
        if self.source == "export":
            out = dict(self.summary)
            out.update(self._common_json())
            out["fit_rms_um"] = self.fit_rms_um
            out["rings_detected"] = self.rings_detected
            out["points"] = self.points
            out["device_simk"] = self.exam.device_simk
            out["seconds"] = self.seconds
            iv = self.intervals or {}
            out["simk_ci95"] = iv.get("simk_ci95")
            out["simk_sd"] = iv.get("simk_sd")
            out["simk_ci95_image"] = None
            out["intervals_reason"] = iv.get("reason", self.steps["uncertainty"].message)
            if iv.get("repeatability"):
                out["repeatability"] = iv["repeatability"]
            return out
        s, det, rec = self.summary, self.detection, self.reconstruction
        out = {
            "simk": s["simk"],
            "apex_radius_mm": s["apex_radius_mm"],
            "asphericity_Q": s["asphericity_Q"],
            "indices": s["indices"],
            **self._common_json(),
            "paci_device_rings": self.paci_device_rings,
            "fit_rms_um": self.fit_rms_um,
            "rings_detected": self.rings_detected,
            "seconds": self.seconds,
            "simk_5mm": s["simk_5mm"],
            "simk_7mm": s["simk_7mm"],
            "cone_apex": s["cone_apex"],
            # zones the data do not cover: their numbers are null, with the reason here
            "unmeasured": s.get("unmeasured", {}),
            "method": self.options.method,
            "reconstruction": {k: v for k, v in rec.info.items() if k != "levels"},
            "detection_seconds": det.seconds,
            "points": self.points,
            "cpu_seconds": self.cpu_seconds,
            "simk_ci95": None,
            "simk_ci95_image": None,
            "intervals_reason": self.steps["uncertainty"].message or None,
            "center_px": list(det.reflex_px),
            "confidence": det.overall_confidence,
            "exam_geometry": None if self.geometry is None else self.geometry.to_json(),
            "working_distance_mm": (None if self.geometry is None
                                    else self.geometry.working_distance_mm),
            "steps": {k: {"status": v.status, "seconds": v.seconds,
                          **({"message": v.message} if v.message else {})}
                      for k, v in self.steps.items()},
        }
        if self.credit:
            out["credit"] = self.credit
        if self.uncertainty is not None:
            from .uncertainty.posterior import json_ready

            extra = json_ready(self.uncertainty)
            for k in [k for k in extra if k in out and out[k] is not None]:
                out.setdefault("posterior", {})[k] = extra.pop(k)
            out.update(extra)
            out["intervals_reason"] = None
        return out


def _options(options: AnalysisOptions | None, changes: dict) -> AnalysisOptions:
    opts = options if options is not None else AnalysisOptions()
    return opts.replace(**changes) if changes else opts


@dataclass
class RingMeasurement:
    """The first half of an image analysis: the ring ``detection``, the target's
    ``aperture`` (or None), the exam ``geometry`` and the exam's ``device`` (the features
    it fits, its magnification, axis and eye position), the fitted ``edges`` (of the kind
    ``features``: "edges" or "band_centres") and per-step statuses."""
    detection: RingDetection
    aperture: ApertureCircle | None
    geometry: ExamGeometry
    device: Device
    edges: EdgeData
    steps: dict[str, StepStatus]
    features: str = "edges"

    def to_json(self) -> dict:
        """What ``vrr topo rings --json`` prints (without the output-file keys): the
        detection summary, the exam geometry, ``working_distance_mm`` and ``confidence``."""
        out = self.detection.summary()
        out["center_px"] = list(self.detection.reflex_px)
        out["working_distance_mm"] = self.geometry.working_distance_mm
        out["working_distance_sd_mm"] = self.geometry.eye_shift_sd_mm
        out["exam_geometry"] = self.geometry.to_json()
        out["features"] = {"kind": self.features, "points": int(self.edges.n)}
        out["steps"] = {k: {"status": v.status, "seconds": v.seconds,
                            **({"message": v.message} if v.message else {})}
                        for k, v in self.steps.items()}
        return out


def measure_rings(image, device=None, *, options: AnalysisOptions | None = None,
                  center_px: tuple[float, float] | None = None, **changes) -> RingMeasurement:
    """Rings -> aperture -> exam geometry of one Placido image (see :func:`analyze_image`,
    which continues from here); ``center_px``: a known ring centre (skips the search).
    Raises :class:`~vrr_clinic.errors.UserError` (one line) when the image holds no usable
    ring pattern."""
    from .device import load_device
    from .reconstruct.exam import estimate_exam_geometry, feature_edges
    from .rings.aperture import detect_aperture, rim_shape_for_frame
    from .rings.detection import detect_rings, load_image, to_gray

    opts = _options(options, changes)
    steps: dict[str, StepStatus] = {}
    t0 = time.perf_counter()
    dev = load_device(device)
    img = load_image(image) if isinstance(image, (str, Path)) else np.asarray(image)
    if img.ndim not in (2, 3) or min(img.shape[:2]) < 32:
        raise UserError("image must be a 2-D grey or colour image of at least 32 x 32 px")
    gray = to_gray(img)
    # the aperture's calibrated out-of-roundness is stated in the capture's frame: from the
    # device's own camera, before its optics are fitted to this image
    rim_shape = rim_shape_for_frame(dev, gray.shape[1], gray.shape[0])
    if gray.shape != (dev.camera.height_px, dev.camera.width_px):
        dev = dev.fitted_to(gray.shape[1], gray.shape[0])  # the nominal optics, uniformly
    det = detect_rings(gray, dev, n_meridians=opts.n_meridians, center_px=center_px)
    if det.refusal is not None:
        raise UserError(det.refusal)
    if det.found.sum() < MIN_EDGE_POINTS:
        raise UserError(f"only {int(det.found.sum())} ring-edge points found; not a usable "
                        "Placido image")
    t1 = time.perf_counter()
    s_d = det.extra.get("deconvolved_sigma_px")
    steps["rings"] = StepStatus("ok", t1 - t0, message="" if s_d is None else (
        f"the mires had merged: read after deconvolving the measured edge blur "
        f"({det.extra['blur_before_deconvolution_px']:.2f} px) by {s_d:.2f} px"))
    ap = None
    if opts.geometry == "nominal":
        steps["aperture"] = StepStatus("skipped", message="nominal geometry asked for")
    elif dev.aperture_radius_mm is None:
        steps["aperture"] = StepStatus("skipped", message="the device has no aperture")
    else:
        p = det.extra.get("pattern") or {}
        ap = detect_aperture(gray, det.reflex_px, p.get("extent_px", 100.0),
                             p.get("spacing_px"), shape=rim_shape)
        steps["aperture"] = StepStatus(
            "ok" if ap is not None else "skipped", time.perf_counter() - t1,
            "" if ap is not None else "the target's aperture is not in the frame: nominal "
            "magnification")
    t2 = time.perf_counter()
    geo, exam_dev = estimate_exam_geometry(dev, det, ap,
                                           fit_distance=opts.geometry == "auto",
                                           eye_shift_mm=opts.eye_shift_mm)
    steps["geometry"] = StepStatus("ok", time.perf_counter() - t2,
                                   f"magnification: {geo.magnification_source}; eye "
                                   f"distance: {geo.distance_source}")
    return RingMeasurement(det, ap, geo, exam_dev.feature_device(), feature_edges(det, dev),
                           steps, dev.features)


def analyze_image(image, device=None, *, options: AnalysisOptions | None = None,
                  credit: str | None = None, **changes) -> TopographyResult:
    """Analyse one Placido image: rings -> exam geometry -> reconstruction -> Sim-K,
    indices, classification -> (per ``options``) uncertainty and maps.

    ``image``: a path (PNG/JPEG/TIFF, 8/16 bit) or a grey/colour array; ``device``: a device
    name, TOML file or :class:`~vrr_clinic.topography.device.Device` (None = ``default``);
    its nominal optics are scaled to the image's size, then the exam's own geometry
    replaces them where the device allows (:func:`measure_rings`). ``options``:
    :class:`AnalysisOptions`; keyword ``changes`` override single fields
    (``knots_mm=(1.2, 0.6)``, ``method=...``). ``credit``: the image's source, carried into
    the result (and its JSON). Raises :class:`~vrr_clinic.errors.UserError` (one line) when
    the image holds too few ring edges, the reconstruction cannot determine the cornea, or the
    plausibility gates refuse the result as nonsense; an implausible result comes back with
    ``reliable`` False."""
    from .analysis.indices import summarize
    from .analysis.plausibility import check
    from .reconstruct.normals_fit import reconstruct

    opts = _options(options, changes)
    t0 = time.perf_counter()
    c0 = time.process_time()
    meas = measure_rings(image, device, options=opts)
    steps = dict(meas.steps)
    det, dev, edges = meas.detection, meas.device, meas.edges
    t1 = time.perf_counter()
    if opts.method == "arcstep":
        from .reconstruct.arcstep import reconstruct_arcstep

        rec = reconstruct_arcstep(dev, edges, n_meridians=opts.n_meridians)
    else:
        rec = reconstruct(dev, edges, knots_mm=opts.knots_mm, z_apex_mm=opts.z_apex_mm,
                          base=opts.base)
    t2 = time.perf_counter()
    steps["reconstruct"] = StepStatus("ok", t2 - t1)
    paci, paci_dev = _image_paci(det, dev, rec.surface)
    summary = summarize(rec.surface, paci=paci)
    origin = Path(image).name if isinstance(image, (str, Path)) else "image"
    gate = check(summary, fit_rms_um=rec.info.get("fit_rms_um"), rings=det.rings_detected,
                 device_rings=dev.n_edges, origin=origin)
    gate = _scale_gate(gate, meas.geometry)
    _apply_gate(summary, gate)
    t3 = time.perf_counter()
    steps["analysis"] = StepStatus("ok", t3 - t2)
    res = TopographyResult(
        source="image", options=opts, surface=rec.surface, summary=summary,
        fit_rms_um=rec.info.get("fit_rms_um"), rings_detected=det.rings_detected,
        points=int(edges.n), seconds=t3 - t0, steps=steps,
        cpu_seconds=time.process_time() - c0, device=dev, detection=det, edges=edges,
        reconstruction=rec, paci=paci, paci_device_rings=paci_dev, reliability=gate,
        geometry=meas.geometry, credit=credit)
    if opts.uncertainty and gate["reliable"]:
        from .uncertainty.posterior import analyze_uncertainty

        res.uncertainty = analyze_uncertainty(
            dev, edges, rec, quality=opts.uncertainty_quality, seed=opts.uncertainty_seed,
            time_budget_s=opts.uncertainty_seconds, draws=opts.uncertainty_draws,
            glpi=paci["glpi"] if paci.get("calibrated") else None)
        steps["uncertainty"] = StepStatus("ok", time.perf_counter() - t3)
    elif opts.uncertainty:
        steps["uncertainty"] = StepStatus("skipped", message="unreliable topography: "
                                          f"{gate['reason']}")
    else:
        steps["uncertainty"] = StepStatus("skipped", message="not requested")
    _maps(res)
    return res


def _image_paci(det, dev, surface) -> tuple[dict, dict]:
    """PACI of a photograph: from the CSO-equivalent rings of its reconstructed surface
    (calibrated; used by the classification) and from its own ring points (not calibrated:
    the AR normalisation belongs to the CSO ring geometry)."""
    from .analysis.maps import supported
    from .analysis.paci import cso_equivalent_rings, paci_indices, photograph_rings

    eq = paci_indices(cso_equivalent_rings(surface, lambda x, y: supported(surface, x, y, 1)),
                      source="cso_equivalent", calibrated=True,
                      note="the CSO topographer's rings traced on the reconstructed cornea "
                           "(iso-slope contours calibrated on two real CSO exports): the "
                           "normalisation and GLPI apply")
    own = paci_indices(photograph_rings(det, dev, surface), source="device_rings",
                       calibrated=False,
                       note=f"the {dev.name} device's own ring points on the cornea: the "
                            "AR normalisation and GLPI were calibrated on a CSO device's "
                            "rings and do not apply (not used for the classification)")
    return eq, own


def _scale_gate(gate: dict, geometry) -> dict:
    """A photograph whose scale came from the rings themselves (the cone's aperture out of
    the frame and the nominal optics contradicted) has curvatures set by the population's
    corneal radius, not measured: its Sim-K, central K and class are no diagnosis, so the
    topography is unreliable (its shape stays in the JSON for inspection)."""
    if not gate["reliable"] or geometry is None or geometry.magnification_source != "rings":
        return gate
    checks = list(gate.get("checks", [])) + [{
        "check": "magnification_source", "value": "rings", "limit": "aperture or nominal",
        "status": "unreliable"}]
    return {**gate, "reliable": False, "checks": checks,
            "reason": "the cone's aperture is not in the frame and the photograph's zoom "
                      "or crop contradicts the device's optics: its scale, and so every "
                      "curvature, is assumed from a population cornea, not measured; "
                      "retake the photograph with the whole cone in the frame"}


def _apply_gate(summary: dict, gate: dict) -> None:
    """An unreliable topography gets no classification (None, with the reason)."""
    if not gate["reliable"]:
        summary["classification"] = None
        summary["classification_reason"] = f"unreliable topography: {gate['reason']}"
    else:
        summary["classification_reason"] = None


def analyze_export(path, *, format: str = "cso", options: AnalysisOptions | None = None,
                   **changes) -> TopographyResult:
    """Analyse a topographer export (``format``: ``cso``): its heights -> base conic +
    B-spline surface (``options.export_knot_mm``, GCV-smoothed) -> the same Sim-K, indices,
    classification and maps as an image, the PACI of the export's own rings, and the
    exam-to-exam Sim-K interval from the repeatability (``options.export_interval_draws``;
    an export holds no image, so there is no posterior and no "this image" interval).
    Raises :class:`~vrr_clinic.errors.UserError` for an unknown format, an unreadable file,
    or a topography the plausibility gates refuse."""
    from .analysis.cso import cso_surface, read_cso
    from .analysis.indices import summarize
    from .analysis.paci import export_rings, paci_indices
    from .analysis.plausibility import check

    opts = _options(options, changes)
    if str(format).lower() not in EXPORT_FORMATS:
        raise UserError(f"unknown export format {format!r}; supported: "
                        f"{', '.join(EXPORT_FORMATS)}")
    steps: dict[str, StepStatus] = {}
    t0 = time.perf_counter()
    exam = read_cso(path)
    t1 = time.perf_counter()
    steps["read"] = StepStatus("ok", t1 - t0)
    surf, info = cso_surface(exam, opts.export_knot_mm)
    t2 = time.perf_counter()
    steps["reconstruct"] = StepStatus("ok", t2 - t1)
    paci = paci_indices(export_rings(exam.rho_mm), source="export_rings", calibrated=True,
                        note="the export's own CSO rings: the published normalisation "
                             "applies")
    summary = summarize(surf, paci=paci)
    rings = int(np.sum(np.mean(np.isfinite(exam.rho_mm), axis=1) >= 0.10))
    gate = check(summary, fit_rms_um=info["fit_rms_um"], rings=rings,
                 device_rings=exam.n_rings, header_simk=exam.device_simk,
                 origin=Path(path).name)
    _apply_gate(summary, gate)
    t3 = time.perf_counter()
    steps["analysis"] = StepStatus("ok", t3 - t2)
    res = TopographyResult(
        source="export", options=opts, surface=surf, summary=summary,
        fit_rms_um=info["fit_rms_um"],
        rings_detected=int(np.sum(np.any(np.isfinite(exam.rho_mm), axis=1))),
        points=int(np.isfinite(exam.rho_mm).sum()), seconds=t3 - t0, steps=steps, exam=exam,
        paci=paci, reliability=gate)
    if not gate["reliable"]:
        steps["uncertainty"] = StepStatus("skipped", message="unreliable topography: "
                                          f"{gate['reason']}")
    elif opts.export_interval_draws > 0:
        res.intervals = _export_intervals(surf, summary, opts)
        steps["uncertainty"] = StepStatus("ok", time.perf_counter() - t3,
                                          message=res.intervals["reason"])
    else:
        steps["uncertainty"] = StepStatus("skipped", message="not requested")
    _maps(res)
    return res


#: an export's exam-to-exam repeatability: the clinical default device's eye terms (tear film,
#: fixation, toricity change; the focus term needs the device's geometry, which an export does
#: not carry)
def _export_repeatability():
    from dataclasses import replace

    from .device import load_device
    from .uncertainty.repeatability import Repeatability

    rep = Repeatability.for_device(load_device("default"))
    return replace(rep, focus_sd_mm=0.0, source=rep.source + "; exports: without the focus term")


def _export_intervals(surf, summary: dict, opts: AnalysisOptions) -> dict:
    """Exam-to-exam Sim-K interval of an export: its fitted surface plus re-exam
    perturbations (:mod:`.uncertainty.repeatability`); an export holds no image, so there is
    no "this image" interval."""
    from .uncertainty.repeatability import surface_intervals

    rep = _export_repeatability()
    rng = np.random.default_rng(np.random.SeedSequence([opts.uncertainty_seed, 9]))
    iv = surface_intervals(surf, summary["simk"], rep, int(opts.export_interval_draws), rng)
    return {**iv,
            "repeatability": rep.as_dict(),
            "reason": "exam to exam only: an export holds no image, so there is no "
                      "\"this image\" interval; the exported points' own fit error "
                      "(about 0.1 um) is far below the repeatability"}


def _maps(res: TopographyResult) -> None:
    """The gridded maps of the result's surface (NaN outside the measured zone), when the
    options ask for them."""
    step = res.options.maps_step_mm
    if step is None:
        res.steps["maps"] = StepStatus("skipped", message="not requested")
        return
    from .analysis.maps import compute_maps

    t = time.perf_counter()
    res.maps = compute_maps(res.surface, half_width_mm=res.options.maps_half_width_mm,
                            step_mm=step)
    res.steps["maps"] = StepStatus("ok", time.perf_counter() - t)
