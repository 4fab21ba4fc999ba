"""Every compiled helper of alsl_cli.engine.kernel against its numpy twin (the function its docstring names), on
seeded random inputs: plants' f, g, dynamics and integration, monomials and their Jacobian, safe sets, the cut-off,
barriers, clearances, the CBF-QP filter, the frame products, the basis input, features, actor features and the HJB
terms. tests/test_kernel.py compares whole runs; this file finds which piece broke.

Tolerance: the kernel takes the same operations in another order (scalar loops against numpy's einsum, matmul and
pairwise sums; x*x*x against pow), so the two agree to a few units in the last place, not bit for bit: 1e-12
relative to the size of the values (RTOL, ATOL below) is a thousand times that and a million times smaller than
any real mistake.
"""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest

from alsl_cli.engine import kernel
from alsl_cli.engine.numba_engine import (
    Dynamics,
    Learner,
    Loop,
    Rules,
    Scene,
    Scratch,
    _dynamics,
    scratch,
)
from alsl_cli.engine.state import Buffers, Grids
from alsl_cli.model.barrier import BarrierParams, BarrierPoint, _cutoff, barrier, safe_set, safe_set_hessian
from alsl_cli.model.basis import (
    Context,
    encounter_frame,
    make_basis,
    monomial_exponents,
    monomials,
    monomials_jacobian,
)
from alsl_cli.model.critic import critic_gradient, eig_floor_projection, greedy_control, hjb_terms
from alsl_cli.model.obstacles import clearance
from alsl_cli.model.plants import VL2010, DoubleIntegrator, Eq29, Linear, PlanarUAV, Unicycle, integrate
from alsl_cli.model.shapes import Box, Disk
from alsl_cli.model.shield import cbf_constraints, qp_filter

# numba calls first-class function values (the plants' f_fn, g_fn) experimental at every compilation
pytestmark = pytest.mark.filterwarnings("ignore:First-class function type feature is experimental")

RTOL = 1e-12
DRAWS = 25   # seeded random cases per test


def close(a, b, scale: float | None = None):
    """a == b to RTOL relative to the size of b (and at least 1)."""
    b = np.asarray(b, dtype=float)
    size = max(1.0, float(np.max(np.abs(b)))) if scale is None else scale
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * size)


def _plants(rng):
    return [PlanarUAV(wind=(0.3, -0.2)), Linear(A=rng.normal(size=(3, 3)), B=rng.normal(size=(3, 2))), Eq29(),
            VL2010(), DoubleIntegrator(drag=0.4, lookahead=0.7), Unicycle(lookahead=0.45)]


PLANT_IDS = ["planar_uav", "linear", "eq29", "vl2010", "double_integrator", "unicycle"]


# ------------------------------------------------------------------ plants
@pytest.mark.parametrize("which", range(len(PLANT_IDS)), ids=PLANT_IDS)
def test_f_g_dynamics_and_integration_match_the_plant(which):
    rng = np.random.default_rng(which)
    plant = _plants(rng)[which]
    dyn = _dynamics(plant)
    code, wind, A, B, fg = dyn.code, dyn.params, dyn.A, dyn.B, (dyn.f_fn, dyn.g_fn)
    n, m = plant.n, plant.m
    f, gb, xd, k1, k2, k3, k4, tmp = np.zeros(n), np.zeros((n, m)), *(np.zeros(n) for _ in range(6))
    for _ in range(DRAWS):
        x, u, dt = rng.normal(size=n), rng.normal(size=m), rng.uniform(1e-3, 0.1)
        kernel._f_into(code, fg, x, wind, A, f)
        close(f, plant.f(x))
        kernel._g_into(code, fg, x, wind, B, gb)
        close(gb, plant.g(x))
        kernel._dynamics_into(code, fg, x, u, wind, A, B, gb, xd)
        close(xd, plant.dynamics(x, u))
        y = x.copy()
        kernel._integrate_inplace(code, fg, y, u, dt, wind, A, B, gb, k1, k2, k3, k4, tmp)
        close(y, integrate(plant, x, u, dt))
        if code != 0:   # the planar UAV's step is Euler (exact); RK4 for every other plant
            y = x.copy()
            kernel._rk4_inplace(code, fg, y, u, dt, wind, A, B, gb, k1, k2, k3, k4, tmp)
            close(y, integrate(plant, x, u, dt))


# ------------------------------------------------------------------ monomials
def test_ipow_is_power():
    rng = np.random.default_rng(1)
    for v, e in zip(rng.normal(0.0, 2.0, DRAWS), rng.integers(0, 8, DRAWS), strict=True):
        close(kernel._ipow(v, e), np.power(v, e), abs(v) ** e + 1.0)


@pytest.mark.parametrize("nv", [2, 4])
def test_monomials_and_their_jacobian(nv):
    rng = np.random.default_rng(nv)
    exps = monomial_exponents(nv, 1, 4).astype(np.int64)
    d, off = len(exps), 3   # an offset: the kernel writes the polynomial features after others
    phi, jac = np.full(off + d, np.nan), np.full((off + d, nv), np.nan)
    for _ in range(DRAWS):
        z = rng.normal(0.0, 1.5, nv)
        kernel._monomials(z, exps, phi, jac, off)
        close(phi[off:], monomials(z, exps))
        close(jac[off:], monomials_jacobian(z, exps))


# ------------------------------------------------------------------ safe sets, cut-off, barrier, clearance
SHAPES = [Disk(1.2), Box(3.0, 1.0), Box(0.4, 2.5)]
BOX_P = [8.0, 5.5]   # an integer p takes the kernel's multiplication path, a fractional one pow


def _relative_positions(rng, shape):
    """Positions relative to the obstacle: inside, on the edge's band, in the sensing band, beyond it."""
    return rng.normal(0.0, 1.0 + float(np.max(shape.half_extent())), (DRAWS, 2)) * rng.uniform(0.2, 3.0, (DRAWS, 1))


@pytest.mark.parametrize("shape", SHAPES, ids=repr)
@pytest.mark.parametrize("p", BOX_P)
def test_safe_set_matches_the_shape(shape, p):
    rng = np.random.default_rng(7)
    ra = 0.5
    (hx, hy), scale = shape.geometry(ra, p)
    for r in _relative_positions(rng, shape):
        b, dbx, dby = kernel._safe_set(r[0], r[1], shape.kernel_code, hx, hy, scale, p)
        b_ref, db_ref, scale_ref = safe_set(r, shape, ra, p)
        assert scale_ref == scale
        close(b, b_ref, max(1.0, abs(float(b_ref))))
        close([dbx, dby], db_ref)


@pytest.mark.parametrize("shape", SHAPES, ids=repr)
@pytest.mark.parametrize("p", BOX_P)
def test_safe_set_hessian_matches_the_shape_and_its_gradient(shape, p):
    rng = np.random.default_rng(11)
    ra, eps = 0.5, 1e-6
    (hx, hy), scale = shape.geometry(ra, p)
    for r in _relative_positions(rng, shape):
        H = safe_set_hessian(r, shape, ra, p)
        close(kernel._safe_set_hessian(r[0], r[1], shape.kernel_code, hx, hy, scale, p), [H[0, 0], H[0, 1], H[1, 1]])
        # and the Hessian is the gradient's derivative (central differences)
        fd = np.stack([(safe_set(r + eps * e, shape, ra, p)[1] - safe_set(r - eps * e, shape, ra, p)[1]) / (2 * eps)
                       for e in np.eye(2)], axis=-1)
        np.testing.assert_allclose(H, fd, rtol=1e-5, atol=1e-5 * max(1.0, float(np.abs(H).max())))


@pytest.mark.parametrize("which", range(len(PLANT_IDS)), ids=PLANT_IDS)
def test_nominal_law_matches_the_plant(which):
    rng = np.random.default_rng(41 + which)
    plant = _plants(rng)[which]
    if not plant.has_nominal():
        pytest.skip("no nominal law (fewer inputs than states, first order)")
    code, params, A, B, vel, _, order, *_ = dyn = _dynamics(plant)
    fg = (dyn.f_fn, dyn.g_fn)
    pos = np.array(plant.position[:2], dtype=np.int64)
    n, m = plant.n, plant.m
    u, gb = np.zeros(m), np.zeros((n, m))
    for _ in range(DRAWS):
        x, xd, uff, gain = rng.normal(size=n), rng.normal(size=n), rng.normal(size=m), rng.uniform(0.5, 4.0)
        kernel._nominal_into(code, fg, x, xd, uff, gain, params, B, pos, vel, order, gb, u)
        close(u, plant.nominal(x, xd, uff, gain))


def test_cutoff_matches_on_both_sides_of_the_band():
    on, off = 1.5, 3.0
    for delta in np.linspace(-1.0, 4.0, 101):
        c, dc = kernel._cutoff(delta, on, off)
        c_ref, dc_ref = _cutoff(np.array(delta), on, off)
        close([c, dc], [float(c_ref), float(dc_ref)])


@pytest.mark.parametrize("shape", SHAPES, ids=repr)
@pytest.mark.parametrize("p", BOX_P)
@pytest.mark.parametrize("continuation", ["clamp", "linear"])
def test_barrier_matches(shape, p, continuation):
    rng = np.random.default_rng(11)
    ra = 0.4
    params = BarrierParams(gain=1.7, eps=0.05, sense_on=1.0, sense_off=2.5, box_p=p, continuation=continuation)
    (hx, hy), scale = shape.geometry(ra, p)
    for r in _relative_positions(rng, shape):
        h, dhx, dhy, b = kernel._barrier(r[0], r[1], shape.kernel_code, hx, hy, scale, p, params.gain, params.eps,
                                         params.sense_on, params.sense_off, continuation == "linear")
        h_ref, dh_ref, b_ref = barrier(r, shape, ra, params)
        size = max(1.0, abs(float(h_ref)), float(np.max(np.abs(dh_ref))))
        close([h, dhx, dhy], [float(h_ref), *dh_ref], size)
        close(b, b_ref, max(1.0, abs(float(b_ref))))


@pytest.mark.parametrize("shape", SHAPES, ids=repr)
def test_clearance_matches_inside_and_out(shape):
    rng = np.random.default_rng(13)
    ex, ey = shape.half_extent()
    for r in _relative_positions(rng, shape):
        close(kernel._clearance(r[0], r[1], shape.kernel_code, ex, ey, 0.3), clearance(r, np.zeros(2), shape, 0.3))


# ------------------------------------------------------------------ the CBF-QP filter
@pytest.mark.parametrize("m", [1, 2])
def test_qp_filter_matches_the_shield(m):
    rng = np.random.default_rng(17 + m)
    best, trial, G, rhs = np.zeros(m), np.zeros(m), np.zeros((2, 2)), np.zeros(2)
    outcomes = set()
    for _ in range(4 * DRAWS):
        nq = int(rng.integers(1, 4))
        A, u_nom = rng.normal(size=(nq, m)), rng.normal(size=m)
        c = A @ u_nom + rng.normal(0.0, 1.0, nq)   # some constraints active, some not, sometimes none feasible
        u = u_nom.copy()
        feasible = kernel._qp_filter(u, A, c, nq, m, best, trial, G, rhs)
        u_ref, feasible_ref = qp_filter(u_nom, A, c)
        assert feasible == feasible_ref
        close(u, u_ref)
        outcomes.add((feasible, bool(np.array_equal(u, u_nom))))
    assert {(True, True), (True, False)} <= outcomes   # untouched and filtered controls were both compared
    assert m == 1 or (False, True) in outcomes         # and, with two inputs, infeasible sets


@pytest.mark.parametrize("which", range(len(PLANT_IDS)), ids=PLANT_IDS)
@pytest.mark.parametrize("p", BOX_P)
def test_cbf_rows_match_the_shield(which, p):
    rng = np.random.default_rng(23 + which)
    plant = _plants(rng)[which]
    code, wind, A, B, vel, _, order, head, ell, *fg = _dynamics(plant)
    fg = tuple(fg)
    n, m = plant.n, plant.m
    pos = np.array(plant.position[:2], dtype=np.int64)
    ra, gamma = 0.45, 1.3
    geo = [s.geometry(ra, p) for s in SHAPES]
    halves = np.array([h for h, _ in geo], dtype=float)
    scales = np.array([sc for _, sc in geo], dtype=float)
    codes = np.array([s.kernel_code for s in SHAPES], dtype=np.int64)
    f, gb, A_s, c_s = np.zeros(n), np.zeros((n, m)), np.zeros((len(SHAPES), m)), np.zeros(len(SHAPES))
    for _ in range(DRAWS):
        x = rng.normal(0.0, 2.0, n)
        zs, z_dots = rng.normal(0.0, 2.0, (len(SHAPES), 2)), rng.normal(size=(len(SHAPES), 2))
        z_ddots = rng.normal(size=(len(SHAPES), 2))
        kernel._cbf_rows_into(code, fg, x, wind, A, B, pos, vel, order, head, ell, zs, z_dots, z_ddots, codes, halves,
                              scales, p, gamma, f, gb, A_s, c_s)
        A_ref, c_ref = cbf_constraints(plant, x, zs, z_dots, z_ddots, SHAPES, ra, p, gamma)
        close(A_s, A_ref)
        close(c_s, c_ref)


# ------------------------------------------------------------------ frames, basis input, features
def _frames(rng, n):
    T = encounter_frame(rng.normal(size=n), rng.normal(size=2), n)
    return [np.eye(n), T]


def test_rotated_tells_the_world_frame_from_others():
    rng = np.random.default_rng(19)
    for n in (2, 3):
        eye, T = _frames(rng, n)
        assert not kernel._rotated(eye)
        assert kernel._rotated(T) == (not np.array_equal(T, np.eye(n)))
        assert kernel._rotated(eye[::-1].copy())


def test_frame_products_match():
    rng = np.random.default_rng(23)
    n = 3
    v, row = np.zeros(n), np.zeros(n)
    for _ in range(DRAWS):
        T = _frames(rng, n)[1]
        x, xd = rng.normal(size=n), rng.normal(size=n)
        kernel._frame_error_into(T, x, xd, v)
        close(v, (x - xd) @ T.T)
        jx, rows = rng.normal(size=(6, n)), int(rng.integers(1, 6))
        want = jx.copy()
        want[:rows] = jx[:rows] @ T
        kernel._frame_jacobian(jx, T, rows, row)
        close(jx, want)


KINDS = ["error", "error_barrier", "poly_relpos"]


def _basis(kind, n, shape=SHAPES[0], lo=1, hi=4, frame=None, look=None):
    basis = make_basis(kind, n, lo, hi, shape, 0.5, BarrierParams(), (0, 1), look)
    return basis.with_frame(frame)


def _look(basis):
    """What the kernel reads of the barrier point: numba_engine.Dynamics' vel, tau, head and ell."""
    bp = basis.barrier_point
    return (np.array(bp.velocity if bp.ahead else bp.position, dtype=np.int64), bp.lookahead if bp.ahead else 0.0,
            bp.heading if bp.turns else -1, bp.offset if bp.turns else 0.0)


# a second-order vehicle's look-ahead point p + tau v, v the states 2 and 3
LOOK = BarrierPoint((0, 1), (2, 3), 0.7)
# a unicycle's control point p + l [cos theta, sin theta], theta the state 2
TURN = BarrierPoint((0, 1), heading=2, offset=0.45)


@pytest.mark.parametrize("look", [BarrierPoint((0, 1)), LOOK, TURN, BarrierPoint((1, 3), (0, 2), 0.3, 4, 0.6)],
                         ids=["position", "lookahead", "heading", "both"])
def test_barrier_point_matches(look):
    rng = np.random.default_rng(43)
    n = 5
    pos, vel = np.array(look.position, dtype=np.int64), np.array(look.velocity or look.position, dtype=np.int64)
    tau, head, ell = (look.lookahead if look.ahead else 0.0), (look.heading if look.turns else -1), look.offset
    for _ in range(DRAWS):
        x = rng.normal(0.0, 2.0, n)
        close(kernel._point(x, pos, vel, tau, head, ell), look.point(x))


def _context(rng, n) -> Context:
    x_d = rng.normal(0.0, 2.0, n)
    return Context(x_d + rng.normal(0.0, 1.0, n), x_d, rng.normal(size=n), rng.normal(0.0, 2.0, 2),
                   rng.normal(size=2))


def _kernel_basis(basis):
    """What the kernel reads of a basis: numba_engine.pack's Learner fields."""
    return (basis.kernel_code, basis.exponents.astype(np.int64), basis.actor_exponents.astype(np.int64),
            np.array(basis.position[:2], dtype=np.int64), basis.spec.barrier)


def _hb(basis, ctx):
    """The task barrier (h, dh/dp) both sides are given (zeros without a barrier feature)."""
    return basis.task_barrier(ctx) if basis.has_barrier else (0.0, np.zeros(2))


@pytest.mark.parametrize("kind", ["error", "poly_relpos"])
@pytest.mark.parametrize("n", [2, 3])
def test_basis_input_is_the_degree_one_monomials(kind, n):
    """_xi_into's twin: a basis of degree 1 has the components of its input xi as features, in order."""
    rng = np.random.default_rng(29 + n)
    for frame in _frames(rng, n):
        basis = _basis(kind, n, lo=1, hi=1, frame=frame if kind == "error" else None)
        code, _, _, pos, _ = _kernel_basis(basis)
        v = np.zeros(basis.xi_dim)
        for _ in range(DRAWS):
            ctx = _context(rng, n)
            kernel._xi_into(code, pos, basis.T, ctx.x, ctx.x_d, ctx.z, v)
            close(v, basis.values(ctx))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("n", "look"), [(2, None), (3, None), (3, TURN), (4, LOOK)],
                         ids=["n2", "n3", "n3-heading", "n4-lookahead"])
@pytest.mark.parametrize("shape", SHAPES[:2], ids=repr)
def test_features_and_actor_features_match_the_basis(kind, n, look, shape):
    rng = np.random.default_rng(31 + n)
    for frame in _frames(rng, n):
        # n = 4: a second-order vehicle whose barrier looks ahead; n = 3 with a heading: a unicycle's control point
        basis = _basis(kind, n, shape, frame=frame if kind != "poly_relpos" else None, look=look)
        code, exps, aexps, pos, has_barrier = _kernel_basis(basis)
        vel, tau, head, ell = _look(basis)
        assert (tau > 0) == (look is LOOK) and (head >= 0) == (look is TURN)
        pu, pa = len(aexps) + (n if basis.has_barrier else 0), len(aexps)
        work = scratch(n, 2, basis.d, 1, basis.xi_dim, pu, pa)
        phi, jx, pt, v, dv = work.hjb[:5]
        phu, dvu = work.vectors[3], work.matrices[2]
        for _ in range(DRAWS):
            ctx = _context(rng, n)
            h, dh = _hb(basis, ctx)
            kernel._features_into(code, exps, pos, vel, tau, head, ell, basis.T, ctx.x, ctx.x_d, ctx.xd_dot, ctx.z, ctx.z_dot, h, dh[0],
                                  dh[1], has_barrier, phi, jx, pt, v, dv)
            phi_ref, jx_ref, pt_ref = basis.features(ctx, (h, dh) if basis.has_barrier else None)
            close(phi, phi_ref)
            close(jx, jx_ref)
            close(pt, pt_ref)
            # from the basis input xi that _features_into left in v
            kernel._actor_features_into(code, aexps, pos, vel, tau, head, ell, kernel._rotated(basis.T), ctx.x,
                                        ctx.x_d, dh[0], dh[1], has_barrier, phu, v, dvu)
            close(phu, basis.actor_features(ctx, (h, dh) if basis.has_barrier else None))


# ------------------------------------------------------------------ HJB terms and the critic's gradient
def _spd(rng, k):
    M = rng.normal(size=(k, k))
    return M @ M.T + k * np.eye(k)


CASES = [(0, "error_barrier"), (0, "poly_relpos"), (0, "error"), (1, "error_barrier"), (2, "error"), (3, "error"),
         (4, "error_barrier"), (4, "poly_relpos"), (5, "error_barrier"), (5, "poly_relpos")]


@pytest.mark.parametrize("norm_power", [2.0, 1.5])
@pytest.mark.parametrize(("which", "kind"), CASES, ids=[f"{PLANT_IDS[w]}-{k}" for w, k in CASES])
def test_hjb_terms_and_gradient_match_the_critic(which, kind, norm_power):
    rng = np.random.default_rng(37 + which)
    plant = _plants(rng)[which]
    n, m = plant.n, plant.m
    code, wind, A, B, *_ = dyn = _dynamics(plant)
    fg = (dyn.f_fn, dyn.g_fn)
    Q, R_inv = _spd(rng, n), np.linalg.inv(_spd(rng, m))
    for frame in _frames(rng, n):
        basis = _basis(kind, n, Box(2.0, 1.0), lo=2, hi=4 if n < 4 else 3, frame=frame if kind != "poly_relpos" else None,
                       look=plant.barrier_point())
        kc, exps, _, pos, has_barrier = _kernel_basis(basis)
        vel, tau, head, ell = _look(basis)
        d = basis.d
        work = scratch(n, m, d, 1, basis.xi_dim, 1, 1)
        grad, gphi, rg = np.zeros(d), np.zeros((d, m)), np.zeros(m)
        for _ in range(DRAWS):
            ctx = _context(rng, n)
            W, u_ff, h_tot = rng.normal(size=d), rng.normal(size=m), rng.uniform(0.0, 2.0)
            h, dh = _hb(basis, ctx)
            terms = hjb_terms(basis, plant, ctx, Q, R_inv, u_ff, h_tot, (h, dh) if basis.has_barrier else None)
            grad_ref, e_ref = critic_gradient(W, terms, norm_power)
            rg_ref = -2.0 * greedy_control(W, terms, R_inv)
            e = kernel._hjb_into(W, kc, exps, pos, (vel, tau, head, ell), basis.T, ctx.x, ctx.x_d, ctx.xd_dot, ctx.z, ctx.z_dot, h, dh[0],
                                 dh[1], has_barrier, h_tot, u_ff, Q, R_inv, code, fg, wind, A, B, norm_power, work.hjb,
                                 grad, gphi, rg)
            size = max(1.0, abs(float(e_ref)))
            close(e, e_ref, size)
            close(grad, grad_ref)
            close(gphi, terms.gphi)
            close(rg, rg_ref)


@pytest.mark.parametrize("r", [2, 3, 4])
def test_eig_floor_matches_the_projection(r):
    """Both branches: P already above the floor (the Cholesky test; W untouched) and below it (clipped)."""
    rng = np.random.default_rng(r)
    quad = np.array([(k, i, j) for k, (i, j) in enumerate((i, j) for i in range(r) for j in range(i, r))],
                    dtype=np.int64)
    d = len(quad) + 1   # and a barrier weight the projection leaves alone
    P, L = np.zeros((4, 4)), np.zeros((4, 4))
    clipped = 0
    for _ in range(DRAWS):
        W = rng.normal(size=d) + np.where([i == j for _, i, j in quad] + [False], 1.0, 0.0)
        ref = eig_floor_projection(W, quad, 0.5)
        got = W.copy()
        kernel._eig_floor_into(got, quad, 0.5, r, P, L)
        close(got, ref)
        assert got[-1] == W[-1]
        clipped += not np.array_equal(ref, W)
    assert 0 < clipped < DRAWS


# ------------------------------------------------------------------ the contract itself
TESTED = {"_f_into", "_g_into", "_dynamics_into", "_integrate_inplace", "_rk4_inplace", "_ipow", "_monomials",
          "_safe_set", "_safe_set_hessian", "_nominal_into", "_point", "_cutoff", "_barrier", "_qp_filter", "_cbf_rows_into", "_clearance", "_rotated",
          "_frame_error_into", "_frame_jacobian", "_xi_into", "_features_into", "_actor_features_into", "_hjb_into",
          "_eig_floor_into", "advance"}   # advance: the whole-run agreement tests in tests/test_kernel.py


def test_every_compiled_helper_names_its_twin_and_is_compared_with_it():
    compiled = {name for name, obj in vars(kernel).items() if hasattr(obj, "py_func")}
    assert compiled == TESTED
    for name in compiled:
        assert "numpy twin: " in (getattr(kernel, name).__doc__ or ""), name


def test_the_kernel_unpacks_its_arguments_under_their_fields_names():
    """kernel.advance gets each named tuple as a plain tuple and unpacks it by position: the names it unpacks into
    must be the fields, in order (a reordered field would otherwise be read as its neighbour)."""
    tree = ast.parse(inspect.getsource(kernel.advance.py_func).lstrip())
    unpacked = {node.value.id: [t.id for t in node.targets[0].elts] for node in ast.walk(tree)
                if isinstance(node, ast.Assign) and isinstance(node.value, ast.Name)
                and isinstance(node.targets[0], ast.Tuple)}
    types = {"loop": Loop, "grids": Grids, "dynamics": Dynamics, "learner": Learner, "scene": Scene, "rules": Rules,
             "out": Buffers, "work": Scratch}
    assert list(inspect.signature(kernel.advance.py_func).parameters) == ["k0", "k_stop", *types]
    for arg, cls in types.items():
        assert unpacked[arg] == list(cls._fields), arg
