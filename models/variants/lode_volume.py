"""`lode_volume`: `lode_hardening` with a Lode factor of its own dividing the volumetric
relaxation; at `kappa_v = kappa` the neutral line of dilatancy is the same in compression
and extension while dense states dilate less in extension.

Change (n2a): `1/tau1 = lambda1 (Delta_r/Delta) T_g / g_v`, `g_v = 1 + kappa_v s` (`s` the
Lode measure of `u*`, as in `lode`); `1/tau` and the dilatancy are `lode_hardening`'s, with
its `g = 1 + kappa s`. `kappa_v = 0` is `lode_hardening`.

Why [derived]: with stationary `T_g = f |v_s|` steady shear in `lode_hardening` has
`u_s = u_c/g` and

    (1-alpha) v_ll = a u_s v_s - 3 Delta/tau1 = v_s (a u_c/g - 3 lambda1 f Delta_r/g_v)

(`a = alpha1 (Delta_r/Delta)(1 - k_c psi)`, `u_c` of `hardening`). At `kappa_v = kappa` the
bracket is `(a u_c - 3 lambda1 f Delta_r)/g`: one neutral state (`v_ll = 0`) at one `psi*`
for compression and extension, so a loose specimen that turns from contraction to
dilation in compression does so in extension too (measured on Karlsruhe fine sand: TMU5
turns at 46 kPa and the extension TMU11 at 8 kPa, both at their direction's critical
stress ratio, `data/literature/kfs/`), and beyond it dense specimens dilate
`(1-kappa)/(1+kappa)` times less in extension. `lode_hardening` (`kappa_v = 0`) leaves
`psi*` direction-dependent (at its KFS medians the neutral `u_s/Delta` at `psi = -0.2` lies
between the two directions' steady states, reports/kfs); `lode_dilatancy` (`a ~ g`) makes
the dense extension tests too strong, which the data reject (`kappa -> 0`). With
`kappa_v` free the data say how much of the neutral line's direction dependence they
want. `a` is unchanged, so the reciprocal stress and the extension's lower strength are
`lode_hardening`'s. `1/tau1 >= 0` (`g_v >= 1 - kappa_v > 0`), so the dissipation stays
`>= 0`; the energy is unchanged. At isotropic states the regularised `s` is 0.
"""

from __future__ import annotations

from jax import Array
from jax.typing import ArrayLike

from ..params import Params, ParamSpec
from . import lode_hardening
from .base import Variant
from .critical import DILATANCY_COORDINATES, DILATANCY_PRIOR, strain_rate, stress
from .lode import lode_measure

KAPPA_V = ParamSpec("kappa_v", "-", 0.0, 1.0, 0.15,
                    "Lode factor of the volumetric relaxation, 1/tau1 ~ 1/(1 + kappa_v s) "
                    "(variant 'lode_volume'; kappa_v = kappa: one neutral line of dilatancy, "
                    "0: 'lode_hardening')", lower_open=False, upper_open=True,
                    coordinate="logit")
PARAMS = (*lode_hardening.PARAMS, KAPPA_V)


def relaxation(u: Array, rho: ArrayLike, T_g: ArrayLike, p: Params) -> tuple[Array, Array]:
    rate, rate1 = lode_hardening.relaxation(u, rho, T_g, p)
    return rate, rate1 / (1.0 + p.extra["kappa_v"] * lode_measure(u))


VARIANT = Variant(
    "lode_volume", "lode_hardening with 1/tau1 divided by 1 + kappa_v s: at kappa_v = kappa "
    "one neutral line of dilatancy for both directions, dense states dilating less in "
    "extension",
    strain_rate=strain_rate, stress=stress, relaxation=relaxation,
    uses=("alpha1",), params=PARAMS,
    free=(*lode_hardening.VARIANT.free, "kappa_v"),
    priors=DILATANCY_PRIOR, coordinates=DILATANCY_COORDINATES,
)
