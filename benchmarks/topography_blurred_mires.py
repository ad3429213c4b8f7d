"""Evidence: reading a SmartKC photograph whose narrow mires a blur merged.

Photos: SmartKC: A Smartphone-based Corneal Topographer for Keratoconus Detection,
Gairola et al., 2021 (CC BY 4.0): the sample patients' crops in patients/smartkc-*, or the
full frames in ../shared/data/placido-photos (not shipped).

Three measurements (docs/bench/topography-rings.md, sixth pass):

* ``ridges PHOTO [--blur S]``: the blurred photograph's intensity ridges (bright mires) and
  troughs (dark gaps) along the unblurred photograph's meridians, against the unblurred
  band centres (mid-points of the two edges), in the sector where the blurred edges merged
  and in the rest; each ridge moved out by the curvature bias s_b^2 / (2 r).
* ``sweep PHOTO S [S ...]``: Sim-K against the unblurred photograph for Gaussian blurs S,
  and what the detection did (read as it is, or after deconvolution, or refused).
* ``forced PHOTO S [S ...]``: the same photograph read as it is and with its measured blur
  deconvolved down to 1 px whatever its rings (the policy not adopted); ``forced
  synthetic:SIZE S [...]``: the same on the normal and toric synthetic exams of ``vrr bench
  topo-robustness`` rendered SIZE px wide (noise 2, blur 0.8 px), against the rendered
  surfaces' Sim-K.

Usage: python benchmarks/topography_blurred_mires.py ridges|sweep|forced PHOTO [...]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from vrr_clinic.errors import UserError
from vrr_clinic.topography.pipeline import analyze_image
from vrr_clinic.topography.rings import detection as D
from vrr_clinic.topography.rings.edges import _polar
from vrr_clinic.topography.validation.variants import blur


def ridges(path: str, sigma_px: float) -> None:
    from scipy.ndimage import gaussian_filter1d

    img = D.load_image(path)
    ref = D.detect_rings(img, "smartkc")
    b = blur(img, sigma_px)
    det = D.detect_rings(b, "smartkc", deconvolve=False)
    dr = 0.5
    P, _, r = _polar(D.to_gray(b), ref.center_px, ref.angles_rad, 2.0, dr, int(400 / dr))
    P = gaussian_filter1d(P.astype(np.float64), 0.5 / dr, axis=1)
    merged = np.isfinite(det.radius_px[4:16]).sum(axis=0) < 3
    s2 = (det.extra.get("curvature_blur_sigma_px") or 0.0) ** 2
    print(f"{path}: blur {sigma_px} px, measured s_b {math.sqrt(s2):.2f} px, merged sector "
          f"{merged.sum()} of {merged.size} meridians")

    def extrema(row, sign):
        d = sign * row
        j = np.nonzero((d[1:-1] > d[:-2]) & (d[1:-1] >= d[2:]))[0] + 1
        den = d[j - 1] - 2 * d[j] + d[j + 1]
        off = np.where(den < 0, 0.5 * (d[j - 1] - d[j + 1]) / np.where(den < 0, den, -1),
                       0.0)
        return r[j] + off * dr

    print("| band | kind | merged: found | median (px) | IQR (px) | rest: found | median (px)"
          " | IQR (px) |")
    print("|---|---|---|---|---|---|---|---|")
    R0 = ref.radius_px
    for k in range(1, 20):
        bc = 0.5 * (R0[k] + R0[k + 1])
        sign = 1 if ref.polarity[k] > 0 else -1  # the band after a dark->bright edge is bright
        cells = []
        for mask in (merged, ~merged):
            dd = []
            for m in np.nonzero(mask & np.isfinite(bc))[0]:
                ex = extrema(P[m], sign)
                if ex.size:
                    i = int(np.argmin(np.abs(ex - bc[m])))
                    if abs(ex[i] - bc[m]) < 0.4 * (R0[k + 1, m] - R0[k, m]):
                        dd.append(ex[i] - bc[m] + s2 / (2 * ex[i]))
            dd = np.asarray(dd)
            cells += ([f"{dd.size}/{mask.sum()}", f"{np.median(dd):+.2f}",
                       f"{np.subtract(*np.percentile(dd, [75, 25])):.2f}"] if dd.size
                      else [f"0/{mask.sum()}", "", ""])
        print(f"| {k} | {'bright' if sign > 0 else 'dark'} | " + " | ".join(cells) + " |")


def _simk(x):
    return analyze_image(x, "smartkc").to_json()["simk"]


def sweep(path: str, sigmas) -> None:
    img = D.load_image(path)
    k0 = _simk(img)
    print(f"{path}: unblurred {k0['k1_D']:.2f} / {k0['k2_D']:.2f} D")
    for s in sigmas:
        x = blur(img, s)
        det = D.detect_rings(D.to_gray(x), "smartkc")
        how = ("deconvolved by {:.2f} px".format(det.extra["deconvolved_sigma_px"])
               if det.extra.get("deconvolved_sigma_px") else "as it is")
        try:
            k = _simk(x)
            print(f"blur {s}: dK1 {k['k1_D'] - k0['k1_D']:+.2f} dK2 {k['k2_D'] - k0['k2_D']:+.2f}"
                  f" D, read {how}")
        except UserError as e:
            print(f"blur {s}: refused: {e}")


def _forced_one(img, dev, k0, s, label) -> None:
    g = D.to_gray(blur(img, s))
    s_b = D.detect_rings(g, dev, deconvolve=False).extra["curvature_blur_sigma_px"]
    s_d = math.sqrt(max(s_b * s_b - 1.0, 0.0))
    out = []
    for x in (g, D.deconvolve_gaussian(g, s_d)):
        try:
            k = analyze_image(x, dev).to_json()["simk"]
            out.append(f"{k['k1_D'] - k0['k1_D']:+.2f} / {k['k2_D'] - k0['k2_D']:+.2f} D")
        except UserError as e:
            out.append(f"refused ({e})")
    print(f"{label} blur {s}: s_b {s_b:.2f} px; as it is {out[0]}; whole frame deconvolved "
          f"by {s_d:.2f} px {out[1]}", flush=True)


def forced(path: str, sigmas) -> None:
    if path.startswith("synthetic:"):
        from vrr_clinic.topography.analysis.indices import summarize
        from vrr_clinic.topography.device import load_device
        from vrr_clinic.topography.synth.render import SynthOptions, render
        from vrr_clinic.topography.synth.surface_file import SurfaceSpec

        dev = load_device("smartkc").scaled(int(path.split(":")[1]))
        for spec in (SurfaceSpec(7.8, 7.8, -0.2, -0.2, name="normal"),
                     SurfaceSpec(7.9, 7.6, -0.2, -0.2, 30.0, name="toric")):
            k0 = summarize(spec.to_surface())["simk"]
            img = render(spec, dev, SynthOptions(noise=2.0, blur_px=0.8, seed=3, truth=False,
                                                 supersample=3)).image_dn
            for s in sigmas:
                _forced_one(img, dev, k0, s, spec.name)
        return
    img = D.load_image(path)
    k0 = _simk(img)
    for s in sigmas:
        _forced_one(img, "smartkc", k0, s, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["ridges", "sweep", "forced"])
    ap.add_argument("photo")
    ap.add_argument("sigmas", nargs="*", type=float)
    ap.add_argument("--blur", type=float, default=3.0)
    a = ap.parse_args()
    if a.what == "ridges":
        ridges(a.photo, a.blur)
    elif a.what == "sweep":
        sweep(a.photo, a.sigmas or [2.5, 2.75, 3.0, 3.25, 3.5])
    else:
        forced(a.photo, a.sigmas or [2.0, 3.0])


if __name__ == "__main__":
    main()
