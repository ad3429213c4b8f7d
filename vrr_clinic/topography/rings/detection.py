"""Placido ring detection: reflex centre, polar resampling, sub-pixel edges, numbering.

Pipeline (:func:`detect_rings`):

1. **Grey image** — 8/16-bit or float, colour reduced to its highest-contrast channel.
2. **Coarse centre** — fast radial-symmetry voting (:func:`.kernels.radial_votes`) on a
   reduced image: every strong gradient votes along its gradient line; concentric ring
   edges agree on their common centre, lashes and the lid margin do not.
3. **Polar resampling** — ``n_meridians`` (>= 256) meridians, radius step ``dr_px`` (0.5 px),
   bicubic (``cv2.remap``).
4. **Edges** — a derivative-of-Gaussian along each meridian; local extrema of ``|D|`` above a
   noise-based threshold (Immerkær's noise estimate) with a Gaussian sub-sample fit; each
   candidate has a polarity (+1 dark->bright outward).
5. **Numbering** — clean prefixes (alternating polarity, regular spacing, starting at the
   first edge with the device's first polarity) seed each ring; rings are then tracked
   outward and around: each ring's radius is predicted per meridian from an angular
   running median of its accepted points (or from the previous ring plus the local spacing),
   and the candidate of the right polarity nearest the prediction within a third of the
   spacing is taken. Two passes; broken or hidden rings keep their numbers.
6. **Rejection** — points off the angular median by more than max(1 px, 4 MAD), in saturated
   (glint) zones, or with a weak edge are dropped (lashes, lid, glint, strut shadows).
7. **Centre refinement** — the centre is re-estimated as the centre of a circle fitted to
   the innermost edge, and steps 3-6 are repeated around it.

Each point gets a ``confidence`` (0-1) and ``sigma_px``, a 1-sigma radial position error
from the noise level and the sharpness of the edge (floor 0.02 px for interpolation).

The steps live in their own modules: :mod:`.image` (1), :mod:`.pattern` (2), :mod:`.edges`
(3-4), :mod:`.numbering` (5), :mod:`.rejection` (6); this module drives them (7) and holds
:class:`RingDetection`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from vrr_clinic.errors import UserError

from ..device import Device, load_device
from .edges import _edges, _polar, _polar_maps, curvature_bias_px
from .image import estimate_noise, load_image, to_gray
from .numbering import _number_rings
from .pattern import _locate_pattern
from .rejection import _glint_mask, _reject_disturbed_bands, _reject_off_ring

__all__ = ["RingDetection", "detect_rings", "load_image", "to_gray", "estimate_noise"]


@dataclass
class RingDetection:
    """Detected ring edges, indexed [ring k (device edge k), meridian m]."""

    center_px: tuple[float, float]
    angles_rad: np.ndarray  # (M,) counterclockwise from +x as seen in the image
    radius_px: np.ndarray  # (K, M) distance from center_px along the meridian; NaN = none
    confidence: np.ndarray  # (K, M) 0..1 (0 where missing)
    sigma_px: np.ndarray  # (K, M) 1-sigma radial error estimate (NaN where missing)
    polarity: np.ndarray  # (K,) +1 dark->bright outward, -1 bright->dark
    image_size_px: tuple[int, int]
    noise_sigma: float  # estimated image noise, relative to full scale
    seconds: float = 0.0
    device_name: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def found(self) -> np.ndarray:
        """Boolean mask, shape of ``radius_px``, of the ring points detected (finite radius)."""
        return np.isfinite(self.radius_px)

    @property
    def x_px(self) -> np.ndarray:
        """Image x (px) of every ring point: centre + radius cos(angle); NaN where not found."""
        return self.center_px[0] + self.radius_px * np.cos(self.angles_rad)[None, :]

    @property
    def y_px(self) -> np.ndarray:
        """Image y (px, down) of every ring point: centre - radius sin(angle); NaN where not
        found."""
        return self.center_px[1] - self.radius_px * np.sin(self.angles_rad)[None, :]

    @property
    def n_meridians(self) -> int:
        """Number of meridians sampled."""
        return int(self.angles_rad.size)

    @property
    def rings_detected(self) -> int:
        """Number of ring edges found on at least 10 % of the meridians."""
        return int((self.found.mean(axis=1) >= 0.10).sum())

    @property
    def coverage(self) -> float:
        """Found points / (device edges x meridians)."""
        return float(self.found.mean())

    @property
    def reflex_px(self) -> tuple[float, float]:
        """The reflex centre (px): centre of circles fitted to the innermost ring edges (the
        image of the camera in the corneal mirror); ``center_px`` when not available."""
        r = self.extra.get("reflex_px")
        return (float(r[0]), float(r[1])) if r is not None else self.center_px

    @property
    def ring_confidence(self) -> np.ndarray:
        """Confidence (0-1) of each ring edge (K,): the mean point confidence over all
        meridians (0 where not found), i.e. how completely and how cleanly it was seen."""
        return self.confidence.mean(axis=1)

    @property
    def overall_confidence(self) -> float:
        """One number (0-1) for the whole detection: the mean ring-edge confidence."""
        return float(self.ring_confidence.mean()) if self.confidence.size else 0.0

    @property
    def refusal(self) -> str | None:
        """Why the image holds no usable rings (one line), or None."""
        return self.extra.get("refusal")

    def rings_per_meridian(self) -> np.ndarray:
        """Number of rings found on each meridian, array (n_meridians,)."""
        return self.found.sum(axis=0)

    def points(self) -> list[dict]:
        """One dict per found point (ring, meridian, angle_deg, x_px, y_px, ...)."""
        out = []
        ks, ms = np.nonzero(self.found)
        x, y = self.x_px, self.y_px
        for k, m in zip(ks.tolist(), ms.tolist(), strict=True):
            out.append({
                "ring": k, "meridian": m, "angle_deg": math.degrees(self.angles_rad[m]),
                "x_px": float(x[k, m]), "y_px": float(y[k, m]),
                "radius_px": float(self.radius_px[k, m]), "polarity": int(self.polarity[k]),
                "confidence": float(self.confidence[k, m]),
                "sigma_px": float(self.sigma_px[k, m]),
            })
        return out

    def summary(self) -> dict:
        """JSON-ready summary: centre (px), rings detected, meridians, points, coverage,
        seconds, device, and per-meridian / sigma (px) statistics."""
        rpm = self.rings_per_meridian()
        return {
            "center_px": [float(self.center_px[0]), float(self.center_px[1])],
            "rings_detected": self.rings_detected,
            "meridians": self.n_meridians,
            "points": int(self.found.sum()),
            "coverage": self.coverage,
            "seconds": self.seconds,
            "device": self.device_name,
            "n_device_edges": int(self.radius_px.shape[0]),
            "rings_per_meridian_median": float(np.median(rpm)),
            "median_sigma_px": float(np.nanmedian(self.sigma_px)) if self.found.any() else None,
            "noise_sigma": self.noise_sigma,
            "blur_sigma_px": self.extra.get("blur_sigma_px"),
            "curvature_blur_sigma_px": self.extra.get("curvature_blur_sigma_px"),
            # set when a merged-mire photograph was read after undoing its blur
            "deconvolved_sigma_px": self.extra.get("deconvolved_sigma_px"),
            # a strongly blurred photograph's second, deconvolved reading against the first
            "deconvolution_check": self.extra.get("deconvolution_check"),
            "reflex_px": list(self.reflex_px),
            "confidence": self.overall_confidence,
            "ring_confidence": [round(float(v), 4) for v in self.ring_confidence],
            "pattern": self.extra.get("pattern"),
        }

    def write_csv(self, path) -> None:
        """Write one CSV row per point of :meth:`points` (ring, meridian, angle_deg, x_px, y_px,
        radius_px, polarity, confidence, sigma_px) to ``path``, atomically."""
        from vrr_clinic.atomic_write import atomic_path

        cols = ["ring", "meridian", "angle_deg", "x_px", "y_px", "radius_px", "polarity",
                "confidence", "sigma_px"]
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
            fh.write(",".join(cols) + "\n")
            for p in self.points():
                fh.write(",".join(f"{p[c]:.6f}" if isinstance(p[c], float) else str(p[c])
                                  for c in cols) + "\n")


def _fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Algebraic (Kasa) circle fit with two rounds of outlier rejection."""
    keep = np.isfinite(x) & np.isfinite(y)
    cx = cy = r = float("nan")
    for _ in range(3):
        if keep.sum() < 5:
            break
        A = np.column_stack([x[keep], y[keep], np.ones(keep.sum())])
        b = x[keep] ** 2 + y[keep] ** 2
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        cx, cy = sol[0] / 2, sol[1] / 2
        r = math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
        res = np.abs(np.hypot(x - cx, y - cy) - r)
        mad = np.median(res[keep]) + 1e-6
        keep = keep & (res < max(4 * 1.4826 * mad, 0.5))
    return cx, cy, r


def detect_rings(image, device: Device | str | None = None, n_meridians: int = 256,
                 dr_px: float = 0.5, sigma_px: float | None = None,
                 center_px: tuple[float, float] | None = None,
                 r_max_px: float | None = None, *, deconvolve: bool = True) -> RingDetection:
    """Detect and number Placido ring edges in ``image`` (path or array).

    No image scale is assumed: the reflex centre, the ring period, the central hole and the
    pattern's extent are found from the image (:func:`_locate_pattern`); the numbering
    starts at the first dark->bright edge around the central hole (the device's first
    edge). ``n_meridians``: meridians sampled (>= 8; 256 default, the CSO convention);
    ``dr_px``: radial sampling step; ``sigma_px``: derivative-of-Gaussian scale (default
    1.0 px, 0.8 px when rings are dense); ``center_px``: skip the centre search;
    ``r_max_px``: largest radius searched (default: 1.6 x the pattern's extent).

    An image without a usable ring pattern gives an empty detection whose
    ``extra["refusal"]`` says why (the CLI and the pipeline refuse it in one line).

    A strongly blurred photograph (measured edge blur above :data:`DECONV_MIN_BLUR_PX`) is
    read a second time after a Wiener deconvolution of that blur down to
    :data:`DECONV_TARGET_BLUR_PX` (:func:`deconvolve_gaussian`), and the two readings must
    number the rings alike where both measured them (:func:`numbering_disagreement`: at
    most :data:`DECONV_MAX_SLIPPED` of the shared points half a spacing apart;
    ``extra["deconvolution_check"]``). One refused because its narrow mires merged over a
    sector (:func:`unmeasured_sector_deg`) is replaced by the deconvolved reading when that
    passes every check and agrees (``extra["deconvolved_sigma_px"]``); one read as it is
    is kept as it is when they agree and refused when they do not. ``deconvolve=False``
    skips the second reading. A photograph blurred less is unchanged.
    """

    t0 = time.perf_counter()
    dev = load_device(device)
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        image = load_image(image)
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or min(arr.shape[:2]) < 32:
        raise UserError("image must be a 2-D grey or colour image of at least 32 x 32 px")
    if n_meridians < 8:
        raise UserError("n_meridians must be at least 8")
    gray_full = to_gray(arr)
    if not np.isfinite(gray_full).all():
        raise UserError("image contains non-finite values")
    H, W = gray_full.shape
    K = dev.n_edges
    polk = dev.edge_polarity
    angles = np.arange(n_meridians) * (2 * math.pi / n_meridians)

    def empty(reason: str) -> RingDetection:
        return RingDetection(
            center_px=((W - 1) / 2.0, (H - 1) / 2.0), angles_rad=angles,
            radius_px=np.full((K, n_meridians), np.nan), confidence=np.zeros((K, n_meridians)),
            sigma_px=np.full((K, n_meridians), np.nan), polarity=polk.copy(),
            image_size_px=(W, H), noise_sigma=estimate_noise(gray_full[::2, ::2]),
            seconds=time.perf_counter() - t0, device_name=dev.name,
            extra={"refusal": reason, "blur_sigma_px": None})

    if float(np.ptp(gray_full[::4, ::4])) < 0.02:
        return empty("the image is blank (no contrast)")
    loc = _locate_pattern(gray_full)
    if center_px is None and loc is None:
        return empty("no concentric ring pattern found (is this a Placido photograph?)")
    if loc is None:
        spacing, extent = 8.0, 0.4 * min(H, W)
    else:
        spacing, extent = loc.spacing_px, loc.extent_px
    c0 = center_px if center_px is not None else loc.center_px
    # work in a window around the pattern: everything beyond 1.6x its extent is not a ring
    reach = r_max_px if r_max_px is not None else 1.6 * extent + 8 * spacing + 16
    x0 = int(max(0, math.floor(c0[0] - reach - 8)))
    x1 = int(min(W, math.ceil(c0[0] + reach + 8)))
    y0 = int(max(0, math.floor(c0[1] - reach - 8)))
    y1 = int(min(H, math.ceil(c0[1] + reach + 8)))
    gray = np.ascontiguousarray(gray_full[y0:y1, x0:x1])
    noise = estimate_noise(gray)
    sat = _glint_mask(gray, spacing)
    cw = (c0[0] - x0, c0[1] - y0)
    # the edge filter's scale follows the rings' scale (a zoomed photograph has wider,
    # more blurred edges): 1 px at the SmartKC photographs' 6 px spacing, 0.8 px when dense
    # the edge filter's scale: on phone-resolution rings (4-16 px edge spacing) a quarter
    # of the spacing -- JPEG blocks and the mires' own texture make a 1 px filter see
    # spurious edges, and a filter that scales with the rings keeps a zoomed photograph's
    # band centres where the unzoomed one's are (the filter's pull between neighbouring
    # edges of unequal bands is then the same); 1 px on coarser rings (texture is small
    # against the bands there, and a blurred image gets a wider filter in the second pass
    # below); 0.8 px when very dense
    if sigma_px is not None:
        sg = sigma_px
    elif spacing < 4.0:
        sg = 0.8
    elif spacing < 16.0:
        sg = max(1.0, spacing / 4.0)
    else:
        sg = 1.0
    det = _detect_from(gray, sat, cw, angles, dr_px, sg, noise, K, polk, spacing,
                       reach, refine=center_px is None)
    if center_px is None and _off_hole(det[2], det[0], det[1], angles):
        # numbered about a point off the central hole's centre (a blurred photograph whose
        # inner mires merge: the innermost edge about a wrong origin pulls the centre
        # further off): start again from the dark hole's own centroid
        hc = _hole_centroid(gray, cw, spacing)
        if hc is not None:
            det_h = _detect_from(gray, sat, hc, angles, dr_px, sg, noise, K, polk, spacing,
                                 reach, refine=True)
            if not _off_hole(det_h[2], det_h[0], det_h[1], angles):
                det = det_h
    if sigma_px is None:
        # a blurred (zoomed, defocused) image: the edge filter follows the image's own edge
        # blur, measured from the first pass's peak widths
        sg2 = float(np.clip(0.9 * math.sqrt(det[6]), sg, min(4.0, max(sg, spacing / 3.0))))
        if sg2 > 1.15 * sg:
            det2 = _detect_from(gray, sat, (det[0], det[1]), angles, dr_px, sg2, noise, K,
                                polk, spacing, reach, refine=center_px is None)
            if np.isfinite(det2[2]).sum() > np.isfinite(det[2]).sum():
                det, sg = det2, sg2
    cx, cy, Rk, Sk, Qk, res, blur_var, cand = det
    blur_iso = cand.blur_var_isolated()
    Rk = _reject_off_ring(Rk, angles)
    cx, cy = cx + x0, cy + y0
    # the gradient maximum of a blurred curved edge sits s_b^2 / (2 r) inside the edge
    # (the factor 1/2 is exact to first order in s_b / r for a Gaussian blur, whatever the
    # edge filter's own scale; :func:`.edges.curvature_bias_px`): put it back, the rings
    # being near-circles about the centre. s_b is the image's own blur with the
    # neighbouring edges' overlap taken out (on rings 2-3 px apart the plain peak width
    # reads it up to 2x small, and the correction 4x small); the plain one where that
    # cannot be measured
    curv_var = blur_iso if np.isfinite(blur_iso) else blur_var
    Rk = Rk + curvature_bias_px(Rk, curv_var)
    found = np.isfinite(Rk)
    spacing_f = np.nanmedian(np.abs(np.diff(Rk, axis=0))) if found.sum() > 2 else 1.0
    with np.errstate(invalid="ignore"):
        conf = (1 - np.exp(-((Qk / 8.0) ** 2))) * np.exp(
            -0.5 * (np.nan_to_num(res, nan=0.0) / (0.15 * spacing_f + 1e-9)) ** 2)
    conf = np.where(found, conf, 0.0)
    Sk = np.where(found, Sk, np.nan)
    rc = _ring_center(Rk, cx, cy, angles)
    extra = {"blur_sigma_px": math.sqrt(blur_var),
             # the blur that sets the curvature correction
             "curvature_blur_sigma_px": math.sqrt(curv_var),
             # the reflex centre (circles fitted to the innermost edges); ``center_px`` is
             # the origin of the meridians, within a pixel or two of it
             "reflex_px": [float(cx), float(cy)] if rc is None else [rc[0], rc[1]],
             "pattern": None if loc is None else {
                 "center_px": list(loc.center_px), "spacing_px": loc.spacing_px,
                 "hole_px": loc.hole_px, "extent_px": loc.extent_px,
                 "support": loc.support, "vote_reduction": loc.factor,
                 "blur_px": loc.blur_px, "edge_filter_sigma_px": sg}}
    out = RingDetection(
        center_px=(cx, cy), angles_rad=angles, radius_px=Rk, confidence=conf, sigma_px=Sk,
        polarity=polk.copy(), image_size_px=(W, H), noise_sigma=noise,
        seconds=time.perf_counter() - t0, device_name=dev.name, extra=extra)
    if found.sum() < MIN_POINTS:
        out.extra["refusal"] = (f"only {int(found.sum())} ring-edge points found; not a usable "
                                "Placido image")
        return out
    gap = unmeasured_sector_deg(Rk)
    if gap > MAX_UNMEASURED_SECTOR_DEG:
        out.extra["refusal"] = (
            f"the middle rings are lost over {gap:.0f} degrees of meridians (at most "
            f"{MAX_UNMEASURED_SECTOR_DEG:.0f}; blurred or merged mires?): the Sim-K zone "
            "is not measured there; not a usable topography")
    s_b = math.sqrt(curv_var) if np.isfinite(curv_var) else 0.0
    if not deconvolve or s_b <= DECONV_MIN_BLUR_PX:
        return out
    # a strongly blurred photograph is read a second time with its blur undone down to a
    # sharp photograph's (the window only; the rest of the frame is left as it is): where
    # the narrow mires' two edges merged, the pattern's fundamental is still there
    s_d = math.sqrt(s_b * s_b - DECONV_TARGET_BLUR_PX**2)
    sharp = gray_full.copy()
    sharp[y0:y1, x0:x1] = deconvolve_gaussian(gray_full[y0:y1, x0:x1], s_d)
    again = detect_rings(sharp, dev, n_meridians, dr_px, sigma_px, center_px, r_max_px,
                         deconvolve=False)
    slipped, common = numbering_disagreement(again, out)
    shared = again.refusal is None and common >= DECONV_MIN_COMMON * again.found.sum()
    out.extra["deconvolution_check"] = {"measured_blur_px": s_b, "sigma_px": s_d,
                                        "slipped_fraction": slipped,
                                        "shared_points": common,
                                        "refusal": again.refusal}
    if out.refusal is None:
        # read as it is: the deconvolved reading only checks the numbering (on kc_eye_1
        # blurred by 2.75 px a misnumbered sector read K1 3.7 D flat, and the deconvolved
        # reading numbered 57 % of the shared points otherwise)
        if shared and slipped > DECONV_MAX_SLIPPED:
            out.extra["refusal"] = (
                f"two readings of this blurred photograph (as it is, and with its "
                f"{s_b:.1f} px blur undone) number {100 * slipped:.0f} % of their shared "
                "ring points differently: a sector is numbered one ring off in one of them; "
                "not a usable topography")
        return out
    if gap <= MAX_UNMEASURED_SECTOR_DEG:
        return out
    if shared and slipped <= DECONV_MAX_SLIPPED:
        again.extra["deconvolved_sigma_px"] = s_d
        again.extra["blur_before_deconvolution_px"] = s_b
        again.extra["deconvolution_check"] = dict(out.extra["deconvolution_check"])
        again.seconds = time.perf_counter() - t0
        return again
    out.extra["refusal"] = out.extra["refusal"].replace(
        "; not a usable topography",
        f" (deconvolved by {s_d:.1f} px: "
        + ("refused too" if again.refusal is not None else
           f"{100 * slipped:.0f} % of the shared ring points numbered otherwise"
           if slipped > DECONV_MAX_SLIPPED else "too few ring points shared")
        + "); not a usable topography")
    return out


#: the deconvolved reading must number the rings as the blurred one did where that one
#: measured them: at least this fraction of its points in common ...
DECONV_MIN_COMMON = 0.2
#: ... and at most this fraction of the common points half a ring spacing or more apart
DECONV_MAX_SLIPPED = 0.05


def numbering_disagreement(a: RingDetection, b: RingDetection) -> tuple[float, int]:
    """How differently two detections of one photograph number its rings: the fraction of
    the points both found (same edge, same meridian) whose radii differ by half a ring
    spacing or more, and how many points they share. ``b``'s radii are carried to ``a``'s
    origin to first order in the centres' offset (an origin far off makes the rings
    disagree, as it should: numbered about it the rings are not the same)."""
    a_ang = a.angles_rad
    if a.radius_px.shape != b.radius_px.shape or not np.allclose(a_ang, b.angles_rad):
        return 1.0, 0
    dx = b.center_px[0] - a.center_px[0]
    dy = b.center_px[1] - a.center_px[1]
    rb = b.radius_px + (dx * np.cos(a_ang) - dy * np.sin(a_ang))[None, :]
    both = np.isfinite(rb) & a.found
    n = int(both.sum())
    if n == 0:
        return 1.0, 0
    with np.errstate(invalid="ignore"):
        spacing = float(np.nanmedian(np.abs(np.diff(a.radius_px, axis=0))))
    slip = np.abs(a.radius_px[both] - rb[both]) >= 0.5 * spacing
    return float(slip.mean()), n


#: a photograph refused for merged mires is deconvolved when its measured edge blur
#: (``curvature_blur_sigma_px``) exceeds this (px) ...
DECONV_MIN_BLUR_PX = 1.5
#: ... down to this blur (px): what the sharp SmartKC photographs show (0.8-0.9 px)
DECONV_TARGET_BLUR_PX = 1.0
#: the Wiener filter's largest gain (it bounds the noise and JPEG artefacts amplified)
DECONV_MAX_GAIN = 10.0


def deconvolve_gaussian(gray: np.ndarray, sigma_px: float,
                        max_gain: float = DECONV_MAX_GAIN) -> np.ndarray:
    """``gray`` (2-D float) with a Gaussian blur of ``sigma_px`` undone by a Wiener filter
    G / (G^2 + lam), G = exp(-2 pi^2 sigma^2 f^2) the blur's transfer function and lam =
    1 / (2 max_gain)^2, so that no frequency is amplified more than ``max_gain`` times
    (the rings' fundamental, 9-12 px periods, is restored; what the blur took below the
    8-bit quantum is not). The frame is mirrored by 4 sigma at its borders first (the FFT's
    wrap-around would otherwise ring at them). float32, same shape."""
    g = np.asarray(gray, np.float64)
    pad = int(math.ceil(4 * sigma_px)) + 1
    p = np.pad(g, pad, mode="reflect")
    H, W = p.shape
    fy = np.fft.fftfreq(H)[:, None]
    fx = np.fft.rfftfreq(W)[None, :]
    G = np.exp(-2.0 * math.pi**2 * sigma_px**2 * (fx * fx + fy * fy))
    lam = 1.0 / (2.0 * max_gain) ** 2
    m = float(p.mean())
    out = np.fft.irfft2(np.fft.rfft2(p - m) * (G / (G * G + lam)), s=(H, W)) + m
    return out[pad:pad + g.shape[0], pad:pad + g.shape[1]].astype(np.float32)


#: widest sector (degrees) of meridians allowed without the middle ring edges; the SmartKC
#: strut hides 11-13 degrees of them on the real photographs
MAX_UNMEASURED_SECTOR_DEG = 60.0

#: the middle ring edges (0-based, the Sim-K zone and around it) and how many of them a
#: meridian needs to count as measured
_MIDDLE_EDGES = (4, 16)
_MIDDLE_NEED = 3


def unmeasured_sector_deg(radius_px: np.ndarray) -> float:
    """Widest run of consecutive meridians (degrees, circularly) on which fewer than 3 of
    edges 4-15 (the rings about the 3 mm Sim-K zone) are numbered. Where the inner mires merge
    (a strongly blurred photograph) such a sector keeps only the hole's edges, and a surface
    there would be extrapolated across it; 0 when every meridian is measured."""
    lo, hi = _MIDDLE_EDGES
    R = np.asarray(radius_px)
    M = R.shape[1]
    ok = np.isfinite(R[lo:hi]).sum(axis=0) >= _MIDDLE_NEED
    if ok.all():
        return 0.0
    if not ok.any():
        return 360.0
    miss = np.roll(~ok, -int(np.argmax(ok)))  # starts on a measured meridian
    best = run = 0
    for v in miss:
        run = run + 1 if v else 0
        best = max(best, run)
    return best * 360.0 / M


#: fewer numbered ring-edge points than this: no usable rings
MIN_POINTS = 50


def _ring_center(Rk, cx, cy, angles) -> tuple[float, float] | None:
    """Centre of the innermost ring edges (the reflex of the camera): the median of the
    centres of circles fitted to the three innermost edges, or the innermost one alone when
    it agrees with them within 0.5 px; None if no edge covers a quarter of the meridians."""
    K, M = Rk.shape
    cs = []
    for k in range(min(3, K)):
        ok = np.isfinite(Rk[k])
        if ok.sum() >= max(8, M // 4):
            xs = cx + Rk[k, ok] * np.cos(angles[ok])
            ys = cy - Rk[k, ok] * np.sin(angles[ok])
            fx, fy, _ = _fit_circle(xs, ys)
            if np.isfinite(fx):
                cs.append((fx, fy))
    if not cs:
        return None
    newc = (float(np.median([q[0] for q in cs])), float(np.median([q[1] for q in cs])))
    if len(cs) >= 2 and math.hypot(cs[0][0] - newc[0], cs[0][1] - newc[1]) < 0.5:
        newc = cs[0]  # the innermost edge alone defines the reflex best when consistent
    return newc


def _off_hole(Rk, cx, cy, angles) -> bool:
    """Whether the centre of the circle through the innermost edge (the central hole's
    rim) is off the meridians' origin by more than max(1 px, a quarter of its radius):
    then the rings were not numbered about the reflex."""
    ok0 = np.isfinite(Rk[0])
    if ok0.sum() < max(8, angles.size // 4):
        return False
    fx, fy, fr = _fit_circle(cx + Rk[0, ok0] * np.cos(angles[ok0]),
                             cy - Rk[0, ok0] * np.sin(angles[ok0]))
    if not np.isfinite(fx):
        return False
    return math.hypot(fx - cx, fy - cy) > max(1.0, 0.25 * fr)


def _hole_centroid(gray, c, spacing_px: float) -> tuple[float, float] | None:
    """Centroid of the dark central hole nearest ``c``: the image smoothed at half the ring
    spacing, its darkest point within 3 spacings of ``c``, and the connected region around
    it darker than halfway to the median of the window; None if that region is not a
    compact blob (larger than the window's inner half)."""
    import cv2

    H, W = gray.shape
    w = int(math.ceil(6 * spacing_px)) + 4
    x0, y0 = max(0, int(c[0]) - w), max(0, int(c[1]) - w)
    x1, y1 = min(W, int(c[0]) + w + 1), min(H, int(c[1]) + w + 1)
    win = np.ascontiguousarray(gray[y0:y1, x0:x1], np.float32)
    if min(win.shape) < 8:
        return None
    sm = cv2.GaussianBlur(win, (0, 0), max(1.0, 0.5 * spacing_px))
    yy, xx = np.mgrid[0:sm.shape[0], 0:sm.shape[1]]
    near = np.hypot(xx + x0 - c[0], yy + y0 - c[1]) <= 3 * spacing_px
    if not near.any():
        return None
    i = int(np.argmin(np.where(near, sm, np.inf)))
    my, mx = divmod(i, sm.shape[1])
    thr = 0.5 * (float(sm[my, mx]) + float(np.median(sm)))
    n, lab = cv2.connectedComponents((sm < thr).astype(np.uint8), connectivity=8)
    blob = lab == lab[my, mx]
    if blob.sum() > 0.25 * blob.size or blob[0].any() or blob[-1].any() \
            or blob[:, 0].any() or blob[:, -1].any():
        return None
    wgt = (thr - sm) * blob
    return (float((wgt * xx).sum() / wgt.sum()) + x0, float((wgt * yy).sum() / wgt.sum()) + y0)


def _detect_from(gray, sat, c, angles, dr_px, sg, noise, K, polk, spacing_exp, r_max_px,
                 refine: bool, n_iter: int = 6):
    """Polar sampling, edges, numbering and rejection around ``c``; with ``refine`` the
    centre is moved to the centre of a circle fitted to the innermost edge and the
    detection repeated (up to ``n_iter`` times, until it moves < 0.05 px)."""
    import cv2

    H, W = gray.shape
    n_meridians = angles.size
    r_min = 2.0
    det = None
    off_hole = False
    for it in range(n_iter):
        cx, cy = float(c[0]), float(c[1])
        rmax = r_max_px or max(math.hypot(max(cx, W - cx), max(cy, H - cy)), 8.0)
        n_r = int(rmax / dr_px)
        P, valid, r = _polar(gray, (cx, cy), angles, r_min, dr_px, n_r)
        satp = cv2.remap(sat.astype(np.float32), *_polar_maps((cx, cy), angles, r),
                         cv2.INTER_NEAREST) > 0.5
        cand, nd, blur_var = _edges(P, valid, r, dr_px, sg, noise, satp, 0.05)
        Rk, Sk, Qk, res = _number_rings(cand, K, polk, r_min + 1.0, n_meridians,
                                        spacing_exp)
        Rk = _reject_disturbed_bands(P, valid, r_min, dr_px, Rk, polk, sg, n_meridians)
        Sk = np.where(np.isfinite(Rk), Sk, np.nan)
        cur = (cx, cy, Rk, Sk, Qk, res, blur_var, cand)
        if (det is not None and not off_hole
                and np.isfinite(Rk).sum() < 0.95 * np.isfinite(det[2]).sum()):
            break  # the move made the detection worse: keep the previous one
        det = cur
        if not refine or it == n_iter - 1:
            break
        newc = _ring_center(Rk, cx, cy, angles)
        if newc is None:
            break
        move = math.hypot(newc[0] - cx, newc[1] - cy)
        if move < 0.05:
            break
        # numbered about an origin a quarter of the central hole's radius or more off the
        # hole's own centre (the innermost edge's circle), the rings are not the pattern's
        # circles about the reflex: a blurred photograph numbered so can count more points
        # (a whole sector one ring off) than about the right centre, so the count does not
        # judge that move
        ok0 = np.isfinite(Rk[0])
        hole = float(np.median(Rk[0, ok0])) if ok0.any() else 0.0
        off_hole = move > max(1.0, 0.25 * hole)
        c = newc
    return det


