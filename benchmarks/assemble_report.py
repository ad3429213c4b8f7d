"""Assemble docs/benchmarks.md from the per-stage fragments in docs/bench/*.md.

Each fragment is written by its stage's benchmark script (or, until ``vrr bench all`` regenerates
everything in one run, by the developer who measured it, with the command that measured it).

    python benchmarks/assemble_report.py
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

ORDER = ["optics-trace", "optics-optiland", "psf-refraction", "topography-rings",
         "topography-analysis", "topography-uncertainty", "vision", "render", "clinic"]

HEADER = """# Benchmarks

Run time against error for every stage. Each section names the command that produced its
figures; the machine is the project's shared 2-core x86_64 box ({cores} cores seen, Python
{py}), often with other jobs running, so the tables quote medians and ratios measured side
by side in the same run rather than absolute best times. Regenerate a section by running its
command; this page is assembled by `python benchmarks/assemble_report.py` from
`docs/bench/*.md`.

"""


def _demote(text: str) -> str:
    """Add one '#' to every markdown heading outside fenced code blocks."""
    out, fenced = [], False
    for ln in text.splitlines():
        if ln.lstrip().startswith("```"):
            fenced = not fenced
        out.append("#" + ln if (ln.startswith("#") and not fenced) else ln)
    return "\n".join(out)


def main() -> None:
    root = Path(__file__).resolve().parent.parent
    frag_dir = root / "docs" / "bench"
    frags = {p.stem: p for p in frag_dir.glob("*.md")}
    names = [n for n in ORDER if n in frags] + sorted(set(frags) - set(ORDER))
    parts = [HEADER.format(cores=os.cpu_count(), py=platform.python_version())]
    for n in names:
        text = frags[n].read_text(encoding="utf-8").strip()
        # images in fragments are referenced relative to docs/bench/ or docs/
        text = text.replace("](../", "](")
        if text.startswith("# "):  # a fragment with its own title: one level down
            text = _demote(text)
        parts.append(text + "\n")
    (root / "docs" / "benchmarks.md").write_text("\n".join(parts), encoding="utf-8")
    print(f"docs/benchmarks.md: {len(names)} sections")


if __name__ == "__main__":
    main()
