"""Sphero-cylinders, power vectors, notation, parsing."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vrr_clinic.optics.correction import SpheroCyl, parse_correction, vertex_transfer_D


def test_power_vector_textbook_example():
    # −2.00 −1.00 × 90: M = −2.5, J0 = −(−0.5) cos 180° = −0.5, J45 = 0
    rx = SpheroCyl(-2.0, -1.0, 90.0)
    assert rx.power_vector() == pytest.approx((-2.5, -0.5, 0.0), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(-20, 20), st.floats(-8, 8), st.floats(0, 180))
def test_power_vector_roundtrip_and_transposition(s, c, a):
    rx = SpheroCyl(s, c, a)
    back = SpheroCyl.from_power_vector(*rx.power_vector())
    assert back.cylinder_D <= 0
    assert back.power_vector() == pytest.approx(rx.power_vector(), abs=1e-9)
    tr = rx.transposed()
    assert tr.power_vector() == pytest.approx(rx.power_vector(), abs=1e-9)
    p1, p2 = rx.power_matrix_D(), tr.power_matrix_D()
    assert (abs(p1 - p2) < 1e-9).all()


def test_parse_and_round():
    assert parse_correction("-2.00 -0.75 x 180") == SpheroCyl(-2.0, -0.75, 180.0)
    assert parse_correction("+1.5") == SpheroCyl(1.5, 0.0, 0.0)
    assert parse_correction("plano -1 x 90") == SpheroCyl(0.0, -1.0, 90.0)
    for bad in ("", "abc", "-1 -1", "-1 -1 x 200", "1 2 3 4"):
        with pytest.raises(ValueError):
            parse_correction(bad)
    r = SpheroCyl(-1.13, 0.6, 10.4).rounded()
    assert (r.sphere_D, r.cylinder_D, r.axis_deg) == (-0.5, -0.5, 100.0)


def test_vertex_transfer():
    # a −10 D spectacle at 12 mm acts as −10/(1+0.12) = −8.93 D at the cornea
    assert vertex_transfer_D(-10.0, 12.0) == pytest.approx(-8.9286, abs=1e-4)
    assert vertex_transfer_D(5.0, 0.0) == 5.0
    assert math.isfinite(vertex_transfer_D(4.0, 12.0))
