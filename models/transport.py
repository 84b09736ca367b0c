"""Transport coefficients of the seed: all proportional to, or affine in, `T_g` (n2a, n13).

`1/tau = lambda T_g`, `1/tau1 = lambda1 T_g` (n2a); `eta_g = eta1 T_g`, `zeta_g = zeta1 T_g`,
`gamma = gamma0 + gamma1 T_g` (n13 with `eta0 = zeta0 = 0`, as the seed assumes). The seed
leaves their state dependence open; a model variant may replace these functions.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .params import Params


def Tg_source_form(a: Array, b: Array, p: Params) -> Array:
    """The symmetric bilinear form of n8's production, `eta1 a*:b* + zeta1 a_ll b_ll`, of
    two principal velocity gradients: `Tg_source(v) = Tg_source_form(v, v)`. The control
    (`control.solve_stationary`) needs it between two different rates, where the
    polarisation of `Tg_source` would cancel digits."""
    a_ll, b_ll = jnp.sum(a), jnp.sum(b)
    return p.eta1 * jnp.sum((a - a_ll / 3.0) * (b - b_ll / 3.0)) + p.zeta1 * a_ll * b_ll


def Tg_source(v_diag: Array, p: Params) -> Array:
    """Production of granular entropy per `T_g`: `eta1 v_s^2 + zeta1 v_ll^2`, with
    `v_s^2 = v*_ij v*_ij` (n8 / T_g)."""
    return Tg_source_form(v_diag, v_diag, p)


def Tg_loss(T_g: ArrayLike, p: Params) -> Array:
    """Loss of granular entropy per `T_g`: `gamma T_g = gamma0 T_g + gamma1 T_g^2` (n8, n13)."""
    return (p.gamma0 + p.gamma1 * T_g) * T_g


def Tg_stationary(v_diag: Array, p: Params) -> Array:
    """Stationary granular temperature, the positive root of n9 with n13.

    `gamma1 T_g^2 + gamma0 T_g = eta1 v_s^2 + zeta1 v_ll^2`, written as
    `T_g = 2 S / (gamma0 + sqrt(gamma0^2 + 4 gamma1 S))` so that it is exact for
    `gamma1 -> 0` and `gamma0 -> 0` alike; `T_g = 0` at rest with finite gradients.
    """
    S = Tg_source(v_diag, p)
    disc = p.gamma0 * p.gamma0 + 4.0 * p.gamma1 * S
    pos = disc > 0
    root = jnp.where(pos, jnp.sqrt(jnp.where(pos, disc, 1.0)), 0.0)
    den = p.gamma0 + root
    ok = den > 0
    return jnp.where(ok, 2.0 * S / jnp.where(ok, den, 1.0), 0.0)


def relaxation_rates(T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    """`1/tau = lambda T_g` and `1/tau1 = lambda1 T_g` [1/s] (n2a)."""
    return p.lambda_ * T_g, p.lambda1 * T_g


def viscosities(T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    """`eta_g = eta1 T_g` and `zeta_g = zeta1 T_g` [Pa s] (n13)."""
    return p.eta1 * T_g, p.zeta1 * T_g
