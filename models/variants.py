"""Model variants: named, small additions to the seed's rate equations and stress.

`seed` is the model of the seed paper. `alpha1` is the [later GSH] term by which shear
sustains compression (docs/physics.md, optional variant), with the reciprocal stress
that energy conservation requires. A new variant (e.g. a state-dependent `lambda`) is one
more `Variant` entry; the data judge it against the others (model comparison).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp
from jax import Array

from .params import Params


def _deviator(x: Array) -> Array:
    return x - jnp.sum(x) / 3.0


def _no_strain_rate(u: Array, v: Array, p: Params) -> Array:
    return jnp.zeros_like(u)


def _no_stress(u: Array, pi: Array, p: Params) -> Array:
    return jnp.zeros_like(u)


def _alpha1_strain_rate(u: Array, v: Array, p: Params) -> Array:
    """`d_t u_ij += -(alpha1/3) u*_kl v*_kl delta_ij`, i.e. `d_t Delta += alpha1 u*:v*`."""
    return -(p.alpha1 / 3.0) * jnp.sum(_deviator(u) * _deviator(v)) * jnp.ones_like(u)


def _alpha1_stress(u: Array, pi: Array, p: Params) -> Array:
    """Reciprocal stress `sigma_ij += -alpha1 P_Delta u*_ij`, `P_Delta = pi_ll/3` [derived]."""
    return -p.alpha1 * (jnp.sum(pi) / 3.0) * _deviator(u)


@dataclass(frozen=True)
class Variant:
    """Additions of a variant to `d_t u_ij` (n3) and to `sigma_ij` (n12), principal axes."""

    name: str
    strain_rate: Callable[[Array, Array, Params], Array]
    stress: Callable[[Array, Array, Params], Array]
    uses: tuple[str, ...] = ()
    doc: str = ""


VARIANTS: dict[str, Variant] = {
    "seed": Variant("seed", _no_strain_rate, _no_stress, (), "the seed paper's GSH"),
    "alpha1": Variant(
        "alpha1", _alpha1_strain_rate, _alpha1_stress, ("alpha1",),
        "[later GSH] shear sustains compression: d_t Delta += alpha1 u*:v*",
    ),
}


def get_variant(name: str) -> Variant:
    """The variant called `name`; `ValueError` naming the choices otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown model '{name}' (choose from {', '.join(VARIANTS)})") from None
