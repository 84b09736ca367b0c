"""Element tests (scenes) as data: control arrays, a loading program, the kept terms.

A triaxial element test has two independent principal directions, radial `r` (xx = yy)
and axial `a` (zz). A scene says, per direction, whether the velocity gradient is
prescribed or unknown; unknown components are found each step so that the controlled
stress follows its program (docs/physics.md). Control matrices, `?` unknown:

    drained_triaxial      [?,0,0] [0,?,0] [0,0,-r]   sigma_rr = p0 held
    undrained_triaxial    [r/2,0,0] [0,r/2,0] [0,0,-r]   isochoric
    isotropic_compression [-r,0,0] [0,-r,0] [0,0,-r]
    oedometric            [0,0,0] [0,0,0] [0,0,-r]
    cyclic_triaxial       [?,0,0] [0,?,0] [0,0,?]   P(t), q(t) of 5.3g

(`r` the axial rate magnitude; extension flips the signs). A strain-controlled scene may
reverse its prescribed rates at given times (`reversals`: an unload-reload loop in an
oedometer, `make_scene(..., eps_path=...)`). One driver, `simulate`, runs them all.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .terms import Terms

KINDS = (
    "drained_triaxial",
    "undrained_triaxial",
    "isotropic_compression",
    "oedometric",
    "cyclic_triaxial",
)

# The cheapest accurate terms per scene (docs/physics.md): monotonic laboratory tests
# are slow against the T_g relaxation, so T_g is stationary; stress cycles are not (the
# seed: "T_g oscillates and never has time to grow to its stationary value").
DEFAULT_TERMS: dict[str, Terms] = {
    "drained_triaxial": Terms(Tg="stationary", P_T=False, viscous=False),
    "undrained_triaxial": Terms(Tg="stationary", P_T=False, viscous=False),
    "isotropic_compression": Terms(Tg="stationary", P_T=False, viscous=False),
    "oedometric": Terms(Tg="stationary", P_T=False, viscous=False),
    # the seed: T_g does not reach its stationary value under small cycles. Measured at
    # 0.1 Hz and default parameters, stationary T_g is within 7e-5 strain over 3 cycles at
    # 1/390 of the cost (reports/accuracy); a choice for the user, not the default
    "cyclic_triaxial": Terms(Tg="dynamic", P_T=True, viscous=True),
}


def expand(x2: Array) -> Array:
    """(radial, axial) -> principal 3-vector (xx, yy, zz) = (r, r, a)."""
    return jnp.stack([x2[0], x2[0], x2[1]])


def reduce(x3: Array) -> Array:
    """Principal 3-vector -> (radial, axial), taking xx as the radial component."""
    return jnp.stack([x3[0], x3[2]])


class Program(eqx.Module):
    """Stress targets `c + s(t) (A cos(omega t) + B sin(omega t))` per direction [Pa].

    `s(t)` ramps the amplitudes in smoothly over `ramp_time` (`sin^2`), so a cycle starts
    from the isotropic initial state without a jump in the target.
    """

    c: Array
    A: Array
    B: Array
    omega: Array
    ramp_time: Array

    def target(self, t: ArrayLike) -> Array:
        x = jnp.clip(t / jnp.maximum(self.ramp_time, 1e-300), 0.0, 1.0)
        s = jnp.where(self.ramp_time > 0, jnp.sin(0.5 * jnp.pi * x) ** 2, 1.0)
        return self.c + s * (self.A * jnp.cos(self.omega * t) + self.B * jnp.sin(self.omega * t))

    def target_and_rate(self, t: ArrayLike) -> tuple[Array, Array]:
        return jax.jvp(self.target, (jnp.asarray(t, float),), (jnp.asarray(1.0, float),))


class Scene(eqx.Module):
    """One element test. Arrays are traced (differentiable); the rest is static."""

    kind: str = eqx.field(static=True)
    terms: Terms = eqx.field(static=True)
    unknown: tuple[bool, bool] = eqx.field(static=True)
    n: int = eqx.field(static=True)
    strain_step: float = eqx.field(static=True)  # largest prescribed strain per output interval
    v_prescribed: Array  # (radial, axial) velocity gradient [1/s], GSH signs
    program: Program
    p0: Array  # initial isotropic stress [Pa]
    e0: Array
    rho_s: Array  # grain density [kg/m^3]
    Tg0: Array  # initial granular temperature [m^2/s^2]
    t_end: Array  # [s]
    drift_time: Array  # time constant of the drift correction [s]
    reversals: Array  # times at which a leg of the strain path ends [s], ascending
    leg_factor: Array  # per leg: signed multiple of `v_prescribed` (one more than reversals)

    def prescribed_rate(self, t: ArrayLike) -> Array:
        """`v_prescribed` times the factor of the leg that `t` lies in (a time on a leg's
        end belongs to the next leg)."""
        leg = jnp.sum(jnp.asarray(t) >= self.reversals)
        return self.leg_factor[leg] * self.v_prescribed

    @property
    def rho0(self) -> Array:
        return self.rho_s / (1.0 + self.e0)

    @property
    def times(self) -> Array:
        """Output times: `n` points evenly spaced from 0 to `t_end`."""
        return jnp.linspace(0.0, self.t_end, self.n)

    def with_terms(self, terms: Terms) -> Scene:
        return replace(self, terms=terms)


def leg_intervals(eps_path: tuple[float, ...], n: int) -> list[int]:
    """Output intervals per leg of an axial strain path (`make_scene`'s `eps_path`): in
    proportion to the leg's length, at least one each, `n - 1` in all. Each turn then lies
    on an output time, so a fixed-step solver never steps across one."""
    path = [0.0, *map(float, eps_path)]
    legs = [abs(b - a) for a, b in itertools.pairwise(path)]
    if n - 1 < len(legs):
        raise ValueError(f"n = {n} is too small for a path of {len(legs)} legs")
    total = sum(legs)
    raw = [x / total * (n - 1) for x in legs]
    k = [max(1, math.floor(r)) for r in raw]
    by_remainder = sorted(range(len(k)), key=lambda i: raw[i] - k[i], reverse=True)
    for i in by_remainder[: max(0, n - 1 - sum(k))]:
        k[i] += 1
    while sum(k) > n - 1:  # legs raised to one interval took them from the longest
        k[k.index(max(k))] -= 1
    return k


def _f(x: float) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


def make_scene(
    kind: str,
    p0_kpa: float,
    e0: float,
    rho_s: float = 2650.0,
    axial_rate: float = 1e-5,
    eps_a_max: float = 0.2,
    n: int = 201,
    direction: str = "compression",
    terms: Terms | None = None,
    Tg0: float = 0.0,
    P_ampl_kpa: float = 0.0,
    q_ampl_kpa: float = 0.0,
    frequency: float = 0.1,
    phase_deg: float = 0.0,
    cycles: float = 1.0,
    model: str | None = None,
    eps_path: tuple[float, ...] | None = None,
) -> Scene:
    """Build a scene from laboratory quantities (soil-mechanics units and signs).

    Args:
        kind: one of `KINDS`.
        p0_kpa: initial isotropic (effective) stress [kPa]; cycles oscillate about it.
        e0: initial void ratio; `rho0 = rho_s/(1+e0)`.
        rho_s: grain density [kg/m^3].
        axial_rate: magnitude of the axial velocity gradient `|v_a|` [1/s].
        eps_a_max: final axial natural strain magnitude (monotonic scenes).
        n: number of output points, evenly spaced in time from `t = 0`.
        direction: `compression` or `extension` (triaxial scenes).
        terms: kept terms; default `DEFAULT_TERMS[kind]` with `model`.
        P_ampl_kpa, q_ampl_kpa, frequency, phase_deg, cycles: the cyclic program (5.3g),
            `P = p0 + P_ampl cos(2 pi f t)`, `q = q_ampl cos(2 pi f t + phase)`.
        eps_path: strain-controlled scenes only: the axial strains (magnitudes, from 0) at
            which the loading turns and ends, e.g. `(0.04, 0.035, 0.045)` loads to 4 %,
            unloads to 3.5 % and reloads to 4.5 %; replaces `eps_a_max`. The output
            intervals are shared among the legs (`leg_intervals`), each leg at a constant
            rate whose mean magnitude over the path is `axial_rate`.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown scene kind '{kind}' (choose from {', '.join(KINDS)})")
    if direction not in ("compression", "extension"):
        raise ValueError(f"direction must be 'compression' or 'extension', got {direction!r}")
    if terms is None:
        terms = DEFAULT_TERMS[kind]
    if model is not None:
        terms = replace(terms, model=model)
    if terms.hypoplastic:  # a rate law of the stress: GSH's T_g, P_T, viscous terms do not exist
        terms = Terms(Tg="stationary", cap=False, P_T=False, viscous=False, model=terms.model)
    if n < 2:
        raise ValueError(f"n must be at least 2, got {n}")
    for name, val in (("p0_kpa", p0_kpa), ("e0", e0), ("rho_s", rho_s)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive number, got {val}")
    sign = 1.0 if direction == "compression" else -1.0
    p0 = p0_kpa * 1e3
    zero2 = jnp.zeros(2)
    program = Program(c=jnp.array([p0, p0]), A=zero2, B=zero2, omega=_f(0.0), ramp_time=_f(0.0))
    if kind == "cyclic_triaxial":
        if not (frequency > 0 and cycles > 0):
            raise ValueError("cyclic_triaxial needs frequency > 0 and cycles > 0")
        Pa, qa, phi = P_ampl_kpa * 1e3, q_ampl_kpa * 1e3, math.radians(phase_deg)
        # sigma_r = P - q/3, sigma_a = P + 2q/3 with q = qa (cos wt cos phi - sin wt sin phi)
        A = jnp.array([Pa - qa * math.cos(phi) / 3.0, Pa + 2.0 * qa * math.cos(phi) / 3.0])
        B = jnp.array([qa * math.sin(phi) / 3.0, -2.0 * qa * math.sin(phi) / 3.0])
        period = 1.0 / frequency
        program = Program(c=program.c, A=A, B=B, omega=_f(2 * math.pi * frequency),
                          ramp_time=_f(period))
        unknown, v = (True, True), (0.0, 0.0)
        t_end = cycles * period
        reversals, factor = [], [1.0]
        time_scale = period
    else:
        if not (math.isfinite(axial_rate) and axial_rate > 0):
            raise ValueError(f"axial_rate must be positive, got {axial_rate}")
        if not (math.isfinite(eps_a_max) and eps_a_max > 0):
            raise ValueError(f"eps_a_max must be positive, got {eps_a_max}")
        va = -sign * axial_rate
        unknown, v = {
            "drained_triaxial": ((True, False), (0.0, va)),
            "undrained_triaxial": ((False, False), (-va / 2.0, va)),
            "isotropic_compression": ((False, False), (va, va)),
            "oedometric": ((False, False), (0.0, va)),
        }[kind]
        if eps_path is None:
            eps_path = (eps_a_max,)
        path = [0.0, *map(float, eps_path)]
        legs = [b - a for a, b in itertools.pairwise(path)]
        if not all(math.isfinite(x) and x != 0 for x in legs) or legs[0] <= 0 or any(
                x * y > 0 for x, y in itertools.pairwise(legs)):
            raise ValueError(f"eps_path must start positive and alternate direction, got "
                             f"{tuple(eps_path)}")
        k = leg_intervals(tuple(eps_path), n)
        total = sum(abs(x) for x in legs)
        t_end = total / axial_rate
        dt = t_end / (n - 1)
        factor = [x / (ki * dt) / axial_rate for x, ki in zip(legs, k, strict=True)]
        reversals = [sum(k[:i + 1]) * dt for i in range(len(k) - 1)]
        time_scale = t_end
    return Scene(
        kind=kind, terms=terms, unknown=unknown, n=int(n),
        strain_step=float(max(abs(x) for x in v) * max(abs(f) for f in factor) * t_end
                          / (n - 1)),
        v_prescribed=jnp.array(v, dtype=jnp.float64), program=program,
        p0=_f(p0), e0=_f(e0), rho_s=_f(rho_s), Tg0=_f(Tg0), t_end=_f(t_end),
        drift_time=_f(time_scale / 10.0),
        reversals=jnp.asarray(reversals, dtype=jnp.float64).reshape(-1),
        leg_factor=jnp.asarray(factor, dtype=jnp.float64),
    )


def check_initial_state(p, scene: Scene) -> None:
    """Refuse (outside `jit`) an initial density outside `(rho_lp, rho_cp)`, naming `e0`.

    Below `rho_lp` the seed's elastic energy is not convex in the density (no elastic
    solution, den4); at `rho_cp` it diverges. A hypoplastic scene needs `e0` inside
    `(e_d, e_i)` of Bauer's law at `p0` instead.
    """
    if scene.terms.hypoplastic:
        from .hypoplastic import check_initial_state as check_bounds

        check_bounds(p, float(scene.p0), float(scene.e0))
        return
    rho0 = float(scene.rho0)
    lp, cp = float(p.rho_lp), float(p.rho_cp)
    if not (lp < rho0 < cp):
        rs = float(scene.rho_s)
        raise ValueError(
            f"e0 = {float(scene.e0):g} gives rho0 = {rho0:.1f} kg/m^3 outside (rho_lp, rho_cp) = "
            f"({lp:g}, {cp:g}); e0 must lie in ({rs / cp - 1:.4f}, {rs / lp - 1:.4f})"
        )
