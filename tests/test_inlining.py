"""engine/inlining.py: numba's inliner with shared-scope copies compiles the same code, and only where asked."""

import numpy as np
from numba import njit
from numba.core import inline_closurecall

from alsl_cli.engine import inlining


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
    # without it the kernel compiles with numba's own inliner, about 2 s slower (docs/BENCHMARKS.md)
    assert inlining.available()


def test_the_patch_compiles_the_same_function_and_is_undone(monkeypatch):
    rng = np.random.default_rng(3)
    z = rng.normal(size=3)
    exps = rng.integers(0, 4, size=(7, 3))
    copies = []
    deepcopy = inlining._SharedScopeCopy.deepcopy

    def counted(obj, memo=None):
        copies.append(type(obj).__name__)
        return deepcopy(obj, memo)

    monkeypatch.setattr(inlining._SharedScopeCopy, "deepcopy", staticmethod(counted))
    own = inline_closurecall.InlineWorker.inline_function
    fast = _nested()
    with inlining.fast_inlining():
        assert inline_closurecall.InlineWorker.inline_function is not own
        out_fast = np.zeros(7)
        s_fast = fast(z, exps, out_fast, 5)
    assert inline_closurecall.InlineWorker.inline_function is own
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
    own = inline_closurecall.InlineWorker.inline_function
    try:
        with inlining.fast_inlining():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert inline_closurecall.InlineWorker.inline_function is own
