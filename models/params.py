"""GSH material parameters: the registry of canonical names and the `Params` PyTree.

The registry is the one place where a parameter's unit, physical bounds, default and
meaning are written down (rendered into docs/inputs.md). `Params` is the typed container the
integrator takes: a NamedTuple, hence a PyTree, so the same code is `jit`-ed, `vmap`-ped
over parameter sets and differentiated with respect to any field.

Units. Stresses in Pa, densities in kg/m^3. The granular temperature `T_g` is carried as
a specific energy [m^2/s^2]; with it `lambda T_g` and `lambda1 T_g` are rates [1/s],
`eta_g = eta1 T_g` is a viscosity [Pa s] and `rho b T_g^2` an energy density [Pa].
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


@dataclass(frozen=True)
class ParamSpec:
    """One canonical parameter: its key in parameter files, unit, bounds and default."""

    name: str
    unit: str
    lower: float
    upper: float
    default: float | None
    doc: str
    lower_open: bool = True
    upper_open: bool = False
    coordinate: str = "log"  # how inference samples it (models.likelihood): log, logit, identity
    prior_scale: float = 1.0  # default prior width in that coordinate


INF = math.inf

# Defaults are a documented, plausible starting point for a medium-dense quartz sand, chosen
# by hand so that drained and undrained scenes at 100-400 kPa stay inside the convex region.
# They are NOT fitted values. Ratios follow the seed's hypoplastic comparison (section
# "The Hypoplastic Regime"): 1-alpha = 0.22, lambda1/lambda = 0.09, zeta1/eta1 = 0.33,
# lambda*sqrt(eta1/gamma1) = 114.
REGISTRY: dict[str, ParamSpec] = {
    s.name: s
    for s in [
        ParamSpec("B0", "Pa", 0.0, INF, 4.0e9, "elastic energy scale (den2, den4)"),
        ParamSpec("xi", "-", 0.0, INF, 5.0 / 3.0, "shear to compression stiffness ratio (den2)"),
        ParamSpec("rho_cp", "kg/m^3", 0.0, INF, 1620.0, "random close packing density (den4)"),
        ParamSpec("rho_lp", "kg/m^3", 0.0, INF, 1250.0, "random loose packing density (den4)"),
        ParamSpec("n_B", "-", 0.0, INF, 0.15, "exponent of B1(rho) (den4; the seed uses 0.15)"),
        ParamSpec("n_D", "-", 0.0, INF, 0.5,
                  "exponent of Delta in w1, stiffness ~ P^(n_D/(1+n_D)) (den2's Hertz-like "
                  "sqrt: 0.5)"),
        ParamSpec("k1", "m^3/kg", -INF, INF, None, "cap: Delta0 = k1 rho - k2 u_s^2 - k3 (den5)"),
        ParamSpec("k2", "-", -INF, INF, None, "cap: shear dependence of Delta0 (den5)"),
        ParamSpec("k3", "-", -INF, INF, None, "cap: offset of Delta0 (den5)"),
        ParamSpec("Delta1", "-", 0.0, INF, None, "cap: width of the C transition (den5)"),
        ParamSpec("b0", "s^2/m^2", 0.0, INF, 0.1, "granular heat capacity scale, b(rho) (n4c)"),
        ParamSpec("a", "-", 0.0, 1.0, 0.1, "exponent of b(rho) (den11; the seed uses ~0.1)",
                  lower_open=False),
        ParamSpec("alpha", "-", 0.0, 1.0, 0.78, "reversible stress reduction 1-alpha (n3, n12)",
                  lower_open=False, upper_open=True),
        ParamSpec("lambda", "s/m^2", 0.0, INF, 114.0, "shear strain relaxation 1/tau (n2a)",
                  lower_open=False),
        ParamSpec("lambda1", "s/m^2", 0.0, INF, 10.26, "trace strain relaxation 1/tau1 (n2a)",
                  lower_open=False),
        ParamSpec("eta1", "Pa s^3/m^2", 0.0, INF, 1.0e6, "granular shear viscosity eta_g/T_g",
                  lower_open=False),
        ParamSpec("zeta1", "Pa s^3/m^2", 0.0, INF, 3.3e5, "granular bulk viscosity zeta_g/T_g",
                  lower_open=False),
        ParamSpec("gamma0", "Pa s^3/m^4", 0.0, INF, 1.0e-2, "T_g relaxation, linear part (n13)",
                  lower_open=False),
        ParamSpec("gamma1", "Pa s^5/m^6", 0.0, INF, 1.0e6, "T_g relaxation, quadratic part (n13)",
                  lower_open=False),
        ParamSpec("alpha1", "-", -INF, INF, 0.0,
                  "[later GSH] shear sustains compression (variant 'alpha1')"),
    ]
}

CAP_NAMES = ("k1", "k2", "k3", "Delta1")


class Params(NamedTuple):
    """Material parameters of the GSH energy and transport coefficients (SI units).

    Field names are the canonical keys, except `lambda_` for the key `lambda`.
    """

    B0: ArrayLike
    xi: ArrayLike
    rho_cp: ArrayLike
    rho_lp: ArrayLike
    n_B: ArrayLike
    n_D: ArrayLike
    k1: ArrayLike
    k2: ArrayLike
    k3: ArrayLike
    Delta1: ArrayLike
    b0: ArrayLike
    a: ArrayLike
    alpha: ArrayLike
    lambda_: ArrayLike
    lambda1: ArrayLike
    eta1: ArrayLike
    zeta1: ArrayLike
    gamma0: ArrayLike
    gamma1: ArrayLike
    alpha1: ArrayLike
    # parameters a variant registers itself (models.variants), canonical name -> value; a
    # dict is a PyTree, so they are traced, batched and differentiated like the fields
    extra: dict = {}  # noqa: RUF012 (never mutated: `with_values` builds a new dict)

    @property
    def rho_lp_star(self) -> ArrayLike:
        """The constant rho*_lp of den4, from rho_lp = (11 rho_cp + 9 rho*_lp)/20."""
        return (20.0 * self.rho_lp - 11.0 * self.rho_cp) / 9.0

    def to_dict(self) -> dict[str, float]:
        """Canonical names -> floats (the file representation)."""
        out = {key_of(f): float(getattr(self, f)) for f in self._fields if f != "extra"}
        return out | {k: float(v) for k, v in self.extra.items()}

    def value(self, name: str) -> ArrayLike:
        """The parameter called `name` (canonical key), a field or a variant's own."""
        return self.extra[name] if name in self.extra else getattr(self, field_of(name))

    def with_values(self, values: Mapping[str, ArrayLike]) -> Params:
        """A copy with the parameters `values` (canonical keys) replaced."""
        own = {k: v for k, v in values.items() if k in self.extra}
        fields = {field_of(k): v for k, v in values.items() if k not in own}
        return self._replace(**fields, extra={**self.extra, **own})


def field_of(key: str) -> str:
    """Canonical file key -> `Params` field name."""
    return "lambda_" if key == "lambda" else key


def key_of(field: str) -> str:
    """`Params` field name -> canonical file key."""
    return "lambda" if field == "lambda_" else field


class ParamError(ValueError):
    """A parameter set that is not acceptable; the message names the parameter."""


def has_cap(values: Mapping[str, float]) -> bool:
    """`C` is used only when all of k1, k2, k3, Delta1 are given (den5; docs/physics.md)."""
    return all(values.get(k) is not None for k in CAP_NAMES)


def energy_terms(values: Mapping[str, Any], free: Iterable[str] = ()) -> dict[str, bool]:
    """The energy's static terms (`models.Terms` fields) a parameter set needs: the cap
    `C` when all of k1, k2, k3, Delta1 are given (den5), the exponent `n_D` when it is
    free or given other than 1/2 (`values` may hold numbers or priors)."""
    n_D = values.get("n_D")
    given = n_D is not None and not isinstance(n_D, Mapping) and float(n_D) != 0.5
    return {"cap": has_cap(values), "exponent": "n_D" in set(free) or given}


def checked_values(values: Mapping[str, float] | None,
                   registry: Mapping[str, ParamSpec]) -> dict[str, float]:
    """`values` merged over `registry`'s defaults and checked against its bounds.

    Raises `ParamError` (outside `jit`) for an unknown key or a value outside its bounds.
    A name without a value and without a default (GSH's cap) is left out.
    """
    values = dict(values or {})
    unknown = sorted(set(values) - set(registry))
    if unknown:
        raise ParamError(f"unknown parameter '{unknown[0]}' (known: {', '.join(registry)})")
    merged: dict[str, float] = {}
    for name, spec in registry.items():
        v = values.get(name, spec.default)
        if v is None:
            continue
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ParamError(f"parameter '{name}' must be a number, got {v!r}") from None
        if not math.isfinite(v):
            raise ParamError(f"parameter '{name}' must be finite, got {v}")
        below = v <= spec.lower if spec.lower_open else v < spec.lower
        above = v >= spec.upper if spec.upper_open else v > spec.upper
        if below or above:
            raise ParamError(
                f"parameter '{name}' = {v} outside its physical range "
                f"{'(' if spec.lower_open else '['}{spec.lower}, {spec.upper}"
                f"{')' if spec.upper_open else ']'} [{spec.unit}]"
            )
        merged[name] = v
    return merged


def make_params(values: Mapping[str, float] | None = None,
                own: Mapping[str, ParamSpec] | None = None) -> Params:
    """Build `Params` from canonical names; omitted names take the registry defaults.

    `own` are the specs of the parameters a variant registers itself (`Params.extra`).
    Raises `ParamError` (outside `jit`) for an unknown key or a value outside its bounds.
    Cap parameters that are not all given are set to 0 and `C = 1` is used.
    """
    values = dict(values or {})
    own = dict(own or {})
    checked = checked_values(values, {**REGISTRY, **own})
    extra = {k: v for k, v in checked.items() if k in own}
    merged = {k: v for k, v in checked.items() if k not in own}
    for name in CAP_NAMES:  # an omitted cap parameter: C = 1, the value is never used
        merged.setdefault(name, 1.0 if name == "Delta1" else 0.0)
    merged = {name: merged[name] for name in REGISTRY}
    if merged["rho_lp"] >= merged["rho_cp"]:
        raise ParamError(
            f"parameter 'rho_lp' = {merged['rho_lp']} must be below rho_cp = {merged['rho_cp']}"
        )
    if has_cap(values) and merged["Delta1"] <= 0.0:
        raise ParamError("parameter 'Delta1' must be positive when the cap C is used")
    f64 = lambda v: jnp.asarray(v, dtype=jnp.float64)  # noqa: E731
    return Params(**{field_of(k): f64(v) for k, v in merged.items()},
                  extra={k: f64(v) for k, v in extra.items()})


def default_params() -> Params:
    """The registry defaults (a documented starting point, not a calibration)."""
    return make_params({})


def stack_params(sets: list[Params]) -> Params:
    """Stack parameter sets along a leading batch axis, for `jax.vmap(simulate)`."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float64) for x in xs]), *sets)
