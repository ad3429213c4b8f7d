"""The user-facing error of every stage.

A :class:`UserError` is bad input (a corrupt image, a wrong unit, a missing file, an
impossible eye) or another expected condition the user can act on. The CLI turns it into one
line on stderr and exit status 2; the clinic pipeline shows it as a failed stage with its
message.
"""

from __future__ import annotations

import os
from pathlib import Path


class UserError(Exception):
    """Bad input from the user; the message is one line, shown without a traceback.

    ``code`` (a short machine-readable word such as ``out_of_range``) and ``field`` (the
    input it concerns, e.g. ``patient.age_years``) describe the error without its free text:
    de-identified outputs show only these, never the message (which may quote a rejected
    value or a path)."""

    def __init__(self, message: str = "", *, code: str | None = None,
                 field: str | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.field = field


def require_folder(path: str | os.PathLike, what: str) -> Path:
    """Return ``path`` as a Path to an existing folder, creating it (and its parents) if
    needed; :class:`UserError` naming ``what`` (e.g. ``"--reports"``) when it is a file or
    cannot be created."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{what} {p} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{what} {p}: cannot create the folder "
                        f"({exc.strerror or type(exc).__name__})") from None
    return p


def require_file(path: str | os.PathLike, what: str = "file") -> Path:
    """Return ``path`` as a Path, raising :class:`UserError` if it is not a readable file."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{what} not found: {p}")
    if not p.is_file():
        raise UserError(f"{what} is not a regular file: {p}")
    return p
