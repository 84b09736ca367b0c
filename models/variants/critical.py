"""`critical`: `friction` plus a critical state in volume (a critical density line).

Change (n3): the dilatancy coefficient of `friction` depends on the state parameter,
`alpha1 (Delta_r/Delta) (1 - k_c psi)` (in the strain rate and its reciprocal stress), with

    psi = (rho_c(p) - rho)/(rho_cp - rho_lp),
    rho_c(p) = rho_lp + (rho_cp - rho_lp) (1 - exp(-(3 p/h_c)^n_c)),

`p = (1-alpha) dw1/dDelta` at `u_s = 0` (the mean stress this `Delta` and `rho` carry
isotropically, from the energy). `rho_c` starts at random loose packing at `p = 0` and
rises towards random close packing with pressure, the shape of Bauer's law for the
critical void ratio written in density and bounded by the energy's own limits (den4).

Why [derived]: with `friction`'s coefficients, steady drained shear has
`v_ll/v_s ~ Delta_r (alpha1 (1 - k_c psi) c - 3 lambda1 f)/(1-alpha)`, `c = u_s/Delta` a
constant: linear in `psi`, zero on the neutral line `psi* = (1 - 3 lambda1 f/(alpha1 c))/k_c`
(a fixed offset from `rho_c(p)`). Denser specimens dilate, looser ones contract, at a
rate proportional to their distance from it (Been and Jefferies' `D ~ psi`), and dilation
or contraction moves them towards it: a critical state in volume at every pressure. The
reciprocal stress `-alpha1 (1 - k_c psi) P_Delta u*` makes dense specimens stronger, and
their strength falls as they dilate: peak and softening. The `alpha1` pair stays
reciprocal pointwise, the relaxation rates are `friction`'s (`>= 0`), the energy is
unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .. import energy
from ..params import INF, Params, ParamSpec
from .base import Variant, alpha1_terms
from .friction import pressure_scale, relaxation

PARAMS = (
    ParamSpec("h_c", "Pa", 0.0, INF, 4.0e9,
              "pressure scale of the critical density line (variant 'critical')"),
    ParamSpec("n_c", "-", 0.0, 1.0, 0.27,
              "exponent of the critical density line (variant 'critical')", prior_scale=0.3),
    ParamSpec("k_c", "-", 0.0, INF, 3.0,
              "dilatancy per unit state parameter psi (variant 'critical')"),
)


def mean_stress(u: Array, rho: ArrayLike, p: Params) -> Array:
    """`(1-alpha) dw1/dDelta` at `u_s = 0` [Pa]: the isotropic stress of `Delta`, `rho`."""
    Delta = -jnp.sum(u)
    # forward mode: this sits inside the control's linearisation, where a reverse pass
    # would cost more to compile and to run. The general energy (n_D read): a variant's
    # hooks do not see the scene's terms, so `Terms.exponent` does not reach here
    _, dw = jax.jvp(lambda D: energy.w1_of_invariants(D, jnp.zeros_like(D), rho, p),
                    (Delta,), (jnp.ones_like(Delta),))
    return (1.0 - p.alpha) * dw


def state_parameter(u: Array, rho: ArrayLike, p: Params) -> Array:
    """`psi = (rho_c(p) - rho)/(rho_cp - rho_lp)`: > 0 looser than critical."""
    x = jnp.maximum(3.0 * mean_stress(u, rho, p) / p.extra["h_c"], 1e-300)
    rise = 1.0 - jnp.exp(-jnp.exp(p.extra["n_c"] * jnp.log(x)))
    return rise - (rho - p.rho_lp) / (p.rho_cp - p.rho_lp)


def linear_factor(psi: Array, p: Params) -> Array:
    """`1 - k_c psi`: dilatancy proportional to the distance from the critical line."""
    return 1.0 - p.extra["k_c"] * psi


def dilatancy_coefficient(u: Array, rho: ArrayLike, p: Params,
                          factor: Callable[[Array, Params], Array] = linear_factor) -> Array:
    """`alpha1 (Delta_r/Delta) F(psi)`, `F = 1 - k_c psi` here (a later variant may give
    its own law of `psi`)."""
    return p.alpha1 * pressure_scale(u) * factor(state_parameter(u, rho, p), p)


strain_rate, stress = alpha1_terms(dilatancy_coefficient)

# D ~ psi of a few per unit shear strain needs alpha1 k_c u_s Delta_r/(Delta (1-alpha)) of
# O(1), i.e. alpha1 of O(10-100) with k_c of a few. alpha1 > 0 here (dense specimens
# dilate), and the data see mostly the product alpha1 k_c: in log coordinates that ridge
# is a straight line, which the sampler's Laplace whitening removes; with alpha1 in its
# own units it was curved, and two chains of KFS drained sat at two points of it.
DILATANCY_PRIOR = {"alpha1": {"loc": 30.0, "scale": 1.0}}
DILATANCY_COORDINATES = {"alpha1": "log"}


VARIANT = Variant(
    "critical", "friction with alpha1 ~ (1 - k_c psi): a critical density line "
    "rho_c(p); dense specimens dilate, loose ones contract, towards it",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=("B0", "xi", "lambda", "lambda1", "alpha1", "k_c", "h_c"),
    priors=DILATANCY_PRIOR, coordinates=DILATANCY_COORDINATES,
)
