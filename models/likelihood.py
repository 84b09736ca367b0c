"""The GSH likelihood as a NumPyro model: a plain function over pure `simulate`.

Free parameters are sampled in unconstrained, better identified coordinates
(DESIGN.md section 5) and mapped back to canonical names as deterministic sites:

| parameter | coordinate |
|---|---|
| positive ones (`B0`, `lambda`, `eta1`, ...) | `log x` |
| `alpha` | `logit(1 - alpha)`, the reversible fraction `1-alpha` in (0, 1) |
| `lambda1` with `lambda` free | `log(lambda1/lambda)` |
| `zeta1` with `eta1` free | `log(zeta1/eta1)` |
| `gamma1` with `eta1` free | `log(gamma1/eta1)` (so `Lambda` moves with `lambda` alone) |
| `alpha1` | `alpha1` itself |

Each prior is Normal in its coordinate: `loc` at the registry default (or the job's
value), `scale` 1 (a factor e) unless the job sets one. Each test has its own scene
(initial state from its metadata); all share the material parameters. Noise per channel
(`q` in kPa, `eps_v`) is inferred, Gaussian or Student-t (robust). A failed solve adds
`-inf` (a divergence for NUTS), its points are masked, and nothing becomes NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .integrate import SolverConfig, simulate
from .params import REGISTRY, Params, field_of
from .scenes import Scene
from .status import Status

RATIO_OF = {"lambda1": "lambda", "zeta1": "eta1", "gamma1": "eta1"}


def coordinate(name: str, free: Sequence[str]) -> str:
    """How the parameter `name` is sampled, given the other free names."""
    if name == "alpha":
        return "logit1m"
    if name == "alpha1":
        return "identity"
    if RATIO_OF.get(name) in free:
        return f"ratio:{RATIO_OF[name]}"
    return "log"


def to_coordinate(name: str, value: float, free: Sequence[str], values: dict) -> float:
    """Canonical value -> sampling coordinate (for prior locations and initial points)."""
    c = coordinate(name, free)
    if c == "logit1m":
        return float(np.log((1 - value) / value))
    if c == "identity":
        return float(value)
    if c.startswith("ratio:"):
        return float(np.log(value / values[c.split(":")[1]]))
    return float(np.log(value))


@dataclass(frozen=True)
class Prior:
    """Normal prior in the parameter's sampling coordinate."""

    loc: float
    scale: float


@dataclass(frozen=True)
class ModelSpec:
    """Static description of a calibration: free names (ordered), priors, noise model."""

    free: tuple[str, ...]
    priors: dict[str, Prior] = field(hash=False)
    noise: str = "gaussian"  # or "student"
    student_df: float = 4.0
    sigma_q_kpa: float = 10.0  # half-normal scale of the q noise
    sigma_v: float = 0.005  # half-normal scale of the eps_v noise

    def __post_init__(self) -> None:
        for name in self.free:
            if name not in REGISTRY:
                raise ValueError(f"unknown free parameter '{name}'")
        if self.noise not in ("gaussian", "student"):
            raise ValueError(f"noise must be 'gaussian' or 'student', got {self.noise!r}")


def default_priors(free: Sequence[str], values: dict[str, float],
                   scales: dict[str, float] | None = None) -> dict[str, Prior]:
    """Priors centred at `values` (canonical names) with scale 1 unless given."""
    scales = scales or {}
    return {n: Prior(to_coordinate(n, values[n], free, values), float(scales.get(n, 1.0)))
            for n in free}


def constrain(spec: ModelSpec, z: dict[str, jax.Array], base: Params) -> dict[str, jax.Array]:
    """Sampling coordinates -> canonical values (ratios resolved after their reference)."""
    out: dict[str, jax.Array] = {}
    for name in sorted(spec.free, key=lambda n: coordinate(n, spec.free).startswith("ratio")):
        c = coordinate(name, spec.free)
        x = z[name]
        if c == "logit1m":
            out[name] = 1.0 - jax.nn.sigmoid(x)
        elif c == "identity":
            out[name] = x
        elif c.startswith("ratio:"):
            out[name] = out[c.split(":")[1]] * jnp.exp(x)
        else:
            out[name] = jnp.exp(x)
    return out


def with_values(base: Params, values: dict[str, jax.Array]) -> Params:
    return base._replace(**{field_of(k): v for k, v in values.items()})


def gsh_model(
    spec: ModelSpec,
    base: Params,
    scenes: Sequence[Scene],
    solver: SolverConfig | None = None,
    data: Sequence[dict[str, np.ndarray]] | None = None,
) -> None:
    """NumPyro model. `data[i]` holds `q_kpa` and `eps_v` on scene i's output grid;
    `data=None` draws predictive curves."""
    z = {n: numpyro.sample(f"z_{n}", dist.Normal(spec.priors[n].loc, spec.priors[n].scale))
         for n in spec.free}
    values = constrain(spec, z, base)
    for n, v in values.items():
        numpyro.deterministic(n, v)
    p = with_values(base, values)
    sigma_q = numpyro.sample("sigma_q", dist.HalfNormal(spec.sigma_q_kpa))
    sigma_v = numpyro.sample("sigma_v", dist.HalfNormal(spec.sigma_v))
    n_failed = 0
    for i, scene in enumerate(scenes):
        res = simulate(p, scene, solver)
        ok = res.status == Status.OK
        n_failed = n_failed + (~ok).astype(jnp.int32)
        numpyro.factor(f"failed_{i}", jnp.where(ok, 0.0, -jnp.inf))
        valid = res.valid & ok
        q = jnp.where(valid, res.q / 1e3, 0.0)
        v = jnp.where(valid, res.eps_v, 0.0)
        dq = _noise(spec, q, sigma_q)
        dv = _noise(spec, v, sigma_v)
        obs_q = None if data is None else data[i]["q_kpa"]
        obs_v = None if data is None else data[i]["eps_v"]
        numpyro.sample(f"q_{i}", dq.mask(valid), obs=obs_q)
        numpyro.sample(f"eps_v_{i}", dv.mask(valid), obs=obs_v)
    numpyro.deterministic("n_failed", n_failed)


def _noise(spec: ModelSpec, mean: jax.Array, sigma: jax.Array) -> dist.Distribution:
    if spec.noise == "student":
        return dist.StudentT(spec.student_df, mean, sigma).to_event(1)
    return dist.Normal(mean, sigma).to_event(1)
