"""Small text formatters the report's tables share: prescriptions, power vectors, intervals
and acuities."""

from __future__ import annotations

from ..pdf import esc

__all__ = ["man_text"]


def man_text(m) -> str:
    """A manifest refraction (sphere, cylinder, axis) as text."""
    from ...optics.correction import SpheroCyl

    return str(SpheroCyl(float(m[0]), float(m[1]), float(m[2])))


def _signed(v: float, spec: str = "+.2f") -> str:
    """``v`` with a sign, never a negative zero."""
    t = f"{v:{spec}}"
    return t.replace("-", "+", 1) if float(t) == 0 else t


def _pv_text(ex: dict | None) -> str:
    if not ex:
        return "-"
    return " / ".join(_signed(ex[k]) for k in ("M_D", "J0_D", "J45_D"))


def _ci_text(ci: dict | None, key: str) -> str:
    v = (ci or {}).get(key)
    return f"[{v[0]:.2f}, {v[1]:.2f}]" if v else "-"


def _acuity_text(a: dict) -> str:
    """'20/40 (logMAR +0.30)', or 'off chart (worse than 20/200)' when no line was read."""
    if a.get("off_chart"):
        return f"off chart ({esc(a['snellen'])})"
    return f"{a['snellen']} (logMAR {a['logmar']:+.2f})"
