"""`lode_hardening`: `hardening` with `lode`'s Lode-angle factor, so that extension is
weaker and both are reached over a longer strain.

Change (n2a): `1/tau = lambda (Delta_r/Delta) T_g g (1 + c_h)/(1 + c_h g x)`, with

    g = 1 + kappa s   (`lode`: s the Lode measure of u*, -1 compression, +1 extension),
    x = u_s/u_c       (`hardening`: u_c the steady u_s of `friction`).

`0 <= kappa < 1`, `c_h >= 0`; `kappa = 0` is `hardening`, `c_h = 0` is `lode`.

Why [derived]: in shear at constant `Delta` and fixed Lode angle, with `x' = g x`,
`d u_s/d gamma = (1-alpha)(1 - g x (1 + c_h)/(1 + c_h g x)) = (1-alpha)(1 - x')/(1 + c_h x')`:
`hardening`'s law in `x'`. The steady state `x' = 1` is `u_s = u_c/g`, `lode`'s, so the
steady stress ratio in extension is about `(1-kappa)/(1+kappa)` of compression's, and the
strain to reach it is `hardening`'s. Measured reason to combine them (reports/kfs):
`hardening` fits drained compression (peak q -5 .. +7 %) and overshoots undrained
extension by +46 .. +227 %, a direction dependence it has no parameter for. `g >= 1 -
kappa > 0` and `x' >= 0`, so `1/tau > 0` and the dissipation stays non-negative; the
energy is unchanged.
"""

from __future__ import annotations

from jax import Array
from jax.typing import ArrayLike

from ..params import Params
from .base import Variant
from .critical import DILATANCY_PRIOR, strain_rate, stress
from .critical import PARAMS as CRITICAL_PARAMS
from .friction import scaled_relaxation
from .hardening import C_H, shear_over_steady, slowing
from .lode import KAPPA, LODE_COORDINATES, lode_factor

PARAMS = (*CRITICAL_PARAMS, KAPPA, C_H)


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    g = lode_factor(u, p)
    return scaled_relaxation(u, T_g, p, g * slowing(g * shear_over_steady(u, p), p))


VARIANT = Variant(
    "lode_hardening", "hardening with lode's factor 1 + kappa s on 1/tau and on u_s/u_c: "
    "extension weaker, both reached over a longer strain",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=("B0", "xi", "lambda", "lambda1", "alpha1", "k_c", "h_c", "kappa", "c_h"),
    priors=DILATANCY_PRIOR, coordinates=LODE_COORDINATES,
)
