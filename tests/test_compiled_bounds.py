"""Every compiled loop ends in bounded time whatever the config's magnitudes (issue 24, item 5): the kernel's
integer powers, which `critic.norm_power` and `barrier.box_p` reach, multiply out small exponents only.

With validation bypassed (the kernel's functions called directly), `critic.norm_power=1e14` and `barrier.box_p=1e14`
looped 1e14 times inside one compiled call, where SIGINT and SIGTERM are not seen (1e8 took 41 s of a run)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np

from alsl_cli.engine import kernel

# In a subprocess, so a loop that never ends fails the test instead of hanging it (a compiled loop holds the GIL).
_HUGE = textwrap.dedent("""
    import time
    from alsl_cli.engine import kernel
    kernel._ipow(1.5, 1), kernel._safe_set(0.5, 0.3, 1, 1.0, 1.0, 1.0, 8.0)   # compile (or load) first
    t0 = time.perf_counter()
    p = kernel._ipow(1.0 + 1e-15, 10 ** 14)
    b, dbx, dby = kernel._safe_set(0.5, 0.3, 1, 1.0, 1.0, 1.0, 1e14)        # barrier.box_p = 1e14
    h = kernel._safe_set_hessian(0.5, 0.3, 1, 1.0, 1.0, 1.0, 1e14)
    print(time.perf_counter() - t0, p, b, dbx, dby, *h)
""")


def test_huge_integer_powers_return_at_once(tmp_path) -> None:
    """_ipow(v, 1e14) and the superellipse safe set and its Hessian at box_p = 1e14 return within a second once
    compiled (before: no end, and the subprocess times out), _ipow with the value of pow."""
    proc = subprocess.run([sys.executable, "-c", _HUGE], capture_output=True, text=True, timeout=240, check=False,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    seconds, p, b, dbx, dby, *h = map(float, proc.stdout.split())
    assert seconds < 1.0
    assert p == (1.0 + 1e-15) ** float(10 ** 14)
    # the values themselves are the config's business: box_p that large is refused by validation (its Hessian
    # is not finite here); what the kernel owes is an end
    assert np.isfinite([b, dbx, dby]).all() and len(h) == 3


def test_small_exponents_keep_their_products() -> None:
    """Up to IPOW_LOOP_MAX (every exponent the configs use) the power is the product v * v * ... as before, bit for
    bit: normal runs keep their numbers."""
    rng = np.random.default_rng(3)
    for v in rng.normal(0.0, 1.5, 20):
        for e in (0, 1, 2, 7, 8, kernel.IPOW_LOOP_MAX):
            product = 1.0
            for _ in range(e):
                product *= float(v)
            assert kernel._ipow(float(v), e) == product
