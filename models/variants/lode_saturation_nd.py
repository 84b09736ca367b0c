"""`lode_saturation_nD`: `lode_saturation` with the energy's exponent of `Delta` free (`n_D`).

Change (den2): the elastic energy of `hardening_nD`,

    w1 = B (Delta/Delta_r)^(n_D - 1/2) sqrt(Delta) (Delta^2/(2 + n_D) + u_s^2/xi),

under `lode_saturation`'s rate equations (Lode factor on the shear relaxation, dilatancy
factor `1 - k_c psi_s tanh(psi/psi_s)`, `hardening`'s slowing); `n_D = 1/2` is
`lode_saturation`.

Why [measured]: the two mechanisms were found on different test kinds and neither
contains the other. `hardening_nD` leads the drained and the oedometer sets' whole-test
LOO (`n_D` 1.1 and 2.1, away from the Hertz-like 1/2) but has no Lode factor, so its
extension is as strong as its compression; `lode_saturation` leads the undrained set with
extension tests and draws the oedometer loading branch nearly straight (reports/kfs,
"The energy's exponent"). Together they are the candidate for every set at once.

What it keeps: the energy is `hardening_nD`'s (convexity, yield and `K0` derived there,
`models/variants/hardening_nd.py`), the rates `lode_saturation`'s (reciprocal pair,
non-negative relaxation), so the dissipation stays `>= 0`.
"""

from __future__ import annotations

from dataclasses import replace

from . import lode_saturation

VARIANT = replace(
    lode_saturation.VARIANT, name="lode_saturation_nD",
    doc="lode_saturation with the energy's exponent n_D free (hardening_nD's "
                "energy): Lode-dependent shear, bounded dilatancy, stiffness ~ P^(n_D/(1+n_D))",
    free=(*lode_saturation.VARIANT.free, "n_D"),
)
