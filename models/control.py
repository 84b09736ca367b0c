"""Mixed control: the unknown velocity-gradient components of an element test.

The controlled stresses follow their program when (docs/physics.md)

    d/dt sigma^s_i(u, rho) = d/dt target_i + (target_i - sigma^s_i)/t_c,

for each unknown direction `i`, with `sigma^s` the rate-free stress of n12 and `t_c` the
drift-correction time. The Jacobian of `sigma^s` with respect to `(u, rho)` is formed
once per call, in radial/axial components, from the stiffness that
`energy.principal_response` assembles (and a forward derivative of the variant's stress);
the condition is then a few multiplications for any `v` (no matrix products: under
`vmap` those are slow on CPU).
With `T_g` a state variable, `d_t u` and `d_t rho` are affine in `v`, so one Newton step
is exact. With the stationary `T_g(v)` of n9 (and no `P_T`, the reduced scenes) the
condition is affine in `v` at fixed `T_g` and n9 is a quadratic in `T_g` along the
solutions: closed form (`solve_stationary`), no iteration. With `P_T` kept, and for
hypoplasticity, Newton from the law's linear part (GSH: the elastic solution,
`T_g = 0`); its iterations run without gradient and one last step carries it (with its
Jacobian held constant), which gives the implicit-function derivative at convergence.

Known directions enter as rows `v_i - v_prescribed_i = 0`, so one 2x2 solve covers every
control (strain, stress, mixed). `P_T` enters through its density dependence; its
`T_g`-dependence is left to the drift term (it is `~ T_g^2`, negligible when quasi-static).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from . import energy, rates, transport
from .params import Params
from .scenes import Scene, expand, reduce
from .variants import get_variant


def elastic_stress_part(u: Array, rho: ArrayLike, p: Params, terms) -> Array:
    """`(1-alpha) pi_ij` plus the variant's stress: the part of n12 carried by `u`."""
    return _stress_of_pi(u, energy.elastic_stress(u, rho, p, terms.cap, terms.exponent), rho, p,
                         terms)


def _stress_of_pi(u: Array, pi: Array, rho: ArrayLike, p: Params, terms) -> Array:
    return (1.0 - p.alpha) * pi + get_variant(terms.model).stress(u, pi, rho, p)


def stress_part_jacobian(u: Array, rho: ArrayLike, p: Params, terms,
                         response: energy.ElasticResponse | None = None
                         ) -> tuple[Array, Array, Array]:
    """`elastic_stress_part` in (radial, axial) components and its derivatives.

    Returns `(sig2, K, k_rho)`: `K[:, j] = d sig2/d u2_j` (a radial strain acts on xx and
    yy alike) and `k_rho = d sig2/d rho`. `d pi/du = -M` and `d pi/d rho` come from the
    energy's invariant derivatives; the variant's stress is differentiated forward along
    those three tangents. `response`: `energy.principal_response` at `(u, rho)`, where the
    caller has it.
    """
    r = (energy.principal_response(u, rho, p, terms.cap, terms.exponent) if response is None
         else response)
    du = jnp.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    dpi = jnp.stack([-(r.M[0] + r.M[1]), -r.M[2], r.dpi_drho])
    drho = jnp.array([0.0, 0.0, 1.0])
    rho = jnp.asarray(rho, jnp.float64)
    sig, tangent = jax.linearize(
        lambda u_, pi_, rho_: _stress_of_pi(u_, pi_, rho_, p, terms), u, r.pi, rho)
    cols = jax.vmap(tangent)(du, dpi, drho)  # row j: the derivative along tangent j, (3, 3)
    return reduce(sig), jnp.stack([reduce(cols[0]), reduce(cols[1])], axis=1), reduce(cols[2])


def det2(J: Array) -> Array:
    """Determinant of a 2x2 matrix."""
    return J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]


def solve2(J: Array, r: Array) -> Array:
    """`J^{-1} r` for a 2x2 system by Cramer's rule (a LAPACK call costs more than the solve)."""
    return jnp.stack([J[1, 1] * r[0] - J[0, 1] * r[1], J[0, 0] * r[1] - J[1, 0] * r[0]]) / det2(J)


def _value_and_jacobian(f, x: Array) -> tuple[Array, Array]:
    """`f(x)` and its Jacobian from two forward passes (`x` has two components)."""
    r, jvp_fn = jax.linearize(f, x)
    J = jax.vmap(jvp_fn, out_axes=1)(jnp.eye(2, dtype=x.dtype))
    return r, J


def control_residual(t: ArrayLike, scene: Scene, law):
    """The control at `t` as a function of the rates: `residual(v2, *args)` is, for each
    unknown direction, `d/dt sigma - d/dt target - (target - sigma)/t_c` with `(sigma,
    d/dt sigma) = law(v2, *args)`, and `v_i - v_prescribed_i` for each known one."""
    v_known = scene.prescribed_rate(t)
    unknown = jnp.array(scene.unknown)
    target, target_rate = scene.program.target_and_rate(t)

    def residual(v2: Array, *args) -> Array:
        sig, dsig = law(v2, *args)
        ctrl = dsig - target_rate - (target - sig) / scene.drift_time
        return jnp.where(unknown, ctrl, v2 - v_known)

    return residual


NEWTON_CONVERGED = 1e-8  # a Newton correction this small (relative to |v|) ends the loop
NEWTON_EXTRA = 8  # iterations allowed beyond a law's own count before the control fails


def newton_until_converged(step, x: Array, iters: int) -> tuple[Array, Array]:
    """`iters` Newton steps `(x_new, det) = step(x)`, then more (at most `NEWTON_EXTRA`)
    until a correction is below `NEWTON_CONVERGED` of `|x|`; no gradient flows through
    them. Returns the last iterate and whether the Jacobian's determinant `det` changed
    sign between iterates.

    A sign change with no convergence means the iterates straddle a fold of the
    residual, where its Jacobian is singular: no root lies between them, and Newton
    jumps from one side to the other (a KFS drained test at its first point under
    `lode` prior draws with a large `lambda1`: the relaxation driven by `|v_s|` outweighs
    the elastic stiffness, and the radial stress falls whatever the radial rate).

    A fixed count was not enough where the rates change fast between stages (the first
    steps of a dense drained test: 3 warm-started iterations left a correction of 1e-6
    and the curve failed at its start, a cliff of thousands in the potential next to the
    posterior mode); where it is enough, the extra test changes nothing. The step's
    closed-over values (state, parameters) enter as constants without gradient, so the
    loop is a `while_loop` that reverse mode never differentiates.
    """
    f, consts = jax.closure_convert(step, x)
    consts = jax.lax.stop_gradient(consts)

    def body(carry):
        k, x, _, det_first, folded = carry
        x_new, det = f(x, *consts)
        change = jnp.max(jnp.abs(x_new - x)) / (jnp.max(jnp.abs(x_new)) + 1e-300)
        det_first = jnp.where(k == 0, det, det_first)
        return k + 1, x_new, change, det_first, folded | (det * det_first < 0)

    def more(carry):
        k, _, change, _, _ = carry
        return (k < iters) | ((change > NEWTON_CONVERGED) & (k < iters + NEWTON_EXTRA))

    x = jax.lax.stop_gradient(x)
    one = jnp.ones((), x.dtype)
    _, x, _, _, folded = jax.lax.while_loop(
        more, body, (0, x, jnp.inf * one, one, jnp.asarray(False)))
    return jax.lax.stop_gradient(x), folded


def granular_temperature(v: Array, T_g_state: ArrayLike | None, p: Params) -> Array:
    """`T_g` for the rates `v`: the state's value, or n9's stationary value if not carried."""
    return transport.Tg_stationary(v, p) if T_g_state is None else jnp.asarray(T_g_state)


def solve_mixed(
    t: ArrayLike,
    scene: Scene,
    law,
    newton_iters: int = 4,
    guess: Array | None = None,
    affine: bool = False,
) -> tuple[Array, Array, Array, Array]:
    """The velocity gradient `(v_r, v_a)` that satisfies the scene's control, for any law.

    `law(v2, linear)` returns the (radial, axial) stress and its rate for the rates `v2`
    (the stress may depend on them: GSH's `P_T` at the stationary `T_g`); `linear=True`
    asks for the law's linear part (GSH: the elastic response, `T_g = 0`; hypoplasticity:
    without the `|D|` term), whose root starts the Newton iteration. An `affine` law (GSH
    with `T_g` a state) is solved by one step. `guess` (e.g. the previous step's
    solution) replaces the linear starting point; a warm start then takes
    `newton_iters - 1` (at least 2).
    Returns `(v2, step, det, folded)`: `step` is the size of the last Newton correction
    relative to `|v|`, the convergence measure (0 up to round-off for an affine
    condition); `det` the determinant of the control's Jacobian there (1 with no unknown
    rate). Its sign is the material's: it passes through zero where the controlled
    stiffness goes singular, at the convexity limit (yield), which the integrator reports
    as such. `folded`: the determinant changed sign between Newton's iterates, so where
    `step` shows no convergence, no rates satisfy the control (a limit point of the
    law under this control; `newton_until_converged`), not a slow iteration.
    """
    v_known = scene.prescribed_rate(t)
    unknown = jnp.array(scene.unknown)
    residual = control_residual(t, scene, law)

    def step(v2: Array, linear: bool, with_det: bool = False):
        # J carries no gradient: at convergence (r = 0) the step's derivative is then
        # exactly the implicit-function one, -J^{-1} dr/dtheta, and the reverse pass does
        # not differentiate the Jacobian (second derivatives of the stiffness)
        r, J = _value_and_jacobian(lambda x: residual(x, linear), v2)
        J = jax.lax.stop_gradient(J)
        return v2 - solve2(J, r), det2(J)

    v2 = jnp.where(unknown, 0.0, v_known)
    folded = jnp.asarray(False)
    if affine:
        v_prev = jax.lax.stop_gradient(step(v2, False)[0])
    else:
        if guess is None:
            v2 = jax.lax.stop_gradient(step(v2, True)[0])  # the linear law's solution
        else:
            v2 = jax.lax.stop_gradient(jnp.where(unknown, guess, v_known))
        iters = newton_iters if guess is None else max(2, newton_iters - 1)
        v_prev, folded = newton_until_converged(lambda x: step(x, False), v2, iters - 1)
    v_new, det = step(v_prev, False)
    scale = jnp.max(jnp.abs(v_new)) + 1e-300
    return v_new, jnp.max(jnp.abs(v_new - v_prev)) / scale, det, folded


def solve_stationary(
    t: ArrayLike,
    scene: Scene,
    stress_rate,
    p: Params,
) -> tuple[Array, Array, Array, Array, Array]:
    """The control with n9's stationary `T_g`, solved in closed form.

    `stress_rate(v2, T_g)` is affine in the rates `v2` and in `T_g` (no `P_T`: the
    relaxation rates are `T_g` times functions of the state, the variants' reversible
    terms linear in `v`), so the control is `J v + g T_g + c = 0`, and its rates are
    `v(T_g) = v_c + T_g v_g`. n9 with n13 asks `gamma1 T_g^2 + gamma0 T_g = S(v)`, with
    `S` n8's production (a quadratic form of `v`, `transport.Tg_source_form`): along
    `v(T_g)` a quadratic in `T_g`,

        (gamma1 - S_gg) T_g^2 + (gamma0 - 2 S_cg) T_g - S_cc = 0,

    `S_xy = S(v_x, v_y)`. Its root `T_g = 2 S_cc / (B + sqrt(B^2 + 4 A S_cc))` is the
    one continuous with the elastic solution `T_g = 0`, and the only non-negative one
    that keeps the sign of the control's determinant: with `A > 0` it is the only
    non-negative root; with `A < 0` the other lies beyond the fold, where the full
    Jacobian's determinant `det(J) sqrt(disc) / (2 gamma1 T_g + gamma0)` has changed sign.
    Where no non-negative root exists (the discriminant is negative, or `B <= 0`), no
    rates satisfy the control: a limit point of the law (the fold that Newton's iterates
    straddled before, `newton_until_converged`). The gradient is the closed form's own,
    the implicit-function derivative of the control exactly. (The closed form without
    gradient and one Newton step from its root to carry it, as `solve_mixed` does, was
    measured too, on `gsh bench forward`'s curve: the extra evaluation of the residual
    cost the forward pass 40 % and saved 4-9 % of a value and gradient, to the same
    gradient to 11 digits.)

    Returns `(v2, T_g, step, det, folded)` as `solve_velocity`: `step` 0 where solved and
    `inf` where not; `det = det(J)`, the controlled stiffness at fixed `T_g`, whose sign
    is that of the full Jacobian at the root and which vanishes at the convexity limit.
    """
    residual = control_residual(t, scene, stress_rate)
    zero = jnp.zeros(2, jnp.float64)
    c, tangent = jax.linearize(residual, zero, jnp.zeros((), jnp.float64))
    cols = jax.vmap(tangent)(jnp.eye(3, 2, dtype=zero.dtype), jnp.eye(3, dtype=zero.dtype)[:, 2])
    J, g = cols[:2].T, cols[2]
    v_c, v_g = -solve2(J, c), -solve2(J, g)
    Vc, Vg = expand(v_c), expand(v_g)
    A = p.gamma1 - transport.Tg_source_form(Vg, Vg, p)
    B = p.gamma0 - 2.0 * transport.Tg_source_form(Vc, Vg, p)
    S_cc = transport.Tg_source_form(Vc, Vc, p)
    disc = B * B + 4.0 * A * S_cc
    real = disc >= 0
    den = B + jnp.sqrt(jnp.where(real, disc, 0.0))
    solved = real & (den > 0)
    T_g = jnp.where(solved, 2.0 * S_cc / jnp.where(solved, den, 1.0), 0.0)
    return v_c + T_g * v_g, T_g, jnp.where(solved, 0.0, jnp.inf), det2(J), ~solved


def solve_velocity(
    t: ArrayLike,
    u: Array,
    rho: ArrayLike,
    T_g_state: ArrayLike | None,
    p: Params,
    scene: Scene,
    newton_iters: int = 4,
    guess: Array | None = None,
    response: energy.ElasticResponse | None = None,
) -> tuple[Array, Array, Array, Array, Array]:
    """GSH's control: `solve_mixed` with the rate of `sigma^s(u, rho)` (module docstring).

    Returns `(v2, T_g, step, det, folded)`. `response`: the energy's derivatives at the
    state (`energy.principal_response`), where the caller has them.
    """
    terms = scene.terms
    if not any(scene.unknown):
        v2 = scene.prescribed_rate(t)
        return (v2, granular_temperature(expand(v2), T_g_state, p), jnp.zeros(()),
                jnp.ones(()), jnp.asarray(False))
    a = rates.effective_a(p, terms)
    sig_e, K, k_rho = stress_part_jacobian(u, rho, p, terms, response)

    def stress_rate(v2: Array, T_g: ArrayLike) -> tuple[Array, Array]:
        v = expand(v2)
        du = reduce(rates.elastic_strain_rate(u, v, rho, T_g, p, terms))
        drho = rates.density_rate(rho, v)
        sig, dsig = sig_e, K[:, 0] * du[0] + K[:, 1] * du[1] + k_rho * drho
        if terms.P_T:
            P_T, dPT_drho = jax.value_and_grad(energy.P_T, argnums=1)(T_g, rho, p, a)
            sig, dsig = sig + P_T, dsig + dPT_drho * drho
        return sig, dsig

    if T_g_state is None and not terms.P_T:
        return solve_stationary(t, scene, stress_rate, p)

    def law(v2: Array, linear: bool) -> tuple[Array, Array]:
        linear = linear and T_g_state is None
        T_g = jnp.asarray(0.0) if linear else granular_temperature(expand(v2), T_g_state, p)
        return stress_rate(v2, T_g)

    v2, rel_step, det, folded = solve_mixed(t, scene, law, newton_iters, guess,
                                            affine=T_g_state is not None)
    return v2, granular_temperature(expand(v2), T_g_state, p), rel_step, det, folded
