"""Tests of alsl_cli.model.plants: f, g by hand, the VL2010 optimum, batching, integrators, feedforward, linearise."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from alsl_cli.model.plants import VL2010, Eq29, Linear, PlanarUAV, feedforward, integrate, linearise
from alsl_cli.model.reference import Reference

pytestmark = pytest.mark.kernel_free   # never runs the numba kernel: need not wait for it

UAV3_WAYPOINTS = np.array([[0.0, 6.5, 3.0], [4.0, 8.0, 5.916], [8.0, 10.6, 7.6], [11.0, 11.5, 9.5],
                           [13.5, 9.4, 12.9], [16.0, 6.8, 15.73], [20.0, 4.6, 18.5]])

coord = st.floats(-3.0, 3.0, allow_nan=False)


def test_eq29_by_hand():
    x = np.array([1.5, -2.0])
    # f = [-x1 + x2^2/2, -0.6 x2^2] = [-1.5 + 2, -2.4]
    np.testing.assert_allclose(Eq29().f(x), [0.5, -2.4], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(Eq29().g(x), [[0.0], [1.2]])
    np.testing.assert_allclose(Eq29().dynamics(x, np.array([2.0])), [0.5, -2.4 + 2.4], atol=1e-15)


def test_planar_uav_wind():
    plant = PlanarUAV(wind=(0.3, -0.2))
    x = np.array([[1.0, 2.0], [-5.0, 7.0], [0.0, 0.0]])
    np.testing.assert_array_equal(plant.f(x), np.tile([0.3, -0.2], (3, 1)))
    np.testing.assert_array_equal(plant.g(x), np.broadcast_to(np.eye(2), (3, 2, 2)))
    np.testing.assert_allclose(plant.dynamics(x, np.array([[1.0, 1.0]] * 3)), np.tile([1.3, 0.8], (3, 1)))
    np.testing.assert_array_equal(PlanarUAV().f(x), np.zeros((3, 2)))


def test_vl2010_by_hand():
    x1, x2 = 0.3, -0.7
    c = np.cos(0.6) + 2.0
    f = VL2010().f(np.array([x1, x2]))
    np.testing.assert_allclose(f, [-x1 + x2, -0.5 * x1 - 0.5 * x2 * (1.0 - c * c)], rtol=1e-15)
    np.testing.assert_allclose(VL2010().g(np.array([x1, x2])), [[0.0], [c]], rtol=1e-15)


@settings(max_examples=100, deadline=None)
@given(coord, coord)
def test_vl2010_hjb_residual_zero_at_known_optimum(x1, x2):
    """V* = x1^2/2 + x2^2, u* = -(cos 2x1 + 2) x2 solve the HJB with Q = I, R = 1."""
    plant = VL2010()
    x = np.array([x1, x2])
    dV = np.array([x1, 2.0 * x2])
    f, g = plant.f(x), plant.g(x)
    residual = x @ x + dV @ f - 0.25 * dV @ g @ g.T @ dV
    assert abs(residual) < 1e-10 * (1.0 + x @ x) ** 2
    u_star = -0.5 * g.T @ dV
    np.testing.assert_allclose(u_star, [-(np.cos(2 * x1) + 2) * x2], atol=1e-12)


def test_linear_f_is_Ax():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    plant = Linear(A, B)
    assert (plant.n, plant.m) == (3, 2)
    x = rng.normal(size=(5, 3))
    np.testing.assert_allclose(plant.f(x), np.einsum("ij,bj->bi", A, x), rtol=1e-14)
    np.testing.assert_array_equal(plant.g(x), np.broadcast_to(B, (5, 3, 2)))


@pytest.mark.parametrize("plant", [Eq29(), PlanarUAV(wind=(0.1, 0.2)), VL2010(),
                                   Linear(np.array([[0.0, 1.0], [-2.0, -0.5]]), np.array([[0.0], [1.0]]))],
                         ids=["eq29", "uav", "vl2010", "linear"])
def test_batch_axes(plant):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(7, plant.n))
    f, g = plant.f(x), plant.g(x)
    assert f.shape == (7, plant.n)
    assert g.shape == (7, plant.n, plant.m)
    # every batch row equals the unbatched evaluation
    for k in range(7):
        np.testing.assert_allclose(f[k], plant.f(x[k]), rtol=1e-15)
        np.testing.assert_allclose(g[k], plant.g(x[k]), rtol=1e-15)
    u = rng.normal(size=(7, plant.m))
    assert plant.dynamics(x, u).shape == (7, plant.n)
    np.testing.assert_allclose(plant.dynamics(x, u)[3], f[3] + g[3] @ u[3], rtol=1e-14)


def test_rk4_matches_matrix_exponential():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    plant = Linear(A, np.array([[0.0], [1.0]]))
    x0 = np.array([[1.0, -0.5], [0.3, 2.0]])
    dt = 0.01
    x1 = integrate(plant, x0, np.zeros((2, 1)), dt)
    np.testing.assert_allclose(x1, x0 @ expm(A * dt).T, rtol=0, atol=1e-10)
    # with a held input: augmented system [x; u]' = [[A, B], [0, 0]] [x; u]
    u = np.array([[0.7], [-1.3]])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2:] = A, plant.B
    exact = np.concatenate([x0, u], axis=1) @ expm(aug * dt).T
    np.testing.assert_allclose(integrate(plant, x0, u, dt), exact[:, :2], rtol=0, atol=1e-10)
    # an Euler step would be off by O(dt^2): the check above really tells RK4 apart
    assert np.max(np.abs(x0 + dt * plant.dynamics(x0, u) - exact[:, :2])) > 1e-6


def test_euler_exact_for_planar_uav_constant_input():
    plant = PlanarUAV(wind=(0.2, -0.1))
    assert plant.integrator == "euler"
    x = np.array([1.0, 2.0])
    u = np.array([0.5, 0.25])
    dt, steps = 0.05, 40
    for _ in range(steps):
        x = integrate(plant, x, u, dt)
    np.testing.assert_allclose(x, np.array([1.0, 2.0]) + dt * steps * np.array([0.7, 0.15]), rtol=0, atol=1e-12)


def test_feedforward_exact_for_planar_uav():
    plant = PlanarUAV(wind=(0.4, -0.3))
    ref = Reference(UAV3_WAYPOINTS)
    t = np.linspace(0.0, 20.0, 41)
    x_d, xd_dot = ref.position(t), ref.velocity(t)
    u_ff = feedforward(plant, x_d, xd_dot)
    assert u_ff.shape == (41, 2)
    np.testing.assert_allclose(plant.dynamics(x_d, u_ff), xd_dot, rtol=0, atol=1e-12)


def test_feedforward_least_squares_for_eq29_and_its_infeasibility():
    """Eq. 29 cannot follow a 2-D reference (docs/MODEL.md, "Plants").

    With g = [0, 1.2]^T the input only reaches x2', so u_ff = (x_d2' - f_2(x_d)) / 1.2 (least squares) and the
    x1 equation keeps the residual x_d1' - (-x_d1 + x_d2^2/2), which is nonzero for a generic reference
    (here the uav3 path): x1' = -x1 + x2^2/2 forces x2 ~ sqrt(2 x1) in steady state.
    """
    plant = Eq29()
    ref = Reference(UAV3_WAYPOINTS)
    t = np.linspace(0.5, 19.5, 39)
    x_d, xd_dot = ref.position(t), ref.velocity(t)
    u_ff = feedforward(plant, x_d, xd_dot)
    rhs = xd_dot - plant.f(x_d)
    np.testing.assert_allclose(u_ff[:, 0], rhs[:, 1] / 1.2, rtol=1e-12)
    residual = plant.dynamics(x_d, u_ff) - xd_dot
    # least squares: the residual is orthogonal to range(g), i.e. it lives in x1 only
    np.testing.assert_allclose(residual[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(residual[:, 0], -rhs[:, 0], rtol=1e-12)
    # the uav3 path is far from feasible for Eq. 29: an RMS velocity residual of tens of m/s
    assert np.sqrt(np.mean(residual[:, 0] ** 2)) > 10.0
    # a reference on the feasible manifold x1 = x2^2/2 held still is reproduced exactly
    still = np.array([[2.0, 2.0]])
    u0 = feedforward(plant, still, np.zeros((1, 2)))
    np.testing.assert_allclose(plant.dynamics(still, u0), 0.0, atol=1e-12)


@pytest.mark.parametrize("x", [[0.3, -0.7], [1.2, 0.4], [-2.0, 1.5]])
def test_linearise_against_analytic_jacobian(x):
    x1, x2 = x
    A, B = linearise(VL2010(), np.array(x))
    c = np.cos(2 * x1) + 2
    dc = -2 * np.sin(2 * x1)
    J = np.array([[-1.0, 1.0],
                  [-0.5 + x2 * c * dc, -0.5 * (1 - c * c)]])
    np.testing.assert_allclose(A, J, rtol=0, atol=1e-7)
    np.testing.assert_allclose(B, [[0.0], [c]], rtol=1e-15)
    A29, B29 = linearise(Eq29(), np.array(x))
    np.testing.assert_allclose(A29, [[-1.0, x2], [0.0, -1.2 * x2]], rtol=0, atol=1e-7)
    np.testing.assert_array_equal(B29, [[0.0], [1.2]])


# ------------------------------------------------------------------ one dispatch: a plant is one class + one YAML
def test_every_plant_yaml_names_a_registered_class_and_each_class_has_a_yaml():
    """conf/plant/<name>.yaml <-> PLANTS[name] (custom: a user class by plant.target): no list of names elsewhere."""
    from conftest import CONF

    from alsl_cli.model.plants import PLANTS

    yamls = {p.stem for p in (CONF / "plant").glob("*.yaml")}
    assert yamls - {"custom"} == set(PLANTS), (yamls, sorted(PLANTS))
    for name, cls in PLANTS.items():
        assert cls.config_name == name
    assert PLANTS["planar_uav"].parameters() == ("wind",) and PLANTS["linear"].parameters() == ("A", "B")
    assert PLANTS["eq29"].parameters() == () and not PLANTS["eq29"].vehicle and PLANTS["linear"].vehicle


def test_a_plant_added_as_one_class_and_one_yaml_is_selected_built_and_checked(tmp_path):
    """The README's "Extending alsl" recipe: a Plant subclass with a config_name (registered when defined) and a
    conf/plant/<name>.yaml on hydra.searchpath. The config selects it, builds it from its parameters, refuses a
    key it does not read and a parameter its class refuses; its identity (what a bank records) holds them."""
    from dataclasses import dataclass
    from typing import ClassVar

    from alsl_cli.cli.app import compose_config
    from alsl_cli.model.plants import PLANTS, Plant
    from alsl_cli.pipeline.config import OfflineConfig, validate
    from alsl_cli.pipeline.errors import ConfigError
    from alsl_cli.pipeline.stages import plant_signature

    @dataclass(frozen=True)
    class DampedPoint(Plant):
        """x = (p, v) on a line: p' = v, v' = -c v + u."""

        config_name: ClassVar[str | None] = "damped_point_test"
        vehicle: ClassVar[bool] = False
        damping: float = 0.0
        n: int = 2
        m: int = 1

        def __post_init__(self):
            if self.damping < 0:
                raise ValueError(f"damping must be >= 0, got {self.damping}")

        def f(self, x):
            x = np.asarray(x, dtype=float)
            return np.stack([x[..., 1], -self.damping * x[..., 1]], axis=-1)

        def g(self, x):
            x = np.asarray(x, dtype=float)
            return np.broadcast_to(np.array([[0.0], [1.0]]), x.shape[:-1] + (2, 1))

    try:
        (tmp_path / "plant").mkdir()
        (tmp_path / "plant" / "damped_point_test.yaml").write_text("name: damped_point_test\ndamping: 0.5\n")
        search = f"hydra.searchpath=[file://{tmp_path}]"

        def config(*overrides):
            return validate(_container(compose_config("offline_train", ["task=lqr", "plant=damped_point_test",
                                                                        search, *overrides])), OfflineConfig)

        cfg = config()
        plant = cfg.plant.instance
        assert type(plant) is DampedPoint and plant.damping == 0.5 and plant.compiled_code() is None
        np.testing.assert_allclose(plant.dynamics(np.array([1.0, 2.0]), np.array([3.0])), [2.0, -1.0 + 3.0])
        assert plant_signature(cfg.plant)["damping"] == 0.5   # part of the plant's identity
        with pytest.raises(ConfigError, match=r"plant.wind=\[1.0, 0.0\]: read only by plant=planar_uav; "
                                              r"plant=damped_point_test ignores it"):
            config("+plant.wind=[1.0,0.0]")
        with pytest.raises(ConfigError, match="plant=damped_point_test has no parameter 'mass'"):
            config("+plant.mass=2.0")
        with pytest.raises(ConfigError, match=r"plant.damping=-1.0: plant=damped_point_test: damping must be >= 0"):
            config("plant.damping=-1.0")
    finally:
        PLANTS.pop("damped_point_test", None)


def _container(cfg):
    from omegaconf import OmegaConf

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    return data


def test_a_user_plant_takes_its_parameters_as_plant_keys(monkeypatch):
    """plant=custom: the user class's dataclass fields are its plant.<key> parameters (examples/lagged_vehicle.py);
    an unknown key and a value the class refuses are config errors naming them; its identity holds them."""
    from conftest import CONF

    from alsl_cli.cli.app import compose_config
    from alsl_cli.pipeline.config import OnlineConfig, validate
    from alsl_cli.pipeline.errors import ConfigError
    from alsl_cli.pipeline.stages import plant_signature

    monkeypatch.syspath_prepend(str(CONF.parents[1] / "examples"))

    def config(*overrides):
        return validate(_container(compose_config("online_run", ["plant=custom", "plant.target=lagged_vehicle:"
                                                                 "LaggedVehicle", *overrides])), OnlineConfig)

    cfg = config("+plant.lag=0.4")
    assert type(cfg.plant.instance).__name__ == "LaggedVehicle" and cfg.plant.instance.lag == 0.4
    assert config().plant.instance.lag == 0.5    # the class's default
    assert plant_signature(cfg.plant)["lag"] == 0.4
    with pytest.raises(ConfigError, match=r"plant.mass=2: plant=custom has no parameter 'mass' \(it reads lag, "
                                          r"lookahead, target\)"):
        config("+plant.mass=2")
    with pytest.raises(ConfigError, match=r"plant.lag=-1: LaggedVehicle\(lag=-1\) failed: PlantError: plant.lag must "
                                          r"be a number > 0"):
        config("+plant.lag=-1")
