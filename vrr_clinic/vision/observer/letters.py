"""The 10 Sloan letters in the frequency domain: their spectra on a canvas, the neural
transfer, the OTF at the letters' frequencies, the channel templates' biases and Gram
matrices, and the template-matching decision (proportion correct of the best channel)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.fft as sfft

from .. import sloan
from .parameters import (
    CHANNEL_OCTAVES,
    CHANNELS_C_PER_LETTER,
    MAX_CANVAS_PX,
    PX_PER_LETTER,
)

_PAIRS = np.triu_indices(10)
_CANVAS_SIZES = (64, 96, 128, 160, 192, 256, 320, 384, 512, 640, 768, 1026)


@lru_cache(maxsize=16)
def _canvas(n: int, px_per_letter: int):
    """Letter spectra and frequency grid of an n × n canvas with letters ``px_per_letter``
    high: (real and imaginary parts of the spectra (10, m), fy, fx (m,) in cycles per
    letter, weights (m,), radial frequency (m,)) over the rFFT half plane, sorted by radial
    frequency so that a radius cut is a prefix."""
    x0 = 0.5 * (n - px_per_letter)
    spec = np.stack([sfft.rfft2(sloan.rasterize(sloan.letter_rings(ch, x0, x0,
                                                                   float(px_per_letter)),
                                                (n, n)))
                     for ch in sloan.LETTERS]).reshape(10, -1)
    fy = sfft.fftfreq(n, d=1.0 / px_per_letter)  # cycles per letter height
    fx = sfft.rfftfreq(n, d=1.0 / px_per_letter)
    gy, gx = np.meshgrid(fy, fx, indexing="ij")
    w = np.full(gx.shape, 2.0)  # the half plane counts twice, except its own edges
    w[:, 0] = 1.0
    if n % 2 == 0:
        w[:, -1] = 1.0
    fr = np.hypot(gy, gx).ravel()
    order = np.argsort(fr, kind="stable")
    spec = spec[:, order]
    out = (np.ascontiguousarray(spec.real), np.ascontiguousarray(spec.imag),
           gy.ravel()[order], gx.ravel()[order], w.ravel()[order], fr[order])
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _draws(trials: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((trials, 10))


@lru_cache(maxsize=1)
def _csf_table() -> tuple[np.ndarray, np.ndarray]:
    from ...optics.wave.metrics import NEURAL_CUTOFF_CPD, neural_csf

    f = np.linspace(0.0, NEURAL_CUTOFF_CPD, 12001)
    return f, neural_csf(f)


def _neural(f_cpd: np.ndarray, blur_arcmin: float) -> np.ndarray:
    """NTF: CSF_N (tabulated every 0.005 c/deg, linear between) × a Gaussian neural blur of
    σ ``blur_arcmin``."""
    f_t, c_t = _csf_table()
    s_deg = blur_arcmin / 60.0
    return np.interp(f_cpd, f_t, c_t, right=0.0) * np.exp(-2.0 * math.pi**2 * s_deg**2
                                                          * f_cpd**2)


def _otf_at(otf: np.ndarray, step_cpd: float, fy_cpd: np.ndarray, fx_cpd: np.ndarray
            ) -> np.ndarray:
    """The centred OTF (bilinear) at the given frequencies (c/deg); 0 outside its grid."""
    from scipy.ndimage import map_coordinates

    c = otf.shape[0] // 2
    coords = np.stack([fy_cpd / step_cpd + c, fx_cpd / step_cpd + c])
    re = map_coordinates(otf.real, coords, order=1, mode="constant", cval=0.0)
    im = map_coordinates(otf.imag, coords, order=1, mode="constant", cval=0.0)
    return re + 1j * im


def _letter_stats(otf, step_cpd, size_arcmin, blur_radius_arcmin, neural_blur, templates):
    """For one letter size: (bias (K, 10, 10), gram (K, 10, 10)) in contrast · arcmin and
    arcmin⁰ units — bias[k, i, j] = ⟨image of letter i at unit contrast, τ_jk⟩, gram the
    templates' Gram matrix (unit diagonal for the sharp templates)."""
    h = float(size_arcmin)
    canvas_letters = max(2.0, 1.0 + 2.0 * blur_radius_arcmin / h)
    ppl = PX_PER_LETTER
    while canvas_letters * ppl > MAX_CANVAS_PX and ppl > 16:
        ppl //= 2
    need = min(canvas_letters * ppl, MAX_CANVAS_PX) + 2
    n = next(c for c in _CANVAS_SIZES if c >= need)  # few sizes: the spectra stay cached
    xr, xi, fy, fx, w, fr = _canvas(n, ppl)
    # frequencies that matter: below the NTF's cut-off (60 c/deg = h c/letter) and within
    # the channels' reach (a channel's weight is < 1e-3 beyond 2.5 octaves)
    from ...optics.wave.metrics import NEURAL_CUTOFF_CPD

    f_max = min(NEURAL_CUTOFF_CPD * h / 60.0, max(CHANNELS_C_PER_LETTER) * 2.0 ** 2.55,
                0.5 * ppl)
    m = int(np.searchsorted(fr, f_max, side="right"))
    xr, xi, fy, fx, w, fr = xr[:, :m], xi[:, :m], fy[:m], fx[:m], w[:m], fr[:m]
    to_cpd = 60.0 / h
    hopt = _otf_at(otf, step_cpd, fy * to_cpd, fx * to_cpd)
    ntf = _neural(fr * to_cpd, neural_blur)
    pitch = h / ppl  # arcmin per pixel
    norm = 1.0 / (n * n)
    if templates == "blurred":  # ideal observer: the blurred letters are the templates
        wt = w * np.abs(hopt * ntf) ** 2
        g = ((xr * wt) @ xr.T + (xi * wt) @ xi.T)[None] * norm * pitch * pitch
        return g, g
    fcl = np.maximum(fr, 1e-12)
    chans = np.asarray(CHANNELS_C_PER_LETTER)
    gk = np.exp(-0.5 * (np.log2(fcl[None, :] / chans[:, None]) / CHANNEL_OCTAVES) ** 2)
    gk[:, fr == 0.0] = 0.0
    tmpl = ntf[None, :] * gk  # (K, m) template filters (real)
    # Gram: Σ w (N G)² Re(L_i L_j*)  ;  bias: Σ w N G Re(H N L_i L_j*)
    # cross spectra C_ij = L_i L_j* of the 55 letter pairs i ≤ j (C is Hermitian): the Gram
    # matrices are Re C · w (N G)², the biases Re(C w N G H N) — one matrix product each
    k = len(chans)
    iu, ju = _PAIRS
    cre = xr[iu] * xr[ju] + xi[iu] * xi[ju]  # (55, m)
    cim = xi[iu] * xr[ju] - xr[iu] * xi[ju]
    hn = w * hopt * ntf
    g_u = cre @ (w[None, :] * tmpl * tmpl).T  # (55, K)
    p_u = cre @ (tmpl * hn.real[None, :]).T
    q_u = cim @ (tmpl * hn.imag[None, :]).T
    gram = np.empty((k, 10, 10))
    bias = np.empty((k, 10, 10))
    gram[:, iu, ju] = g_u.T
    gram[:, ju, iu] = g_u.T
    bias[:, iu, ju] = (p_u - q_u).T
    bias[:, ju, iu] = (p_u + q_u).T
    gram *= norm
    bias *= norm
    d = np.sqrt(np.maximum(np.einsum("kii->ki", gram), 1e-300))
    gram = gram / (d[:, :, None] * d[:, None, :])
    bias = pitch * bias / d[:, None, :]
    return bias, gram


def _p_correct(bias, gram, noise, contrast, draws, templates) -> tuple[float, int]:
    """Proportion correct of the best channel (and its index) at ``contrast``."""
    best, kbest = -1.0, 0
    eye10 = np.eye(10)
    for k in range(bias.shape[0]):
        g = gram[k]
        if templates == "blurred":
            lc = np.linalg.cholesky(noise * g + 1e-15 * np.trace(g) * eye10)
            z = (draws @ lc.T) * contrast
            score0 = contrast * contrast * (g - 0.5 * np.diag(g)[None, :])
        else:
            lc = np.linalg.cholesky(noise * g + 1e-12 * eye10)
            z = draws @ lc.T
            score0 = contrast * bias[k]
        pick = np.argmax(score0[:, None, :] + z[None, :, :], axis=2)  # (10, trials)
        pc = float(np.mean(pick == np.arange(10)[:, None]))
        if pc > best:
            best, kbest = pc, k
    return best, kbest
