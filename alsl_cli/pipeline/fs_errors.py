"""File-system errors as the one line a user reads, and the one guarded read of a small file.

What could not be written and why, in words (`reason`, `describe`); a file from a folder others may write to,
looked at before it is read (`read_regular`).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

__all__ = ["NAME_MAX", "reason", "describe", "Unreadable", "read_regular"]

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


class Unreadable(ValueError):
    """A file `read_regular` refuses unread: not a regular file, or past its size limit."""


def read_regular(path: str | Path, limit: int) -> bytes:
    """The bytes of the regular file ``path`` of at most ``limit`` bytes, looked at before it is read.

    A pipe or a device could block the read or never end it, a large file fill the memory: both are refused
    unread; a file that grows past ``limit`` while it is read is refused too.

    Raises
    ------
    Unreadable
        Saying which (not a regular file; its size against ``limit``), without the path: callers name it.
    OSError
        If it cannot be opened or read (missing included).
    """
    info = os.stat(path)
    if not stat.S_ISREG(info.st_mode):
        raise Unreadable("not a regular file (a pipe, device, socket or folder)")
    if info.st_size > limit:
        raise Unreadable(f"{info.st_size} bytes, over the limit of {limit} bytes")
    with open(path, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise Unreadable(f"over the limit of {limit} bytes (it grew while read)")
    return data
