"""Peers that live outside the product environment: optiland (the trace-kernel peer).

optiland is installed only for benchmarking, in its own virtual environment
(``benchmarks/peer_optiland.md``); it is never imported here. The side-by-side run is
``benchmarks/optics_trace_vs_optiland.py`` (alternating rounds of vrr-clinic in this process
and ``benchmarks/peer_optiland.py`` under the optiland interpreter), called as a function.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

#: where the repository's benchmark scripts are (an editable install / a source checkout)
REPO = Path(__file__).resolve().parents[2]
BENCH_DIR = REPO / "benchmarks"
DEFAULT_OPTILAND_PYTHON = "/work/bench-venv/bin/python"
INSTALL_HINT = ("python3 -m venv /work/bench-venv && /work/bench-venv/bin/pip install "
                "optiland==0.6.3, then pass --optiland-python /work/bench-venv/bin/python "
                "or set VRR_OPTILAND_PYTHON (see benchmarks/peer_optiland.md)")


def optiland_python(explicit: str | None = None) -> str | None:
    """The interpreter to run optiland with: ``explicit``, else ``$VRR_OPTILAND_PYTHON``,
    else the default benchmark venv if it exists; None when there is none."""
    for cand in (explicit, os.environ.get("VRR_OPTILAND_PYTHON"), DEFAULT_OPTILAND_PYTHON):
        if cand:
            if explicit and cand == explicit:
                return cand
            if Path(cand).exists():
                return cand
    return None


def probe_optiland(python: str | None) -> tuple[bool, str]:
    """(available, version or the reason it is not): imports optiland under ``python``."""
    if python is None:
        return False, "peer not installed (" + INSTALL_HINT + ")"
    if not (BENCH_DIR / "peer_optiland.py").exists():
        return False, "peer script benchmarks/peer_optiland.py not found (run from a checkout)"
    try:
        r = subprocess.run([python, "-c", "import importlib.metadata as m; "
                            "print(m.version('optiland'))"], capture_output=True, text=True,
                           timeout=120, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"peer not installed ({python}: {exc}; {INSTALL_HINT})"
    if r.returncode != 0:
        return False, f"peer not installed (no optiland under {python}; {INSTALL_HINT})"
    return True, r.stdout.strip().splitlines()[-1]


def _bench_module(name: str):
    if str(BENCH_DIR) not in sys.path:
        sys.path.insert(0, str(BENCH_DIR))
    import importlib

    return importlib.import_module(name)


def optiland_trace_side_by_side(python: str, rays: int, rounds: int, repeat: int) -> dict:
    """Run ``benchmarks/optics_trace_vs_optiland.py`` (Escudero-Sanz eye, 4 mm pupil, the same
    Fibonacci rays on both sides, alternating rounds) and return its JSON result."""
    mod = _bench_module("optics_trace_vs_optiland")
    out, err = io.StringIO(), io.StringIO()
    argv = ["--rays", str(rays), "--rounds", str(rounds), "--repeat", str(repeat),
            "--peer-python", python, "--json"]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            mod.main(argv)
    except SystemExit as exc:  # run_peer exits on a peer failure
        raise RuntimeError(f"optiland peer failed: {exc}") from None
    return json.loads(out.getvalue().strip().splitlines()[-1])
