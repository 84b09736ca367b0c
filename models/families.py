"""Model families: which parameters a model name has, and how its parameter set is built.

A model is named once, in a job or on the command line: a GSH variant (`seed`, `alpha1`,
`models.variants`) or `hypoplastic` (`models.hypoplastic`). Everything that depends on
the family (parameter registry, container, the state the driver integrates) is looked
up here from that name, so the CLI, jobs, inference and reports list the same choices.
"""

from __future__ import annotations

from collections.abc import Mapping

from . import hypoplastic
from .params import REGISTRY as GSH_REGISTRY
from .params import ParamSpec, make_params
from .variants import VARIANTS

HYPOPLASTIC = "hypoplastic"
MODELS: tuple[str, ...] = (*VARIANTS, HYPOPLASTIC)


def check_model(model: str) -> str:
    """`model` if it is known; `ValueError` naming the choices otherwise."""
    if model not in MODELS:
        raise ValueError(f"unknown model '{model}' (choose from {', '.join(MODELS)})")
    return model


def is_hypoplastic(model: str) -> bool:
    return check_model(model) == HYPOPLASTIC


def registry(model: str) -> dict[str, ParamSpec]:
    """The parameters of `model`: its family's registry plus those its variant registers."""
    if is_hypoplastic(model):
        return hypoplastic.REGISTRY
    return {**GSH_REGISTRY, **VARIANTS[model].specs}


def coordinates(model: str) -> dict[str, str]:
    """The sampling coordinates `model`'s variant sets for shared parameters."""
    return {} if is_hypoplastic(model) else VARIANTS[model].coordinates


def own_specs(model: str) -> dict[str, ParamSpec]:
    """The parameters `model`'s variant registers itself (none for the families' own)."""
    return {} if is_hypoplastic(model) else VARIANTS[model].specs


def foreign_parameter(model: str, values: Mapping[str, float],
                      free: tuple[str, ...] | list[str] = ()) -> tuple[str, list[str]] | None:
    """A parameter of the shared container that only other variants read (e.g. `alpha1`
    for `seed`), set to a non-zero value or freed: `(name, the models that use it)`."""
    if is_hypoplastic(model):
        return None
    users = {n: [m for m, v in VARIANTS.items() if n in v.uses]
             for v in VARIANTS.values() for n in v.uses}
    for name, models_ in sorted(users.items()):
        if model not in models_ and (name in free or values.get(name, 0.0) not in (0, 0.0)):
            return name, models_
    return None


def make(model: str, values: Mapping[str, float] | None = None):
    """The parameter container of `model` (`Params` or `HypoParams`) from canonical names,
    defaults for the rest; `ParamError` names a bad value."""
    if is_hypoplastic(model):
        return hypoplastic.make_hypo_params(values)
    return make_params(values, own_specs(model))
