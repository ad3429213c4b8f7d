"""CSO export import, on small synthetic files written in the CSO text format."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vrr_clinic.errors import UserError
from vrr_clinic.topography.cso import import_cso, parse_cso, read_cso

HEADER = """Paziente :
Esame :
Occhio : True
--------------------------------------------------------
Note :
--------------------------------------------------------
SIM-k :
K1 = {k1} D @ {a1}°
K2 = {k2} D @ {a2}°
--------------------------------------------------------
Diametro Corneale = 14
--------------------------------------------------------
Dato misurato : Elevazioni
N° Anelli : {nr}
N° Semimeridiani : {nm}
--------------------------------------------------------
"""


def biconic_sag(x, y, Ra, Rb, axis_deg, Q=0.0):
    t = np.deg2rad(axis_deg)
    u = np.cos(t) * x + np.sin(t) * y
    v = -np.sin(t) * x + np.cos(t) * y
    ca, cb = 1 / Ra, 1 / Rb
    return (ca * u * u + cb * v * v) / (1 + np.sqrt(1 - (1 + Q) * (ca**2 * u * u + cb**2 * v * v)))


def write_cso(path, Ra=7.6, Rb=7.9, axis_deg=15.0, nr=24, nm=256, missing_sector=True):
    k = np.arange(nm)
    ang = np.deg2rad(k * 360.0 / nm)  # counterclockwise from +x
    rho = 0.2 + np.arange(nr)[:, None] * (4.6 / (nr - 1)) * (1 + 0.01 * np.cos(2 * ang))[None, :]
    x, y = rho * np.cos(ang), rho * np.sin(ang)
    elev = -biconic_sag(x, y, Ra, Rb, axis_deg)
    if missing_sector:  # upper lid hides the outer rings between 60 and 120 deg
        hide = (np.arange(nr)[:, None] >= nr - 4) & (np.abs(np.rad2deg(ang) - 90) < 30)[None, :]
        rho = np.where(hide, -1.0, rho)
        elev = np.where(hide, -1.0, elev)
    hdr = HEADER.format(k1=f"{337.5 / Rb:.2f}".replace(".", ","), a1=int((axis_deg + 90) % 180),
                        k2=f"{337.5 / Ra:.2f}".replace(".", ","), a2=int(axis_deg), nr=nr, nm=nm)
    body = "\n".join(repr(float(v)).replace(".", ",") for v in np.concatenate(
        [rho.ravel(), elev.ravel()]))
    path.write_text(hdr + body + "\n", encoding="cp1252")
    return path


def test_header_and_missing_values(tmp_path):
    ex = read_cso(write_cso(tmp_path / "a.txt"))
    assert ex.n_rings == 24 and ex.n_semimeridians == 256
    assert ex.device_simk["k2_axis_deg"] == 15.0
    assert ex.device_simk["k1_D"] == pytest.approx(337.5 / 7.9, abs=0.005)
    assert np.isnan(ex.rho_mm[-1, 64])  # 90 deg, outer ring hidden
    assert np.all(ex.sag_mm[np.isfinite(ex.sag_mm)] >= 0)  # stored as -sag


@pytest.mark.parametrize("axis", [15.0, 120.0])
def test_import_simk_matches_closed_form(tmp_path, axis):
    out, surf = import_cso(write_cso(tmp_path / "b.txt", 7.6, 7.9, axis))
    sk = out["simk"]
    assert sk["k2_D"] == pytest.approx(337.5 / 7.6, abs=0.03)
    assert sk["k1_D"] == pytest.approx(337.5 / 7.9, abs=0.03)
    d = abs(sk["k2_axis_deg"] - axis) % 180
    assert min(d, 180 - d) < 1.0  # semi-meridians counterclockwise from +x
    assert out["fit_rms_um"] < 0.5
    assert out["rings_detected"] == 24
    # the fitted surface reproduces the heights
    x, y = 2.0 * np.cos(0.3), 2.0 * np.sin(0.3)
    assert surf.sag(x, y) == pytest.approx(biconic_sag(x, y, 7.6, 7.9, axis), abs=1e-3 * 1e-3 * 5)


def test_bad_files_are_user_errors(tmp_path):
    with pytest.raises(UserError):
        read_cso(tmp_path / "missing.txt")
    p = tmp_path / "junk.txt"
    p.write_text("hello\nworld\n")
    with pytest.raises(UserError):
        read_cso(p)
    good = write_cso(tmp_path / "c.txt").read_text(encoding="cp1252").splitlines()
    with pytest.raises(UserError, match="expected"):
        parse_cso("\n".join(good[:-10]))


def test_cli_import_json(tmp_path):
    import typer
    from typer.testing import CliRunner

    from vrr_clinic.topography.analysis_commands import register_analysis

    app = typer.Typer()
    register_analysis(app)
    f = write_cso(tmp_path / "d.txt", 7.7, 7.9, 100.0)
    npz = tmp_path / "s.npz"
    res = CliRunner().invoke(app, ["import", str(f), "--format", "cso", "--json",
                                   "--export-surface", str(npz)])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    for k in ("simk", "apex_radius_mm", "asphericity_Q", "indices", "classification",
              "fit_rms_um", "rings_detected", "seconds"):
        assert k in out
    assert set(out["simk"]) == {"k1_D", "k1_axis_deg", "k2_D", "k2_axis_deg", "cyl_D"}
    assert set(out["indices"]) == {"central_k_D", "i_s_D", "srax_deg", "kisa_pct"}
    assert out["classification"] == "normal"
    d = np.load(npz)
    assert d["z_mm"].shape == (d["y_mm"].size, d["x_mm"].size)
    assert np.isnan(d["z_mm"][0, 0])  # outside the measured zone
    j = np.argmin(np.abs(d["y_mm"] - 1.0))
    i = np.argmin(np.abs(d["x_mm"] - 0.5))
    assert d["z_mm"][j, i] == pytest.approx(
        biconic_sag(d["x_mm"][i], d["y_mm"][j], 7.7, 7.9, 100.0), abs=2e-6)
