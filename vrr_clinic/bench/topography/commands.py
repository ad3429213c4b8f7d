"""The topography stage's benchmarks: ``vrr bench rings``, ``reconstruct``, ``repeatability``,
``topo-robustness`` and ``topo-speed``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ...cliutil import emit, positive


def bench_rings(
    size: Annotated[int, typer.Option("--size", help="Image size (px).")] = 1024,
    repeats: Annotated[int, typer.Option("--repeats", help="Timed runs (median reported).")] = 5,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Time rendering (4x4 adaptive supersampling) and ring detection; report accuracy."""
    from .ring_detection import bench_rings as run

    positive(repeats, "--repeats")
    emit(run(size=size, repeats=repeats), as_json, title="vrr bench rings")


def bench_reconstruct(
    noise: Annotated[float, typer.Option("--noise", help="Edge noise (px, 1 sigma).")] = 0.25,
    repeat: Annotated[int, typer.Option("--repeat", help="Timed runs (median).")] = 3,
    images: Annotated[bool, typer.Option("--images", help="Also time the full analyze "
                                         "pipeline on rendered 1024 x 1024 images.")] = False,
    ratio: Annotated[bool, typer.Option("--ratio", help="Also the spline / arc-step error "
                                        "ratio against edge noise.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Reconstruction accuracy vs run time on synthetic corneas."""
    import contextlib
    import sys

    from .reconstruction import run_images, run_points, run_ratio

    with contextlib.redirect_stdout(sys.stderr):  # per-row progress to stderr
        res = {"noise_px": noise, "points": run_points(noise, repeat, 1)}
        if ratio:
            res["ratio"] = run_ratio()
        if images:
            res["images"] = run_images(repeat)
    emit(res, as_json, title="vrr bench reconstruct")


def bench_repeatability(
    exams: Annotated[int, typer.Option("--exams", help="Synthetic re-exams.")] = 40,
    meridians: Annotated[int, typer.Option("--meridians", help="Meridians per exam.")] = 64,
    seed: Annotated[int, typer.Option("--seed", help="Set of re-exams (2, 3: held "
                                      "out; 1 was used to choose the rules).")] = 2,
    quality: Annotated[str, typer.Option("--quality", help="Uncertainty quality.")] = "fast",
    calibration: Annotated[bool, typer.Option(
        "--calibration/--no-calibration",
        help="Also the model's repeatability on the bundled corneas.")] = True,
    paci: Annotated[bool, typer.Option(
        "--paci/--no-paci",
        help="Also GLPI across modelled re-exams of the two real SmartKC sample "
             "photographs.")] = True,
    decompose: Annotated[bool, typer.Option(
        "--decompose", help="Also split each this-image error into noise, exam geometry and "
                            "representation (two more reconstructions per exam).")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Exam-to-exam Sim-K intervals: coverage on synthetic re-exams (target 90-98 %)."""
    import contextlib
    import sys

    from ...errors import UserError
    from .repeatability import run_calibration, run_coverage, run_glpi_repeatability

    if not 1 <= exams <= 2000 or not 16 <= meridians <= 512:
        raise UserError("--exams must be 1..2000 and --meridians 16..512")
    with contextlib.redirect_stdout(sys.stderr):
        res = {"coverage": run_coverage(exams, meridians, seed, quality,
                                        progress=lambda m: print(m, file=sys.stderr),
                                        decompose=decompose)}
        res["coverage"].pop("rows")
        if calibration:
            res["calibration"] = run_calibration()
        if paci:
            res["glpi_re_exams"] = run_glpi_repeatability(exams)
    emit(res, as_json, title="vrr bench repeatability")


def bench_topo_robustness(
    photos: Annotated[list[Path] | None, typer.Argument(
        help="Placido photographs (default: the two SmartKC sample patients' photos).")] = None,
    device: Annotated[str, typer.Option("--device", help="Device name or TOML file.")] =
    "smartkc",
    synthetic: Annotated[bool, typer.Option(
        "--synthetic/--no-synthetic", help="Also the synthetic exams at other eye "
        "distances.")] = True,
    markdown: Annotated[Path | None, typer.Option(
        "--markdown", help="Write the tables as markdown here.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Robustness of rings and exam geometry: photograph variants and eye distances."""
    import contextlib
    import sys

    from ...atomic_write import atomic_write_text
    from ...errors import require_file
    from .robustness import (
        format_synthetic,
        format_table,
        photo_variants,
        sample_photo,
        synthetic_distances,
    )

    paths = list(photos) if photos else [sample_photo("normal"), sample_photo("keratoconus")]
    for p in paths:
        require_file(p, "photograph")
    with contextlib.redirect_stdout(sys.stderr):
        res = {"photos": [photo_variants(p, device) for p in paths]}
        if synthetic:
            res["synthetic"] = synthetic_distances()
    if markdown is not None:
        md = [format_table(r) for r in res["photos"]]
        if synthetic:
            md.append(format_synthetic(res["synthetic"]))
        atomic_write_text(markdown, "\n\n".join(md) + "\n")
        res["markdown"] = str(markdown)
    emit(res, as_json, title="vrr bench topo-robustness")


def bench_topo_speed(
    photo: Annotated[Path | None, typer.Argument(
        help="Photograph (default: the SmartKC sample patient's, in a 4000 x 3000 frame).")]
    = None,
    device: Annotated[str, typer.Option("--device", help="Device name or TOML file.")] =
    "smartkc",
    repeats: Annotated[int, typer.Option("--repeats", help="Timed runs (median).")] = 7,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Wall time of one photograph's analysis (rings -> surface -> Sim-K, no MCMC)."""
    from ...errors import require_file
    from .robustness import speed

    positive(repeats, "--repeats")
    if photo is not None:
        require_file(photo, "photograph")
    emit(speed(photo, repeats, device), as_json, title="vrr bench topo-speed")
