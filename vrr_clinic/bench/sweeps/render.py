"""Runner of the retina ray tracer: noise against samples per pixel."""

from __future__ import annotations

import statistics
import time

from .common import no_peer, point, section


# --------------------------------------------------------------------------- ray tracer
def stage_render(b, ctx) -> dict:
    """Navarro eye viewing a 6 m chart: image error against a high-spp render, per spp, with
    and without the adaptive second pass."""
    from vrr_clinic.bench.render import error_vs_samples

    ctx.tick(f"ray tracer {b.render_size}² up to {max(b.render_spps)} spp")
    t0 = time.perf_counter()
    runs = [error_vs_samples(b.render_size, b.render_ref_spp, tuple(b.render_spps))
            for _ in range(min(b.repeats, 3))]  # fixed seeds: same images, times vary
    res = runs[0]
    total = time.perf_counter() - t0
    pts = []
    for i, r in enumerate(res["rows"]):
        ad = r["adaptive"]
        ts = [rr["rows"][i]["seconds"] for rr in runs]
        pts.append(point(f"{r['spp']} spp" + (f" + adaptive {ad:g}" if ad else ""),
                         {"spp": r["spp"], "adaptive": ad}, statistics.median(ts),
                         r["rel_rms_error"], runs=ts,
                         default=(r["spp"] == 16 and ad == 0.25),
                         series="adaptive 0.25" if ad else "uniform",
                         samples_per_px=r["samples_per_px"],
                         self_estimate=r["estimated_rel_stderr"]))
    return section(
        "render", "Ray tracer (retinal image)", knob="samples per pixel (`vrr trace --spp`), "
        "with / without the adaptive second pass",
        error_name="relative RMS image error (RMS(image − ref) / mean(ref))",
        reference=f"{res['reference_spp']}-spp render of the same scene with another seed "
                  "(its own noise sets the floor)",
        points=pts, section_seconds=total,
        peer=no_peer("pbrt-v4's realistic camera is not installed on this machine"),
        notes=[f"Navarro eye, 4 mm pupil, checker chart at 6 m, {b.render_size} × "
               f"{b.render_size} px, 10° field (`render.bench.error_vs_samples`, run "
               f"{min(b.repeats, 3)}× with the same seeds: median time).",
               "Default operating point: 16 spp + adaptive 0.25 (`vrr trace` defaults)."])
