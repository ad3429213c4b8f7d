"""Scene textures: procedural (checker, grid) and images (EXR, PNG/JPEG), as luminance.

Every texture is a scalar map of relative luminance (white = 1) multiplied by the owning
primitive's ``luminance`` in cd/m^2. Images are converted to linear relative luminance:
EXR is taken as linear (Y channel, or Rec. 709 luminance of RGB); 8/16-bit images are
decoded from sRGB. All image texels live in one float32 array so a numba kernel can look
them up with bilinear filtering (texel centres at (i + 0.5) / width, clamped at the edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit, types
from numba.extending import overload

from ..errors import UserError

KIND_IMAGE = 0
KIND_CHECKER = 1
KIND_GRID = 2
KIND_CONSTANT = 3

PROCEDURAL = ("checker", "grid", "white")
IMAGE_SUFFIXES = (".exr", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def charts_dir() -> Path:
    """The bundled charts folder (``$VRR_CHARTS`` or the package's ``data/charts``)."""
    from ..resources import charts_dir as bundled

    return bundled()


def read_exr_luminance(path: Path) -> np.ndarray:
    """Linear luminance (H, W) float64 from an EXR file (``Y``, else Rec. 709 luminance of
    RGB, else the first channel)."""
    from ..imageio import read_exr

    _, ch = read_exr(path, "EXR texture")  # size cap before any pixel is decoded
    if "Y" in ch:
        img = np.asarray(ch["Y"], dtype=np.float64)
    elif "RGB" in ch or "RGBA" in ch:
        px = np.asarray(ch["RGB" if "RGB" in ch else "RGBA"], dtype=np.float64)
        img = 0.2126 * px[..., 0] + 0.7152 * px[..., 1] + 0.0722 * px[..., 2]
    elif {"R", "G", "B"} <= set(ch):
        img = (0.2126 * np.asarray(ch["R"], dtype=np.float64)
               + 0.7152 * np.asarray(ch["G"], dtype=np.float64)
               + 0.0722 * np.asarray(ch["B"], dtype=np.float64))
    else:
        img = np.asarray(next(iter(ch.values())), dtype=np.float64)
        if img.ndim == 3:
            img = img[..., 0]
    if img.ndim != 2 or img.size == 0:
        raise UserError(f"EXR texture {path} has no 2-D image channel")
    if not np.all(np.isfinite(img)):
        raise UserError(f"EXR texture {path} contains non-finite values")
    return img


def read_image_luminance(path: Path) -> np.ndarray:
    """Linear relative luminance (H, W), white = 1, from an image file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"texture file not found: {path}")
    if path.suffix.lower() == ".exr":
        return read_exr_luminance(path)
    from ..imageio import srgb_decode
    from ..safeinput import imread

    img = imread(path, None, "image texture")  # size cap, one-line decoder errors
    scale = 65535.0 if img.dtype == np.uint16 else 255.0 if img.dtype == np.uint8 else 1.0
    v = img.astype(np.float64) / scale
    if v.ndim == 3 and v.shape[2] in (1, 2):
        v = v[..., 0]
    if v.ndim == 3:
        if v.shape[2] == 4:
            v = v[..., :3]
        lin = srgb_decode(v) if scale > 1 else v
        out = 0.0722 * lin[..., 0] + 0.7152 * lin[..., 1] + 0.2126 * lin[..., 2]  # BGR
    else:
        out = srgb_decode(v) if scale > 1 else v
    if not np.isfinite(out).all():
        raise UserError(f"image texture {path} contains non-finite values")
    return out


def resolve_texture_path(spec: str, base_dir: Path | None) -> Path:
    """A texture given as a path (relative to the scene file) or a chart name in charts/."""
    p = Path(spec)
    cands = []
    if p.is_absolute():
        cands.append(p)
    else:
        if base_dir is not None:
            cands.append(base_dir / p)
        cands.append(Path.cwd() / p)
        cd = charts_dir()
        cands.append(cd / p)
        for suf in IMAGE_SUFFIXES:
            cands.append(cd / f"{spec}{suf}")
    for c in cands:
        if c.is_file():
            return c
    raise UserError(f"texture {spec!r} is neither 'checker'/'grid', a readable file, "
                    f"nor a chart in {charts_dir()}")


@dataclass
class TextureTable:
    """All textures of a scene, packed for the kernels."""

    meta: list[tuple[int, int, int, int, float]] = field(default_factory=list)
    pixels: list[np.ndarray] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    _offset: int = 0

    def add_procedural(self, kind: int, n: int, name: str, dark: float = 0.0) -> int:
        """Add a procedural texture of ``kind`` with ``n`` cells; returns its index."""
        self.meta.append((kind, 0, n, n, dark))
        self.names.append(name)
        return len(self.meta) - 1

    def add_image(self, img: np.ndarray, name: str) -> int:
        """Add a 2-D luminance image (stored float32); returns its index."""
        img = np.ascontiguousarray(img, dtype=np.float32)
        h, w = img.shape
        self.meta.append((KIND_IMAGE, self._offset, w, h, 0.0))
        self.pixels.append(img.ravel())
        self._offset += img.size
        self.names.append(name)
        return len(self.meta) - 1

    def add_spec(self, spec: str, base_dir: Path | None, checks: int = 8,
                 dark: float = 0.0) -> int:
        """Add ``checker``, ``grid`` (``checks`` cells), ``white`` or an image file path resolved
        against ``base_dir``; returns its index."""
        s = spec.strip()
        if s.lower() == "checker":
            return self.add_procedural(KIND_CHECKER, int(checks), s, dark)
        if s.lower() == "grid":
            return self.add_procedural(KIND_GRID, int(checks), s, dark)
        if s.lower() == "white":
            return self.add_procedural(KIND_CONSTANT, 1, s, dark)
        path = resolve_texture_path(s, base_dir)
        return self.add_image(read_image_luminance(path), str(path))

    def packed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(meta int64 (K, 4): kind, offset, w, h), (dark float64 (K,)), texels float32."""
        if self.meta:
            meta = np.array([m[:4] for m in self.meta], dtype=np.int64)
            dark = np.array([m[4] for m in self.meta], dtype=np.float64)
        else:
            meta = np.zeros((1, 4), dtype=np.int64)
            meta[0, 0] = KIND_CONSTANT
            dark = np.zeros(1)
        pix = (np.concatenate(self.pixels) if self.pixels else np.zeros(1, np.float32))
        return meta, dark, np.ascontiguousarray(pix, dtype=np.float32)


@njit(cache=True, inline="always")
def _bilinear(tid, s, t, tex_meta, tex_pix):
    """Bilinear lookup of image texture ``tid`` at (s, t) in [0, 1]^2 (t = 0 at the
    bottom)."""
    off = tex_meta[tid, 1]
    w = tex_meta[tid, 2]
    h = tex_meta[tid, 3]
    # image row 0 is the top: row coordinate runs opposite to t
    x = s * w - 0.5
    y = (1.0 - t) * h - 0.5
    if x < 0.0:
        x = 0.0
    if y < 0.0:
        y = 0.0
    if x > w - 1.0:
        x = w - 1.0
    if y > h - 1.0:
        y = h - 1.0
    i0 = int(x)
    j0 = int(y)
    i1 = i0 + 1 if i0 + 1 < w else i0
    j1 = j0 + 1 if j0 + 1 < h else j0
    fx = x - i0
    fy = y - j0
    a = tex_pix[off + j0 * w + i0]
    b = tex_pix[off + j0 * w + i1]
    c = tex_pix[off + j1 * w + i0]
    d = tex_pix[off + j1 * w + i1]
    return (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)


def _image_lookup(image, tid, s, t, tex_meta, tex_pix):
    """:func:`_bilinear` when the scene has image textures (``image``: its feature tag,
    :func:`vrr_clinic.render.scene.scene_features`), nothing compiled otherwise (numba
    only: see the overload below)."""
    raise NotImplementedError("numba-only")


def _image_none(image, tid, s, t, tex_meta, tex_pix):
    return 1.0  # not reached: the scene has no image texture


def _image_some(image, tid, s, t, tex_meta, tex_pix):
    return _bilinear(tid, s, t, tex_meta, tex_pix)


@overload(_image_lookup, inline="always")
def _image_lookup_ol(image, tid, s, t, tex_meta, tex_pix):
    return _image_some if not isinstance(image, types.NoneType) else _image_none


@njit(cache=True, inline="always")
def tex_lookup(image, tid, s, t, tex_meta, tex_dark, tex_pix):
    """Relative luminance of texture ``tid`` at (s, t) in [0, 1]^2 (t = 0 at the bottom).
    ``image``: the scene's image-texture feature tag (the bilinear lookup is compiled only
    for scenes that have an image texture)."""
    kind = tex_meta[tid, 0]
    if kind == 3:
        return 1.0
    if kind == 1 or kind == 2:
        n = tex_meta[tid, 2]
        fs = s * n
        ft = t * n
        if kind == 1:
            i = int(np.floor(fs))
            j = int(np.floor(ft))
            if (i + j) % 2 == 0:
                return 1.0
            return tex_dark[tid]
        # grid: thin dark lines (5 % of a cell) on white
        ds = fs - np.floor(fs)
        dt = ft - np.floor(ft)
        if ds < 0.05 or ds > 0.95 or dt < 0.05 or dt > 0.95:
            return tex_dark[tid]
        return 1.0
    return _image_lookup(image, tid, s, t, tex_meta, tex_pix)
