"""Regenerate docs/benchmarks.md: every stage's time against error, peers, skip rules.

    python benchmarks/bench_all.py [--quick] [--json] [--optiland-python PATH] [--only a,b]

Same as ``vrr bench all``; the work is in ``vrr_clinic/benchreport/`` and calls the stages'
own benchmark functions plus ``benchmarks/optics_trace_vs_optiland.py`` for the optiland peer.
"""

from __future__ import annotations

import sys

from vrr_clinic.cli import main

if __name__ == "__main__":
    main(["bench", "all", *sys.argv[1:]])
