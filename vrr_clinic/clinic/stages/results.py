"""The result records every stage runner returns or the pipeline records: ``ok`` (a dict
with ``"status": "ok"``), ``failed`` with the error's one line, ``unavailable`` with the
reason; and the wavelength the monochromatic parts use."""

from __future__ import annotations

import math

from ...errors import UserError

__all__ = ["WAVELENGTH_NM", "unavailable", "error_text", "failed", "is_ok", "finite_or_none"]

#: the wavelength (nm) of the monochromatic parts: paraxial eye, geometric PSFs and search
WAVELENGTH_NM = 555.0


def unavailable(reason: str) -> dict:
    """Result ``{"status": "unavailable", "reason": ...}`` for a part that does not apply to
    the record, with the reason's whitespace collapsed to single spaces."""
    return {"status": "unavailable", "reason": " ".join(str(reason).split())}


def error_text(exc: BaseException) -> str:
    """One line for a failure: a UserError's message as it is, any other exception (a bug)
    prefixed with its type; at most 500 characters."""
    msg = " ".join(str(exc).split())
    if not isinstance(exc, UserError):
        msg = f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
    return msg[:500] or type(exc).__name__


def failed(exc: BaseException) -> dict:
    """Result ``{"status": "failed", "error": ...}`` of a stage (or a part of one) that
    raised ``exc``."""
    return {"status": "failed", "error": error_text(exc)}


def is_ok(res: dict | None) -> bool:
    """Whether ``res`` is a stage result (or part of one) with ``"status": "ok"``."""
    return isinstance(res, dict) and res.get("status") == "ok"


def finite_or_none(v):
    """``v`` as a finite float, or None when it is not a number or not finite."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None
