"""`hardening`: `critical` with a shear relaxation that slows near its steady state.

Change (n2a): `1/tau = lambda (Delta_r/Delta) T_g (1 + c_h)/(1 + c_h x)`, with

    x = u_s/u_c,   u_c = (1-alpha) Delta/(lambda Delta_r f),   f = sqrt(eta1/gamma1),

`u_c` the steady elastic shear strain of `friction` (its docstring) and `f` the
quasi-static `T_g/|v_s|` of n9 (n13 with `gamma0 T_g << gamma1 T_g^2`). `c_h >= 0`;
`c_h = 0` is `critical`. `1/tau1` and the dilatancy are `critical`'s.

Why [derived]: in shear at constant `Delta` the deviator follows
`d u_s/d gamma = (1-alpha)(1 - x)/(1 + c_h x)` per unit shear strain `gamma = int v_s dt`
(with `critical`'s constant rate: `(1-alpha)(1 - x)`). The initial stiffness and the
steady state `x = 1` (so the critical stress ratio) are unchanged; the approach is
slower: reaching `x` takes `gamma = [(1 + c_h) ln(1/(1-x)) - c_h x]/k` against
`ln(1/(1-x))/k`, e.g. 2.8 times the strain to `x = 0.9` at `c_h = 3`. The measured
curves of Karlsruhe fine sand bend over several times the strain that a constant rate
gives (reports/kfs: strain at peak q, model/measured 0.70 for `critical`). `1/tau > 0`
for every `x >= 0`, so the dissipation stays non-negative; the energy is unchanged.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from ..energy import DELTA_REF
from ..params import Params, ParamSpec
from .base import Variant, deviator
from .critical import DILATANCY_COORDINATES, DILATANCY_PRIOR, strain_rate, stress
from .critical import PARAMS as CRITICAL_PARAMS
from .friction import pressure_scale, scaled_relaxation, steady_shear_ratio

C_H = ParamSpec("c_h", "-", 0.0, float("inf"), 3.0,
                "slowing of the shear relaxation near steady state, 1/tau ~ (1 + c_h)/(1 + c_h "
                "u_s/u_c) (variant 'hardening' and those built on it; 0 is 'critical')",
                lower_open=False)
PARAMS = (*CRITICAL_PARAMS, C_H)
_US_FLOOR = 1e-12  # keeps d u_s/d u finite at isotropic states (u_s ~ 1e-4 in shear)


def shear_over_steady(u: Array, p: Params) -> Array:
    """`x = u_s/u_c`: the elastic shear strain over its steady value at this `Delta`."""
    dev = deviator(u)
    u_s = jnp.sqrt(jnp.sum(dev * dev) + _US_FLOOR**2)
    u_c = steady_shear_ratio(p.lambda_, p.alpha, p.eta1, p.gamma1) * DELTA_REF \
        / pressure_scale(u)
    return u_s / u_c


def slowing(x: ArrayLike, p: Params) -> Array:
    """`(1 + c_h)/(1 + c_h x)`: the factor on `1/tau` at `x = u_s/u_c`."""
    c_h = p.extra["c_h"]
    return (1.0 + c_h) / (1.0 + c_h * x)


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    return scaled_relaxation(u, T_g, p, slowing(shear_over_steady(u, p), p))


VARIANT = Variant(
    "hardening", "critical with 1/tau ~ (1 + c_h)/(1 + c_h u_s/u_c): the same critical "
    "state, reached over a longer strain",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=("B0", "xi", "lambda", "lambda1", "alpha1", "k_c", "h_c", "c_h"),
    priors=DILATANCY_PRIOR, coordinates=DILATANCY_COORDINATES,
)

