"""`lode`: `critical` plus a Lode-angle dependence, so that extension is weaker.

Change (n2a): `1/tau = lambda (Delta_r/Delta) (1 + kappa s) T_g`, with the Lode measure
of the elastic strain deviator

    s = 3 sqrt(6) det(u*)/u_s^3  in [-1, 1]:  -1 in triaxial compression, +1 in extension

(GSH signs: compressive strains are negative). `0 <= kappa < 1`.

Why [derived]: steady shear has `u_s ~ 1/(1 + kappa s)`, so the steady stress ratio in
extension is `(1-kappa)/(1+kappa)` times that in compression (Mohr-Coulomb's
`(3 - sin phi)/(3 + sin phi)` is 0.69 for `phi = 33 deg`, i.e. `kappa ~ 0.18`; the
default 0.15 is its value at 27 deg).
The energy is unchanged (its convexity too) and `1/tau >= 0`, so dissipation stays
non-negative. `s` is regularised at `u_s -> 0` (isotropic states), where it multiplies
`u* = 0` anyway.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ..params import Params, ParamSpec
from .base import Variant, deviator
from .critical import DILATANCY_COORDINATES, DILATANCY_PRIOR, strain_rate, stress
from .critical import PARAMS as CRITICAL_PARAMS
from .friction import scaled_relaxation

KAPPA = ParamSpec("kappa", "-", 0.0, 1.0, 0.15,
                  "Lode-angle weakening of extension, 1/tau ~ 1 + kappa s (variant 'lode' and "
                  "those built on it)", lower_open=False, upper_open=True, coordinate="logit")
PARAMS = (*CRITICAL_PARAMS, KAPPA)
# Triaxial compression and oedometric loading read the Lode factor as `1 - kappa` alone,
# so in `(log lambda, logit kappa)` compression tests leave a curved ridge along which
# only the prior tells `kappa` (measured on the KFS joint and undrained sets: Laplace
# draws rose by a median of 250 where a Gaussian rises by 5-7, reports/kfs). Sampling
# `lambda` as what compression sees, `log(lambda (1-kappa))`, and `lambda1` relative to
# it makes `logit kappa` alone move no compression curve (tests/test_variants.py).
LODE_COORDINATES = {**DILATANCY_COORDINATES, "lambda": "compression",
                    "lambda1": "compression_ratio"}
_REG = 1e-4  # s's regularisation, relative to Delta


def lode_measure(u: Array) -> Array:
    """`s = 3 sqrt(6) det(u*)/u_s^3`, regularised as `u_s^2 -> u_s^2 + (1e-4 Delta)^2`."""
    dev = deviator(u)
    us2 = jnp.sum(dev * dev) + (_REG * jnp.sum(u)) ** 2 + 1e-300
    return 3.0 * 6.0**0.5 * jnp.prod(dev) / (us2 * jnp.sqrt(us2))


def lode_factor(u: Array, p: Params) -> Array:
    """`g = 1 + kappa s`: the factor on `1/tau`, `1 - kappa` in compression, `1 + kappa`
    in extension."""
    return 1.0 + p.extra["kappa"] * lode_measure(u)


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    return scaled_relaxation(u, T_g, p, lode_factor(u, p))


VARIANT = Variant(
    "lode", "critical with 1/tau ~ (1 + kappa s), s the Lode measure of u*: extension "
    "weaker than compression",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=("B0", "xi", "lambda", "lambda1", "alpha1", "k_c", "h_c", "kappa"),
    priors=DILATANCY_PRIOR, coordinates=LODE_COORDINATES,
)
