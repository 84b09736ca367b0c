"""The uniform GSH equations of an element test, in principal components.

For spatially uniform fields all gradients vanish and GSH reduces to ODEs in time
(docs/physics.md). Arrays `u`, `v`, `sigma` are principal 3-vectors (xx, yy, zz);
GSH signs: `Delta = -u_ll > 0` and `sigma > 0` in compression, `v_zz < 0` in axial
compression.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from . import energy, transport
from .params import Params
from .terms import Terms
from .variants import get_variant


def effective_a(p: Params, terms: Terms) -> ArrayLike:
    """The exponent `a` of `b(rho)`; the reduction `P_T = False` sets it to 0 (den11)."""
    return p.a if terms.P_T else 0.0


def elastic_strain_rate(u: Array, v: Array, rho: ArrayLike, T_g: ArrayLike, p: Params,
                        terms: Terms) -> Array:
    """`d_t u_ij = (1-alpha) v_ij - u*_ij/tau - u_ll delta_ij/tau1` (n3, n2a).

    Seed convention: the trace relaxes as `d_t u_ll = (1-alpha) v_ll - 3 u_ll/tau1`, with
    `1/tau = lambda T_g`, `1/tau1 = lambda1 T_g`, or the variant's functions of the state.
    The variant's reversible addition (e.g. `alpha1`) is included.
    """
    variant = get_variant(terms.model)
    inv_tau, inv_tau1 = variant.relaxation(u, rho, T_g, p)
    u_ll = jnp.sum(u)
    dev = u - u_ll / 3.0
    du = (1.0 - p.alpha) * v - inv_tau * dev - inv_tau1 * u_ll
    return du + variant.strain_rate(u, v, rho, p)


def density_rate(rho: ArrayLike, v: Array) -> Array:
    """Mass conservation for uniform fields, `d_t rho = -rho v_ll` (n10)."""
    return -rho * jnp.sum(v)


def Tg_rate(T_g: ArrayLike, rho: ArrayLike, v: Array, p: Params, terms: Terms) -> Array:
    """Rate of the granular temperature from the balance of `s_g` (n7, n8, n13, n4c).

    Uniform n7: `d_t s_g + s_g v_ll = eta1 v_s^2 + zeta1 v_ll^2 - gamma0 T_g - gamma1 T_g^2`;
    with `s_g = rho b T_g` this is `rho b d_t T_g = rho^2 b'(rho) v_ll T_g + eta1 v_s^2
    + zeta1 v_ll^2 - gamma0 T_g - gamma1 T_g^2`.
    """
    a = effective_a(p, terms)
    rb = energy.rho_b(rho, p, a)
    drb_drho = jax.grad(energy.rho_b)(rho, p, a)
    v_ll = jnp.sum(v)
    ds_g = -rb * T_g * v_ll + transport.Tg_source(v, p) - transport.Tg_loss(T_g, p)
    return (ds_g - T_g * drb_drho * density_rate(rho, v)) / rb


def static_stress(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params, terms: Terms,
                  pi: Array | None = None) -> Array:
    """Rate-free part of n12: `(1-alpha) pi_ij + P_T delta_ij` plus the variant's stress;
    `pi` the elastic stress at `(u, rho)` where the caller has it."""
    if pi is None:
        pi = energy.elastic_stress(u, rho, p, terms.cap, terms.exponent)
    s = (1.0 - p.alpha) * pi + energy.P_T(T_g, rho, p, effective_a(p, terms))
    return s + get_variant(terms.model).stress(u, pi, rho, p)


def viscous_stress(v: Array, T_g: ArrayLike, p: Params, terms: Terms) -> Array:
    """Rate-dependent part of n12: `-zeta_g v_ll delta_ij - eta_g v*_ij` (0 if not kept)."""
    if not terms.viscous:
        return jnp.zeros_like(v)
    eta_g, zeta_g = transport.viscosities(T_g, p)
    v_ll = jnp.sum(v)
    return -zeta_g * v_ll - eta_g * (v - v_ll / 3.0)


def stress(u: Array, rho: ArrayLike, T_g: ArrayLike, v: Array, p: Params, terms: Terms,
           pi: Array | None = None) -> Array:
    """Total stress (momentum flux), positive in compression (n12) [Pa]; `pi` as in
    `static_stress`."""
    return static_stress(u, rho, T_g, p, terms, pi) + viscous_stress(v, T_g, p, terms)
