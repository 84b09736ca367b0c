"""Von Wolffersdorff's hypoplasticity (1996), the reference model the seed compares with.

The seed's section "The Hypoplastic Regime" and its Fig 1 hold GSH against "a typical
hypoplastic model"; this is that model for sand (the Karlsruhe sand model), without
intergranular strain. It is a rate law for the Cauchy stress, no energy:

    T' = f_b f_e / tr(T^2) [F^2 D + a^2 T tr(T D) + f_d a F (T + T*) |D|]     (hyp)

with `T = T / tr T` the stress ratio tensor, `T* = T - 1/3`, `D` the stretching, `|D|`
its Euclidean norm, and (mechanics signs: tension positive, `tr T < 0`)

    a   = sqrt(3) (3 - sin phi_c) / (2 sqrt(2) sin phi_c)
    F   = sqrt(tan^2 psi / 8 + (2 - tan^2 psi)/(2 + sqrt(2) tan psi cos 3 theta))
          - tan psi / (2 sqrt(2)),     tan psi = sqrt(3) |T*|,
          cos 3 theta = -sqrt(6) tr(T*^3) / tr(T*^2)^(3/2)
    e_i, e_c, e_d = (e_i0, e_c0, e_d0) exp(-(3 p / h_s)^n)       (Bauer's law, p = -tr T/3)
    f_d = ((e - e_d)/(e_c - e_d))^alpha,  f_e = (e_c / e)^beta
    f_b = (h_s/n) (e_i0/e_c0)^beta (1 + e_i)/e_i (3 p / h_s)^(1-n)
          / (3 + a^2 - sqrt(3) a ((e_i0 - e_d0)/(e_c0 - e_d0))^alpha)

and `d_t e = (1 + e) tr D`. `F` makes the critical states (`T' = 0`, `tr D = 0`,
`e = e_c`) lie on Matsuoka-Nakai's cone of friction angle `phi_c`; `f_b` makes isotropic
compression of the loosest state follow `e_i(p)`. Both are tested (tests/test_hypoplastic.py).

The interface uses the package's signs (docs/physics.md): principal 3-vectors, stress
positive in compression (`sigma = -T`) and `v` the velocity gradient (`v = D`, negative
in compression). Parameter names are this model's own: its `alpha` and `n` are not GSH's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .params import INF, ParamError, ParamSpec

# Defaults: e_d0 and e_c0 are the Karlsruhe fine sand's index void ratios (e_min, e_max,
# data/literature/kfs), e_i0 = 1.15 e_c0 (Herle & Gudehus' rule), phi_c its measured
# critical friction angle; h_s, n, alpha, beta are middle values of the ranges published
# for quartz sands. A starting point and prior centre, NOT a calibration.
REGISTRY: dict[str, ParamSpec] = {
    s.name: s
    for s in [
        ParamSpec("phi_c", "deg", 0.0, 90.0, 33.1, "critical friction angle (hyp)",
                  upper_open=True),
        ParamSpec("h_s", "Pa", 0.0, INF, 4.0e9, "granulate hardness of Bauer's law (hyp)"),
        ParamSpec("n", "-", 0.0, 1.0, 0.27, "exponent of Bauer's law (hyp)",
                  upper_open=True),
        ParamSpec("e_d0", "-", 0.0, INF, 0.677, "densest void ratio at p = 0 (hyp)"),
        ParamSpec("e_c0", "-", 0.0, INF, 1.054, "critical void ratio at p = 0 (hyp)"),
        ParamSpec("e_i0", "-", 0.0, INF, 1.212, "loosest void ratio at p = 0 (hyp)"),
        ParamSpec("alpha", "-", 0.0, INF, 0.14, "exponent of the density factor f_d (hyp)"),
        ParamSpec("beta", "-", 0.0, INF, 1.0, "exponent of the stiffness factor f_e (hyp)"),
    ]
}


class HypoParams(NamedTuple):
    """Parameters of von Wolffersdorff's model (SI units, `phi_c` in degrees)."""

    phi_c: ArrayLike
    h_s: ArrayLike
    n: ArrayLike
    e_d0: ArrayLike
    e_c0: ArrayLike
    e_i0: ArrayLike
    alpha: ArrayLike
    beta: ArrayLike

    def to_dict(self) -> dict[str, float]:
        return {f: float(getattr(self, f)) for f in self._fields}


def make_hypo_params(values: Mapping[str, float] | None = None) -> HypoParams:
    """Build `HypoParams` from canonical names; omitted names take the registry defaults.

    Raises `ParamError` for an unknown key, a value out of range, or limit void ratios
    out of order (`e_d0 < e_c0 < e_i0` is required by Bauer's law).
    """
    from .params import checked_values

    merged = checked_values(values, REGISTRY)
    if not merged["e_d0"] < merged["e_c0"] < merged["e_i0"]:
        raise ParamError(
            f"void ratios must satisfy e_d0 < e_c0 < e_i0, got {merged['e_d0']}, "
            f"{merged['e_c0']}, {merged['e_i0']}")
    return HypoParams(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in merged.items()})


def limit_void_ratios(p_mean: ArrayLike, hp: HypoParams) -> tuple[Array, Array, Array]:
    """`(e_i, e_c, e_d)` at mean pressure `p_mean` [Pa] by Bauer's law (hyp)."""
    f = jnp.exp(-(3.0 * jnp.maximum(p_mean, 0.0) / hp.h_s) ** hp.n)
    return hp.e_i0 * f, hp.e_c0 * f, hp.e_d0 * f


def initial_limits(h_s: ArrayLike, n: ArrayLike, states: ArrayLike) -> Array:
    """Per initial state `(e0, p0 [Pa])` (rows of `states`), the void ratio at `p = 0`
    whose Bauer line (hyp) passes through it: `e0 exp((3 p0/h_s)^n)`. Since every limit
    void ratio follows `e_x(p) = e_x0 exp(-(3p/h_s)^n)`, a test starts looser than
    `e_d(p0)` iff `e_d0` lies below its value, and denser than `e_i(p0)` iff `e_i0` lies
    above it."""
    states = jnp.asarray(states, jnp.float64)
    e0, p0 = states[:, 0], states[:, 1]
    return e0 * jnp.exp((3.0 * p0 / h_s) ** n)


def densest_admissible(h_s: ArrayLike, n: ArrayLike, states: ArrayLike) -> Array:
    """The largest `e_d0` that Bauer's law (hyp) admits for every initial state, the
    smallest `initial_limits`. Above it a test starts denser than the densest state of
    its pressure, where `f_d` is undefined (`Status.DENSEST`)."""
    return jnp.min(initial_limits(h_s, n, states))

def a_coefficient(hp: HypoParams) -> Array:
    """`a = sqrt(3)(3 - sin phi_c)/(2 sqrt(2) sin phi_c)` (hyp)."""
    s = jnp.sin(jnp.deg2rad(hp.phi_c))
    return math.sqrt(3.0) * (3.0 - s) / (2.0 * math.sqrt(2.0) * s)


def critical_stress_ratio(phi_c_deg: float, direction: str = "compression") -> float:
    """`q/p` on the critical state in triaxial compression, `6 sin phi/(3 - sin phi)`, or
    extension, `6 sin phi/(3 + sin phi)` (Matsuoka-Nakai and Mohr-Coulomb agree there)."""
    s = math.sin(math.radians(phi_c_deg))
    return 6.0 * s / (3.0 - s) if direction == "compression" else 6.0 * s / (3.0 + s)


def _safe_norm(x: Array) -> Array:
    """`|x|` with a finite (zero) derivative at `x = 0`: the control's Newton starts there."""
    sq = jnp.sum(x * x)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def lode_factor(T_dev: Array, a: ArrayLike) -> Array:
    """`F(psi, theta)` of (hyp) from the deviatoric stress ratio `T*` (principal)."""
    j2 = jnp.sum(T_dev * T_dev)
    tan_psi = math.sqrt(3.0) * _safe_norm(T_dev)
    iso = j2 <= 1e-30
    cos3t = jnp.where(iso, 0.0, -math.sqrt(6.0) * jnp.sum(T_dev**3)
                      / jnp.where(iso, 1.0, j2) ** 1.5)
    cos3t = jnp.clip(cos3t, -1.0, 1.0)
    arg = tan_psi**2 / 8.0 + (2.0 - tan_psi**2) / (2.0 + math.sqrt(2.0) * tan_psi * cos3t)
    return jnp.sqrt(jnp.maximum(arg, 0.0)) - tan_psi / (2.0 * math.sqrt(2.0))


def factors(sigma: Array, e: ArrayLike, hp: HypoParams) -> dict[str, Array]:
    """The scalar factors of (hyp) at the stress `sigma` (compression positive) and `e`."""
    p_mean = jnp.sum(sigma) / 3.0
    e_i, e_c, e_d = limit_void_ratios(p_mean, hp)
    a = a_coefficient(hp)
    x = (e - e_d) / (e_c - e_d)
    # below e_d the density factor is undefined; 0 there (flagged by the driver)
    f_d = jnp.where(x > 0, jnp.where(x > 0, x, 1.0) ** hp.alpha, 0.0)
    f_e = (e_c / e) ** hp.beta
    r0 = ((hp.e_i0 - hp.e_d0) / (hp.e_c0 - hp.e_d0)) ** hp.alpha
    f_b = (hp.h_s / hp.n * (hp.e_i0 / hp.e_c0) ** hp.beta * (1.0 + e_i) / e_i
           * (3.0 * jnp.maximum(p_mean, 0.0) / hp.h_s) ** (1.0 - hp.n)
           / (3.0 + a * a - math.sqrt(3.0) * a * r0))
    return dict(p=p_mean, e_i=e_i, e_c=e_c, e_d=e_d, a=a, f_d=f_d, f_e=f_e, f_b=f_b)


def stress_rate(sigma: Array, e: ArrayLike, v: Array, hp: HypoParams,
                linear_only: bool = False) -> Array:
    """`d_t sigma` of (hyp) in principal axes, package signs (compression positive).

    `linear_only` drops the `|D|` term: the control's starting guess (the response of
    the tangent stiffness `L`), as the elastic guess is for GSH.
    """
    T = -sigma
    tr = jnp.sum(T)
    T_hat = T / tr
    T_dev = T_hat - 1.0 / 3.0
    f = factors(sigma, e, hp)
    a = f["a"]
    F = lode_factor(T_dev, a)
    scale = f["f_b"] * f["f_e"] / jnp.sum(T_hat * T_hat)
    L_D = F * F * v + a * a * T_hat * jnp.sum(T_hat * v)
    rate_T = scale * L_D
    if not linear_only:
        rate_T = rate_T + scale * f["f_d"] * a * F * (T_hat + T_dev) * _safe_norm(v)
    return -rate_T


def void_ratio_rate(e: ArrayLike, v: Array) -> Array:
    """`d_t e = (1 + e) tr D` (mass conservation of the grains)."""
    return (1.0 + e) * jnp.sum(v)


def check_initial_state(hp: HypoParams, p0: float, e0: float) -> None:
    """Refuse (outside `jit`) an initial void ratio outside `(e_d, e_i)` at `p0` [Pa]."""
    e_i, _, e_d = (float(x) for x in limit_void_ratios(p0, hp))
    if not e_d < e0 < e_i:
        raise ValueError(
            f"e0 = {e0:g} lies outside the hypoplastic bounds (e_d, e_i) = ({e_d:.4f}, "
            f"{e_i:.4f}) at p0 = {p0 / 1e3:g} kPa (Bauer's law with e_d0, e_i0, h_s, n)")

