"""The kernel a run compiles (alsl_cli.engine.variants): kernel.py's own step, other branches switched off.

A copy must compute exactly what kernel.py computes for the run it serves (bit for bit: the same source with
branches that the run never takes removed), and it must really leave the other branches out (else it saves no
compile time). The rest of the suite runs kernel.py itself ($ALSL_KERNEL=generic, tests/conftest.py).
"""

from __future__ import annotations

import re
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import online_config

from alsl_cli.engine import kernel, variants
from alsl_cli.model import plants
from alsl_cli.pipeline.stages import online_setup

ARRAYS = ("x", "u", "e_hjb", "barrier", "clearance", "critic_weights", "infeasible")


@pytest.fixture
def copies(tmp_path, monkeypatch):
    """Runs in this test use their own kernel copies, built in a fresh folder."""
    monkeypatch.setenv(variants.KERNEL_ENV, "variant")
    monkeypatch.setenv("ALSL_PLANT_CACHE", str(tmp_path / "plants"))
    return tmp_path / "plants"


def test_the_switches_are_kernel_constants_all_on_in_kernel_py():
    assert variants.SWITCHES and all(getattr(kernel, name) is True for name in variants.SWITCHES)
    assert set(kernel.PLANT_SWITCHES.values()) <= set(variants.SWITCHES)
    # every built-in plant with a kernel code has its switch
    codes = {cls.compiled_code() for cls in vars(plants).values()
             if isinstance(cls, type) and issubclass(cls, plants.Plant) and cls.compiled_code() is not None}
    assert codes and codes <= set(kernel.PLANT_SWITCHES)
    # each switch guards at least one branch (a switch nothing reads would be a promise the copy does not keep)
    src = open(kernel.__file__, encoding="utf-8").read()
    for name in variants.SWITCHES:
        assert re.search(rf"\b(el)?if \(?{name}\b|\b{name} and\b|\bor {name}\b|=not {name}\b", src), name


def test_a_copy_differs_from_kernel_py_in_its_switch_block_only():
    sw = {name: name in ("PLANT_UNICYCLE", "SHIELD") for name in variants.SWITCHES}
    text = variants._text(sw)
    src = open(kernel.__file__, encoding="utf-8").read()
    assert variants._BLOCK.split(text) == variants._BLOCK.split(src)
    block = variants._BLOCK.search(text).group(0)
    assert {name: f"{name} = {sw[name]}" in block.splitlines() for name in sw} == dict.fromkeys(sw, True)


def _run(cfg, kernel_mode, monkeypatch):
    monkeypatch.setenv(variants.KERNEL_ENV, kernel_mode)
    return online_setup(cfg).run(cfg, engine="numba")


@pytest.mark.parametrize("overrides,expect_on", [
    # the default: the planar UAV, alsl, the paper's scenario with the bank (make demo's kernel; slow: the last
    # case checks the same mechanism, and make demo runs this copy)
    pytest.param(("scenario.horizon=9.0", "scenario.dt=0.004"), {"PLANT_UAV"}, marks=pytest.mark.slow),
    pytest.param(("scenario.horizon=6.0", "scenario.dt=0.004", "critic.extrapolation.count=4",
                  "critic.extrapolation.ahead=1.5"), {"PLANT_UAV", "EXTRAPOLATION", "AHEAD"}, marks=pytest.mark.slow),
    # the unicycle's control point (heading), the nominal law, the filter (cbf_qp; slow: the costliest copy) and
    # the eigenvalue floors its plant file sets
    pytest.param(("plant=unicycle", "scenario=crossing4", "scenario.horizon=8.0", "scenario.dt=0.004",
                  "method=cbf_qp"), {"PLANT_UNICYCLE", "HEADING", "NOMINAL", "SHIELD", "EIG_FLOOR"},
                 marks=pytest.mark.slow),
    pytest.param(("plant=double_integrator", "scenario=gauntlet", "scenario.horizon=8.0", "scenario.dt=0.004",
                  "method=alsl_shielded", "method.consolidation=none", "critic.extrapolation.count=2",
                  "critic.extrapolation.ahead=1.0"), {"PLANT_DOUBLE_INTEGRATOR", "SHIELD", "EXTRAPOLATION", "AHEAD"},
                 marks=pytest.mark.slow),
    # the eigenvalue floor of the quadratic weights (critic.floor_form=eigen)
    pytest.param(("scenario.horizon=3.0", "scenario.dt=0.004", "critic.floor_form=eigen", "method=no_memory"),
                 {"PLANT_UAV", "EIG_FLOOR"}, marks=pytest.mark.slow),
    # another basis and the nominal law, without the filter (make test's case: a copy leaves the filter out)
    (("scenario.horizon=3.0", "scenario.dt=0.002", "critic.basis=poly_relpos", "basis.min_degree=1",
      "critic.floor_barrier=null", "method=nominal"), {"PLANT_UAV", "RELPOS", "NOMINAL"}),
])
def test_a_runs_copy_computes_what_kernel_py_computes(trained, copies, monkeypatch, overrides, expect_on):
    cfg = online_config(*overrides, f"store.root={trained.root}", "progress=false")
    before = {k for k in sys.modules if k.startswith("alsl_kernel_")}
    fast = _run(cfg, "variant", monkeypatch)
    made = [sys.modules[k] for k in sys.modules if k.startswith("alsl_kernel_") and k not in before]
    ref = _run(cfg, "generic", monkeypatch)
    assert fast.engine == ref.engine == "numba" and fast.status == ref.status
    for key in ARRAYS:
        assert np.array_equal(getattr(fast, key), getattr(ref, key), equal_nan=True), key
    assert [(r.obstacle, r.start, r.end, r.selected) for r in fast.tasks] == [
        (r.obstacle, r.start, r.end, r.selected) for r in ref.tasks]
    # the run used its own copy, with exactly its switches on, and that copy left the others out
    (mod,) = made
    assert {name for name in variants.SWITCHES if getattr(mod, name)} == expect_on
    assert mod.__file__.startswith(str(copies))
    assert len(mod.advance.signatures) == 1
    if "SHIELD" not in expect_on:
        assert not mod._cbf_rows_into.signatures and not mod._qp_filter.signatures
    if "NOMINAL" not in expect_on:
        assert not mod._nominal_into.signatures


def test_the_same_switches_give_the_same_copy_once(copies):
    sw = variants.switches(SimpleNamespace(code=4, head=-1), SimpleNamespace(kind=0, quad=np.zeros((0, 3))),
                           SimpleNamespace(nominal=True, shield=False),
                           SimpleNamespace(DE=np.zeros((5, 0, 4)), lead=np.zeros((5, 0), dtype=np.int64)))
    assert {name for name, on in sw.items() if on} == {"PLANT_DOUBLE_INTEGRATOR", "NOMINAL"}
    a, b = variants.kernel_for(sw), variants.kernel_for(dict(sw))
    assert a is b and a is not kernel and a.PLANT_DOUBLE_INTEGRATOR and not a.PLANT_UAV
    assert len(list(copies.glob("alsl_kernel_*.py"))) == 1


def test_generic_mode_and_an_unwritable_folder_use_kernel_py(tmp_path, monkeypatch):
    sw = {name: name == "PLANT_UAV" for name in variants.SWITCHES}
    monkeypatch.setenv(variants.KERNEL_ENV, "generic")
    assert variants.kernel_for(sw) is kernel
    monkeypatch.setenv(variants.KERNEL_ENV, "variant")
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("ALSL_PLANT_CACHE", str(blocker / "plants"))
    assert variants.kernel_for(sw) is kernel
