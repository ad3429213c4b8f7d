"""Sphero-cylindrical corrections (spectacles, contact lenses) and power vectors.

Clinical notation ``S C x A``: sphere S (D), cylinder C (D), axis A (degrees, TABO:
counterclockwise from the examiner's right, 0–180). Power vectors (Thibos):
M = S + C/2, J0 = −(C/2) cos 2A, J45 = −(C/2) sin 2A. The power matrix in the lens plane is
[[M + J0, J45], [J45, M − J0]] (D).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .surfaces import IdealLens
from .system import Interface

__all__ = ["SpheroCyl", "Correction", "parse_correction", "correction_from_text",
           "vertex_transfer_D"]


@dataclass(frozen=True)
class SpheroCyl:
    """A sphero-cylinder S / C × axis (D, D, degrees)."""

    sphere_D: float
    cylinder_D: float = 0.0
    axis_deg: float = 0.0

    def __post_init__(self) -> None:
        for v, what in ((self.sphere_D, "sphere"), (self.cylinder_D, "cylinder"),
                        (self.axis_deg, "axis")):
            if not math.isfinite(v):
                raise ValueError(f"{what} must be finite")

    # -- power vectors --------------------------------------------------------------------
    @property
    def M_D(self) -> float:  # noqa: N802
        """Spherical equivalent M = sphere + cylinder / 2 (D)."""
        return self.sphere_D + self.cylinder_D / 2.0

    @property
    def J0_D(self) -> float:  # noqa: N802
        """Power-vector J0 = -(cylinder / 2) cos(2 axis) (D)."""
        return -(self.cylinder_D / 2.0) * math.cos(2 * math.radians(self.axis_deg))

    @property
    def J45_D(self) -> float:  # noqa: N802
        """Power-vector J45 = -(cylinder / 2) sin(2 axis) (D)."""
        return -(self.cylinder_D / 2.0) * math.sin(2 * math.radians(self.axis_deg))

    def power_vector(self) -> tuple[float, float, float]:
        """(M, J0, J45) power vector (D)."""
        return self.M_D, self.J0_D, self.J45_D

    @classmethod
    def from_power_vector(cls, m_d: float, j0_d: float, j45_d: float,
                          minus_cyl: bool = True) -> SpheroCyl:
        """Inverse of :meth:`power_vector` (minus-cylinder form by default)."""
        c = -2.0 * math.hypot(j0_d, j45_d)
        axis = 0.0 if c == 0 else math.degrees(0.5 * math.atan2(j45_d, j0_d))
        # J0 = -(C/2) cos 2A with C < 0 => cos 2A has the sign of J0
        axis = axis % 180.0
        rx = cls(m_d - c / 2.0, c, axis)
        return rx if minus_cyl else rx.transposed()

    def transposed(self) -> SpheroCyl:
        """The same lens in the other cylinder notation (S+C, −C, axis ± 90)."""
        return SpheroCyl(self.sphere_D + self.cylinder_D, -self.cylinder_D,
                         (self.axis_deg + 90.0) % 180.0)

    def minus_cyl(self) -> SpheroCyl:
        """The same prescription in minus-cylinder form (transposed if the cylinder is > 0)."""
        return self if self.cylinder_D <= 0 else self.transposed()

    def plus_cyl(self) -> SpheroCyl:
        """The same prescription in plus-cylinder form (transposed if the cylinder is < 0)."""
        return self if self.cylinder_D >= 0 else self.transposed()

    def power_matrix_D(self) -> np.ndarray:
        """2 x 2 dioptric power matrix [[M + J0, J45], [J45, M - J0]] (D)."""
        m, j0, j45 = self.power_vector()
        return np.array([[m + j0, j45], [j45, m - j0]])

    def rounded(self, step_D: float = 0.25) -> SpheroCyl:
        """Rounded to the nearest ``step_D`` (sphere and cylinder) and whole degree, in
        minus-cylinder form; axis 180 is written as 180, never 0, when cylinder ≠ 0."""
        rx = self.minus_cyl()
        s = round(rx.sphere_D / step_D) * step_D
        c = round(rx.cylinder_D / step_D) * step_D
        a = round(rx.axis_deg) % 180
        if c != 0 and a == 0:
            a = 180
        return SpheroCyl(s + 0.0, c + 0.0, float(a) if c != 0 else 0.0)

    def __str__(self) -> str:
        return f"{self.sphere_D:+.2f} {self.cylinder_D:+.2f} x {self.axis_deg:.0f}"

    def as_dict(self) -> dict[str, float]:
        """Sphere, cylinder (D), axis (deg) and the power vector M, J0, J45 (D) as a dict."""
        return {"sphere_D": self.sphere_D, "cylinder_D": self.cylinder_D,
                "axis_deg": self.axis_deg, "M_D": self.M_D, "J0_D": self.J0_D,
                "J45_D": self.J45_D}


_NUM = r"[+-]?\s*(?:\d+(?:\.\d*)?|\.\d+)"
_RX = re.compile(
    rf"^\s*(?P<s>{_NUM}|pl(?:ano)?|sph)\s*(?:d\s*s?|ds|sph)?\s*"
    rf"(?:(?:\s*/\s*|\s+|(?=[+-]))(?P<c>{_NUM})\s*(?:d\s*c?|dc|cyl)?\s*"
    rf"(?:[xX×@]\s*(?P<a>\d+(?:\.\d*)?))?)?\s*$",
    re.IGNORECASE,
)


def parse_correction(text: str) -> SpheroCyl:
    """Parse a prescription as clinicians write it.

    Accepted: ``"-2.00 -0.75 x 180"``, ``"-2.00/-0.75x180"``, ``"+1.00 DS"``, ``"plano"``,
    ``"pl -1 x 90"``, ``"+1.00 0 x 0"`` and ``"+1.00 0"`` (no cylinder), plus or minus
    cylinder (``"+1.00 +0.50 x 90"``), "DS"/"DC" unit words, × or @ for the axis. A
    non-zero cylinder needs an axis (0–180). Raises ValueError with a one-line message on
    anything else.
    """
    m = _RX.match(text or "")
    if not m:
        raise ValueError(f"cannot read correction {text!r}; write it as 'S C x AXIS', "
                         "e.g. '-2.00 -0.75 x 180', '+1.00 DS' or 'plano'")
    s_txt = m.group("s").replace(" ", "").lower()
    s = 0.0 if s_txt.startswith(("pl", "sph")) else float(s_txt)
    c = float(m.group("c").replace(" ", "")) if m.group("c") else 0.0
    if m.group("c") and m.group("a") is None and c != 0:
        raise ValueError(f"correction {text!r} has a cylinder but no axis")
    a = float(m.group("a")) if m.group("a") else 0.0
    if not 0.0 <= a <= 180.0:
        raise ValueError(f"axis must be between 0 and 180 degrees, got {a:g}")
    if max(abs(s), abs(c)) > 40.0:
        raise ValueError(f"correction {text!r} is beyond ±40 D")
    if c == 0:
        a = 0.0
    return SpheroCyl(s + 0.0, c + 0.0, a)


def vertex_transfer_D(power_D: float, distance_mm: float) -> float:
    """Effective power of a lens F moved toward the eye by d: F / (1 − d F) (d in mm)."""
    return power_D / (1.0 - distance_mm / 1000.0 * power_D)


@dataclass(frozen=True)
class Correction:
    """A correcting lens at ``vertex_mm`` in front of the corneal vertex.

    ``kind`` is ``spectacle`` (default vertex 12 mm) or ``contact`` (vertex 0: the lens sits
    on the cornea; modelled as an ideal thin lens at the corneal vertex plane).
    """

    rx: SpheroCyl
    vertex_mm: float = 12.0
    kind: str = "spectacle"

    def __post_init__(self) -> None:
        if self.kind not in ("spectacle", "contact"):
            raise ValueError("correction kind must be 'spectacle' or 'contact'")
        if not (self.vertex_mm >= 0 and math.isfinite(self.vertex_mm)):
            raise ValueError("vertex distance must be >= 0 mm")

    def interface(self) -> Interface:
        """The correction as an ideal thin-lens :class:`Interface` with this prescription's
        power matrix."""
        p = self.rx.power_matrix_D()
        return Interface(IdealLens(p[0, 0], p[0, 1], p[1, 1]), name=f"{self.kind} lens")


def correction_from_text(text: str | None, vertex_mm: float = 12.0,
                         kind: str = "spectacle") -> Correction | None:
    """The lens a user wrote (a command's ``--rx``, a ``correction=`` argument), or None when
    none was given; a prescription that cannot be read raises
    :class:`~vrr_clinic.errors.UserError` with :func:`parse_correction`'s one-line message."""
    if not text:
        return None
    from ..errors import UserError

    try:
        return Correction(parse_correction(text), vertex_mm, kind)
    except ValueError as exc:
        raise UserError(str(exc)) from None
