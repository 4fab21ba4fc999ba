"""engine/compiling.py: the kernel's compile context (shared-scope inlining, LLVM -O1) compiles the same code, and
only where asked."""

import sys

import numpy as np
from numba import njit
from numba.core import config, inline_closurecall

from alsl_cli.engine import compiling


def _nested():
    """Fresh dispatchers (nothing compiled yet) of a caller with two levels of inline="always" helpers."""

    @njit(inline="always")
    def leaf(v, e):
        r = 1.0
        for _ in range(e):
            r *= v
        return r

    @njit(inline="always")
    def middle(z, exps, out):
        for k in range(exps.shape[0]):
            val = 1.0
            for i in range(z.shape[0]):
                if exps[k, i] > 0:
                    val *= leaf(z[i], exps[k, i])
            out[k] = val

    @njit
    def caller(z, exps, out, reps):
        s = 0.0
        for r in range(reps):
            middle(z, exps, out)
            for k in range(out.shape[0]):
                s += out[k] * (r + 1)
            if s > 1e300:
                break
        middle(z, exps, out)
        return s

    return caller


def test_this_numba_has_what_the_patch_expects():
    # without it the kernel compiles with numba's own inliner and level, about 3 s slower (docs/BENCHMARKS.md)
    assert compiling.available()


def test_the_patch_compiles_the_same_function_and_is_undone(monkeypatch):
    rng = np.random.default_rng(3)
    z = rng.normal(size=3)
    exps = rng.integers(0, 4, size=(7, 3))
    copies = []
    deepcopy = compiling._SharedScopeCopy.deepcopy

    def counted(obj, memo=None):
        copies.append(type(obj).__name__)
        return deepcopy(obj, memo)

    monkeypatch.setattr(compiling._SharedScopeCopy, "deepcopy", staticmethod(counted))
    own = inline_closurecall.InlineWorker.inline_function
    fast = _nested()
    level = config.OPT
    with compiling.kernel_compile():
        assert inline_closurecall.InlineWorker.inline_function is not own
        assert int(config.OPT) == int(compiling.OPT_LEVEL)   # 1, unless $NUMBA_OPT says otherwise
        out_fast = np.zeros(7)
        s_fast = fast(z, exps, out_fast, 5)
    assert inline_closurecall.InlineWorker.inline_function is own and config.OPT is level
    assert inline_closurecall.copy.deepcopy is not counted      # the module's copy is numba's again
    assert copies and set(copies) == {"Block"}                  # the inliner's block copies went through it
    n_copies = len(copies)
    plain = _nested()
    out_plain = np.zeros(7)
    s_plain = plain(z, exps, out_plain, 5)
    assert len(copies) == n_copies                              # outside the context: numba's own copies
    assert s_fast == s_plain
    np.testing.assert_array_equal(out_fast, out_plain)
    # and both are the known answer: the monomials prod z^e (e = 0 factors skipped), summed with weights 1..5
    ref = np.prod(np.where(exps > 0, z[None, :] ** exps, 1.0), axis=1)
    np.testing.assert_allclose(out_fast, ref, rtol=1e-14)
    np.testing.assert_allclose(s_fast, 15.0 * ref.sum(), rtol=1e-12)


def test_an_error_inside_the_context_restores_numba():
    own, level = inline_closurecall.InlineWorker.inline_function, int(config.OPT)
    try:
        with compiling.kernel_compile():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert inline_closurecall.InlineWorker.inline_function is own and int(config.OPT) == level


def test_a_kernel_copy_is_kept_apart_per_llvm_level(monkeypatch, tmp_path):
    # numba's cache index does not record the level: a copy compiled at -O1 must not serve a run asking for -O3
    from alsl_cli.engine import userplant, variants

    monkeypatch.delenv(variants.KERNEL_ENV, raising=False)
    monkeypatch.setenv(userplant.CACHE_ENV, str(tmp_path))
    monkeypatch.setattr(userplant, "_LOADED", {})
    sw = {name: name == "PLANT_UAV" for name in variants.SWITCHES}
    before = set(sys.modules)
    try:
        monkeypatch.setattr(compiling, "OPT_LEVEL", "1")
        one = variants.kernel_for(sw)
        monkeypatch.setattr(compiling, "OPT_LEVEL", "3")
        three = variants.kernel_for(sw)
        assert one.__name__ != three.__name__ and len(list(tmp_path.glob("alsl_kernel_*.py"))) == 2
    finally:   # the copies are not a run's: tests/test_variants.py looks for the one its run loads
        for name in set(sys.modules) - before:
            sys.modules.pop(name, None)
