"""The geometry of one exam: magnification, keratoscopic axis and the eye's distance.

A hand-held Placido attachment is not a clinical topographer with a chin rest and a fixed
camera: the phone's zoom and focus change the magnification, the eye sits a few mm nearer
or further, and it is rarely centred in the cone. A uniform rescale of the mires looks
exactly like a change of corneal curvature, so none of this may be assumed:

* **Magnification** from something of known size in the frame: the target's front opening
  (device ``[aperture]``: radius and depth), which the camera sees directly around the eye
  (:func:`~vrr_clinic.topography.rings.aperture.detect_aperture`). Its image radius
  ``r_px`` at the distance ``D`` from the camera to the opening's plane gives the pinhole
  focal length ``f = r_px D / R``, whatever the zoom or the focus breathing (a phone focused
  at 76 mm images ~7 % larger than its nominal focal length says). The camera's own
  position against the cone (``camera_offset_sd_mm``) nearly cancels: ``f`` and the
  camera-to-eye distance grow together. Without an aperture in the frame the device's
  nominal focal length is used with its ``focal_sd`` -- unless the rings contradict it (a
  crop or a zoom of the frame: the nominal optics assume the whole sensor, resized); then
  the scale at which the rings are those of a cornea of the population's mean radius, with
  the population's spread (10 %): a Sim-K that says nothing about this eye's curvature, and
  says so (``magnification_source: "rings"``).
* **Keratoscopic axis**: the principal point is put at the corneal reflex (the detection's
  ``reflex_px``), so that z runs through the camera and the reflex as clinical maps expect;
  the cone's axis (the opening's centre) then makes a small angle with it, modelled as a
  tilt of the target about the camera centre (``Placido.axis_tilt``). A cornea 1 mm off the
  cone's axis would otherwise show several dioptres of false inferior-superior asymmetry.
* **Eye-to-cone distance** from the mires' parallax, jointly with the surface: the inner
  mires are far from the eye and the outer ones close, so moving the eye changes their
  image sizes by different fractions (about 2.7 %/mm for the inner and 4.3 %/mm for the
  outer SmartKC mires), which a cornea of the conic family mimics only partly. The
  rotationally symmetric part of every ring's image (a robust Fourier fit per ring that
  sets decentration and astigmatism aside, :func:`ring_mean_radii`) is fitted with a conic
  (R, Q) and the eye's shift together, by the exact meridional mirror solution
  (:func:`ring_image_radii`), with the device's prior on the shift
  (``eye_distance_sd_mm``) in the chi^2 and its covariance inflated by the reduced chi^2.
  Only the innermost ``distance_rings`` rings count (SmartKC's own pipeline uses its 20-22
  innermost mires: the outer ones reflect off the limbal zone, which is no conic, and lashes
  and lids break them). The distance and the corneal asphericity trade against each
  other (a 1 mm shift looks much like a change of Q by 0.1-0.3), so this is the exam's
  dominant uncertainty: the Sim-K moves by about 2.5 D per mm along the fit's valley.

:func:`feature_edges` turns a ring detection into the points the reconstruction fits (the
ring edges, or the centres of the bands between them, per the device's ``features``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from vrr_clinic.errors import UserError

from .normals_fit import EdgeData

__all__ = ["ExamGeometry", "feature_edges", "estimate_exam_geometry", "APERTURE_RADIUS_SD_MM"]

#: 1-sigma tolerance of a printed aperture's radius (mm), unless the device file states one
APERTURE_RADIUS_SD_MM = 0.05
#: the target's tilt is taken into the distance fit above this (rad; 0.06 deg)
MIN_TILT_RAD = 1e-3
#: the population's mean corneal radius (mm) and the relative 1-sigma of a magnification
#: taken from it (normal eyes 7.8 +- 0.27 mm, 3.5 %; keratoconic ones reach 6 mm): the scale
#: of last resort when no aperture is in the frame and the nominal optics contradict it
POPULATION_RADIUS_MM = 7.8
RING_SCALE_SD = 0.10
#: the nominal optics are kept unless they disagree with the rings' scale by more than
#: this many combined sigmas
RING_SCALE_AGREEMENT = 2.0
#: a feature's tilt correction larger than this many ring spacings is a forward-solve wrap
TILT_GUARD_SPACINGS = 0.35
#: independent radius values per full ring (residuals are correlated along a ring: one per
#: 10 degrees)
INDEPENDENT_PER_RING = 36
#: systematic floor of a ring's mean image radius, as fractions of the ring spacing and of
#: the radius (scale-free: a zoomed photograph weighs its rings alike)
RING_RADIUS_FLOOR_SPACING = 0.015
RING_RADIUS_FLOOR_REL = 0.002
#: a meridian's last band, where its pattern ends early, counts as cut short (its outer
#: point the boundary that ends the pattern, not a mire) when narrower than this times the
#: same parity's band one further in (:func:`pattern_end_mask`)
END_BAND_NARROWER = 0.85


def feature_edges(det, device) -> EdgeData:
    """The points the reconstruction fits, indexed like ``device.feature_device()``'s edges:
    the detected edges themselves (``features = "edges"``), or for ``"band_centres"`` the
    mid-point of the two edges bounding each band on each meridian where both were found
    (1-sigma: half the quadrature sum of theirs); features before the device's
    ``first_feature`` are left out, and so is the outermost point of a meridian whose ring
    pattern ends early on a band cut short (:func:`pattern_end_mask`)."""
    f = det.found & ~pattern_end_mask(det.radius_px)
    if device.features == "edges":
        f[: device.first_feature] = False
        k = np.nonzero(f)[0]
        return EdgeData(det.x_px[f], det.y_px[f], k, det.sigma_px[f])
    both = f[:-1] & f[1:]
    both[: device.first_feature] = False
    x = 0.5 * (det.x_px[:-1] + det.x_px[1:])
    y = 0.5 * (det.y_px[:-1] + det.y_px[1:])
    s = 0.5 * np.sqrt(det.sigma_px[:-1] ** 2 + det.sigma_px[1:] ** 2)
    k = np.nonzero(both)[0]
    return EdgeData(x[both], y[both], k, s[both])


def pattern_end_mask(radius_px: np.ndarray) -> np.ndarray:
    """The points that end a meridian's ring pattern early on a truncated band: (edges,
    meridians) bool, from the detection's ``radius_px`` (NaN where not found).

    Where the rings stop before the device's last edge, something ends them -- the cornea's
    rim (an eye near the cone reflects its outer mires beyond it), a lid, a lash -- and the
    boundary is an edge of its own. With the polarity the next mire would have it is
    numbered as that mire, and the band it closes is cut short: on a synthetic exam 10 mm
    nearer than nominal the rendered cornea's rim was taken for edge 21 all around a normal
    cornea and, on a toric one, for edge 21 or 22 in the flat meridian's sectors, closing
    bands 15-40 % narrower than the same meridian's band of that parity one further in,
    whose "centres" moved the eye's distance by 0.06 mm (0.16 D). So the outermost point of
    a meridian that ends early is flagged when its band is narrower than
    :data:`END_BAND_NARROWER` times that band (the bright and dark bands alternate in width:
    the comparison is with the same parity). A full last band (a lid that covers the next
    mire cleanly) is kept: on the SmartKC photographs the early ends' bands scatter by
    +-15 % like the others', and dropping every early end moved their Sim-K by 0.1 D and let
    a misnumbered, blurred photograph through the reconstruction's gate."""
    R = np.asarray(radius_px, float)
    f = np.isfinite(R)
    K = f.shape[0]
    out = np.zeros_like(f)
    last = K - 1 - np.argmax(f[::-1], axis=0)
    cut = f.any(axis=0) & (last < K - 1) & (last >= 3)
    m = np.nonzero(cut)[0]
    k = last[cut]
    band = R[k, m] - R[k - 1, m]  # the band the last point closes
    ref = R[k - 2, m] - R[k - 3, m]  # the same parity's band one further in
    with np.errstate(invalid="ignore"):
        narrow = band < END_BAND_NARROWER * ref  # (False where either is missing)
    out[k[narrow], m[narrow]] = True
    return out


@dataclass
class ExamGeometry:
    """One exam's geometry (see the module docstring); lengths in mm, image positions in px.

    ``focal_px`` (1-sigma ``focal_sd_px``) from ``magnification_source`` ("aperture",
    "nominal", or "rings": the scale of a cornea of the population's mean radius, when no
    aperture is in the frame and the nominal optics contradict the rings); ``principal_px``
    the keratoscopic axis (the reflex); ``cone_axis_px`` the opening's centre;
    ``axis_tilt`` the target axis' slopes in the exam frame;
    ``eye_shift_mm`` how much further the eye is than the device's nominal working
    distance, with ``eye_shift_sd_mm``; ``working_distance_mm`` camera centre to corneal
    vertex; ``cone_gap_mm`` vertex to the target's front end (+ = in front of the eye);
    ``distance_source``: "parallax" or "nominal"; ``profile``: the profiled costs."""

    magnification_source: str
    focal_px: float
    focal_sd_px: float
    principal_px: tuple[float, float]
    cone_axis_px: tuple[float, float] | None
    axis_tilt: tuple[float, float]
    eye_shift_mm: float
    eye_shift_sd_mm: float
    working_distance_mm: float
    cone_gap_mm: float
    distance_source: str
    aperture: object | None = None
    profile: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def magnification_px_per_mm(self) -> float:
        """Image scale at the corneal vertex: pixels per mm (focal / working distance)."""
        return self.focal_px / self.working_distance_mm

    @property
    def focal_rel_sd(self) -> float:
        """Relative 1-sigma of the focal length (the magnification)."""
        return self.focal_sd_px / self.focal_px

    def to_json(self) -> dict:
        """JSON-ready dict (the ``exam_geometry`` of ``vrr topo rings`` / ``analyze``)."""
        mag = self.magnification_px_per_mm
        return {
            "working_distance_mm": self.working_distance_mm,
            "working_distance_sd_mm": self.eye_shift_sd_mm,
            "cone_gap_mm": self.cone_gap_mm,
            "eye_shift_mm": self.eye_shift_mm,
            "distance_source": self.distance_source,
            "focal_px": self.focal_px,
            "focal_sd_px": self.focal_sd_px,
            "magnification_px_per_mm": mag,
            "magnification_sd_px_per_mm": mag * math.hypot(
                self.focal_rel_sd, self.eye_shift_sd_mm / self.working_distance_mm),
            "magnification_source": self.magnification_source,
            "principal_px": [float(v) for v in self.principal_px],
            "cone_axis_px": None if self.cone_axis_px is None else
            [float(v) for v in self.cone_axis_px],
            "axis_tilt_deg": [math.degrees(math.atan(v)) for v in self.axis_tilt],
            "aperture": None if self.aperture is None else self.aperture.to_json(),
            "seconds": self.seconds,
        }


def estimate_exam_geometry(device, det, aperture=None, *, fit_distance: bool = True,
                           eye_shift_mm: float | None = None):
    """The exam's geometry and device (see the module docstring).

    ``device``: the nominal device (scaled to the image when no aperture is used);
    ``det``: the ring detection; ``aperture``: the detected front opening or None;
    ``fit_distance``: profile the eye's distance (else the nominal); ``eye_shift_mm``: a
    known eye shift (skips the fit). Returns ``(ExamGeometry, exam_device)``; the device
    carries the exam's focal length, principal point, target tilt and eye position, and as
    its tolerances (``positioning_sd_mm``, ``calibration_scale_sd``) the estimates'
    uncertainties."""
    t0 = time.perf_counter()
    cam = device.camera
    principal = det.reflex_px
    at_reflex = True
    if aperture is not None and device.aperture_radius_mm is not None:
        d_ap = device.aperture_z_mm - cam.z_mm
        f = aperture.radius_px * d_ap / device.aperture_radius_mm
        rel = math.hypot(aperture.radius_sd_px / aperture.radius_px,
                         APERTURE_RADIUS_SD_MM / device.aperture_radius_mm)
        axis = aperture.center_px
        tilt = ((axis[0] - principal[0]) / f, -(axis[1] - principal[1]) / f)
        source = "aperture"
    else:
        # nothing shows where the target's axis is: the device's own principal point (its
        # instrument axis, on which a clinical topographer centres the reflex)
        f = cam.focal_x_px
        # a fixed-focus clinical device states no exam-to-exam focal spread (focal_sd 0):
        # its magnification is still known only to its calibration (calibration_scale_sd),
        # and a zero prior SD would leave the posterior's scale parameter degenerate
        rel = max(float(device.focal_sd), float(device.calibration_scale_sd))
        axis, tilt, source = None, (0.0, 0.0), "nominal"
        principal, at_reflex = (cam.cx_px, cam.cy_px), False
        if float(device.focal_sd) > 0:
            # a hand-held device: the nominal optics assume the frame is the whole sensor,
            # resized; a crop or a zoom breaks that silently. Check it against the scale the
            # rings imply for a cornea of the population's radius, and take that scale (with
            # the population's spread) when the two disagree
            f_r = ring_implied_focal_px(device, det)
            if f_r is not None and abs(math.log(f / f_r)) > RING_SCALE_AGREEMENT * math.hypot(
                    rel, RING_SCALE_SD):
                f, rel, source = f_r, RING_SCALE_SD, "rings"
                principal, at_reflex = det.reflex_px, True
    fsd = f * rel

    def exam_device(shift, sd=None):
        return device.for_exam(focal_px=f, principal_px=principal, axis_tilt=tilt,
                               eye_shift_mm=shift, positioning_sd_mm=sd,
                               calibration_scale_sd=rel, reflex_at_principal=at_reflex)

    edges = feature_edges(det, device)
    rng_mm = float(device.eye_distance_range_mm)
    profile: dict = {}
    if eye_shift_mm is not None:
        shift, shift_sd, dist_source = float(eye_shift_mm), 0.0, "given"
    elif not fit_distance or rng_mm <= 0 or edges.n < 50:
        shift, shift_sd, dist_source = 0.0, float(device.positioning_sd_mm), "nominal"
    else:
        shift, shift_sd, profile = _profile_distance(exam_device, edges, principal, rng_mm,
                                                     float(device.eye_distance_sd_mm),
                                                     int(device.distance_rings or 10**6),
                                                     det.n_meridians)
        dist_source = "parallax"
    dev = exam_device(shift, max(shift_sd, 1e-6))
    geo = ExamGeometry(
        magnification_source=source, focal_px=float(f), focal_sd_px=float(fsd),
        principal_px=(float(principal[0]), float(principal[1])),
        cone_axis_px=None if axis is None else (float(axis[0]), float(axis[1])),
        axis_tilt=(float(tilt[0]), float(tilt[1])), eye_shift_mm=float(shift),
        eye_shift_sd_mm=float(shift_sd), working_distance_mm=float(dev.working_distance_mm),
        cone_gap_mm=float(dev.cone_front_distance_mm), distance_source=dist_source,
        aperture=aperture, profile=profile, seconds=time.perf_counter() - t0)
    return geo, dev


def ring_implied_focal_px(device, det) -> float | None:
    """The focal length (px) for which the detected rings are those of a cornea of the
    population's mean radius (:data:`POPULATION_RADIUS_MM`, any asphericity Q in -1..0.5)
    at the device's nominal distance: the rings' mean radii (:func:`ring_mean_radii`, about
    the reflex) against the exact meridional images (:func:`ring_image_radii`), which are
    proportional to the focal length -- a weighted linear fit of f per Q, the best Q kept.
    None when fewer than 6 rings are seen all around. It carries no information about the
    eye's own curvature: its 1-sigma is the population's spread (:data:`RING_SCALE_SD`)."""
    from dataclasses import replace

    edges = feature_edges(det, device)
    n_rings = min(int(device.distance_rings or 10**6), device.feature_device().n_edges)
    a0, sd, _ = ring_mean_radii(edges, det.reflex_px, n_rings, det.n_meridians)
    use = np.isfinite(a0)
    if use.sum() < 6:
        return None
    unit = replace(device, camera=replace(device.camera, focal_x_px=1.0, focal_y_px=1.0))
    w = 1.0 / (sd[use] + 0.01 * a0[use]) ** 2
    best = None
    for q in np.linspace(-1.0, 0.5, 31):
        m = ring_image_radii(unit, POPULATION_RADIUS_MM, float(q))[:n_rings][use]
        if not np.all(np.isfinite(m)):
            continue
        f = float(np.sum(w * a0[use] * m) / np.sum(w * m * m))
        cost = float(np.sum(w * (a0[use] - f * m) ** 2))
        if best is None or cost < best[0]:
            best = (cost, f)
    return None if best is None else best[1]


def ring_mean_radii(edges: EdgeData, center_px, n_rings: int, n_meridians: int):
    """The rotationally symmetric part of each ring's image: per ring, a robust (Huber) fit of
    r(phi) = a0 + a1 cos phi + b1 sin phi + a2 cos 2phi + b2 sin 2phi about ``center_px``
    (decentration and astigmatism are the 1st and 2nd harmonics; lids and lashes make the
    coverage uneven, so a plain mean or median would mix them into a0). Returns (a0 (K,),
    1-sigma (K,), points (K,)) for rings 0..n_rings-1 (NaN where fewer than 12 points);
    ``n_meridians``: how many meridians the detection sampled."""
    dx = edges.x_px - center_px[0]
    dy = -(edges.y_px - center_px[1])
    r = np.hypot(dx, dy)
    phi = np.arctan2(dy, dx)
    a0 = np.full(n_rings, np.nan)
    sd = np.full(n_rings, np.nan)
    cnt = np.zeros(n_rings, int)
    for k in range(n_rings):
        sel = edges.ring == k
        if sel.sum() < 12:
            continue
        A = np.column_stack([np.ones(sel.sum()), np.cos(phi[sel]), np.sin(phi[sel]),
                             np.cos(2 * phi[sel]), np.sin(2 * phi[sel])])
        y = r[sel]
        # Huber IRLS (continuous in the data, unlike a hard rejection whose in/out flips
        # move the mean by a lot for one more or one fewer outlier); far misfits (another
        # ring's edge, a lash) get zero weight
        w = np.ones(y.size)
        for _ in range(8):
            sw = np.sqrt(w)
            c, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
            res = y - A @ c
            mad = 1.4826 * float(np.median(np.abs(res))) + 1e-6
            t = 1.5 * mad
            a = np.abs(res)
            w = np.where(a <= t, 1.0, t / np.maximum(a, 1e-12))
            w = np.where(a > 6 * mad + 0.5, 0.0, w)
        keep = w > 0
        n = int(keep.sum())
        n_eff = max(4.0, min(n, INDEPENDENT_PER_RING * n / max(1, n_meridians)))
        a0[k], cnt[k] = c[0], n
        sd[k] = max(float(np.sqrt(np.sum(w * res**2) / max(w.sum(), 1.0)))
                    / math.sqrt(n_eff), 0.02)
    return a0, sd, cnt


def ring_image_radii(device, R_mm: float, Q: float) -> np.ndarray:
    """Image radius (px from the principal point) of each feature of ``device`` (its edges,
    or for band centres the mean of the two edges' images -- exactly what the feature
    measures) for a centred conic cornea (:func:`~vrr_clinic.topography.mirror.
    conic_circle_image_radii`; the target taken as coaxial)."""
    from ..mirror import conic_circle_image_radii

    cam = device.camera
    img = conic_circle_image_radii(R_mm, Q, cam.z_mm, cam.focal_x_px, device.edge_radius_mm,
                                   device.edge_z_mm)
    if device.features == "band_centres":
        return 0.5 * (img[:-1] + img[1:])
    return img


def tilt_correction_px(device, R_mm: float, Q: float, n_meridians: int = 24) -> np.ndarray:
    """How much the target's tilt (``device``'s pose) changes each feature's mean image
    radius about the principal point, for a centred conic: the exact forward solve
    (:func:`~vrr_clinic.topography.reconstruct.forward.forward_edges`, skew rays included)
    minus the coaxial meridional solution (:func:`ring_image_radii`). Zero without tilt;
    on a cornea 0.9 mm off the SmartKC cone's axis it reaches 0.15 px on the outer rings,
    0.07 mm of eye distance."""
    from .base import BiconicBase
    from .forward import forward_edges

    coax = ring_image_radii(device, R_mm, Q)
    if float(np.hypot(*device.placido.axis_tilt)) < MIN_TILT_RAD:
        return np.zeros_like(coax)
    fwd = forward_edges(BiconicBase.conic(R_mm, Q), device, n_meridians=n_meridians)
    cam = device.camera
    K = device.n_edges
    img = np.full((K, n_meridians), np.nan)
    m = np.rint(fwd["psi_rad"] / (2 * np.pi / n_meridians)).astype(int) % n_meridians
    img[fwd["ring"], m] = np.hypot(fwd["x_px"] - cam.cx_px, fwd["y_px"] - cam.cy_px)
    if device.features == "band_centres":
        img = 0.5 * (img[:-1] + img[1:])
    with np.errstate(invalid="ignore"):
        full = np.isfinite(img).all(axis=1)
    mean = np.where(full, np.nanmean(np.where(np.isfinite(img), img, 0.0), axis=1), np.nan)
    corr = np.where(full & np.isfinite(coax), mean - coax, 0.0)
    # a band whose edge grazes the cornea (the forward bracket then wraps) is left alone: a
    # wrap moves the mean by a band or more, the tilt's own effect stays below a tenth of a
    # spacing (0.5 px on kc_eye_1's outer rings at its 5-8 px spacing). The guard is in ring
    # spacings, not pixels: a fixed 0.5 px dropped the outer rings' correction of the same
    # photograph enlarged 1.25x or more and moved its fitted distance by +0.07...+0.3 mm
    spacing = np.abs(np.gradient(coax)) if coax.size > 1 else np.ones_like(coax)
    with np.errstate(invalid="ignore"):
        ok = np.abs(corr) < TILT_GUARD_SPACINGS * np.where(np.isfinite(spacing), spacing, 0.0)
    return np.where(ok, corr, 0.0)


def _profile_distance(exam_device, edges: EdgeData, principal, rng_mm: float,
                      prior_sd_mm: float, n_rings: int, n_meridians: int):
    """Joint fit of the eye's shift with the rotationally symmetric part of the cornea (a
    conic: R, Q) to the rings' mean image radii (:func:`ring_mean_radii`) -- the parallax
    lives in how the near (outer) and far (inner) mires' image sizes change together.
    Returns (shift, 1-sigma, profile dict). The prior N(0, prior_sd_mm) enters the chi^2;
    the covariance is inflated by the fit's reduced chi^2 (the cornea is no exact conic)."""
    from scipy.optimize import least_squares

    a0, sd, cnt = ring_mean_radii(edges, principal, n_rings, n_meridians)
    # systematic floor: edge locations move with the image's blur, tone curve and JPEG
    # quality by ~0.1 px (more on the smallest ring); the fit must not hang on one ring
    spacing = float(np.nanmedian(np.diff(a0))) if np.isfinite(a0).sum() > 2 else 6.0
    sd = np.sqrt(sd**2 + (RING_RADIUS_FLOOR_SPACING * spacing) ** 2
                 + (RING_RADIUS_FLOOR_REL * a0) ** 2)
    use = np.isfinite(a0)  # (the device's first_feature has left the innermost out)
    if use.sum() < 6:
        raise UserError(f"only {int(use.sum())} ring(s) seen all around; the eye's distance "
                        "needs at least 6")
    prior = prior_sd_mm if prior_sd_mm > 0 else 1e3
    corr = np.zeros(n_rings)

    def resid(p):
        R, Q, shift = p
        m = ring_image_radii(exam_device(shift), R, Q)[:n_rings] + corr
        r = (m[use] - a0[use]) / sd[use]
        r = np.where(np.isfinite(r), r, 1e3)
        return np.concatenate([r, [shift / prior]])

    def solve(starts):
        best = None
        for s0 in starts:
            o = least_squares(resid, [7.8, -0.2, s0], bounds=([4.0, -4.0, -rng_mm],
                                                              [14.0, 3.0, rng_mm]),
                              x_scale=[0.1, 0.1, 0.5], diff_step=1e-4, loss="soft_l1",
                              f_scale=2.0)
            if best is None or o.cost < best.cost:
                best = o
        return best

    best = solve((0.0,))
    if abs(best.x[2]) > 0.3 * rng_mm:  # far from nominal: make sure it is no local minimum
        alt = solve((float(np.sign(best.x[2])) * 0.7 * rng_mm, -best.x[2]))
        if alt.cost < best.cost:
            best = alt
    # the target's tilt (a cornea off the cone's axis), to first order: the exact forward
    # solve's mean radii minus the coaxial ones at the fitted cornea, then one more fit
    c = tilt_correction_px(exam_device(best.x[2]), best.x[0], best.x[1])[:n_rings]
    if np.any(c != 0):
        corr = np.where(np.isfinite(c), c, 0.0)
        best = solve((best.x[2],))
    R, Q, shift = best.x
    J = best.jac
    dof = max(1, int(use.sum()) - 3)
    chi2_red = float(2 * best.cost / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * max(1.0, chi2_red)
        sd_shift = float(math.sqrt(max(cov[2, 2], 0.0)))
    except np.linalg.LinAlgError:
        sd_shift = float(prior)
    prof = {"rings": int(use.sum()), "conic_radius_mm": float(R), "conic_Q": float(Q),
            "chi2_reduced": chi2_red,
            "ring_radius_px": [None if not np.isfinite(v) else float(v) for v in a0],
            "residual_px": [float(v) for v in (best.fun[:-1] * sd[use])]}
    return float(shift), min(sd_shift, float(prior)), prof
