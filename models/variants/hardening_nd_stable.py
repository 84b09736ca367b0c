"""`hardening_nD_stable`: `hardening_nD` whose critical state the energy carries.

Change: none in the equations; the energy's shear stiffness ratio `xi` is sampled as the
margin `m > 0` of the convexity edge above the steady shear state,

    sqrt(xi/n_D) = (1 + m) x_c,   x_c = (1-alpha)/(lambda Delta_r f),   f = sqrt(eta1/gamma1),

(`models.likelihood.critical_margin`, coordinate `log m`), so every draw has `xi >
n_D x_c^2`. `x_c` is the steady `u_s/Delta` of `friction`'s relaxation (its docstring;
`hardening`'s slowing is 1 there), `sqrt(xi/n_D)` the `u_s/Delta` where `w1` stops being
convex (den2 with the exponent of `hardening_nD`).

Why [derived, measured]: `u_s/Delta` rises towards `x_c` in drained and undrained shear
alike, whatever the density and the pressure. Where `x_c` lies beyond the edge, every
test sheared long enough leaves the convex region (`Status.YIELD`), the loosest first
(they reach the steady state at the smallest strain); where it lies inside, none does
(tests/test_variants.py). In the joint KFS posterior of `hardening_nD` the margin's 5 %
quantile is 0.05 and the draws with the steady state beyond the edge are those whose
loose specimens yield: holding them made a second mode, rejecting them a wall of
divergences at the yield edge (reports/kfs, "a late hold on the joint set"). A critical
state is a steady elastic state, so the edge beyond it is a property of the model, not a
treatment of the curves: this variant states it, and the boundary of the parameters
becomes the coordinate's `m -> 0` (`log m -> -inf`), not a cliff in the likelihood. The
prior is Normal in `log m`, centred where the job's prior centres of `xi`, `n_D`,
`lambda` put it (0.89 at the registry defaults); a centre with `m <= 0` is refused.

Measured (reports/kfs, "a critical state inside the convex region"): on the joint KFS set
the curves and whole-test LOO of `hardening_nD` (1.2 +- 5.9 apart), a posterior that
passes where `hardening_nD`'s failed, and `m` 0.14 / 0.31 / 0.51 (5 / 50 / 95 %). Below
about 0.15 the data are silent and the prior decides (scripts/kfs_margin_prior.py).
"""

from __future__ import annotations

from dataclasses import replace

from . import hardening_nd

VARIANT = replace(
    hardening_nd.VARIANT, name="hardening_nD_stable",
    doc="hardening_nD with its critical state inside the energy's convex region: xi "
        "sampled as the margin of the convexity edge above the steady shear state",
    coordinates={**hardening_nd.VARIANT.coordinates, "xi": "margin"},
)
