"""Posterior uncertainty of the corneal reconstruction.

References used: exact re-evaluation of the reflection geometry (for the linearisation), dense
Gaussian algebra (for the marginal likelihood and the conditional draws), the maps/indices
stage's own scalar functions (for the batched propagation), and the synthetic truth (for the
calibration: coverage of the 95 % intervals, SD against the spread over noise draws).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from vrr_clinic.errors import UserError
from vrr_clinic.optics.surfaces import Biconic
from vrr_clinic.topography.analysis.indices import central_k
from vrr_clinic.topography.analysis.maps import simk
from vrr_clinic.topography.device import load_device
from vrr_clinic.topography.reconstruct.bspline import eval_tensor
from vrr_clinic.topography.reconstruct.forward import forward_edges, noisy_edges
from vrr_clinic.topography.reconstruct.normals_fit import reconstruct
from vrr_clinic.topography.uncertainty.model import (
    LinearModel,
    _radial_px,
    build_linear_model,
    perturbed_device,
    polynomial_coeffs,
    slope_residuals,
)
from vrr_clinic.topography.uncertainty.posterior import analyze_uncertainty, json_ready
from vrr_clinic.topography.uncertainty.propagation import DrawStack, indices_stack, simk_stack
from vrr_clinic.topography.validation.synthetic_exams import eye_edges, study_eye, synthetic_eye

DEV = load_device("default")
MERIDIANS = 48  # fast synthetic data for the unit tests
LIGHT = {"quality": "fast", "steps": 800, "walkers": 12, "draws": 200}  # ESS ~ 200


@pytest.fixture(scope="module")
def toric():
    truth = Biconic(7.5, 7.9, -0.2, -0.2, 30.0)
    e = noisy_edges(forward_edges(truth, DEV, n_meridians=MERIDIANS), DEV, 0.25, seed=1)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.6))
    return truth, e, rec, build_linear_model(DEV, e, rec)


def _pixel_rss(surf, dev, e, sel, h=0.05):
    rx, ry = _radial_px(dev, e.x_px[sel], e.y_px[sel])
    a = slope_residuals(surf, dev, e.x_px[sel] + h * rx, e.y_px[sel] + h * ry, e.ring[sel])["res"]
    b = slope_residuals(surf, dev, e.x_px[sel] - h * rx, e.y_px[sel] - h * ry, e.ring[sel])["res"]
    r0 = slope_residuals(surf, dev, e.x_px[sel], e.y_px[sel], e.ring[sel])["res"]
    return float(np.sum((r0 / (np.abs(a - b) / (2 * h)) / e.sigma_px[sel]) ** 2))


# ------------------------------------------------------------------------------------------
# building blocks against independent references
# ------------------------------------------------------------------------------------------
def test_polynomial_coefficients_reproduce_monomials_exactly():
    h, n, x0 = 0.6, 21, -6.0
    T = polynomial_coeffs(x0, h, n, n, 3)
    assert T.shape[1] == 10
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-4, 4, (2, 30))
    monos = [(a, t - a) for t in range(4) for a in range(t + 1)]
    for k, (a, b) in enumerate(monos):
        got = eval_tensor(T[:, k].reshape(n, n), x, y, x0, x0, h)
        np.testing.assert_allclose(got, x**a * y**b, atol=1e-10)


def test_geometric_jacobian_matches_exact_reevaluation(toric):
    truth, e, rec, M = toric
    sel = M.sel
    base = slope_residuals(rec.surface, DEV, e.x_px[sel], e.y_px[sel], e.ring[sel])["res"]
    for k, step in enumerate((0.05, 1e-3)):
        args = [0.0, 0.0]
        args[k] = step
        ex = slope_residuals(rec.surface, perturbed_device(DEV, *args), e.x_px[sel], e.y_px[sel],
                             e.ring[sel])["res"] - base
        lin = M.jacobian[:, k] * step
        # the change itself is of the order of the noise; the linearisation error < 1 % of it
        assert np.sqrt(np.mean(ex**2)) > 0.5 * np.median(M.slope_sd)
        assert np.sqrt(np.mean((ex - lin) ** 2)) < 0.01 * np.sqrt(np.mean(ex**2))


def test_coefficient_design_with_height_coupling_matches_exact(toric):
    truth, e, rec, M = toric
    lam = M.info["log10_lambda_opt"]
    c0 = M.conditional_mean([lam], [[0.0, 0.0]])[0]
    c1 = M.conditional_mean([lam], [[0.05, 0.0]])[0]  # a large, structured shape change
    sel = M.sel
    r0 = slope_residuals(M.surface_from(c0), DEV, e.x_px[sel], e.y_px[sel], e.ring[sel])["res"]
    r1 = slope_residuals(M.surface_from(c1), DEV, e.x_px[sel], e.y_px[sel], e.ring[sel])["res"]
    lin = M.A @ (c1 - c0)
    assert np.sqrt(np.mean((r1 - r0 - lin) ** 2)) < 0.01 * np.sqrt(np.mean((r1 - r0) ** 2))


def test_profile_likelihood_matches_exact_pixel_rss(toric):
    """Along the nearly degenerate nuisance directions the corrected linear model predicts the
    change of the exact pixel-space misfit (surface re-solved conditionally)."""
    truth, e, rec, M = toric
    lam = M.info["log10_lambda_opt"]
    c0 = M.conditional_mean([lam], [[0.0, 0.0]])[0]
    e0 = _pixel_rss(M.surface_from(c0), DEV, e, M.sel)
    l0 = M.data_rss(c0, [0.0, 0.0])
    corr = np.asarray(M.info["gradient_correction"])
    for th in ([0.02, 0.0], [-0.02, 0.0], [0.0, 3e-4]):
        c = M.conditional_mean([lam], [th])[0]
        exact = _pixel_rss(M.surface_from(c), perturbed_device(DEV, *th), e, M.sel) - e0
        lin = M.data_rss(c, th) - l0 + corr @ np.asarray(th)
        assert abs(lin - exact) < 0.5 + 0.2 * abs(exact)


def _dense_model(seed=0, n=60, m=8, k=2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, m))
    J = rng.normal(size=(n, k))
    w = rng.uniform(0.5, 2.0, n)
    b0 = rng.normal(size=n)
    R = rng.normal(size=(m, m))
    P = R @ R.T + 0.1 * np.eye(m)  # full rank: a proper prior
    G = A.T @ (w[:, None] * A)
    ps = float(np.trace(G) / np.trace(P))
    mu, V = sla.eigh(G, G + ps * P)
    WJ = w[:, None] * J
    M = LinearModel(surface=None, n_data=n, m=m, rank_p=m, V=V, mu=mu, p_scale=ps,
                    q0=V.T @ (A.T @ (w * b0)), L=V.T @ (A.T @ WJ), btb0=float(np.sum(w * b0**2)),
                    jwb=WJ.T @ b0, jwj=J.T @ WJ, sel=np.arange(n), slope_sd=1 / np.sqrt(w),
                    jacobian=J, nuisance_step=np.ones(k), info={}, A=A, b0=b0, w=w)
    return M, A, J, w, b0, P, G


def test_log_marginal_equals_dense_gaussian_marginal():
    from scipy.stats import multivariate_normal

    M, A, J, w, b0, P, G = _dense_model()
    vals, ref = [], []
    for log_s, l10, th in ((0.0, 0.0, [0, 0]), (0.3, -1.0, [0.2, -0.1]), (-0.2, 1.5, [1, 0.5])):
        s2 = np.exp(2 * log_s)
        lam = 10**l10
        cov = s2 * (np.diag(1 / w) + A @ np.linalg.solve(lam * P, A.T))
        ref.append(multivariate_normal(mean=np.zeros(len(b0)), cov=cov).logpdf(
            b0 - J @ np.asarray(th, float)))
        vals.append(M.log_marginal([log_s], [l10], [th])[0])
    d_ref = np.diff(ref)
    d_val = np.diff(vals)
    np.testing.assert_allclose(d_val, d_ref, rtol=1e-8, atol=1e-8)


def test_conditional_draws_have_the_gaussian_posterior_moments():
    M, A, J, w, b0, P, G = _dense_model(seed=3)
    log_s, l10, th = 0.2, 0.3, np.array([0.5, -0.3])
    lam = 10**l10
    H = G + lam * P
    mean = np.linalg.solve(H, A.T @ (w * (b0 - J @ th)))
    cov = np.exp(2 * log_s) * np.linalg.inv(H)
    C = M.draw_coeffs(np.full(40000, log_s), np.full(40000, l10), np.tile(th, (40000, 1)),
                      np.random.default_rng(1))
    np.testing.assert_allclose(M.conditional_mean([l10], [th])[0], mean, rtol=1e-9, atol=1e-12)
    se = np.sqrt(np.diag(cov) / 40000)
    assert np.all(np.abs(C.mean(0) - mean) < 5 * se)
    np.testing.assert_allclose(np.cov(C.T), cov, atol=0.05 * np.max(np.abs(cov)))


def test_posterior_is_centred_on_the_reconstruction_and_its_fitted_base(toric):
    from vrr_clinic.topography.validation.metrics import elevation_rms_um

    truth, e, rec, M = toric
    # the prior mean is the reconstruction's fitted toric base (its astigmatism: ~0.26 mm of
    # sag at the grid corners), not zero
    np.testing.assert_array_equal(M.prior_mean, rec.surface.meta["prior_coeffs"])
    assert np.max(np.abs(M.prior_mean)) > 0.05
    c = M.conditional_mean([M.info["log10_lambda_opt"]], [[0.0, 0.0]])[0]
    s = M.surface_from(c)
    assert elevation_rms_um(s, rec.surface, n=41) < 0.03  # um, vs 0.05 um error to the truth
    assert elevation_rms_um(s, truth, n=41) < 0.1
    assert simk(s)["k2_D"] == pytest.approx(simk(rec.surface)["k2_D"], abs=0.005)


def test_batched_simk_counts_measured_points_only_under_a_lid():
    """With a lid hiding the upper 3 mm ring, the draws' Sim-K follows maps.simk's
    measured-zone rule (hidden semi-meridians are left out), draw by draw -- and differs
    from the plain two-sided meridian average, so the rule is really exercised."""
    from vrr_clinic.topography.analysis.maps import meridian_power, ring_unmeasured

    truth = Biconic(7.5, 7.9, -0.2, -0.2, 30.0)
    fwd = forward_edges(truth, DEV, n_meridians=96)
    keep = fwd["point_mm"][1] < 1.2
    fwd = {k: (v[:, keep] if k == "point_mm" else v[keep]) for k, v in fwd.items()}
    e = noisy_edges(fwd, DEV, 0.25, seed=3)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.6))
    assert ring_unmeasured(rec.surface, 1.5) is None  # every meridian has one measured side
    M = build_linear_model(DEV, e, rec)
    lam = M.info["log10_lambda_opt"]
    C = M.draw_coeffs(np.zeros(3), np.full(3, lam), np.zeros((3, 2)), np.random.default_rng(5))
    C = rec.surface.coeffs.ravel() + 30 * (C - C.mean(0))
    stack = DrawStack(M, C)
    sk = simk_stack(stack)
    assert sk["reason"] is None
    hidden = []
    for i in range(C.shape[0]):
        s = M.surface_from(C[i])
        ref = simk(s)
        assert ref["ring_coverage"] < 0.9
        # the two locate the steepest meridian on their own fine grids: on a 30x exaggerated
        # draw with a flat-topped power curve the axes can differ by 0.04 deg (1e-3 D)
        assert sk["k2_D"][i] == pytest.approx(ref["k2_D"], abs=2e-3)
        assert sk["k1_D"][i] == pytest.approx(ref["k1_D"], abs=2e-3)
        # where the K1 meridian has its upper side under the lid (1.5 sin(phi) > 1.2 mm), the
        # hidden side would have counted in a plain two-sided average
        plain = meridian_power(s, np.array([ref["k1_axis_deg"]]), 1.5)[0]
        if 1.5 * np.sin(np.deg2rad(ref["k1_axis_deg"])) > 1.25:
            hidden.append(abs(plain - ref["k1_D"]))
    assert hidden and min(hidden) > 1e-3  # the rule is exercised, draw by draw


def test_batched_simk_matches_the_scalar_function(toric):
    truth, e, rec, M = toric
    lam = M.info["log10_lambda_opt"]
    C = M.draw_coeffs(np.zeros(4), np.full(4, lam), np.zeros((4, 2)), np.random.default_rng(2))
    # exaggerate the spread so the draws differ visibly (cylinder axes, I-S)
    c0 = rec.surface.coeffs.ravel()
    C = c0 + 30 * (C - C.mean(0))
    stack = DrawStack(M, C)
    sk = simk_stack(stack)
    ind = indices_stack(stack, sk["cyl_D"])
    assert ind["classification"].shape == (C.shape[0],)
    for i in range(C.shape[0]):
        s = M.surface_from(C[i])
        ref = simk(s)
        # the two locate the steepest meridian on their own fine grids: on a 30x exaggerated
        # draw with a flat-topped power curve the axes can differ by 0.04 deg (1e-3 D)
        assert sk["k2_D"][i] == pytest.approx(ref["k2_D"], abs=2e-3)
        assert sk["k1_D"][i] == pytest.approx(ref["k1_D"], abs=2e-3)
        d = abs(sk["k2_axis_deg"][i] - ref["k2_axis_deg"]) % 180
        assert min(d, 180 - d) < 0.05
        assert ind["central_k_D"][i] == pytest.approx(central_k(s), abs=1e-9)


def test_linearised_conic_fit_of_the_draws_matches_the_scalar_fit(toric):
    """conic_stack's first-order R and Q of every draw against indices.fit_conic draw by draw
    (the reference), with the draws' spread exaggerated 30x beyond the posterior's."""
    from vrr_clinic.topography.analysis.indices import fit_conic
    from vrr_clinic.topography.uncertainty.propagation import conic_stack

    truth, e, rec, M = toric
    lam = M.info["log10_lambda_opt"]
    C = M.draw_coeffs(np.zeros(6), np.full(6, lam), np.zeros((6, 2)), np.random.default_rng(3))
    C = rec.surface.coeffs.ravel() + 30 * (C - C.mean(0))
    con = conic_stack(M, C, exact=2)
    ref = [fit_conic(M.surface_from(c)) for c in C]
    r_ref = np.array([f["apex_radius_mm"] for f in ref])
    q_ref = np.array([f["asphericity_Q"] for f in ref])
    assert np.std(r_ref) > 0.002  # the draws differ visibly
    np.testing.assert_allclose(con["apex_radius_mm"], r_ref, atol=0.05 * np.std(r_ref))
    np.testing.assert_allclose(con["asphericity_Q"], q_ref, atol=0.05 * np.std(q_ref))
    assert con["linear_error"][0] < 0.05 * np.std(r_ref)


def test_a_nuisance_known_exactly_is_not_sampled(toric):
    """A prior SD of 0 (an exam geometry whose magnification is known exactly) once made the
    walkers degenerate and emcee refused the start: the camera scale now stays at 0, the
    working distance keeps its prior (its exact posterior), and no re-fit is spent on it."""
    from vrr_clinic.topography.uncertainty.model import NuisancePrior

    truth, e, rec, M = toric
    prior = NuisancePrior(working_distance_sd_mm=0.003, camera_scale_sd=0.0)
    u = analyze_uncertainty(DEV, e, rec, seed=1, prior=prior, **LIGHT)
    cam = u["nuisances"]["camera_scale"]
    assert cam["sd"] == 0.0 and cam["median"] == 0.0
    assert u["nuisances"]["working_distance_mm"]["sd"] == pytest.approx(0.003, rel=0.15)
    assert u["mcmc"]["geometry_coupling"] == "exact response"
    assert np.isfinite(u["simk_ci95"]["k2_D"]).all()


# ------------------------------------------------------------------------------------------
# the analysis
# ------------------------------------------------------------------------------------------
def test_toric_intervals_hold_the_truth_and_are_reproducible(toric):
    truth, e, rec, M = toric
    u = analyze_uncertainty(DEV, e, rec, seed=4, **LIGHT)
    st = simk(truth)
    ci = u["simk_ci95_image"]
    # one eye, one noise draw: whether the truth falls inside a 95 % interval is a coin that
    # lands wrong 1 time in 20 (the rate is tested over many eyes with a binomial tolerance
    # in test_calibration_reduced); here the truth must lie within 1.5 half-widths of the
    # interval's centre (about 3 SD: a calibrated interval misses that 3 times in 1000)
    for key in ("k1_D", "k2_D"):
        lo, hi = ci[key]
        assert abs(st[key] - 0.5 * (lo + hi)) < 1.5 * 0.5 * (hi - lo), (key, st[key], ci[key])
    lo, hi = ci["k2_axis_deg"]
    half = 0.5 * ((hi - lo) % 180.0)
    assert abs(((30.0 - (lo + half)) + 90.0) % 180.0 - 90.0) < 1.5 * half
    assert not u["axis_suppressed"]
    # interval width consistent with the reported SD (near-Gaussian posterior)
    w = ci["k2_D"][1] - ci["k2_D"][0]
    assert 3.0 < w / u["simk_sd_image"]["k2_D"] < 5.0
    assert u["p_keratoconus"] == 0.0 and u["p_normal"] > 0.5
    m = u["mcmc"]
    assert 0.2 < m["acceptance"] < 0.8 and m["tau"] > 1 and m["ess"] > 100
    # the noise scale is recovered (the detector reported the true 0.25 px)
    assert u["nuisances"]["noise_scale"]["ci95"][0] < 1.05
    assert u["nuisances"]["noise_scale"]["ci95"][1] > 0.95
    # sd map: finite inside the measured zone, NaN outside, zero at the pinned apex
    g, sd = u["sd_grid_mm"], u["sd_um"]
    assert sd.shape == (g.size, g.size)
    c = g.size // 2
    assert sd[c, c] < 0.05 and np.isnan(sd[0, 0]) and np.nanmax(sd) < 5
    # deterministic with a seed
    u2 = analyze_uncertainty(DEV, e, rec, seed=4, **LIGHT)
    assert u2["simk_ci95_image"] == ci and u2["simk_ci95"] == u["simk_ci95"]
    u3 = analyze_uncertainty(DEV, e, rec, seed=5, **LIGHT)
    assert u3["simk_ci95_image"] != ci
    assert u3["simk_sd_image"]["k2_D"] == pytest.approx(u["simk_sd_image"]["k2_D"], rel=0.25)
    import json

    json.dumps(json_ready(u))  # JSON-ready without the arrays


def test_sharper_image_narrower_and_hidden_half_wider():
    eye = synthetic_eye(1, seed=0)  # toric
    widths, noise_sd = {}, {}
    for s in (0.1, 0.3):
        e, _ = eye_edges(eye, DEV, MERIDIANS, 0, s)
        u = analyze_uncertainty(DEV, e, reconstruct(DEV, e, knots_mm=(1.2, 0.6)), seed=0,
                                **LIGHT)
        widths[s] = u["simk_ci95_image"]["k2_D"][1] - u["simk_ci95_image"]["k2_D"][0]
        noise_sd[s] = u["simk_sd_components"]["fixed_geometry"]["k2_D"]
    # the edge-noise part scales with the noise (1/3 here); the exam geometry's part (the
    # working distance the image cannot see) does not, so the whole interval narrows less
    assert noise_sd[0.1] < 0.6 * noise_sd[0.3]
    assert widths[0.1] < 0.85 * widths[0.3]
    # an upper lid hides the cornea above y = 0.8 mm: larger SD above than below
    e, _ = eye_edges(eye, DEV, MERIDIANS, 0, 0.25, keep=lambda x, y: y < 0.8)
    u = analyze_uncertainty(DEV, e, reconstruct(DEV, e, knots_mm=(1.2, 0.6)), seed=0, **LIGHT)
    g, sd = u["sd_grid_mm"], u["sd_um_all"]
    ix = int(np.argmin(np.abs(g)))
    up, dn = int(np.argmin(np.abs(g - 1.5))), int(np.argmin(np.abs(g + 1.5)))
    assert sd[up, ix] > 2 * sd[dn, ix]
    assert np.isnan(u["sd_um"][up, ix])  # unmeasured there
    e_full, _ = eye_edges(eye, DEV, MERIDIANS, 0, 0.25)
    u_full = analyze_uncertainty(DEV, e_full, reconstruct(DEV, e_full, knots_mm=(1.2, 0.6)),
                                 seed=0, **LIGHT)
    w_lid = u["simk_ci95_image"]["k2_D"][1] - u["simk_ci95_image"]["k2_D"][0]
    w_full = u_full["simk_ci95_image"]["k2_D"][1] - u_full["simk_ci95_image"]["k2_D"][0]
    assert w_lid > w_full


def _coverage(n_eyes, meridians, **kw):
    rows = [study_eye(synthetic_eye(i, seed=11), DEV, seed=i,
                      n_meridians=meridians, n_elev=25, **kw) for i in range(n_eyes)]
    k1 = np.mean([r["k1_in"] for r in rows])
    k2 = np.mean([r["k2_in"] for r in rows])
    el = np.mean(np.concatenate([r["elev_in"] for r in rows]))
    return k1, k2, el


def test_calibration_reduced():
    """12 synthetic corneas of all kinds with random nuisances: the 95 % intervals hold the
    truth (binomial: at 95 % coverage, >= 10 of 12 happens with probability 0.98)."""
    k1, k2, el = _coverage(12, MERIDIANS, **LIGHT)
    assert k1 >= 10 / 12 and k2 >= 10 / 12
    assert 0.85 <= el <= 0.995


@pytest.mark.slow
def test_calibration_full():
    k1, k2, el = _coverage(50, 256, quality="fast")
    assert 0.88 <= k1 <= 1.0 and 0.88 <= k2 <= 1.0
    assert 0.90 <= el <= 0.98


def test_posterior_sd_of_k2_matches_the_spread_of_the_estimator_over_noise_draws(toric):
    """The Bayesian posterior SD of K2 (nuisances fixed, lambda at the evidence optimum) against
    a second method: the frequentist spread of the posterior-mean K2 over 64 independent edge-
    noise draws of the same exam (the estimator linearised around the reconstruction, which
    reproduces the full pipeline's K2 spread to about 1 %; docs/bench/topography-uncertainty.md).
    With 64 draws the spread is known to about +-9 %, so the 1.5x target is tested, not the
    noise of a 16-draw spread (which alone ranges 0.6-1.4x of the truth)."""
    truth, e, rec, model = toric
    fwd = forward_edges(truth, DEV, n_meridians=MERIDIANS)
    lam = model.info["log10_lambda_opt"]
    d = model.d([10.0 ** lam])[0]
    cp = model.prior_mean
    c_rec = rec.surface.coeffs.ravel()
    B = []
    for r in range(64):
        e_r = noisy_edges(fwd, DEV, 0.25, seed=100 + r)
        res = slope_residuals(rec.surface, DEV, e_r.x_px, e_r.y_px, e_r.ring)["res"][model.sel]
        B.append(model.A @ c_rec - res)
    B = np.array(B)
    atb = (model.A.T @ (model.w[:, None] * (B.T - (model.A @ cp)[:, None]))).T
    C_est = ((atb @ model.V) / d) @ model.V.T + cp
    k2_est = simk_stack(DrawStack(model, C_est))["k2_D"]
    spread = np.std(k2_est, ddof=1)
    rng = np.random.default_rng(3)
    C_post = model.draw_coeffs(np.zeros(400), np.full(400, lam), np.zeros((400, 2)), rng)
    post_sd = np.std(simk_stack(DrawStack(model, C_post))["k2_D"], ddof=1)
    ratio = post_sd / spread
    assert 1 / 1.5 < ratio < 1.5
    # and the estimator is unbiased to within its spread for this smooth toric
    assert abs(np.mean(k2_est) - simk(truth)["k2_D"]) < 2 * spread
    # the sandwich (sampling) variance of the linear estimator predicts the same spread
    # from the model alone: Var = V D^-1 diag(mu) D^-1 V' (noise scale 1)
    h = 1e-6
    c0 = model.conditional_mean([lam], [np.zeros(2)])[0]
    Cg = np.vstack([c0 + h * model.V.T, c0 - h * model.V.T])
    kg = simk_stack(DrawStack(model, Cg))["k2_D"]
    av = (kg[: model.m] - kg[model.m:]) / (2 * h)
    sandwich_sd = np.sqrt(np.sum(av**2 * model.mu / d**2))
    assert 1 / 1.3 < sandwich_sd / spread < 1.3


@pytest.mark.slow
def test_reported_sd_matches_spread_over_noise_draws():
    """Full pipeline, CLI-default knots, 32 noise draws of the same exam (the spread known to
    about +-13 %; with 10-16 draws its own sampling error alone can move the ratio by 1.5x)."""
    eye = synthetic_eye(1, seed=0)
    est, sd = [], []
    for r in range(32):
        e, _ = eye_edges(eye, DEV, 256, 100 + r)
        u = analyze_uncertainty(DEV, e, reconstruct(DEV, e, knots_mm=(1.2, 0.5)), quality="fast",
                                seed=r)
        est.append(u["simk_estimate"]["k2_D"])
        sd.append(u["simk_sd_image"]["k2_D"])
    ratio = np.mean(sd) / np.std(est, ddof=1)
    assert 1 / 1.5 < ratio < 1.5


def test_bad_quality_is_a_user_error(toric):
    truth, e, rec, M = toric
    with pytest.raises(UserError):
        analyze_uncertainty(DEV, e, rec, quality="ultra")
    with pytest.raises(UserError):
        analyze_uncertainty(DEV, e, rec, steps=10)


def test_sd_png_and_npz(tmp_path, toric):
    from vrr_clinic.topography.reconstruct.normals_fit import export_surface_npz
    from vrr_clinic.topography.uncertainty.plot import save_sd_map_png
    from vrr_clinic.topography.uncertainty.posterior import add_sd_to_npz

    truth, e, rec, M = toric
    u = analyze_uncertainty(DEV, e, rec, seed=0, **LIGHT)
    png = tmp_path / "sd.png"
    save_sd_map_png(png, u, title="toric")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    npz = tmp_path / "surf.npz"
    export_surface_npz(npz, rec.surface)
    add_sd_to_npz(npz, u)
    with np.load(npz) as f:
        assert f["sd_um"].shape == f["z_mm"].shape
        # NaN exactly where the exported surface is NaN (the measured zone)
        assert np.array_equal(np.isnan(f["sd_um"]), np.isnan(f["z_mm"]))


def test_displaced_eye_is_covered_through_the_exact_geometry_response():
    """An eye 2 sigma further away than the nominal working distance (low edge noise, a
    post-LASIK conic that the base represents exactly): the K2 interval widens by the
    geometry, so the estimate's error is about 2 SD of the geometry part, and the truth lies
    inside 2.5 posterior SDs. The old linearised coupling claimed the data located the eye
    (posterior SD of the working distance 0.6 um) and missed K2 by 11 SD.

    Deterministic on purpose: a truth placed 2 sigma away sits at the edge of a 95 % interval
    by construction, so "inside the interval" would pass or fail on the sampling noise of
    the chain (it once failed by 0.0005 D); coverage rates are tested over many eyes with a
    binomial tolerance in ``test_calibration_reduced``."""
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml
    from vrr_clinic.topography.uncertainty.model import NuisancePrior

    surf = parse_surface_toml("[surface]\napex_radius_mm = 8.6\nconic = 0.8\n").to_surface()
    prior = NuisancePrior.for_device(DEV)
    off = 2 * prior.working_distance_sd_mm
    dev_true = perturbed_device(DEV, off, 0.0)
    e = noisy_edges(forward_edges(surf, dev_true, n_meridians=MERIDIANS), dev_true, 0.02, seed=1)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.6))
    u = analyze_uncertainty(DEV, e, rec, seed=0, **LIGHT)
    k2 = simk(surf)["k2_D"]
    assert u["nuisances"]["working_distance_mm"]["sd"] == pytest.approx(
        prior.working_distance_sd_mm, rel=0.15)
    # the estimate is off by about 2 SD of the geometry part, as a 2-sigma eye should be
    err = (u["simk_estimate"]["k2_D"] - k2) / u["simk_sd_components"]["geometry"]["k2_D"]
    assert 1.5 < abs(err) < 2.5
    # the geometry dominates the K2 SD, and the truth is within 2.5 SDs of the estimate
    assert u["simk_sd_components"]["geometry_fraction_k2"] > 0.8
    assert abs(u["simk_estimate"]["k2_D"] - k2) < 2.5 * u["simk_sd_image"]["k2_D"]
    # the exam-to-exam interval (tear film, fixation, focus) is wider still and holds it
    lo, hi = u["simk_ci95"]["k2_D"]
    assert lo < k2 < hi and hi - lo > 3 * np.diff(u["simk_ci95_image"]["k2_D"])[0]


def test_sd_components_split_off_the_exam_geometry(toric):
    """``simk_sd_components``: with a wide working-distance prior the geometry part of the
    K2 SD equals |dK2/d(working distance)| x the posterior SD of the working distance, the
    slope measured independently by re-reconstructing edges solved through a moved device;
    with the geometry known it vanishes and the fixed-geometry SD is the whole SD."""
    from vrr_clinic.topography.uncertainty.model import NuisancePrior

    truth, e, rec, _ = toric
    # second method: the exact sensitivity of K2 to the hypothesis "the eye sat dz further
    # away" -- the same edges re-analysed (nonlinear reconstruction) with the device moved
    k2 = [simk(reconstruct(perturbed_device(DEV, dz, 0.0), e, knots_mm=(1.2, 0.6)).surface)
          ["k2_D"] for dz in (-0.02, 0.02)]
    slope = (k2[1] - k2[0]) / 0.04  # D per mm
    assert abs(slope) > 0.5  # a real effect (about 2 D/mm for this device)
    wide = NuisancePrior(working_distance_sd_mm=0.05, camera_scale_sd=1e-9)
    u = analyze_uncertainty(DEV, e, rec, prior=wide, seed=0, **LIGHT)
    comp = u["simk_sd_components"]
    wd_sd = u["nuisances"]["working_distance_mm"]["sd"]
    # the nuisances enter through the exact response of the re-fitted surface, and the data
    # do not inform them: the posterior of the working distance is its prior
    assert wd_sd == pytest.approx(0.05, rel=0.15)  # 200 draws: ~7 % sampling error
    assert comp["geometry"]["k2_D"] == pytest.approx(abs(slope) * wd_sd, rel=0.1)
    assert comp["geometry_fraction_k2"] > 0.8
    tot = u["simk_sd_image"]["k2_D"]
    assert (comp["geometry"]["k2_D"] ** 2 + comp["fixed_geometry"]["k2_D"] ** 2
            + comp["resolution"]["k2_D"] ** 2) == pytest.approx(tot**2, rel=1e-6)
    known = NuisancePrior(working_distance_sd_mm=1e-7, camera_scale_sd=1e-9)
    k = analyze_uncertainty(DEV, e, rec, prior=known, seed=0, **LIGHT)
    assert k["simk_sd_components"]["geometry_fraction_k2"] < 0.05
    kc = k["simk_sd_components"]
    assert np.hypot(kc["fixed_geometry"]["k2_D"], kc["resolution"]["k2_D"]) == pytest.approx(
        k["simk_sd_image"]["k2_D"], rel=0.03)


def test_resolution_check_flags_the_cone_and_not_the_toric():
    """The spline-resolution error estimate (a second discretisation): on a keratoconic cone
    whose flat-topped steep meridian makes K1 ill-conditioned (K1 error +0.03 D at 0.5 mm
    knots against the exact forward solve), it is of the size of that error; on a smooth
    toric it is negligible (< 0.003 D)."""
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml
    from vrr_clinic.topography.uncertainty.model import resolution_check
    from vrr_clinic.topography.validation.synthetic_exams import Displaced

    cone = Displaced(parse_surface_toml(
        "[surface]\napex_radius_mm = 7.5\nconic = -0.5\n[[surface.bump]]\nheight_um = 40\n"
        "center_mm = [0.4, -1.0]\nsigma_mm = 0.9\n").to_surface())
    e = noisy_edges(forward_edges(cone, DEV, n_meridians=MERIDIANS), DEV, 0.05, seed=1)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.5))
    err_k1 = abs(simk(rec.surface)["k1_D"] - simk(cone)["k1_D"])
    assert err_k1 > 0.015  # the ill-conditioned K1 this estimate is for
    r = resolution_check(DEV, e, rec)
    assert r["knots_mm"] == [0.4, 0.6]
    assert 0.5 * err_k1 < r["k1_D"] < 4 * err_k1
    truth = Biconic(7.5, 7.9, -0.2, -0.2, 30.0)
    e = noisy_edges(forward_edges(truth, DEV, n_meridians=MERIDIANS), DEV, 0.05, seed=1)
    r = resolution_check(DEV, e, reconstruct(DEV, e, knots_mm=(1.2, 0.5)))
    assert max(r["k1_D"], r["k2_D"]) < 0.003


# ------------------------------------------------------------------------------------------
# exam to exam: the device's repeatability
# ------------------------------------------------------------------------------------------
def test_repeatability_table_parses_and_refuses_bad_values():
    from vrr_clinic.topography.uncertainty.repeatability import Repeatability

    rep = Repeatability.for_device(DEV)
    assert rep.tear_film_rms_um == 0.45 and rep.fixation_sd_mm == 0.10 and rep.source
    assert rep.astigmatism_sd_D == 0.08 and rep.as_dict()["astigmatism_sd_D"] == 0.08
    assert Repeatability.from_table(None).is_zero
    assert not Repeatability.from_table({"astigmatism_sd_D": 0.1}).is_zero
    for bad, match in (({"tear_film_rms_um": -1}, "tear_film_rms_um"), ({"focus": 1}, "unknown"),
                       ({"fixation_sd_mm": True}, "fixation_sd_mm"), ([1], "table"),
                       ({"astigmatism_sd_D": 3.0}, "astigmatism_sd_D")):
        with pytest.raises(UserError, match=match):
            Repeatability.from_table(bad, "dev.toml")


def test_tear_film_perturbation_has_the_stated_covariance():
    """The tear-film field drawn in coefficient space (closed-form covariance of the
    re-zeroed, re-tilted Gaussian field, projected on the spline basis) against a second,
    independent construction: random-Fourier-feature fields evaluated pointwise and
    re-zeroed / re-tilted at the apex; the height SD at r = 1 and 2 mm agrees."""
    from vrr_clinic.topography.uncertainty.repeatability import (
        Repeatability,
        SplineBasis,
        TearFilm,
        coefficient_perturbations,
    )

    truth = Biconic(7.8, 7.8, -0.2, -0.2, 0.0)
    e = noisy_edges(forward_edges(truth, DEV, n_meridians=MERIDIANS), DEV, 0.05, seed=1)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.5))
    rep = Repeatability(tear_film_rms_um=0.5, tear_film_corr_mm=0.8)
    dC = coefficient_perturbations(rec.surface, rep, 4000, np.random.default_rng(0))
    B = SplineBasis(rec.surface).height_design(np.array([1.0, 2.0]), np.array([0.0, 0.0]))
    sd_proj = np.std((B @ dC.T), axis=1) * 1e3
    film = TearFilm(0.5, 0.8, 4000, np.random.default_rng(1), features=256)
    x, y = np.array([1.0, 2.0]), np.zeros(2)
    h = film.sag(x, y) - film.sag(np.zeros(1), np.zeros(1))
    gx, gy = film.gradient(np.zeros(1), np.zeros(1))
    h = h - gx * x[None, :] - gy * y[None, :]
    sd_mc = np.std(h, axis=0) * 1e3
    np.testing.assert_allclose(sd_proj, sd_mc, rtol=0.08)


def test_toricity_change_moves_the_simk_by_its_power_vector():
    """The toricity term against closed forms. On a sphere of radius R the quadratic
    z += r^2 J cos 2 theta / (2 * 337.5) changes the slope at r by r J / 337.5, so the axial
    power 337.5 r sqrt(1 + z'^2) / z' at the Sim-K ring (r = 1.5 mm) changes by
    J (1 - r^2 / R^2)^(3/2) to first order: K2 = K + that along the axis of J, K1 = K - that
    (cylinder 2 |J| at the apex). Drawn with SD s per component through the spline basis
    (which holds a quadratic exactly), the cylinder vector's components have SD
    2 s (1 - r^2 / R^2)^(3/2) and the mean power does not move."""
    from vrr_clinic.topography.analysis.maps import simk
    from vrr_clinic.topography.uncertainty.propagation import DrawStack, simk_stack
    from vrr_clinic.topography.uncertainty.repeatability import (
        PerturbedExam,
        Repeatability,
        SplineBasis,
        coefficient_perturbations,
    )

    sphere = Biconic(7.8, 7.8, 0.0, 0.0, 0.0)
    k = 337.5 / 7.8
    f = (1 - 1.5 ** 2 / 7.8 ** 2) ** 1.5
    for j0, j45, axis in ((0.25, 0.0, 0.0), (0.0, 0.25, 45.0), (-0.25, 0.0, 90.0)):
        sk = simk(PerturbedExam(sphere, astig=(j0, j45)))
        assert sk["k2_D"] == pytest.approx(k + 0.25 * f, abs=0.002)
        assert sk["k1_D"] == pytest.approx(k - 0.25 * f, abs=0.002)
        assert (sk["k2_axis_deg"] - axis + 90) % 180 - 90 == pytest.approx(0.0, abs=1.0)
    e = noisy_edges(forward_edges(sphere, DEV, n_meridians=MERIDIANS), DEV, 0.05, seed=1)
    rec = reconstruct(DEV, e, knots_mm=(1.2, 0.5))
    rep = Repeatability(astigmatism_sd_D=0.1)
    dC = coefficient_perturbations(rec.surface, rep, 3000, np.random.default_rng(0))
    base = rec.surface.coeffs.ravel()[None, :]
    sk = simk_stack(DrawStack(SplineBasis(rec.surface), base + dC))
    a = np.deg2rad(sk["k2_axis_deg"])
    c = sk["cyl_D"]
    comp = np.sqrt(0.5 * (np.var(c * np.cos(2 * a)) + np.var(c * np.sin(2 * a))))
    assert comp == pytest.approx(2 * 0.1 * f, rel=0.06)
    # mean power untouched: the field has no defocus
    assert np.std(0.5 * (sk["k1_D"] + sk["k2_D"])) < 0.01


def test_fixation_shift_to_second_order_matches_the_exact_shift():
    """The re-exam height change of a fixation shift, expanded to second order, against the
    exact shifted, re-zeroed and re-tilted surface (a toric conic; 0.1 mm)."""
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml
    from vrr_clinic.topography.uncertainty.repeatability import PerturbedExam, fixation_fields

    s = parse_surface_toml("[surface]\nradius_x_mm = 7.6\nradius_y_mm = 7.9\naxis_deg = 20\n"
                           "conic = -0.4\n").to_surface()
    x = np.linspace(-2.5, 2.5, 41)
    y = 0.3 * x
    F, G = fixation_fields(s, x, y)
    for d in ((0.1, 0.0), (0.07, -0.12)):
        exact = PerturbedExam(s, *d).sag(x, y) - s.sag(x, y)
        approx = d[0] * F[0] + d[1] * F[1] + d[0] ** 2 * G[0] + 2 * d[0] * d[1] * G[1] \
            + d[1] ** 2 * G[2]
        assert np.max(np.abs(exact)) > 4e-4  # a real change (0.5-1.3 um)
        assert np.max(np.abs(exact - approx)) < 0.01 * np.max(np.abs(exact))


def _re_exam_coverage(n, meridians, seed, **kw):
    from vrr_clinic.topography.validation.synthetic_exams import re_exam, study_re_exam

    return [study_re_exam(re_exam(i, DEV, seed=seed), DEV, n_meridians=meridians,
                          noise_seed=i, seed=i, **kw) for i in range(n)]


@pytest.fixture(scope="module")
def re_exams_reduced():
    """12 re-exams of every kind (seed 21): the rows of ``study_re_exam``."""
    return _re_exam_coverage(12, MERIDIANS, seed=21, **LIGHT)


def test_exam_to_exam_coverage_reduced(re_exams_reduced):
    """Re-exams of 12 corneas of every kind, each seen through a new exam drawn from the
    device's repeatability (fixation, tear film, focus) and analysed as one image: the
    exam-to-exam 95 % intervals hold the cornea's own K1 and K2 (binomial: at 95 % coverage,
    >= 10 of 12 with probability 0.98; the full study is ``vrr bench repeatability``), while
    the this-image intervals, which know nothing of the next exam, miss most of them but hold
    the surface each image saw (cornea + that exam's tear film, toricity change, fixation)
    as often."""
    rows = re_exams_reduced
    k1 = sum(r["exam_k1_in"] for r in rows)
    k2 = sum(r["exam_k2_in"] for r in rows)
    assert k1 >= 10 and k2 >= 10, (k1, k2)
    image = np.mean([r["image_k1_in"] for r in rows] + [r["image_k2_in"] for r in rows])
    assert image < 0.6
    seen = [sum(r[f"image_seen_{k}_in"] for r in rows) for k in ("k1", "k2")]
    assert min(seen) >= 10, seen
    # the intervals are not wide by default: their SD is of the published repeatability
    sd = np.median([r["exam_k2_sd"] for r in rows if r["kind"] in ("normal", "toric")])
    assert 0.05 < sd < 0.2


def test_this_image_interval_carries_the_exams_working_distance(re_exams_reduced):
    """The this-image interval's geometry part against a second method: each re-exam's
    exact edges (no noise) re-analysed with the nominal device and with the device where the
    exam really was; the K2 difference is the error the exam's working distance (drawn from
    the device's focus spread between exams) and camera scale put into this image's K2. Its
    RMS over the 12 re-exams matches the RMS of the stated geometry SD (sampling error of
    an RMS of 12: ~20 %). With a positioning prior of 0.003 mm against exams that repeat
    within 0.01 mm the ratio was 2.0 here (2.9 over 120 re-exams) and the this-image K2
    interval held the seen surface in 75-85 % of re-exams."""
    from vrr_clinic.topography.validation.synthetic_exams import re_exam

    rows = re_exams_reduced
    err = []
    for i in range(len(rows)):
        ex = re_exam(i, DEV, seed=21)
        dev_true = perturbed_device(DEV, ex.d_wd_mm, ex.camera_scale)
        e0 = noisy_edges(forward_edges(ex.seen, dev_true, n_meridians=MERIDIANS), dev_true,
                         0.0)
        e0.sigma_px[:] = ex.sigma_px
        k2 = [simk(reconstruct(d, e0, knots_mm=(1.2, 0.6)).surface)["k2_D"]
              for d in (DEV, dev_true)]
        err.append(k2[0] - k2[1])
    stated = np.array([r["image_geometry_k2_sd"] for r in rows])
    ratio = np.sqrt(np.mean(np.square(err)) / np.mean(stated ** 2))
    assert 0.5 < ratio < 1.6, ratio  # 0.71 (these 12 offsets are small); 2.0 at 0.003 mm
