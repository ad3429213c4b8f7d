"""Placeholder-free registration point for cross-stage benchmark commands (``vrr bench all``).

Stage-specific benchmarks register themselves from their stage's ``commands.py``.
"""

from __future__ import annotations

import typer


def register(app: typer.Typer, bench: typer.Typer) -> None:
    """Nothing cross-stage yet; ``vrr bench all`` arrives with the benchmark report."""
    return None
