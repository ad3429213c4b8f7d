"""The retina page: the traced retinal image of the central Snellen chart."""

from __future__ import annotations

from .. import figures
from ..pdf import esc
from ..stages import is_ok
from .context import _Report
from .status import _status_row


def _retina_section(report: _Report) -> list:
    """The traced retinal image of the central Snellen chart."""
    ret = report.res.get("retina")
    story = [report.title("retina")]
    if not is_ok(ret):
        return story + [_status_row(report, "Retina view", ret)]
    rp = figures.retina_png(report.figure_dir / "retina.png", ret["image"])
    lens_txt = "and the recommended spectacle lens " if ret["corrected"] else ""
    return story + [report.doc.image(rp, 80),
                    report.par(f"Retinal irradiance of the central {ret['fov_deg']:.1f} deg "
                               f"of a Snellen chart at 6 m, traced from the retina through "
                               f"the eye {lens_txt}into the scene; cornea: "
                               f"{esc(ret['note'])}.", report.doc.small)]
