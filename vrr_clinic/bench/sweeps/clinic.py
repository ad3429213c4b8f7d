"""Runners of the clinic: the patient report and the whole-command start-up."""

from __future__ import annotations

import os
import time

import numpy as np

from .common import no_peer, point, section


# --------------------------------------------------------------------------- patient report
def _patient_errors(summary: dict, truth_simk: dict) -> dict:
    s = summary.get("simk") or {}
    d1 = abs(s.get("k1_D", np.nan) - truth_simk["k1_D"])
    d2 = abs(s.get("k2_D", np.nan) - truth_simk["k2_D"])
    return {"k1_err_D": float(d1), "k2_err_D": float(d2), "simk_err_D": float(max(d1, d2))}


def _summary_numbers(s: dict) -> dict:
    out = {}
    for k, v in (s.get("simk") or {}).items():
        if isinstance(v, (int, float)):
            out[f"simk.{k}"] = float(v)
    rx = s.get("prescription_exact") or s.get("prescription") or {}
    if isinstance(rx, dict):
        for k, v in rx.items():
            if isinstance(v, (int, float)):
                out[f"rx.{k}"] = float(v)
    for k in ("strehl_uncorrected", "strehl_corrected", "apex_radius_mm", "asphericity_Q"):
        if isinstance(s.get(k), (int, float)):
            out[k] = float(s[k])
    return out


def stage_patient(b, ctx) -> dict:
    """``vrr patient run`` (cold stage cache, with the PDF) per quality preset on the demo
    patient; error = Sim-K against the surface the Placido image was rendered from. Also the
    cached re-run (the "cached stages" skip rule)."""
    import tempfile
    from pathlib import Path

    from vrr_clinic.clinic.pipeline import run_patient
    from vrr_clinic.resources import sample_patient
    from vrr_clinic.topography.analysis.maps import simk
    from vrr_clinic.topography.synth.surface_file import parse_surface_toml

    folder = ctx.patient_folder or sample_patient("demo")
    folder = Path(folder)
    truth_file = folder / "surface.truth.toml"
    if not truth_file.exists():
        raise RuntimeError(f"patient folder {folder} has no surface.truth.toml")
    truth = simk(parse_surface_toml(truth_file.read_text()).to_surface())
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        run_patient(folder, output=None, quality="draft", cache_dir=Path(td) / "c",
                    progress=False)
    warm = time.perf_counter() - t0
    pts, cached = [], []
    for q in b.patient_qualities:
        ctx.tick(f"patient report: {q}")
        with tempfile.TemporaryDirectory() as td:
            pdf = Path(td) / "r.pdf"
            c0 = time.process_time()
            t1 = time.perf_counter()
            s = run_patient(folder, output=pdf, quality=q, cache_dir=Path(td) / "c",
                            progress=False)
            cold = time.perf_counter() - t1
            cpu = time.process_time() - c0
            t1 = time.perf_counter()
            s2 = run_patient(folder, output=pdf, quality=q, cache_dir=Path(td) / "c",
                             progress=False)
            warm_run = time.perf_counter() - t1
        e = _patient_errors(s, truth)
        n1, n2 = _summary_numbers(s), _summary_numbers(s2)
        diff = max((abs(n1[k] - n2[k]) for k in n1 if k in n2), default=0.0)
        pts.append(point(q, q, cold, e["simk_err_D"], default=q == "standard", cpu_s=cpu,
                         stages_s={k: v.get("seconds") for k, v in s["stages"].items()},
                         prescription=s.get("prescription"), **e))
        cached.append({"quality": q, "cold_s": cold, "cached_s": warm_run,
                       "max_abs_change": float(diff), "compared": len(n1),
                       "cache_hits": s2.get("cache", {}).get("hits")})
    return section(
        "patient", "Full patient report", knob="quality preset (`vrr patient run --quality`)",
        error_name="max |ΔK| of Sim-K (K1, K2) against the true cornea (D)",
        reference="Sim-K of the surface the Placido image was rendered from "
                  "(`surface.truth.toml`, never read by the pipeline)",
        points=pts, warmup_s=warm, cached_reruns=cached,
        peer=no_peer("no open-source end-to-end clinical pipeline to compare with"),
        notes=[f"Patient `{folder.name}`; cold stage cache, PDF written; one run per preset "
               "(CPU seconds of this process beside the wall time in the JSON).",
               "Default operating point: standard (`vrr patient run` default)."])




#: start-up cases per report mode (``vrr bench startup --only``; None: every case)
STARTUP_CASES = {"tiny": ["help", "eye_info"],
                 "quick": ["help", "eye_info", "psf", "refract", "trace"], "full": None}


def stage_startup(b, ctx) -> dict:
    """Whole commands in fresh processes from an empty numba cache and a warm one
    (:mod:`.startup`); not a time-against-error curve, so it has no points."""
    from ..startup import run_startup

    res = run_startup(quick=b.name != "full", repeats=1 if b.name == "tiny" else 3,
                      only=STARTUP_CASES.get(b.name), log=ctx.tick)
    notes = ["The commands run with Python's byte-code cache, as an installed wheel has it"
             + (" (this environment sets PYTHONDONTWRITEBYTECODE, which the benchmark lifts "
                "for its commands: without the cache every command compiles the package's "
                "modules from source, about 0.1-0.25 s more)"
                if os.environ.get("PYTHONDONTWRITEBYTECODE") else "") + "."]
    return {"key": "startup", "title": "Start-up (whole commands, fresh processes)",
            "startup": res, "points": [], "notes": notes}
