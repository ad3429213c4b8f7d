"""Ring detection, steps 3-4: polar resampling about the centre, sub-pixel edges along each
meridian (a derivative of Gaussian, peaks above the noise), the image's own edge blur and
the curved-edge bias it causes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernels import edge_peaks


# ------------------------------------------------------------------------------ edges
@dataclass
class _Candidates:
    """Edge candidates, padded (M, P) arrays; ``cnt[m]`` valid entries per meridian."""

    r: np.ndarray  # radii (px), increasing
    pol: np.ndarray  # polarity (+1 / -1)
    snr: np.ndarray  # |D| / noise_D
    sig: np.ndarray  # radial 1-sigma (px)
    cnt: np.ndarray
    #: what :meth:`blur_var_isolated` needs (the polar profile, the peaks' samples, the
    #: noise in D, the radial step, the plain blur variance)
    _iso_args: tuple | None = None

    def blur_var_isolated(self) -> float:
        """The edge blur variance (px^2) with the neighbouring edges' overlap taken out
        (:func:`_edge_blur_var_isolated`), computed on demand (the detection needs it once,
        for its final pass); NaN: not measurable."""
        if self._iso_args is None:
            return float("nan")
        P, oj, dr, plain = self._iso_args
        return _edge_blur_var_isolated(P, oj, dr, self.r, self.pol, self.cnt, self.snr,
                                       plain)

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


def _edges(P, valid, r, dr, sigma_px, noise, sat_mask, contrast_floor: float = 0.10):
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
    # contrast floor: edges weaker than ``contrast_floor`` of the strong edges on that
    # meridian are dropped
    absd = np.where(ok, np.abs(D), 0)
    q = np.percentile(absd, 99, axis=1)
    thr = np.maximum(thr, contrast_floor * q)
    P_max = 512
    oj = np.zeros((M, P_max), np.int64)
    oo = np.zeros((M, P_max))
    ov = np.zeros((M, P_max))
    oc = np.zeros((M, P_max))
    win = int(round(2.5 * s))
    cnt = edge_peaks(D, ok, thr, 0.25, win, oj, oo, ov, oc)
    jr = r[oj]
    cr = jr + oo * dr
    curv = np.abs(oc) / (dr * dr)
    with np.errstate(divide="ignore", invalid="ignore"):
        sg = np.where(curv > 0, nd2 / curv, 1.0)
    cand = _Candidates(np.ascontiguousarray(cr, dtype=np.float64),
                       np.sign(ov).astype(np.int64), np.abs(ov) / nd,
                       np.sqrt(sg * sg + 0.02**2), cnt)
    if sigma_px > 1.2:
        # the blur is measured with a narrow (1 px) filter: a wide one's peak width is
        # dominated by the filter itself
        D1 = gaussian_filter1d(P.astype(np.float64), 1.0 / dr, axis=1, order=1) / dr
        jj = np.clip(oj, 2, R - 3)
        rows = np.arange(M)[:, None]
        best = np.argmax(np.stack([np.abs(D1[rows, jj + o]) for o in (-2, -1, 0, 1, 2)]),
                         axis=0) - 2
        bv = _edge_blur_var(D1, jj + best, cnt, np.abs(ov) / nd, dr, 1.0)
    else:
        bv = _edge_blur_var(D, oj, cnt, np.abs(ov) / nd, dr, sigma_px)
    cand._iso_args = (P, oj, dr, bv)
    return cand, nd, bv


def _edge_blur_var(D, oj, cnt, snr, dr, sigma_px) -> float:
    """Variance (px^2) of the image's own edge blur, from the width of the derivative peaks.

    A blurred step filtered by a derivative of Gaussian of scale ``sigma_px`` gives a
    Gaussian peak of variance sigma_px^2 + s_b^2 (s_b: optics, defocus and the pixel box
    together); its log is a parabola whose second difference on samples ``dr`` apart is
    -dr^2 / (sigma_px^2 + s_b^2). The median over the strong edges (SNR >= 20) of the image
    gives s_b^2 (0 if no edge qualifies)."""
    M, Pm = oj.shape
    cols = np.arange(Pm)[None, :]
    use = (cols < cnt[:, None]) & (snr >= 20.0) & (oj >= 1) & (oj < D.shape[1] - 1)
    if use.sum() < 20:
        return 0.0
    m_idx = np.broadcast_to(np.arange(M)[:, None], oj.shape)[use]
    j = oj[use]
    with np.errstate(divide="ignore", invalid="ignore"):
        la = np.log(np.abs(D[m_idx, j - 1]))
        lb = np.log(np.abs(D[m_idx, j]))
        lc = np.log(np.abs(D[m_idx, j + 1]))
        den = la - 2.0 * lb + lc
        var = -dr * dr / den
    var = var[np.isfinite(var) & (den < 0)]
    if var.size < 20:
        return 0.0
    return float(max(np.median(var) - sigma_px * sigma_px, 0.0))


def _peak_values(P, oj, dr, s_px):
    """|D| at each peak near samples ``oj`` (within 2 samples) of the profile ``P`` filtered
    by a derivative of Gaussian of scale ``s_px``: the log-parabola's top through the three
    samples about the largest."""
    from scipy.ndimage import gaussian_filter1d

    M, R = P.shape
    D = np.abs(gaussian_filter1d(P.astype(np.float64), s_px / dr, axis=1, order=1) / dr)
    rows = np.arange(M)[:, None]
    j0 = np.clip(oj, 3, R - 4)
    b = np.argmax(np.stack([D[rows, j0 + o] for o in (-2, -1, 0, 1, 2)]), axis=0) - 2
    j = j0 + b
    with np.errstate(divide="ignore", invalid="ignore"):
        la, lb, lc = (np.log(D[rows, j + o] + 1e-30) for o in (-1, 0, 1))
        den = la - 2.0 * lb + lc
        top = np.where(den < 0, lb - np.clip((la - lc) ** 2 / (8.0 * den), -1.0, 0.0), lb)
    return np.exp(top)


def _edge_blur_var_isolated(P, oj, dr, r, pol, cnt, snr, plain_var: float,
                            max_points: int = 3000) -> float:
    """The image's edge blur variance s_b^2 (px^2) from the edges' response at two filter
    scales, with the neighbouring edges' overlap in the model.

    On rings a few px apart the filtered peaks overlap: neighbours of opposite polarity
    narrow a peak, and the three-point peak width of :func:`_edge_blur_var` reads the blur
    short -- 0.0, 0.19 and 0.82 px for a 0.85 px blur at 2.2, 2.7 and 4.3 px spacings, and
    the curvature correction 4x small or none. A blurred step of contrast C filtered by a
    derivative of Gaussian of scale s peaks at C / (sqrt(2 pi) S), S^2 = s^2 + s_b^2; with
    its neighbours (a train of equal steps at the detected positions ``r``, their own
    polarities ``pol``, two either side) the peak is C sum_i a_i exp(-dx_i^2 / 2 S^2) /
    (sqrt(2 pi) S). The ratio of the peak values at the scales s1 = one sample and s2 =
    max(1 px, the plain estimate) does not depend on C; matched over s_b in 0-4 px
    (0.05 px steps, then 0.005 px about the best) for each strong peak (SNR >= 20, or >= 8
    where fewer than 200 are; up to ``max_points``, evenly taken), the median of s_b^2 over
    the peaks whose ratio the model meets within 2 %. On the constructed trains above:
    0.84, 0.88 and 0.85 px (0.79 px at 1.8 px). NaN when fewer than 20 peaks (or a fifth
    of them) qualify."""
    M, Pm = r.shape
    cols = np.arange(Pm)[None, :]
    use = (cols < cnt[:, None]) & (snr >= 20.0)
    if use.sum() < 200:
        # a noisy photograph (6 grey levels on the SmartKC crop leave no edge at SNR 20):
        # the edges at SNR >= 8, whose median is still close (without any, no correction)
        use = (cols < cnt[:, None]) & (snr >= 8.0)
    if use.sum() < 20:
        return float("nan")
    s1 = dr
    s2 = max(1.0, math.sqrt(max(plain_var, 0.0)))
    A1 = _peak_values(P, oj, dr, s1)
    A2 = _peak_values(P, oj, dr, s2)
    mi, pi = np.nonzero(use)
    if mi.size > max_points:
        take = np.linspace(0, mi.size - 1, max_points).astype(np.int64)
        mi, pi = mi[take], pi[take]
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = A1[mi, pi] / A2[mi, pi]
    dx = np.zeros((mi.size, 5))
    a = np.zeros((mi.size, 5))
    for q, o in enumerate((-2, -1, 0, 1, 2)):
        pj = pi + o
        inside = (pj >= 0) & (pj < cnt[mi])
        pjc = np.clip(pj, 0, Pm - 1)
        dx[:, q] = np.where(inside, r[mi, pjc] - r[mi, pi], 0.0)
        a[:, q] = np.where(inside, pol[mi, pjc] * pol[mi, pi], 0.0)
    def ratio(g):  # the model's ratio at blur g (array over the peaks, or a scalar)
        S1, S2 = s1 * s1 + g * g, s2 * s2 + g * g
        m1 = np.sum(a * np.exp(-0.5 * dx * dx / S1[:, None]), axis=1) / np.sqrt(S1)
        m2 = np.sum(a * np.exp(-0.5 * dx * dx / S2[:, None]), axis=1) / np.sqrt(S2)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((m1 > 0) & (m2 > 0), m1 / m2, np.nan)

    # coarse (0.05 px) then fine (0.005 px) about each peak's best
    best = np.full(mi.size, np.nan)
    bestd = np.full(mi.size, np.inf)
    for g in np.arange(0.0, 4.001, 0.05):
        with np.errstate(invalid="ignore"):
            d = np.abs(ratio(np.full(mi.size, g)) - rho) / rho
        better = np.isfinite(d) & (d < bestd)
        best = np.where(better, g, best)
        bestd = np.where(better, d, bestd)
    g0 = np.nan_to_num(best, nan=0.0)
    for off in np.arange(-0.05, 0.0501, 0.005):
        g = np.maximum(g0 + off, 0.0)
        with np.errstate(invalid="ignore"):
            d = np.abs(ratio(g) - rho) / rho
        better = np.isfinite(d) & (d < bestd)
        best = np.where(better, g, best)
        bestd = np.where(better, d, bestd)
    best = best * best
    est = best[bestd < 0.02]
    if est.size < 20 or est.size < 0.2 * mi.size:
        return float("nan")
    return float(np.median(est))


def curvature_bias_px(radius_px, blur_var_px2: float):
    """Inward shift (px) of the gradient maximum of a blurred circular edge of radius
    ``radius_px``: s_b^2 / (2 r) to first order in s_b / r (the blur averages over the
    curved edge, so the 50 % level and the steepest point move towards the centre of
    curvature). Capped at 0.25 px for tiny circles."""
    r = np.asarray(radius_px, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.minimum(blur_var_px2 / (2.0 * r), 0.25)


def _polar_maps(center, angles, r):
    ca = np.cos(angles).astype(np.float32)
    sa = np.sin(angles).astype(np.float32)
    mx = (center[0] + ca[:, None] * r[None, :]).astype(np.float32)
    my = (center[1] - sa[:, None] * r[None, :]).astype(np.float32)
    return mx, my
