"""Synthetic corneas for calibration studies of the uncertainty (tests and benchmarks).

Every synthetic eye draws: a cornea of one of five kinds (normal, toric, keratoconic cone,
post-LASIK oblate, Zernike-irregular) with random parameters; an eye decentration and tilt
(in the device frame they are simply part of the true surface); the geometric nuisances from
the same prior the posterior uses (working-distance offset, camera scale); and an edge noise
level. Exact ring-edge positions come from the independent forward solve
(:func:`~vrr_clinic.topography.reconstruct.forward.forward_edges`) through the *perturbed*
device, radial Gaussian noise is added
(:func:`~vrr_clinic.topography.reconstruct.forward.noisy_edges`), and the analysis uses the
*nominal* device, as a real exam would.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

KINDS = ("normal", "toric", "keratoconus", "post_lasik", "irregular")


class Displaced:
    """A surface decentred by (dx, dy) mm and tilted by slopes (tx, ty), re-zeroed so that
    its point on the device axis is at z = 0 (sag / gradient / sag_gradient)."""

    def __init__(self, base, dx=0.0, dy=0.0, tx=0.0, ty=0.0):
        self.base, self.dx, self.dy, self.tx, self.ty = base, dx, dy, tx, ty
        self.z0 = float(np.asarray(base.sag(np.array([-dx]), np.array([-dy]))).ravel()[0])

    def sag_gradient(self, x_mm, y_mm):
        """Sag (mm) and gradient of the displaced surface at the points."""
        x = np.asarray(x_mm, float)
        y = np.asarray(y_mm, float)
        z, gx, gy = self.base.sag_gradient(x - self.dx, y - self.dy)
        z = np.asarray(z).reshape(np.broadcast(x, y).shape)
        gx = np.asarray(gx).reshape(z.shape)
        gy = np.asarray(gy).reshape(z.shape)
        return z - self.z0 + self.tx * x + self.ty * y, gx + self.tx, gy + self.ty

    def sag(self, x_mm, y_mm):
        """Sag (mm) of the displaced surface."""
        return self.sag_gradient(x_mm, y_mm)[0]

    def gradient(self, x_mm, y_mm):
        """Gradient (dz/dx, dz/dy) of the displaced surface."""
        _, gx, gy = self.sag_gradient(x_mm, y_mm)
        return gx, gy


@dataclass
class SyntheticEye:
    """One synthetic exam: cornea kind and TOML, the true (displaced) surface, the drawn
    working-distance offset (mm) and camera-scale error, edge noise (px), decentre and tilt."""
    kind: str
    spec_toml: str
    truth: object
    d_wd_mm: float
    camera_scale: float
    sigma_px: float
    decenter_mm: tuple[float, float]
    tilt: tuple[float, float]


def random_cornea_toml(kind: str, rng: np.random.Generator) -> str:
    """Surface TOML of a random cornea of ``kind`` (one of :data:`KINDS`)."""
    u = rng.uniform
    if kind == "normal":
        return f"[surface]\napex_radius_mm = {u(7.3, 8.3):.4f}\nconic = {u(-0.45, 0.05):.3f}\n"
    if kind == "toric":
        r = u(7.3, 8.2)
        cyl = u(0.5, 4.0)
        r2 = 337.5 / (337.5 / r + cyl)
        return (f"[surface]\nradius_x_mm = {r:.4f}\nradius_y_mm = {r2:.4f}\n"
                f"axis_deg = {u(0, 180):.2f}\nconic = {u(-0.4, 0.0):.3f}\n")
    if kind == "keratoconus":
        return (f"[surface]\napex_radius_mm = {u(7.0, 7.8):.4f}\nconic = {u(-0.7, -0.2):.3f}\n"
                f"[[surface.bump]]\nheight_um = {u(15, 50):.2f}\n"
                f"center_mm = [{u(-0.6, 0.8):.3f}, {u(-1.5, -0.4):.3f}]\n"
                f"sigma_mm = {u(0.7, 1.2):.3f}\n")
    if kind == "post_lasik":
        return f"[surface]\napex_radius_mm = {u(8.2, 9.2):.4f}\nconic = {u(0.4, 1.0):.3f}\n"
    if kind == "irregular":
        terms = "".join(
            f"[[surface.zernike]]\nj = {j}\ncoefficient_um = {u(-2.0, 2.0):.3f}\nradius_mm = 4.5\n"
            for j in rng.choice([6, 7, 8, 9, 12], size=2, replace=False))
        return (f"[surface]\napex_radius_mm = {u(7.4, 8.1):.4f}\n"
                f"conic = {u(-0.4, 0.0):.3f}\n") + terms
    raise ValueError(kind)


def synthetic_eye(i: int, seed: int = 0, prior=None, sigma_px: tuple[float, float] = (0.15, 0.35),
                  decenter_sd_mm: float = 0.15, tilt_sd_deg: float = 0.5,
                  kind: str | None = None) -> SyntheticEye:
    """Synthetic eye ``i`` of the set ``seed`` (kinds in turn unless ``kind``): cornea,
    decentre (SD ``decenter_sd_mm``), tilt (SD ``tilt_sd_deg``), geometric nuisances drawn
    from ``prior`` and an edge noise uniform in ``sigma_px``."""
    from ..synth.surface_file import parse_surface_toml
    from ..uncertainty.model import NuisancePrior

    prior = prior or NuisancePrior()
    rng = np.random.default_rng(np.random.SeedSequence([seed, i, 606]))
    kind = kind or KINDS[i % len(KINDS)]
    toml = random_cornea_toml(kind, rng)
    base = parse_surface_toml(toml).to_surface()
    dec = tuple(rng.normal(0, decenter_sd_mm, 2))
    tilt = tuple(np.tan(np.deg2rad(rng.normal(0, tilt_sd_deg, 2))))
    return SyntheticEye(kind=kind, spec_toml=toml, truth=Displaced(base, *dec, *tilt),
                        d_wd_mm=float(rng.normal(0, prior.working_distance_sd_mm)),
                        camera_scale=float(rng.normal(0, prior.camera_scale_sd)),
                        sigma_px=float(rng.uniform(*sigma_px)), decenter_mm=dec, tilt=tilt)


def eye_edges(eye: SyntheticEye, device, n_meridians: int = 256, noise_seed: int = 0,
              sigma_px: float | None = None, keep=None):
    """Noisy edge data of a synthetic eye (forward solve through the perturbed device).
    ``keep(x_mm, y_mm) -> bool mask`` hides corneal regions (e.g. a lid)."""
    from ..reconstruct.forward import forward_edges, noisy_edges
    from ..uncertainty.model import perturbed_device

    dev_true = perturbed_device(device, eye.d_wd_mm, eye.camera_scale)
    fwd = forward_edges(eye.truth, dev_true, n_meridians=n_meridians)
    if keep is not None:
        m = keep(fwd["point_mm"][0], fwd["point_mm"][1])
        fwd = {k: (v[:, m] if k == "point_mm" else v[m]) for k, v in fwd.items()}
    s = eye.sigma_px if sigma_px is None else sigma_px
    return noisy_edges(fwd, dev_true, s, seed=noise_seed), fwd


def study_eye(eye: SyntheticEye, device, *, quality: str = "fast", seed: int = 0,
              n_meridians: int = 256, knots_mm=(1.2, 0.6), n_elev: int = 40,
              noise_seed: int = 0, sigma_px: float | None = None, keep=None,
              **uncertainty_kw) -> dict:
    """Reconstruct + uncertainty of one synthetic eye; whether each 95 % interval holds the
    truth (K1, K2, axis, elevation at ``n_elev`` random points within 8 mm in the measured
    zone)."""
    from ..analysis.maps import simk
    from ..reconstruct.normals_fit import reconstruct
    from ..uncertainty.posterior import analyze_uncertainty

    edges, _ = eye_edges(eye, device, n_meridians, noise_seed, sigma_px, keep)
    t0 = time.perf_counter()
    rec = reconstruct(device, edges, knots_mm=tuple(knots_mm))
    t_rec = time.perf_counter() - t0
    u = analyze_uncertainty(device, edges, rec, quality=quality, seed=seed, keep_draws=True,
                            **uncertainty_kw)
    st = simk(eye.truth)
    ci = u["simk_ci95_image"]  # this image: the synthetic exam has no tear film or fixation
    out = {"kind": eye.kind, "sigma_px": eye.sigma_px if sigma_px is None else sigma_px,
           "truth_k1_D": st["k1_D"], "truth_k2_D": st["k2_D"],
           "truth_axis_deg": st["k2_axis_deg"], "truth_cyl_D": st["cyl_D"],
           "k1_in": ci["k1_D"][0] <= st["k1_D"] <= ci["k1_D"][1],
           "k2_in": ci["k2_D"][0] <= st["k2_D"] <= ci["k2_D"][1],
           "k1_sd": u["simk_sd_image"]["k1_D"], "k2_sd": u["simk_sd_image"]["k2_D"],
           "k1_med": u["simk_median"]["k1_D"], "k2_med": u["simk_median"]["k2_D"],
           "k2_recon": simk(rec.surface)["k2_D"],
           "k2_ci": ci["k2_D"], "k1_ci": ci["k1_D"],
           "ess": u["mcmc"]["ess"], "tau": u["mcmc"]["tau"],
           "acceptance": u["mcmc"]["acceptance"], "seconds_uncertainty": u["mcmc"]["seconds"],
           "seconds_reconstruction": t_rec, "p_keratoconus": u["p_keratoconus"],
           "wd_true": eye.d_wd_mm, "wd_post": u["nuisances"]["working_distance_mm"]["median"]}
    if not u["axis_suppressed"]:
        lo, hi = ci["k2_axis_deg"]
        a = st["k2_axis_deg"] % 180
        out["axis_in"] = bool((lo <= a <= hi) if lo <= hi else (a >= lo or a <= hi))
    # elevation (sag from the apex) at random points in the measured zone within 8 mm
    rng = np.random.default_rng(np.random.SeedSequence([seed, 77]))
    out.update(elevation_check(eye.truth, rec, u, rng, n_elev))
    out["result"] = {k: v for k, v in u.items()
                     if k not in ("sd_um", "sd_um_all", "sd_grid_mm", "_draws")}
    return out


def elevation_check(truth, rec, u: dict, rng: np.random.Generator, n_elev: int = 40) -> dict:
    """Does the 95 % interval of the height hold the truth at ``n_elev`` random points of the
    measured zone within 8 mm? ``truth`` in the device frame (axis point at z = 0), ``rec``
    the reconstruction, ``u`` an :func:`analyze_uncertainty` result with ``keep_draws``.
    Returns ``elev_in`` (bools), ``elev_sd_um`` and ``elev_err_um`` (posterior median - truth)
    per point."""
    from ..reconstruct.normals_fit import inside_zone

    pts = []
    while len(pts) < n_elev:
        x, y = rng.uniform(-4, 4, 2)
        if np.hypot(x, y) <= 4 and inside_zone(rec.surface, np.array([x]), np.array([y]))[0]:
            pts.append((x, y))
    px, py = np.array(pts).T
    model = u["_draws"]["model"]
    H = (model.height_design(px, py) @ u["_draws"]["coeffs"].T).T  # (M, n_elev) residual part
    zt = truth.sag(px, py) - rec.surface.sag(px, py) + rec.surface.residual(px, py)
    lo, hi = np.quantile(H, [0.025, 0.975], axis=0)
    return {"elev_in": ((zt >= lo) & (zt <= hi)).tolist(),
            "elev_sd_um": (np.std(H, axis=0, ddof=1) * 1000).tolist(),
            "elev_err_um": ((np.median(H, axis=0) - zt) * 1000).tolist()}


# --------------------------------------------------------------------------------------------
# re-exams of one cornea: the exam-to-exam interval's calibration
# --------------------------------------------------------------------------------------------
@dataclass
class ReExam:
    """One synthetic re-exam of a cornea: the cornea (``truth``, centred on the device axis),
    the surface this exam saw (``seen``: the fixation shift and this exam's tear film), the
    drawn working-distance offset (mm) and camera-scale error, and the edge noise (px)."""
    kind: str
    spec_toml: str
    truth: object
    seen: object
    fixation_mm: tuple[float, float]
    d_wd_mm: float
    camera_scale: float
    sigma_px: float


def re_exam(i: int, device, seed: int = 0, kind: str | None = None, rep=None,
            sigma_px: tuple[float, float] = (0.15, 0.35)) -> ReExam:
    """Re-exam ``i`` of the set ``seed``: a random cornea of ``kind`` (kinds in turn), seen
    through a new exam drawn from the device's repeatability (``rep``, default the device
    file's: fixation shift, a tear-film field, a toricity change, the focus / working
    distance of SD
    ``focus_sd_mm`` -- or the positioning SD, the larger -- and the camera scale of the
    device's calibration SD)."""
    from ..synth.surface_file import parse_surface_toml
    from ..uncertainty.repeatability import PerturbedExam, Repeatability, TearFilm

    rep = rep or Repeatability.for_device(device)
    rng = np.random.default_rng(np.random.SeedSequence([seed, i, 707]))
    kind = kind or KINDS[i % len(KINDS)]
    toml = random_cornea_toml(kind, rng)
    truth = parse_surface_toml(toml).to_surface()
    fix = tuple(rng.normal(0.0, rep.fixation_sd_mm, 2))
    tear = (TearFilm(rep.tear_film_rms_um, rep.tear_film_corr_mm, 1, rng).field(0)
            if rep.tear_film_rms_um > 0 else None)
    wd_sd = max(rep.focus_sd_mm, float(device.positioning_sd_mm))
    d_wd = float(rng.normal(0.0, wd_sd))
    scale = float(rng.normal(0.0, device.calibration_scale_sd))
    sigma = float(rng.uniform(*sigma_px))
    astig = (tuple(float(v) for v in rng.normal(0.0, rep.astigmatism_sd_D, 2))
             if rep.astigmatism_sd_D > 0 else (0.0, 0.0))
    return ReExam(kind=kind, spec_toml=toml, truth=truth,
                  seen=PerturbedExam(truth, fix[0], fix[1], tear, astig), fixation_mm=fix,
                  d_wd_mm=d_wd, camera_scale=scale, sigma_px=sigma)


def study_re_exam(ex: ReExam, device, *, n_meridians: int = 256, knots_mm=(1.2, 0.6),
                  noise_seed: int = 0, seed: int = 0, decompose: bool = False,
                  **uncertainty_kw) -> dict:
    """Reconstruct + uncertainty of one re-exam (exact edges of the surface it saw, through
    the device moved by its working-distance and scale errors, plus edge noise; analysed
    with the nominal device); whether the exam-to-exam (``simk_ci95``) and the this-image
    (``simk_ci95_image``) intervals hold the cornea's own Sim-K.

    ``decompose``: also split the this-image error (estimate - the seen surface's K1, K2)
    into ``noise`` (estimate - the reconstruction of the same edges without noise),
    ``geometry`` (that reconstruction - the one with the device where the exam really was)
    and ``representation`` (the latter - the seen surface: spline and smoothing), two more
    reconstructions; ``terms_k1_D`` / ``terms_k2_D``, beside the posterior's own parts
    (``image_sd_components``)."""
    from ..analysis.maps import simk
    from ..reconstruct.forward import forward_edges, noisy_edges
    from ..reconstruct.normals_fit import reconstruct
    from ..uncertainty.model import perturbed_device
    from ..uncertainty.posterior import analyze_uncertainty

    dev_true = perturbed_device(device, ex.d_wd_mm, ex.camera_scale)
    fwd = forward_edges(ex.seen, dev_true, n_meridians=n_meridians)
    edges = noisy_edges(fwd, dev_true, ex.sigma_px, seed=noise_seed)
    rec = reconstruct(device, edges, knots_mm=tuple(knots_mm))
    u = analyze_uncertainty(device, edges, rec, seed=seed, **uncertainty_kw)
    st = simk(ex.truth)
    out = {"kind": ex.kind, "sigma_px": ex.sigma_px, "truth_k1_D": st["k1_D"],
           "truth_k2_D": st["k2_D"], "truth_cyl_D": st["cyl_D"],
           "estimate_k1_D": u["simk_estimate"]["k1_D"],
           "estimate_k2_D": u["simk_estimate"]["k2_D"],
           "estimate_cyl_D": u["simk_estimate"]["cyl_D"],
           "fixation_mm": list(ex.fixation_mm), "d_wd_mm": ex.d_wd_mm,
           "seconds": u["mcmc"]["seconds"]}
    for name, key in (("exam", "simk_ci95"), ("image", "simk_ci95_image")):
        ci = u[key]
        out[f"{name}_k1_ci"], out[f"{name}_k2_ci"] = ci["k1_D"], ci["k2_D"]
        out[f"{name}_k1_in"] = bool(ci["k1_D"][0] <= st["k1_D"] <= ci["k1_D"][1])
        out[f"{name}_k2_in"] = bool(ci["k2_D"][0] <= st["k2_D"] <= ci["k2_D"][1])
    # the this-image interval's own question: the surface this image saw (cornea + this
    # exam's tear film, toricity change and fixation), not the cornea
    ss = simk(ex.seen)
    ci = u["simk_ci95_image"]
    out["seen_k1_D"], out["seen_k2_D"] = ss["k1_D"], ss["k2_D"]
    out["image_seen_k1_in"] = bool(ci["k1_D"][0] <= ss["k1_D"] <= ci["k1_D"][1])
    out["image_seen_k2_in"] = bool(ci["k2_D"][0] <= ss["k2_D"] <= ci["k2_D"][1])
    out["exam_k1_sd"], out["exam_k2_sd"] = u["simk_sd"]["k1_D"], u["simk_sd"]["k2_D"]
    out["image_k1_sd"], out["image_k2_sd"] = (u["simk_sd_image"]["k1_D"],
                                              u["simk_sd_image"]["k2_D"])
    out["image_geometry_k2_sd"] = u["simk_sd_components"]["geometry"]["k2_D"]
    comp = u["simk_sd_components"]
    out["image_sd_components"] = {k: {"noise": comp["fixed_geometry"][k],
                                      "geometry": comp["geometry"][k],
                                      "resolution": comp["resolution"][k]}
                                  for k in ("k1_D", "k2_D")}
    if decompose:
        e0 = noisy_edges(fwd, dev_true, 0.0)
        e0.sigma_px[:] = ex.sigma_px
        nom = simk(reconstruct(device, e0, knots_mm=tuple(knots_mm)).surface)
        true = simk(reconstruct(dev_true, e0, knots_mm=tuple(knots_mm)).surface)
        for k in ("k1_D", "k2_D"):
            out[f"terms_{k}"] = {"noise": u["simk_estimate"][k] - nom[k],
                                 "geometry": nom[k] - true[k],
                                 "representation": true[k] - ss[k]}
    out["exam_percentile"] = u.get("simk_ci95_exam_percentile")
    return out
