"""CLI of the render stage: ``vrr trace``, ``vrr lightfield build``, ``vrr mosaic``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from .. import jitclock
from ..cliutil import console, emit, positive
from ..errors import UserError

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]

lf_app = typer.Typer(help="Two-plane light fields (EXR slices + TOML).", no_args_is_help=True)


def trace(
    scene: Annotated[Path, typer.Argument(help="Scene TOML file (see docs/render.md).")],
    camera: Annotated[str, typer.Option("--camera", help="Lens (dgauss.50mm, wide.22mm, "
                                        "telephoto.250mm, fisheye.10mm, or a lens table) or "
                                        "eye (navarro, escudero-sanz, le-grand, arizona, eye)")
                      ] = "navarro",
    eye_file: Annotated[Path | None, typer.Option("--eye-file", help="Eye TOML file.")] = None,
    focus_m: Annotated[float | None, typer.Option("--focus-m", help="Focus distance, m "
                                                  "(film moved / eye accommodates).")] = None,
    pupil: Annotated[float | None, typer.Option("--pupil", help="Eye entrance pupil, mm.")
                     ] = None,
    aperture_mm: Annotated[float | None, typer.Option("--aperture-mm",
                                                      help="Lens stop diameter, mm.")] = None,
    spp: Annotated[int, typer.Option("--spp", help="Samples per pixel (per cone).")] = 16,
    mosaic: Annotated[str, typer.Option("--mosaic", help="'grid' (pixels) or 'cones' "
                                        "(Curcio cone mosaic, eyes only)")] = "grid",
    width: Annotated[int, typer.Option("--width", help="Image width, px.")] = 256,
    height: Annotated[int, typer.Option("--height", help="Image height, px.")] = 256,
    fov_deg: Annotated[float | None, typer.Option("--fov-deg", help="Horizontal field, deg "
                                                  "(eyes: default 10).")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed.")] = 0,
    adaptive: Annotated[float, typer.Option("--adaptive", help="Fraction of pixels that get "
                                            "a second pass (0 = off).")] = 0.25,
    wavelength: Annotated[float | None, typer.Option("--wavelength", help="nm (default 555 "
                                                     "for eyes, 587.6 for lenses)")] = None,
    rx: Annotated[str | None, typer.Option("--rx", help="Correction in front of the eye, "
                                           "'S C x AXIS' (e.g. '-2.00 -0.50 x 180').")] = None,
    vertex_mm: Annotated[float, typer.Option("--vertex-mm", help="Correction vertex distance"
                                             " (0 = contact lens).")] = 12.0,
    out: Annotated[Path, typer.Option("-o", "--out", help="Output EXR (irradiance, lux); a "
                                      "PNG preview is written beside it.")] = Path("trace.exr"),
    as_json: JsonOpt = False,
) -> None:
    """Trace rays from the film / retina through a lens or an eye into a scene."""
    from ..imageio import preview_8bit, write_exr, write_png
    from .camera_setup import make_camera
    from .film import check_film
    from .integrator import partial_result_warning, render
    from .scene import load_scene

    _check_trace_options(mosaic, spp, adaptive, pupil, wavelength, out)
    check_film(None, width, height, fov_deg)
    corr = _correction(rx, vertex_mm)
    sc = load_scene(scene)
    spec = camera
    if eye_file is not None:
        if not eye_file.is_file():
            raise UserError(f"eye file not found: {eye_file}")
        spec = "eye"
    cam_args = {"spec": spec, "eye_file": str(eye_file) if eye_file else None,
                "focus_m": focus_m, "pupil_mm": pupil, "aperture_mm": aperture_mm,
                "wavelength_nm": wavelength}
    helper = False
    if corr is None:  # (the child rebuilds the camera from these arguments, no lens)
        # on a first run the render kernel compiles in a second process beside the focusing
        from . import precompile

        helper = precompile.start(cam_args, str(scene))
    cam = make_camera(cam_args.pop("spec"), correction=corr, **cam_args)
    check_film(cam.is_eye, width, height, fov_deg)
    console.print(f"[dim]tracing {width}x{height} @ {spp} spp through {cam.name} "
                  f"({sc.accel}, {sc.n_primitives} primitives)[/dim]")
    res = render(cam, sc, width=width, height=height, spp=spp, fov_deg=fov_deg, seed=seed,
                 adaptive=adaptive, mosaic=mosaic)
    res["warning"] = partial_result_warning(res, sc)
    if res["warning"]:
        console.print(f"[yellow]warning: {res['warning']}[/yellow]")
    attrs = {"units": "lux (retinal / film irradiance)", "camera": cam.name,
             "scene": str(scene)}
    write_exr(out, res["image"], attrs)
    png = out.with_suffix(".png")
    write_png(png, preview_8bit(res["image"]))
    summary = _trace_summary(cam, res, out, png)
    summary["render_kernel_compiled_by_helper"] = helper
    emit(summary, as_json, "vrr trace")


def _check_trace_options(mosaic, spp, adaptive, pupil, wavelength, out: Path) -> None:
    if mosaic not in ("grid", "cones"):
        raise UserError(f"--mosaic must be 'cones' or 'grid', got {mosaic!r}")
    if spp < 1 or spp > 65536:
        raise UserError(f"--spp must be between 1 and 65536, got {spp}")
    if not math.isfinite(adaptive) or not 0.0 <= adaptive <= 1.0:
        raise UserError(f"--adaptive must be between 0 and 1, got {adaptive}")
    if pupil is not None:
        positive(pupil, "--pupil")
    if wavelength is not None and not (math.isfinite(wavelength) and 350 <= wavelength <= 1100):
        raise UserError(f"--wavelength must be between 350 and 1100 nm, got {wavelength}")
    if out.suffix.lower() != ".exr":
        raise UserError(f"-o must name an .exr file, got {out}")


def _correction(rx: str | None, vertex_mm: float):
    """The ``--rx`` lens in front of the eye (a contact lens at vertex 0), or None."""
    from ..optics.correction import correction_from_text

    return correction_from_text(rx, vertex_mm, "contact" if vertex_mm == 0 else "spectacle")


def _trace_summary(cam, res: dict, out: Path, png: Path) -> dict:
    """The JSON figures of ``vrr trace``."""
    result = {
        "seconds": res["seconds"], "rays": res["rays"], "rays_per_s": res["rays_per_s"],
        "vignetted_fraction": res["vignetted_fraction"], "samples": res["samples"],
        "relative_stderr": res["relative_stderr"], "accel": res["accel"],
        "camera": cam.name, "is_eye": cam.is_eye, "focus": cam.focus_method,
        "wavelength_nm": cam.wavelength_nm, "film": res["film"], "mosaic": res["mosaic"],
        "exr": str(out), "png": str(png), "notes": cam.notes,
        "mean_irradiance_lux": float(res["image"].mean()),
        "missed_fraction": res["missed_fraction"], "missed_shows": res["missed_shows"],
        "warning": res.get("warning"),
    }
    if "receptors" in res:
        result["receptors"] = res["receptors"]["n"]
    if "rms_spot_arcmin" in res:
        result["rms_spot_arcmin"] = res["rms_spot_arcmin"]
        result["rms_spot_mm"] = res["rms_spot_mm"]
        result["geometric_strehl"] = res.get("geometric_strehl")
    if res["points"]:
        result["points"] = res["points"]
    return result


@lf_app.command("build")
def lightfield_build(
    scene: Annotated[Path, typer.Argument(help="Scene TOML to capture.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Output directory.")],
    uv_distance_m: Annotated[float, typer.Option("--uv-distance-m")] = 0.5,
    st_distance_m: Annotated[float, typer.Option("--st-distance-m")] = 2.0,
    uv_size_m: Annotated[float, typer.Option("--uv-size-m")] = 0.02,
    st_size_m: Annotated[float, typer.Option("--st-size-m")] = 1.0,
    n_uv: Annotated[int, typer.Option("--n-uv")] = 9,
    n_st: Annotated[int, typer.Option("--n-st")] = 256,
    as_json: JsonOpt = False,
) -> None:
    """Render a scene into a two-plane light field (one EXR per (u, v) view)."""

    from .lightfield import (
        MAX_LF_SAMPLES,
        MAX_LF_SIDE,
        MAX_LF_VIEWS,
        check_output_dir,
        save_light_field,
    )
    from .lightfield_capture import build_light_field
    from .scene import load_scene

    for v, name in ((uv_distance_m, "--uv-distance-m"), (st_distance_m, "--st-distance-m"),
                    (uv_size_m, "--uv-size-m"), (st_size_m, "--st-size-m")):
        positive(v, name)
    if not uv_distance_m < st_distance_m:
        raise UserError("--uv-distance-m must be smaller than --st-distance-m")
    if not (1 <= n_uv <= MAX_LF_VIEWS and 2 <= n_st <= MAX_LF_SIDE
            and n_uv * n_uv * n_st * n_st <= MAX_LF_SAMPLES):
        raise UserError(f"--n-uv must be 1 to {MAX_LF_VIEWS} and --n-st 2 to {MAX_LF_SIDE}, "
                        f"at most {MAX_LF_SAMPLES:,} samples in all (what a light field "
                        "reader accepts)")
    check_output_dir(out)
    t0 = jitclock.mark()
    lf = build_light_field(load_scene(scene), uv_distance_m=uv_distance_m,
                           st_distance_m=st_distance_m, uv_size_m=(uv_size_m, uv_size_m),
                           st_size_m=(st_size_m, st_size_m), n_uv=(n_uv, n_uv),
                           n_st=(n_st, n_st))
    save_light_field(lf, out)
    emit({"directory": str(out), "shape_uvst": list(lf.shape), "slices": n_uv * n_uv,
          "seconds": jitclock.since(t0)}, as_json, "light field")


def mosaic_cmd(
    radius_mm: Annotated[float, typer.Option("--radius-mm", help="Mosaic radius, mm.")] = 0.5,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    png: Annotated[Path | None, typer.Option("--png", help="Write a picture of the mosaic.")
                   ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Build a Curcio cone mosaic and report its density against the closed form."""
    import numpy as np

    from .mosaic import cone_density_per_mm2, cone_mosaic, cumulative_cones, density_profile

    positive(radius_mm, "--radius-mm")
    m = cone_mosaic(radius_mm, seed=seed)
    edges = np.linspace(0.0, radius_mm, 9)
    meas = density_profile(m.xy_mm, edges)
    ref = (cumulative_cones(edges[1:]) - cumulative_cones(edges[:-1])) / (
        np.pi * (edges[1:] ** 2 - edges[:-1] ** 2))
    if png is not None:
        _mosaic_png(m, png)
    emit({"cones": m.n_cones, "expected_cones": float(cumulative_cones(radius_mm)),
          "annuli_mm": edges.tolist(), "density_per_mm2": meas.tolist(),
          "closed_form_per_mm2": ref.tolist(),
          "max_relative_error": float(np.max(np.abs(meas / ref - 1))),
          "foveal_density_per_mm2": float(cone_density_per_mm2(0.0))}, as_json, "mosaic")


def _mosaic_png(m, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic_write import atomic_path

    fig, ax = plt.subplots(figsize=(6, 6), dpi=120)
    r = min(m.radius_mm, 0.08)
    sel = (abs(m.xy_mm[:, 0]) < r) & (abs(m.xy_mm[:, 1]) < r)
    ax.scatter(m.xy_mm[sel, 0] * 1000, m.xy_mm[sel, 1] * 1000, s=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title("cone mosaic (Curcio 1990 density), central 160 um")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def register(app: typer.Typer, bench: typer.Typer) -> None:
    """Add ``vrr trace``, ``vrr lightfield`` and ``vrr mosaic``."""
    app.command("trace")(trace)
    app.add_typer(lf_app, name="lightfield")
    app.command("mosaic")(mosaic_cmd)
