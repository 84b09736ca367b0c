"""Model variants: named additions to the seed's rate equations and stress.

`seed` is the model of the seed paper; `alpha1` adds the [later GSH] term by which shear
sustains compression; `friction`, `critical`, `lode`, `hardening` and `lode_hardening`
make its transport coefficients functions of the state, one mechanism each
(`lode_hardening` combines two), `lode_dilatancy` puts the Lode factor on the dilatancy
too, `lode_volume` divides the volumetric relaxation by it and `lode_saturation` bounds
the dilatancy of dense states, `hardening_nD` frees the energy's exponent of `Delta`
(`lode_saturation_nD` on `lode_saturation`), and `hardening_nD_stable` and
`lode_saturation_nD_stable` keep their critical state inside the energy's convex region;
each builds on an earlier one (their modules derive what
each changes). What a variant may change is in `base`. Adding a variant is one module
defining `VARIANT` plus one line below; the CLI, job checks, inference and reports list
the variants from `VARIANTS`.
"""

from __future__ import annotations

from . import (
    alpha1,
    critical,
    friction,
    hardening,
    hardening_nd,
    hardening_nd_stable,
    lode,
    lode_dilatancy,
    lode_hardening,
    lode_saturation,
    lode_saturation_nd,
    lode_saturation_nd_stable,
    lode_volume,
    seed,
)
from .base import Variant

VARIANTS: dict[str, Variant] = {
    m.VARIANT.name: m.VARIANT
    for m in (seed, alpha1, friction, critical, lode, hardening, lode_hardening,
              lode_dilatancy, lode_saturation, lode_volume, hardening_nd, lode_saturation_nd,
              hardening_nd_stable, lode_saturation_nd_stable)
}


def get_variant(name: str) -> Variant:
    """The variant called `name`; `ValueError` naming the choices otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown model '{name}' (choose from {', '.join(VARIANTS)})") from None


__all__ = ["VARIANTS", "Variant", "get_variant"]
