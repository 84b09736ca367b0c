"""`lode_dilatancy`: `lode_hardening` with the Lode factor on the dilatancy too, so that
compression and extension share one critical density line.

Change (n3, and its reciprocal stress n12): the dilatancy coefficient of `critical` is
multiplied by `lode`'s factor,

    a = alpha1 (Delta_r/Delta) (1 - k_c psi) g,   g = 1 + kappa s,

`s` the Lode measure of `u*` (-1 compression, +1 extension). The relaxation rates are
`lode_hardening`'s. `kappa = 0` is `hardening`; no parameter is added.

Why [derived]: steady shear in `lode` and `lode_hardening` holds `u_s = u_c/g`
(extension's elastic shear strain is `(1-kappa)/(1+kappa)` of compression's), while
`critical`'s dilatancy `v_ll/v_s ~ Delta_r (a u_s/Delta - 3 lambda1 f)/(1-alpha)` was left
direction-blind. So their neutral line `psi*` (`v_ll = 0` in steady shear) depends on
the direction: in extension a specimen needs to be denser to dilate at all, and a loose
one that turns from contraction to dilation in compression goes on contracting in
extension. Measured on Karlsruhe fine sand (reports/kfs, `tmu11_probes.csv`): at the
passing undrained `lode_hardening` medians the compression version of the loose TMU11
turns at 39 kPa, its extension version (the test) liquefies, while the specimen turns at
8 kPa. Critical-state soil mechanics has one critical void ratio line for every Lode
angle (Li and Dafalias 2000 scale the dilatancy's stress ratio with the critical one).
With `a ~ g`, `a u_s` in steady shear is `g (u_c/g) = u_c`: the steady dilatancy, the
neutral `psi*` and so the critical density line are the same in compression and
extension. The reciprocal stress `-a P_Delta u*` keeps `S : v = pi : R(v)` pointwise
(`a` is any function of the state, `base.alpha1_terms`); the energy and the
non-negative relaxation rates are unchanged, so the dissipation stays `>= 0`.
"""

from __future__ import annotations

from jax import Array
from jax.typing import ArrayLike

from ..params import Params
from . import lode_hardening
from .base import Variant, alpha1_terms
from .critical import DILATANCY_COORDINATES, DILATANCY_PRIOR, dilatancy_coefficient
from .lode import lode_factor
from .lode_hardening import PARAMS, relaxation


def lode_dilatancy_coefficient(u: Array, rho: ArrayLike, p: Params) -> Array:
    """`alpha1 (Delta_r/Delta) (1 - k_c psi) (1 + kappa s)`."""
    return dilatancy_coefficient(u, rho, p) * lode_factor(u, p)


strain_rate, stress = alpha1_terms(lode_dilatancy_coefficient)

VARIANT = Variant(
    "lode_dilatancy", "lode_hardening with the Lode factor 1 + kappa s on the dilatancy "
    "too: one critical density line in compression and extension",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=lode_hardening.VARIANT.free,
    priors=DILATANCY_PRIOR, coordinates=DILATANCY_COORDINATES,
)
