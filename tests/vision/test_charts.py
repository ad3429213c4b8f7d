import math

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.vision import sloan
from vrr_clinic.vision.charts import (
    ChartSpec,
    letter_angle_arcmin,
    logmar_to_snellen,
    render_chart,
    snellen_to_mar,
)


def test_snellen_fractions():
    assert snellen_to_mar("20/40") == 2.0
    assert snellen_to_mar("6/6") == 1.0
    assert logmar_to_snellen(0.0) == "20/20"
    assert logmar_to_snellen(0.1) == "20/25"
    assert logmar_to_snellen(0.3) == "20/40"
    assert logmar_to_snellen(-0.1) == "20/16"
    with pytest.raises(UserError):
        snellen_to_mar("twenty")


def test_letter_angle_design_and_other_distance():
    assert letter_angle_arcmin(1.0, 6.0, 6.0) == pytest.approx(5.0, rel=1e-12)
    # physical height of a 20/20 letter at 6 m: 8.73 mm
    h = 2 * 6000 * math.tan(math.radians(5 / 60) / 2)
    assert h == pytest.approx(8.73, abs=0.01)
    assert letter_angle_arcmin(1.0, 6.0, 3.0) == pytest.approx(
        math.degrees(2 * math.atan(h / 2 / 3000)) * 60, rel=1e-12)


def test_snellen_chart_letter_sizes_and_luminance():
    spec = ChartSpec.load("snellen")
    rc = render_chart(spec, arcmin_per_px=0.25, luminance_cd_m2=200.0, contrast=0.9)
    line20 = [p for p in rc.letters if abs(p.logmar) < 1e-9]
    assert line20 and all(p.size_px == pytest.approx(20.0) for p in line20)  # 5' / 0.25
    img = rc.image.data
    assert img.max() == pytest.approx(200.0)
    assert img.min() == pytest.approx(200.0 * 0.1, rel=1e-5)
    # total ink = sum of letter areas
    ink = (200.0 - img.astype(np.float64)).sum() / (200.0 * 0.9)
    expect = sum(sloan.letter_area(p.letter) * (p.size_px / 5) ** 2 for p in rc.letters)
    assert ink == pytest.approx(expect, rel=1e-5)
    assert rc.image.meta["adaptation_cd_m2"] == 200.0


def test_etdrs_half_distance_is_three_lines_bigger():
    spec = ChartSpec.load("etdrs")
    a = render_chart(spec, arcmin_per_px=1.0)
    b = render_chart(spec, arcmin_per_px=1.0, distance_m=2.0)
    assert len(a.line_logmar) == 14
    assert a.line_logmar[0] == pytest.approx(1.0)
    assert a.line_logmar[-1] == pytest.approx(-0.3)
    # 4 m -> 2 m doubles the angle: + log10(2) = 0.301 logMAR
    for x, y in zip(a.line_logmar, b.line_logmar, strict=False):
        assert y - x == pytest.approx(math.log10(2), abs=2e-4)


def test_bad_chart_definitions():
    with pytest.raises(UserError, match="Sloan"):
        ChartSpec.from_dict({"kind": "snellen", "line": [{"snellen": "20/20", "letters": "E"}]})
    with pytest.raises(UserError):
        ChartSpec.load("no-such-chart")
    with pytest.raises(UserError):
        render_chart(ChartSpec.load("snellen"), distance_m=-1)
