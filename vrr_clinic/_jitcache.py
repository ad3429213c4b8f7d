"""Keep numba's on-disk cache consistent across modules.

numba caches each ``@njit(cache=True)`` function under its module's ``__pycache__`` and
checks only that module's source stamp. A kernel that calls (or inlines) a function from
another module, as the render and PSF kernels do with ``optics/kernel.py``, keeps its old
machine code when only the other module changes, e.g. after an upgrade or an edit. This
guard fingerprints the source of every module that defines numba functions and, when the
fingerprint differs from the one recorded beside the cache, deletes the package's numba
cache files once, so every kernel is rebuilt against the current sources.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
MARKER = PACKAGE / "__pycache__" / "numba-sources.sha256"


def fingerprint(root: Path = PACKAGE) -> str:
    """SHA-256 over the paths and contents of the package's numba modules."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        data = p.read_bytes()
        if b"njit" in data or b"numba" in data:
            h.update(str(p.relative_to(root)).encode())
            h.update(data)
    return h.hexdigest()


def ensure_fresh(root: Path = PACKAGE, marker: Path = MARKER) -> bool:
    """Delete stale numba cache files under ``root`` if the sources changed since the cache
    was written; returns True when it purged. Never raises (a read-only install simply
    keeps numba's own behaviour)."""
    try:
        fp = fingerprint(root)
        if marker.is_file() and marker.read_text().strip() == fp:
            return False
        for pattern in ("*.nbi", "*.nbc"):
            for f in root.rglob(f"__pycache__/{pattern}"):
                f.unlink(missing_ok=True)
        marker.parent.mkdir(exist_ok=True)
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(fp + "\n")
        tmp.replace(marker)
        return True
    except OSError:
        return False
