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
    #: what :meth:`blur_var_isolated` needs (the polar profile and the peaks' samples)
    _iso_args: tuple | None = None

    def blur_var_isolated(self) -> float:
        """The edge blur variance (px^2) with the neighbouring edges' overlap taken out
        (:func:`_edge_blur_var_isolated`, measured with a one-sample filter), computed on
        demand (the detection needs it once, for its final pass); NaN: not measurable."""
        if self._iso_args is None:
            return float("nan")
        from scipy.ndimage import gaussian_filter1d

        P, oj, ov, nd, dr = self._iso_args
        M, R = P.shape
        Dn = gaussian_filter1d(P.astype(np.float64), 1.0, axis=1, order=1) / dr
        jn = np.clip(oj, 2, R - 3)
        rows = np.arange(M)[:, None]
        bn = np.argmax(np.stack([np.abs(Dn[rows, jn + o]) * (np.sign(Dn[rows, jn + o])
                                                              == np.sign(ov))
                                 for o in (-2, -1, 0, 1, 2)]), axis=0) - 2
        return _edge_blur_var_isolated(Dn, jn + bn, self.cnt, np.abs(ov) / nd, dr, dr,
                                       self.r, self.pol)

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
    # the blur behind the curvature correction is measured with the finest filter (one
    # sample), where a peak's width still responds to the blur on rings 2 px apart
    cand._iso_args = (P, oj, ov, nd, dr)
    if sigma_px > 1.2:
        # the blur is measured with a narrow (1 px) filter: a wide one's peak width is
        # dominated by the filter itself
        D1 = gaussian_filter1d(P.astype(np.float64), 1.0 / dr, axis=1, order=1) / dr
        jj = np.clip(oj, 2, R - 3)
        rows = np.arange(M)[:, None]
        best = np.argmax(np.stack([np.abs(D1[rows, jj + o]) for o in (-2, -1, 0, 1, 2)]),
                         axis=0) - 2
        return cand, nd, _edge_blur_var(D1, jj + best, cnt, np.abs(ov) / nd, dr, 1.0)
    return cand, nd, _edge_blur_var(D, oj, cnt, np.abs(ov) / nd, dr, sigma_px)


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


def _edge_blur_var_isolated(D, oj, cnt, snr, dr, sigma_px, r, pol,
                            max_points: int = 4000) -> float:
    """:func:`_edge_blur_var` with the neighbouring edges' overlap taken out.

    On rings a few px apart the filtered peaks overlap: an edge's neighbours of opposite
    polarity, ``d`` px away, narrow its peak (at a 2.7 px spacing and a 0.85 px blur the
    three-point width of the detection filter reads 0.52 px). Each strong peak's measured
    three-point log-curvature width v (``D`` filtered at ``sigma_px``; samples ``oj``) is
    matched to the log-curvature width -1 / (ln D)'' of a sum of Gaussians of one variance
    S^2 = sigma_px^2 + s_b^2 centred at the detected positions ``r`` of the edge and of its
    two neighbours either side, of equal contrast and their own polarities ``pol`` (a train
    of blurred steps), searching s_b over 0-4 px: the first crossing where the model's width
    still responds to the blur (slope dv/dS^2 >= 0.3; an isolated edge's is 1 -- closer
    than about 2 S the width hardly depends on S and the crossing is noise). The median of
    s_b^2 over the peaks (up to ``max_points`` of them, evenly taken); NaN when fewer than
    20 peaks, or a fifth of them, give one. Where the neighbours are several S away (the
    SmartKC photographs' 6 px spacing at a 1.5 px blur) it is the plain estimate."""
    M, Pm = oj.shape
    cols = np.arange(Pm)[None, :]
    use = (cols < cnt[:, None]) & (snr >= 20.0) & (oj >= 1) & (oj < D.shape[1] - 1)
    if use.sum() < 20:
        return float("nan")
    mi, pi = np.nonzero(use)
    if mi.size > max_points:
        take = np.linspace(0, mi.size - 1, max_points).astype(np.int64)
        mi, pi = mi[take], pi[take]
    j = oj[mi, pi]
    with np.errstate(divide="ignore", invalid="ignore"):
        den = (np.log(np.abs(D[mi, j - 1])) - 2.0 * np.log(np.abs(D[mi, j]))
               + np.log(np.abs(D[mi, j + 1])))
        v = -dr * dr / den
    ok = np.isfinite(v) & (den < 0)
    mi, pi, v = mi[ok], pi[ok], v[ok]
    if v.size < 20:
        return float("nan")
    dx = np.zeros((v.size, 5))
    a = np.zeros((v.size, 5))
    for q, o in enumerate((-2, -1, 0, 1, 2)):
        pj = pi + o
        inside = (pj >= 0) & (pj < cnt[mi])
        pjc = np.clip(pj, 0, Pm - 1)
        dx[:, q] = np.where(inside, r[mi, pjc] - r[mi, pi], 0.0)
        a[:, q] = np.where(inside, pol[mi, pjc] * pol[mi, pi], 0.0)
    grid = np.arange(0.0, 4.001, 0.025)
    S2g = sigma_px * sigma_px + grid * grid
    W = np.full((v.size, grid.size), np.nan)
    for i, S2 in enumerate(S2g):
        G = a * np.exp(-0.5 * dx * dx / S2)
        D0 = G.sum(axis=1)
        D1 = (G * dx).sum(axis=1) / S2
        D2 = (G * (dx * dx / S2 - 1.0)).sum(axis=1) / S2
        with np.errstate(divide="ignore", invalid="ignore"):
            kap = (D2 * D0 - D1 * D1) / (D0 * D0)
            W[:, i] = np.where((D0 > 0) & (kap < 0), -1.0 / kap, np.nan)
    d = W - v[:, None]
    slope = (W[:, 1:] - W[:, :-1]) / (S2g[1:] - S2g[:-1])[None, :]
    cross = (d[:, :-1] <= 0) & (d[:, 1:] > 0) & (slope >= 0.3)
    has = cross.any(axis=1)
    first = np.argmax(cross, axis=1)
    n = np.arange(v.size)
    d0, d1 = d[n, first], d[n, first + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(d0 / (d0 - d1), 0.0, 1.0)
    sb2 = S2g[first] + t * (S2g[first + 1] - S2g[first]) - sigma_px * sigma_px
    # a peak narrower than the model's at no blur, where the width does respond: no blur
    below = ~has & (d[:, 0] > 0) & (slope[:, 0] >= 0.3)
    est = np.concatenate([sb2[has], np.zeros(int(below.sum()))])
    if est.size < 20 or est.size < 0.2 * v.size:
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
