"""numba's inliner without its quadratic copies, for the kernel's compile.

numba inlines a function marked inline="always" by compiling the callee's IR afresh and deep-copying it, block by
block, twice (`numba.core.inline_closurecall.InlineWorker.inline_ir`). Each block's copy also copies the callee's
whole scope (every variable of the function: `ir.Var.__deepcopy__` copies its scope), so a copy costs blocks x
variables; for the kernel's nested helpers (`_hjb_into` holds `_features_into`, which holds `_monomials`) that was
2.8 of the 10.7 s a cold compile of uav3 took here (docs/BENCHMARKS.md). Known upstream: numba issue #8989 and
numba-cuda pull request #689 (the copies), numba #9245 (the Var's location, fixed).

`fast_inlining()` makes those copies share the scope instead: while `inline_function` runs, the deepcopy that
module calls starts from a memo holding the block's scope. It is safe there because `inline_function` copies an IR
it has just built for this one call site and then drops it (the copies' scope is renamed and discarded with it);
the typed pass that inlines overloads from a cached IR (`InlineOverloads`, calling `inline_ir` directly) keeps
numba's copies. The compiled code is the same (tests/test_inlining.py). When numba's internals are not what this
expects, it does nothing.
"""

from __future__ import annotations

import contextlib
import copy
import threading

__all__ = ["fast_inlining", "available"]

try:   # numba's internals, as of 0.59-0.68
    from numba.core import inline_closurecall as _icc
    from numba.core import ir as _ir

    _ORIGINAL = _icc.InlineWorker.inline_function
    _OK = getattr(_icc, "copy", None) is copy
except (ImportError, AttributeError):   # pragma: no cover - another numba
    _OK = False

_LOCK = threading.Lock()


class _SharedScopeCopy:
    """The `copy` module as inline_closurecall sees it in `fast_inlining`: a block's deepcopy keeps its scope."""

    copy = staticmethod(copy.copy)

    @staticmethod
    def deepcopy(obj, memo=None):
        """copy.deepcopy, sharing an `ir.Block`'s scope (and so every copied variable's) with the original."""
        memo = {} if memo is None else memo
        if isinstance(obj, _ir.Block):
            memo[id(obj.scope)] = obj.scope
        return copy.deepcopy(obj, memo)


def _inline_function(self, *args, **kwargs):
    """InlineWorker.inline_function with the block copies of `_SharedScopeCopy`."""
    saved = _icc.copy
    _icc.copy = _SharedScopeCopy
    try:
        return _ORIGINAL(self, *args, **kwargs)
    finally:
        _icc.copy = saved


def available() -> bool:
    """Whether this numba has the internals `fast_inlining` patches (else it does nothing)."""
    return _OK


@contextlib.contextmanager
def fast_inlining():
    """Compile with the shared-scope copies (see the module docstring); numba's own inliner again on exit.

    numba compiles under one global lock, so a compile in another thread meanwhile would wait; the patch is
    taken and restored under a lock of ours all the same.
    """
    if not _OK:
        yield
        return
    with _LOCK:
        _icc.InlineWorker.inline_function = _inline_function
        try:
            yield
        finally:
            _icc.InlineWorker.inline_function = _ORIGINAL
