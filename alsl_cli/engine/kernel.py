"""The step compiled with numba: the same step as `numpy_engine.NumpyEngine` (Eq. 14-16, 21-22, 25-28).

It runs the built-in plants, user plants whose f and g compile (kernel code -1: `userplant.compile_plant`, their
compiled f and g handed over as first-class function values) and the bases until the next event (task switch,
selection due, divergence, chunk end).

Both engines see the same precomputed grids (reference, feedforward, obstacle motions, extrapolation draws) and
raise the same events; tests/test_kernel.py checks that whole runs agree to 1e-9, and tests/test_twins.py checks
every helper here against the numpy function it re-implements (its "numpy twin", named in its docstring).
Everything here is scalar loops over tiny arrays, which is what numba compiles well: about 2-3 µs per step against
~300 µs for the numpy step. The module is over 600 lines because it is one subject, the compiled step.

Compile time: a run compiles a copy of this file with the switches below set for its plant, basis and controller
(`variants.kernel_for`), so numba types and lowers the branches that run only (measured in docs/BENCHMARKS.md);
this file itself, every switch on, serves the twins' tests and $ALSL_KERNEL=generic. numba inlines a helper
marked inline="always" at every call site and types and lowers every copy again (the engine compiles with the
linear-copy inliner of `compiling`), so only the helpers on the step's hot path are inlined, each at one call site
(`_hjb_into` serves the current state and the extrapolation states from one loop; the actor reuses the critic's
basis input); the others (the monomials, the obstacles' safe sets, barriers and clearances, the filter and its
rows, the frame products, RK4) are real calls, compiled once each and cached by numba beside `advance`. `advance`
returns in one place: numba deletes every live variable at each way out of the loop (a hundred statements each).
Inlining `_hjb_into` or `_actor_features_into` matters for the step (a call with their hundreds
of flattened array fields costs more than their work); the scalar helpers' calls do not.
"""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit
from numba.core.errors import NumbaExperimentalFeatureWarning

from alsl_cli.engine.state import EVENT_DIVERGED, EVENT_NONE, EVENT_SELECT, EVENT_SWITCH

__all__ = ["advance"]

# a user plant's f and g reach the kernel as first-class function values (`numba_engine.Dynamics.f_fn`), a numba
# feature it calls experimental and says so at every compilation of a helper that takes them
warnings.filterwarnings("ignore", message="First-class function type feature is experimental",
                        category=NumbaExperimentalFeatureWarning)


# ---- switches: the branches this copy compiles (engine/variants.py)
# kernel.py itself compiles every branch (the numpy twins' tests call its helpers). A run's engine loads a generated
# copy of this file in which variants.py sets the switches below for the run's plant, basis and controller; numba
# prunes a branch under a False global before typing it, so a run compiles its own plant's and controller's code
# only (compile time). The runtime arguments still select among the branches a copy keeps.
PLANT_USER = True                # kernel code -1: a user plant's compiled f and g
PLANT_UAV = True                 # 0
PLANT_LINEAR = True              # 1
PLANT_EQ29 = True                # 2
PLANT_VL2010 = True              # 3
PLANT_DOUBLE_INTEGRATOR = True   # 4
PLANT_UNICYCLE = True            # 5
RELPOS = True                    # the poly_relpos basis (Learner.kind 2)
HEADING = True                   # a barrier point ahead along a heading (Dynamics.head >= 0)
EXTRAPOLATION = True             # Bellman-error extrapolation states (K > 0)
AHEAD = True                     # extrapolation states on the coming encounter (a lead > 0)
NOMINAL = True                   # the nominal law (Rules.nominal)
SHIELD = True                    # the CBF-QP filter (Rules.shield)
EIG_FLOOR = True                 # the eigenvalue floor of the quadratic error weights (critic.floor_form=eigen)
WRAPPERS = True                  # the helpers callable from Python (the twins' tests); a copy's: from advance only
# ---- end of switches
# the plant switch of each kernel code (Plant.kernel_code)
PLANT_SWITCHES = {-1: "PLANT_USER", 0: "PLANT_UAV", 1: "PLANT_LINEAR", 2: "PLANT_EQ29", 3: "PLANT_VL2010",
                  4: "PLANT_DOUBLE_INTEGRATOR", 5: "PLANT_UNICYCLE"}
# every plant but the planar UAV (Euler, exact for its constant f and g) is integrated with RK4
RK4 = PLANT_USER or PLANT_LINEAR or PLANT_EQ29 or PLANT_VL2010 or PLANT_DOUBLE_INTEGRATOR or PLANT_UNICYCLE


@njit(cache=True, inline="always")
def _f_into(code, fg, x, params, A, out):
    """The drift f(x) into out, for the plant of kernel code `code` (params: its parameters, A: the linear plant's).

    params: the planar UAV's wind, the double integrator's [drag] (the unicycle's f is 0), a user plant's theta.
    fg: (f, g), a user plant's compiled f and g (code -1, `userplant.compile_plant`; dummies for the others).
    numpy twin: alsl_cli.model.plants.Plant.f (PlanarUAV, Linear, Eq29, VL2010, DoubleIntegrator, Unicycle, a user
    plant's f).
    """
    n = x.shape[0]
    if PLANT_USER and code == -1:
        fg[0](x, params, out)
    elif PLANT_UNICYCLE and code == 5:
        for i in range(n):
            out[i] = 0.0
    elif PLANT_DOUBLE_INTEGRATOR and code == 4:
        speed = np.sqrt(x[2] * x[2] + x[3] * x[3])
        out[0] = x[2]
        out[1] = x[3]
        out[2] = -params[0] * speed * x[2]
        out[3] = -params[0] * speed * x[3]
    elif PLANT_UAV and code == 0:
        for i in range(n):
            out[i] = params[i]
    elif PLANT_LINEAR and code == 1:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += A[i, j] * x[j]
            out[i] = s
    elif PLANT_EQ29 and code == 2:
        out[0] = -x[0] + 0.5 * x[1] * x[1]
        out[1] = -0.6 * x[1] * x[1]
    elif PLANT_VL2010:   # code 3
        c = np.cos(2.0 * x[0]) + 2.0
        out[0] = -x[0] + x[1]
        out[1] = -0.5 * x[0] - 0.5 * x[1] * (1.0 - c * c)


@njit(cache=True, inline="always")
def _g_into(code, fg, x, params, B, out):
    """The input matrix g(x) into out (B: the constant g of the planar UAV, the linear plant, the double integrator).

    The unicycle's (code 5) g = [[cos x2, 0], [sin x2, 0], [0, 1]]; a user plant's (code -1) fg[1](x, params).
    numpy twin: alsl_cli.model.plants.Plant.g.
    """
    if PLANT_USER and code == -1:
        fg[1](x, params, out)
        return
    const = code <= 1 or code == 4
    # explicit loops: numba's slice assignment costs more than these tiny copies
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = B[i, j] if const else 0.0
    if PLANT_UNICYCLE and code == 5:
        out[0, 0] = np.cos(x[2])
        out[1, 0] = np.sin(x[2])
        out[2, 1] = 1.0
    elif (PLANT_EQ29 or PLANT_VL2010) and not const:
        out[1, 0] = 1.2 if code == 2 else np.cos(2.0 * x[0]) + 2.0


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _dynamics_into(code, fg, x, u, params, A, B, gbuf, out):
    """x' = f(x) + g(x) u into out (Eq. 1; gbuf: an (n, m) scratch).

    numpy twin: alsl_cli.model.plants.Plant.dynamics.
    """
    _f_into(code, fg, x, params, A, out)
    _g_into(code, fg, x, params, B, gbuf)
    for i in range(x.shape[0]):
        for j in range(u.shape[0]):
            out[i] += gbuf[i, j] * u[j]


@njit(cache=True, inline="always")
def _integrate_inplace(code, fg, x, u, dt, params, A, B, gbuf, k1, k2, k3, k4, tmp):
    """One fixed step in place: Euler for the planar UAV (exact: constant f and g), classic RK4 otherwise.

    numpy twin: alsl_cli.model.plants.integrate.
    """
    n = x.shape[0]
    if PLANT_UAV and code == 0:
        for i in range(n):
            s = params[i]
            for j in range(u.shape[0]):
                s += B[i, j] * u[j]
            x[i] += dt * s
        return
    if RK4:
        _rk4_inplace(code, fg, x, u, dt, params, A, B, gbuf, k1, k2, k3, k4, tmp)


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _rk4_inplace(code, fg, x, u, dt, params, A, B, gbuf, k1, k2, k3, k4, tmp):
    """One classic RK4 step in place (k1..k4, tmp: scratch): a real call, not inlined into `advance` (compile time).

    numpy twin: alsl_cli.model.plants.integrate (the RK4 branch).
    """
    n = x.shape[0]
    _dynamics_into(code, fg, x, u, params, A, B, gbuf, k1)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * dt * k1[i]
    _dynamics_into(code, fg, tmp, u, params, A, B, gbuf, k2)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * dt * k2[i]
    _dynamics_into(code, fg, tmp, u, params, A, B, gbuf, k3)
    for i in range(n):
        tmp[i] = x[i] + dt * k3[i]
    _dynamics_into(code, fg, tmp, u, params, A, B, gbuf, k4)
    for i in range(n):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


IPOW_LOOP_MAX = 64   # the largest integer exponent _ipow multiplies out; the configs' are a few (box_p 8, norm_power 2)


@njit(cache=True, inline="always")
def _ipow(v, e):
    """v ** e for an integer e >= 0 by repeated multiplication (libm's pow is slow on some arguments).

    An exponent above IPOW_LOOP_MAX goes to pow instead: `critic.norm_power=1e14` or `barrier.box_p=1e14` would
    otherwise loop 1e14 times inside a compiled chunk, where neither SIGINT nor SIGTERM is seen.
    numpy twin: numpy.power with an integer exponent (equal to rounding: the products are taken in another order).
    """
    if e > IPOW_LOOP_MAX:
        return v ** float(e)
    r = 1.0
    for _ in range(e):
        r *= v
    return r


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _monomials(z, exps, phi, jac, offset):
    """phi[offset + k] = prod z^exps[k]; jac[offset + k, :] its gradient in z.

    A real call: compiled once for its two call sites, the critic's and the actor's features.

    numpy twin: alsl_cli.model.basis.monomials and alsl_cli.model.basis.monomials_jacobian.
    """
    d, nv = exps.shape
    for k in range(d):
        val = 1.0
        for i in range(nv):
            val *= _ipow(z[i], exps[k, i])
        phi[offset + k] = val
        for i in range(nv):
            e = exps[k, i]
            if e == 0:
                jac[offset + k, i] = 0.0
                continue
            g = e * _ipow(z[i], e - 1)
            for j in range(nv):
                if j != i:
                    g *= _ipow(z[j], exps[k, j])
            jac[offset + k, i] = g


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _safe_set(rx, ry, shape, hx, hy, scale, p):
    """b and db/dr at r = (rx, ry) (shape 0 disk, 1 superellipse box; hx, hy, scale: `Shape.geometry`).

    numpy twin: alsl_cli.model.barrier.safe_set (the shape's own `safe_set`).
    Scalars only: numba reference-counts every array view, which would cost more than this whole function.
    """
    if shape == 0:
        b = rx * rx + ry * ry - hx * hx
        dbx, dby = 2.0 * rx, 2.0 * ry
    else:
        ux, uy = rx / hx, ry / hy
        ax, ay = abs(ux), abs(uy)
        pi = int(p)
        if pi == p:
            # integer p: powers by multiplication; libm's pow is slow on some arguments
            axp1, ayp1 = _ipow(ax, pi - 1), _ipow(ay, pi - 1)
        else:
            axp1, ayp1 = ax ** (p - 1.0), ay ** (p - 1.0)
        S = max(axp1 * ax + ayp1 * ay, 1e-300)
        s2 = np.exp(np.log(S) * (2.0 / p))
        coef = 2.0 * s2 / S
        b = scale * (s2 - 1.0)
        sx = 1.0 if ux > 0 else (-1.0 if ux < 0 else 0.0)
        sy = 1.0 if uy > 0 else (-1.0 if uy < 0 else 0.0)
        dbx = scale * coef * axp1 * sx / hx
        dby = scale * coef * ayp1 * sy / hy
    return b, dbx, dby


@njit(cache=True, inline="always")
def _cutoff(delta, on, off):
    """The sensing cut-off c(delta) (1 up to on, 0 from off, C1 smooth between) and dc/ddelta.

    numpy twin: alsl_cli.model.barrier._cutoff.
    """
    tau = min(max((delta - on) / (off - on), 0.0), 1.0)
    c = 1.0 - 3.0 * tau * tau + 2.0 * tau * tau * tau
    dc = (-6.0 * tau + 6.0 * tau * tau) / (off - on) if (delta > on and delta < off) else 0.0
    return c, dc


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _barrier(rx, ry, shape, hx, hy, scale, p, gain, eps, on, off, linear):
    """h = k c(delta) / max(b, eps), dh/dr and b at r = (rx, ry): the reciprocal barrier of Eq. 5 with the cut-off.

    linear: below eps h's tangent at eps continued (else clamped at k c / eps).
    numpy twin: alsl_cli.model.barrier.barrier.
    """
    b, dbx, dby = _safe_set(rx, ry, shape, hx, hy, scale, p)
    L = np.sqrt(scale)
    root = np.sqrt(max(b + scale, 1e-12))
    delta = root - L
    c, dc = _cutoff(delta, on, off)
    bb = max(b, eps)
    if linear and b <= eps:
        inv = (2.0 - b / eps) / eps
        dh_db = gain * dc / (2.0 * root) * inv - gain * c / (eps * eps)
        return gain * c * inv, dh_db * dbx, dh_db * dby, b
    h = gain * c / bb
    dh_db = gain * dc / (2.0 * root) / bb
    if b > eps:
        dh_db -= gain * c / (bb * bb)
    return h, dh_db * dbx, dh_db * dby, b


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _qp_filter(u, A, c, nq, m, best, trial, G, rhs):
    """Argmin |u - u_nom|^2 s.t. A u >= c in place on u, for m <= 2 inputs (active sets of size 1 and 2; THEORY.md §11).

    Returns False (u unchanged) when no point satisfies every constraint; best, trial, G, rhs: scratch.
    numpy twin: alsl_cli.model.shield.qp_filter.
    """
    feas = True
    for q in range(nq):
        s = 0.0
        for j in range(m):
            s += A[q, j] * u[j]
        if s < c[q] - 1e-10:
            feas = False
    if feas:
        return True
    best_cost = np.inf
    for size in range(1, min(m, nq) + 1):
        for q1 in range(nq):
            for q2 in range(q1 + 1 if size == 2 else q1, (nq if size == 2 else q1 + 1)):
                if size == 1:
                    aa = 0.0
                    au = 0.0
                    for j in range(m):
                        aa += A[q1, j] * A[q1, j]
                        au += A[q1, j] * u[j]
                    if abs(aa) < 1e-14:
                        continue
                    lam = (c[q1] - au) / aa
                    if lam < -1e-10:
                        continue
                    for j in range(m):
                        trial[j] = u[j] + lam * A[q1, j]
                else:
                    for a in range(2):
                        qa = q1 if a == 0 else q2
                        r = c[qa]
                        for j in range(m):
                            r -= A[qa, j] * u[j]
                        rhs[a] = r
                        for b in range(2):
                            qb = q1 if b == 0 else q2
                            g = 0.0
                            for j in range(m):
                                g += A[qa, j] * A[qb, j]
                            G[a, b] = g
                    det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
                    if abs(det) < 1e-14:
                        continue
                    l1 = (G[1, 1] * rhs[0] - G[0, 1] * rhs[1]) / det
                    l2 = (G[0, 0] * rhs[1] - G[1, 0] * rhs[0]) / det
                    if l1 < -1e-10 or l2 < -1e-10:
                        continue
                    for j in range(m):
                        trial[j] = u[j] + l1 * A[q1, j] + l2 * A[q2, j]
                ok = True
                for q in range(nq):
                    s = 0.0
                    for j in range(m):
                        s += A[q, j] * trial[j]
                    if s < c[q] - 1e-9 * (1.0 + abs(c[q])):
                        ok = False
                if ok:
                    cost = 0.0
                    for j in range(m):
                        cost += (trial[j] - u[j]) ** 2
                    if cost < best_cost:
                        best_cost = cost
                        for j in range(m):
                            best[j] = trial[j]
    if best_cost == np.inf:
        return False
    for j in range(m):
        u[j] = best[j]
    return True


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _safe_set_hessian(rx, ry, shape, hx, hy, scale, p):
    """d^2 b / dr^2 at r = (rx, ry) as (H_xx, H_xy, H_yy) (shape 0 disk, 1 superellipse box).

    numpy twin: alsl_cli.model.barrier.safe_set_hessian (the shape's own `safe_set_hessian`).
    """
    if shape == 0:
        return 2.0, 0.0, 2.0
    ux, uy = rx / hx, ry / hy
    ax, ay = abs(ux), abs(uy)
    S = max(ax**p + ay**p, 1e-300)
    sx = 1.0 if ux > 0 else (-1.0 if ux < 0 else 0.0)
    sy = 1.0 if uy > 0 else (-1.0 if uy < 0 else 0.0)
    a_x, a_y = ax ** (p - 1.0) * sx / hx, ay ** (p - 1.0) * sy / hy
    c1 = (2.0 - p) * S ** (2.0 / p - 2.0)
    c2 = (p - 1.0) * S ** (2.0 / p - 1.0)
    return (2.0 * scale * (c1 * a_x * a_x + c2 * ax ** (p - 2.0) / (hx * hx)), 2.0 * scale * c1 * a_x * a_y,
            2.0 * scale * (c1 * a_y * a_y + c2 * ay ** (p - 2.0) / (hy * hy)))


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _point(x, pos, vel, tau, head, ell):
    """The barrier point q(x) = p + tau v (+ l [cos theta, sin theta] when head >= 0) as (qx, qy).

    vel, tau: the velocity components and the look-ahead (tau = 0: none); head, ell: the heading component and
    the offset l (head = -1: none).
    numpy twin: alsl_cli.model.barrier.BarrierPoint.point.
    """
    qx, qy = x[pos[0]] + tau * x[vel[0]], x[pos[1]] + tau * x[vel[1]]
    if HEADING and head >= 0:
        qx += ell * np.cos(x[head])
        qy += ell * np.sin(x[head])
    return qx, qy


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _cbf_rows_into(code, fg, x, params, A, B, pos, vel, order, head, ell, zs, z_dots, z_ddots, shapes, halves, scales,
                   box_p, gamma, f, gbuf, A_s, c_s):
    """Rows A_s (Q, m) and bounds c_s (Q,) of the CBF constraints A_s u >= c_s at the state x (THEORY.md §11).

    order 1: b' >= -gamma b, on the position, or (head >= 0) on the control point q = p + l [cos, sin] of the
    heading x[head] (J_q g: the position rows plus l [-sin, cos] times the heading row); order 2 (p' = x[vel]):
    the higher-order CBF with alpha_1 = alpha_2 = gamma.
    zs, z_dots, z_ddots: the obstacles' positions, velocities, accelerations; halves, scales: the filter's safe
    sets; f, gbuf: scratch. A real call, not inlined into `advance` (compile time): only the shielded methods run it.
    numpy twin: alsl_cli.model.shield.cbf_constraints.
    """
    _f_into(code, fg, x, params, A, f)
    _g_into(code, fg, x, params, B, gbuf)
    px, py = x[pos[0]], x[pos[1]]
    jx, jy = 0.0, 0.0
    if order == 1 and HEADING and head >= 0:
        # the control point and its Jacobian's heading column l [-sin, cos]
        jx, jy = -ell * np.sin(x[head]), ell * np.cos(x[head])
        px, py = px + ell * np.cos(x[head]), py + ell * np.sin(x[head])
    for q in range(shapes.shape[0]):
        rx, ry = px - zs[q, 0], py - zs[q, 1]
        bs, dbx, dby = _safe_set(rx, ry, shapes[q], halves[q, 0], halves[q, 1], scales[q], box_p)
        if order == 1 and HEADING and head >= 0:
            for j in range(A_s.shape[1]):
                A_s[q, j] = (dbx * (gbuf[pos[0], j] + jx * gbuf[head, j])
                             + dby * (gbuf[pos[1], j] + jy * gbuf[head, j]))
            c_s[q] = -gamma * bs - (dbx * (f[pos[0]] + jx * f[head] - z_dots[q, 0])
                                    + dby * (f[pos[1]] + jy * f[head] - z_dots[q, 1]))
            continue
        if order == 1:
            for j in range(A_s.shape[1]):
                A_s[q, j] = dbx * gbuf[pos[0], j] + dby * gbuf[pos[1], j]
            c_s[q] = -gamma * bs - (dbx * (f[pos[0]] - z_dots[q, 0]) + dby * (f[pos[1]] - z_dots[q, 1]))
            continue
        hxx, hxy, hyy = _safe_set_hessian(rx, ry, shapes[q], halves[q, 0], halves[q, 1], scales[q], box_p)
        wx, wy = x[vel[0]] - z_dots[q, 0], x[vel[1]] - z_dots[q, 1]
        for j in range(A_s.shape[1]):
            A_s[q, j] = dbx * gbuf[vel[0], j] + dby * gbuf[vel[1], j]
        curv = hxx * wx * wx + 2.0 * hxy * wx * wy + hyy * wy * wy
        drift = dbx * (f[vel[0]] - z_ddots[q, 0]) + dby * (f[vel[1]] - z_ddots[q, 1])
        c_s[q] = -curv - drift - 2.0 * gamma * (dbx * wx + dby * wy) - gamma * gamma * bs


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _nominal_into(code, fg, x, xd, uff, gain, params, B, pos, vel, order, gbuf, u):
    """The plant's own tracking law into u: u_ff - K e (order 1), the critically damped PD (order 2).

    Order 2: u = u_ff + g_v^-1 (-K^2 e_p - 2 K e_v), g_v the velocity rows of g (2 x 2). The unicycle (code 5,
    params = [l]): the control-point law u = M(theta)^-1 (M(theta_d) u_ff - K (q - q_d)).
    numpy twin: alsl_cli.model.plants.Plant.nominal (Unicycle.nominal).
    """
    if PLANT_UNICYCLE and code == 5:
        ell = params[0]
        c, s = np.cos(x[2]), np.sin(x[2])
        cd, sd = np.cos(xd[2]), np.sin(xd[2])
        vx = cd * uff[0] - ell * sd * uff[1] - gain * ((x[0] + ell * c) - (xd[0] + ell * cd))
        vy = sd * uff[0] + ell * cd * uff[1] - gain * ((x[1] + ell * s) - (xd[1] + ell * sd))
        u[0] = c * vx + s * vy
        u[1] = (-s * vx + c * vy) / ell
        return
    if order == 1:
        for a in range(u.shape[0]):
            u[a] = uff[a] - gain * (x[a] - xd[a])
        return
    _g_into(code, fg, x, params, B, gbuf)
    ax = -gain * gain * (x[pos[0]] - xd[pos[0]]) - 2.0 * gain * (x[vel[0]] - xd[vel[0]])
    ay = -gain * gain * (x[pos[1]] - xd[pos[1]]) - 2.0 * gain * (x[vel[1]] - xd[vel[1]])
    g00, g01, g10, g11 = gbuf[vel[0], 0], gbuf[vel[0], 1], gbuf[vel[1], 0], gbuf[vel[1], 1]
    det = g00 * g11 - g01 * g10
    u[0] = uff[0] + (g11 * ax - g01 * ay) / det
    u[1] = uff[1] + (-g10 * ax + g00 * ay) / det


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _clearance(rx, ry, shape, ex, ey, agent_radius):
    """Edge-to-edge distance between the agent's disk and the obstacle (half extents ex, ey) at r = (rx, ry), m.

    numpy twin: alsl_cli.model.obstacles.clearance (the shape's own `clearance`).
    """
    if shape == 0:
        return np.sqrt(rx * rx + ry * ry) - ex - agent_radius
    qx, qy = abs(rx) - ex, abs(ry) - ey
    outside = np.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2)
    inside = min(max(qx, qy), 0.0)
    return outside + inside - agent_radius


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _rotated(T):
    """Whether the task frame T is not the identity (the world frame skips the frame products: none in the step).

    numpy twin: not numpy.array_equal(T, numpy.eye(n)).
    """
    n = T.shape[0]
    for i in range(n):
        for j in range(n):
            if T[i, j] != (1.0 if i == j else 0.0):
                return True
    return False


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _frame_error_into(T, x, xd, v):
    """v = T (x - x_d): a real call, kept out of the inlined step (compile time).

    numpy twin: (x - x_d) @ T.T, the monomials' input in alsl_cli.model.basis.Basis.features.
    """
    n = x.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += T[i, j] * (x[j] - xd[j])
        v[i] = s


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _frame_jacobian(jx, T, rows, row):
    """jx[:rows] <- jx[:rows] T in place (d/dx of monomials of T e = J(T e) T); row: an n-scratch.

    numpy twin: monomials_jacobian(T e) @ T in alsl_cli.model.basis.Basis.features.
    """
    n = T.shape[0]
    for k in range(rows):
        for i in range(n):
            a = 0.0
            for j in range(n):
                a += jx[k, j] * T[j, i]
            row[i] = a
        for i in range(n):
            jx[k, i] = row[i]


@njit(cache=True, inline="always")
def _xi_into(kind, pos, T, x, xd, z, v):
    """The basis input xi into v: T e with e = x - x_d (T: the task's frame), for poly_relpos [e ; p - z] (THEORY.md §4).

    numpy twin: the monomials' argument in alsl_cli.model.basis.Basis.features.
    """
    n = x.shape[0]
    if kind != 2 and _rotated(T):
        _frame_error_into(T, x, xd, v)
        return
    for i in range(n):
        v[i] = x[i] - xd[i]
    if RELPOS and kind == 2:
        v[n] = x[pos[0]] - z[0]
        v[n + 1] = x[pos[1]] - z[1]


@njit(cache=True, inline="always")
def _features_into(kind, exps, pos, vel, tau, head, ell, T, x, xd, xdd, z, zd, h, dhx, dhy, has_barrier, phi, jx, pt,
                   v, dv):
    """phi, Jx = dphi/dx and phi_t into the given buffers (THEORY.md §4; v, dv: scratch).

    h, dhx, dhy: the task barrier and its gradient in the barrier point q = x[pos] + tau x[vel] (+ l [cos, sin]
    of the heading x[head] when head >= 0; z, zd: the obstacle's point and its velocity).
    numpy twin: alsl_cli.model.basis.Basis.features.
    """
    n = x.shape[0]
    dp = exps.shape[0]
    _xi_into(kind, pos, T, x, xd, z, v)
    # one call site of the inlined _monomials (poly_relpos: its Jacobian in xi into dv, then mapped to x)
    _monomials(v, exps, phi, dv if (RELPOS and kind == 2) else jx, 0)
    if RELPOS and kind == 2:
        for k in range(dp):
            s = 0.0
            for i in range(n):
                jx[k, i] = dv[k, i]
                s -= dv[k, i] * xdd[i]
            jx[k, pos[0]] += dv[k, n]
            jx[k, pos[1]] += dv[k, n + 1]
            pt[k] = s - dv[k, n] * zd[0] - dv[k, n + 1] * zd[1]
        return
    if _rotated(T):
        _frame_jacobian(jx, T, dp, dv[0])
    for k in range(dp):
        s = 0.0
        for i in range(n):
            s -= jx[k, i] * xdd[i]
        pt[k] = s
    if has_barrier:
        for i in range(n):
            jx[dp, i] = 0.0
        phi[dp] = h
        jx[dp, pos[0]] = dhx
        jx[dp, pos[1]] = dhy
        jx[dp, vel[0]] += tau * dhx
        jx[dp, vel[1]] += tau * dhy
        if HEADING and head >= 0:
            jx[dp, head] += dhx * (-ell * np.sin(x[head])) + dhy * (ell * np.cos(x[head]))
        pt[dp] = -(dhx * zd[0] + dhy * zd[1])


@njit(cache=True, inline="always")
def _actor_features_into(kind, aexps, pos, vel, tau, head, ell, rotated, x, xd, dhx, dhy, has_barrier, out, v, dv):
    """The actor features phi_u into `out`, from the basis input xi in v as `_features_into` left it (dv: scratch).

    xi is the critic's and the actor's (THEORY.md §4), so it is computed once per state (compile time: one inlined
    copy of `_xi_into` less); in a rotated task frame (`rotated`: `_rotated(T)`, once per call of `advance`) the
    actor's monomials are of the world-frame error e = x - x_d (its control is a world-frame vector), so v is
    overwritten with e.
    numpy twin: alsl_cli.model.basis.Basis.actor_features.
    """
    n = x.shape[0]
    pa = aexps.shape[0]
    if kind != 2 and rotated:
        for i in range(n):
            v[i] = x[i] - xd[i]
    _monomials(v, aexps, out, dv, 0)
    if has_barrier and kind != 2:
        # dh/dx = dh/dq J_q: nonzero at the position, (looking ahead) velocity and (turning) heading components only
        for i in range(n):
            out[pa + i] = 0.0
        out[pa + pos[0]] = dhx
        out[pa + pos[1]] = dhy
        out[pa + vel[0]] += tau * dhx
        out[pa + vel[1]] += tau * dhy
        if HEADING and head >= 0:
            out[pa + head] += dhx * (-ell * np.sin(x[head])) + dhy * (ell * np.cos(x[head]))


@njit(cache=True, inline="always")
def _hjb_into(W, kind, exps, pos, look, T, x, xd, xdd, z, zd, h, dhx, dhy, has_barrier, h_tot, uff, Q, Rinv, code, fg,
              params, A, B, norm_power, wk, grad, gphi, rg):
    """e_HJB of Eq. 14 (returned), the normalised gradient of Eq. 16 (into grad), Jx g and R^-1 g^T Jx^T W.

    Jx g goes into gphi, R^-1 g^T Jx^T W into rg.

    look = (vel, tau, head, ell): the barrier point (`_point`; one tuple: Python passes at most 30 arguments on
    the stack, and numba cannot inline a call made with more). wk = (phi, jx, pt, v, dv, f, gbuf, s0, gw): scratch
    buffers.
    numpy twin: alsl_cli.model.critic.hjb_terms and alsl_cli.model.critic.critic_gradient (rg: -2 greedy_control).
    """
    phi, jx, pt, v, dv, f, gbuf, s0, gw = wk
    vel, tau, head, ell = look
    _features_into(kind, exps, pos, vel, tau, head, ell, T, x, xd, xdd, z, zd, h, dhx, dhy, has_barrier, phi, jx, pt, v,
                   dv)
    _f_into(code, fg, x, params, A, f)
    _g_into(code, fg, x, params, B, gbuf)
    n, m = gbuf.shape
    d = phi.shape[0]
    for i in range(n):
        for j in range(m):
            f[i] += gbuf[i, j] * uff[j]
    for k in range(d):
        s = pt[k]
        for i in range(n):
            s += jx[k, i] * f[i]
        s0[k] = s
        for j in range(m):
            g = 0.0
            for i in range(n):
                g += jx[k, i] * gbuf[i, j]
            gphi[k, j] = g
    for j in range(m):
        g = 0.0
        for k in range(d):
            g += gphi[k, j] * W[k]
        gw[j] = g
    wmw = 0.0
    for a in range(m):
        r = 0.0
        for b in range(m):
            r += Rinv[a, b] * gw[b]
        rg[a] = r
        wmw += gw[a] * r
    r0 = h_tot
    for i in range(n):
        ei = x[i] - xd[i]
        for j in range(n):
            r0 += ei * Q[i, j] * (x[j] - xd[j])
    ws0 = 0.0
    for k in range(d):
        ws0 += W[k] * s0[k]
    ehjb = r0 + ws0 - 0.25 * wmw
    ss = 0.0
    for k in range(d):
        mw = 0.0
        for j in range(m):
            mw += gphi[k, j] * rg[j]
        grad[k] = s0[k] - 0.5 * mw
        ss += grad[k] * grad[k]
    ki = int(norm_power)
    scale = ehjb / (_ipow(1.0 + ss, ki) if ki == norm_power else (1.0 + ss) ** norm_power)
    for k in range(d):
        grad[k] *= scale
    return ehjb


@njit(cache=True, _nrt=False, no_cpython_wrapper=not WRAPPERS, no_cfunc_wrapper=not WRAPPERS)
def _eig_floor_into(W, quad, eig_floor, r, P, L):
    """Keep the quadratic error weights' matrix at eigenvalues >= eig_floor, in place in W (critic.floor_form=eigen).

    numpy twin: critic.eig_floor_projection. P and L are (n, n) scratch, r the matrix's size. A Cholesky factor of
    P - eig_floor I settles the usual case; where it fails, cyclic Jacobi rotations (no allocation: the kernel runs
    without numba's runtime) give the eigenvalues in P's diagonal and the vectors in L, and the eigenvalues below
    the floor are raised to it. The projected matrix is unique, whichever eigenvectors a repeated value gets.
    """
    for a in range(r):
        for b in range(r):
            P[a, b] = 0.0
    for q in range(quad.shape[0]):
        k, i, j = quad[q, 0], quad[q, 1], quad[q, 2]
        v = W[k] if i == j else 0.5 * W[k]
        P[i, j] = v
        P[j, i] = v
    ok = True
    for j in range(r):
        s = P[j, j] - eig_floor
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if s <= 0.0:
            ok = False
            break
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, r):
            t = P[i, j]
            for p in range(j):
                t -= L[i, p] * L[j, p]
            L[i, j] = t / L[j, j]
    if ok:
        return
    for a in range(r):
        for b in range(r):
            L[a, b] = 1.0 if a == b else 0.0
    scale = 0.0
    for a in range(r):
        for b in range(r):
            scale += P[a, b] * P[a, b]
    for _ in range(100):
        off = 0.0
        for a in range(r):
            for b in range(a + 1, r):
                off += P[a, b] * P[a, b]
        if off <= 1e-32 * scale:
            break
        for p in range(r - 1):
            for q in range(p + 1, r):
                if P[p, q] == 0.0:
                    continue
                theta = (P[q, q] - P[p, p]) / (2.0 * P[p, q])
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for a in range(r):   # columns p, q
                    apq, aqq = P[a, p], P[a, q]
                    P[a, p] = c * apq - sn * aqq
                    P[a, q] = sn * apq + c * aqq
                for a in range(r):   # rows p, q
                    apq, aqq = P[p, a], P[q, a]
                    P[p, a] = c * apq - sn * aqq
                    P[q, a] = sn * apq + c * aqq
                for a in range(r):
                    vp, vq = L[a, p], L[a, q]
                    L[a, p] = c * vp - sn * vq
                    L[a, q] = sn * vp + c * vq
    low = P[0, 0]
    for c in range(1, r):
        low = min(low, P[c, c])
    if low >= eig_floor:
        return
    for q in range(quad.shape[0]):
        k, i, j = quad[q, 0], quad[q, 1], quad[q, 2]
        v = 0.0
        for c in range(r):
            v += L[i, c] * max(P[c, c], eig_floor) * L[j, c]
        W[k] = v if i == j else 2.0 * v


@njit(cache=True, _nrt=False, no_cfunc_wrapper=True)
def advance(k0, k_stop, loop, grids, dynamics, learner, scene, rules, out, work):
    """Run steps k0..k_stop-1 of the online law (THEORY.md §7) in place on one state; stop early at an event.

    Compiled without numba's reference counting (_nrt=False): nothing here allocates (the scratch buffers come
    from `numba_engine.scratch`), and the counting of the arrays handed to the inlined helpers cost more than the
    step itself. Each argument after k_stop is a plain tuple holding one named tuple's fields in order, unpacked
    below under the fields' names (the named tuples document them; `numba_engine.pack` builds the fixed ones).

    numpy twin: alsl_cli.engine.numpy_engine.NumpyEngine.advance.

    Parameters
    ----------
    k0, k_stop : int
        The steps to run.
    loop : tuple
        `numba_engine.Loop`: the state (x, W, Wu, updated in place) and its task (frame, obstacle, start,
        selection, bank size, consolidation pull).
    grids : tuple
        `state.Grids`, one state's (no batch axes).
    dynamics : tuple
        `numba_engine.Dynamics`: the plant.
    learner : tuple
        `numba_engine.Learner`: the bases, the cost and the update laws.
    scene : tuple
        `numba_engine.Scene`: the obstacles' shapes, safe sets and barrier, the filter's safe sets.
    rules : tuple
        `numba_engine.Rules`: the time step, the events and the controller.
    out : tuple
        `state.Buffers`, one state's (no batch axes): what each step records.
    work : tuple
        `numba_engine.Scratch`: the scratch buffers.

    Returns
    -------
    k : int
        The step to continue from (after divergence: the step after the one that broke a bound).
    event : int
        EVENT_NONE, EVENT_SWITCH, EVENT_SELECT or EVENT_DIVERGED (`state`).
    candidate : int
        The obstacle switched to, else the current one.
    """
    x, W, Wu, frame, cur, start, selected, n_bank, cons_A, cons_c = loop
    rotated = _rotated(frame)   # the task frame is fixed within a call (a switch is an event that returns)
    t, X_d, Xd_dot, U_ff, Z, Zd, Zdd, DE, DP, lead, sched = grids
    code, params, A, B, vel, tau, order, head, ell, f_fn, g_fn = dynamics
    look = (vel, tau, head, ell)
    fg = (f_fn, g_fn)
    (kind, exps, aexps, pos, has_barrier, Q, R_inv, critic_rate, actor_rate, norm_power, floor_idx, floors,
     semi_implicit, u_max, quad, eig_floor) = learner
    (shapes, halves, scales, extents, agent_radius, box_p, gain, eps, sense_on, sense_off, linear, shield_halves,
     shield_scales) = scene
    (dt, switch, hysteresis, probe_steps, consolidate, diverge_error, diverge_weight, nominal, shield, nominal_gain,
     cbf_gamma) = rules
    xs, us, ehjb, bq, cq, Wall, infeasible = out
    per_obstacle, hjb, vectors, matrices, qp = work
    nq = shapes.shape[0]
    n = x.shape[0]
    m = U_ff.shape[1]
    d = W.shape[0]
    K = DE.shape[1]
    pu = Wu.shape[0]
    hq, dhxq, dhyq, bvals, cvals = per_obstacle
    wk = hjb
    (grad, gext, Wn, phu, uh, u, xe, xde, k1, k2, k3, k4, tmp, z, zd, xd, xdd, uff, gsum, rgp, rg,
     ze, zde, xdde, uffe) = vectors
    gphi, gp, dvu, gbuf, pq, lq = matrices
    rq = 0   # the size of the quadratic error weights' matrix (critic.floor_form=eigen)
    for j in range(quad.shape[0]):
        rq = max(rq, quad[j, 1] + 1, quad[j, 2] + 1)
    A_s, c_s, qbest, qtrial, qG, qrhs = qp
    # one way out of the loop and one return (an event sets running and skips the rest of its step)
    k, event, cand_end = k0, EVENT_NONE, cur
    running = k0 < k_stop
    while running:
        px, py = x[pos[0]], x[pos[1]]
        # the barrier point q = p + tau v (+ l [cos, sin] of the heading) relative to the obstacle's point z + tau z'
        # (tau = 0, no heading: p - z)
        qx, qy = _point(x, pos, vel, tau, head, ell)
        for q in range(nq):
            cvals[q] = _clearance(px - Z[k, q, 0], py - Z[k, q, 1], shapes[q], extents[q, 0], extents[q, 1],
                                  agent_radius)
            hq[q], dhxq[q], dhyq[q], bvals[q] = _barrier(qx - (Z[k, q, 0] + tau * Zd[k, q, 0]),
                                                         qy - (Z[k, q, 1] + tau * Zd[k, q, 1]), shapes[q],
                                                         halves[q, 0], halves[q, 1], scales[q], box_p, gain, eps,
                                                         sense_on, sense_off, linear)
        # ---- task detection (a scenario without obstacles has no tasks)
        if nq == 0:
            pass
        elif switch == 0:
            cand = 0
            for q in range(1, nq):
                if cvals[q] < cvals[cand]:
                    cand = q
            if cur < 0 or (cand != cur and cvals[cand] < cvals[cur] - hysteresis):
                event, cand_end, running = EVENT_SWITCH, cand, False
                continue
        else:
            cand = sched[k]
            if cand != cur:
                event, cand_end, running = EVENT_SWITCH, cand, False
                continue
        if consolidate and (not selected) and n_bank > 0 and k - start >= probe_steps and k - start >= 2:
            event, running = EVENT_SELECT, False
            continue
        h_tot = 0.0
        for q in range(nq):
            h_tot += hq[q]
        # copy this step's context into buffers (views would be reference-counted at every use); without a current
        # obstacle (only in a scenario without obstacles) there is no barrier and z = 0
        hc, hxc, hyc = 0.0, 0.0, 0.0
        for i in range(2):
            z[i] = 0.0
            zd[i] = 0.0
        if cur >= 0:
            hc, hxc, hyc = hq[cur], dhxq[cur], dhyq[cur]
            for i in range(2):
                z[i] = Z[k, cur, i] + tau * Zd[k, cur, i]
                zd[i] = Zd[k, cur, i] + tau * Zdd[k, cur, i]
        for i in range(n):
            xd[i] = X_d[k, i]
            xdd[i] = Xd_dot[k, i]
        for a in range(m):
            uff[a] = U_ff[k, a]
        # the K Bellman-error extrapolation states, then the current state (j = -1), through one call site of
        # _hjb_into: each inlined copy of it costs seconds of compilation. The extrapolation states write their own
        # buffers (gext, gp, rgp); the current state comes last, so the basis input it leaves in wk[3] is the
        # actor's below.
        e_now = 0.0
        for i in range(d):
            gsum[i] = 0.0
        for jj in range(K + 1):
            j = jj if jj < K else -1
            if j < 0:
                xj, xdj, xddj, zj, zdj, uffj = x, xd, xdd, z, zd, uff
                hj, hxj, hyj, htj = hc, hxc, hyc, h_tot
                gj, gphij, rgj = grad, gphi, rg
            elif EXTRAPOLATION:
                kk = k + lead[k, j]
                if AHEAD and lead[k, j] != 0:
                    # a state of the coming encounter: the reference and obstacle lead[k, j] steps on, the
                    # current error carried (simulate.ahead_context)
                    if kk > t.shape[0] - 1:
                        kk = t.shape[0] - 1
                    for i in range(n):
                        xe[i] = X_d[kk, i] + (x[i] - xd[i]) + DP[k, j, i] + DE[k, j, i]
                        xde[i] = X_d[kk, i] + DP[k, j, i]
                        xdde[i] = Xd_dot[kk, i]
                    for i in range(2):
                        ze[i] = Z[kk, cur, i] + tau * Zd[kk, cur, i] if cur >= 0 else 0.0
                        zde[i] = Zd[kk, cur, i] + tau * Zdd[kk, cur, i] if cur >= 0 else 0.0
                    for a in range(m):
                        uffe[a] = U_ff[kk, a]
                else:
                    for i in range(n):
                        xe[i] = x[i] + DP[k, j, i] + DE[k, j, i]
                        xde[i] = xd[i] + DP[k, j, i]
                        xdde[i] = xdd[i]
                    for i in range(2):
                        ze[i] = z[i]
                        zde[i] = zd[i]
                    for a in range(m):
                        uffe[a] = uff[a]
                hj, hxj, hyj = 0.0, 0.0, 0.0
                if cur >= 0:
                    qxe, qye = _point(xe, pos, vel, tau, head, ell)
                    hj, hxj, hyj, _ = _barrier(qxe - ze[0], qye - ze[1], shapes[cur], halves[cur, 0], halves[cur, 1],
                                               scales[cur], box_p, gain, eps, sense_on, sense_off, linear)
                xj, xdj, xddj, zj, zdj, uffj = xe, xde, xdde, ze, zde, uffe
                htj = hj
                gj, gphij, rgj = gext, gp, rgp
            e_j = _hjb_into(W, kind, exps, pos, look, frame, xj, xdj, xddj, zj, zdj, hj, hxj, hyj, has_barrier, htj, uffj,
                            Q, R_inv, code, fg, params, A, B, norm_power, wk, gj, gphij, rgj)
            if j < 0:
                e_now = e_j
            else:
                for i in range(d):
                    gsum[i] += gext[i]
        if K > 0:
            for i in range(d):
                grad[i] = (grad[i] + gsum[i]) / (1 + K)
        # ---- critic (Eq. 16 + consolidation, Eq. 22)
        for i in range(d):
            if semi_implicit:
                Wn[i] = ((W[i] - dt * critic_rate * grad[i] + dt * critic_rate * cons_c[i])
                         / (1.0 + dt * critic_rate * cons_A[i]))
            else:
                Wn[i] = W[i] - dt * critic_rate * (grad[i] + cons_A[i] * W[i] - cons_c[i])
        for j in range(floor_idx.shape[0]):
            if Wn[floor_idx[j]] < floors[j]:
                Wn[floor_idx[j]] = floors[j]
        if EIG_FLOOR:
            if rq > 0:
                _eig_floor_into(Wn, quad, eig_floor, rq, pq, lq)
        # ---- actor (Eq. 25-28); the greedy control is -1/2 rg
        _actor_features_into(kind, aexps, pos, vel, tau, head, ell, rotated, x, xd, dhxq[cur], dhyq[cur], has_barrier,
                             phu, wk[3], dvu)
        nrm = 1.0
        for i in range(pu):
            nrm += phu[i] * phu[i]
        un = 0.0
        for a in range(m):
            s = 0.0
            for i in range(pu):
                s += Wu[i, a] * phu[i]
            uh[a] = s
            un += s * s
        sat = min(1.0, u_max / max(np.sqrt(un), 1e-300))
        for a in range(m):
            u[a] = uff[a] + uh[a] * sat
            ea = uh[a] + 0.5 * rg[a]
            for i in range(pu):
                Wu[i, a] -= dt * actor_rate * phu[i] / nrm * ea
        if NOMINAL and nominal:
            _nominal_into(code, fg, x, xd, uff, nominal_gain, params, B, pos, vel, order, gbuf, u)
        if SHIELD and shield:
            # CBF-QP filter over every obstacle: grad b_q . (f_p + g_p u - z_q') >= -gamma b_q
            _cbf_rows_into(code, fg, x, params, A, B, pos, vel, order, head, ell, Z[k], Zd[k], Zdd[k], shapes, shield_halves, shield_scales, box_p,
                           cbf_gamma, wk[5], gbuf, A_s, c_s)
            infeasible[k] = not _qp_filter(u, A_s, c_s, nq, m, qbest, qtrial, qG, qrhs)
        # ---- record (state and weights before the update, as the numpy reference)
        for i in range(n):
            xs[k, i] = x[i]
        for a in range(m):
            us[k, a] = u[a]
        ehjb[k] = e_now
        for q in range(nq):
            bq[k, q] = bvals[q]
            cq[k, q] = cvals[q]
        for i in range(d):
            Wall[k, i] = W[i]
            W[i] = Wn[i]
        if k < t.shape[0] - 1:
            _integrate_inplace(code, fg, x, u, dt, params, A, B, gbuf, k1, k2, k3, k4, tmp)
        ok = True
        err = 0.0
        for i in range(n):
            ok = ok and np.isfinite(x[i])
            err += (x[i] - xd[i]) ** 2
        for i in range(d):
            ok = ok and np.isfinite(W[i]) and abs(W[i]) <= diverge_weight
        k += 1
        running = k < k_stop
        if (not ok) or np.sqrt(err) > diverge_error:
            event, running = EVENT_DIVERGED, False
    return k, event, cand_end
