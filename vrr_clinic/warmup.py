"""``vrr warmup``: compile (or load) a stage's numba kernels ahead of time.

numba compiles a kernel the first time it is called with a new signature and keeps the
machine code in its on-disk cache (:mod:`vrr_clinic._jitcache`), so the first run of a
command after an install or an upgrade pays the compilation. ``vrr warmup`` pays it up
front, e.g. in an install step or before the first clinic visit, by running each stage's own
commands on small inputs, in this process: the same code paths and argument types as a real
job, so the same signatures land in the cache (small and large bundles, which run on one
thread and on several, share one compiled loop per kernel).
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Callable
from typing import Annotated

import typer

__all__ = ["STAGES", "warmup"]


def _jobs() -> dict[str, list[list[str]]]:
    from .resources import charts_dir, sample_patient

    demo = sample_patient("demo")
    scene = str(charts_dir() / "scenes" / "checker_1m.toml")
    # the render kernel is built for what a scene holds (a procedural plane; an
    # image-textured chart with an environment, as the retina stage's): one job each
    chart = str(charts_dir() / "scenes" / "snellen_6m.toml")
    geo = ["--optics", "geometric", "--json"]
    return {
        # one-thread (< 32,768 rays) and multi-thread traces, the correction
        # search and its spectacle lens
        "psf": [["psf", "navarro", "--rays", "20000", *geo],
                ["psf", "navarro", "--rays", "100000", "--correction", "-0.50 -0.25 x 90",
                 *geo]],
        "optics": [["refract", "navarro", "--pupil", "3", "--json"]],
        "wave": [["psf", "navarro", "--samples", "64", "--json"]],
        "topography": [["topo", "analyze", str(demo / "placido.png"), "--uncertainty",
                        "--uncertainty-quality", "fast", "--json"]],
        "vision": [["chart", "snellen", "-o", "chart.exr", "--json"],
                   ["simulate", "chart.exr", "-o", "sim.exr", "--eye", "navarro",
                    "--rays", "20000", "--json"]],
        "render": [["trace", scene, "--camera", "dgauss.50mm", "--focus-m", "1", "--width",
                    "48", "--height", "48", "--spp", "2", "--json", "-o", "trace.exr"],
                   ["trace", scene, "--camera", "navarro", "--width", "32", "--height",
                    "32", "--spp", "2", "--json", "-o", "eye.exr"],
                   ["trace", chart, "--camera", "navarro", "--width", "32", "--height",
                    "32", "--spp", "2", "--json", "-o", "chart.exr"]],
        # the clinic's own stages at the quality they run at by default (no report)
        "clinic": [["patient", "run", str(demo), "--quality", "standard", "--no-cache",
                    "--json"]],
    }


#: the stages ``--stage`` accepts, in the order ``all`` runs them
STAGES = ("optics", "psf", "wave", "topography", "vision", "render", "clinic")


def warmup(stages: list[str], log: Callable[[str], None] | None = None) -> dict:
    """Run the warm-up jobs of ``stages`` in this process (outputs go to a scratch folder);
    per stage: wall seconds, JIT seconds and how many functions numba compiled (0 when every
    kernel came from the cache)."""
    from . import jitclock
    from .cli import whole_app
    from .errors import UserError

    jitclock.install()
    jobs = _jobs()
    out: dict[str, dict] = {}
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="vrr-warmup-") as td:
        os.chdir(td)
        try:
            for stage in stages:
                if log:
                    log(f"warming up {stage}")
                sw, c0 = jitclock.Stopwatch(), jitclock.compilations()
                status = "ok"
                for argv in jobs[stage]:
                    try:
                        with whole_app() as app, contextlib.redirect_stdout(io.StringIO()):
                            app(args=argv, standalone_mode=False)
                    except (UserError, SystemExit) as exc:  # a job that cannot run here
                        status = f"failed: {' '.join(argv[:2])}: {exc}"
                        break
                sw.stop()
                out[stage] = {"status": status, "wall_seconds": round(sw.wall_seconds, 3),
                              "jit_seconds": round(sw.jit_seconds, 3),
                              "compiled_functions": jitclock.compilations() - c0}
        finally:
            os.chdir(cwd)
    return out


def warmup_command(
    stage: Annotated[str, typer.Option(
        "--stage", help="optics, psf, wave, topography, vision, render, clinic or all "
                        "(comma-separated)")] = "all",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Compile the numba kernels of a stage ahead of time (optics, psf, wave, topography,
    vision, render, clinic or all), so the first real job does not pay the compilation."""
    from .cliutil import console, emit
    from .errors import UserError

    names = [s.strip() for s in stage.split(",") if s.strip()]
    if names == ["all"]:
        names = list(STAGES)
    bad = [s for s in names if s not in STAGES]
    if bad or not names:
        raise UserError(f"unknown stage {', '.join(bad) or repr(stage)}; known: "
                        f"{', '.join(STAGES)}, all")
    res = warmup(names, log=None if as_json else console.print)
    total = {"wall_seconds": round(sum(r["wall_seconds"] for r in res.values()), 3),
             "jit_seconds": round(sum(r["jit_seconds"] for r in res.values()), 3),
             "compiled_functions": sum(r["compiled_functions"] for r in res.values())}
    emit({"stages": res, **total}, as_json, "vrr warmup")
    failed = [k for k, r in res.items() if r["status"] != "ok"]
    if failed:
        raise UserError(f"warm-up failed for {', '.join(failed)}: "
                        f"{res[failed[0]]['status']}")
