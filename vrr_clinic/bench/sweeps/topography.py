"""Runners of the videokeratography stages: ring detection, the real photograph and its
variants, the reconstruction, the uncertainty (with the exam-to-exam coverage)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from .common import no_peer, point, section, timed


# --------------------------------------------------------------------------- ring detection
def stage_rings(b, ctx) -> dict:
    """Ring detection on rendered Placido images (noise 3 grey levels, lid and lashes);
    error = RMS radial edge error (px) against the renderer's exact edges."""
    from vrr_clinic.bench.topography.ring_detection import BENCH_SURFACES
    from vrr_clinic.topography.device import load_device
    from vrr_clinic.topography.rings.detection import detect_rings
    from vrr_clinic.topography.rings.evaluation import evaluate_detection
    from vrr_clinic.topography.synth.render import SynthOptions, render, scene_for

    dev = load_device("default")
    ds = dev.scaled(b.rings_size)
    imgs = []
    t0 = time.perf_counter()
    for name in b.rings_surfaces:
        ctx.tick(f"rings: render {name}")
        sp = BENCH_SURFACES[name]
        o = SynthOptions(size_px=b.rings_size, noise=3.0, lid=True, lashes=True, seed=7)
        imgs.append((sp, o, render(sp, dev, o)))
    detect_rings(imgs[0][2].image_dn, ds)
    warm = time.perf_counter() - t0
    pts = []
    for nm, dr in b.rings_points:
        ctx.tick(f"rings: {nm} meridians, {dr} px")
        ts, p99, rms, found, wrong, outl, npts = [], [], [], [], [], 0, 0
        for sp, o, r in imgs:
            med, _, det = timed(lambda r=r, nm=nm, dr=dr: detect_rings(
                r.image_dn, ds, n_meridians=nm, dr_px=dr), b.repeats)
            ev = evaluate_detection(det, scene_for(ds, sp, o), r)
            ts.append(med)
            p99.append(ev["p99_abs_px"])
            rms.append(ev["rms_px"])
            found.append(ev["found_visible_frac"])
            wrong.append(ev["wrong_number_frac"])
            outl += int(ev["outliers_gt_1px"])
            npts += int(ev["found_points"])
        pts.append(point(f"{nm} meridians, {dr:g} px step", {"n_meridians": nm, "dr_px": dr},
                         statistics.median(ts), float(np.mean(p99)),
                         default=(nm == 256 and dr == 0.5), rms_px=float(np.mean(rms)),
                         outliers_gt_1px=outl, found_points=npts,
                         found_visible_frac=float(np.mean(found)),
                         wrong_number_frac=float(np.mean(wrong))))
    return section(
        "rings", "Ring detection", knob="meridians sampled and radial step "
        "(`detect_rings(n_meridians=, dr_px=)`)",
        error_name="99th percentile of the radial edge error (px) over found visible edges",
        reference="exact ring-edge radii of the renderer (forward reflection trace of the "
                  "true surface along the detector's meridians)",
        points=pts, warmup_s=warm,
        peer=no_peer("no open-source Placido ring detector to compare with"),
        notes=[f"{b.rings_size} × {b.rings_size} images of {', '.join(b.rings_surfaces)} "
               "(4×4 adaptive supersampling, noise 3 grey levels, lid, lashes); the time is the "
               "median over images of the median detection time. The error is the 99th "
               "percentile (mean over images): the RMS column beside it includes the rare "
               "> 1 px outliers next to lashes, which dominate an RMS.",
               "Default operating point: 256 meridians, 0.5 px (`detect_rings` default)."])


# --------------------------------------------------------------------------- real photograph
def stage_photo(b, ctx) -> dict:
    """The whole image path on a real photograph (the SmartKC sample patient's, in a
    4000 x 3000 frame): time per detection setting; error = the largest Sim-K change over
    image variants of the same photograph (the exam does not change, so the number should
    not either)."""
    import tempfile
    from pathlib import Path

    import cv2

    from vrr_clinic.bench.topography.robustness import full_frame, sample_photo
    from vrr_clinic.topography.pipeline import analyze_image
    from vrr_clinic.topography.rings.detection import load_image
    from vrr_clinic.topography.validation.variants import make_variant

    img = load_image(sample_photo("normal"))
    frame = full_frame(img)
    pts = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frame.jpg"
        cv2.imwrite(str(path), frame, [cv2.IMWRITE_JPEG_QUALITY, 95])
        analyze_image(path, "smartkc")
        warm = time.perf_counter() - t0
        for nm in (192, 256):  # at 128 the fit misses the real photograph (36-67 um RMS)
            ctx.tick(f"photo: {nm} meridians")
            med, runs, res = timed(lambda nm=nm: analyze_image(path, "smartkc",
                                                               n_meridians=nm), b.repeats)
            worst, worst_name = 0.0, None
            for name in b.photo_variants:
                r = analyze_image(make_variant(frame, name), "smartkc", n_meridians=nm)
                d = max(abs(r.simk["k1_D"] - res.simk["k1_D"]),
                        abs(r.simk["k2_D"] - res.simk["k2_D"]))
                if d >= worst:
                    worst, worst_name = d, name
            pts.append(point(f"{nm} meridians", {"n_meridians": nm}, med, worst,
                             default=(nm == 256), runs=runs, k1_D=res.simk["k1_D"],
                             k2_D=res.simk["k2_D"],
                             working_distance_mm=res.geometry.working_distance_mm,
                             worst_variant=worst_name))
    return section(
        "photo", "Real photograph (rings, exam geometry, surface)",
        knob="meridians sampled (`AnalysisOptions(n_meridians=)`)",
        error_name="largest Sim-K change (D) over variants of the photograph",
        reference="the same photograph, unmodified (nothing about the eye changes)",
        points=pts, warmup_s=warm,
        peer=no_peer("SmartKC's own pipeline needs its trained segmentation models"),
        notes=["`patients/smartkc-normal/placido.jpg` (SmartKC sample nokc_eye_1, Gairola et al. "
               "2021, CC BY 4.0) centred in a 4000 × 3000 frame, read from a JPEG each run; "
               "no MCMC, no maps. Variants: " + ", ".join(b.photo_variants) + ".",
               "Default operating point: 256 meridians. Target: 3 s median.",
               "128 meridians are too few for this photograph: the fit misses the ring data "
               "by 36 um RMS (67 um in the 4000 x 3000 frame) and the plausibility gate "
               "refuses it."])


def stage_robustness(b, ctx) -> dict:
    """The robustness table: both SmartKC sample patients' real photographs (normal and
    keratoconic; crops of the 3000 x 4000 originals) and their image variants (zoom,
    rescale, crops, tone, blur, JPEG), each analysed by the one pipeline; per photograph the
    median seconds per analysis and the largest Sim-K change, and the per-variant table
    (edges, coverage, Sim-K and distance change, where the magnification came from)."""
    from vrr_clinic.bench.topography.robustness import (
        MAX_SIMK_CHANGE_D,
        format_table,
        photo_variants,
        sample_photo,
    )
    from vrr_clinic.topography.pipeline import analyze_image
    from vrr_clinic.topography.validation.variants import VARIANTS

    names = list(b.robust_variants) if b.robust_variants is not None else list(VARIANTS)
    t0 = time.perf_counter()
    analyze_image(sample_photo("normal"), "smartkc")  # warm-up: imports, numba caches
    warm = time.perf_counter() - t0
    pts, tables = [], []
    for kind in ("normal", "keratoconus"):
        ctx.tick(f"robustness: {kind}")
        t = time.perf_counter()
        r = photo_variants(sample_photo(kind), names=names)
        per = (time.perf_counter() - t) / (1 + len(names))
        rows = [v for v in r["variants"].values() if "error" not in v]
        # the error over the results a clinician would be given: an unreliable one (a
        # scale assumed from the rings) carries no Sim-K diagnosis
        worst = max((max(abs(v["dk1_D"]), abs(v["dk2_D"])) for v in rows if v["reliable"]),
                    default=None)
        refused = len(r["variants"]) - len(rows)
        pts.append(point(f"smartkc-{kind}", {"photo": f"smartkc-{kind}"}, per, worst,
                         default=(kind == "normal"), passed=f"{r['passed']} / {r['total']}",
                         refused=refused,
                         unreliable=sum(1 for v in rows if not v["reliable"]),
                         scale_not_from_aperture=sum(1 for v in rows
                                                   if v["magnification_source"] != "aperture")))
        tables.append(f"**smartkc-{kind}** — " + format_table(r))
    return section(
        "robustness", "Robustness on real photographs (image variants)",
        knob="the photograph (the sample patients' real SmartKC photographs)",
        error_name="largest Sim-K change (D) over the variants given a reliable result",
        reference="the same photograph, unmodified",
        points=pts, warmup_s=warm,
        peer=no_peer("no other Placido pipeline runs on these photographs here"),
        notes=["Photographs: `patients/smartkc-normal` and `patients/smartkc-keratoconus` "
               "(SmartKC samples nokc_eye_1 and kc_eye_1, Gairola et al. 2021, CC BY 4.0; "
               "crops of the 3000 × 4000 frames, 0.8 × their size). Variants: "
               + ", ".join(names) + (f" (a reduced set in {b.name} mode; `vrr bench all` "
                                     f"runs all {len(VARIANTS)})" if b.robust_variants
                                     else "") + ".",
               f"A variant passes with >= 22 of 26 edges, coverage >= 0.5 and both Sim-K "
               f"within {MAX_SIMK_CHANGE_D} D of the original's; 'magnification from' is the "
               "exam's source of scale (the cone's aperture, else the nominal optics with "
               "their stated 1-sigma). The seconds are per analysis (no MCMC, no maps)."],
        tables_md=tables)


def stage_distance(b, ctx) -> dict:
    """Synthetic exams rendered with the eye off the nominal working distance (the normal and
    toric sample corneas, SmartKC device): per shift, the seconds per analysis and the larger
    Sim-K error against the rendered surface; the table gives the estimated distance too."""
    from vrr_clinic.bench.topography.robustness import (
        MAX_DISTANCE_ERROR_MM,
        MAX_SIMK_ERROR_D,
        synthetic_distances,
    )

    ctx.tick("distance: synthetic exams")
    t0 = time.perf_counter()
    rows = synthetic_distances(shifts_mm=tuple(b.distance_shifts_mm), size_px=b.distance_size_px)
    total = time.perf_counter() - t0
    per = total / max(len(rows), 1)
    pts = []
    for sh in b.distance_shifts_mm:
        rs = [r for r in rows if r["eye_shift_mm"] == sh]
        pts.append(point(f"shift {sh:+g} mm", {"eye_shift_mm": sh}, per,
                         max(r["simk_error_D"] for r in rs), default=(sh == 0.0),
                         distance_error_mm=max(abs(r["distance_error_mm"]) for r in rs),
                         passed=f"{sum(r['pass'] for r in rs)} / {len(rs)}"))
    lines = ["| cornea | eye shift (mm) | estimated (mm) | distance error (mm) | K1 / K2 (D) | "
             "true K1 / K2 (D) | Sim-K error (D) | pass |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['surface']} | {r['eye_shift_mm']:+g} | {r['estimated_shift_mm']:+.2f} "
                     f"| {r['distance_error_mm']:+.3f} | {r['k1_D']:.2f} / {r['k2_D']:.2f} | "
                     f"{r['true_k1_D']:.2f} / {r['true_k2_D']:.2f} | {r['simk_error_D']:.3f} | "
                     f"{'yes' if r['pass'] else 'no'} |")
    npass = sum(r["pass"] for r in rows)
    lines.append(f"\n{npass} of {len(rows)} exams pass.")
    return section(
        "distance", "Synthetic exams off the nominal working distance",
        knob="the eye's shift from the nominal working distance (mm)",
        error_name="larger Sim-K error (D) of the normal and toric corneas",
        reference="Sim-K of the rendered surface itself, in the same zone",
        points=pts, warmup_s=0.0,
        peer=no_peer("no other Placido pipeline renders or reads these exams here"),
        notes=[f"Rendered by the package's own forward model (necessary, not sufficient: the "
               f"real-photograph robustness table is the judge) at {b.distance_size_px} px wide, "
               f"noise 2 DN, blur 0.8 px; the seconds are per exam, rendering included. An exam "
               f"passes with the distance within {MAX_DISTANCE_ERROR_MM} mm and both Sim-K "
               f"within {MAX_SIMK_ERROR_D} D.",
               "Shifts: " + ", ".join(f"{s:+g}" for s in b.distance_shifts_mm) + " mm"
               + (" (a reduced set; `vrr bench all` runs -10 to +10 in 5 mm steps)"
                  if b.name != "full" else "") + "."],
        tables_md=["\n".join(lines)])


# --------------------------------------------------------------------------- reconstruction
def stage_reconstruct(b, ctx) -> dict:
    """B-spline reconstruction at several knot refinements and arc-step (the peer) on the same
    noisy edges; error = elevation RMS over the central 8 mm against the true surface."""
    from vrr_clinic.bench.topography.reconstruction import METHODS, SURFACES
    from vrr_clinic.topography.device import load_device
    from vrr_clinic.topography.reconstruct.arcstep import reconstruct_arcstep
    from vrr_clinic.topography.reconstruct.forward import forward_edges, noisy_edges
    from vrr_clinic.topography.reconstruct.normals_fit import reconstruct
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml
    from vrr_clinic.topography.validation.metrics import elevation_rms_um

    dev = load_device("default")
    per: dict[str, dict[str, list]] = {m: {"t": [], "e": []} for m in METHODS}
    t0 = time.perf_counter()
    warm = None
    for name in b.recon_surfaces:
        ctx.tick(f"reconstruction: {name}")
        truth = parse_surface_toml(SURFACES[name]).to_surface()
        edges = noisy_edges(forward_edges(truth, dev), dev, 0.25, seed=1)
        if warm is None:
            reconstruct(dev, edges)
            warm = time.perf_counter() - t0
        for label, (kind, knots) in METHODS.items():  # methods interleaved per surface
            if kind == "arcstep":
                med, _, rec = timed(lambda e=edges: reconstruct_arcstep(dev, e), b.recon_repeat)
            else:
                med, _, rec = timed(lambda e=edges, k=knots: reconstruct(dev, e, knots_mm=k),
                                    b.recon_repeat)
            per[label]["t"].append(med)
            per[label]["e"].append(elevation_rms_um(rec.surface, truth))
    pts, peer = [], None
    for label, (kind, knots) in METHODS.items():
        sec = statistics.median(per[label]["t"])
        err = float(np.sqrt(np.mean(np.square(per[label]["e"]))))
        if kind == "arcstep":
            peer = {"available": True, "name": "arc-step (classical Placido reconstruction, "
                    "`reconstruct_arcstep`)", "label": "arc-step", "seconds": sec,
                    "error": err, "errors_um": per[label]["e"]}
            continue
        pts.append(point(label.replace(" (default)", ""), list(knots), sec, err,
                         default="(default)" in label, errors_um=per[label]["e"]))
    d = next(p for p in pts if p["default"])
    peer.update(ours_seconds=d["seconds"], ours_error=d["error"],
                ratio=peer["seconds"] / d["seconds"], error_ratio=peer["error"] / d["error"],
                note="same noisy edges, run after each spline fit on every surface")
    return section(
        "reconstruct", "Corneal reconstruction", knob="B-spline knot spacing sequence (mm, "
        "coarse to fine: `reconstruct(knots_mm=)`)",
        error_name="elevation RMS error (µm) over the central 8 mm, after piston and tilt "
                   "(RMS over surfaces)",
        reference="the true surfaces the ring edges were computed from (independent forward "
                  "solve), edge noise 0.25 px",
        points=pts, peer=peer, warmup_s=warm or 0.0,
        notes=[f"Surfaces: {', '.join(b.recon_surfaces)} "
               "(`bench.topography.reconstruction.SURFACES`); "
               "time = median over surfaces of the median fit time.",
               "Default operating point: h = 1.2 → 0.5 mm (`reconstruct` default)."])


# --------------------------------------------------------------------------- uncertainty
def stage_uncertainty(b, ctx) -> dict:
    """emcee posterior of a toric synthetic eye per quality preset; error = largest deviation
    of the K2 95 % interval ends from a long reference chain."""
    from vrr_clinic.topography.device import load_device
    from vrr_clinic.topography.reconstruct.normals_fit import reconstruct
    from vrr_clinic.topography.uncertainty.posterior import QUALITY, analyze_uncertainty
    from vrr_clinic.topography.validation.synthetic_exams import eye_edges, synthetic_eye

    dev = load_device("default")
    eye = synthetic_eye(1, seed=0)
    edges, _ = eye_edges(eye, dev, 256, 0)
    rec = reconstruct(dev, edges, knots_mm=(1.2, 0.6))
    t0 = time.perf_counter()
    analyze_uncertainty(dev, edges, rec, walkers=16, steps=200, draws=50)
    warm = time.perf_counter() - t0
    rw, rs, rd = b.unc_ref
    ctx.tick(f"uncertainty: reference chain {rw} x {rs}")
    ref = analyze_uncertainty(dev, edges, rec, walkers=rw, steps=rs, draws=rd, seed=99)
    lo_r, hi_r = ref["simk_ci95_image"]["k2_D"]
    pts = []
    for q in b.unc_presets:
        ctx.tick(f"uncertainty: {q} preset")
        c0 = time.process_time()
        runs, devs, ess, us = [], [], [], []
        for seed in range(1, b.unc_seeds + 1):
            t1 = time.perf_counter()
            u = analyze_uncertainty(dev, edges, rec, quality=q, seed=seed)
            runs.append(time.perf_counter() - t1)
            lo, hi = u["simk_ci95_image"]["k2_D"]
            devs.append(max(abs(lo - lo_r), abs(hi - hi_r)))
            ess.append(float(u["mcmc"]["ess"]))
            us.append([float(lo), float(hi)])
        k = QUALITY[q]
        pts.append(point(f"{q} ({k['walkers']} × {k['steps']}, {k['draws']} draws)",
                         q, statistics.median(runs), float(np.sqrt(np.mean(np.square(devs)))),
                         default=q == "standard", runs=runs,
                         cpu_s=(time.process_time() - c0) / len(runs),
                         ess=float(np.median(ess)), k2_ci95=us, deviations_D=devs))
    notes = []
    if b.unc_reexams:
        from vrr_clinic.bench.topography.repeatability import (
            bench_notes,
            run_coverage,
            run_glpi_repeatability,
        )

        ctx.tick(f"uncertainty: exam-to-exam coverage, {b.unc_reexams} re-exams")
        cov = run_coverage(b.unc_reexams, 64, seed=2, quality="fast", decompose=True)
        ctx.tick(f"uncertainty: GLPI over {b.unc_reexams} modelled re-exams of the SmartKC "
                 "sample photographs")
        notes.extend(bench_notes(cov, run_glpi_repeatability(b.unc_reexams)))
    return section(
        "uncertainty", "Reconstruction uncertainty (MCMC)", knob="quality preset: emcee walkers, "
        "steps and propagated draws (`analyze_uncertainty(quality=)`)",
        error_name="max deviation of the K2 95 % interval ends from the reference (D), RMS "
                   "over seeds",
        reference=f"{rw} walkers × {rs} steps, {rd} draws, another seed "
                  f"(K2 interval {lo_r:.3f}–{hi_r:.3f} D)",
        points=pts, warmup_s=warm,
        peer=no_peer("no independent posterior sampler for this model is installed; the "
                     "reference is a long chain"),
        notes=["Toric synthetic eye (`validation.synthetic_exams.synthetic_eye(1)`), "
               "256 meridians, "
               f"knots 1.2 → 0.6 mm; {b.unc_seeds} seed(s) per preset (median time, RMS "
               "deviation); the reference chain's own Monte-Carlo error sets the floor. The "
               "time includes the model and its re-fits (the geometry response, the "
               "resolution check), which do not depend on the preset; the time-vs-error "
               "curve of the sampler alone is `benchmarks/topography_uncertainty.py --parts "
               "sampler` (docs/bench/topography-uncertainty.md).",
               "Default operating point: the standard preset (`vrr topo analyze "
               "--uncertainty`).", *notes])
