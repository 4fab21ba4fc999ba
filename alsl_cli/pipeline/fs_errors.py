"""File-system errors as the one line a user reads: what could not be written and why, in words."""

from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["NAME_MAX", "reason", "describe"]

NAME_MAX = 255  # bytes in one file or folder name on Linux file systems (ext4, xfs, btrfs, tmpfs)


def _first_existing(path: Path) -> Path | None:
    """The longest part of ``path`` that exists (None if not even its root does)."""
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return None


def reason(err: OSError, path: str | Path | None = None) -> str:
    """Why ``err`` happened, naming what is in the way.

    A file where a folder should be, a name over NAME_MAX bytes; else the system's words (``Read-only file
    system``, ``No space left on device``, ...). ``path`` is the path the failed operation was about (default:
    the error's own ``filename``).
    """
    why = err.strerror or str(err) or type(err).__name__
    where = path if path is not None else err.filename
    if where is None:
        return why
    where = Path(os.fsdecode(where))
    if err.errno == errno.ENOTDIR:
        found = _first_existing(where)
        if found is not None and not found.is_dir():
            return f"{found} is a file, not a folder"
    if err.errno == errno.ENAMETOOLONG:
        long = [p for p in where.parts if len(os.fsencode(p)) > NAME_MAX]
        if long:
            return f"{why}: the name {long[0][:40]}... is {len(os.fsencode(long[0]))} bytes, over {NAME_MAX}"
    return why


def describe(err: OSError) -> str:
    """``cannot create or write <path>: <reason>`` (the path the error names, if any)."""
    if err.filename is None:
        return f"file system error: {reason(err)}"
    return f"cannot create or write {os.fsdecode(err.filename)}: {reason(err)}"
