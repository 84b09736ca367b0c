"""`friction`: `alpha1` with a pressure-independent critical state.

Change (n2a, n3): every coefficient of the `alpha1` model is scaled by `Delta_r/Delta`,

    1/tau = lambda (Delta_r/Delta) T_g,  1/tau1 = lambda1 (Delta_r/Delta) T_g,
    d_t Delta += alpha1 (Delta_r/Delta) u*:v*  (and its reciprocal stress),

`Delta_r = 2e-3` a fixed reference (about `Delta` at 100 kPa with the default energy, so
the coefficients keep their `alpha1` meaning there).

Why [derived]: with stationary `T_g = f |v_s|`, steady shear balances `(1-alpha) v_s`
against `u_s/tau`, so `u_s/Delta = (1-alpha)/(lambda Delta_r f)`. The Hertz energy's
stress ratio `pi_s/P` is a function of `u_s/Delta` alone (den2), and the reciprocal
stress adds `alpha1 (Delta_r/Delta) u_s`, again `u_s/Delta`: the steady stress ratio no
longer falls with pressure. The dilatancy
`v_ll/v_s ~ Delta_r (alpha1 u_s/Delta - 3 lambda1 f)/(1-alpha)` is pressure-independent
too: a critical state (`v_ll = 0`) at every pressure, or at none. `1/tau, 1/tau1 >= 0`,
so the dissipation stays non-negative; the `alpha1` pair stays reciprocal; the energy
is the seed's, so convexity is unchanged.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ..energy import DELTA_REF
from ..params import Params
from .base import Variant, alpha1_terms

DELTA_FLOOR = 1.0e-9  # keeps the coefficients finite where grains lose contact


def steady_shear_ratio(lambda_: ArrayLike, alpha: ArrayLike, eta1: ArrayLike,
                       gamma1: ArrayLike) -> ArrayLike:
    """`u_s/Delta = (1-alpha)/(lambda Delta_r f)`, `f = sqrt(eta1/gamma1)`: the elastic
    shear strain per unit compression in steady shear (this module's docstring), the
    same at every pressure and density. Plain arithmetic, for arrays and floats alike."""
    return (1.0 - alpha) / (lambda_ * DELTA_REF * (eta1 / gamma1) ** 0.5)


def pressure_scale(u: Array) -> Array:
    """`Delta_r/Delta` of a principal elastic strain."""
    return DELTA_REF / jnp.maximum(-jnp.sum(u), DELTA_FLOOR)


def scaled_relaxation(u: Array, T_g: ArrayLike, p: Params,
                      shear: ArrayLike = 1.0) -> tuple[Array, Array]:
    """`1/tau = lambda shear (Delta_r/Delta) T_g`, `1/tau1 = lambda1 (Delta_r/Delta) T_g`:
    this variant's rates, with the factor `shear` on `1/tau` that later variants set."""
    c = pressure_scale(u) * T_g
    return p.lambda_ * shear * c, p.lambda1 * c


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    return scaled_relaxation(u, T_g, p)


strain_rate, stress = alpha1_terms(lambda u, rho, p: p.alpha1 * pressure_scale(u))

VARIANT = Variant(
    "friction", "alpha1 with lambda, lambda1, alpha1 scaled by Delta_r/Delta: a "
    "pressure-independent critical state",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), free=("B0", "xi", "lambda", "lambda1", "alpha1"),
    priors={"alpha1": {"loc": 0.0, "scale": 30.0}},
)
