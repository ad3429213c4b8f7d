"""The generated benchmark report: ``vrr bench all [--quick]`` (issue 10).

One command runs, for every stage, a sweep of that stage's quality knob (median wall time of
several runs, error against a named independent reference), the stage's peer side by side in
the same run (optiland for the trace kernel, ``scipy.signal.fftconvolve`` for the
convolution, arc-step for the corneal reconstruction) and the "skip what a scene does not
need" rules with and without the skip; then it writes ``docs/benchmarks.md`` and one PNG per
stage in ``docs/img/bench/`` from exactly those measurements.

Modules: :mod:`.budget` (the tiny / quick / full sizes), :mod:`.stages` (one runner per stage),
:mod:`.skips` (the skip rules), :mod:`.peers` (locating and running optiland), :mod:`.report`
(orchestration, machine facts, markdown and plots). Every heavy import sits inside a function.
"""

from __future__ import annotations

__all__ = ["run_report"]


def run_report(*args, **kwargs):
    """Run the benchmark report; see :func:`vrr_clinic.benchreport.report.run_report`."""
    from .report import run_report as _run

    return _run(*args, **kwargs)
