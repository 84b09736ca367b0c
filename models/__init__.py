"""GSH physics for uniform element tests: pure JAX functions, no I/O.

Energy in, everything else derived: `energy` (w1, w2 and their derivatives),
`transport` (coefficients), `rates` (the uniform GSH equations), `variants` (model
choices), `scenes` (element tests as data), `control` (unknown rates), `integrate`
(the driver).
"""

import os

# Equinox-based solvers (lineax inside optimistix's implicit adjoint of diffrax's
# Kvaerno5) raise a runtime error from inside `jit` when a linear solve goes non-finite
# (found by `gsh bench stability`, case fast_loading). With "nan" they return NaN
# instead, which the Result's status and the likelihood's -inf then handle. Read when
# equinox is first imported, so it must be set before.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax

jax.config.update("jax_enable_x64", True)

from .integrate import SOLVERS, Result, SolverConfig, default_solver, simulate  # noqa: E402
from .params import REGISTRY, ParamError, Params, default_params, make_params  # noqa: E402
from .scenes import DEFAULT_TERMS, KINDS, Scene, make_scene  # noqa: E402
from .status import Status  # noqa: E402
from .terms import Terms  # noqa: E402
from .variants import VARIANTS  # noqa: E402

__all__ = [
    "DEFAULT_TERMS", "KINDS", "REGISTRY", "SOLVERS", "VARIANTS", "ParamError", "Params",
    "Result", "Scene", "SolverConfig", "Status", "Terms", "default_params", "default_solver",
    "make_params", "make_scene", "simulate",
]
