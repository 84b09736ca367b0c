"""What a model variant is: additions to the seed's rate equations, and its own parameters.

A variant may (docs/physics.md, "Variants")

- add a reversible term to the elastic strain rate, `d_t u_ij += R_ij(u, rho) : v`
  (n3), linear in `v`, together with the reciprocal stress `sigma_ij += S_ij(u, pi, rho)`
  (n12) that energy conservation requires: `S : v = pi : R(v)` for every `v`, so the
  work of the added stress is exactly the energy the added strain rate stores;
- replace the relaxation rates `1/tau`, `1/tau1` (n2a) by `T_g` times functions of the
  state `(u, rho)`; they must stay `>= 0`, which keeps the dissipation
  `pi : (d_t u_reversible - d_t u) >= 0`. Proportional to `T_g` as in the seed, so that
  the control with stationary `T_g` has its closed form (`control.solve_stationary`;
  tests/test_control.py checks it for every variant);
- register parameters of its own (unit, bounds, default, sampling coordinate, prior
  width), carried in `Params.extra`, and say which parameters a new calibration frees;
- sample a shared parameter in another coordinate where its physics fixes the sign
  (`alpha1` in log where it is a dilatancy that must stay positive).

Everything else (energy, `T_g` balance, control, integrator) is shared. The physical
checks every variant passes are in tests/test_variants.py.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .. import transport
from ..params import Params, ParamSpec

StrainRate = Callable[[Array, Array, ArrayLike, Params], Array]
Stress = Callable[[Array, Array, ArrayLike, Params], Array]
Relaxation = Callable[[Array, ArrayLike, ArrayLike, Params], tuple[Array, Array]]


def deviator(x: Array) -> Array:
    """Deviator of a principal 3-vector."""
    return x - jnp.sum(x) / 3.0


def no_strain_rate(u: Array, v: Array, rho: ArrayLike, p: Params) -> Array:
    return jnp.zeros_like(u)


def no_stress(u: Array, pi: Array, rho: ArrayLike, p: Params) -> Array:
    return jnp.zeros_like(u)


def seed_relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    """The seed's `1/tau = lambda T_g`, `1/tau1 = lambda1 T_g` (n2a), state-independent."""
    return transport.relaxation_rates(T_g, p)


def alpha1_terms(coefficient: Callable[[Array, ArrayLike, Params], ArrayLike]
                 ) -> tuple[StrainRate, Stress]:
    """The `alpha1` term and its reciprocal stress, with `alpha1` given by `coefficient`.

    `d_t u_ij += -(a/3) u*_kl v*_kl delta_ij` (so `d_t Delta += a u*:v*`) and
    `sigma_ij += -a P_Delta u*_ij`, `P_Delta = pi_ll/3` [derived]; `a = coefficient(u, rho,
    p)` may depend on the state: reciprocity holds pointwise.
    """

    def strain_rate(u: Array, v: Array, rho: ArrayLike, p: Params) -> Array:
        a = coefficient(u, rho, p)
        return -(a / 3.0) * jnp.sum(deviator(u) * deviator(v)) * jnp.ones_like(u)

    def stress(u: Array, pi: Array, rho: ArrayLike, p: Params) -> Array:
        return -coefficient(u, rho, p) * (jnp.sum(pi) / 3.0) * deviator(u)

    return strain_rate, stress


alpha1_strain_rate, alpha1_stress = alpha1_terms(lambda u, rho, p: p.alpha1)


@dataclass(frozen=True)
class Variant:
    """One GSH variant (module docstring). Hooks take principal 3-vectors."""

    name: str
    doc: str
    strain_rate: StrainRate = no_strain_rate
    stress: Stress = no_stress
    relaxation: Relaxation = seed_relaxation
    uses: tuple[str, ...] = ()  # fields of `Params` beyond the seed's that it reads
    params: tuple[ParamSpec, ...] = ()  # parameters it registers itself (Params.extra)
    free: tuple[str, ...] = ("B0", "xi", "lambda", "lambda1")  # a new calibration's free set
    priors: dict[str, dict[str, float]] = field(default_factory=dict)  # beside the defaults
    # how it samples shared parameters where its physics fixes their sign (e.g. `alpha1`
    # "log"), instead of the family's coordinate (models.likelihood.coordinate)
    coordinates: dict[str, str] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=lambda: {"alpha": 0.78})

    @property
    def specs(self) -> dict[str, ParamSpec]:
        return {s.name: s for s in self.params}
