"""One driver for every scene: `simulate(params, scene, solver) -> Result`.

The GSH state is `(u_r, u_a, rho, eps_r, eps_a[, T_g])`: principal elastic strains,
density, total (natural) strains `int v dt` and, when the scene keeps it, the granular
temperature; a hypoplastic scene's is `(sigma_r, sigma_a, e, eps_r, eps_a)`. Both go
through the same mixed control (`control.solve_mixed`) and time stepping.
It is integrated with diffrax in units of its initial scale, so that one relative
tolerance means the same for every component. Nothing here raises inside `jit`: the
`Result` carries a `Status` and the first output index at which it applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import partial

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix
from jax import Array
from jax.typing import ArrayLike

from . import energy, hypoplastic, rates
from .control import solve_mixed, solve_velocity
from .params import Params
from .scenes import Scene, expand, reduce
from .status import Status
from .transport import Tg_stationary

SOLVERS = ("rk4", "tsit5", "kvaerno5", "kvaerno5-fixed")


@dataclass(frozen=True)
class SolverConfig:
    """Static solver choice.

    - `rk4`: classical Runge-Kutta, `substeps` equal steps per output interval, in a
      `lax.scan`; the control's Newton is warm-started from the previous step. Explicit:
      for reduced (stationary-`T_g`), non-stiff scenes.
    - `tsit5`: adaptive explicit (diffrax), `rtol`/`atol` on the scaled state.
    - `kvaerno5`: adaptive implicit (diffrax), for the stiff dynamic `T_g` equation.
    - `kvaerno5-fixed`: implicit with `substeps` equal steps per output interval.

    Explicit solvers on a dynamic-`T_g` scene are refused: through the stiff `T_g` equation
    their gradients were measured to be wrong (tests/test_gradients.py).
    """

    name: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-9
    substeps: int = 1
    max_steps: int = 100_000
    newton_iters: int | None = None  # None: the law's own (NEWTON_ITERS)

    def __post_init__(self) -> None:
        if self.name not in SOLVERS:
            raise ValueError(f"unknown solver '{self.name}' (choose from {', '.join(SOLVERS)})")
        traced = not isinstance(self.rtol, int | float)  # a tolerance sweep passes arrays
        if not traced and not (0 < self.rtol < 1 and self.atol > 0):
            raise ValueError("rtol must be in (0, 1) and atol positive")
        if self.substeps < 1 or (self.newton_iters is not None and self.newton_iters < 1):
            raise ValueError("substeps and newton_iters must be at least 1")

    def with_rtol(self, rtol) -> SolverConfig:
        """The same solver at relative tolerance `rtol` and `atol = rtol / 1000` (the state is
        scaled to order one); `rtol` may be traced (tolerance sweeps)."""
        return replace(self, rtol=rtol, atol=rtol * 1e-3)

    @property
    def fixed(self) -> bool:
        return self.name in ("rk4", "kvaerno5-fixed")

    @property
    def implicit(self) -> bool:
        return self.name.startswith("kvaerno")


# Newton iterations of the control per solve: GSH's condition is smooth; hypoplasticity's
# `|D|` term has a kink at the isotropic start, where 4 iterations from the previous stage
# left the last correction at 3e-2 of `|v|` in drained extension (6 converge, measured)
NEWTON_ITERS = {"gsh": 4, "hypoplastic": 6}


def newton_iters(solver: SolverConfig, scene: Scene) -> int:
    """The solver's Newton iterations, or the scene's law's default."""
    if solver.newton_iters is not None:
        return solver.newton_iters
    return NEWTON_ITERS["hypoplastic" if scene.terms.hypoplastic else "gsh"]


MAX_STRAIN_STEP = 2e-3  # rk4 step in strain: q within ~2e-5 of a tight solution (bench forward)
# undrained: loose specimens pass through low p', where the relaxation rates of the friction
# variants grow as 1/Delta. At 2e-3 RK4 met its stability limit (Status.STIFF) at p' of
# 24 kPa on KFS TMU5 next to the posterior mode of kfs-undrained-hardening, a -inf wall on
# one side of the mode along 7 of 10 coordinates (before the stiff check: a runaway to q of
# GPa); at 5e-4 the limit lies near 3 kPa (it scales as p'^(2/3)) and the potential is finite
# along every coordinate there, at 2.7 times the cost of a potential
MAX_STRAIN_STEP_UNDRAINED = 5e-4
# oedometric: unloading is stiff (at the joint KFS MAP of hardening_nD sigma_a halves within
# 8e-4 of strain, the first interval after the turn). At one step per output interval
# (7-8e-4) RK4 failed its step check there (Status.STIFF) on OE7 and OE11, and the plastic
# hold froze the rest of the curve at the turn: a jump of 10 in the joint potential within
# 0.01-0.3 Laplace widths of the MAP (reports/kfs/laplace_scan_joint_hardening_nD.log).
# The exact curves never come near the yield edge (smallest stiffness eigenvalue 7 MPa).
# At 2e-4 every oedometer test of KFS is OK there, within 2e-4 of its peak of Kvaerno5 at
# rtol 1e-9 (1e-4: 3e-5)
MAX_STRAIN_STEP_OEDOMETRIC = 2e-4


def default_solver(scene: Scene) -> SolverConfig:
    """The scene's default solver, chosen from `gsh bench accuracy` (reports/accuracy):

    - dynamic `T_g`: Kvaerno5 at rtol 1e-6, the loosest tolerance whose error is within
      1e-4 (stress) / 1e-5 (strain) on every scene;
    - stress control in both directions (cycles): Tsit5 at rtol 1e-5, the cheapest within
      those targets; RK4's warm-started control fails (flagged) where the rates pass
      through zero at a stress reversal;
    - otherwise RK4 in steps of at most `MAX_STRAIN_STEP` strain (errors 1e-7 to 1e-5
      relative in `q`, and its gradient is the exact derivative of the discrete scheme);
      undrained tests in steps of at most `MAX_STRAIN_STEP_UNDRAINED`, for stability where
      loose specimens pass through low p' (its comment), oedometric ones of at most
      `MAX_STRAIN_STEP_OEDOMETRIC`, for their stiff unloading.
    """
    if scene.terms.dynamic:
        return SolverConfig("kvaerno5", rtol=1e-6, atol=1e-9)
    if all(scene.unknown):
        return SolverConfig("tsit5", rtol=1e-5, atol=1e-8)
    step = {"undrained_triaxial": MAX_STRAIN_STEP_UNDRAINED,
            "oedometric": MAX_STRAIN_STEP_OEDOMETRIC}.get(scene.kind, MAX_STRAIN_STEP)
    return SolverConfig("rk4", substeps=max(1, math.ceil(scene.strain_step / step)))


def check_solver(scene: Scene, solver: SolverConfig) -> None:
    """Refuse combinations whose gradients are known to be wrong (outside `jit`)."""
    if scene.terms.dynamic and not solver.implicit:
        raise ValueError(
            f"solver '{solver.name}' is explicit but the scene keeps the stiff dynamic T_g "
            "equation; use 'kvaerno5' (or Tg='stationary')"
        )


class Result(eqx.Module):
    """A simulated curve at the scene's output times, soil-mechanics signs, SI units.

    `status` is the first failure met (`Status.OK` if none) and `fail_index` the first
    output index that is not valid (`n` if all are); values from there on are not to be
    used. `valid` is the mask of usable points. `fail_t` and `fail_eps_a` say where the
    failure happened (NaN if the curve is complete): the last valid state before it when
    the solver met it between output points (a singular control, non-finite rates); for
    an output point flagged `loose` or `yield` (`min_eig <= 0`), the crossing of
    `rho_lp` or of `min_eig = 0` interpolated inside the interval before it; else the
    first flagged output point. The state is held there, so the arrays stay finite.
    """

    t: Array
    eps_a: Array  # axial natural strain, compression positive
    eps_v: Array  # volumetric natural strain ln(rho/rho0), contraction positive
    q: Array  # sigma_a - sigma_r [Pa]
    p: Array  # (sigma_a + 2 sigma_r)/3 [Pa]
    e: Array  # void ratio
    T_g: Array  # granular temperature [m^2/s^2]
    Delta: Array  # elastic compression -u_ll
    u_s: Array  # elastic shear strain sqrt(u*:u*)
    min_eig: Array  # smallest eigenvalue of the stiffness [Pa] (convexity)
    status: Array
    fail_index: Array
    fail_t: Array  # [s]
    fail_eps_a: Array  # axial natural strain where it failed

    @property
    def valid(self) -> Array:
        return jnp.arange(self.t.shape[-1]) < self.fail_index[..., None]


def initial_Delta(p: Params, scene: Scene, iters: int = 5) -> Array:
    """`Delta0` with `sigma^s(u0, rho0) = p0` for isotropic `u0 = -(Delta0/3) 1`.

    Newton in `log Delta` on `log sigma^s`: exact in one step for a power law, so a few
    iterations converge for any energy; the stress is the AD-derived one. The iterations
    carry no gradient and one last step does, which gives the implicit-function derivative
    without differentiating the loop.
    """

    def log_sigma(x: Array) -> Array:
        u = -jnp.exp(x) / 3.0 * jnp.ones(3)
        s = rates.static_stress(u, scene.rho0, scene.Tg0, p, scene.terms)
        return jnp.log(jnp.maximum(jnp.sum(s) / 3.0, 1e-300))

    target = jnp.log(scene.p0)

    def newton(_, x):
        r, dr = jax.value_and_grad(log_sigma)(x)
        return x - (r - target) / jax.lax.stop_gradient(dr)

    x = jax.lax.stop_gradient(jax.lax.fori_loop(0, iters - 1, newton, jnp.log(1e-3)))
    return jnp.exp(newton(0, x))


def _unpack(y: Array, dynamic: bool):
    u = expand(y[0:2])
    T_g = y[5] if dynamic else None
    return u, y[2], T_g


# the energy's derivatives at a state, recomputed by the reverse pass instead of stored:
# kept, they were about a hundred intermediates per RK4 stage, each a residual array of
# the scan, and moving them cost more than computing them again (kfs-drained-alpha1's
# value and gradient: 5.1x its value before, 3.9x recomputed; same gradient to rounding)
_response = jax.checkpoint(energy.principal_response, static_argnums=(3, 4))


def _rates(t, y, p: Params, scene: Scene, solver: SolverConfig, guess=None):
    """State rates and the control's solution `(v2, T_g, rel_step, det, folded, response)`
    at `(t, y)` (`control.solve_mixed`); `response` is the energy's derivatives at the
    state where the control needed them (`energy.principal_response`), else None: the
    outputs reuse them instead of computing them again at every output point."""
    u, rho, T_g = _unpack(y, scene.terms.dynamic)
    response = (_response(u, rho, p, scene.terms.cap, scene.terms.exponent)
                if any(scene.unknown) else None)
    control = (*solve_velocity(t, u, rho, T_g, p, scene, newton_iters(solver, scene), guess,
                               response), response)
    v2, T_used = control[0], control[1]
    v = expand(v2)
    du = rates.elastic_strain_rate(u, v, rho, T_used, p, scene.terms)
    parts = [reduce(du), rates.density_rate(rho, v)[None], v2]
    if scene.terms.dynamic:
        parts.append(rates.Tg_rate(T_g, rho, v, p, scene.terms)[None])
    return jnp.concatenate(parts), control


def _observe(y, control, p: Params, scene: Scene):
    """Outputs and failure flags at one saved state, given the control's solution there."""
    v2, T_used, rel_step, _, folded, r = control
    u, rho, _ = _unpack(y, scene.terms.dynamic)
    if r is None:
        r = _response(u, rho, p, scene.terms.cap, scene.terms.exponent)
    sig = rates.stress(u, rho, T_used, expand(v2), p, scene.terms, pi=r.pi)
    s_r, s_a = sig[0], sig[2]
    Delta, us2 = energy.invariants(jnp.diag(u))
    min_eig = energy.min_eigenvalue_axisymmetric(r)
    out = dict(
        eps_a=-y[4], eps_v=jnp.log(rho / scene.rho0), q=s_a - s_r, p=(s_a + 2.0 * s_r) / 3.0,
        e=scene.rho_s / rho - 1.0, T_g=T_used, Delta=Delta, u_s=jnp.sqrt(us2), min_eig=min_eig,
    )
    finite = jnp.all(jnp.isfinite(y)) & jnp.all(jnp.stack([jnp.isfinite(x) for x in out.values()]))
    contact = (Delta > 0) & (rho > p.rho_lp_star) & (rho < p.rho_cp)
    # compaction (e.g. by many cycles) drives rho to rho_cp asymptotically; B(rho) diverges
    # there and the state turned non-finite at ~1e-11 (gsh bench stability, cycles_1000)
    packed = rho >= p.rho_cp * (1.0 - CLOSE_PACKING_TOL)
    # between rho*_lp and rho_lp B1 is defined but w1 is not jointly convex in (rho, Delta)
    loose = contact & (rho < p.rho_lp)
    unsolved = rel_step > CONTROL_TOL
    flags = jnp.stack([packed, ~finite, ~contact, min_eig <= 0, unsolved & ~folded, loose,
                       unsolved & folded])
    return out, flags


def _initial(p, scene: Scene) -> tuple[Array, Array, Array]:
    """Initial state, the scale of each component (so that `rtol` is meaningful for
    each: GSH's strains by `Delta0` (elastic) and by the largest total strain, `T_g` by
    its stationary value at the loading rate; hypoplasticity's stresses by `p0`), and
    whether the state was found (GSH: `sigma^s(u0) = p0` to 1e-8)."""
    vmag = jnp.max(jnp.abs(scene.v_prescribed)) + scene.program.omega * 1e-3
    eps_scale = jnp.maximum(vmag * scene.t_end, 1e-3)
    if scene.terms.hypoplastic:
        y0 = jnp.stack([scene.p0, scene.p0, scene.e0, 0.0, 0.0]).astype(jnp.float64)
        scale = jnp.stack([scene.p0, scene.p0, 1.0 + scene.e0, eps_scale, eps_scale])
        return y0, jax.lax.stop_gradient(scale), jnp.asarray(True)
    dyn = scene.terms.dynamic
    D0 = initial_Delta(p, scene)
    s0 = rates.static_stress(-D0 / 3.0 * jnp.ones(3), scene.rho0, scene.Tg0, p, scene.terms)
    found = jnp.abs(jnp.mean(s0) / scene.p0 - 1.0) <= 1e-8
    y0 = [-D0 / 3.0, -D0 / 3.0, scene.rho0, 0.0, 0.0] + ([scene.Tg0] if dyn else [])
    y0 = jnp.stack([jnp.asarray(x, jnp.float64) for x in y0])
    scale = [D0, D0, scene.rho0, eps_scale, eps_scale]
    if dyn:
        scale.append(jnp.maximum(Tg_stationary(jnp.array([0.0, 0.0, vmag]), p), 1e-30))
    return y0, jax.lax.stop_gradient(jnp.stack(scale)), found


def _hypo_rates(t, y, hp, scene: Scene, solver: SolverConfig, guess=None):
    """Hypoplasticity's state `(sigma_r, sigma_a, e, eps_r, eps_a)`: rates and control."""
    sigma, e = expand(y[0:2]), y[2]

    def law(v2: Array, linear: bool) -> tuple[Array, Array]:
        return y[0:2], reduce(hypoplastic.stress_rate(sigma, e, expand(v2), hp, linear))

    if any(scene.unknown):
        v2, rel_step, det, folded = solve_mixed(t, scene, law, newton_iters(solver, scene),
                                                guess)
    else:
        v2, rel_step, det, folded = (scene.prescribed_rate(t), jnp.zeros(()), jnp.ones(()),
                                     jnp.asarray(False))
    v = expand(v2)
    dy = jnp.concatenate([reduce(hypoplastic.stress_rate(sigma, e, v, hp)),
                          hypoplastic.void_ratio_rate(e, v)[None], v2])
    return dy, (v2, jnp.zeros(()), rel_step, det, folded, None)


def _hypo_observe(y, control, hp, scene: Scene):
    """Outputs and failure flags of a hypoplastic state (GSH's `T_g`, `Delta`, `u_s`,
    `min_eig` are 0: the model has none)."""
    rel_step, folded = control[2], control[4]
    s_r, s_a, e = y[0], y[1], y[2]
    p_mean = (s_a + 2.0 * s_r) / 3.0
    _, _, e_d = hypoplastic.limit_void_ratios(p_mean, hp)
    zero = jnp.zeros(())
    out = dict(eps_a=-y[4], eps_v=jnp.log((1.0 + scene.e0) / (1.0 + e)), q=s_a - s_r, p=p_mean,
               e=e, T_g=zero, Delta=zero, u_s=zero, min_eig=zero)
    finite = jnp.all(jnp.isfinite(y)) & jnp.all(jnp.stack([jnp.isfinite(x) for x in out.values()]))
    # tension, or a void ratio below the densest e_d(p) where f_d is undefined
    contact = (s_r > 0) & (s_a > 0)
    packed = e <= e_d
    no = jnp.asarray(False)
    flags = jnp.stack([packed, ~finite, ~contact, no, (rel_step > CONTROL_TOL) & ~folded, no,
                       (rel_step > CONTROL_TOL) & folded])
    return out, flags


CLOSE_PACKING_TOL = 1e-10
CONTROL_TOL = 1e-6  # the control's last Newton correction relative to |v| (solve_mixed)
_FLAG_STATUS = (Status.CLOSE_PACKING, Status.NONFINITE, Status.LOST_CONTACT, Status.YIELD,
                Status.CONTROL, Status.LOOSE, Status.LIMIT)
_HYPO_FLAG_STATUS = (Status.DENSEST, *_FLAG_STATUS[1:])


NEAR_SINGULAR = 0.1  # |det| of the control's Jacobian against its start's (1e-2 missed 10 Pa)


def _stage_failure(dy: Array, control, det0: Array, singular_status: int) -> Array:
    """Status of one evaluation of the rates: the control's Jacobian changed sign (or
    vanished: the controlled stiffness went singular), the rates are not finite, or the
    control did not converge, with no rates to find (`LIMIT`: Newton's iterates
    straddled a sign change of that Jacobian) or without that sign (`CONTROL`);
    `Status.OK` otherwise."""
    rel_step, det, folded = control[2], control[3], control[4]
    # Newton stalls as the controlled stiffness vanishes, a step before its sign changes
    # (a dense drained test at 10 Pa, in the short first steps): that is the yield too
    vanishing = (rel_step > CONTROL_TOL) & (jnp.abs(det) < NEAR_SINGULAR * jnp.abs(det0))
    return jnp.where(~(det * det0 > 0) | vanishing, singular_status,
                     jnp.where(~jnp.all(jnp.isfinite(dy)), Status.NONFINITE,
                               jnp.where(rel_step > CONTROL_TOL,
                                         jnp.where(folded, Status.LIMIT, Status.CONTROL),
                                         Status.OK)))


# the first output interval is stepped in FIRST_PIECES + 1 pieces of 1/32, 1/32, 1/16, ...,
# 1/2 of it: a test starts isotropic, where `hardening`'s shear relaxation is (1 + c_h)
# times its rate in shear. At c_h ~ 250 (kfs-undrained-hardening's posterior) uniform steps
# were unstable in the first step (Status.STIFF in 5 of 6 tests, a wall that gave 74
# divergences) and 30 % off in q at the first output point where they were not; the rate
# falls as 1/(1 + c_h u_s/u_c), so steps that double with time follow it. Cost: five more
# passes of the substep loop per curve
FIRST_PIECES = 5
# RK4 is stable for h*rho < 2.785 on the negative real axis (rho the fastest relaxation
# rate); flagged from 2.0 on, a margin for rates that grow within the step
STIFF_LIMIT = 2.0
# a stage difference smaller than this (in units of the scaled state) carries no estimate
STIFF_FLOOR = 1e-7
# nor may RK4's step and the midpoint rule's from the same stages (`h k2`, second order)
# differ by more than this, in units of each component's scale (`_initial`) or of its own
# size where that is larger: where a step crossed the yield edge at low p' without the
# stages seeing it (the control's determinant changed sign twice), RK4 went on to q of
# 74 MPa with status OK (a KFS prior draw); valid steps differ by 1e-4 and less
MAX_STEP_CHANGE = 0.05


def stiffness(ks: Array, h: ArrayLike) -> Array:
    """`h rho` of one RK4 step from its first three stage slopes (Hairer and Wanner's
    estimate, Solving ODEs II, IV.2): stages 2 and 3 are evaluated `h/2 (k2 - k1)` apart,
    so `rho ~ |k3 - k2| / |h/2 (k2 - k1)|`. Zero where the stages differ by less than
    `STIFF_FLOOR` of the state (no stiff component excited yet)."""
    d21 = jnp.sqrt(jnp.sum((ks[1] - ks[0]) ** 2))
    d32 = jnp.sqrt(jnp.sum((ks[2] - ks[1]) ** 2))
    seen = h * d32 > STIFF_FLOOR
    return jnp.where(seen, 2.0 * d32 / jnp.maximum(d21, 1e-300), 0.0)


def _rk4_scan(field, z0: Array, ts: Array, substeps: int, singular_status: int,
              check_stiff: bool = True):
    """Classical RK4 on the output grid; returns states and control solutions at `ts`,
    and the first failure met at any stage: `(status, time)`, `(OK, inf)` if none.

    The first stage of each interval is evaluated at an output time, so its control
    solution is the one reported there; each stage warm-starts the Newton iteration. One
    RK4 step appears once in the program (the substeps loop over it), which keeps the
    compiled gradient small. A step whose stages show a relaxation too fast for it
    (`stiffness` above `STIFF_LIMIT`), or whose result and the midpoint rule's differ by
    more than `MAX_STEP_CHANGE`, fails as `Status.STIFF`: past RK4's stability
    limit the scheme grows a fast mode by a factor of 10 and more per step, and a
    curve that went on returned stresses of 50 GPa with status OK (a loose undrained
    KFS test near liquefaction, where the friction variants' rates grow as 1/Delta).
    Every stage's control is checked (`_stage_failure`); from
    the first failing step on the state is held at its last valid value (so no NaN
    reaches the outputs or the gradient) and the failure's time is the start of that
    step, where the state is still valid.
    """
    n = ts.shape[0]
    # the last output time is one more pass of the loop with a step of zero: its first
    # stage is the control there, and the field appears in the program once (not again
    # for the end point), at the cost of one interval's stages at run time
    hs = jnp.where(jnp.arange(n) < n - 1, (ts[1] - ts[0]) / substeps, 0.0)
    # the first interval in pieces halving towards the start (FIRST_PIECES): the scan's
    # passes are pieces, and only those that start on an output time are kept
    frac = 2.0 ** -jnp.array([FIRST_PIECES, *range(FIRST_PIECES, 0, -1)], dtype=ts.dtype)
    starts = ts[0] + (ts[1] - ts[0]) * jnp.concatenate([jnp.zeros(1), jnp.cumsum(frac)[:-1]])
    passes = (jnp.concatenate([starts, ts[1:]]),
              jnp.concatenate([(ts[1] - ts[0]) * frac / substeps, hs[1:]]))
    kept = jnp.array([0, *range(FIRST_PIECES + 1, n + FIRST_PIECES)])

    c = jnp.array([0.0, 0.5, 0.5, 1.0])  # stage offsets (of h) ...
    # ... and their times, the end stages nudged inside the step: a prescribed rate that
    # changes at an output time (a turn of a strain path) is then the step's own leg
    tc = jnp.array([1e-9, 0.5, 0.5, 1.0 - 1e-9])
    w = jnp.array([1.0, 2.0, 2.0, 1.0]) / 6.0  # ... and weights

    _, aux0 = field(ts[0], z0, None)
    det0 = aux0[3]

    def rk4_step(z, guess, t, h, aux):
        def stage(i, carry):  # the stages in a loop: the field appears once in the program
            ks, guess, aux, code = carry
            k, a = field(t + tc[i] * h, z + c[i] * h * ks[jnp.maximum(i - 1, 0)], guess)
            aux = jax.tree.map(lambda new, old: jnp.where(i == 0, new, old), a, aux)
            code = jnp.where(code == Status.OK, _stage_failure(k, a, det0, singular_status),
                             code)
            return ks.at[i].set(k), a[0], aux, code

        init = (jnp.zeros((4, *z.shape), z.dtype), guess, aux, jnp.asarray(Status.OK))
        ks, guess, aux, code = jax.lax.fori_loop(0, 4, stage, init)
        dz = h * jnp.tensordot(w, ks, axes=1)
        gap = jnp.abs(dz - h * ks[1]) / jnp.maximum(jnp.abs(z), 1.0)
        stiff = jax.lax.stop_gradient((stiffness(ks, h) > STIFF_LIMIT)
                                      | jnp.any(gap > MAX_STEP_CHANGE)) & check_stiff
        code = jnp.where((code == Status.OK) & stiff, Status.STIFF, code)
        return z + dz, guess, aux, code

    def interval(carry, x):
        t_k, h = x

        def substep(i, carry):  # aux: the control at t_k, from the first stage of substep 0
            z, guess, aux, fail = carry
            z_new, guess_new, a1, code = rk4_step(z, guess, t_k + i * h, h, aux)
            aux = jax.tree.map(lambda new, old: jnp.where(i == 0, new, old), a1, aux)
            # the end point's pass (h = 0) integrates nothing: a failure there is the end
            # point's own, which its flags report (as before this pass existed)
            code = jnp.where(h > 0, code, Status.OK)
            failed = (fail[0] != Status.OK) | (code != Status.OK)
            first = (fail[0] == Status.OK) & (code != Status.OK)
            fail = (jnp.where(first, code, fail[0]), jnp.where(first, t_k + i * h, fail[1]))
            # the guess only starts Newton (no gradient): without stop_gradient the reverse
            # pass differentiated through it, twice the cost of a gradient (bench forward)
            guess = jax.lax.stop_gradient(jnp.where(failed, guess, guess_new))
            return jnp.where(failed, z, z_new), guess, aux, fail

        if substeps == 1:
            z, guess, aux, fail = substep(0, carry)
        else:
            z, guess, aux, fail = jax.lax.fori_loop(0, substeps, substep, carry)
        return (z, guess, aux, fail), (carry[0], aux)

    fail0 = (jnp.asarray(Status.OK), jnp.asarray(jnp.inf))
    (_, _, _, fail), (zs, auxs) = jax.lax.scan(interval, (z0, aux0[0], aux0, fail0), passes)
    return zs[kept], jax.tree.map(lambda a: a[kept], auxs), fail


@partial(jax.jit, static_argnums=2)
def simulate(p: Params | hypoplastic.HypoParams, scene: Scene,
             solver: SolverConfig | None = None) -> Result:
    """Integrate the scene's model along its program: the uniform GSH equations (`p` a
    `Params`), or hypoplasticity (`scene.terms.model == "hypoplastic"`, `p` a
    `HypoParams`); one driver, the law's state and rates chosen by the scene.

    Compiled once per scene structure (kind, `n`, terms) and solver; scene numbers (`p0`,
    `e0`, rates) and parameters are traced, so `jax.vmap` over `p` (or scene arrays) and
    `jax.grad` apply. `solver` defaults to `default_solver(scene)`. Raises `ValueError` at
    trace time for a refused scene/solver combination, never inside the compiled code.
    """
    solver = default_solver(scene) if solver is None else solver
    check_solver(scene, solver)
    if scene.terms.hypoplastic != isinstance(p, hypoplastic.HypoParams):
        raise ValueError(f"model '{scene.terms.model}' does not take {type(p).__name__}")
    y0, scale, init_ok = _initial(p, scene)
    rates_fn, observe_fn = (_hypo_rates, _hypo_observe) if scene.terms.hypoplastic else (
        _rates, _observe)
    # a singular control is GSH's yield (the convexity limit); hypoplasticity has no
    # energy, and there it is a limit point of the response under this control
    singular_status = Status.LIMIT if scene.terms.hypoplastic else Status.YIELD
    table = jnp.array(_HYPO_FLAG_STATUS if scene.terms.hypoplastic else _FLAG_STATUS)
    ts = scene.times
    n = scene.n

    if solver.name == "rk4":
        # the drift correction is a relaxation at rate 1/t_c: keep it inside RK4's stability
        h = scene.t_end / ((n - 1) * solver.substeps)
        scene = eqx.tree_at(lambda s: s.drift_time, scene, jnp.maximum(scene.drift_time, h))

        def field(t, z, guess):
            dy, aux = rates_fn(t, z * scale, p, scene, solver, guess)
            return dy / scale, aux

        # hypoplasticity has no relaxation that outruns the step; its bounds are flagged
        zs, control, (fail_code, fail_t) = _rk4_scan(field, y0 / scale, ts, solver.substeps,
                                                      singular_status,
                                                      not scene.terms.hypoplastic)
        ys = zs * scale
        ok = jnp.asarray(True)
        solver_status = jnp.asarray(Status.SOLVER)
        # a failing step starts at or after t_k: points up to t_k are valid, k+1 holds it
        k_stop = jnp.searchsorted(ts, fail_t, side="right")
        eps_stop = -ys[jnp.clip(k_stop, 0, n - 1), 4]
    else:
        def vf(t, z, args):
            return rates_fn(t, z * scale, p, scene, solver)[0] / scale

        det0 = rates_fn(ts[0], y0, p, scene, solver)[1][3]

        def stopped(t, z, args, **kwargs):
            # checked at every accepted step: a state that is no longer valid, or a
            # control whose Jacobian changed sign, ends the integration there
            dy, control = rates_fn(t, z * scale, p, scene, solver)
            _, flags = observe_fn(z * scale, control, p, scene)
            return jnp.any(flags) | (_stage_failure(dy, control, det0, singular_status)
                                     != Status.OK)

        method = diffrax.Kvaerno5() if solver.implicit else diffrax.Tsit5()
        if solver.fixed:
            # no step rejection: the implicit stages' Newton needs its own tolerances
            method = diffrax.Kvaerno5(root_finder=optimistix.Newton(
                rtol=solver.rtol, atol=solver.atol, norm=optimistix.max_norm))
            dt0 = scene.t_end / ((n - 1) * solver.substeps)
            controller = diffrax.ConstantStepSize()
            max_steps = (n - 1) * solver.substeps + 1
        else:
            # a given first step, 1/100 of an output interval (the controller adapts it):
            # diffrax's automatic initial step gave NaN gradients (not the values) for
            # dynamic T_g at axial rates >= 0.3/s (gsh bench stability, fast_loading)
            dt0 = scene.t_end / ((n - 1) * 100)
            controller = diffrax.PIDController(rtol=solver.rtol, atol=solver.atol)
            if scene.reversals.size:  # a step ends on every turn of a strain path
                controller = diffrax.ClipStepSizeController(controller,
                                                            jump_ts=scene.reversals)
            max_steps = solver.max_steps
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vf), method, t0=0.0, t1=scene.t_end, dt0=dt0, y0=y0 / scale,
            saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
            stepsize_controller=controller,
            max_steps=max_steps, throw=False, event=diffrax.Event(stopped),
        )
        # outputs past an event are inf; the second save is where the solve ended
        t_stop, y_stop = sol.ts[1][0], sol.ys[1][0] * scale
        ys = sol.ys[0] * scale
        ok = (sol.result == diffrax.RESULTS.successful) | (
            sol.result == diffrax.RESULTS.event_occurred)
        max_steps_hit = sol.result == diffrax.RESULTS.max_steps_reached
        solver_status = jnp.where(max_steps_hit, Status.MAX_STEPS, Status.SOLVER)
        # the state where the event ended the solve: which check failed there (a singular
        # control or lost convexity first: a step across the limit may land packed too)
        dy_s, control_s = rates_fn(t_stop, y_stop, p, scene, solver)
        _, flags_s = observe_fn(y_stop, control_s, p, scene)
        code_s = _stage_failure(dy_s, control_s, det0, singular_status)
        code_s = jnp.where((code_s == Status.OK) & ~flags_s[3], table[jnp.argmax(flags_s)],
                           jnp.where(flags_s[3], Status.YIELD, code_s))
        stopped_early = sol.result == diffrax.RESULTS.event_occurred
        fail_code = jnp.where(stopped_early, code_s, Status.OK)
        fail_t = jnp.where(stopped_early, t_stop, jnp.inf)
        # outputs from the stop on were never reached: hold the last one before it
        k_stop = jnp.where(stopped_early, jnp.sum(ts < t_stop), n)
        ys = jnp.where((jnp.arange(n) < k_stop)[:, None], ys,
                       ys[jnp.clip(k_stop - 1, 0, n - 1)])
        eps_stop = jnp.where(jnp.isfinite(y_stop[4]), -y_stop[4], -ys[k_stop - 1, 4])
        # the control at output points, warm-started from the rates the solver used there
        # would need them saved; a cold solve with more iterations is as exact
        cold = replace(solver, newton_iters=newton_iters(solver, scene) + 2)
        control = jax.vmap(lambda t, y: rates_fn(t, y, p, scene, cold)[1])(ts, ys)

    out, flags = jax.vmap(lambda y, c: observe_fn(y, c, p, scene))(ys, control)
    flags = flags.at[0, 4].set(flags[0, 4] | ~init_ok)  # no initial elastic state found
    any_flag = jnp.any(flags, axis=1)
    first = jnp.where(jnp.any(any_flag), jnp.argmax(any_flag), n)
    flag_status = table[jnp.argmax(flags[jnp.minimum(first, n - 1)])]
    status = jnp.where(first < n, flag_status, jnp.where(ok, Status.OK, solver_status))
    # a solver failure with no flagged point cannot be localised: the whole curve is invalid
    first = jnp.where(ok | (first < n), first, 0)
    i = jnp.minimum(first, n - 1)
    eps_first = jnp.where(jnp.isfinite(out["eps_a"][i]), out["eps_a"][i],
                          out["eps_a"][jnp.maximum(i - 1, 0)])
    t_first, eps_first = jnp.where(first < n, ts[i], jnp.nan), jnp.where(first < n, eps_first,
                                                                       jnp.nan)
    # the solver's own failure, met between output points, wins where it came no later
    inner = (fail_code != Status.OK) & (k_stop <= first)
    if not scene.terms.hypoplastic:
        out, t_cross, at = _held_at_crossing(out, first, jnp.where(inner, Status.OK, status),
                                             p, scene)
        t_first = jnp.where(at, t_cross, t_first)
        eps_first = jnp.where(at, out["eps_a"][-1], eps_first)  # the tail holds the crossing
    status = jnp.where(inner, fail_code, status)
    first = jnp.where(inner, k_stop, first)
    t_first, eps_first = jnp.where(inner, fail_t, t_first), jnp.where(inner, eps_stop, eps_first)
    if not (scene.terms.hypoplastic or scene.terms.exponent):
        # compiled for the seed's sqrt(Delta): a curve of any other n_D is not its energy's
        other = p.n_D != 0.5
        status = jnp.where(other, Status.EXPONENT, status)
        first = jnp.where(other, 0, first)
        t_first, eps_first = jnp.where(other, 0.0, t_first), jnp.where(other, 0.0, eps_first)
    return Result(t=ts, status=status.astype(jnp.int32), fail_index=first.astype(jnp.int32),
                  fail_t=t_first, fail_eps_a=eps_first, **out)


def _held_at_crossing(out: dict, first: Array, status: Array, p: Params,
                      scene: Scene) -> tuple[dict, Array, Array]:
    """Where a GSH curve first fails at an output point flagged `loose` (`rho` below
    `rho_lp`) or `yield` (`min_eig <= 0`): the crossing of that threshold, interpolated
    linearly between the last valid point and the flagged one, and the outputs from
    `first` on held at it.

    Holding the flagged point instead made the held curve jump by a whole output
    interval whenever the crossing passed an output point, a step in the likelihood
    of a curve continued as plastic there (`models.likelihood.PLASTIC`): next to the
    drained KFS posterior, where loose specimens dilate to `rho_lp`, NUTS met it as a
    wall of divergences. `status` is the flagged points' (OK where the solver's own
    failure came first). Returns the outputs, the crossing's time, and whether there is
    such a crossing.
    """
    n = out["eps_a"].shape[0]
    k = jnp.clip(first, 1, n - 1)
    # in void ratio (the held e is then e_lp exactly: it is interpolated like the outputs)
    margin = jnp.where(status == Status.LOOSE, scene.rho_s / p.rho_lp - 1.0 - out["e"],
                       out["min_eig"])
    m0, m1 = margin[k - 1], margin[k]
    at = (first >= 1) & (first < n) & (
        (status == Status.LOOSE) | (status == Status.YIELD)) & (m0 > 0) & (m1 <= 0)
    s = jnp.where(at, m0 / jnp.where(at, m0 - m1, 1.0), 1.0)
    tail = at & (jnp.arange(n) >= first)

    def held(x: Array) -> Array:
        x1 = jnp.where(jnp.isfinite(x[k]), x[k], x[k - 1])  # no inf * 0 in the gradient
        return jnp.where(tail, x[k - 1] + s * (x1 - x[k - 1]), x)

    ts = scene.times
    return {c: held(x) for c, x in out.items()}, ts[k - 1] + s * (ts[k] - ts[k - 1]), at
