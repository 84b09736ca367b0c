"""`hardening_nD`: `hardening` with the energy's exponent of `Delta` free (`n_D`).

Change (den2): the elastic energy

    w1 = B (Delta/Delta_r)^(n_D - 1/2) sqrt(Delta) (Delta^2/(2 + n_D) + u_s^2/xi),

`B = B0 B1(rho)`, `Delta_r = 2e-3` (`models.energy.w1_of_invariants`); the seed's energy
at `n_D = 1/2`. The rate equations, the dilatancy and the relaxation are `hardening`'s.

Why [measured, derived]: the isotropic stress of this energy is
`P = B Delta_r^(1/2 - n_D) Delta^(1 + n_D)`, so the elastic stiffness grows as
`P^(n_D/(1 + n_D))`: `P^(1/3)` for the seed's Hertz-like `sqrt(Delta)`. The oedometer
tests of Karlsruhe fine sand load from 5 to 400 kPa along a convex curve (`sigma_a'`
roughly `eps_a^2.5`), which every Hertz-energy calibration drew nearly straight: too
stiff below 100 kPa, too soft above (reports/kfs, "The energy's exponent"). The density
factor `B1(rho)` is not that lever (`n_B`, `rho_cp`, `rho_lp` freed: no change); the
exponent is.

What it keeps: `w1` is still homogeneous in `u` (degree `2 + n_D`) and a function of
`(Delta, u_s^2, rho)`, so the stress, stiffness and yield are derived from it as before.
[derived] For `f(Delta, u_s) = w1` at fixed `rho`, `det Hess f ~ (1 + n_D)(1 - n_D
u_s^2/(xi Delta^2))`: convexity is lost at `u_s/Delta = sqrt(xi/n_D)` (`sqrt(2 xi)` at
1/2), where `pi_s/P = 1/sqrt(xi n_D)` is largest, so `q/p <= sqrt(3/(2 xi n_D))` in
triaxial compression; purely elastic uniaxial strain gives `K0 = (3 xi + 2 n_D - 2)/(3
xi + 2 n_D + 4)`. `Delta_r` makes `B0` the stress scale at `Delta = Delta_r` whatever
`n_D` (without it, `B0` and `n_D` move together along a ridge). The relaxation rates are
`hardening`'s (`>= 0`), so the dissipation stays non-negative.
"""

from __future__ import annotations

from dataclasses import replace

from . import hardening

# the energy's exponent is a registry parameter (every variant reads it): freeing it is
# the whole change, the rates are hardening's
VARIANT = replace(
    hardening.VARIANT, name="hardening_nD",
    doc="hardening with the energy's exponent n_D free: the stiffness grows as "
        "P^(n_D/(1+n_D)) instead of the Hertz-like P^(1/3)",
    free=(*hardening.VARIANT.free, "n_D"),
)
