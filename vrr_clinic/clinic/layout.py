"""The report layout spec (``reports/layout.toml``), with built-in defaults so the package
works without the repository's ``reports/`` folder."""

from __future__ import annotations

import copy
import os
import tomllib
from pathlib import Path

from ..errors import UserError

DEFAULTS: dict = {
    "page": {"size": "A4", "margin_mm": 16.0, "header_rule": "#3b5b7a"},
    "fonts": {"body": "Helvetica", "bold": "Helvetica-Bold", "mono": "Courier",
              "body_size": 9.0, "small_size": 7.5, "h1_size": 16.0, "h2_size": 12.0},
    "colours": {"accent": "#1f4e79", "muted": "#666666", "table_header": "#dde6ef",
                "table_grid": "#b0b8c0", "warn": "#a33a00"},
    "figures": {"dpi": 300, "map_width_mm": 178.0, "image_width_mm": 86.0},
    "titles": {"summary": "Patient and exam summary", "topography": "Corneal topography",
               "cornea3d": "3-D view of the cornea",
               "psf": "Optical quality: PSF and geometric Strehl ratio",
               "through_focus": "Through-focus curve",
               "prescription": "Recommended prescription", "vision": "What the patient sees",
               "retina": "Retina view", "methods": "Methods and limitations"},
}


def layout_path() -> Path:
    env = os.environ.get("VRR_REPORT_LAYOUT")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "reports" / "layout.toml"


def load_layout(path: str | Path | None = None) -> dict:
    """Defaults overlaid with the layout TOML (if it exists)."""
    out = copy.deepcopy(DEFAULTS)
    p = Path(path) if path else layout_path()
    if not p.is_file():
        if path:
            raise UserError(f"report layout not found: {p}")
        return out
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"report layout {p} is not valid TOML: {exc}") from None
    for sect, vals in data.items():
        if sect not in out or not isinstance(vals, dict):
            raise UserError(f"report layout {p}: unknown section [{sect}]")
        for k, v in vals.items():
            if k not in out[sect]:
                raise UserError(f"report layout {p}: unknown key {sect}.{k}")
            out[sect][k] = v
    if str(out["page"]["size"]).lower() not in ("a4", "letter"):
        raise UserError(f"report layout {p}: page.size must be A4 or letter")
    return out
