"""`lode_volume`: `lode_hardening` with the Lode factor dividing the volumetric relaxation,
so that the neutral line of dilatancy is the same in compression and extension while
dense states dilate less in extension.

Change (n2a): `1/tau1 = lambda1 (Delta_r/Delta) T_g / g`, `g = 1 + kappa s` (`lode`'s
factor, `s` the Lode measure of `u*`); `1/tau` and the dilatancy are `lode_hardening`'s.
`kappa = 0` is `hardening`; no parameter is added.

Why [derived]: with stationary `T_g = f |v_s|` steady shear in `lode_hardening` has
`u_s = u_c/g` and

    (1-alpha) v_ll = a u_s v_s - 3 Delta/tau1 = (v_s/g) (a u_c - 3 lambda1 f Delta_r)

with this change (`a = alpha1 (Delta_r/Delta)(1 - k_c psi)`, `u_c` of `hardening`). The
bracket does not depend on the direction, so the neutral state (`v_ll = 0`) lies at one
`psi*` for compression and extension: a loose specimen that turns from contraction to
dilation in compression does so in extension too (measured on Karlsruhe fine sand:
TMU5 turns at 46 kPa and the extension TMU11 at 8 kPa, both at their direction's
critical stress ratio, `data/literature/kfs/`). Beyond it the rate carries `1/g`, so
dense specimens dilate `(1-kappa)/(1+kappa)` times less in extension than in
compression. The two ways tried before fail one of these: `lode_hardening` leaves `psi*`
direction-dependent (at its KFS medians the neutral `u_s/Delta` at `psi = -0.2` lies
between the two directions' steady states, reports/kfs), and `lode_dilatancy` (`a ~ g`)
makes the dense extension tests too strong, which the data reject (`kappa -> 0`). Here
`a` is unchanged, so the reciprocal stress and the extension's lower strength are
`lode_hardening`'s. `1/tau1 >= 0` (`g >= 1 - kappa > 0`), so the dissipation stays
`>= 0`; the energy is unchanged. At isotropic states the regularised `s` is 0 (`g = 1`).
"""

from __future__ import annotations

from jax import Array
from jax.typing import ArrayLike

from ..params import Params
from . import lode_hardening
from .base import Variant
from .critical import DILATANCY_COORDINATES, DILATANCY_PRIOR, strain_rate, stress
from .lode import lode_factor


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    rate, rate1 = lode_hardening.relaxation(u, rho, T_g, p)
    return rate, rate1 / lode_factor(u, p)


VARIANT = Variant(
    "lode_volume", "lode_hardening with 1/tau1 divided by 1 + kappa s: one neutral line "
    "of dilatancy for both directions, dense states dilating less in extension",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=lode_hardening.PARAMS,
    free=lode_hardening.VARIANT.free,
    priors=DILATANCY_PRIOR, coordinates=DILATANCY_COORDINATES,
)
