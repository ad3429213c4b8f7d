"""Start-up benchmark (``vrr bench startup``): whole commands in fresh processes, from an
empty numba cache and from a warm one.

Each command runs as a user runs it: a new Python process started like the ``vrr`` console
script, in a scratch working folder. *Cold* gives the process a fresh, empty numba cache
directory (``NUMBA_CACHE_DIR``) and an empty stage cache: what the first run after an install
costs, compilation included. *Warm* re-runs the same command against the cache the cold run
filled (median of ``repeats`` runs). Wall time, CPU time of the child (user + system, all its
threads) and, for commands that print JSON, the command's own ``seconds`` and ``jit_seconds``
are recorded, together with how many numba functions and signatures the cold run wrote into
the empty cache (what the command compiles) and, from the cold run's own compile profile
(:func:`vrr_clinic.jitclock.compile_profile`), the thread CPU its compilation took and the
functions that took most of it.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["StartupCase", "cases", "run_case", "run_startup", "markdown_table",
           "compile_lines", "TARGETS", "RATIO_TARGETS"]

#: Wall-time targets of a whole warm command, s (``None``: no target).
TARGETS = {"eye_info": 0.8, "psf": 1.5, "refract": 2.0, "topo_uncertainty": 15.0,
           "patient_run": 20.0, "demo": 90.0}
#: Targets on the first run against the warm one (cold wall ÷ warm wall at most this).
RATIO_TARGETS = {"trace": 3.0}


@dataclass
class StartupCase:
    """One command: ``key``, the ``vrr`` arguments, and whether its runs are cold-cache only."""

    key: str
    label: str
    argv: list[str]
    json: bool = True
    #: the stage cache is emptied before every run (``--no-cache`` commands need nothing)
    fresh_stage_cache: bool = True
    note: str = ""
    extra: dict = field(default_factory=dict)


def cases(quick: bool = False, only: list[str] | None = None) -> list[StartupCase]:
    """The commands of the benchmark (the sample patient's Placido image and the bundled
    checkerboard scene are package data, so this runs from any folder)."""
    from ..resources import charts_dir, sample_patient

    demo = sample_patient("demo")
    scene = charts_dir() / "scenes" / "checker_1m.toml"
    size = "256" if quick else "512"
    out = [
        StartupCase("help", "vrr --help", ["--help"], json=False),
        StartupCase("eye_info", "vrr eye info navarro", ["eye", "info", "navarro", "--json"]),
        StartupCase("psf", "vrr psf navarro --rays 1000000",
                    ["psf", "navarro", "--rays", "1000000", "--json"]),
        StartupCase("refract", "vrr refract navarro --pupil 3",
                    ["refract", "navarro", "--pupil", "3", "--json"]),
        StartupCase("topo_uncertainty", "vrr topo analyze placido.png --uncertainty",
                    ["topo", "analyze", str(demo / "placido.png"), "--uncertainty", "--json"]),
        StartupCase("trace", f"vrr trace checker_1m.toml --camera dgauss.50mm ({size}², 16 spp)",
                    ["trace", str(scene), "--camera", "dgauss.50mm", "--focus-m", "1",
                     "--width", size, "--height", size, "--spp", "16", "--json",
                     "-o", "trace.exr"]),
        StartupCase("patient_run", "vrr patient run patients/demo --quality standard "
                    "--no-cache", ["patient", "run", str(demo), "--quality", "standard",
                                   "--no-cache", "--json", "-o", "demo.pdf"]),
        StartupCase("demo", "vrr demo (standard, empty stage cache)",
                    ["demo", "--quality", "standard", "--json"]),
    ]
    if only:
        keep = set(only)
        unknown = keep - {c.key for c in out}
        if unknown:
            from ..errors import UserError

            raise UserError(f"unknown start-up case(s) {', '.join(sorted(unknown))}; known: "
                            f"{', '.join(c.key for c in out)}")
        out = [c for c in out if c.key in keep]
    return out


def _count_cache(cache_dir: Path) -> tuple[int, int]:
    """(cached functions, cached signatures) under a numba cache directory: one index file
    (``.nbi``) per function, one data file (``.nbc``) per compiled signature."""
    nbi = sum(1 for _ in cache_dir.rglob("*.nbi"))
    nbc = sum(1 for _ in cache_dir.rglob("*.nbc"))
    return nbi, nbc


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_case(case: StartupCase, cache_dir: Path, work: Path, *, python: str | None = None,
             env: dict | None = None, timeout_s: float = 1800.0,
             compile_profile: bool = False) -> dict:
    """Run one command once in a fresh process with ``NUMBA_CACHE_DIR=cache_dir``, in
    ``work``; wall and CPU seconds, exit status, and the JSON's timing fields. With
    ``compile_profile`` also ``compile_cpu_s`` (thread CPU of all its compilations) and
    ``compile_top`` (the five most expensive functions: name, CPU s, exclusive of the
    compilations nested in them)."""
    from ..jitclock import PROFILE_ENV

    e = dict(os.environ if env is None else env)
    e.pop(PROFILE_ENV, None)
    # Python's byte-code cache, as an installed wheel has it (an environment that suppresses
    # it makes every command compile the package's modules from source: about 0.1-0.25 s)
    e.pop("PYTHONDONTWRITEBYTECODE", None)
    prof = work / "compile-profile.json"
    if compile_profile:
        prof.unlink(missing_ok=True)
        prof.with_name(prof.name + ".child").unlink(missing_ok=True)
        e[PROFILE_ENV] = str(prof)
    e["NUMBA_CACHE_DIR"] = str(cache_dir)
    e.setdefault("MPLBACKEND", "Agg")
    e.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    e["VRR_CACHE_DIR"] = str(work / ".vrr-cache")
    if case.fresh_stage_cache:
        shutil.rmtree(work / ".vrr-cache", ignore_errors=True)
    cmd = [python or sys.executable, "-c", "from vrr_clinic.cli import main; main()",
           *case.argv]
    c0 = _child_cpu()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=work, env=e, capture_output=True, text=True,
                       timeout=timeout_s, check=False)
    wall = time.perf_counter() - t0
    cpu = _child_cpu() - c0
    run = {"wall_s": wall, "cpu_s": cpu, "exit": p.returncode}
    if compile_profile and prof.is_file():
        funcs: dict = {}
        # a command's helper processes write theirs beside it (``.child``): added in
        for path in (prof, prof.with_name(prof.name + ".child")):
            try:
                part = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
            except ValueError:
                part = {}
            for k, v in part.items():
                rec = funcs.setdefault(k, {"cpu_s": 0.0})
                rec["cpu_s"] += float(v["cpu_s"])
        funcs = dict(sorted(funcs.items(), key=lambda kv: -kv[1]["cpu_s"]))
        if funcs:
            run["compile_cpu_s"] = sum(float(v["cpu_s"]) for v in funcs.values())
            run["compile_top"] = [[k, float(v["cpu_s"])] for k, v in list(funcs.items())[:5]]
    if p.returncode != 0:
        run["stderr"] = p.stderr.strip().splitlines()[-3:]
    if case.json and p.returncode == 0:
        try:
            js = json.loads(p.stdout)
        except ValueError:
            js = {}
        for k in ("seconds", "jit_seconds"):
            if isinstance(js.get(k), (int, float)):
                run[k] = float(js[k])
        st = js.get("stages")
        if isinstance(st, dict):
            run["stages_s"] = {k: v.get("seconds") for k, v in st.items()
                               if isinstance(v, dict)}
            run["stages_jit_s"] = {k: v.get("jit_seconds") for k, v in st.items()
                                   if isinstance(v, dict) and v.get("jit_seconds") is not None}
        for k in ("rays_per_s", "rays_per_s_compute"):
            if isinstance(js.get(k), (int, float)):
                run[k] = float(js[k])
        if js.get("render_kernel_compiled_by_helper") is True:
            run["helper_process"] = True
    return run


def _median(runs: list[dict], key: str) -> float | None:
    v = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
    return statistics.median(v) if v else None


def run_startup(*, quick: bool = False, repeats: int = 3, only: list[str] | None = None,
                cold: bool = True, python: str | None = None,
                log: Callable[[str], None] | None = None) -> dict:
    """Every case from an empty numba cache (``cold``) and warm (median of ``repeats``);
    one fresh cache directory per case, so each cold figure is that command alone after an
    install. Returns ``{"rows": [...], ...}``."""
    rows = []
    started = time.perf_counter()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="vrr-startup-") as td:
        root = Path(td)
        for case in cases(quick=quick, only=only):
            cache = root / f"numba-{case.key}"
            work = root / f"work-{case.key}"
            cache.mkdir()
            work.mkdir()
            row = {"key": case.key, "command": case.label, "target_s": TARGETS.get(case.key)}
            if cold:
                if log:
                    log(f"{case.label}: empty numba cache")
                c = run_case(case, cache, work, python=python, compile_profile=True)
                row["cold"] = c
                row["compiled_functions"], row["compiled_signatures"] = _count_cache(cache)
            elif log:
                log(f"{case.label}: warming the cache")
            if not cold:
                run_case(case, cache, work, python=python)
            warm = []
            for i in range(max(1, repeats)):
                if log:
                    log(f"{case.label}: warm run {i + 1}/{repeats}")
                warm.append(run_case(case, cache, work, python=python))
            row["warm_runs"] = warm
            row["warm"] = {k: _median(warm, k) for k in
                           ("wall_s", "cpu_s", "seconds", "jit_seconds", "rays_per_s",
                            "rays_per_s_compute")}
            row["warm"]["exit"] = max(r["exit"] for r in warm)
            if warm[-1].get("stages_s"):
                row["warm"]["stages_s"] = {
                    k: _median([{"v": r["stages_s"].get(k)} for r in warm], "v")
                    for k in warm[-1]["stages_s"]}
            failed = [r for r in ([row.get("cold")] if cold else []) + warm
                      if r and r["exit"] != 0]
            if failed:
                row["failed"] = failed[0].get("stderr", [f"exit {failed[0]['exit']}"])
            if cold and row["warm"]["wall_s"]:
                row["cold_over_warm"] = row["cold"]["wall_s"] / row["warm"]["wall_s"]
            t = row["target_s"]
            ref = row["cold"]["wall_s"] if case.key == "demo" and cold else row["warm"]["wall_s"]
            row["meets_target"] = None if t is None or ref is None else bool(ref <= t)
            rt = RATIO_TARGETS.get(case.key)
            if rt is not None:
                row["target_ratio"] = rt
                q = row.get("cold_over_warm")
                row["meets_target"] = None if q is None else bool(q <= rt)
            rows.append(row)
    return {"rows": rows, "repeats": repeats, "quick": quick, "cold": cold,
            "python": python or sys.executable, "cores": os.cpu_count(),
            "load_average_before": [round(v, 2) for v in load0],
            "load_average_after": [round(v, 2) for v in os.getloadavg()],
            "wall_s": time.perf_counter() - started}


def markdown_table(res: dict, fmt: Callable[[object], str]) -> list[str]:
    """The table of a :func:`run_startup` result, numbers written by ``fmt`` (the generated
    report passes its own :func:`~vrr_clinic.bench.report.fmt`)."""
    out = ["| command | cold wall s | cold CPU s | compiled (functions / signatures) | "
           "warm wall s | warm CPU s | warm jit s | cold ÷ warm | target (warm; demo: cold) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        c, w = r.get("cold") or {}, r["warm"]
        comp = (f"{r['compiled_functions']} / {r['compiled_signatures']}"
                if "compiled_functions" in r else "–")
        verdict = "met" if r["meets_target"] else "**missed**"
        if r.get("target_ratio") is not None:
            tgt = ("–" if r["meets_target"] is None
                   else f"cold ≤ {fmt(r['target_ratio'])} × warm: {verdict}")
        else:
            tgt = "–" if r["target_s"] is None else f"≤ {fmt(r['target_s'])} s: {verdict}"
        name = r["command"] + (" (**failed**)" if r.get("failed") else "")
        out.append("| " + " | ".join([
            f"`{name}`", fmt(c.get("wall_s")), fmt(c.get("cpu_s")), comp, fmt(w["wall_s"]),
            fmt(w["cpu_s"]), fmt(w.get("jit_seconds")), fmt(r.get("cold_over_warm")), tgt])
            + " |")
    return out + compile_lines(res, fmt)


def compile_lines(res: dict, fmt: Callable[[object], str]) -> list[str]:
    """Below the table: for each first run that compiled, the thread CPU of its compilation
    and the functions that took most of it (none if nothing was compiled)."""
    out = []
    for r in res["rows"]:
        c = r.get("cold") or {}
        top = c.get("compile_top")
        if not top:
            continue
        names = ", ".join(f"`{n.removeprefix('vrr_clinic.')}` {fmt(t)}" for n, t in top)
        helper = (" (the render kernel compiled by a second process beside it, counted in)"
                  if c.get("helper_process") else "")
        out.append(f"* First `{r['command']}`: {fmt(c.get('compile_cpu_s'))} s of compile "
                   f"CPU{helper}; most of it (s, exclusive of nested compilations): {names}.")
    return [""] + out if out else []
