"""HDR image ⊗ PSF by real FFTs, energy conserving, accurate in every pixel.

Pipeline of :func:`convolve` (image ``(H, W)`` or ``(H, W, C)``, kernel ``(K, K)`` shared by
all channels or ``(C, K, K)`` one per channel, each summing to 1 and centred on its middle
pixel ``(K_h // 2, K_w // 2)``):

1. **Split** (``hdr_split=True``): threshold ``T = bright_k · P99`` (99th percentile of the
   pixel values). ``dim = min(x, T)``, ``bright = x − dim`` (non-zero only on the few pixels of
   headlamps, street lamps, the sun …).
2. **Dim pass**: zero-padded linear convolution by float32 real FFTs (``scipy.fft.rfft2``,
   ``workers``, padded size ``next_fast_len(H + K_h − 1) × next_fast_len(W + K_w − 1)``), with
   the kernel spectrum cached per padded shape (:class:`SpectrumCache`). float32 round-off
   scales with the RMS of the input, which the split keeps small.
3. **Bright pass** (skipped when there are no bright pixels): float64, by direct summation of
   shifted kernels over the bright pixels (numba, parallel over output rows) when that is
   cheaper, else by float64 FFTs.
4. **Far pass** (optional, the wide-angle glare tail): the smooth far part of the kernel applied
   on a grid decimated by ``decimate`` (linear splatting onto coarse nodes, float64 FFT,
   Keys-cubic interpolation back), rescaled so its energy is exact. See :mod:`.glare`. With
   no bright pixels it is skipped (``far_mode="auto"``): its energy is added as a uniform veil.
5. **Boundary rule** ``"reflect"`` (default): the frame's edges are mirrors for scattered
   light. The part of the linear convolution that falls outside the frame is folded back
   into it (half-sample symmetric reflection, repeated if the kernel is wider than the
   frame). Total energy is then conserved exactly; for a kernel symmetric about both axes
   (e.g. any radial PSF) this equals
   convolving a mirror-extended scene. ``"zero"`` discards light leaving the frame (energy out
   < energy in, reported).
6. Output clipped at 0 (FFT round-off only) and returned as float32 ``(H, W[, C])``.

:func:`resample_psf` brings a PSF at any angular pitch to the image's pitch by exact
pixel-area overlap (box) rebinning, which preserves the PSF's sum exactly.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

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
        k = np.ascontiguousarray(k)
        return hashlib.blake2b(k.tobytes() + str(k.shape).encode(), digest_size=16).hexdigest()

    def get(self, k: np.ndarray, shape: tuple[int, int], dtype, workers: int,
            digest: str | None = None) -> np.ndarray:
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
        self._d.clear()


DEFAULT_CACHE = SpectrumCache()


def padded_shape(H: int, W: int, kh: int, kw: int) -> tuple[int, int]:
    return (sfft.next_fast_len(H + kh - 1, real=True), sfft.next_fast_len(W + kw - 1, real=True))


# --------------------------------------------------------------------------- direct kernel

@nb.njit(cache=True, fastmath=True, inline="always")
def _direct_row(r, ys, xs, vals, psf, out):  # pragma: no cover - numba
    """Add every source's kernel row to output row ``r`` (all channels)."""
    C = out.shape[0]
    n = ys.shape[0]
    Kh = psf.shape[1]
    Kw = psf.shape[2]
    shared = psf.shape[0] == 1
    for s in range(n):
        ky = r - ys[s]
        if ky < 0 or ky >= Kh:
            continue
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

    Parallel over output rows (no write races); each source adds a kernel row per row.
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


# --------------------------------------------------------------------------- main entry

@dataclass
class ConvolutionResult:
    image: np.ndarray
    info: dict


def _as_stack(data: np.ndarray) -> tuple[np.ndarray, bool]:
    a = np.asarray(data)
    if a.ndim == 2:
        return a[None], False
    if a.ndim == 3:
        return np.moveaxis(a, -1, 0), True
    raise UserError(f"image must be (H, W) or (H, W, C), got {a.shape}")


def convolve(data: np.ndarray, kernel: np.ndarray, *, boundary: str = "reflect",
             hdr_split: bool = True, bright_k: float = 10.0, bright_method: str = "auto",
             far: FarField | None = None, workers: int = 2, dim_dtype=np.float32,
             cache: SpectrumCache | None = None,
             stimulus_cache: dict | None = None, far_mode: str = "auto") -> ConvolutionResult:
    """Convolve an HDR image with a PSF kernel; see the module docstring for the method.

    ``far_mode``: ``"auto"`` skips the wide-tail (far) pass when the image has no bright
    pixels and spreads the tail's energy as a uniform veil instead; ``"always"`` runs it.
    ``stimulus_cache``: a dict owned by the caller for ONE image; the image's spectra are
    stored there per padded shape and reused on the next call (same image, other kernel).
    Returns the float32 image (same layout as ``data``) and an ``info`` dict with
    ``energy_in``, ``energy_out``, ``bright_pixels``, ``bright_threshold``, ``bright_method``,
    ``padded_shape`` and per-pass seconds.
    """
    if boundary not in BOUNDARIES:
        raise UserError(f"boundary must be one of {BOUNDARIES}, got {boundary!r}")
    if far_mode not in ("auto", "always"):
        raise UserError(f"far_mode must be 'auto' or 'always', got {far_mode!r}")
    t0 = time.perf_counter()
    cache = DEFAULT_CACHE if cache is None else cache
    xs, channels_last = _as_stack(data)
    C, H, W = xs.shape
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
    if xs.dtype not in (np.float32, np.float64):
        xs = xs.astype(np.float32)
    if not np.isfinite(xs).all() or (xs < 0).any():
        raise UserError("image must be finite and non-negative (linear luminance)")
    energy_in = float(xs.sum(dtype=np.float64))
    shape = padded_shape(H, W, kh, kw)
    Hl, Wl = H + kh - 1, W + kw - 1
    info: dict = {"padded_shape": list(shape), "boundary": boundary}

    # ---- split (threshold from a strided sample: a heuristic, not a statistic)
    if hdr_split:
        step = max(1, int(math.ceil(math.sqrt(H * W / 2.5e5))))
        sample = xs[:, ::step, ::step]
        p99 = float(np.percentile(sample, 99.0)) if sample.size else 0.0
        # an all-black image with a few lit pixels has p99 = 0: then every lit pixel is bright
        thr = bright_k * max(p99, float(np.finfo(np.float32).tiny))
        mask = xs[0] > thr
        for c in range(1, C):
            mask |= xs[c] > thr
        n_bright = int(np.count_nonzero(mask))
    else:
        thr = math.inf
        mask = None
        n_bright = 0
    info["bright_threshold"] = thr if math.isfinite(thr) else None
    info["bright_pixels"] = n_bright

    digests = [SpectrumCache.digest(k[i]) for i in range(k.shape[0])]

    # ---- dim pass (float32 FFT)
    t1 = time.perf_counter()
    dim = np.minimum(xs, np.asarray(thr, dtype=xs.dtype)) if n_bright else xs
    key = (shape, np.dtype(dim_dtype).str)
    if stimulus_cache is not None and key in stimulus_cache:
        dspec = stimulus_cache[key]
    else:
        dspec = sfft.rfft2(np.asarray(dim, dtype=dim_dtype), s=shape, workers=workers)
        if stimulus_cache is not None:
            stimulus_cache[key] = dspec
    if k.shape[0] == 1:
        dspec = dspec * cache.get(k[0], shape, dim_dtype, workers, digests[0]) \
            if stimulus_cache is not None else \
            np.multiply(dspec, cache.get(k[0], shape, dim_dtype, workers, digests[0]), out=dspec)
        prod = dspec
    else:
        prod = np.stack([dspec[c] * cache.get(k[c], shape, dim_dtype, workers, digests[c])
                         for c in range(C)])
    lin = sfft.irfft2(prod, s=shape, workers=workers)[:, :Hl, :Wl]
    del prod
    out = fold(lin, cy, cx, H, W, boundary)
    del lin
    info["dim_seconds"] = time.perf_counter() - t1

    # ---- bright pass (float64)
    t2 = time.perf_counter()
    method = "none"
    if n_bright:
        ys, xs_ = np.nonzero(mask)
        vals = np.ascontiguousarray(
            np.maximum(xs[:, ys, xs_].astype(np.float64) - thr, 0.0).T)
        cost_direct = n_bright * kh * kw * C / 1.5e9
        cost_fft = 2.0 * C * shape[0] * shape[1] * 2.5e-8
        method = bright_method
        if method == "auto":
            method = "direct" if cost_direct < cost_fft else "fft"
        start = (0, 0)
        if method == "direct":  # only the block the sources reach
            y0, x0 = int(ys.min()), int(xs_.min())
            blin = np.zeros((C, int(ys.max()) - y0 + kh, int(xs_.max()) - x0 + kw))
            fn = _direct_sources if n_bright * kh * kw * C > 4_000_000 else \
                _direct_sources_serial
            fn((ys - y0).astype(np.int64), (xs_ - x0).astype(np.int64), vals,
               np.ascontiguousarray(k), blin)
            start = (y0, x0)
        elif method == "fft":
            b = np.zeros((C, H, W))
            b[:, ys, xs_] = vals.T
            bspec = sfft.rfft2(b, s=shape, workers=workers)
            if k.shape[0] == 1:
                bspec *= cache.get(k[0], shape, np.float64, workers, digests[0])
            else:
                for c in range(C):
                    bspec[c] *= cache.get(k[c], shape, np.float64, workers, digests[c])
            blin = sfft.irfft2(bspec, s=shape, workers=workers)[:, :Hl, :Wl]
        else:
            raise UserError(f"bright_method must be auto, direct or fft, got {bright_method!r}")
        fold_add(out, blin, cy, cx, boundary, start)
    info["bright_method"] = method
    info["bright_seconds"] = time.perf_counter() - t2

    # ---- far pass (the wide glare tail)
    t3 = time.perf_counter()
    far_method = "none"
    if far is not None and far.total > 0 and n_bright == 0 and far_mode == "auto":
        # no bright sources: skip the wide-tail pass; its light becomes a uniform veil with
        # exactly its energy (the tail of a low-dynamic-range scene is nearly uniform)
        far_method = "uniform"
        veil = xs.sum(axis=(1, 2), dtype=np.float64) * far.total / (H * W)
        out = out + veil[:, None, None].astype(out.dtype)
    elif far is not None and far.total > 0:
        far_method = "coarse"
        x64 = np.asarray(xs, dtype=np.float64)
        if n_bright and far.bright_decimate and far.bright_decimate != far.decimate:
            dimx = np.minimum(x64, thr)
            fp = far_pass(dimx, far, boundary, workers)
            fp += far_pass(x64 - dimx, far, boundary, workers, decimate=far.bright_decimate)
        else:
            fp = far_pass(x64, far, boundary, workers)
        out = out + fp
    info["far_seconds"] = time.perf_counter() - t3
    info["far_method"] = far_method

    np.clip(out, 0.0, None, out=out)
    energy_out = float(out.sum(dtype=np.float64))
    res = np.ascontiguousarray(np.moveaxis(out, 0, -1) if channels_last else out[0],
                               dtype=np.float32)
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
