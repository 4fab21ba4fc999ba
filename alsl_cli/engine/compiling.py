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
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import threading

__all__ = ["kernel_compile", "available", "OPT_LEVEL"]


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
