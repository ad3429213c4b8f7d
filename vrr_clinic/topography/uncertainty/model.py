"""The linear-Gaussian part of the topography posterior, built around a converged reconstruction.

An adapter over the public functions of :mod:`vrr_clinic.topography.reconstruct.normals_fit` (ray
casting, ray-surface intersection, the law-of-reflection slope measurement) and
:mod:`vrr_clinic.topography.reconstruct.bspline` (design matrices, thin-plate penalty). Nothing
here refits the surface; it linearises the measurement around the reconstruction's converged
geometry:

    residual_i(c, theta) ~= (A_eff c - b0)_i + (J theta)_i,        i = 1..n edge points

* ``c``: the B-spline residual coefficients (base conic R, Q held at the reconstruction's);
* ``A_eff = diag(u_x) B_x + diag(u_y) B_y - diag(db/dz) B``: the slope design along the
  measured direction u, plus the *height coupling* (a measured slope also depends on the height
  of the reflecting point, through the direction to the ring; important for the rings close
  to the eye);
* ``theta``: geometric nuisances, columns of ``J`` by central finite differences of the
  residuals through a perturbed device (working distance, camera scale); validated against the
  exact re-evaluation in the tests;
* noise: independent Gaussian slope errors with SD ``s * g_i * sigma_px_i``, where ``g_i`` is
  the residual's sensitivity to a radial (along the image meridian) pixel shift of edge point
  i, ``sigma_px_i`` the detector's 1-sigma error and ``s`` a global noise-scale factor;
* prior: ``c ~ N(c_b, s^2 (lambda P)^-)`` (thin-plate penalty P, improper on its null space
  {1, x, y}; ``c_b`` the reconstruction's fitted base surface, ``meta["prior_coeffs"]``),
  z(0, 0) = 0 as a heavy pseudo-observation (the apex on the working plane).

For every (s, lambda, theta) the coefficients are marginalised exactly; one generalised
eigen-decomposition ``G v = mu (G + P_s) v`` (``G = A'WA``) makes every evaluation O(m) and
every conditional draw ``c | s, lambda, theta ~ N(chat, s^2 (G + lambda P)^{-1})`` one
matrix product.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..device import pixel_to_ray, target_pose
from ..reconstruct.bspline import SplineHeight, second_difference_penalty, tensor_design
from ..reconstruct.normals_fit import intersect_rays, measured_slopes, sag_grad, unit_normal

#: Geometric nuisances (linearised) and their units.
GEOMETRIC_NUISANCES = ("working_distance_mm", "camera_scale")


@dataclass(frozen=True)
class NuisancePrior:
    """Priors of the sampled parameters (all independent).

    ``working_distance_sd_mm``: axial positioning of the eye relative to the nominal working
    distance (Gaussian, mean 0). ``camera_scale_sd``: relative focal-length (magnification)
    error after calibration (Gaussian, mean 0). ``noise_scale_log_sd``: log-normal prior
    (median 1) on the factor multiplying the detector's reported edge errors.
    ``log10_lambda_halfwidth``: the regularisation weight is log-uniform within this many
    decades of its marginal-likelihood optimum. The defaults are the default device's
    (:meth:`for_device`).
    """

    working_distance_sd_mm: float = 0.01
    camera_scale_sd: float = 5e-5
    noise_scale_log_sd: float = 0.5
    log10_lambda_halfwidth: float = 3.0

    @classmethod
    def for_device(cls, device) -> NuisancePrior:
        """The priors a device file states (``positioning_sd_mm``, ``calibration_scale_sd``)."""
        return cls(working_distance_sd_mm=float(device.positioning_sd_mm),
                   camera_scale_sd=float(device.calibration_scale_sd))

    def sd(self) -> np.ndarray:
        """Prior SDs of the geometric nuisances (working distance mm, camera scale)."""
        return np.array([self.working_distance_sd_mm, self.camera_scale_sd])


def perturbed_device(device, d_wd_mm: float = 0.0, camera_scale: float = 0.0):
    """The device with the eye ``d_wd_mm`` further away (camera and Placido target moved by
    -d_wd_mm along z relative to the apex) and the focal length scaled by (1 + camera_scale)."""
    cam = device.camera
    new_cam = replace(cam, z_mm=cam.z_mm - d_wd_mm, focal_x_px=cam.focal_x_px * (1 + camera_scale),
                      focal_y_px=cam.focal_y_px * (1 + camera_scale))
    pl = device.placido
    new_pl = replace(pl, profile_z_mm=tuple(z - d_wd_mm for z in pl.profile_z_mm),
                     edge_z_mm=tuple(z - d_wd_mm for z in pl.edge_z_mm))
    return replace(device, camera=new_cam, placido=new_pl,
                   working_distance_mm=device.working_distance_mm + d_wd_mm)


def _radial_px(device, x_px, y_px):
    """Unit image direction (along the image meridian, outward) of each edge point."""
    dx = x_px - device.camera.cx_px
    dy = y_px - device.camera.cy_px
    r = np.hypot(dx, dy)
    r = np.where(r > 0, r, 1.0)
    return dx / r, dy / r


def slope_residuals(surface, device, x_px, y_px, ring, t0=None):
    """Slope residuals u . (grad z - measured slopes) of ``surface`` for the edge points, with
    the reconstruction's own geometry functions. Returns a dict (res, P, d, ux, uy, n, ok)."""
    o, d = pixel_to_ray(device, x_px, y_px)
    P, ok = intersect_rays(surface, o, d, t0=t0)
    z, gx, gy = sag_grad(surface, P[0], P[1])
    n = unit_normal(gx, gy)
    ring_r = device.edge_radius_mm[ring]
    ring_z = device.edge_z_mm[ring]
    sx, sy, _, ux, uy = measured_slopes(P, d, n, ring_r, ring_z, target_pose(device))
    res = ux * (gx - sx) + uy * (gy - sy)
    ok = ok & np.isfinite(res)
    return {"res": res, "P": P, "d": d, "ux": ux, "uy": uy, "n": n, "ok": ok, "sx": sx,
            "sy": sy, "t": (P[2] - o[2]) / d[2], "ring_r": ring_r, "ring_z": ring_z}


@dataclass
class LinearModel:
    """Everything the sampler needs, precomputed (see the module docstring)."""

    surface: SplineHeight          # the reconstruction (posterior centre for theta = 0)
    n_data: int
    m: int
    rank_p: int
    V: np.ndarray                  # (m, m) generalised eigenvectors, V'(G + P_s)V = I
    mu: np.ndarray                 # (m,) in [0, 1]
    p_scale: float                 # P_s = p_scale * P
    q0: np.ndarray                 # V' A'W b0
    L: np.ndarray                  # (m, k) V' A'W J
    btb0: float
    jwb: np.ndarray                # (k,) J'W b0
    jwj: np.ndarray                # (k, k) J'W J
    sel: np.ndarray                # indices of the edge points used
    slope_sd: np.ndarray           # g_i * sigma_px_i (noise scale 1)
    jacobian: np.ndarray           # J (n, k)
    nuisance_step: np.ndarray      # finite-difference steps used for J
    info: dict
    A: object = None               # sparse (n, m) effective design
    b0: np.ndarray | None = None   # data vector (A c - b0 + J theta = residual)
    w: np.ndarray | None = None    # weights 1 / slope_sd^2
    prior_mean: np.ndarray | None = None  # (m,) prior mean of c (the reconstruction's base)
    # (m, k) exact response of the surface to theta (re-fits with a moved device, see
    # exact_theta_response); when set, theta enters the coefficients through it alone and the
    # likelihood does not depend on theta (the data carry no information on it)
    theta_response: np.ndarray | None = None

    def data_rss(self, c, theta) -> float:
        """Weighted residual sum of squares of the linear model (noise scale 1)."""
        r = self.A @ np.asarray(c, float) - self.b0 + self.jacobian @ np.asarray(theta, float)
        return float(np.sum(self.w * r * r))

    # ---- posterior pieces -------------------------------------------------------------
    def d(self, lam):
        """Diagonal of V'(G + lam P)V, broadcast over a batch of lam (shape (B,) -> (B, m))."""
        ls = np.asarray(lam, float)[..., None] / self.p_scale
        return self.mu + ls * (1.0 - self.mu)

    def log_marginal(self, log_s, log10_lam, theta) -> np.ndarray:
        """Log marginal likelihood p(b | s, lambda, theta) with c integrated out (batched:
        log_s (B,), log10_lam (B,), theta (B, k)); constants dropped."""
        log_s = np.atleast_1d(np.asarray(log_s, float))
        lam = 10.0 ** np.atleast_1d(np.asarray(log10_lam, float))
        d = self.d(lam)
        if self.theta_response is not None:  # theta is not in the likelihood
            rss = self.btb0 - (d ** -1) @ (self.q0 * self.q0)
            return (-(self.n_data - (self.m - self.rank_p)) * log_s
                    - 0.5 * rss * np.exp(-2 * log_s)
                    + 0.5 * self.rank_p * np.log(lam)
                    - 0.5 * np.log(d).sum(axis=1))
        theta = np.atleast_2d(np.asarray(theta, float))
        q = self.q0[None, :] - theta @ self.L.T
        btb = (self.btb0 - 2 * theta @ self.jwb + np.einsum("bi,ij,bj->b", theta, self.jwj, theta))
        rss = btb - np.sum(q * q / d, axis=1)
        s2 = np.exp(2 * log_s)
        return (-0.5 * (self.n_data - (self.m - self.rank_p)) * 2 * log_s
                - 0.5 * rss / s2
                + 0.5 * self.rank_p * np.log(lam)
                - 0.5 * np.sum(np.log(d), axis=1))

    def conditional_mean(self, log10_lam, theta) -> np.ndarray:
        """Posterior mean of the coefficients c | lambda, theta (B, m), batched over rows."""
        lam = 10.0 ** np.atleast_1d(np.asarray(log10_lam, float))
        theta = np.atleast_2d(np.asarray(theta, float))
        if self.theta_response is not None:
            q = np.broadcast_to(self.q0[None, :], (max(lam.size, theta.shape[0]), self.m))
            return ((q / self.d(lam)) @ self.V.T + self._c_prior()
                    + theta @ self.theta_response.T)
        q = self.q0[None, :] - theta @ self.L.T
        return (q / self.d(lam)) @ self.V.T + self._c_prior()

    def _c_prior(self):
        return 0.0 if self.prior_mean is None else self.prior_mean[None, :]

    def draw_coeffs(self, log_s, log10_lam, theta, rng) -> np.ndarray:
        """Coefficient draws c | s, lambda, theta (B, m)."""
        log_s = np.atleast_1d(np.asarray(log_s, float))
        lam = 10.0 ** np.atleast_1d(np.asarray(log10_lam, float))
        theta = np.atleast_2d(np.asarray(theta, float))
        d = self.d(lam)
        z = rng.standard_normal(d.shape)
        if self.theta_response is not None:
            q = self.q0[None, :]
            return ((q / d + np.exp(log_s)[:, None] * z / np.sqrt(d)) @ self.V.T
                    + self._c_prior() + theta @ self.theta_response.T)
        q = self.q0[None, :] - theta @ self.L.T
        return (q / d + np.exp(log_s)[:, None] * z / np.sqrt(d)) @ self.V.T + self._c_prior()

    def surface_from(self, coeffs: np.ndarray) -> SplineHeight:
        """The reconstruction's spline surface with its coefficients replaced by ``coeffs``."""
        s = self.surface
        return SplineHeight(s.radius_mm, s.Q, s.x0_mm, s.y0_mm, s.h_mm,
                            np.asarray(coeffs, float).reshape(s.coeffs.shape),
                            s.domain_radius_mm, s.meta)

    def height_design(self, x, y, dx: int = 0, dy: int = 0) -> sp.csr_matrix:
        """Sparse design (n, m) of the spline height (or its ``dx``/``dy`` derivative, per mm)
        at the points (x_mm, y_mm)."""
        s = self.surface
        ny, nx = s.coeffs.shape
        return tensor_design(x, y, s.x0_mm, s.y0_mm, s.h_mm, nx, ny, dx, dy)


def polynomial_coeffs(x0_mm: float, h_mm: float, nx: int, ny: int, degree: int) -> np.ndarray:
    """Spline coefficients (m, k) that reproduce exactly the monomials x^a y^b (a + b <= degree,
    a, b <= 3) with the uniform cubic B-spline (moments of the centred cubic: sum i^2 B(t-i) =
    t^2 + 1/3, sum i^3 B(t-i) = t^3 + t)."""
    g = x0_mm + h_mm * np.arange(nx)
    gy = x0_mm + h_mm * np.arange(ny)

    def mono(v, a):
        return [np.ones_like(v), v, v * v - h_mm * h_mm / 3, v**3 - h_mm * h_mm * v][a]

    cols = []
    for tot in range(degree + 1):
        for a in range(tot + 1):
            b = tot - a
            if a > 3 or b > 3:
                continue
            cols.append((mono(gy, b)[:, None] * mono(g, a)[None, :]).ravel())
    return np.stack(cols, axis=1)


def build_linear_model(device, edges, recon, *, reject_sigma: float = 5.0,
                       wd_step_mm: float = 0.02, scale_step: float = 2e-4,
                       px_step: float = 0.05, free_degree: int = 2,
                       geometry_jacobian: bool = True) -> LinearModel:
    """Linearise the measurement around ``recon.surface`` (a converged
    :func:`~vrr_clinic.topography.reconstruct.normals_fit.reconstruct` result) for ``edges``.

    ``geometry_jacobian``: also the linearised coupling of the geometric nuisances (their
    Jacobian and its gradient correction: 24 of the 27 ray-traced residual evaluations here).
    A caller that has the exact response (:func:`exact_theta_response`) does not need it:
    the likelihood then does not depend on theta, and the Jacobian is left at zero."""
    from vrr_clinic.errors import UserError

    surf = recon.surface
    if not isinstance(surf, SplineHeight):
        raise UserError("uncertainty needs a spline reconstruction (not arc-step)")
    x_px, y_px, ring = edges.x_px, edges.y_px, edges.ring
    sig_px = edges.sigma_px
    base = slope_residuals(surf, device, x_px, y_px, ring)
    t0 = base["t"]
    # sensitivity of each residual to a radial pixel shift (the detector's error direction)
    rx, ry = _radial_px(device, x_px, y_px)
    rp = slope_residuals(surf, device, x_px + px_step * rx, y_px + px_step * ry, ring, t0=t0)
    rm = slope_residuals(surf, device, x_px - px_step * rx, y_px - px_step * ry, ring, t0=t0)
    g = np.abs(rp["res"] - rm["res"]) / (2 * px_step)
    ok = base["ok"] & rp["ok"] & rm["ok"] & np.isfinite(g) & (g > 0)
    slope_sd_all = g * sig_px
    # robust rejection as the reconstruction does (MAD of normalised residuals)
    rn = np.abs(base["res"]) / np.where(ok, slope_sd_all, np.inf)
    sig_r = 1.4826 * np.nanmedian(rn[ok])
    ok &= rn <= max(reject_sigma * sig_r, 1e-12)
    sel = np.flatnonzero(ok)
    if sel.size < 20:
        raise UserError(f"too few usable ring-edge points for the uncertainty ({sel.size})")
    # geometric nuisance Jacobian (central differences through a perturbed device) of the
    # residual in *pixel* units, res / g (times g at the nominal geometry): a nuisance that
    # only rescales the slope sensitivity must not look like a better fit
    steps = np.array([wd_step_mm, scale_step])
    J = np.zeros((sel.size, len(steps)))
    xs_, ys_, rs_, t0s = x_px[sel], y_px[sel], ring[sel], t0[sel]
    rxs, rys = rx[sel], ry[sel]

    def px_residual(dev):
        f0 = slope_residuals(surf, dev, xs_, ys_, rs_, t0=t0s)["res"]
        fp_ = slope_residuals(surf, dev, xs_ + px_step * rxs, ys_ + px_step * rys, rs_,
                              t0=t0s)["res"]
        fm_ = slope_residuals(surf, dev, xs_ - px_step * rxs, ys_ - px_step * rys, rs_,
                              t0=t0s)["res"]
        return f0 / (np.abs(fp_ - fm_) / (2 * px_step))

    for k, hstep in enumerate(steps if geometry_jacobian else ()):
        args_p = [0.0, 0.0]
        args_p[k] = hstep
        args_m = [0.0, 0.0]
        args_m[k] = -hstep
        fp = px_residual(perturbed_device(device, *args_p))
        fm = px_residual(perturbed_device(device, *args_m))
        J[:, k] = g[sel] * (fp - fm) / (2 * hstep)
    J = np.where(np.isfinite(J), J, 0.0)
    # height coupling: a height change dz at P moves the intersection along the camera ray by
    # dt = dz / (d_z - grad z . d_xy); the residual changes through both the surface gradient
    # at the moved point and the measured slope (direction to the ring) from it
    P, d, n = base["P"][:, sel], base["d"][:, sel], base["n"][:, sel]
    ux, uy = base["ux"][sel], base["uy"][sel]
    rr, rz = base["ring_r"][sel], base["ring_z"][sel]
    _, gx0, gy0 = sag_grad(surf, P[0], P[1])
    eps_t = 1e-3

    def res_at(Pt):
        _, gx_, gy_ = sag_grad(surf, Pt[0], Pt[1])
        sx_, sy_, *_ = measured_slopes(Pt, d, n, rr, rz, target_pose(device))
        return ux * (gx_ - sx_) + uy * (gy_ - sy_)

    dres_dt = (res_at(P + eps_t * d) - res_at(P - eps_t * d)) / (2 * eps_t)
    dz_coeff = dres_dt / (d[2] - gx0 * d[0] - gy0 * d[1])
    dz_coeff = np.where(np.isfinite(dz_coeff), dz_coeff, 0.0)
    ny, nx = surf.coeffs.shape
    m = nx * ny
    xs, ys = P[0], P[1]
    Bx = tensor_design(xs, ys, surf.x0_mm, surf.y0_mm, surf.h_mm, nx, ny, 1, 0)
    By = tensor_design(xs, ys, surf.x0_mm, surf.y0_mm, surf.h_mm, nx, ny, 0, 1)
    B0 = tensor_design(xs, ys, surf.x0_mm, surf.y0_mm, surf.h_mm, nx, ny)
    A = (sp.diags(ux) @ Bx + sp.diags(uy) @ By + sp.diags(dz_coeff) @ B0).tocsr()
    c_hat = surf.coeffs.ravel()
    b0 = A @ c_hat - base["res"][sel]
    # the prior is centred on the reconstruction's base surface (its B-spline projection,
    # ``meta["prior_coeffs"]``; zero for a conic base): the posterior is over c - c_prior
    c_prior = np.asarray(surf.meta.get("prior_coeffs", np.zeros(c_hat.size)), float).ravel()
    b0d = b0 - A @ c_prior
    w = 1.0 / slope_sd_all[sel] ** 2
    Aw = sp.diags(w) @ A
    a0 = tensor_design(np.array([0.0]), np.array([0.0]), surf.x0_mm, surf.y0_mm, surf.h_mm,
                       nx, ny).toarray()
    G = (A.T @ Aw).toarray() + (1e4 * w.mean()) * (a0.T @ a0)
    Pen = second_difference_penalty(nx, ny).toarray()
    # flat prior on the low-order shape (polynomials of degree <= free_degree: curvature and
    # cylinder for 2): the thin-plate prior would otherwise shrink the overall curvature,
    # which trades against the working distance and biases Sim-K
    rank_p = m - 3
    if free_degree >= 2:
        T = polynomial_coeffs(surf.x0_mm, surf.h_mm, nx, ny, free_degree)
        Qt, _ = np.linalg.qr(T)
        Pen = Pen - Qt @ (Qt.T @ Pen) - (Pen @ Qt) @ Qt.T + Qt @ ((Qt.T @ Pen @ Qt) @ Qt.T)
        Pen = 0.5 * (Pen + Pen.T)
        rank_p = m - T.shape[1]
    p_scale = float(np.trace(G) / max(np.trace(Pen), 1e-300))
    # divide and conquer: 3.6x faster than "gv" on one BLAS thread (m = 961: 1.4 s against
    # 4.9 s); on two threads of a loaded 2-core machine every driver is 3-15x slower, so the
    # caller runs on one (posterior.analyze_uncertainty)
    mu, V = sla.eigh(G, G + p_scale * Pen, driver="gvd")
    mu = np.clip(mu, 0.0, 1.0)
    atb = np.asarray(Aw.T @ b0d).ravel()
    WJ = w[:, None] * J
    q0 = V.T @ atb
    L = V.T @ (A.T @ WJ)
    info = {"n_points": int(edges.n), "n_used": int(sel.size), "n_coeffs": int(m),
            "height_coupling_rms": float(np.sqrt(np.mean(dz_coeff**2))),
            "slope_sd_median_mrad": float(np.median(slope_sd_all[sel]) * 1e3),
            "free_degree": int(free_degree)}
    model = LinearModel(surface=surf, n_data=int(sel.size) + 1, m=m, rank_p=rank_p, V=V, mu=mu,
                        p_scale=p_scale, q0=q0, L=L, btb0=float(np.sum(w * b0d * b0d)),
                        jwb=WJ.T @ b0d, jwj=J.T @ WJ, sel=sel, slope_sd=slope_sd_all[sel],
                        jacobian=J, nuisance_step=steps, info=info, A=A, b0=b0, w=w,
                        prior_mean=c_prior)
    # first-order correction of the likelihood gradient along each nuisance: the pixel-space
    # residual res/g has weights g that move with the surface and the geometry; along the
    # nearly degenerate nuisance directions that second-order effect, correlated with the
    # residuals, is as large as the information itself. Measured once by exact re-evaluation
    # at +-step (conditional-mean surface, perturbed device) against the linear model.
    lam = lambda_optimum(model)
    b0w = b0
    gamma = np.zeros(len(steps))

    def exact_rss(c, dev):
        s_ = model.surface_from(c)
        f0 = slope_residuals(s_, dev, xs_, ys_, rs_, t0=t0s)["res"]
        fp_ = slope_residuals(s_, dev, xs_ + px_step * rxs, ys_ + px_step * rys, rs_,
                              t0=t0s)["res"]
        fm_ = slope_residuals(s_, dev, xs_ - px_step * rxs, ys_ - px_step * rys, rs_,
                              t0=t0s)["res"]
        gg = np.abs(fp_ - fm_) / (2 * px_step)
        return float(np.sum((f0 / gg / sig_px[sel]) ** 2))

    for k, hstep in enumerate(steps if geometry_jacobian else ()):
        diff = []
        for sign in (1.0, -1.0):
            th = np.zeros(len(steps))
            th[k] = sign * hstep
            c = model.conditional_mean([lam], [th])[0]
            lin = float(np.sum(w * (A @ c - b0w + J @ th) ** 2))
            args = [0.0, 0.0]
            args[k] = sign * hstep
            diff.append(exact_rss(c, perturbed_device(device, *args)) - lin)
        gamma[k] = (diff[0] - diff[1]) / (2 * hstep)
    model.jwb = model.jwb - 0.5 * gamma
    model.info["gradient_correction"] = gamma.tolist()
    model.info["geometry_jacobian"] = bool(geometry_jacobian)
    model.info["log10_lambda_opt"] = lam
    return model


def lambda_optimum(model: LinearModel) -> float:
    """log10 lambda maximising the marginal likelihood at theta = 0 (noise scale scanned)."""
    base = np.log10(model.p_scale)
    grid = np.arange(base - 12.0, base + 4.01, 0.25)
    k = np.zeros((grid.size, model.L.shape[1]))
    best, lam_best = -np.inf, base
    for ls0 in (-1.0, -0.5, 0.0, 0.5, 1.0):
        v = model.log_marginal(np.full(grid.size, ls0), grid, k)
        i = int(np.argmax(v))
        if v[i] > best:
            best, lam_best = v[i], grid[i]
    fine = np.arange(lam_best - 0.3, lam_best + 0.31, 0.05)
    ls = np.linspace(-1.0, 1.0, 41)
    LS, LF = np.meshgrid(ls, fine)
    v = model.log_marginal(LS.ravel(), LF.ravel(), np.zeros((LS.size, model.L.shape[1])))
    return float(LF.ravel()[int(np.argmax(v))])


def exact_theta_response(device, edges, recon, model,
                         steps=(0.02, 2e-4), sd=None, central: bool = False) -> np.ndarray:
    """The surface's exact response to the geometric nuisances, in the model's coefficients
    (``model``: the :class:`LinearModel`, or any object with its ``height_design``, such as
    :class:`~.repeatability.SplineBasis` of the reconstruction).

    The same edges are re-analysed by the nonlinear reconstruction (its own settings, base
    and penalty weights) with the device moved by ``steps`` (working distance mm, camera
    scale; +-``steps`` with ``central``, or when the weights are not known): the
    answer to "had the eye been there, which cornea would these data show". The height
    change per unit of each nuisance, on a 0.1 mm grid over the measured zone, is projected
    onto the model's spline basis (least squares, a light ridge outside the data).

    This replaces the linearised coupling of the nuisances: with the surface re-solved,
    the data are flat along them (the re-fitted misfit changes by ~0.01 for an eye moved by
    2 sigma), whereas a model whose prior is centred on the base fitted at the nominal
    geometry mistakes closeness to that base for information on them. ``sd``: the
    nuisances' prior SDs; one whose SD is 0 is known exactly and gets a zero column without
    re-fits. Returns (m, k), or None
    when a re-fit with the moved device cannot be made (the caller then keeps the linearised
    coupling and says so)."""
    import scipy.linalg as sla

    from ..reconstruct.normals_fit import inside_zone

    kw = _refit_kwargs(recon)
    s0 = recon.surface
    R = s0.domain_radius_mm
    g = np.arange(-R, R + 1e-9, 0.1)
    X, Y = np.meshgrid(g, g)
    X, Y = X.ravel(), Y.ravel()
    m_in = inside_zone(s0, X, Y)
    X, Y = X[m_in], Y[m_in]
    B = model.height_design(X, Y).tocsr()
    BtB = (B.T @ B).toarray()
    BtB[np.diag_indices_from(BtB)] += 1e-6 * float(np.mean(np.diag(BtB)))  # ridge: no data
    cho = sla.cho_factor(BtB)
    cols = []
    for k, h in enumerate(steps):
        if sd is not None and not sd[k] > 0:
            cols.append(np.zeros(B.shape[1]))
            continue
        # with the reconstruction's own penalty weights a re-fit at the nominal geometry is
        # the reconstruction itself: a forward difference against it needs one re-fit per
        # nuisance (the response is linear over the step: central and forward differences
        # agree to < 1 % of the Sim-K spread it causes, docs/bench); else central
        signs = (1.0,) if (kw["lam"] is not None and not central) else (1.0, -1.0)
        dz = []
        for sign in signs:
            th = [0.0, 0.0]
            th[k] = sign * h
            r = _quiet_refit(perturbed_device(device, *th), edges, kw)
            if r is None:
                return None
            dz.append(np.asarray(r.surface.sag(X, Y), float))
        if len(signs) == 1:
            target = (dz[0] - np.asarray(s0.sag(X, Y), float)) / h
        else:
            target = (dz[0] - dz[1]) / (2 * h)
        cols.append(sla.cho_solve(cho, np.asarray(B.T @ target).ravel()))
    return np.stack(cols, axis=1)


def resolution_check(device, edges, recon, factors=(0.8, 1.2)) -> dict:
    """Numerical error estimate of Sim-K from the spline resolution (a second discretisation).

    The posterior lives in the reconstruction's spline space and cannot see what that space
    cannot represent: on a keratoconic cone the steepest meridian's maximum is flat, a
    0.003 D representation error of the meridional power moves the steep axis by degrees, and
    K1 (90 deg away, on the slope of the power curve) by 0.02-0.05 D. The same edges are
    re-fitted with the finest knot spacing scaled by ``factors`` (its own settings and base);
    the largest change of K1, K2 and the cylinder is returned (D), with the spacings used
    (:func:`~vrr_clinic.topography.uncertainty.posterior.analyze_uncertainty` applies it to K1).
    Smooth corneas give ~0.001 D, cones up to ~0.1 D on K1."""
    from ..analysis.maps import simk

    kw = _refit_kwargs(recon)
    knots = kw["knots_mm"]
    s0 = simk(recon.surface)
    keys = ("k1_D", "k2_D", "cyl_D")
    out = {k: 0.0 for k in keys}
    used = []
    for f in factors:
        kn = knots[:-1] + (round(knots[-1] * f, 4),)
        # the coarser levels as fitted; GCV for the new finest level
        lam = None if kw["lam"] is None else kw["lam"][:-1] + (None,)
        r = _quiet_refit(device, edges, dict(kw, knots_mm=kn, lam=lam))
        if r is None:  # a re-fit that cannot be made gives no estimate
            continue
        s1 = simk(r.surface)
        used.append(kn[-1])
        for k in keys:
            if np.isfinite(s1[k]) and np.isfinite(s0[k]):
                out[k] = max(out[k], abs(float(s1[k]) - float(s0[k])))
    out["knots_mm"] = used
    return out


def _refit_kwargs(recon) -> dict:
    """The reconstruction's own settings (``info["settings"]``) with the base it fitted and
    the penalty weight GCV chose at each level (``lam``; reusing them skips the GCV search,
    40 % of a fit, and keeps the weights' own discreteness out of finite differences), so
    that a re-fit differs only in what the caller changes."""
    st = recon.info.get("settings", {})
    fitted = recon.info.get("base", {}).get("fitted")
    lams = tuple(lv.get("lambda") for lv in recon.info.get("levels", [])
                 if str(lv.get("level", "")).startswith("h="))
    knots = tuple(st.get("knots_mm", (1.2, 0.5)))
    return {"knots_mm": knots,
            "lam": lams if len(lams) == len(knots) and None not in lams else None,
            "z_apex_mm": st.get("z_apex_mm", 0.0), "penalty_order": st.get("penalty_order", 2),
            "reject_sigma": st.get("reject_sigma", 5.0),
            "base": fitted if fitted in ("toric", "biconic", "conic") else st.get("base", "auto")}


def _quiet_refit(device, edges, kw: dict):
    """An auxiliary re-fit (moved device, other knots): the reconstruction, or None when it
    cannot be made; its numerical warnings are not the user's business."""
    import warnings

    from vrr_clinic.errors import UserError

    from ..reconstruct.normals_fit import reconstruct

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            return reconstruct(device, edges, **kw)
        except (UserError, ValueError, np.linalg.LinAlgError):
            return None
