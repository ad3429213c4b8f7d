"""Guarded decoding of user image files (PNG/JPEG/TIFF/BMP through OpenCV, EXR through the
OpenEXR binding): size caps checked on the header before any pixel is decoded, and every
decoder failure turned into a one-line :class:`~vrr_clinic.errors.UserError`.

Caps (pixels = width x height of one image):

* :data:`MAX_IMAGE_PIXELS` -- 8192 x 8192 = 67,108,864 by default; the environment variable
  ``VRR_MAX_IMAGE_PIXELS`` raises or lowers it. A 2048 x 2048 Placido photograph or an
  8k x 4k HDR scene is well inside; a forged header claiming 100,000 x 100,000 pixels is
  refused before OpenCV or OpenEXR allocates anything.

Heavy libraries (cv2, OpenEXR, PIL) are imported inside the functions.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import UserError, require_file

__all__ = ["MAX_IMAGE_PIXELS", "max_image_pixels", "check_pixels", "image_size", "imread",
           "exr_header", "open_exr"]

MAX_IMAGE_PIXELS = 8192 * 8192


def max_image_pixels() -> int:
    """The pixel cap: ``$VRR_MAX_IMAGE_PIXELS`` or :data:`MAX_IMAGE_PIXELS`."""
    env = os.environ.get("VRR_MAX_IMAGE_PIXELS", "").strip()
    if env:
        try:
            v = int(float(env))
        except ValueError:
            raise UserError(f"VRR_MAX_IMAGE_PIXELS must be a number, got {env!r}") from None
        if v > 0:
            return v
    return MAX_IMAGE_PIXELS


def check_pixels(width: int, height: int, what: str, path: str | os.PathLike) -> None:
    """Raise :class:`UserError` unless ``width x height`` is a non-empty image under the cap."""
    if width <= 0 or height <= 0:
        raise UserError(f"{what} {path} has an empty or negative size ({width} x {height})")
    cap = max_image_pixels()
    if width * height > cap:
        raise UserError(f"{what} {path} is {width} x {height} pixels, more than the "
                        f"{cap:,} pixel limit (VRR_MAX_IMAGE_PIXELS)")


def image_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """(width, height) from the file header without decoding pixels, or None if unknown."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - pillow comes with matplotlib
        return None
    old = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # we apply our own cap; never raise the bomb error here
    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except Exception:  # noqa: BLE001 - unknown to PIL: let OpenCV decide
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = old


def imread(path: str | os.PathLike, flags: int | None = None, what: str = "image"
           ) -> np.ndarray:
    """``cv2.imread`` with the size cap and one-line errors (never returns None)."""
    import cv2

    p = require_file(path, what)
    size = image_size(p)
    if size is not None:
        check_pixels(size[0], size[1], what, p)
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED if flags is None else flags)
    except cv2.error as exc:
        msg = " ".join(str(exc).split())
        if "CV_IO_MAX_IMAGE_PIXELS" in msg or "validateInputImageSize" in msg:
            raise UserError(f"{what} {p} is too large to decode") from None
        raise UserError(f"cannot read {what} {p} (corrupt or unsupported format)") from None
    if img is None or img.size == 0:
        raise UserError(f"cannot read {what} (corrupt or unsupported format): {p}")
    check_pixels(img.shape[1], img.shape[0], what, p)
    return img


def exr_header(path: str | os.PathLike, what: str = "EXR image") -> dict:
    """The EXR header (no pixels read), checked against the size cap."""
    import OpenEXR

    p = require_file(path, what)
    try:
        with OpenEXR.File(str(p), header_only=True) as f:
            header = dict(f.header())
    except Exception as exc:  # noqa: BLE001 - the binding raises plain exceptions
        msg = " ".join(str(exc).split()) or "corrupt file"
        raise UserError(f"cannot read {what} {p}: {msg[:200]}") from None
    dw = header.get("dataWindow")
    try:
        (x0, y0), (x1, y1) = (tuple(int(v) for v in c) for c in dw)
    except (TypeError, ValueError):
        raise UserError(f"{what} {p} has no valid dataWindow") from None
    check_pixels(x1 - x0 + 1, y1 - y0 + 1, what, p)
    return header


def open_exr(path: str | os.PathLike, what: str = "EXR image", separate_channels: bool = False
             ) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, {channel name: pixel array}) of an EXR, size-checked before decoding."""
    import OpenEXR

    exr_header(path, what)
    p = Path(path)
    try:
        with OpenEXR.File(str(p), separate_channels=separate_channels) as f:
            header = dict(f.header())
            chans = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    except Exception as exc:  # noqa: BLE001 - the binding raises plain exceptions
        msg = " ".join(str(exc).split()) or "corrupt file"
        raise UserError(f"cannot read {what} {p}: {msg[:200]}") from None
    if not chans:
        raise UserError(f"{what} {p} has no channels")
    return header, chans
