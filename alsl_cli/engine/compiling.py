"""How the kernel is compiled: numba's inliner without its quadratic copies, and LLVM at -O1.

`kernel_compile()` is the context the engine compiles the kernel in (its first call, `NumbaEngine._call`). Both
changes save compile time and change no number (measured in docs/BENCHMARKS.md, reasons in docs/MODEL.md).

The inliner. numba inlines a function marked inline="always" by compiling the callee's IR afresh and
deep-copying it, block by block, twice (`numba.core.inline_closurecall.InlineWorker.inline_ir`). Each block's copy
also copies the callee's whole scope (every variable of the function: `ir.Var.__deepcopy__` copies its scope), so
a copy costs blocks x variables; for the kernel's nested helpers that was 2.8 of the 10.7 s a cold compile of uav3
took here. Known upstream: numba issue #8989 and numba-cuda pull request #689 (the copies), numba #9245 (the Var's
location, fixed). In the context the copies share the scope instead: while `inline_function` runs, the deepcopy
that module calls starts from a memo holding the block's scope. It is safe there because `inline_function` copies
an IR it has just built for this one call site and then drops it; the typed pass that inlines overloads from a
cached IR (`InlineOverloads`, calling `inline_ir` directly) keeps numba's copies.

LLVM's optimisation level. numba reads `numba.config.OPT` whenever it builds an LLVM pass manager; in the context
it is 1 instead of numba's default 3 (unless $NUMBA_OPT is set: then the user's level): the kernel compiles about
1 s (12 %) faster and steps 3-10 % slower, which is the better trade for a loop of 20 ms that runs once per
process after a compile of seconds. IEEE arithmetic is kept at every level (no fast-math), so the numbers are the
same. `OPT_LEVEL` names the level, so that a kernel's cached copy is kept apart per level (`variants`).

When numba's internals are not what this expects, the context changes nothing.

numba's cache is optional (`guard_numba_cache`, installed once per process by `userplant` before anything of
alsl's compiles): a cache folder that cannot be written (a full disk, a read-only folder) or whose files cannot
be read back (a truncated index) is compiled without, with one warning line naming it, and a folder others can
write to (`unsafe`: numba's cache files are pickles, code that runs when loaded) is never read or written.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import stat
import sys
import threading

__all__ = ["kernel_compile", "available", "OPT_LEVEL", "warn", "unsafe", "guard_numba_cache"]


@functools.cache
def _numba():
    """numba's modules this changes (config, inline_closurecall, ir) and the original inliner, or None.

    Imported at the first compile, not with alsl: a command that never compiles (check-config, report, inspect)
    starts without numba's 0.25 s of imports.
    """
    try:   # numba's internals, as of 0.59-0.68
        from numba.core import config, inline_closurecall, ir
    except ImportError:   # pragma: no cover - another numba
        return None
    original = getattr(inline_closurecall.InlineWorker, "inline_function", None)
    if original is None or getattr(inline_closurecall, "copy", None) is not copy or not hasattr(
            config, "_process_opt_level"):
        return None   # pragma: no cover - another numba
    return config, inline_closurecall, ir, original


# the LLVM level the kernel compiles at: $NUMBA_OPT when the user set it, else 1
OPT_LEVEL = os.environ.get("NUMBA_OPT") or "1"
_LOCK = threading.Lock()


class _SharedScopeCopy:
    """The `copy` module as inline_closurecall sees it in `kernel_compile`: a block's deepcopy keeps its scope."""

    copy = staticmethod(copy.copy)

    @staticmethod
    def deepcopy(obj, memo=None):
        """copy.deepcopy, sharing an `ir.Block`'s scope (and so every copied variable's) with the original."""
        memo = {} if memo is None else memo
        if isinstance(obj, _numba()[2].Block):
            memo[id(obj.scope)] = obj.scope
        return copy.deepcopy(obj, memo)


def _inline_function(self, *args, **kwargs):
    """InlineWorker.inline_function with the block copies of `_SharedScopeCopy`."""
    _, icc, _, original = _numba()
    saved = icc.copy
    icc.copy = _SharedScopeCopy
    try:
        return original(self, *args, **kwargs)
    finally:
        icc.copy = saved


def available() -> bool:
    """Whether this numba has the internals `kernel_compile` changes (else it changes nothing)."""
    return _numba() is not None


@contextlib.contextmanager
def kernel_compile():
    """Compile with the shared-scope copies and at LLVM level OPT_LEVEL; numba's own inliner and level on exit.

    Taken and restored under a lock, so two threads of ours do not interleave; numba itself compiles under one
    global lock.
    """
    found = _numba()
    if found is None:
        yield
        return
    config, icc, _, original = found
    with _LOCK:
        opt = config.OPT
        icc.InlineWorker.inline_function = _inline_function
        config.OPT = config._process_opt_level(OPT_LEVEL)
        try:
            yield
        finally:
            icc.InlineWorker.inline_function = original
            config.OPT = opt


_WARNED: set = set()


def warn(text: str, key: str | None = None) -> None:
    """``alsl: warning: <text>`` on stderr, one line, once per process for each `key` (default: the text)."""
    key = text if key is None else key
    if key in _WARNED:
        return
    _WARNED.add(key)
    print(f"alsl: warning: {' '.join(text.split())}", file=sys.stderr)


def unsafe(folder: str) -> str | None:
    """Why the existing `folder` must not hold code alsl runs (others can write to it), or None when it may.

    A folder is safe when this user (or root) owns it and neither others nor its group can write to it (a group
    may when it is this user's private group, as umask 002 makes folders): then only this user can put or
    replace the files alsl imports or numba unpickles from it.

    Parameters
    ----------
    folder : str

    Returns
    -------
    str or None
        A clause, e.g. "others can write to it (drwxrwxrwx)".

    Raises
    ------
    OSError
        If `folder` cannot be examined.
    """
    st = os.stat(folder)
    if st.st_uid not in (os.geteuid(), 0):
        return f"it is owned by another user (uid {st.st_uid}, this one is {os.geteuid()})"
    if st.st_mode & stat.S_IWOTH or (st.st_mode & stat.S_IWGRP and not _private_group(st.st_gid)):
        return f"others can write to it ({stat.filemode(st.st_mode)})"
    return None


@functools.cache
def _private_group(gid: int) -> bool:
    """Whether group `gid` is this user's own (a user private group, umask 002): no other user is in it."""
    import grp
    import pwd

    uid = os.geteuid()
    try:
        me = pwd.getpwuid(uid).pw_name
        members = set(grp.getgrgid(gid).gr_mem) - {me}
    except KeyError:   # a group or user without a name: not known to be private
        return False
    return not members and all(p.pw_uid == uid for p in pwd.getpwall() if p.pw_gid == gid)


@functools.cache
def _refused(path: str) -> bool:
    """Whether numba's cache folder `path` (or its parent) is one others can write to; warns once if so."""
    for folder in (path, os.path.dirname(path)):
        try:
            why = unsafe(folder)
        except OSError:   # not there yet: numba creates it (with this user's umask)
            continue
        if why is not None:
            warn(f"numba's cache folder {folder} is refused, {why}: compiling without it", key=f"unsafe {folder}")
            return True
    return False


def guard_numba_cache() -> None:
    """Make numba's on-disk cache optional: its errors degrade to compiling without it (idempotent).

    `Cache.save_overload`: an OSError (no space left, a read-only folder) is one warning line naming the folder
    and then nothing; `Cache.load_overload`: an index that cannot be read back (truncated, foreign) is a warning,
    removed, and a fresh compile (which saves a good one). Neither is read nor written in a folder `unsafe` refuses. numba raises such errors into the
    compile that saves (the first call of a function), which would otherwise stop a run although the cache only
    saves time.
    """
    from numba.core import caching

    cache = caching.Cache
    if getattr(cache.save_overload, "_alsl_guard", False):
        return
    save, load = cache.save_overload, cache.load_overload

    def save_overload(self, sig, data):
        if _refused(self._cache_path):
            return
        try:
            save(self, sig, data)
        except OSError as err:
            warn(f"numba's cache folder {self._cache_path} cannot be written "
                 f"({err.strerror or type(err).__name__}): compiling without it", key="numba save")
            self.disable()

    def load_overload(self, sig, target_context):
        if _refused(self._cache_path):
            return None
        try:
            return load(self, sig, target_context)
        except Exception as err:   # noqa: BLE001 - a truncated or foreign index or data file: compile afresh
            # removed, so that this process saves a good one in its place and the next loads it
            with contextlib.suppress(OSError):
                os.unlink(self._cache_file._index_path)
            warn(f"numba's cache in {self._cache_path} cannot be read back ({type(err).__name__}: {err}): removed, "
                 "compiling afresh", key=f"numba load {self._cache_path}")
            return None

    save_overload._alsl_guard = True
    cache.save_overload, cache.load_overload = save_overload, load_overload
