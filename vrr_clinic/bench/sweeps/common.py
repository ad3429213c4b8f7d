"""The section and point records every stage runner returns, and the timing helper."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def timed(fn: Callable, repeats: int) -> tuple[float, list[float], object]:
    """(median wall seconds, all runs, last result) of ``repeats`` calls of ``fn``."""
    ts, out = [], None
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts, out


def point(label: str, knob, seconds: float, error: float | None, *, default: bool = False,
          series: str = "vrr-clinic", runs: list[float] | None = None, **extra) -> dict:
    """One measured operating point of a stage."""
    d = {"label": label, "knob": knob, "series": series, "seconds": float(seconds),
         "error": None if error is None else float(error), "default": bool(default)}
    if runs is not None:
        d["runs_s"] = [float(t) for t in runs]
    d.update(extra)
    return d


def no_peer(reason: str) -> dict:
    """A peer entry for a stage without a measured peer."""
    return {"available": False, "name": None, "note": reason}


def section(key: str, title: str, *, knob: str, error_name: str, reference: str,
            points: list[dict], peer: dict, notes: list[str] | None = None,
            warmup_s: float = 0.0, **extra) -> dict:
    """A stage's section of the report."""
    d = {"key": key, "title": title, "knob": knob, "error_name": error_name,
         "reference": reference, "points": points, "peer": peer, "notes": notes or [],
         "warmup_s": float(warmup_s)}
    d.update(extra)
    return d
