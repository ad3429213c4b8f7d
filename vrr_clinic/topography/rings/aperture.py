"""The Placido target's front opening, seen directly by the camera around the eye.

A hand-held cone (SmartKC) shows the eye through its wide end: a dark disc (the eye and the
lids) inside the brightly lit cone wall. Its edge is an object of known size at a known
depth (the device file's ``[aperture]``), in every photograph whatever the phone's zoom, so
it fixes the exam's magnification (:mod:`vrr_clinic.topography.reconstruct.exam`); its
centre is where the cone's axis meets the image.

:func:`detect_aperture`: along rays from the reflex centre, the strongest dark -> bright
rises (outward) beyond the ring pattern are candidates; the circle through the most rays'
candidates (RANSAC) is the rim; each of its points is then located to sub-pixel at full
resolution by a derivative-of-Gaussian peak (parabola through the three samples around
it), and a circle fitted to them by least squares with iterative rejection of points off
it (lashes, a lid or skin in front of the rim, the frame's border). Rays that leave
the image are dropped, so off-centre and cropped frames work as long as a third of the rim
is in view.

The opening is not quite round as the camera sees it: a device file may state its
out-of-roundness, a 2nd harmonic of the image radius calibrated on full rims
(:class:`RimShape`; SmartKC: 0.46 % at 42 deg on both sample photographs). A full rim
averages it out; a partial one, fitted as a circle with a free centre, takes part of it as a
shorter or longer radius (a half arc of either SmartKC photograph: 0.7-0.8 % short). With
the shape known the partial arc is fitted as that shape (:func:`_fit_circle_robust`'s
``shape``), and its radius carries the calibration's sigma instead of the circle's
partial-arc allowance. The harmonic's axis is fixed to the camera (the cone is clipped to
the phone), so it follows the frame: :func:`rim_shape_for_frame` turns it by 90 deg for a
frame turned from the capture's portrait to landscape (a 2nd harmonic does not tell +90
from -90 deg), and gives None -- the circle, as without a calibration -- for a square
frame, whose orientation is unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ApertureCircle", "RimShape", "detect_aperture", "rim_shape_for_frame"]

#: the rim must be seen on at least this fraction of its circumference, in at least three
#: of its four quadrants (a frame that cuts the rim on all four sides leaves arcs near its
#: corners: about a quarter of the circle, well spread)
MIN_ARC_FRACTION = 0.2
MIN_QUADRANTS = 3
#: a rim fit whose residual RMS exceeds this fraction of its radius is no circle
MAX_RMS_REL = 0.01
#: relative 1-sigma of the radius from the rim's out-of-roundness, per missing arc fraction
PARTIAL_ARC_SD_REL = 0.015


#: a frame whose sides differ by less than this fraction has no known orientation
SQUARE_FRAME_REL = 0.02


@dataclass(frozen=True)
class RimShape:
    """The rim's calibrated out-of-roundness in one image frame: its image radius is
    ``R (1 + amplitude_rel cos 2(phi - axis))``, ``phi`` counter-clockwise from the image's +x
    axis with y up, ``axis_deg`` the direction of the longest radius; with the 1-sigma of
    each (the device file's ``[aperture]`` ``out_of_round_*``)."""

    amplitude_rel: float
    axis_deg: float
    amplitude_sd_rel: float = 0.0
    axis_sd_deg: float = 0.0

    def turned(self, angle_deg: float) -> RimShape:
        """The same shape in a frame turned counter-clockwise by ``angle_deg``."""
        return RimShape(self.amplitude_rel, (self.axis_deg + angle_deg) % 180.0,
                        self.amplitude_sd_rel, self.axis_sd_deg)

    def to_json(self) -> dict:
        """JSON-ready dict."""
        return {"amplitude_rel": float(self.amplitude_rel), "axis_deg": float(self.axis_deg),
                "amplitude_sd_rel": float(self.amplitude_sd_rel),
                "axis_sd_deg": float(self.axis_sd_deg)}


def rim_shape_for_frame(device, width_px: int, height_px: int) -> RimShape | None:
    """The device's calibrated rim shape (``device.aperture_out_of_round_*``, stated in its
    camera's frame as captured) in a ``width_px`` x ``height_px`` image, or None when the
    device states none or the frame's orientation is unknown.

    The shape is fixed to the camera, so what matters is how the image's frame lies against
    the capture's: a frame whose longer side is the capture's longer side is taken as
    captured (a crop, a zoom, a resize keep it; a rotation by a few degrees in the frame
    moves the axis by as much, which on a half arc costs far less than the circle's bias:
    docs/bench/topography-rings.md); one turned to the other orientation is the capture
    turned by 90 deg (a photograph saved sideways); a square one (either sides' ratio, or a
    square sensor) is not known: None."""
    rel = float(getattr(device, "aperture_out_of_round_rel", 0.0) or 0.0)
    if rel <= 0.0:
        return None
    cam = device.camera
    cw, ch = int(cam.width_px), int(cam.height_px)
    w, h = int(width_px), int(height_px)
    if abs(cw - ch) <= SQUARE_FRAME_REL * max(cw, ch) or \
            abs(w - h) <= SQUARE_FRAME_REL * max(w, h):
        return None
    shape = RimShape(rel, float(device.aperture_out_of_round_axis_deg),
                     float(device.aperture_out_of_round_rel_sd),
                     float(device.aperture_out_of_round_axis_sd_deg))
    return shape if (cw > ch) == (w > h) else shape.turned(90.0)


@dataclass
class ApertureCircle:
    """The front opening's image: ``center_px`` (x, y), ``radius_px`` with its 1-sigma
    ``radius_sd_px`` (from the fit's residuals, inflated for their correlation along the
    rim; plus, for a partial arc, the circle's allowance for the rim's out-of-roundness or,
    fitted with a known ``shape``, that shape's calibration sigma), the residual ``rms_px``,
    the number of edge points kept and the fraction of the circumference they cover."""

    center_px: tuple[float, float]
    radius_px: float
    radius_sd_px: float
    rms_px: float
    n_points: int
    arc_fraction: float
    #: the rim's edge points kept by the fit (image x, y in px), for checks against them
    x_px: np.ndarray | None = field(default=None, repr=False, compare=False)
    y_px: np.ndarray | None = field(default=None, repr=False, compare=False)
    #: the calibrated out-of-roundness the fit took as known (in this image's frame), or
    #: None: fitted as a circle
    shape: RimShape | None = None

    def to_json(self) -> dict:
        """JSON-ready dict."""
        return {"center_px": [float(self.center_px[0]), float(self.center_px[1])],
                "radius_px": float(self.radius_px), "radius_sd_px": float(self.radius_sd_px),
                "rms_px": float(self.rms_px), "n_points": int(self.n_points),
                "arc_fraction": float(self.arc_fraction),
                "shape": None if self.shape is None else self.shape.to_json()}


def _shape_residual(x, y, cx, cy, r, shape: RimShape | None):
    """Radial residuals of points (x, y) against the rim (cx, cy, r) of ``shape`` (None: a
    circle), and their Jacobian (n, 3) in (cx, cy, r)."""
    dx, dy = x - cx, y - cy
    d = np.hypot(dx, dy)
    if shape is None:
        return d - r, np.column_stack([-dx / d, -dy / d, -np.ones(d.size)])
    a, th = shape.amplitude_rel, math.radians(shape.axis_deg)
    u, v = dx, -dy  # y up
    ang = 2.0 * (np.arctan2(v, u) - th)
    g = -2.0 * r * a * np.sin(ang)  # d(model)/d(phi); d(phi)/d(cx) = v/d^2, d(cy) = u/d^2
    d2 = d * d
    J = np.column_stack([-u / d - g * v / d2, v / d - g * u / d2, -(1.0 + a * np.cos(ang))])
    return d - r * (1.0 + a * np.cos(ang)), J


def _fit_circle_robust(x, y, n_iter: int = 6, shape: RimShape | None = None):
    """Algebraic circle fit, refined by Gauss-Newton on the geometric distance, with points
    beyond 3 robust SDs (at least 2 px) of the circle rejected at each round. With
    ``shape`` the points the circle kept are then fitted as that known out-of-roundness
    about a free centre and radius (``r`` its mean radius: the harmonic averages out over a
    full turn). The rejection stays the circle's: the harmonic (under 3 px on SmartKC) is
    well inside its 3 robust SDs, and a full rim keeps the same points either way. Returns
    (cx, cy, r, keep)."""
    keep = np.isfinite(x) & np.isfinite(y)
    cx = cy = r = float("nan")
    for _ in range(n_iter):
        if keep.sum() < 8:
            return cx, cy, r, keep
        xs, ys = x[keep], y[keep]
        A = np.column_stack([xs, ys, np.ones(xs.size)])
        sol, *_ = np.linalg.lstsq(A, xs * xs + ys * ys, rcond=None)
        cx, cy = sol[0] / 2, sol[1] / 2
        r = math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
        for _ in range(5):  # geometric refinement
            res, J = _shape_residual(xs, ys, cx, cy, r, None)
            step, *_ = np.linalg.lstsq(J, -res, rcond=None)
            cx, cy, r = cx + step[0], cy + step[1], r + step[2]
        res_all = np.hypot(x - cx, y - cy) - r
        mad = 1.4826 * float(np.median(np.abs(res_all[keep]))) + 1e-9
        new = np.isfinite(res_all) & (np.abs(res_all) < max(3.0 * mad, 2.0))
        if np.array_equal(new, keep):
            break
        keep = new
    if shape is not None and keep.sum() >= 8:
        xs, ys = x[keep], y[keep]
        for _ in range(10):  # from the circle: the harmonic is a small change
            res, J = _shape_residual(xs, ys, cx, cy, r, shape)
            step, *_ = np.linalg.lstsq(J, -res, rcond=None)
            cx, cy, r = cx + step[0], cy + step[1], r + step[2]
            if float(np.max(np.abs(step))) < 1e-7:
                break
    return cx, cy, r, keep


def _ransac_circle(ang, cand_r, cand_w, tol, rng, n_iter: int = 400):
    """The circle (about any centre) through the most rays' candidates: ``cand_r`` (rays, C)
    candidate radii along each ray from the pattern centre (NaN = none), ``cand_w`` their
    strengths. Returns (cx, cy, r) relative to the rays' origin, or None."""
    n, C = cand_r.shape
    has = np.isfinite(cand_r).any(axis=1)
    rays = np.flatnonzero(has)
    if rays.size < 8:
        return None
    ca, sa = np.cos(ang), np.sin(ang)
    X = ca[:, None] * cand_r
    Y = sa[:, None] * cand_r
    best, best_score = None, -1.0
    for _ in range(n_iter):
        i = rng.choice(rays, 3, replace=False)
        if np.ptp(np.sort(ang[i])) < 0.5:
            continue
        pts = []
        for k in i:
            ok = np.flatnonzero(np.isfinite(cand_r[k]))
            c = ok[rng.integers(ok.size)]
            pts.append((X[k, c], Y[k, c]))
        (x1, y1), (x2, y2), (x3, y3) = pts
        d = 2 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
        if abs(d) < 1e-9:
            continue
        s1, s2, s3 = x1 * x1 + y1 * y1, x2 * x2 + y2 * y2, x3 * x3 + y3 * y3
        ux = (s1 * (y2 - y3) + s2 * (y3 - y1) + s3 * (y1 - y2)) / d
        uy = (s1 * (x3 - x2) + s2 * (x1 - x3) + s3 * (x2 - x1)) / d
        r = math.hypot(x1 - ux, y1 - uy)
        res = np.abs(np.hypot(X - ux, Y - uy) - r)
        hit = np.nan_to_num(res, nan=np.inf) < tol
        score = float(np.sum(np.max(np.where(hit, cand_w, 0.0), axis=1)))
        if score > best_score:
            best, best_score = (ux, uy, r), score
    return best


def detect_aperture(gray: np.ndarray, reflex_px, pattern_extent_px: float,
                    spacing_px: float | None = None, n_rays: int = 360,
                    shape: RimShape | None = None) -> ApertureCircle | None:
    """Find the target's front opening around the ring pattern (see the module docstring).

    ``gray``: the grey image (float, 0-1) the rings were found in; ``reflex_px``: the ring
    pattern's centre; ``pattern_extent_px`` / ``spacing_px``: the pattern's outer radius and
    edge spacing (the rim is searched beyond 60 spacings and 1.5 extents: the SmartKC rim
    lies 80-120 spacings out, the limbus 35-45). Candidates are
    the four strongest rises along each ray; the circle through most rays wins (RANSAC: a
    strong complete rim beats the limbus or a lid margin, which lashes and lids interrupt;
    and a circle well outside it seen on a third of the rays wins over it: the opening frames
    the eye); on each ray the strongest rise near that circle is then taken. None
    when no circle covering a third of the rays is found. ``shape``: the rim's known
    out-of-roundness in this frame (:func:`rim_shape_for_frame`), fitted as known; None: a
    circle."""
    import cv2
    from scipy.ndimage import gaussian_filter1d

    H, W = gray.shape
    cx0, cy0 = float(reflex_px[0]), float(reflex_px[1])
    sp = spacing_px if spacing_px else pattern_extent_px / 20.0
    r_lo = max(60.0 * sp, 1.5 * pattern_extent_px)
    r_hi = 0.5 * math.hypot(H, W)
    if not r_hi > r_lo > 0:
        return None
    # the rim is a large, soft edge: find it on a reduced image, refine at full resolution
    f = int(max(1, min(4, r_lo // 150)))
    small = cv2.resize(gray, (W // f, H // f), interpolation=cv2.INTER_AREA) if f > 1 else gray
    ang = np.arange(n_rays) * (2 * math.pi / n_rays)
    ca, sa = np.cos(ang), np.sin(ang)
    rr = np.arange(r_lo / f, r_hi / f, 1.0)
    if rr.size < 8:
        return None
    X = ((cx0 + 0.5) / f - 0.5 + ca[:, None] * rr[None, :]).astype(np.float32)
    Y = ((cy0 + 0.5) / f - 0.5 - sa[:, None] * rr[None, :]).astype(np.float32)
    inside = (X >= 2) & (X <= small.shape[1] - 3) & (Y >= 2) & (Y <= small.shape[0] - 3)
    P = cv2.remap(small, X, Y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    D = gaussian_filter1d(P.astype(np.float64), 2.0, axis=1, order=1)
    D = np.where(inside, D, 0.0)
    # candidates: the 4 strongest local maxima of the rise on each ray
    locmax = np.zeros_like(D, bool)
    locmax[:, 1:-1] = (D[:, 1:-1] > D[:, :-2]) & (D[:, 1:-1] >= D[:, 2:]) & (D[:, 1:-1] > 0)
    Dm = np.where(locmax, D, 0.0)
    idx = np.argsort(-Dm, axis=1)[:, :4]
    w = np.take_along_axis(Dm, idx, axis=1)
    strong = w > 0.25 * np.median(w[:, 0][w[:, 0] > 0]) if (w[:, 0] > 0).any() else w > 0
    cand_r = np.where(strong, rr[idx], np.nan)
    cand_w = np.where(strong, w, 0.0)
    rng = np.random.default_rng(0)
    fit = _ransac_circle(ang, cand_r, cand_w, 2.5, rng)
    if fit is None:
        return None
    # the opening frames everything else: a circle well outside the best one, seen on a
    # third of the rays, is the rim (the best one being a lid margin or the limbus, when
    # the frame cuts the rim)
    for _ in range(2):
        ux, uy, rc = fit
        dist = np.hypot(ca[:, None] * cand_r - ux, sa[:, None] * cand_r - uy)
        outer = np.where(dist > 1.15 * rc, cand_r, np.nan)
        if np.isfinite(outer).any(axis=1).sum() < MIN_ARC_FRACTION * n_rays:
            break
        f2 = _ransac_circle(ang, outer, np.where(np.isfinite(outer), cand_w, 0.0), 2.5, rng)
        if f2 is None:
            break
        hit = np.abs(np.hypot(ca[:, None] * outer - f2[0], sa[:, None] * outer - f2[1])
                     - f2[2])
        if (np.nan_to_num(hit, nan=np.inf) < 2.5).any(axis=1).sum() < MIN_ARC_FRACTION * n_rays:
            break
        fit = f2
    ux, uy, rc = fit
    # per ray: the strongest rise within 6 samples of the RANSAC circle
    b = ca * ux + sa * uy
    disc = b * b - (ux * ux + uy * uy - rc * rc)
    r_exp = b + np.sqrt(np.maximum(disc, 0.0))
    jj = np.clip(np.rint((r_exp - rr[0]) / 1.0).astype(int), 0, rr.size - 1)
    win = np.arange(-6, 7)
    cols = np.clip(jj[:, None] + win[None, :], 0, rr.size - 1)
    Dw = np.take_along_axis(D, cols, axis=1)
    k = np.argmax(Dw, axis=1)
    peak = Dw[np.arange(n_rays), k]
    ok_peak = peak > 0
    good = (disc > 0) & ok_peak & (peak > 0.3 * np.median(peak[ok_peak] if ok_peak.any()
                                                             else [0.0]))
    good &= inside[np.arange(n_rays), cols[np.arange(n_rays), k]]
    if good.sum() < MIN_ARC_FRACTION * n_rays:
        return None
    r_coarse = np.where(good, rr[cols[np.arange(n_rays), k]] * f, np.nan)
    # full-resolution refinement in a +-3 px (coarse) window
    half = 4.0 * f
    rf = np.arange(-half, half + 0.25, 0.25)
    Rf = np.nan_to_num(r_coarse, nan=0.0)[:, None] + rf[None, :]
    Xf = (cx0 + ca[:, None] * Rf).astype(np.float32)
    Yf = (cy0 - sa[:, None] * Rf).astype(np.float32)
    okf = (Xf >= 1) & (Xf <= W - 2) & (Yf >= 1) & (Yf <= H - 2)
    Pf = cv2.remap(gray, Xf, Yf, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    Df = gaussian_filter1d(Pf.astype(np.float64), 1.5 / 0.25, axis=1, order=1)
    jf = np.argmax(np.where(okf, Df, -np.inf), axis=1)
    jf = np.clip(jf, 1, rf.size - 2)
    a, b, c = (Df[np.arange(n_rays), jf - 1], Df[np.arange(n_rays), jf],
               Df[np.arange(n_rays), jf + 1])
    den = a - 2 * b + c
    off = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    r_edge = r_coarse + rf[jf] + np.clip(off, -0.5, 0.5) * 0.25
    good &= okf.all(axis=1) & np.isfinite(r_edge)
    x = np.where(good, cx0 + ca * r_edge, np.nan)
    y = np.where(good, cy0 - sa * r_edge, np.nan)
    cx, cy, r, keep = _fit_circle_robust(x, y, shape=shape)
    if not np.isfinite(r) or keep.sum() < MIN_ARC_FRACTION * n_rays:
        return None
    res, J = _shape_residual(x[keep], y[keep], cx, cy, r, shape)
    rms = float(np.sqrt(np.mean(res**2)))
    # arc covered: the fraction of 5-degree sectors (about the circle's centre) with points
    phi = np.mod(np.arctan2(-(y[keep] - cy), x[keep] - cx), 2 * math.pi)
    arc = float(np.unique((phi / (2 * math.pi) * 72).astype(int)).size / 72.0)
    quadrants = np.unique((phi / (0.5 * math.pi)).astype(int) % 4).size
    if arc < MIN_ARC_FRACTION or quadrants < MIN_QUADRANTS:
        return None
    if rms > MAX_RMS_REL * r:
        # no circle: arcs of other edges (the lit cone wall, the frame's border) strung
        # together when the rim itself is out of the frame (1.5-1.7 % of the radius on the
        # sample photographs zoomed 1.6x, against 0.3-0.45 % for the rim itself)
        return None
    # residuals are correlated along the rim (its shape, a lid in front of it): count one
    # independent point per 10 degrees of covered arc; a partial arc adds the rim's own
    # out-of-roundness, which a full circle averages out (a half arc of either SmartKC
    # photograph, cropped off-centre, reads the radius 0.7-0.8 % small)
    n_eff = max(3.0, 36.0 * arc)
    if shape is None:
        sd = math.hypot(rms / math.sqrt(n_eff), PARTIAL_ARC_SD_REL * (1.0 - arc) * r)
    else:
        sd = math.hypot(_fit_radius_sd(J, rms, n_eff), _shape_radius_sd(J, x[keep], y[keep],
                                                                      cx, cy, r, shape))
    return ApertureCircle((float(cx), float(cy)), float(r), float(sd), rms, int(keep.sum()),
                          arc, x[keep].copy(), y[keep].copy(), shape)


def _fit_radius_sd(J, rms: float, n_eff: float) -> float:
    """1 sigma of the fitted radius from the residuals: the least-squares covariance of
    (cx, cy, r), its points counted as ``n_eff`` independent ones (residuals are correlated
    along the rim). On a full rim this is rms / sqrt(n_eff); on a partial arc the centre
    and the radius trade against each other and it grows (2.3 x on a half arc)."""
    JtJ = J.T @ J
    try:
        var = float(np.linalg.inv(JtJ)[2, 2])
    except np.linalg.LinAlgError:
        return float("inf")
    return rms * math.sqrt(max(var, 0.0) * J.shape[0] / n_eff)


def _shape_radius_sd(J, x, y, cx, cy, r, shape: RimShape) -> float:
    """1 sigma of the fitted radius from the shape's calibration: the radius change a
    1-sigma change of the harmonic's amplitude, and of its axis, makes on these points
    (linearised: the radial change projected on the fit's (cx, cy, r) directions). Zero on
    a full, evenly sampled rim; on a half arc about 1.6 x the amplitude's sigma."""
    phi = np.arctan2(-(y - cy), x - cx)
    ang = 2.0 * (phi - math.radians(shape.axis_deg))
    dh_a = r * np.cos(ang) * shape.amplitude_sd_rel
    dh_t = 2.0 * r * shape.amplitude_rel * np.sin(ang) * math.radians(shape.axis_sd_deg)
    out = 0.0
    for dh in (dh_a, dh_t):
        # a radial change dh moves the fitted (cx, cy, r) by the least-squares step that
        # absorbs it: residual d - model grows by -dh, so the step solves J step = dh
        step, *_ = np.linalg.lstsq(J, dh, rcond=None)
        out = math.hypot(out, float(step[2]))
    return out
