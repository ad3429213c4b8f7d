"""Placido ring detection: reflex centre, polar resampling, sub-pixel edges, numbering.

Pipeline (:func:`detect_rings`):

1. **Grey image** — 8/16-bit or float, colour reduced to its highest-contrast channel.
2. **Coarse centre** — fast radial-symmetry voting (:func:`.rings_kernels.radial_votes`) on a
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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import UserError
from .device import Device, load_device
from .rings_kernels import edge_peaks, radial_votes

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
        return np.isfinite(self.radius_px)

    @property
    def x_px(self) -> np.ndarray:
        return self.center_px[0] + self.radius_px * np.cos(self.angles_rad)[None, :]

    @property
    def y_px(self) -> np.ndarray:
        return self.center_px[1] - self.radius_px * np.sin(self.angles_rad)[None, :]

    @property
    def n_meridians(self) -> int:
        return int(self.angles_rad.size)

    @property
    def rings_detected(self) -> int:
        """Number of ring edges found on at least 10 % of the meridians."""
        return int((self.found.mean(axis=1) >= 0.10).sum())

    @property
    def coverage(self) -> float:
        """Found points / (device edges x meridians)."""
        return float(self.found.mean())

    def rings_per_meridian(self) -> np.ndarray:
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
        }

    def write_csv(self, path) -> None:
        from ..errors import atomic_path

        cols = ["ring", "meridian", "angle_deg", "x_px", "y_px", "radius_px", "polarity",
                "confidence", "sigma_px"]
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
            fh.write(",".join(cols) + "\n")
            for p in self.points():
                fh.write(",".join(f"{p[c]:.6f}" if isinstance(p[c], float) else str(p[c])
                                  for c in cols) + "\n")


# ------------------------------------------------------------------------------ image I/O
def load_image(path) -> np.ndarray:
    """Read an image file (PNG/JPEG/TIFF, 8 or 16 bit, grey or colour) -> ndarray."""
    import cv2

    from ..errors import require_file

    p = require_file(path, "image")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UserError(f"cannot read image (corrupt or unsupported format): {p}")
    return img


def to_gray(img: np.ndarray) -> np.ndarray:
    """float32 image in [0, 1]; colour -> the channel with the strongest fine detail."""
    import cv2

    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[:, :, :3]
    if a.dtype == np.uint8:
        scale = 255.0
    elif a.dtype == np.uint16:
        scale = 65535.0
    else:
        scale = max(1.0, float(np.nanmax(a))) if a.size else 1.0
    a = a.astype(np.float32) / np.float32(scale)
    if a.ndim == 3:
        H, W = a.shape[:2]
        c = a[H // 4: 3 * H // 4, W // 4: 3 * W // 4]
        best, score = 0, -1.0
        for ch in range(a.shape[2]):
            lap = cv2.Laplacian(np.ascontiguousarray(c[:, :, ch]), cv2.CV_32F, ksize=3)
            sc = float(np.mean(np.abs(lap)))
            if sc > score:
                best, score = ch, sc
        a = np.ascontiguousarray(a[:, :, best])
    if a.ndim != 2:
        raise UserError("image must be a 2-D grey or colour image")
    return a


def estimate_noise(gray: np.ndarray) -> float:
    """Immerkær (1996) fast noise sigma, robust version (median of |Laplacian mask|)."""
    import cv2

    k = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(gray, cv2.CV_32F, k)[1:-1, 1:-1]
    # the median is robust to the ring edges (a minority of pixels); 0.6745 MAD -> sigma
    return float(np.median(np.abs(r)) / 0.6745 / 6.0)


# ------------------------------------------------------------------------------ centre
def _coarse_center(gray: np.ndarray) -> tuple[float, float]:
    import cv2

    H, W = gray.shape
    f = max(1, int(math.ceil(max(H, W) / 600)))
    small = cv2.resize(gray, (W // f, H // f), interpolation=cv2.INTER_AREA) if f > 1 else gray
    sm = cv2.GaussianBlur(small, (0, 0), 1.0)
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    h, w = sm.shape
    thr = float(np.percentile(mag, 90))
    n_strong = int((mag >= thr).sum())
    stride = max(1, int(math.sqrt(n_strong / 25000.0)))
    acc = np.zeros_like(sm, dtype=np.float32)
    r_max = int(0.35 * min(h, w))
    radial_votes(gx, gy, mag, thr, stride, 2, r_max, acc)
    acc = cv2.GaussianBlur(acc, (0, 0), 2.0)
    yy, xx = np.unravel_index(int(np.argmax(acc)), acc.shape)
    return (xx + 0.5) * f - 0.5, (yy + 0.5) * f - 0.5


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


# ------------------------------------------------------------------------------ edges
@dataclass
class _Candidates:
    r: list  # per meridian arrays of radii (px)
    pol: list  # per meridian polarity (+1 / -1)
    snr: list  # per meridian |D| / noise_D
    sig: list  # per meridian radial sigma (px)


def _polar(gray, center, angles, r0, dr, n_r):
    import cv2

    r = r0 + dr * np.arange(n_r, dtype=np.float32)
    ca = np.cos(angles).astype(np.float32)
    sa = np.sin(angles).astype(np.float32)
    mx = center[0] + ca[:, None] * r[None, :]
    my = center[1] - sa[:, None] * r[None, :]
    P = cv2.remap(gray, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_CUBIC,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    H, W = gray.shape
    valid = (mx >= 1) & (mx <= W - 2) & (my >= 1) & (my <= H - 2)
    return P, valid, r


def _edges(P, valid, r, dr, sigma_px, noise, sat_mask):
    from scipy.ndimage import gaussian_filter1d

    s = sigma_px / dr
    D = gaussian_filter1d(P.astype(np.float64), s, axis=1, order=1) / dr  # per px
    # noise in D for white noise sigma=noise: sigma * ||g'|| (continuous: 1/(2 sqrt(pi) s^3))
    nd = noise * math.sqrt(1.0 / (2.0 * math.sqrt(math.pi) * sigma_px**3))
    nd = max(nd, 1e-4)
    # noise in the second derivative (for the position error)
    nd2 = noise * math.sqrt(3.0 / (4.0 * math.sqrt(math.pi) * sigma_px**5))
    M, R = D.shape
    ok = valid & ~sat_mask
    thr = np.full(M, 6.0 * nd)
    # contrast floor: edges weaker than 10 % of the strong edges on that meridian are dropped
    absd = np.where(ok, np.abs(D), 0)
    q = np.percentile(absd, 99, axis=1)
    thr = np.maximum(thr, 0.10 * q)
    P_max = 512
    oj = np.zeros((M, P_max), np.int64)
    oo = np.zeros((M, P_max))
    ov = np.zeros((M, P_max))
    oc = np.zeros((M, P_max))
    win = int(round(2.5 * s))
    cnt = edge_peaks(D, ok, thr, 0.25, win, oj, oo, ov, oc)
    cand = _Candidates([], [], [], [])
    for m in range(M):
        c = cnt[m]
        j = oj[m, :c]
        rr = r[j] + oo[m, :c] * dr
        d = ov[m, :c]
        curv = np.abs(oc[m, :c]) / (dr * dr)  # |D''| per px^2
        cand.r.append(rr.astype(np.float64))
        cand.pol.append(np.sign(d).astype(np.int64))
        cand.snr.append(np.abs(d) / nd)
        with np.errstate(divide="ignore"):
            sg = np.where(curv > 0, nd2 / curv, 1.0)
        cand.sig.append(np.sqrt(sg * sg + 0.02**2))
    return cand, nd


def _circ_median(R: np.ndarray, half: int, min_count: int = 3) -> np.ndarray:
    """Circular running median along axis 1 ignoring NaN (window 2*half+1)."""
    K, M = R.shape
    idx = (np.arange(M)[:, None] + np.arange(-half, half + 1)[None, :]) % M
    win = R[:, idx]  # (K, M, w)
    cnt = np.isfinite(win).sum(axis=2)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(win, axis=2)
    med[cnt < min_count] = np.nan
    return med


def _seed(cand: _Candidates, K: int, pol0: int, r_min: float) -> np.ndarray:
    """Clean-prefix numbering per meridian: alternating polarity and regular spacing."""
    M = len(cand.r)
    R = np.full((K, M), np.nan)
    for m in range(M):
        rr, pp, sn = cand.r[m], cand.pol[m], cand.snr[m]
        sel = np.nonzero(rr >= r_min)[0]
        if sel.size == 0:
            continue
        # first candidate of the first polarity
        first = None
        for i in sel:
            if pp[i] == pol0:
                first = i
                break
        if first is None:
            continue
        # anything before it with the other polarity and strong = broken start; accept
        seq = [first]
        want = -pol0
        i = first + 1
        n = rr.size
        while i < n and len(seq) < K:
            if pp[i] != want:
                break  # two edges of the same polarity in a row: not clean
            gap = rr[i] - rr[seq[-1]]
            if len(seq) >= 3:
                sp = np.median(np.diff(rr[seq]))
                if gap < 0.55 * sp or gap > 1.7 * sp:
                    break
            seq.append(i)
            want = -want
            i += 1
        if len(seq) >= 3:
            R[: len(seq), m] = rr[seq]
    return R


def _assign(cand: _Candidates, R_pred: np.ndarray, polk: np.ndarray, tol_frac: float):
    """Assign each ring's nearest same-polarity candidate within tolerance, per meridian."""
    K, M = R_pred.shape
    R = np.full((K, M), np.nan)
    S = np.full((K, M), np.nan)
    Q = np.zeros((K, M))
    for m in range(M):
        rr, pp = cand.r[m], cand.pol[m]
        if rr.size == 0:
            continue
        pred = R_pred[:, m]
        used = {}
        for k in range(K):
            p = pred[k]
            if not np.isfinite(p):
                continue
            # local spacing from neighbouring predictions
            sp = []
            if k > 0 and np.isfinite(pred[k - 1]):
                sp.append(p - pred[k - 1])
            if k + 1 < K and np.isfinite(pred[k + 1]):
                sp.append(pred[k + 1] - p)
            spacing = min(sp) if sp else 0.15 * p
            if spacing <= 0:
                continue
            tol = tol_frac * spacing
            d = np.abs(rr - p)
            d = np.where(pp == polk[k], d, np.inf)
            i = int(np.argmin(d))
            if d[i] <= tol:
                if i in used:  # candidate claimed twice: keep the closer claim
                    k2 = used[i]
                    if abs(R[k2, m] - rr[i]) <= d[i]:
                        continue
                    R[k2, m] = np.nan
                used[i] = k
                R[k, m] = rr[i]
                S[k, m] = cand.sig[m][i]
                Q[k, m] = cand.snr[m][i]
    return R, S, Q


def _predict(R: np.ndarray, half: int) -> np.ndarray:
    """Per-meridian radius prediction of every ring from accepted points.

    Angular running median where there is support, else extrapolation outward (and inward)
    from the neighbouring rings on the same meridian using the angular-median spacing.
    """
    K, M = R.shape
    med = _circ_median(R, half)
    wide = _circ_median(R, 4 * half, min_count=4)
    pred = np.where(np.isfinite(med), med, wide)
    # spacing model per ring (median over meridians of R_k+1 - R_k)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sp_m = _circ_median(np.diff(pred, axis=0), 2 * half, min_count=2)
            sp_all = np.nanmedian(np.diff(pred, axis=0), axis=1)
    for k in range(1, K):
        miss = ~np.isfinite(pred[k]) & np.isfinite(pred[k - 1])
        if miss.any():
            sp = sp_m[k - 1] if k - 1 < sp_m.shape[0] else np.full(M, np.nan)
            sp = np.where(np.isfinite(sp), sp, sp_all[k - 1] if np.isfinite(sp_all[k - 1])
                          else np.nan)
            if k >= 2:
                own = pred[k - 1] - pred[k - 2]
                sp = np.where(np.isfinite(sp), sp, own)
            pred[k, miss] = pred[k - 1, miss] + sp[miss]
    for k in range(K - 2, -1, -1):
        miss = ~np.isfinite(pred[k]) & np.isfinite(pred[k + 1])
        if miss.any():
            sp = sp_m[k] if k < sp_m.shape[0] else np.full(M, np.nan)
            sp = np.where(np.isfinite(sp), sp, sp_all[k] if np.isfinite(sp_all[k]) else np.nan)
            pred[k, miss] = pred[k + 1, miss] - sp[miss]
    return pred


def _number_rings(cand: _Candidates, K: int, polk: np.ndarray, r_min: float, M: int):
    half = max(2, M // 64)
    R0 = _seed(cand, K, int(polk[0]), r_min)
    # robustify the seeds: drop seeds far from the angular median
    med = _circ_median(R0, half)
    bad = np.abs(R0 - med) > 0.3 * np.nanmedian(np.diff(med, axis=0)) if np.isfinite(med).any() else np.zeros_like(R0, bool)
    R0[bad] = np.nan
    R = R0
    S = Q = None
    for _ in range(3):
        pred = _predict(R, half)
        R, S, Q = _assign(cand, pred, polk, 0.35)
    # final outlier rejection against a narrow angular median
    med = _circ_median(R, max(2, M // 128), min_count=3)
    res = R - med
    mad = np.nanmedian(np.abs(res)) if np.isfinite(res).any() else 0.0
    lim = max(1.0, 5 * 1.4826 * mad)
    out = np.abs(res) > lim
    R[out] = np.nan
    return R, S, Q, res


def detect_rings(image, device: Device | str | None = None, n_meridians: int = 256,
                 dr_px: float = 0.5, sigma_px: float | None = None,
                 center_px: tuple[float, float] | None = None,
                 r_max_px: float | None = None) -> RingDetection:
    """Detect and number Placido ring edges in ``image`` (path or array).

    ``n_meridians``: meridians sampled (>= 8; 256 default, the CSO convention);
    ``dr_px``: radial sampling step; ``sigma_px``: derivative-of-Gaussian scale (default
    1.0 px, 0.8 px when rings are dense); ``center_px``: skip the centre search;
    ``r_max_px``: largest radius searched (default: the image border).
    """
    import cv2

    t0 = time.perf_counter()
    dev = load_device(device)
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__"):
        image = load_image(image)
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or min(arr.shape[:2]) < 32:
        raise UserError("image must be a 2-D grey or colour image of at least 32 x 32 px")
    if n_meridians < 8:
        raise UserError("n_meridians must be at least 8")
    gray = to_gray(arr)
    if not np.isfinite(gray).all():
        raise UserError("image contains non-finite values")
    H, W = gray.shape
    noise = estimate_noise(gray)
    sat = _glint_mask(gray)

    K = dev.n_edges
    polk = dev.edge_polarity
    angles = np.arange(n_meridians) * (2 * math.pi / n_meridians)
    c = center_px if center_px is not None else _coarse_center(gray)
    r_min = 2.0
    det = None
    for it in range(3):
        cx, cy = float(c[0]), float(c[1])
        rmax = r_max_px or max(math.hypot(max(cx, W - cx), max(cy, H - cy)), 8.0)
        n_r = int(rmax / dr_px)
        P, valid, r = _polar(gray, (cx, cy), angles, r_min, dr_px, n_r)
        import cv2 as _cv

        satp = _cv.remap(sat.astype(np.float32), *_polar_maps((cx, cy), angles, r), _cv.INTER_NEAREST) > 0.5
        sg = sigma_px if sigma_px is not None else 1.0
        cand, nd = _edges(P, valid, r, dr_px, sg, noise, satp)
        Rk, Sk, Qk, res = _number_rings(cand, K, polk, r_min + 1.0, n_meridians)
        det = (cx, cy, Rk, Sk, Qk, res)
        if center_px is not None or it == 2:
            break
        # refine: centre of a circle through the innermost edge (fall back: next edges)
        newc = None
        for k in range(min(3, K)):
            ok = np.isfinite(Rk[k])
            if ok.sum() >= max(8, n_meridians // 4):
                xs = cx + Rk[k, ok] * np.cos(angles[ok])
                ys = cy - Rk[k, ok] * np.sin(angles[ok])
                fx, fy, _ = _fit_circle(xs, ys)
                if np.isfinite(fx):
                    newc = (fx, fy)
                break
        if newc is None:
            break
        if math.hypot(newc[0] - cx, newc[1] - cy) < 0.01:
            c = newc
            break
        c = newc
    cx, cy, Rk, Sk, Qk, res = det
    found = np.isfinite(Rk)
    spacing = np.nanmedian(np.abs(np.diff(Rk, axis=0))) if found.sum() > 2 else 1.0
    with np.errstate(invalid="ignore"):
        conf = (1 - np.exp(-((Qk / 8.0) ** 2))) * np.exp(
            -0.5 * (np.nan_to_num(res, nan=0.0) / (0.15 * spacing + 1e-9)) ** 2)
    conf = np.where(found, conf, 0.0)
    Sk = np.where(found, Sk, np.nan)
    return RingDetection(
        center_px=(cx, cy), angles_rad=angles, radius_px=Rk, confidence=conf, sigma_px=Sk,
        polarity=polk.copy(), image_size_px=(W, H), noise_sigma=noise,
        seconds=time.perf_counter() - t0, device_name=dev.name,
    )


def _glint_mask(gray: np.ndarray) -> np.ndarray:
    """Compact saturated blobs (specular glints), dilated; ring arcs that merely clip are
    long and thin and are not masked."""
    import cv2

    sat = (gray >= 0.99 * float(gray.max())) & (gray > 0.5)
    out = np.zeros(gray.shape, bool)
    if not sat.any() or sat.mean() > 0.3:
        return out
    n, lab, stats, _ = cv2.connectedComponentsWithStats(sat.astype(np.uint8), connectivity=8)
    for i in range(1, n):
        x, y, w, h, a = stats[i]
        if w >= 3 and h >= 3 and a >= 0.6 * (math.pi / 4) * w * h and max(w, h) <= 3 * min(w, h):
            out[y:y + h, x:x + w] |= lab[y:y + h, x:x + w] == i
    if out.any():
        out = cv2.dilate(out.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    return out


def _polar_maps(center, angles, r):
    ca = np.cos(angles).astype(np.float32)
    sa = np.sin(angles).astype(np.float32)
    mx = (center[0] + ca[:, None] * r[None, :]).astype(np.float32)
    my = (center[1] - sa[:, None] * r[None, :]).astype(np.float32)
    return mx, my
