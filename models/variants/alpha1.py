"""`alpha1`: shear sustains compression, `d_t Delta += alpha1 u*:v*` ([later GSH]).

The reversible addition to n3 and its reciprocal stress (n12) are `base.alpha1_strain_rate`
and `base.alpha1_stress`. With constant transport coefficients and stationary
`T_g = f |v_s|`, steady drained shear has `u_s = (1-alpha)/(lambda f)` and dilatancy
`v_ll/v_s ~ (alpha1 u_s - 3 lambda1 f Delta)/(1-alpha)` [derived]: the sign of
dilatancy follows the stress ratio, density enters only through `B1(rho)`, and the
critical state `u_s/Delta = 3 lambda1 f/alpha1` exists at one `Delta` only.
"""

from .base import Variant, alpha1_strain_rate, alpha1_stress

VARIANT = Variant(
    "alpha1", "[later GSH] shear sustains compression: d_t Delta += alpha1 u*:v*",
    strain_rate=alpha1_strain_rate, stress=alpha1_stress, uses=("alpha1",),
    free=("B0", "xi", "lambda", "lambda1", "alpha1"),
    # alpha1 enters as alpha1 u*:v* with u* ~ 1e-3: O(10-100) is needed to matter
    priors={"alpha1": {"loc": 0.0, "scale": 30.0}},
)
