"""The retina stage's runner: the retina view of a Snellen chart at 6 m, traced from the
retina through the eye into the scene."""

from __future__ import annotations

import math
import time

import numpy as np

__all__ = ["stage_retina"]


def _chart_scene(tmpdir, arcmin_per_px: float = 0.5):
    """A Snellen chart (the vision stage's renderer) as a textured plane at 6 m."""
    from ...imageio import encode_16bit, write_png
    from ...render.scene import parse_scene
    from ...vision.charts import ChartSpec, render_chart

    spec = ChartSpec.load("snellen")
    img = render_chart(spec, arcmin_per_px=arcmin_per_px).image
    lum = img.luminance()
    rel = lum / float(lum.max())
    png = f"{tmpdir}/snellen.png"
    write_png(png, encode_16bit(rel))
    H, W = rel.shape
    d = spec.design_distance_m
    ang = math.radians(arcmin_per_px / 60.0)
    size = [2 * d * math.tan(0.5 * W * ang), 2 * d * math.tan(0.5 * H * ang)]
    data = {"plane": [{"distance_m": d, "size_m": size, "texture": png,
                       "luminance": float(lum.max())}],
            "environment": {"luminance": 5.0}}
    return parse_scene(data), math.degrees(W * ang), math.degrees(H * ang)


def stage_retina(eye, rx, knobs: dict) -> dict:
    """The retina view of a Snellen chart at 6 m, traced from the retina through the eye
    with the measured cornea (and the spectacle ``rx`` when there is one) into the scene."""
    import tempfile

    from ...optics.correction import Correction
    from ...render.camera import EYE_WAVELENGTH_NM, eye_camera
    from ...render.integrator import render

    t0 = time.perf_counter()
    corr = None if rx is None else Correction(rx)
    cam = eye_camera(eye, float(EYE_WAVELENGTH_NM), True, corr)
    note = "measured cornea"
    n = int(knobs["retina_size_px"])
    with tempfile.TemporaryDirectory(prefix="vrr-retina-") as td:
        scene, fov_w, fov_h = _chart_scene(td)
        fov = min(fov_w, 2.0)  # the central lines: 20/40 ... 20/20 region of the chart
        res = render(cam, scene, width=n, height=n, spp=int(knobs["retina_spp"]),
                     fov_deg=fov, seed=0)
    img = np.asarray(res["image"], dtype=np.float32)
    stats = {k: res[k] for k in ("rays", "rays_per_s", "vignetted_fraction", "samples")
             if k in res}
    return {"status": "ok", "image": img, "fov_deg": fov, "note": note,
            "corrected": rx is not None, "stats": stats,
            "seconds": time.perf_counter() - t0}
