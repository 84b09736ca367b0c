"""`lode_saturation_nD_stable`: `lode_saturation_nD` whose critical state the energy carries.

Change: none in the equations; as in `hardening_nD_stable`, `xi` is sampled as the margin
`m > 0` of the energy's convexity edge above the steady shear state,

    sqrt(xi/n_D) = (1 + m) x_c,   x_c = (1-alpha)/(lambda Delta_r f (1-kappa)),

(`models.likelihood.critical_margin`, coordinate `log m`). The Lode factor `g = 1 + kappa
s` on `1/tau` moves the steady state to `u_s = u_c/g` (`lode_hardening`), the largest in
compression (`s = -1`, `g = 1 - kappa`), while the edge `sqrt(xi/n_D)` of
`hardening_nD`'s energy sees `u_s` alone: so the margin is taken against compression's
steady state, and with `m > 0` no Lode angle reaches the edge.

Why [measured]: `hardening_nD_stable` is the first variant to pass its diagnostics on the
joint KFS set (reports/kfs, "a critical state inside the convex region"), but has no Lode
factor: its held-out extension tests miss by 88 % (RMSE over peak q), where
`lode_saturation`'s undrained fits came within 30 % for most of them. This variant puts
the two together on the same coordinate, so that the joint set is asked for extension
too, and the comparison with `hardening_nD_stable` (one more mechanism, `kappa` and
`psi_s`) is by whole-test LOO on the same tests.

Second coordinate: `lambda` is sampled as `log(lambda (1 - kappa))`, the shear relaxation
of triaxial compression. There the Lode measure is -1 throughout, so `lode_hardening`'s
`1/tau` and `u_s/u_c` read `lambda (1 - kappa)` alone (tests/test_variants.py); in
`(log lambda, logit kappa)` the compression tests' posterior is a curved ridge
`log lambda = c - log(1 - kappa)`, along which only the prior and the few states away from
compression (an oedometer unloading that turns the stress past isotropic) tell `kappa`.
Measured with `log lambda` (reports/kfs/run_joint_lode_saturation_nD_stable_log_lambda.log,
joint KFS set): step sizes 0.015 / 0.024 and 199 leapfrog steps per transition at 300 of
400 warmup iterations (40 min), against 0.044 / 0.085 and 96 for `hardening_nD_stable`;
stopped. The prior is Normal in the new coordinate, centred at the job's centres of
`lambda` and `kappa`.

Third coordinate: `lambda1` is sampled as `log(lambda1/(lambda (1-kappa)))`, relative to
the same product, where it was `log(lambda1/lambda)`. Both coordinates were found on this
variant and are now those of every Lode variant whose factor sits on `1/tau` alone
(`lode.LODE_COORDINATES`). With the ratio to
`lambda`, a step in `logit kappa` alone moved `lambda1` (through `lambda`) and with it
every compression curve, so the ridge came back along `(logit kappa, log(lambda1/lambda))`.
Measured at the joint KFS MAP with that ratio (`scripts/kfs_laplace_scan.py --checkpoint
--explain`, reports/kfs/laplace_scan_joint_lode_saturation_nD_stable.log): along the
flattest Laplace direction (-0.99 `z_kappa` +0.14 `z_lambda1`) the potential rose by 1.46
at 0.3 widths and by 215 at 1 width, where a Gaussian rises by 0.045 and 0.5; 1.4 of the
1.46 is the compression tests' log-likelihood (TMU2, TMU6, TMD7 the most changed). With
this coordinate, `logit kappa` alone changes no compression curve (tests/test_variants.py).

What it keeps: `lode_saturation_nD`'s energy and rates (dissipation `>= 0`, its
docstring); the prior is Normal in `log m`, centred where the job's prior centres of
`xi`, `n_D`, `lambda`, `kappa` put it (0.61 at the registry defaults); a centre with `m
<= 0` is refused.
"""

from __future__ import annotations

from dataclasses import replace

from . import lode_saturation_nd

VARIANT = replace(
    lode_saturation_nd.VARIANT, name="lode_saturation_nD_stable",
    doc="lode_saturation_nD with its critical state inside the energy's convex region: xi "
        "sampled as the margin of the convexity edge above the steady compression state",
    coordinates={**lode_saturation_nd.VARIANT.coordinates, "xi": "margin"},
)
