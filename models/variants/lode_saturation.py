"""`lode_saturation`: `lode_hardening` with a dilatancy that saturates for dense states.

Change (n3, and its reciprocal stress n12): `critical`'s factor `1 - k_c psi` on the
dilatancy coefficient becomes

    a = alpha1 (Delta_r/Delta) (1 - k_c psi_s tanh(psi/psi_s)),   psi_s > 0,

linear (`critical`'s slope `k_c`) for `|psi| << psi_s`, bounded by `1 + k_c psi_s` far on
the dense side. The relaxation rates are `lode_hardening`'s; `psi_s -> inf` is
`lode_hardening`.

Why [derived]: the neutral stress state of steady shear is `u_s/Delta = c* = 3 lambda1 f /
(alpha1 (1 - k_c psi))` (`critical`); a specimen dilates where its steady `u_s/Delta`
lies above `c*`. At the passing undrained `lode_hardening` medians (reports/kfs,
`kfs-undrained-both-lode_hardening`, `f = 1`): `c*` is 1.47 at `psi = -0.2` (the loose
TMU5 and TMU11) and 0.58 at `-0.53` (the dense TMU7), the steady `u_s/Delta` is 1.70 in
compression and 1.03 in extension. So the loose specimen dilates in compression and can
never dilate in extension (TMU11 liquefies; measured: it turns at 8 kPa), while the
dense ones dilate in both. Lowering `c*` at `psi = -0.2` by the factor 1.43 that TMU11
needs lowers it at -0.53 by as much with a linear law, and the dense extension tests
become several times too strong (the `alpha1` probe of `tmu11_probes.csv`). A law that
saturates on the dense side lets the fit raise the loose states' dilatancy without the
dense ones'; the same bound on dilatancy of dense sand is Bolton's (1986) cap on the
relative dilatancy index. `tanh` is odd, so the loose side (`psi > 0`) saturates too,
at `1 - k_c psi_s`. The pair stays reciprocal pointwise (`base.alpha1_terms`), the
relaxation rates stay non-negative and the energy is unchanged, so the dissipation stays
`>= 0`.
"""

from __future__ import annotations

from functools import partial

import jax.numpy as jnp
from jax import Array

from ..params import INF, Params, ParamSpec
from . import lode_hardening
from .base import Variant, alpha1_terms
from .critical import DILATANCY_PRIOR, dilatancy_coefficient
from .lode import LODE_COORDINATES

PSI_S = ParamSpec("psi_s", "-", 0.0, INF, 0.3,
                  "state parameter at which the dilatancy saturates, 1 - k_c psi_s "
                  "tanh(psi/psi_s) (variant 'lode_saturation'; inf is 'lode_hardening')")
PARAMS = (*lode_hardening.PARAMS, PSI_S)


def saturating_factor(psi: Array, p: Params) -> Array:
    """`1 - k_c psi_s tanh(psi/psi_s)`."""
    psi_s = p.extra["psi_s"]
    return 1.0 - p.extra["k_c"] * psi_s * jnp.tanh(psi / psi_s)


strain_rate, stress = alpha1_terms(partial(dilatancy_coefficient, factor=saturating_factor))

VARIANT = Variant(
    "lode_saturation", "lode_hardening with the dilatancy factor 1 - k_c psi_s tanh(psi/"
    "psi_s): linear near the critical line, bounded for dense states",
    strain_rate=strain_rate, stress=stress, relaxation=lode_hardening.relaxation,
    uses=("alpha1",), params=PARAMS,
    free=(*lode_hardening.VARIANT.free, "psi_s"),
    priors=DILATANCY_PRIOR, coordinates=LODE_COORDINATES,
)
