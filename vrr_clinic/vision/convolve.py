"""HDR image ⊗ PSF by real FFTs, energy conserving, accurate in every pixel.

Pipeline of :func:`convolve` (image ``(H, W)`` or ``(H, W, C)``, kernel ``(K, K)`` shared by
all channels or ``(C, K, K)`` one per channel, each summing to 1 and centred on its middle
pixel ``(K_h // 2, K_w // 2)``):

1. **Split** (``hdr_split=True``): threshold ``T = bright_k · P99`` (99th percentile of a
   strided sample of the pixel values, rounded to float32). ``dim = min(x, T)``,
   ``bright = x − dim`` (non-zero only on the few pixels of headlamps, street lamps, the sun
   …). One fused pass (numba) reads the image once: input checks, energy in, the split and
   the zero-padded dim image, all channels-last ``(H, W, C)`` like the image (no transposes).
   **HDR precision rule** (``dim_dtype="auto"``, default): the dim pass's FFT round-off is
   bounded (calibrated, docs/vision.md) by
   ``E = eps · (C_LOC · max(dim) + C_GLOB · sqrt(log2 N) · RMS(dim))`` in absolute terms on
   every pixel (N = padded samples, C_LOC = 2, C_GLOB = 4). It must stay below
   ``tol_dim · floor``, floor = the darkest lit input pixel (× the smallest in-frame kernel
   mass with ``boundary="zero"``), tol_dim = ``hdr_tol`` (10⁻³) − the float32 bright-sum
   bound (6.1·10⁻⁵) − 2⁻²⁴. If float32 at T misses it, the threshold is lowered to the
   largest T′ that meets it (estimated on the sample, confirmed on the exact statistics of
   the fused pass), unless the pixels this adds to the bright pass would cost more than a
   float64 dim pass; then the dim pass runs in float64 at T. ``info["dim_error_bound"]``,
   ``info["hdr_error_bound"]`` (dim + bright sums + output rounding, relative to the
   darkest lit pixel), ``info["hdr_rule"]`` and ``info["dim_dtype"]`` report the outcome.
   ``dim_dtype=np.float32`` / ``np.float64`` force a precision at the P99 threshold.
2. **Dim pass**: zero-padded linear convolution by float32 FFTs, padded size
   ``next_fast_len(H + K_h − 1) × next_fast_len(W + K_w − 1)``: a real FFT along the rows
   of the H image rows only, then a complex FFT along the columns (zero rows padded there),
   the product with the kernel spectrum (cached per padded shape, :class:`SpectrumCache`;
   computed once per kernel and shared by all channels), the inverse column FFT, the **row
   fold** (boundary rule, step 5) in this half-transformed domain, and the inverse real FFT
   of the H folded rows only. ``workers`` threads for the FFTs and the numba passes; the
   large scratch arrays are kept per thread between calls of the same size
   (:func:`release_workspace`). float32 round-off scales with the RMS of the input, which
   the split keeps small.
3. **Bright pass** (skipped when there are no bright pixels): direct summation of shifted
   kernels over the bright pixels (numba, parallel over output rows) when that is cheaper,
   else float64 FFTs. All terms are positive, so float32 sums (``bright_dtype="auto"`` with
   a float32 dim pass and ≤ 1024 bright pixels) are within (n + 2)·2⁻²⁴ ≤ 6.1·10⁻⁵ of exact
   in every pixel; ``bright_dtype="float64"`` sums in float64.
4. **Far pass** (optional, the wide-angle glare tail): the smooth far part of the kernel applied
   on a grid decimated by ``decimate`` (linear splatting onto coarse nodes, float64
   transforms, Keys-cubic interpolation back), rescaled so its energy is exact. See
   :mod:`.glare` and :func:`far_pass_hwc`: channels-last, the dim image splatted by numba
   straight from the image, the bright pixels from their list; with ``reflect`` the
   convolution is the DCT-II symmetric convolution on the Hc × Wc nodes (the even far
   kernel's response cached on the :class:`FarField`), with ``zero`` a linear FFT on the
   occupied nodes; both interpolated straight into the final pass's input. With
   no bright pixels it is skipped (``far_mode="auto"``): its energy is added as a uniform veil.
5. **Boundary rule** ``"reflect"`` (default): the frame's edges are mirrors for scattered
   light. The part of the linear convolution that falls outside the frame is folded back
   into it (half-sample symmetric reflection, repeated if the kernel is wider than the
   frame). Total energy is then conserved exactly; for a kernel symmetric about both axes
   (e.g. any radial PSF) this equals
   convolving a mirror-extended scene. ``"zero"`` discards light leaving the frame (energy out
   < energy in, reported). Rows are folded before the last inverse FFT (step 2), columns in
   the final pass (step 6).
6. **Final pass** (numba, one read): column fold, plus the far pass or veil, clipped at 0
   (FFT round-off only), float32 ``(H, W[, C])``, energy out summed on the way.

:func:`resample_psf` brings a PSF at any angular pitch to the image's pitch by exact
pixel-area overlap (box) rebinning, which preserves the PSF's sum exactly.
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numba as nb
import numpy as np
import scipy.fft as sfft

from ..errors import UserError

BOUNDARIES = ("reflect", "zero")


# --------------------------------------------------------------------------- resampling

def _overlap_matrix(n_src: int, c_src: float, p_src: float, n_dst: int, c_dst: float,
                    p_dst: float) -> np.ndarray:
    """A[i, j] = fraction of source bin j (pitch p_src) falling in destination bin i."""
    j = np.arange(n_src)
    i = np.arange(n_dst)
    lo_s = (j - c_src - 0.5) * p_src
    hi_s = lo_s + p_src
    lo_d = (i - c_dst - 0.5) * p_dst
    hi_d = lo_d + p_dst
    ov = np.minimum(hi_d[:, None], hi_s[None, :]) - np.maximum(lo_d[:, None], lo_s[None, :])
    return np.clip(ov, 0.0, None) / p_src


def resample_psf(psf: np.ndarray, psf_arcmin_per_px: float, image_arcmin_per_px: float,
                 centre_px: tuple[float, float] | None = None) -> np.ndarray:
    """Rebin a PSF (sum 1) to ``image_arcmin_per_px`` by exact box overlap.

    The PSF is taken as piecewise constant over its pixels; each output pixel receives the
    integral over its area, so the sum is preserved to round-off. ``centre_px`` (y, x) is the
    PSF's centre in its own pixel coordinates (default: the array centre ``(n − 1) / 2``); it
    lands on the middle pixel of the odd-sized output. Works for ``(H, W)`` and ``(C, H, W)``.
    """
    a = np.asarray(psf, dtype=np.float64)
    if a.ndim not in (2, 3):
        raise UserError(f"a PSF must be 2-D (or a stack of 3), got shape {a.shape}")
    if not (psf_arcmin_per_px > 0 and image_arcmin_per_px > 0):
        raise UserError("PSF and image pitches must be positive")
    if np.any(~np.isfinite(a)) or np.any(a < 0):
        raise UserError("a PSF must be finite and non-negative")
    h, w = a.shape[-2:]
    cy, cx = ((h - 1) / 2.0, (w - 1) / 2.0) if centre_px is None else centre_px
    ratio = psf_arcmin_per_px / image_arcmin_per_px

    def dst(n: int, c: float) -> tuple[int, float]:
        half_src = (max(c, n - 1 - c) + 0.5) * ratio  # in destination pixels
        half = max(0, math.ceil(half_src - 0.5 - 1e-9))
        return 2 * half + 1, float(half)

    ny, cdy = dst(h, cy)
    nx, cdx = dst(w, cx)
    ay = _overlap_matrix(h, cy, psf_arcmin_per_px, ny, cdy, image_arcmin_per_px)
    ax = _overlap_matrix(w, cx, psf_arcmin_per_px, nx, cdx, image_arcmin_per_px)
    out = ay @ a @ ax.T if a.ndim == 2 else np.stack([ay @ plane @ ax.T for plane in a])
    return np.clip(out, 0.0, None)


def pad_kernel(k: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Zero-pad an odd-sized, centred kernel (…, kh, kw) to a larger odd ``shape``."""
    kh, kw = k.shape[-2:]
    H, W = shape
    if (H - kh) % 2 or (W - kw) % 2 or H < kh or W < kw:
        raise ValueError(f"cannot centre-pad {k.shape} to {shape}")
    out = np.zeros(k.shape[:-2] + (H, W), dtype=k.dtype)
    oy, ox = (H - kh) // 2, (W - kw) // 2
    out[..., oy:oy + kh, ox:ox + kw] = k
    return out


# --------------------------------------------------------------------------- folding

def _fold_axis(a: np.ndarray, offset: int, n: int, axis: int, boundary: str,
               start: int = 0) -> np.ndarray:
    """Map a linear-convolution axis into the frame.

    The frame occupies linear indices ``offset … offset + n − 1``; ``a``'s index 0 is linear
    index ``start`` (so a sub-block of the linear result can be folded on its own).
    """
    a = np.moveaxis(a, axis, -1)
    L = a.shape[-1]
    out = np.zeros(a.shape[:-1] + (n,), dtype=a.dtype)
    lo = start - offset  # frame position of a[..., 0]
    if boundary == "zero":
        p0, p1 = max(0, lo), min(n, lo + L)
        if p1 > p0:
            out[..., p0:p1] = a[..., p0 - lo:p1 - lo]
        return np.moveaxis(out, -1, axis)
    k_lo = math.floor(lo / n)
    k_hi = math.ceil((lo + L) / n)
    for k in range(k_lo, k_hi):
        p0 = max(k * n, lo)
        p1 = min((k + 1) * n, lo + L)
        if p1 <= p0:
            continue
        src = a[..., p0 - lo:p1 - lo]
        q0, q1 = p0 - k * n, p1 - k * n
        if k % 2 == 0:
            out[..., q0:q1] += src
        else:  # mirrored block: position q maps to n-1-q
            out[..., n - q1:n - q0] += src[..., ::-1]
    return np.moveaxis(out, -1, axis)


def _segments(L: int, lo: int, n: int, boundary: str):
    """(source slice, destination slice, reversed) pieces mapping positions lo … lo+L−1
    of an axis onto the frame 0 … n−1 (mirror blocks alternate direction)."""
    out = []
    k_lo, k_hi = math.floor(lo / n), math.ceil((lo + L) / n)
    for k in range(k_lo, k_hi):
        if boundary == "zero" and k != 0:
            continue
        p0, p1 = max(k * n, lo), min((k + 1) * n, lo + L)
        if p1 <= p0:
            continue
        q0, q1 = p0 - k * n, p1 - k * n
        src = slice(p0 - lo, p1 - lo)
        if k % 2 == 0:
            out.append((src, slice(q0, q1), False))
        else:
            out.append((src, slice(n - q1, n - q0), True))
    return out


def fold_add(out: np.ndarray, block: np.ndarray, cy: int, cx: int, boundary: str,
             start: tuple[int, int]) -> None:
    """out (…, H, W) += the fold of a sub-block of a linear convolution, in place."""
    H, W = out.shape[-2:]
    sy = _segments(block.shape[-2], start[0] - cy, H, boundary)
    sx = _segments(block.shape[-1], start[1] - cx, W, boundary)
    for src_y, dst_y, rev_y in sy:
        for src_x, dst_x, rev_x in sx:
            b = block[..., src_y, src_x]
            if rev_y:
                b = b[..., ::-1, :]
            if rev_x:
                b = b[..., ::-1]
            out[..., dst_y, dst_x] += b


def _fold_once(a, cy, cx, H, W, bm, rm, boundary):
    """Fast path: every margin is at most one frame wide, so one mirror per side."""
    F = a[..., cy:cy + H, cx:cx + W].copy()
    if boundary == "zero":
        return F

    def cols(strip):  # fold the columns of a full-width strip
        o = strip[..., cx:cx + W].copy()
        if cx:
            o[..., :cx] += strip[..., :cx][..., ::-1]
        if rm:
            o[..., W - rm:] += strip[..., cx + W:][..., ::-1]
        return o

    if cy:
        F[..., :cy, :] += cols(a[..., :cy, :][..., ::-1, :])
    if bm:
        F[..., H - bm:, :] += cols(a[..., cy + H:, :][..., ::-1, :])
    if cx:
        F[..., :, :cx] += a[..., cy:cy + H, :cx][..., ::-1]
    if rm:
        F[..., :, W - rm:] += a[..., cy:cy + H, cx + W:][..., ::-1]
    return F


def fold(lin: np.ndarray, cy: int, cx: int, H: int, W: int, boundary: str,
         start: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Bring a linear convolution ``(…, H+Kh−1, W+Kw−1)`` (or a sub-block of it starting at
    linear index ``start``) back onto the ``(H, W)`` frame."""
    Lh, Lw = lin.shape[-2:]
    bm, rm = Lh - cy - H, Lw - cx - W
    if start == (0, 0) and 0 <= cy <= H and 0 <= cx <= W and 0 <= bm <= H and 0 <= rm <= W:
        return _fold_once(lin, cy, cx, H, W, bm, rm, boundary)
    out = _fold_axis(lin, cy, H, lin.ndim - 2, boundary, start[0])
    return _fold_axis(out, cx, W, out.ndim - 1, boundary, start[1])


# --------------------------------------------------------------------------- spectra

class SpectrumCache:
    """LRU cache of kernel spectra keyed by (kernel digest, padded shape, dtype)."""

    def __init__(self, max_entries: int = 16) -> None:
        self.max_entries = max_entries
        self._d: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self.hits = 0
        self.misses = 0

    @staticmethod
    def digest(k: np.ndarray) -> str:
        """Hex digest (BLAKE2b, 16 bytes) of a kernel's bytes and shape."""
        k = np.ascontiguousarray(k)
        return hashlib.blake2b(k.tobytes() + str(k.shape).encode(), digest_size=16).hexdigest()

    def get(self, k: np.ndarray, shape: tuple[int, int], dtype, workers: int,
            digest: str | None = None) -> np.ndarray:
        """rfft2 spectrum of kernel ``k`` padded to ``shape`` in ``dtype`` from the LRU cache,
        computed and stored (evicting the oldest) on a miss."""
        key = (digest or self.digest(k), shape, np.dtype(dtype).str)
        spec = self._d.get(key)
        if spec is not None:
            self.hits += 1
            self._d.move_to_end(key)
            return spec
        self.misses += 1
        spec = sfft.rfft2(np.asarray(k, dtype=dtype), s=shape, workers=workers)
        self._d[key] = spec
        if len(self._d) > self.max_entries:
            self._d.popitem(last=False)
        return spec

    def clear(self) -> None:
        """Empty the cache."""
        self._d.clear()


DEFAULT_CACHE = SpectrumCache()


def padded_shape(H: int, W: int, kh: int, kw: int) -> tuple[int, int]:
    """FFT shape (rows, cols) for linear convolution of an H x W image with a kh x kw kernel:
    ``next_fast_len`` of H + kh - 1 and W + kw - 1."""
    return (sfft.next_fast_len(H + kh - 1, real=True), sfft.next_fast_len(W + kw - 1, real=True))


# --------------------------------------------------------------------------- direct kernel

@nb.njit(cache=True, fastmath=True, inline="always")
def _direct_row(r, ys, xs, vals, psf, out):  # pragma: no cover - numba
    """Add every source's kernel row to output row ``r`` (all channels); ``ys`` ascending."""
    C = out.shape[0]
    Kh = psf.shape[1]
    Kw = psf.shape[2]
    shared = psf.shape[0] == 1
    lo = np.searchsorted(ys, r - Kh + 1)
    hi = np.searchsorted(ys, r, side="right")
    for s in range(lo, hi):
        ky = r - ys[s]
        x0 = xs[s]
        for c in range(C):
            v = vals[s, c]
            if v == 0.0:
                continue
            prow = psf[0 if shared else c, ky]
            row = out[c, r, x0:x0 + Kw]
            for kx in range(Kw):
                row[kx] += v * prow[kx]


@nb.njit(parallel=True, cache=True, fastmath=True)
def _direct_sources(ys, xs, vals, psf, out):  # pragma: no cover - numba
    """out[c, y+ky, x+kx] += vals[s, c] * psf[c or 0, ky, kx] (linear conv coordinates).

    ``ys`` must be ascending (np.nonzero order). Parallel over output rows (no write races);
    each output row visits only the sources whose kernel reaches it.
    """
    for r in nb.prange(out.shape[1]):
        _direct_row(r, ys, xs, vals, psf, out)


@nb.njit(cache=True, fastmath=True)
def _direct_sources_serial(ys, xs, vals, psf, out):  # pragma: no cover - numba
    """Serial twin of :func:`_direct_sources` for small jobs (no thread start-up)."""
    for r in range(out.shape[1]):
        _direct_row(r, ys, xs, vals, psf, out)


# --------------------------------------------------------------------------- far field

@dataclass
class FarField:
    """The smooth, wide part of a kernel, applied on a decimated grid.

    ``weight(dy_px, dx_px)`` gives the kernel weight (per unit source pixel) at a
    displacement in image pixels; it must be even in dy and in dx (a radial glare tail:
    one quadrant is evaluated and mirrored), vanish near 0 (the near kernel holds that part) and
    vary slowly on the scale of ``decimate`` pixels. ``total`` is its exact sum over all
    displacements inside the frame, so the far pass is rescaled to carry exactly that energy.
    """

    weight: Callable[[np.ndarray, np.ndarray], np.ndarray]
    decimate: int
    total: float
    support_px: int | None = None   # the weight vanishes beyond this radius
    bright_decimate: int | None = None  # finer step for the bright-source image
    #: node-sampled kernel spectra kept between calls (None: not cached)
    spectra: dict | None = field(default_factory=dict, repr=False, compare=False)


def _keys_matrix(n_fine: int, n_nodes: int, s: int, first_node: int) -> np.ndarray:
    """Keys (a = −1/2) cubic interpolation from coarse nodes to fine pixel centres.

    Node j (j = first_node … first_node + n_nodes − 1) sits at fine coordinate (j + ½)·s − ½.
    """
    u = (np.arange(n_fine) + 0.5) / s - 0.5
    i0 = np.floor(u).astype(int)
    t = u - i0
    m = np.zeros((n_fine, n_nodes))
    a = -0.5
    rows = np.arange(n_fine)
    for off in (-1, 0, 1, 2):
        d = np.abs(t - off)
        w = np.where(d <= 1, (a + 2) * d**3 - (a + 3) * d**2 + 1,
                     np.where(d < 2, a * d**3 - 5 * a * d**2 + 8 * a * d - 4 * a, 0.0))
        idx = np.clip(i0 + off - first_node, 0, n_nodes - 1)
        np.add.at(m, (rows, idx), w)
    return m


def _splat_matrix(n_fine: int, n_coarse: int, s: int):
    """Linear (moment-preserving) splat of fine pixels onto nodes −1 … n_coarse (sparse)."""
    from scipy.sparse import csr_matrix

    u = (np.arange(n_fine) + 0.5) / s - 0.5
    j0 = np.floor(u).astype(int)
    t = u - j0
    rows = np.concatenate([j0 + 1, j0 + 2])
    cols = np.concatenate([np.arange(n_fine)] * 2)
    vals = np.concatenate([1.0 - t, t])
    return csr_matrix((vals, (rows, cols)), shape=(n_coarse + 2, n_fine))


def far_pass(x: np.ndarray, far: FarField, boundary: str, workers: int,
             decimate: int | None = None) -> np.ndarray:
    """Apply ``far`` to ``x`` (C, H, W) float64 on a grid decimated by ``far.decimate``.

    Sources are splatted linearly onto coarse nodes (zeroth and first moments kept, so the
    error is second order in decimate / distance), convolved by float64 FFTs with the kernel
    sampled at the node spacing, folded at the frame edges (``reflect``) and interpolated back
    with Keys cubics. With ``reflect`` the result is rescaled to its exact energy.
    """
    C, H, W = x.shape
    s = max(1, int(far.decimate if decimate is None else decimate))
    Hc, Wc = -(-H // s), -(-W // s)
    sy = _splat_matrix(H, Hc, s)
    sx = _splat_matrix(W, Wc, s)
    X = np.stack([(sx @ (sy @ x[c]).T).T for c in range(C)])  # nodes -1 … Hc
    ny, nx = Hc + 2, Wc + 2
    hk_y, hk_x = ny - 1, nx - 1
    if far.support_px is not None:
        hk_y = min(hk_y, -(-far.support_px // s) + 1)
        hk_x = min(hk_x, -(-far.support_px // s) + 1)
    # only the nodes that carry light enter the FFT (a sparse bright image is a small box)
    occupied = np.nonzero(np.any(X != 0, axis=0))
    if occupied[0].size == 0:
        return np.zeros_like(x)
    r0, r1 = int(occupied[0].min()), int(occupied[0].max()) + 1
    c0, c1 = int(occupied[1].min()), int(occupied[1].max()) + 1
    Xs = X[:, r0:r1, c0:c1]
    by, bx = r1 - r0, c1 - c0
    # the far weight is radial: evaluate one quadrant and mirror it
    qy = (np.arange(0, hk_y + 1) * s).astype(np.float64)
    qx = (np.arange(0, hk_x + 1) * s).astype(np.float64)
    q = far.weight(qy[:, None], qx[None, :])
    q[qy >= H, :] = 0.0  # the kernel spans the frame's displacements only
    q[:, qx >= W] = 0.0
    q = np.concatenate([q[:0:-1], q], axis=0)
    Fc = np.concatenate([q[:, :0:-1], q], axis=1)
    shape = padded_shape(by, bx, 2 * hk_y + 1, 2 * hk_x + 1)
    spec = sfft.rfft2(Fc, s=shape, workers=workers)
    Y = sfft.irfft2(sfft.rfft2(Xs, s=shape, workers=workers) * spec, s=shape, workers=workers)
    # linear output index n <-> node (r0 - 1) + n - hk (rows), likewise for columns
    Y = Y[:, :by + 2 * hk_y, :bx + 2 * hk_x]
    start = (r0 - 1 - hk_y, c0 - 1 - hk_x)  # node of Y[:, 0, 0]
    if boundary == "reflect":
        F = np.zeros((C, Hc, Wc))
        fold_add(F, Y, 0, 0, "reflect", start)  # nodes 0 … Hc-1
        Y = np.pad(F, ((0, 0), (2, 2), (2, 2)), mode="symmetric")  # nodes -2 … Hc+1
    else:
        F = np.zeros((C, Hc + 4, Wc + 4))  # nodes -2 … Hc+1
        fold_add(F, Y, 0, 0, "zero", (start[0] + 2, start[1] + 2))
        Y = F
    first_y = first_x = -2
    from scipy.sparse import csr_matrix

    uy = csr_matrix(_keys_matrix(H, Y.shape[1], s, first_y))
    ux = csr_matrix(_keys_matrix(W, Y.shape[2], s, first_x))
    fine = np.stack([(ux @ (uy @ Y[c]).T).T for c in range(C)])
    np.clip(fine, 0.0, None, out=fine)
    if boundary == "reflect":
        for c in range(C):
            got = fine[c].sum()
            if got > 0:
                fine[c] *= x[c].sum() * far.total / got
    return fine


@nb.njit(parallel=True, cache=True)
def _csr_rows(indptr, indices, data, src, thr, out):  # pragma: no cover - numba
    """out[j] (+)= Σ_p data[p] · min(src[indices[p]], thr) for the CSR rows j of a sparse
    matrix (float64 sums; parallel over output rows, no write conflicts). ``src`` (n, L)."""
    n_out, L = out.shape
    for j in nb.prange(n_out):
        o = out[j]
        for p in range(indptr[j], indptr[j + 1]):
            w = data[p]
            r = src[indices[p]]
            for i in range(L):
                o[i] += w * min(np.float64(r[i]), thr)


@nb.njit(parallel=True, cache=True)
def _csr_cols(indptr, indices, data, src, out):  # pragma: no cover - numba
    """out[a, j, c] = Σ_p data[p] · src[a, indices[p], c] (a sparse matrix applied along the
    middle axis of ``src`` (A, n, C) → ``out`` (A, n_out, C); parallel over a)."""
    A, n_out, C = out.shape
    for a in nb.prange(A):
        for j in range(n_out):
            for c in range(C):
                out[a, j, c] = 0.0
            for p in range(indptr[j], indptr[j + 1]):
                w = data[p]
                for c in range(C):
                    out[a, j, c] += w * src[a, indices[p], c]


@nb.njit(parallel=True, cache=True)
def _interp_rows(indptr, indices, data, src, C, scale, out, rowsum, add):  # pragma: no cover
    """Rows of the Keys interpolation, clipped at 0: v[h] = max(Σ_p data[p] src[indices[p]],
    0) (src (n, W·C), channels interleaved). ``add``: out[h] += scale[c] · v[h]; else the
    per-row, per-channel sums of v into ``rowsum`` (H, C) (two calls: energy, then add)."""
    H = out.shape[0]
    L = src.shape[1]
    for h in nb.prange(H):
        v = np.zeros(L)
        for p in range(indptr[h], indptr[h + 1]):
            w = data[p]
            r = src[indices[p]]
            for i in range(L):
                v[i] += w * r[i]
        if add:
            o = out[h]
            for i in range(L):
                if v[i] > 0:
                    o[i] += scale[i % C] * v[i]
        else:
            for i in range(L):
                if v[i] > 0:
                    rowsum[h, i % C] += v[i]


def _alias_fold(q: np.ndarray, n: int, axis: int) -> np.ndarray:
    """Fold an even sequence given for offsets 0 … m (``q`` along ``axis``) onto 0 … n, the
    offsets of its period-2n extension (offset j > n lands on 2n − j, j ≥ 2n on j − 2n …),
    weighted for DCT-I: ``dct(out, type=1)[k] = Σ_{j ∈ Z} q(|j|) cos(π k j / n)``."""
    q = np.moveaxis(q, axis, 0)
    out = np.zeros((n + 1,) + q.shape[1:])
    for j0 in range(0, q.shape[0], n):  # blocks of n offsets: alternately up and down
        blk = q[j0:j0 + n]
        b = j0 // n
        if b % 2 == 0:
            out[:blk.shape[0]] += blk
        else:  # offsets j0 … j0+len-1 (j0 = b·n) land on n … n−len+1
            out[n - blk.shape[0] + 1:n + 1] += blk[::-1]
        if b:  # offsets ±j0 (j0 > 0) both land on 0 or n, where DCT-I counts a sample once
            out[0 if b % 2 == 0 else n] += blk[0]
    return np.moveaxis(out, 0, axis)


def _csr(m):
    from scipy.sparse import csr_matrix

    m = csr_matrix(m)
    return m.indptr.astype(np.int64), m.indices.astype(np.int64), m.data.astype(np.float64)


def far_pass_hwc(x: np.ndarray | None, thr: float, points, far: FarField, boundary: str,
                 workers: int, out: np.ndarray, shape_hwc: tuple[int, int, int],
                 decimate: int | None = None) -> None:
    """:func:`far_pass` channels-last, added into ``out`` (H, W·C) float64, in place.

    The source is ``min(x, thr)`` for an image ``x`` (H, W, C) (``thr`` = inf: all of it), or,
    with ``points = (ys, xs, vals)``, the point sources ``vals`` (n, C) at pixels (ys, xs)
    (the bright part, splatted straight from its pixel list). Same method and result as
    :func:`far_pass` (linear splat, node-sampled kernel, mirror fold, Keys cubics, energy
    rescaled to exactly ``far.total`` of the source with ``reflect``; equal to round-off,
    tested), but: no planar float64 copies of the image (the splat and the interpolation are
    sparse products done by numba on the (H, W, C) layout); with ``reflect`` the fold of
    the linear convolution with the even far kernel is computed as the convolution of the
    half-sample symmetric extension, i.e. by DCT-II on the Hc × Wc nodes (Martucci 1994)
    instead of an FFT over the occupied nodes plus twice the kernel's reach; the kernel's
    response is cached on ``far.spectra``; the interpolation (clipped at 0, rescaled)
    accumulates straight into ``out``.
    """
    H, W, C = shape_hwc
    s = max(1, int(far.decimate if decimate is None else decimate))
    Hc, Wc = -(-H // s), -(-W // s)
    ny, nx = Hc + 2, Wc + 2
    if points is None:
        sy = _csr(_splat_matrix(H, Hc, s))
        sx = _csr(_splat_matrix(W, Wc, s))
        A = np.zeros((ny, W * C))
        _csr_rows(*sy, x.reshape(H, W * C), float(thr), A)
        X = np.empty((ny, nx, C))
        _csr_cols(*sx, A.reshape(ny, W, C), X)
    else:
        ys, xs_, vals = points
        X = np.zeros((ny, nx, C))
        uy = (ys + 0.5) / s - 0.5
        ux = (xs_ + 0.5) / s - 0.5
        jy, jx = np.floor(uy).astype(np.int64), np.floor(ux).astype(np.int64)
        ty, tx = uy - jy, ux - jx
        for ry, wy in ((jy + 1, 1.0 - ty), (jy + 2, ty)):
            for rx, wx in ((jx + 1, 1.0 - tx), (jx + 2, tx)):
                np.add.at(X, (ry, rx), (wy * wx)[:, None] * vals)
    e_src = X.sum(axis=(0, 1))  # the splat keeps the sum (its columns sum to 1)
    Xc = np.moveaxis(X, -1, 0)  # (C, ny, nx) view for the transforms
    hk_y, hk_x = ny - 1, nx - 1
    if far.support_px is not None:
        hk_y = min(hk_y, -(-far.support_px // s) + 1)
        hk_x = min(hk_x, -(-far.support_px // s) + 1)
    if not np.any(e_src):
        return

    def quadrant() -> np.ndarray:  # the far weight is radial: one quadrant, mirrored later
        qy = (np.arange(0, hk_y + 1) * s).astype(np.float64)
        qx = (np.arange(0, hk_x + 1) * s).astype(np.float64)
        q = far.weight(qy[:, None], qx[None, :])
        q[qy >= H, :] = 0.0  # the kernel spans the frame's displacements only
        q[:, qx >= W] = 0.0
        return q

    def cached(key, make):
        spec = far.spectra.get(key) if far.spectra is not None else None
        if spec is None:
            spec = make()
            if far.spectra is not None:
                if len(far.spectra) >= 4:
                    far.spectra.pop(next(iter(far.spectra)))
                far.spectra[key] = spec
        return spec

    if boundary == "reflect":
        # symmetric convolution (Martucci 1994): the reflecting fold of a linear convolution
        # with an even kernel is the convolution of the half-sample symmetric extension of
        # the frame, diagonalised by the DCT-II: y = IDCT-II(DCT-II(x) · H), H the real
        # spectrum of the kernel wrapped onto the 2·Hc × 2·Wc period. The splat's edge nodes
        # (−1 and Hc) fold onto their mirrors 0 and Hc − 1 first.
        Xf = np.ascontiguousarray(Xc[:, 1:-1, 1:-1])
        Xf[:, 0, :] += Xc[:, 0, 1:-1]
        Xf[:, -1, :] += Xc[:, -1, 1:-1]
        Xf[:, :, 0] += Xc[:, 1:-1, 0]
        Xf[:, :, -1] += Xc[:, 1:-1, -1]
        Xf[:, 0, 0] += Xc[:, 0, 0]
        Xf[:, 0, -1] += Xc[:, 0, -1]
        Xf[:, -1, 0] += Xc[:, -1, 0]
        Xf[:, -1, -1] += Xc[:, -1, -1]

        def response() -> np.ndarray:
            # H[k1, k2] = Σ_n h(n1, n2) cos(π k1 n1 / Hc) cos(π k2 n2 / Wc) over all offsets:
            # the quadrant folded onto 0 … Hc (offsets n and 2·Hc − n alias), then DCT-I
            q = _alias_fold(_alias_fold(quadrant(), Hc, 0), Wc, 1)
            return np.ascontiguousarray(sfft.dctn(q, type=1, workers=workers)[:Hc, :Wc])

        Hk = cached(("dct", s, hk_y, hk_x, H, W), response)
        F = sfft.idctn(sfft.dctn(Xf, type=2, axes=(1, 2), workers=workers) * Hk, type=2,
                       axes=(1, 2), workers=workers, overwrite_x=True)
        Y = np.pad(F, ((0, 0), (2, 2), (2, 2)), mode="symmetric")  # nodes -2 … Hc+1
    else:
        # only the nodes that carry light enter the FFT (a sparse bright image is a small box)
        occupied = np.nonzero(np.any(X != 0, axis=-1))
        r0, r1 = int(occupied[0].min()), int(occupied[0].max()) + 1
        c0, c1 = int(occupied[1].min()), int(occupied[1].max()) + 1
        Xs = Xc[:, r0:r1, c0:c1]
        by, bx = r1 - r0, c1 - c0
        shape = padded_shape(by, bx, 2 * hk_y + 1, 2 * hk_x + 1)

        def kernel_spectrum() -> np.ndarray:
            q = quadrant()
            q = np.concatenate([q[:0:-1], q], axis=0)
            return sfft.rfft2(np.concatenate([q[:, :0:-1], q], axis=1), s=shape,
                              workers=workers)

        spec = cached(("fft", s, hk_y, hk_x, H, W, shape), kernel_spectrum)
        Y = sfft.irfft2(sfft.rfft2(Xs, s=shape, workers=workers) * spec, s=shape,
                        workers=workers)
        Y = Y[:, :by + 2 * hk_y, :bx + 2 * hk_x]
        start = (r0 - 1 - hk_y, c0 - 1 - hk_x)  # node of Y[:, 0, 0]
        F = np.zeros((C, Hc + 4, Wc + 4))  # nodes -2 … Hc+1
        fold_add(F, Y, 0, 0, "zero", (start[0] + 2, start[1] + 2))
        Y = F
    ky = _keys_matrix(H, Y.shape[1], s, -2)
    kx = _keys_matrix(W, Y.shape[2], s, -2)
    # columns to fine (nodes a, fine w, c), then the rows straight into out (H, W·C), clipped
    # at 0 and (reflect) rescaled to the exact energy far.total × the source's
    P = np.empty((Y.shape[1], W, C))
    _csr_cols(*_csr(kx), np.ascontiguousarray(np.moveaxis(Y, 0, -1)), P)
    P2 = P.reshape(Y.shape[1], W * C)
    cy_ = _csr(ky)
    scale = np.ones(C)
    rowsum = np.zeros((H, C))
    if boundary == "reflect":
        _interp_rows(*cy_, P2, C, scale, out, rowsum, False)
        got = rowsum.sum(axis=0)
        scale = np.where(got > 0, e_src * far.total / np.where(got > 0, got, 1.0), 1.0)
    _interp_rows(*cy_, P2, C, scale, out, rowsum, True)


# --------------------------------------------------------------------------- fused passes
# The convolution runs channels-last, (H, W, C) like the images: no transposes. fastmath
# without nnan/ninf, so NaN and inf still propagate into the row sums (the input checks).
_FM = {"reassoc", "contract", "arcp", "nsz"}


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def _prepare(x, xi, thr, thr_hi, buf, rowsum, rowneg, rowbright, rowstat,
             rowbits):  # pragma: no cover - numba
    """One read of the image ``x`` (H, W, C): ``buf[y, :W] = min(x, thr)`` zero-padded to
    buf's width, per-row float64 sums (NaN / inf show there), counts of negative values and
    of values above ``thr``; for the HDR precision rule ``rowstat[y] = (·, ·, Σ min(x, thr)²,
    values above thr_hi)`` and ``rowbits[y] = (max x, min positive x)`` as the bit patterns
    of ``xi`` (x viewed as integers: for non-negative floats the order is the same, and the
    integer max / min vectorise where the float ones, NaN-aware, do not)."""
    H, W, C = x.shape
    Wp = buf.shape[1]
    t = x.dtype.type(thr)
    th = x.dtype.type(thr_hi)
    zero = x.dtype.type(0)
    izero = xi.dtype.type(0)
    ibig = xi.dtype.type(np.iinfo(xi.dtype).max)
    x2 = x.reshape(H, W * C)
    i2 = xi.reshape(H, W * C)
    b2 = buf.reshape(H, Wp * C)
    for y in nb.prange(H):
        xr = x2[y]
        ir = i2[y]
        b = b2[y]
        s = 0.0
        neg = 0
        nbr = 0
        nhi = 0
        sq = zero  # in the image's precision: an estimate for the error bound
        mx = izero
        mn = ibig
        for j in range(W * C):  # branch-free, one type per quantity: vectorised
            v = xr[j]
            s += v
            neg += v < zero
            nbr += v > t
            nhi += v > th
            d = min(v, t)
            b[j] = d
            sq += d * d
            iv = ir[j]
            mx = max(mx, iv)
            mn = min(mn, iv if iv > izero else ibig)
        for j in range(W * C, Wp * C):
            b[j] = 0
        rowsum[y] = s
        rowneg[y] = neg
        rowbright[y] = nbr
        rowstat[y, 2] = sq
        rowstat[y, 3] = nhi
        rowbits[y, 0] = mx
        rowbits[y, 1] = mn


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def _sample_stats(s, thr):  # pragma: no cover - numba
    """(min positive, Σ min(s, thr)², count) of a strided sample ``s`` (h, w, C)."""
    h, w, C = s.shape
    mins = np.full(h, np.inf)
    sqs = np.zeros(h)
    t = s.dtype.type(thr)
    for y in nb.prange(h):
        mn = np.inf
        sq = 0.0
        for i in range(w):
            for c in range(C):
                v = s[y, i, c]
                if v > 0:
                    mn = min(mn, v)
                d = np.float64(min(v, t))
                sq += d * d
        mins[y] = mn
        sqs[y] = sq
    return mins.min(), sqs.sum(), h * w * C


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def _clamp(buf, W, t, rowsq, rowbright):  # pragma: no cover - numba
    """buf[:, :W] = min(buf, t) in place, with the per-row Σ buf² (float64) and the per-row
    count of values that were above ``t``."""
    H, _, C = buf.shape
    tt = buf.dtype.type(t)
    for y in nb.prange(H):
        sq = 0.0
        nbr = 0
        r = buf[y]
        for i in range(W):
            for c in range(C):
                v = r[i, c]
                nbr += v > tt
                d = min(v, tt)
                r[i, c] = d
                sq += np.float64(d) * d
        rowsq[y] = sq
        rowbright[y] = nbr


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def _cmul(z, k):  # pragma: no cover - numba
    """z[y, i, c] *= k[0 or c, y, i], in place (kernel spectra shared or per channel)."""
    H, W, C = z.shape
    shared = k.shape[0] == 1
    for y in nb.prange(H):
        zr = z[y]
        for i in range(W):
            if shared:
                kv = k[0, y, i]
                for c in range(C):
                    zr[i, c] *= kv
            else:
                for c in range(C):
                    zr[i, c] *= k[c, y, i]


@nb.njit(parallel=True, cache=True)
def _gather_rows(src, ptr, idx, dst):  # pragma: no cover - numba
    """dst[q] = Σ src[idx[j]] for j in ptr[q] … ptr[q+1]−1 (the row fold), rows flattened."""
    H, W = dst.shape
    for q in nb.prange(H):
        row = dst[q]
        j0, j1 = ptr[q], ptr[q + 1]
        if j1 == j0:
            for i in range(W):
                row[i] = 0
            continue
        s = src[idx[j0]]
        for i in range(W):
            row[i] = s[i]
        for j in range(j0 + 1, j1):
            s = src[idx[j]]
            for i in range(W):
                row[i] += s[i]


@nb.njit(cache=True)
def _add_block_rows(r, block, rowmap, x0):  # pragma: no cover - numba
    """r[rowmap[l], x0 + j, c] += block[c, l, j] (block rows mapped into the frame; serial:
    mirrored rows may land on the same frame row, and the block is small)."""
    C, L, Bw = block.shape
    for c in range(C):
        for l in range(L):
            q = rowmap[l]
            if q < 0:
                continue
            dst = r[q]
            src = block[c, l]
            for j in range(Bw):
                dst[x0 + j, c] += src[j]


@nb.njit(parallel=True, cache=True, fastmath=_FM)
def _finish(r, s0, d0, ln, rv, veilrow, add, has_add, out, rowsum):  # pragma: no cover
    """Column fold of the row-folded linear result ``r`` (H, ≥ Wl, C) by the segments
    (s0, d0, ln, rv), plus the veil (``veilrow``, W·C) and the far pass ``add`` (H, W·C),
    clipped at 0 into the float32 ``out`` (H, W, C), with the per-row float64 energy.
    Each output pixel sums 1–3 terms (frame + mirrored margins) in r's precision."""
    H, W, C = out.shape
    Wr = r.shape[1]
    r2 = r.reshape(H, Wr * C)
    o2 = out.reshape(H, W * C)
    for y in nb.prange(H):
        src = r2[y]
        o = np.empty_like(src[:W * C])  # accumulate in r's precision
        for j in range(W * C):
            o[j] = veilrow[j]
        for g in range(s0.shape[0]):  # forward segments: contiguous adds (vectorised)
            if not rv[g]:
                n = ln[g] * C
                a = o[d0[g] * C:d0[g] * C + n]
                b = src[s0[g] * C:s0[g] * C + n]
                for j in range(n):
                    a[j] += b[j]
        for g in range(s0.shape[0]):  # mirrored segments
            if rv[g]:
                sg, dg, n = s0[g], d0[g], ln[g]
                for i in range(n):
                    for c in range(C):
                        o[(dg + i) * C + c] += src[(sg + n - 1 - i) * C + c]
        if has_add:
            ar = add[y]
            for j in range(W * C):
                o[j] += ar[j]
        dst = o2[y]
        e = 0.0
        for j in range(W * C):
            f = np.float32(max(o[j], 0.0))
            dst[j] = f
            e += f
        rowsum[y] = e


def _axis_map(L: int, lo: int, n: int, boundary: str) -> np.ndarray:
    """Frame index (or −1 if the light is discarded) of positions lo … lo+L−1 of an axis."""
    p = lo + np.arange(L, dtype=np.int64)
    if boundary == "zero":
        return np.where((p >= 0) & (p < n), p, -1)
    k = np.floor_divide(p, n)
    q = p - k * n
    return np.where(k % 2 == 0, q, n - 1 - q)


def _gather_index(rowmap: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists (ptr, idx) of the source rows landing on each frame row."""
    valid = np.nonzero(rowmap >= 0)[0]
    order = valid[np.argsort(rowmap[valid], kind="stable")]
    counts = np.bincount(rowmap[valid], minlength=n)
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, order.astype(np.int64)


def _column_segments(L: int, lo: int, n: int, boundary: str):
    seg = _segments(L, lo, n, boundary)
    s0 = np.array([s.start for s, _, _ in seg], dtype=np.int64)
    d0 = np.array([d.start for _, d, _ in seg], dtype=np.int64)
    ln = np.array([s.stop - s.start for s, _, _ in seg], dtype=np.int64)
    rv = np.array([r for _, _, r in seg], dtype=np.bool_)
    return s0, d0, ln, rv


class _threads:
    """Use ``n`` numba threads inside the block (``workers`` applies to numba kernels too)."""

    def __init__(self, n: int) -> None:
        self.n = max(1, min(int(n), nb.config.NUMBA_NUM_THREADS))

    def __enter__(self):
        self.old = nb.get_num_threads()
        nb.set_num_threads(self.n)

    def __exit__(self, *exc):
        nb.set_num_threads(self.old)


class _Workspace(threading.local):
    """Per-thread scratch arrays of the dim pass, kept between calls of the same size so
    that large temporaries are not freshly mapped (and zeroed by the kernel) on every call.
    At most ``max_bytes`` are kept; :func:`release_workspace` frees them."""

    max_bytes = 256 * 2**20

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple, dtype) -> np.ndarray:
        a = self.arrays.get(name)
        if a is not None and a.shape == shape and a.dtype == dtype:
            return a
        a = np.empty(shape, dtype=dtype)
        others = sum(v.nbytes for k, v in self.arrays.items() if k != name)
        if others + a.nbytes <= self.max_bytes:
            self.arrays[name] = a
        else:
            self.arrays.pop(name, None)
        return a


_WORKSPACE = _Workspace()


def release_workspace() -> None:
    """Free the scratch arrays :func:`convolve` keeps for the calling thread."""
    _WORKSPACE.arrays.clear()


# --------------------------------------------------------------------------- main entry

@dataclass
class ConvolutionResult:
    """A convolved image and a dict of how it was computed."""
    image: np.ndarray
    info: dict


def _as_stack(data: np.ndarray) -> tuple[np.ndarray, bool]:
    a = np.asarray(data)
    if a.ndim == 2:
        return a[None], False
    if a.ndim == 3:
        return np.moveaxis(a, -1, 0), True
    raise UserError(f"image must be (H, W) or (H, W, C), got {a.shape}")


# float32 direct sums of positive terms: relative error <= (n + 2) * 2**-24 per pixel
_BRIGHT_F32_MAX = 1024
# below this many padded samples (rows x columns x channels) everything runs on one thread
_THREADS_MIN_SAMPLES = 1 << 20


#: (_BRIGHT_F32_MAX + 2) * 2**-24: the relative error bound of the float32 bright sums
_BRIGHT_F32_BOUND = (_BRIGHT_F32_MAX + 2) * 2.0**-24
_EPS32 = float(np.finfo(np.float32).eps)
#: round-off model of the dim pass (calibrated in docs/vision.md, "HDR precision rule"):
#: max |error| over the frame <= eps · (C_LOC · max(dim) + C_GLOB · sqrt(log2 N) · RMS(dim))
HDR_C_LOC = 2.0
HDR_C_GLOB = 4.0
#: extra seconds per padded sample (× channels) of a float64 dim pass over a float32 one
_F64_DIM_EXTRA = 1.0e-8


def dim_error_bound(dtype, dim_max: float, dim_rms: float, n_samples: int) -> float:
    """Absolute round-off bound of the dim pass in ``dtype`` (any output pixel): the FFT
    convolution's error near the largest dim value (``C_LOC · eps · max``) plus the error
    spread over the whole frame, which grows like sqrt(log2 N) × the RMS of the input."""
    eps = float(np.finfo(dtype).eps)
    return eps * (HDR_C_LOC * dim_max
                  + HDR_C_GLOB * math.sqrt(math.log2(max(n_samples, 2))) * dim_rms)


def _per_floor(err: float, floor: float) -> float:
    if err == 0 or math.isinf(floor):
        return 0.0
    return err / floor if floor > 0 else math.inf


def _floor_weight(k: np.ndarray, H: int, W: int, boundary: str) -> float:
    """Lower bound of out / min(x) (light kept in the frame): 1 with the reflecting
    boundary; with ``zero``, the smallest kernel mass falling inside the frame at a corner."""
    if boundary == "reflect":
        return 1.0
    kh, kw = k.shape[-2:]
    cy, cx = kh // 2, kw // 2
    y0, y1 = max(0, cy - H + 1), min(kh, cy + H)
    x0, x1 = max(0, cx - W + 1), min(kw, cx + W)
    q = [k[:, y0:cy + 1, x0:cx + 1], k[:, y0:cy + 1, cx:x1], k[:, cy:y1, x0:cx + 1],
         k[:, cy:y1, cx:x1]]
    return float(min(float(b.sum(axis=(1, 2)).min()) for b in q))


def _threshold_for(budget_abs: float, dim_rms: float, n_samples: int) -> float:
    """Largest float32 threshold T with dim_error_bound(float32, T, rms) <= budget_abs (≤ 0:
    none; the float32 pass cannot meet the budget whatever the split)."""
    if math.isinf(budget_abs):
        return math.inf
    t = (budget_abs - dim_error_bound(np.float32, 0.0, dim_rms, n_samples)) / (
        _EPS32 * HDR_C_LOC)
    return float(np.nextafter(np.float32(t), np.float32(0))) if t > 0 else 0.0


def _bright_cost(n: int, kh: int, kw: int, C: int, n_samples: int, dim32: bool) -> float:
    """Estimated seconds of the bright pass for ``n`` bright values (pixel × channel; the
    direct sums skip zero channels) by the method auto picks."""
    if n == 0:
        return 0.0
    f32 = dim32 and n <= _BRIGHT_F32_MAX * C
    return min(n * kh * kw / (4.5e9 if f32 else 1.5e9), 2.0 * C * n_samples * 2.5e-8)


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def auto_workers() -> int:
    """Threads for ``workers="auto"``: 2 (at most the CPUs available to this process), or 1
    when the machine is already oversubscribed — 1-minute load average ≥ CPUs + 1, i.e.
    other processes keep every core busy, and a second thread would mostly wait for a core
    at each hand-over (measured on the shared 2-core machine: 2.7× → 3.8× against
    fftconvolve at the benchmark size, 1.4× → 2.7× at 1024 × 512)."""
    n = min(2, _cpus())
    try:
        if os.getloadavg()[0] >= _cpus() + 1:
            n = 1
    except (AttributeError, OSError):
        pass
    return n


def convolve(data: np.ndarray, kernel: np.ndarray, *, boundary: str = "reflect",
             hdr_split: bool = True, bright_k: float = 10.0, bright_method: str = "auto",
             far: FarField | None = None, workers: int | str = "auto", dim_dtype="auto",
             cache: SpectrumCache | None = None,
             stimulus_cache: dict | None = None, far_mode: str = "auto",
             bright_dtype: str = "auto", hdr_tol: float = 1e-3) -> ConvolutionResult:
    """Convolve an HDR image with a PSF kernel; see the module docstring for the method.

    ``bright_dtype`` (direct bright pass): ``"auto"`` sums in float32 when the dim pass is
    float32 and there are at most 1024 bright pixels (all terms positive: relative error
    ≤ (n + 2)·2⁻²⁴ ≤ 6.1·10⁻⁵ per pixel), else float64; or ``"float32"`` / ``"float64"``.
    ``far_mode``: ``"auto"`` skips the wide-tail (far) pass when the image has no bright
    pixels and spreads the tail's energy as a uniform veil instead; ``"always"`` runs it.
    ``stimulus_cache``: a dict owned by the caller for ONE image; the image's spectra are
    stored there per padded shape and reused on the next call (same image, other kernel).
    ``workers``: threads for the FFTs (``scipy.fft``) and for the numba passes, used when the
    padded problem has at least 2²⁰ samples (rows × columns × channels); smaller jobs run on
    one thread, where thread hand-overs would cost more than they save. ``"auto"`` (default):
    :func:`auto_workers` — 2, or 1 on an oversubscribed machine. ``info["workers"]`` is the
    number used.
    ``dim_dtype``: ``"auto"`` (the HDR precision rule of the module docstring: every lit pixel
    within ``hdr_tol`` by the round-off bound) or ``np.float32`` / ``np.float64`` forced.
    Returns the float32 image (same layout as ``data``) and an ``info`` dict with
    ``energy_in``, ``energy_out``, ``bright_pixels``, ``bright_threshold``, ``bright_method``,
    ``padded_shape`` and per-pass seconds.
    """
    if boundary not in BOUNDARIES:
        raise UserError(f"boundary must be one of {BOUNDARIES}, got {boundary!r}")
    if far_mode not in ("auto", "always"):
        raise UserError(f"far_mode must be 'auto' or 'always', got {far_mode!r}")
    if bright_method not in ("auto", "direct", "fft"):
        raise UserError(f"bright_method must be auto, direct or fft, got {bright_method!r}")
    if bright_dtype not in ("auto", "float32", "float64"):
        raise UserError(f"bright_dtype must be auto, float32 or float64, got {bright_dtype!r}")
    if isinstance(dim_dtype, str) and dim_dtype == "auto":
        dim_dtype = None
    else:
        try:
            dim_dtype = np.dtype(dim_dtype)
        except TypeError:
            dim_dtype = None if dim_dtype is None else np.dtype(object)
        if dim_dtype is None or dim_dtype not in (np.float32, np.float64):
            raise UserError(f"dim_dtype must be 'auto', float32 or float64, got {dim_dtype}")
    if not (0 < hdr_tol < 1):
        raise UserError(f"hdr_tol must be between 0 and 1, got {hdr_tol}")
    if workers == "auto":
        workers = auto_workers()
    elif isinstance(workers, str) or int(workers) < 1:
        raise UserError(f"workers must be a positive integer or 'auto', got {workers!r}")
    workers = int(workers)
    shp, kshp = np.shape(data), np.shape(kernel)
    if len(shp) in (2, 3) and len(kshp) in (2, 3):
        ph, pw = padded_shape(shp[0], shp[1], kshp[-2] | 1, kshp[-1] | 1)
        if ph * pw * (shp[2] if len(shp) == 3 else 1) < _THREADS_MIN_SAMPLES:
            workers = 1  # small jobs: handing work to a second thread costs more than it saves
    with _threads(workers):
        return _convolve(data, kernel, boundary, hdr_split, bright_k, bright_method, far,
                         workers, dim_dtype,
                         DEFAULT_CACHE if cache is None else cache, stimulus_cache, far_mode,
                         bright_dtype, hdr_tol)


def _convolve(data, kernel, boundary, hdr_split, bright_k, bright_method, far, workers,
              dim_dtype, cache, stimulus_cache, far_mode, bright_dtype,
              hdr_tol) -> ConvolutionResult:
    t0 = time.perf_counter()
    a = np.asarray(data)
    if a.ndim not in (2, 3):
        raise UserError(f"image must be (H, W) or (H, W, C), got {a.shape}")
    channels_last = a.ndim == 3
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float32)
    H, W = a.shape[:2]
    C = a.shape[2] if channels_last else 1
    x = np.ascontiguousarray(a.reshape(H, W, C))
    k = np.asarray(kernel, dtype=np.float64)
    if k.ndim == 2:
        k = k[None]
    if k.shape[0] not in (1, C):
        raise UserError(f"kernel has {k.shape[0]} planes for an image with {C} channels")
    kh, kw = k.shape[-2:]
    if kh % 2 == 0 or kw % 2 == 0:
        # even sizes: centre taken at index K // 2; one zero row/column appended keeps it there
        k = np.pad(k, ((0, 0), (0, int(kh % 2 == 0)), (0, int(kw % 2 == 0))))
        kh, kw = k.shape[-2:]
    cy, cx = kh // 2, kw // 2
    if np.any(k < 0) or not np.all(np.isfinite(k)):
        raise UserError("kernel must be finite and non-negative")
    shape = padded_shape(H, W, kh, kw)
    Hl, Wl = H + kh - 1, W + kw - 1
    info: dict = {"padded_shape": list(shape), "boundary": boundary, "workers": workers}

    # ---- threshold for the split (from a strided sample: a heuristic, not a statistic)
    thr = math.inf
    auto = dim_dtype is None
    n_samples = shape[0] * shape[1]
    wfloor = _floor_weight(k, H, W, boundary)
    tol_dim = hdr_tol - _BRIGHT_F32_BOUND - 2.0**-24
    t_low = math.inf
    if hdr_split:
        step = max(1, int(math.ceil(math.sqrt(H * W / 2.5e5))))
        sample = x[::step, ::step]
        p99 = float(np.percentile(sample, 99.0)) if sample.size else 0.0
        # an all-black image with a few lit pixels has p99 = 0: then every lit pixel is bright
        thr = bright_k * max(p99, float(np.finfo(np.float32).tiny))
        # representable in float32 and float64, so that dim + bright = x exactly
        thr = float(np.float32(thr)) if math.isfinite(thr) and thr < 3e38 else math.inf
        if auto and sample.size:
            # the HDR precision rule's threshold estimated on the sample (its darkest pixel
            # is no darker than the image's: checked on the exact statistics below)
            s_min, s_sq, s_n = _sample_stats(sample, thr)
            t_low = _threshold_for(tol_dim * s_min * wfloor, math.sqrt(s_sq / s_n), n_samples)
    t_split = min(thr, t_low) if t_low > 0 else thr

    # ---- one pass over the image: checks, energy, split, dim image padded for the FFT
    t1 = time.perf_counter()
    dt = np.dtype(np.float32) if auto else dim_dtype
    Wf = shape[1] // 2 + 1
    rowsum = np.empty(H)
    rowneg = np.empty(H, dtype=np.int64)
    rowbright = np.empty(H, dtype=np.int64)
    rowstat = np.empty((H, 4))

    itype = np.int32 if x.dtype == np.float32 else np.int64
    rowbits = np.empty((H, 2), dtype=itype)

    def prepare(t, dtype):
        b = _WORKSPACE.get("buf", (H, shape[1], C), dtype)
        _prepare(x, x.view(itype), t, thr, b, rowsum, rowneg, rowbright, rowstat, rowbits)
        return b

    buf = prepare(t_split, dt)
    energy_in = float(rowsum.sum())
    if not math.isfinite(energy_in) or rowneg.any():
        raise UserError("image must be finite and non-negative (linear luminance)")
    # ---- HDR precision rule (module docstring, step 2): the float32 dim pass's round-off
    # bound must stay below tol_dim of the darkest lit pixel. If the P99 threshold does not
    # give that, lower the threshold (more pixels to the exact bright pass) or run the dim
    # pass in float64, whichever the cost model says is cheaper
    bits = np.array([rowbits[:, 0].max(), rowbits[:, 1].min()], dtype=itype)
    xmax, xmin_pos = (float(v) for v in bits.view(x.dtype))
    floor = math.inf if bits[1] == np.iinfo(itype).max else xmin_pos * wfloor

    def rms_now() -> float:
        return math.sqrt(float(rowstat[:, 2].sum()) / (H * W * C))

    rms = rms_now()
    rule = "p99" if hdr_split else "no split"
    if auto:
        n0 = int(rowstat[:, 3].sum())  # bright values at the P99 threshold
        if t_split < thr:  # lowered from the sample's estimate: confirm on exact statistics
            rule = "lowered threshold"
            cost_low = _bright_cost(int(rowbright.sum()), kh, kw, C, n_samples, True)
            cost_f64 = _F64_DIM_EXTRA * C * n_samples + _bright_cost(n0, kh, kw, C,
                                                                     n_samples, False)
            ok = _per_floor(dim_error_bound(np.float32, min(t_split, xmax), rms, n_samples),
                            floor) <= tol_dim
            if not ok:  # the image has darker pixels than the sample: lower further
                t_new = _threshold_for(tol_dim * floor, rms, n_samples)
                if 0 < t_new < t_split:
                    rowsq = np.empty(H)
                    _clamp(buf, W, t_new, rowsq, rowbright)  # buf = min(x, t_new)
                    rowstat[:, 2] = rowsq
                    t_split, rms, ok = t_new, rms_now(), True
                    cost_low = _bright_cost(int(rowbright.sum()), kh, kw, C, n_samples, True)
            if ok and cost_low <= cost_f64:
                thr = t_split
            else:  # too many pixels between the thresholds (a bright sky): float64
                dt = np.dtype(np.float64)
                t_split = thr
                buf = prepare(thr, dt)
                rms = rms_now()
                rule = ("p99" if hdr_split else "no split") + ", float64 dim pass"
        elif _per_floor(dim_error_bound(np.float32, min(thr, xmax), rms, n_samples),
                        floor) > tol_dim:  # (no split, or the sample saw no dark pixel)
            dt = np.dtype(np.float64)
            buf = prepare(thr, dt)
            rule += ", float64 dim pass"
    thr = t_split
    dim_bound = _per_floor(dim_error_bound(dt, min(thr, xmax), rms, n_samples), floor)
    info["dim_dtype"] = dt.name
    info["hdr_rule"] = rule
    info["dim_error_bound"] = dim_bound
    info["darkest_lit_pixel"] = floor if math.isfinite(floor) else None
    dim_dtype = dt
    cdtype = np.result_type(dim_dtype, np.complex64)
    rows = np.nonzero(rowbright)[0]
    if rows.size:
        ry, bx = np.nonzero(np.any(x[rows] > thr, axis=-1))
        ys, xs_ = rows[ry], bx
    else:
        ys = xs_ = np.zeros(0, dtype=np.int64)
    n_bright = int(ys.size)
    info["bright_threshold"] = thr if math.isfinite(thr) else None
    info["bright_pixels"] = n_bright
    info["prepare_seconds"] = time.perf_counter() - t1

    digests = [SpectrumCache.digest(k[i]) for i in range(k.shape[0])]

    # ---- dim pass: rows by real FFT, columns by complex FFT (zero rows padded there only)
    t1 = time.perf_counter()
    key = (shape, dim_dtype.str, "hwc", thr)
    spec = _WORKSPACE.get("spec", (shape[0], Wf, C), cdtype)
    if stimulus_cache is not None and key in stimulus_cache:
        spec[...] = stimulus_cache[key]
    else:
        spec[:H] = sfft.rfft(buf, axis=1, workers=workers)
        spec[H:] = 0
        # in place: the array is already padded, contiguous and complex
        spec = sfft.fft(spec, axis=0, workers=workers, overwrite_x=True)
        if stimulus_cache is not None:
            stimulus_cache[key] = spec.copy()
    kspec = [cache.get(k[i], shape, dim_dtype, workers, digests[i]) for i in range(k.shape[0])]
    _cmul(spec, kspec[0][None] if len(kspec) == 1 else np.stack(kspec))
    spec = sfft.ifft(spec, axis=0, workers=workers, overwrite_x=True)
    # fold the rows here (half-transformed: rows in space, columns in frequency), so the
    # last inverse transform runs on H rows only; the columns are folded at the end
    ptr, idx = _gather_index(_axis_map(Hl, -cy, H, boundary), H)
    folded = _WORKSPACE.get("folded", (H, Wf, C), cdtype)
    _gather_rows(spec.reshape(spec.shape[0], Wf * C), ptr, idx, folded.reshape(H, Wf * C))
    r = sfft.irfft(folded, n=shape[1], axis=1, workers=workers)
    info["dim_seconds"] = time.perf_counter() - t1

    # ---- bright pass (direct sums or float64 FFTs), added to the row-folded linear result
    t2 = time.perf_counter()
    method = "none"
    if n_bright:
        f32 = bright_dtype == "float32" or (
            bright_dtype == "auto" and dim_dtype == np.float32 and n_bright <= _BRIGHT_F32_MAX)
        bdt = np.float32 if f32 else np.float64
        vals = np.maximum(x[ys, xs_].astype(np.float64) - thr, 0.0)  # (n, C)
        cost_direct = n_bright * kh * kw * C / (4.5e9 if f32 else 1.5e9)
        cost_fft = 2.0 * C * shape[0] * shape[1] * 2.5e-8
        method = bright_method
        if method == "auto":
            method = "direct" if cost_direct < cost_fft else "fft"
        if method == "direct":  # only the block the sources reach
            y0, x0 = int(ys.min()), int(xs_.min())
            blin = np.zeros((C, int(ys.max()) - y0 + kh, int(xs_.max()) - x0 + kw), dtype=bdt)
            fn = _direct_sources if n_bright * kh * kw * C > 4_000_000 else \
                _direct_sources_serial
            fn((ys - y0).astype(np.int64), (xs_ - x0).astype(np.int64),
               np.ascontiguousarray(vals, dtype=bdt), np.ascontiguousarray(k, dtype=bdt), blin)
            info["bright_dtype"] = "float32" if f32 else "float64"
        else:
            y0 = x0 = 0
            b = np.zeros((C, H, W))
            b[:, ys, xs_] = vals.T
            bspec = sfft.rfft2(b, s=shape, workers=workers)
            if k.shape[0] == 1:
                bspec *= cache.get(k[0], shape, np.float64, workers, digests[0])
            else:
                for c in range(C):
                    bspec[c] *= cache.get(k[c], shape, np.float64, workers, digests[c])
            blin = np.ascontiguousarray(
                sfft.irfft2(bspec, s=shape, workers=workers)[:, :Hl, :Wl])
            info["bright_dtype"] = "float64"
        _add_block_rows(r, blin, _axis_map(blin.shape[1], y0 - cy, H, boundary), x0)
    info["bright_method"] = method
    info["hdr_error_bound"] = dim_bound + 2.0**-24 + (
        (n_bright + 2) * 2.0**-24 if info.get("bright_dtype") == "float32" else 0.0)
    info["bright_seconds"] = time.perf_counter() - t2

    # ---- far pass (the wide glare tail)
    t3 = time.perf_counter()
    far_method = "none"
    veil = np.zeros(C)
    add = None
    if far is not None and far.total > 0 and n_bright == 0 and far_mode == "auto":
        # no bright sources: skip the wide-tail pass; its light becomes a uniform veil with
        # exactly its energy (the tail of a low-dynamic-range scene is nearly uniform)
        far_method = "uniform"
        veil = x.sum(axis=(0, 1), dtype=np.float64) * far.total / (H * W)
    elif far is not None and far.total > 0:
        far_method = "coarse"
        add = np.zeros((H, W * C))
        if n_bright and far.bright_decimate and far.bright_decimate != far.decimate:
            # the dim image min(x, thr) on the coarse grid, the bright pixels (x − thr, from
            # their list) on the finer bright grid, both interpolated into ``add``
            far_pass_hwc(x, thr, None, far, boundary, workers, add, (H, W, C))
            far_pass_hwc(None, thr, (ys, xs_, vals), far, boundary, workers, add, (H, W, C),
                         decimate=far.bright_decimate)
        else:
            far_pass_hwc(x, math.inf, None, far, boundary, workers, add, (H, W, C))
    info["far_seconds"] = time.perf_counter() - t3
    info["far_method"] = far_method

    # ---- column fold + far pass + clip at 0 + float32, one pass
    t4 = time.perf_counter()
    res = np.empty((H, W, C), dtype=np.float32)
    rowsum = np.empty(H)
    s0, d0, ln, rv = _column_segments(Wl, -cx, W, boundary)
    _finish(r, s0, d0, ln, rv, np.tile(np.asarray(veil, dtype=r.dtype), W),
            np.zeros((1, 1)) if add is None else add, add is not None, res, rowsum)
    energy_out = float(rowsum.sum())
    info["finish_seconds"] = time.perf_counter() - t4
    if not channels_last:
        res = res.reshape(H, W)
    info.update(energy_in=energy_in, energy_out=energy_out,
                energy_rel_error=(abs(energy_out - energy_in) / energy_in) if energy_in else 0.0,
                seconds=time.perf_counter() - t0)
    return ConvolutionResult(res, info)


def reference_convolve(data: np.ndarray, kernel: np.ndarray, boundary: str = "reflect",
                       far_kernel: np.ndarray | None = None) -> np.ndarray:
    """Plain float64 linear convolution (scipy.signal.fftconvolve) with the same boundary rule.

    ``far_kernel``: an optional full-resolution far kernel of shape (2H−1, 2W−1) added to
    ``kernel``. The reference for accuracy tests and benchmarks; slow and memory hungry.
    """
    from scipy.signal import fftconvolve

    xs, channels_last = _as_stack(np.asarray(data, dtype=np.float64))
    C, H, W = xs.shape
    k = np.asarray(kernel, dtype=np.float64)
    if k.ndim == 2:
        k = k[None]
    if far_kernel is not None:
        big = np.asarray(far_kernel, dtype=np.float64)
        kh, kw = k.shape[-2:]
        size = (max(kh, big.shape[0]), max(kw, big.shape[1]))
        k = pad_kernel(k, size) + pad_kernel(big[None], size)
    kh, kw = k.shape[-2:]
    outs = []
    for c in range(C):
        lin = fftconvolve(xs[c], k[0 if k.shape[0] == 1 else c], mode="full")
        outs.append(fold(lin, kh // 2, kw // 2, H, W, boundary))
    out = np.stack(outs)
    return np.moveaxis(out, 0, -1) if channels_last else out[0]
