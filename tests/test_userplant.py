"""User plants on the compiled engine (alsl_cli.engine.userplant): f and g rewritten, compiled and cached.

The example plant (examples/lagged_vehicle.py) and a user copy of the double integrator run on numba and agree
with the numpy engine; the user double integrator's numba run is the built-in one's; a second user plant does not
recompile `advance`; a plant whose f numba cannot compile (fancy indexing) falls back with one line and runs on
numpy; the compiled f and g are the numpy ones at random states.
"""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES, online_config
from test_kernel import ARRAYS, _assert_agree, _both

from alsl_cli.engine import kernel, userplant
from alsl_cli.engine.numba_engine import NumbaEngine
from alsl_cli.pipeline.stages import online_setup

# numba calls first-class function values experimental at every compilation (the kernel silences it outside pytest)
pytestmark = pytest.mark.filterwarnings("ignore:First-class function type feature is experimental")

MODULE = "alsl_test_user_plants"

SOURCE = '''
"""User plants of tests/test_userplant.py."""
from dataclasses import dataclass

import numpy as np

from alsl_cli.model.plants import DoubleIntegrator, Plant


@dataclass(frozen=True)
class UserDI(DoubleIntegrator):
    """alsl's DoubleIntegrator as a user class: the same f, g and lift, without its kernel code or registration."""


@dataclass(frozen=True)
class Breeze(Plant):
    """A planar vehicle in a state-dependent breeze: f = w (1 + 0.1 sin px), g = diag(1, 1 + 0.2 tanh py)."""

    wx: float = 0.2
    wy: float = -0.1
    n: int = 2
    m: int = 2

    def _gust(self, x):
        return 1.0 + 0.1 * np.sin(x[..., 0])

    def f(self, x):
        x = np.asarray(x, dtype=float)
        s = self._gust(x)
        return np.stack([self.wx * s, self.wy * s], axis=-1)

    def g(self, x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1] + (2, 2))
        out[..., 0, 0] = 1.0
        out[..., 1, 1] = 1.0 + 0.2 * np.tanh(x[..., 1])
        return out


@dataclass(frozen=True)
class Fancy(Plant):
    """f by fancy indexing, which numba does not compile."""

    n: int = 2
    m: int = 2

    def f(self, x):
        x = np.asarray(x, dtype=float)
        return -0.1 * x[..., [1, 0]]

    def g(self, x):
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.eye(2), x.shape[:-1] + (2, 2))


@dataclass(frozen=True)
class OwnNominal(UserDI):
    """A double integrator with a tracking law of its own."""

    def nominal(self, x, x_d, u_ff, gain):
        return u_ff - gain * (np.asarray(x)[..., :2] - x_d[..., :2])
'''

SHORT = ("scenario=uav3", "scenario.horizon=3.0", "scenario.dt=0.01", "progress=false", "method.consolidation=none")


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    """The test module on sys.path (with examples/), the generated modules in a temporary cache folder."""
    root = tmp_path_factory.mktemp("userplants")
    (root / f"{MODULE}.py").write_text(textwrap.dedent(SOURCE))
    old_env, old_path = os.environ.get(userplant.CACHE_ENV), list(sys.path)
    os.environ[userplant.CACHE_ENV] = str(root / "cache")
    sys.path[:0] = [str(root), str(EXAMPLES)]
    import importlib

    mod = importlib.import_module(MODULE)
    from lagged_vehicle import LaggedVehicle

    yield {"module": mod, "LaggedVehicle": LaggedVehicle, "cache": root / "cache"}
    sys.path[:] = old_path
    if old_env is None:
        os.environ.pop(userplant.CACHE_ENV, None)
    else:
        os.environ[userplant.CACHE_ENV] = old_env


def _plant(plants, name):
    return plants["LaggedVehicle"](lag=0.4) if name == "LaggedVehicle" else getattr(plants["module"], name)()


def _target(name):
    return f"plant.target={'lagged_vehicle' if name == 'LaggedVehicle' else MODULE}:{name}"


@pytest.mark.parametrize("name", ["LaggedVehicle", "UserDI", "Breeze"])
def test_compiled_f_and_g_are_numpy_s_at_random_states(plants, name):
    plant = _plant(plants, name)
    cp, why = userplant.compile_plant(plant)
    assert why is None and cp is not None
    assert Path(cp.path).parent == plants["cache"]   # the temporary cache, not the source tree
    rng = np.random.default_rng(5)
    f, g = np.zeros(plant.n), np.zeros((plant.n, plant.m))
    for _ in range(50):
        x = rng.normal(0.0, 2.0, plant.n)
        cp.module.f_into(x, cp.theta, f)
        cp.module.g_into(x, cp.theta, g)
        np.testing.assert_allclose(f, plant.f(x), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(g, plant.g(x), rtol=1e-13, atol=1e-14)


def test_a_parameter_is_theta_and_reuses_the_compiled_module(plants):
    DI = plants["module"].UserDI
    a, _ = userplant.compile_plant(DI())
    b, _ = userplant.compile_plant(DI(drag=0.6, lookahead=0.2))
    assert a.path == b.path and a.module is b.module
    assert a.theta.tolist() == [0.3, 0.5] and b.theta.tolist() == [0.6, 0.2]
    f = np.zeros(4)
    b.module.f_into(np.array([0.0, 0.0, 1.0, 2.0]), b.theta, f)
    np.testing.assert_allclose(f, DI(drag=0.6).f(np.array([0.0, 0.0, 1.0, 2.0])), rtol=1e-14)


@pytest.mark.parametrize(("name", "method"), [("LaggedVehicle", "no_memory"), ("LaggedVehicle", "cbf_qp"),
                                              ("UserDI", "alsl_shielded"), ("UserDI", "nominal"),
                                              ("Breeze", "cbf_qp")])
def test_user_plants_run_on_numba_and_agree_with_numpy(plants, name, method):
    extra = ("+plant.lag=0.4",) if name == "LaggedVehicle" else ()
    cfg = online_config("plant=custom", _target(name), *extra, *SHORT, f"method={method}",
                        "critic.extrapolation.count=2")
    fast, ref = _both(cfg)
    assert fast.engine == "numba"
    _assert_agree(fast, ref)


def test_the_user_double_integrator_is_the_built_in_one_on_numba(plants):
    common = (*SHORT, "method=alsl_shielded", "barrier.continuation=linear", "critic.extrapolation.count=2")
    user = online_config("plant=custom", _target("UserDI"), *common)
    builtin = online_config("plant=double_integrator", *common)
    a = online_setup(user).run(user, engine="numba")
    b = online_setup(builtin).run(builtin, engine="numba")
    assert a.engine == b.engine == "numba" and a.status == b.status
    for key in ARRAYS:
        x, y = getattr(a, key), getattr(b, key)
        assert x.shape == y.shape, key
        assert np.nanmax(np.abs(x - y)) <= 1e-12 * max(1.0, float(np.nanmax(np.abs(y)))), key


def test_a_second_user_plant_does_not_recompile_advance(plants):
    for name in ("UserDI", "Breeze"):   # the first: advance is compiled (or already was) for the function types
        cfg = online_config("plant=custom", _target(name), *SHORT, "method=no_memory", "scenario.horizon=0.5")
        res = online_setup(cfg).run(cfg, engine="numba")
        assert res.engine == "numba"
        if name == "UserDI":
            signatures = list(kernel.advance.signatures)
    assert list(kernel.advance.signatures) == signatures
    assert res.compile_s < 1.0   # no compilation of advance: a call that runs no step


def test_a_plant_that_does_not_compile_falls_back_with_one_line(plants, capsys):
    from alsl_cli.cli.commands import engine_note

    plant = _plant(plants, "Fancy")
    cp, why = userplant.compile_plant(plant)
    assert cp is None and "\n" not in why
    assert why.startswith("f does not compile for the compiled engine (") and "x[..., [1, 0]]" in why
    assert not NumbaEngine.supports(plant)
    engine_note("online-run", "numba", plant)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("alsl online-run: note: plant Fancy's f does not compile")
    assert err.rstrip().endswith("it runs on the numpy engine, about 1 ms per step")
    cfg = online_config("plant=custom", _target("Fancy"), *SHORT, "method=no_memory", "scenario.horizon=0.5")
    res = online_setup(cfg).run(cfg, engine="numba")
    assert res.engine == "numpy" and res.status == "complete"


def test_a_plant_with_its_own_nominal_law_falls_back(plants, capsys):
    from alsl_cli.cli.commands import engine_note

    plant = _plant(plants, "OwnNominal")
    assert NumbaEngine.plant_reason(plant).startswith("nominal is its own")
    assert not NumbaEngine.supports(plant)
    engine_note("offline-train", "numba", plant)
    assert "plant OwnNominal's nominal is its own" in capsys.readouterr().err
    # and a plant that compiles says nothing
    engine_note("offline-train", "numba", _plant(plants, "UserDI"))
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("name", ["LaggedVehicle", "UserDI", "Breeze"])
def test_the_kernel_s_plant_helpers_call_the_user_functions(plants, name):
    """Code -1 in _f_into, _g_into, _dynamics_into, RK4, _nominal_into and _cbf_rows_into: the numpy twins'."""
    from alsl_cli.engine.numba_engine import _dynamics
    from alsl_cli.model.plants import integrate
    from alsl_cli.model.shapes import Box, Disk
    from alsl_cli.model.shield import cbf_constraints

    plant = _plant(plants, name)
    dyn = _dynamics(plant)
    assert dyn.code == -1
    code, params, A, B, vel, order, head, ell = (dyn.code, dyn.params, dyn.A, dyn.B, dyn.vel, dyn.order, dyn.head,
                                                 dyn.ell)
    fg = (dyn.f_fn, dyn.g_fn)
    n, m = plant.n, plant.m
    pos = np.array(plant.position, dtype=np.int64)
    shapes = [Disk(0.8), Box(1.0, 0.5)]
    geo = [s.geometry(0.45, 4.0) for s in shapes]
    halves, scales = np.array([h for h, _ in geo]), np.array([sc for _, sc in geo])
    codes = np.array([s.kernel_code for s in shapes], dtype=np.int64)
    f, gb, xd_, k1, k2, k3, k4, tmp = np.zeros(n), np.zeros((n, m)), *(np.zeros(n) for _ in range(6))
    u_, A_s, c_s = np.zeros(m), np.zeros((2, m)), np.zeros(2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u, dt = rng.normal(size=n), rng.normal(size=m), rng.uniform(1e-3, 0.05)
        kernel._f_into(code, fg, x, params, A, f)
        np.testing.assert_allclose(f, plant.f(x), rtol=1e-13, atol=1e-14)
        kernel._g_into(code, fg, x, params, B, gb)
        np.testing.assert_allclose(gb, plant.g(x), rtol=1e-13, atol=1e-14)
        kernel._dynamics_into(code, fg, x, u, params, A, B, gb, xd_)
        np.testing.assert_allclose(xd_, plant.dynamics(x, u), rtol=1e-12, atol=1e-13)
        y = x.copy()
        kernel._integrate_inplace(code, fg, y, u, dt, params, A, B, gb, k1, k2, k3, k4, tmp)
        np.testing.assert_allclose(y, integrate(plant, x, u, dt), rtol=1e-12, atol=1e-13)
        xd, uff, gain = rng.normal(size=n), rng.normal(size=m), rng.uniform(0.5, 3.0)
        kernel._nominal_into(code, fg, x, xd, uff, gain, params, B, pos, vel, order, gb, u_)
        np.testing.assert_allclose(u_, plant.nominal(x, xd, uff, gain), rtol=1e-11, atol=1e-12)
        zs, z_dots, z_ddots = rng.normal(0.0, 2.0, (2, 2)), rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
        kernel._cbf_rows_into(code, fg, x, params, A, B, pos, vel, order, head, ell, zs, z_dots, z_ddots, codes,
                              halves, scales, 4.0, 1.3, f, gb, A_s, c_s)
        A_ref, c_ref = cbf_constraints(plant, x, zs, z_dots, z_ddots, shapes, 0.45, 4.0, 1.3)
        np.testing.assert_allclose(A_s, A_ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(c_s, c_ref, rtol=1e-10, atol=1e-10)
