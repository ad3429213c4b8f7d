"""On-disk cache of stage results, keyed by a content hash.

A key is the SHA-256 of a canonical JSON of: the stage name, the stage's code version (a
hash of the source files the stage runs, so editing the code invalidates exactly the stages
that use it), the parameters, and the keys / digests of the inputs. Values are pickled with
the highest protocol and written atomically, so an interrupted run never leaves a corrupt
entry; an unreadable entry is treated as a miss and recomputed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_write import atomic_path

log = logging.getLogger("vrr_clinic.clinic")

__all__ = ["StageCache", "content_key", "code_version", "default_cache_dir"]


def default_cache_dir() -> Path:
    """``$VRR_CACHE_DIR`` or ``.vrr-cache`` in the current directory."""
    return Path(os.environ.get("VRR_CACHE_DIR", ".vrr-cache"))


def _canon(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _canon(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canon(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest(),
                "shape": list(obj.shape), "dtype": str(obj.dtype)}
    if isinstance(obj, (np.floating, float)):
        return repr(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return repr(obj)


def content_key(**parts: Any) -> str:
    """SHA-256 (hex) of a canonical JSON of ``parts``."""
    text = json.dumps(_canon(parts), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _package_files(root: Path):
    """Source and package-data files under ``root`` (not caches)."""
    for f in root.rglob("*"):
        rel = f.relative_to(root).parts
        if "__pycache__" in rel or not f.is_file():
            continue
        if f.suffix in (".py", ".toml", ".dat") or "data" in rel[:-1]:
            yield f


@lru_cache(maxsize=64)
def code_version(*modules: str) -> str:
    """Hash of the source of the given packages/modules plus the package version. A package
    (``vrr_clinic.topography``) hashes every ``.py`` and every package-data file (``data/``
    folders, ``.toml``, ``.dat``: device files change results too) in its folder and its
    sub-packages, each under its path relative to the package, so editing, adding, moving or
    removing a module anywhere in it changes the version."""
    import importlib.util

    from .. import __version__ as ver

    h = hashlib.sha256(str(ver).encode())
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            h.update(f"{name}:missing".encode())
            continue
        origin = Path(spec.origin)
        root = origin.parent
        files = sorted(_package_files(root)) if origin.name == "__init__.py" else [origin]
        for f in files:
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _prepare(root: Path) -> None:
    """Create the cache folder (a UserError when it is a file or cannot be created) and
    remove the temporaries a killed run left in it."""
    from ..atomic_write import sweep_stale
    from ..errors import UserError, require_folder

    require_folder(root, "--cache-dir")
    if not os.access(root, os.W_OK | os.X_OK):
        raise UserError(f"--cache-dir {root} is not writable")
    sweep_stale(root)
    with os.scandir(root) as it:
        for ent in it:
            if ent.is_dir(follow_symlinks=False) and len(ent.name) == 2:
                sweep_stale(ent.path)


#: entry header: a version tag, then the SHA-256 of the pickled payload (damage -> a miss)
_MAGIC = b"VRRCACHE1\n"


class StageCache:
    """Pickle store under ``root/<key[:2]>/<key>.pkl``; ``None`` root disables caching."""

    def __init__(self, root: str | Path | None) -> None:
        self.root = None if root is None else Path(root)
        self.hits = 0
        self.misses = 0
        if self.root is not None:
            _prepare(self.root)

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.pkl"

    def get(self, key: str) -> tuple[bool, Any]:
        """(True, value) for a cached, intact entry; (False, None) on a miss, with caching off,
        or for a damaged entry (logged). Counts hits / misses."""
        if self.root is None:
            self.misses += 1
            return False, None
        p = self._path(key)
        if not p.is_file():
            self.misses += 1
            return False, None
        try:
            raw = p.read_bytes()
            head, digest, payload = raw[:len(_MAGIC)], raw[len(_MAGIC):len(_MAGIC) + 32], \
                raw[len(_MAGIC) + 32:]
            if head != _MAGIC or hashlib.sha256(payload).digest() != digest:
                raise ValueError("checksum mismatch (damaged or old-format entry)")
            value = pickle.loads(payload)
        except Exception as exc:  # noqa: BLE001 - a damaged entry is just a miss
            log.warning("cache entry %s unreadable (%s); recomputing", p.name, exc)
            self.misses += 1
            return False, None
        self.hits += 1
        return True, value

    def put(self, key: str, value: Any) -> None:
        """Store ``value`` (pickled, SHA-256 checksummed) under ``key``, atomically; no-op with
        caching off."""
        if self.root is None:
            return
        p = self._path(key)
        p.parent.mkdir(parents=True, exist_ok=True)
        payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
        with atomic_path(p) as tmp:
            with open(tmp, "wb") as f:
                f.write(_MAGIC + hashlib.sha256(payload).digest() + payload)
