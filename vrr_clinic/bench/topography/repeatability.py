"""Benchmark: the exam-to-exam Sim-K intervals and the repeatability they model.

* ``coverage``: synthetic re-exams of random corneas of every kind
  (:func:`~vrr_clinic.topography.validation.synthetic_exams.re_exam`): each exam sees the
  cornea through a new fixation, tear film, toricity change and focus drawn from the device
  file's ``[repeatability]`` table, its exact ring edges (forward solve) get edge noise, and
  it is analysed as one image. Reports how often the exam-to-exam (``simk_ci95``) and the
  this-image (``simk_ci95_image``) 95 % intervals hold the cornea's own K1 and K2 (target
  90-98 % for exam to exam; with the exact binomial 95 % interval of that estimate), how
  often the this-image interval holds the surface that image saw, per kind, and the time
  per exam.
* ``calibration``: the repeatability the model gives on the bundled normal, toric,
  post-LASIK and keratoconus corneas: within-subject SD of K1 / K2 and of the astigmatism
  power-vector components, against the published figures the device file is calibrated to
  (Sw 0.08 D / CoR 0.1-0.3 D for Sim-K, CoR 0.4-0.7 D for the astigmatism).
* ``glpi_re_exams``: GLPI across modelled re-exams of the two real SmartKC sample patients'
  photographs: how far each photograph's class lies from the GLPI cut-offs.

``vrr bench repeatability [--exams 40] [--meridians 64] [--seed 2] [--quality fast]
[--no-calibration] [--no-paci]``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def run_coverage(exams: int = 40, meridians: int = 64, seed: int = 2, quality: str = "fast",
                 device: str = "default", progress=None, decompose: bool = False) -> dict:
    """Coverage of the exam-to-exam and this-image intervals over ``exams`` re-exams.
    ``decompose``: also the this-image error split into its terms (``study_re_exam``) against
    the posterior's parts, as RMS over the exams (``this_image_terms``)."""
    from vrr_clinic.topography.device import load_device
    from vrr_clinic.topography.validation.synthetic_exams import re_exam, study_re_exam

    dev = load_device(device)
    rows = []
    for i in range(exams):
        t = time.perf_counter()
        r = study_re_exam(re_exam(i, dev, seed=seed), dev, n_meridians=meridians,
                          noise_seed=i, seed=i, quality=quality, decompose=decompose)
        r["wall_seconds"] = time.perf_counter() - t
        rows.append(r)
        if progress:
            progress(f"re-exam {i + 1}/{exams} ({r['kind']}): exam-to-exam K1 "
                     f"{'in' if r['exam_k1_in'] else 'OUT'}, K2 "
                     f"{'in' if r['exam_k2_in'] else 'OUT'}")

    def rate(key, sub=rows):
        return float(np.mean([r[key] for r in sub])) if sub else float("nan")

    kinds = sorted({r["kind"] for r in rows})
    return {
        "exams": exams, "meridians": meridians, "seed": seed, "quality": quality,
        "repeatability": _rep_dict(dev),
        "exam_to_exam": {"k1": rate("exam_k1_in"), "k2": rate("exam_k2_in")},
        "exam_to_exam_ci95": {k: coverage_ci95(sum(r[f"exam_{k}_in"] for r in rows), exams)
                              for k in ("k1", "k2")},
        "this_image": {"k1": rate("image_k1_in"), "k2": rate("image_k2_in")},
        "this_image_vs_seen": {"k1": rate("image_seen_k1_in"), "k2": rate("image_seen_k2_in")},
        "this_image_vs_seen_ci95": {k: coverage_ci95(sum(r[f"image_seen_{k}_in"] for r in rows),
                                                     exams) for k in ("k1", "k2")},
        # the same ratio for the this-image SD against the surface each image saw
        "this_image_error_sd_ratio": {k: float(np.std([(r[f"seen_{k}_D"] - r[f"estimate_{k}_D"])
                                                       / r[f"image_{k}_sd"] for r in rows]))
                                      for k in ("k1", "k2")},
        "median_width_D": {f"{n}_{k}": float(np.median([np.diff(r[f"{n}_{k}_ci"])[0]
                                                         for r in rows]))
                           for n in ("exam", "image") for k in ("k1", "k2")},
        # SD of (truth - estimate) / stated exam-to-exam SD: 1 when the SD is right, < 1 when
        # the interval is wider than the errors need
        "error_sd_ratio": {k: float(np.std([(r[f"truth_{k}_D"] - r[f"estimate_{k}_D"])
                                            / r[f"exam_{k}_sd"] for r in rows]))
                           for k in ("k1", "k2")},
        "by_kind": {k: {"n": sum(r["kind"] == k for r in rows),
                        "exam_k1": rate("exam_k1_in", [r for r in rows if r["kind"] == k]),
                        "exam_k2": rate("exam_k2_in", [r for r in rows if r["kind"] == k]),
                        "exam_k2_sd_D": float(np.median([r["exam_k2_sd"] for r in rows
                                                         if r["kind"] == k]))}
                    for k in kinds},
        "seconds_per_exam_median": statistics.median(r["wall_seconds"] for r in rows),
        **({"this_image_terms": _terms(rows)} if decompose else {}),
        "rows": rows,
    }


def _terms(rows: list[dict]) -> dict:
    """RMS over the re-exams of each term of the this-image error (``error``, ``noise``,
    ``geometry``, ``representation``) and of the posterior's matching SD parts (``stated_*``:
    the fixed-geometry, geometry and resolution SDs, and the whole this-image SD)."""
    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))

    out = {}
    for k in ("k1_D", "k2_D"):
        t = [r[f"terms_{k}"] for r in rows]
        c = [r["image_sd_components"][k] for r in rows]
        out[k] = {"error": rms([r[f"estimate_{k}"] - r[f"seen_{k}"] for r in rows]),
                  **{n: rms([x[n] for x in t]) for n in ("noise", "geometry", "representation")},
                  **{f"stated_{n}": rms([x[n] for x in c])
                     for n in ("noise", "geometry", "resolution")},
                  "stated": rms([r[f"image_{k[:2]}_sd"] for r in rows])}
    return out


def coverage_ci95(hits: int, n: int) -> list[float]:
    """Exact (Clopper-Pearson) 95 % interval of a coverage estimated as ``hits`` of ``n``:
    how well ``n`` re-exams pin the coverage down (40 of 40 leaves [0.91, 1])."""
    from scipy.stats import binomtest

    if n <= 0:
        return [float("nan"), float("nan")]
    ci = binomtest(int(hits), int(n)).proportion_ci(0.95, method="exact")
    return [float(ci.low), float(ci.high)]


def _rep_dict(dev) -> dict:
    from vrr_clinic.topography.uncertainty.repeatability import Repeatability

    return Repeatability.for_device(dev).as_dict()


def run_calibration(draws: int = 2000, meridians: int = 128, device: str = "default") -> dict:
    """Within-subject SDs the device's repeatability model gives on the bundled corneas
    (exact edges, the reconstruction's own working-distance response for the focus term)."""
    from importlib import resources

    from vrr_clinic.topography.device import load_device
    from vrr_clinic.topography.reconstruct.forward import forward_edges, noisy_edges
    from vrr_clinic.topography.reconstruct.normals_fit import reconstruct
    from vrr_clinic.topography.synth.surface_file import parse_surface_file
    from vrr_clinic.topography.uncertainty.model import build_linear_model, exact_theta_response
    from vrr_clinic.topography.uncertainty.propagation import DrawStack, simk_stack
    from vrr_clinic.topography.uncertainty.repeatability import (
        Repeatability,
        SplineBasis,
        coefficient_perturbations,
    )

    dev = load_device(device)
    rep = Repeatability.for_device(dev)
    root = resources.files("vrr_clinic.topography") / "data" / "surfaces"
    out = {"repeatability": rep.as_dict(), "corneas": {}}
    for name in ("normal", "toric", "post_lasik", "keratoconus"):
        surf = parse_surface_file(root / f"{name}.toml").to_surface()
        e = noisy_edges(forward_edges(surf, dev, n_meridians=meridians), dev, 0.01, seed=1)
        rec = reconstruct(dev, e, knots_mm=(1.2, 0.5))
        model = build_linear_model(dev, e, rec)
        resp = exact_theta_response(dev, e, rec, model)
        # no posterior here: the whole spread of an exam's working distance, as the
        # re-exams draw it (``re_exam``)
        foc = float(max(rep.focus_sd_mm, dev.positioning_sd_mm))
        t = time.perf_counter()
        d = coefficient_perturbations(rec.surface, rep, draws, np.random.default_rng(0),
                                      focus_response=None if resp is None else resp[:, 0],
                                      focus_sd_mm=foc)
        secs = time.perf_counter() - t
        sk = simk_stack(DrawStack(SplineBasis(rec.surface),
                                  rec.surface.coeffs.ravel()[None, :] + d))
        a = np.deg2rad(sk["k2_axis_deg"])
        j0, j45 = sk["cyl_D"] * np.cos(2 * a), sk["cyl_D"] * np.sin(2 * a)
        sw = {"k1_D": float(np.std(sk["k1_D"])), "k2_D": float(np.std(sk["k2_D"])),
              "mean_k_D": float(np.std(0.5 * (sk["k1_D"] + sk["k2_D"]))),
              "cyl_vector_D": float(np.sqrt(0.5 * (np.var(j0) + np.var(j45))))}
        out["corneas"][name] = {"sw": sw, "cor": {k: 2.77 * v for k, v in sw.items()},
                                "perturbation_seconds": secs}
    return out


def glpi_re_exams(surface, rep, exams: int = 40, seed: int = 5) -> dict:
    """GLPI of ``exams`` modelled re-exams of a reconstructed ``surface``: each the surface as
    another exam would see it (:class:`~vrr_clinic.topography.uncertainty.repeatability.
    PerturbedExam`: a fixation shift and a tear-film field from ``rep``, applied to the
    surface itself, not to its spline coefficients -- the coefficient projection holds only
    over the Sim-K disc, and the outer CSO rings lie beyond it), its CSO-equivalent rings
    inside the original's supported zone, and their PACI. Returns the point GLPI, the
    re-exams' median, 95 % range and fraction >= 30 (the suspect cut-off), and the medians
    of the GLPI terms."""
    from vrr_clinic.topography.analysis.maps import supported
    from vrr_clinic.topography.analysis.paci import (
        GLPI_CUTOFFS,
        cso_equivalent_rings,
        paci_indices,
    )
    from vrr_clinic.topography.uncertainty.repeatability import PerturbedExam, TearFilm

    def inside(x, y):
        return supported(surface, x, y, 1)

    point = paci_indices(cso_equivalent_rings(surface, inside), source="point",
                         calibrated=True)
    rng = np.random.default_rng(seed)
    vals, terms = [], []
    for _ in range(exams):
        tear = (TearFilm(rep.tear_film_rms_um, rep.tear_film_corr_mm, 1, rng).field(0)
                if rep.tear_film_rms_um > 0 else None)
        dx, dy = rng.normal(0.0, rep.fixation_sd_mm, 2)
        p = paci_indices(cso_equivalent_rings(PerturbedExam(surface, dx, dy, tear), inside),
                         source="re-exam", calibrated=True)
        if p["glpi"] is not None:
            vals.append(p["glpi"])
            terms.append(p["glpi_terms"])
    v = np.array(vals)
    if v.size == 0:
        return {"glpi": point["glpi"], "exams": 0}
    return {"glpi": point["glpi"], "glpi_terms": point["glpi_terms"], "exams": int(v.size),
            "median": float(np.median(v)),
            "ci95": [float(x) for x in np.percentile(v, [2.5, 97.5])],
            "fraction_suspect_or_worse": float(np.mean(v >= GLPI_CUTOFFS[0])),
            "median_terms": {k: float(np.median([t[k] for t in terms])) for k in terms[0]}}


def run_glpi_repeatability(exams: int = 40, seed: int = 5) -> dict:
    """GLPI across modelled re-exams of the two real SmartKC sample patients' photographs
    (the reconstructed corneas perturbed by the smartkc device file's repeatability): how
    far from its cut-offs each photograph's GLPI lies."""
    from vrr_clinic.topography.pipeline import analyze_image
    from vrr_clinic.topography.uncertainty.repeatability import Repeatability

    from .robustness import sample_photo

    out = {}
    for kind in ("normal", "keratoconus"):
        res = analyze_image(str(sample_photo(kind)), "smartkc")
        rep = Repeatability.for_device(res.device)
        out[f"smartkc-{kind}"] = {"classification": res.classification,
                                  "classification_detail": res.summary["classification_detail"],
                                  "repeatability": rep.as_dict(),
                                  **glpi_re_exams(res.surface, rep, exams, seed)}
    return out


def bench_notes(cov: dict, glpi: dict | None = None) -> list[str]:
    """The lines ``vrr bench all`` prints for the coverage (:func:`run_coverage`) and the
    GLPI re-exams (:func:`run_glpi_repeatability`)."""
    n = cov["exams"]
    e, ci = cov["exam_to_exam"], cov["exam_to_exam_ci95"]
    im, seen = cov["this_image"], cov["this_image_vs_seen"]
    out = [f"Exam-to-exam 95 % intervals (`simk_ci95`) on {n} synthetic re-exams (new "
           "fixation, tear film, toricity change and focus from the device file's "
           f"repeatability; `vrr bench repeatability`): K1 {e['k1']:.2f} (exact binomial "
           f"95 %: {ci['k1'][0]:.2f}-{ci['k1'][1]:.2f}), K2 {e['k2']:.2f} "
           f"({ci['k2'][0]:.2f}-{ci['k2'][1]:.2f}) hold the cornea's own Sim-K (this-image "
           f"intervals: {im['k1']:.2f} / {im['k2']:.2f}; against the surface each image saw "
           f"{seen['k1']:.2f} / {seen['k2']:.2f}{_ratio_note(cov)}); "
           f"{cov['seconds_per_exam_median']:.1f} s per exam."]
    terms = cov.get("this_image_terms")
    if terms:
        k = terms["k2_D"]
        out.append("This-image K2 error against the surface each image saw, split by re-analysing "
                   "its exact edges (RMS over the re-exams, actual / stated by the posterior): "
                   f"edge noise {k['noise']:.3f} / {k['stated_noise']:.3f} D, exam geometry "
                   f"{k['geometry']:.3f} / {k['stated_geometry']:.3f} D, representation "
                   f"{k['representation']:.3f} / {k['stated_resolution']:.3f} D; total "
                   f"{k['error']:.3f} / {k['stated']:.3f} D.")
    if glpi:
        out.append("GLPI over modelled re-exams of the real SmartKC sample photographs "
                   "(`vrr bench repeatability`, glpi_re_exams): " + "; ".join(
                       f"{k} {v['glpi']:.1f} at the estimate, median {v['median']:.1f} "
                       f"(95 % {v['ci95'][0]:.1f}-{v['ci95'][1]:.1f}), "
                       f"{v['fraction_suspect_or_worse']:.0%} of re-exams >= 30"
                       for k, v in glpi.items() if v.get("exams")) + ".")
    return out


def _ratio_note(cov: dict) -> str:
    """The this-image error SD over its stated SD and the median widths, when measured."""
    r, w = cov.get("this_image_error_sd_ratio"), cov.get("median_width_D")
    if not r or not w:
        return ""
    return (f", error SD / stated SD {r['k1']:.2f} / {r['k2']:.2f}, median width "
            f"{w['image_k1']:.3f} / {w['image_k2']:.3f} D; exam-to-exam width "
            f"{w['exam_k1']:.2f} / {w['exam_k2']:.2f} D")
