"""The GSH likelihood as a NumPyro model: a plain function over pure `simulate`.

Free parameters are sampled in unconstrained, better identified coordinates
(docs/physics.md) and mapped back to canonical names as deterministic sites:

| parameter | coordinate |
|---|---|
| positive ones (`B0`, `lambda`, `eta1`, ...) | `log x` |
| `alpha` | `logit(1 - alpha)`, the reversible fraction `1-alpha` in (0, 1) |
| `lambda1` with `lambda` free | `log(lambda1/lambda)` |
| `zeta1` with `eta1` free | `log(zeta1/eta1)` |
| `gamma1` with `eta1` free | `log(gamma1/eta1)` (so `Lambda` moves with `lambda` alone) |
| `B0` with `alpha` free | `log K`, `K = B0 (1-alpha)^(2+n_D)` (`5/2` for the seed's energy) |
| `alpha1` | `alpha1` itself (`log alpha1` in `critical`, `lode`, `hardening`, where it is > 0) |
| `xi` in the `*_nD_stable` variants | `log m`, `m = sqrt(xi/n_D)/x_c - 1 > 0` (`critical_margin`) |
| `lambda` in `lode`, `lode_hardening`, `lode_saturation*` | `log(lambda (1-kappa))` |
| `lambda1` in the Lode variants | `log(lambda1/(lambda (1-kappa)))` |
| `rho_cp` (GSH) | `log(rho_cp - max rho0)`, above every test's initial density |
| `rho_lp` (GSH) | `log(min rho0 - rho_lp)`, below every test's initial density |
| a variant's own (`k_c`, `kappa`, ...) | the coordinate it registers (`log`; `logit` in (0, 1)) |
| hypoplastic `e_d0` | `logit(e_d0/e_top)`, `e_top = min(e_c0, min_k b_k)` (below) |
| hypoplastic `e_i0` | `log(e_i0/e_bottom - 1)`, `e_bottom = smax(e_c0, max_k b_k)` (below) |
| other hypoplastic ones (`phi_c`, `h_s`, `n`, ...) | `log x` |

The packing densities are sampled relative to the job's tests (`ModelSpec.rho0_range`,
fitted and held out): `rho_lp < rho0 < rho_cp` holds for every test by construction, so
the constraint of den4 is not a wall in the posterior. The energy's other limits
(`rho*_lp < rho < rho_cp` along a curve, convexity) stay failure statuses of the solve.
Hypoplasticity's densest void ratio is sampled the same way (`ModelSpec.initial_states`,
`(e0, p0)` of every test): below `e_top` (`hypoplastic.densest_admissible`) every test
starts looser than Bauer's `e_d(p0)` and `e_d0 < e_c0` holds. As `logit(e_d0/e_c0)` it
was a wall where the dense oedometer OE11 starts at `e_d(p0)`: 621 divergent transitions
of 6000 on the KFS oedometer set, the posterior's upper tail of `e_d0` at the wall.
`b_k = e0_k exp((3 p0_k/h_s)^n)` is the void ratio at `p = 0` of the Bauer line through
test k's initial state (`hypoplastic.initial_limits`).
The loosest void ratio is sampled above `e_bottom` (`loosest_bottom`), so every test
starts denser than Bauer's `e_i(p0)` and `e_c0 < e_i0`. As `log(e_i0/e_c0 - 1)` nothing
kept the loose tests inside: 28 % of the KFS joint baseline's draws started TMD4 or TMD5
looser than `e_i(p0)`, and every draw of the Fundao tailings baseline its four loosest
tests. `e_bottom` is a smooth maximum (`LOOSEST_SMOOTHING`): the plain maximum kinks
where `e_c0` and the loosest test's `b_k` cross, and on the KFS drained set they cross
at the posterior's mode (1.145 against 1.146): NUTS stalled on the kink.

`K` is the only combination of `B0` and `alpha` that element tests see: `w1` is
homogeneous of degree `2 + n_D` in `u` (5/2 for the seed's `n_D = 1/2`), so scaling
`1-alpha` by `c` and `B0` by `c^(-2-n_D)`
leaves every curve unchanged (tests/test_facts.py). With both free, `1-alpha` is then
prior-only, and the report says so.

`m` is the margin of the energy's convexity edge `u_s/Delta = sqrt(xi/n_D)` above the
variant's steady shear ratio of compression `x_c` (the largest over Lode angles where a
Lode factor weakens extension): with `m > 0` by construction a critical state lies inside
the convex region. `lambda (1-kappa)` is the shear relaxation that triaxial compression and
oedometric loading see (their Lode factor is `1 - kappa` throughout): with `kappa` left to
its prior by such tests, `log lambda` and `logit kappa` lie on a curved ridge, the new
coordinate and `kappa` do not. `lambda1` is then taken relative to the same product (not
to `lambda`): a ratio to `lambda` would move `lambda1` with `kappa` at a fixed product, and
put the ridge back along `(logit kappa, log(lambda1/lambda))`.

Each prior is Normal in its coordinate: `loc` at the registry default (or the job's
value), `scale` 1 (a factor e) unless the job sets one. Each test has its own scene
(initial state from its metadata); all share the material parameters. Each test kind is
compared on what it measures (`OBSERVED`: drained `q`, `eps_v`; undrained `q`, `p`;
oedometric `sigma_a`); noise per channel is inferred, Gaussian or Student-t (robust).

Noise scale (`ModelSpec.noise_scale`): `absolute`, one `sigma` per channel in the channel's
unit; or `stress`, where a stress channel's `sigma` is a fraction of each test's stress
level (its largest measured value, `noise_levels`), so a test at 400 kPa does not
outweigh one at 50 kPa by the square of their stresses; `eps_v` stays absolute.

A curve that reaches the yield edge (`Status.YIELD`: the elastic energy stops being
convex, the control's stiffness goes singular) is continued as ideally plastic: its
values are held at the last point before yield (`held_curves`). At the limit point the
tangent stiffness vanishes, so the held curve joins the computed one without a jump in
value, and the likelihood stays finite on both sides of the boundary where the yield
strain crosses the end of the test, instead of a `-inf` wall that NUTS meets as
divergences (`yield_edge = "plastic"`, the default; "reject" treats a yield as a failed
solve). A dilating specimen that reaches random loose packing (`Status.LOOSE`, density
below `rho_lp`) is continued the same way, at the crossing of `rho_lp` interpolated
between output points (`integrate._held_at_crossing`), so the held values move
continuously with the parameters: as a failed solve it was a `-inf` wall next to the
drained KFS posterior (loose specimens of `alpha1` dilate), where NUTS's step size fell
to 1e-155. A loose undrained specimen that liquefies (`p'` to a tenth of its start and
below) relaxes ever faster in the variants whose rates grow as `1/Delta`, until a fixed
RK4 step is unstable there (`Status.STIFF`); it is held at the last stable step, within
that step's `p'` (a few kPa) of the exact solution, which goes on to `p' = q = 0`. Near
the yield edge the stages see the vanishing stiffness as `STIFF` before the control's
determinant changes sign; it is held the same way (as a failed solve it put a `-inf`
into the bundled job's potential across yield). Before
that check RK4 went on past its stability limit and returned stresses of 50 GPa with
status OK. The hold presumes that a `STIFF` step is a state near the edge or liquefying;
a step merely too long for a stiff stretch of an exact curve far from the edge would be
held too, a numerical event read as a plastic one (the oedometer unloading at one step
per output interval, `integrate.MAX_STRAIN_STEP_OEDOMETRIC`): the default steps are
chosen so that the exact curves of the KFS jobs pass. Any other failed solve (and a
yield or loose state at the first point) adds `-inf` (a divergence for NUTS), its points
are masked, and nothing becomes NaN.

A late hold (`ModelSpec.yield_hold_from`, a fraction of each test's points) holds only a
yield in the last part of a test and rejects an earlier one: the likelihood stays smooth
where the yield strain crosses the test's end, and a posterior mode whose curves are held
over long stretches (the joint KFS set's second mode) is excluded. On that set it moved
the wall into the typical set rather than out of it (reports/kfs/README.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax.typing import ArrayLike

from .families import coordinates, is_hypoplastic, own_specs, registry
from .hypoplastic import densest_admissible, initial_limits
from .integrate import SolverConfig, default_solver, simulate
from .params import Params
from .scenes import Scene
from .status import Status
from .variants.friction import steady_shear_ratio

RATIO_OF = {"lambda1": "lambda", "zeta1": "eta1", "gamma1": "eta1"}
PACKING = {"rho_cp": "above:rho0", "rho_lp": "below:rho0"}  # GSH's packing densities
NOISE_SCALES = ("absolute", "stress")
YIELD_EDGES = ("plastic", "reject")
# where the elastic solution ends: the energy's convexity limit, a control that finds no
# rates there (a limit point in a mixed stress-strain control), or a dilating specimen at
# random loose packing (below rho_lp w1 is not jointly convex in (rho, Delta): it cannot
# loosen further, so the curve goes on at constant volume and stress, a critical state at
# rho_lp; `Status.LIMIT` names a control with no rates where Newton's iterates straddle
# the sign change of its stiffness, `Status.CONTROL` one that found no convergence)
# ... or a step too stiff for RK4 (`Status.STIFF`): the variants whose rates grow as
# 1/Delta relax ever faster as a loose undrained specimen liquefies, and the exact
# solution goes on to p' = q = 0 (Kvaerno5 at rtol 1e-7 on KFS TMU11,
# tests/test_status.py); near the yield edge the stages see the vanishing stiffness first
PLASTIC = (Status.YIELD, Status.CONTROL, Status.LOOSE, Status.STIFF, Status.LIMIT)


def coordinate(name: str, free: Sequence[str], model: str = "seed") -> str:
    """How the parameter `name` of `model` is sampled, given the other free names."""
    if is_hypoplastic(model):
        return {"e_d0": "densest", "e_i0": "loosest"}.get(name, "log")
    if name in coordinates(model):
        return coordinates(model)[name]
    if name == "alpha":
        return "logit1m"
    if name == "alpha1":
        return "identity"
    if name in PACKING:
        return PACKING[name]
    own = own_specs(model)
    if name in own:
        return own[name].coordinate
    if name == "B0" and "alpha" in free:
        return "K"
    if RATIO_OF.get(name) in free:
        return f"ratio:{RATIO_OF[name]}"
    return "log"


def steady_compression_ratio(lambda_, alpha, eta1, gamma1, kappa=0.0):
    """`x_c = (1-alpha)/(lambda Delta_r f (1-kappa))`: the largest steady `u_s/Delta` of
    shear at any Lode angle, reached in triaxial compression. `(1-alpha)/(lambda Delta_r
    f)` is `friction`'s (`models.variants.friction.steady_shear_ratio`, `hardening`'s
    slowing is 1 there); a Lode factor `g = 1 + kappa s` on `1/tau` divides it by `g`,
    `1 - kappa` in compression (`models.variants.lode_hardening`); `kappa = 0` without one."""
    return steady_shear_ratio(lambda_, alpha, eta1, gamma1) / (1.0 - kappa)


def critical_margin(xi, n_D, lambda_, alpha, eta1, gamma1, kappa=0.0):
    """`m = sqrt(xi/n_D)/x_c - 1`: how far the energy's convexity edge `u_s/Delta =
    sqrt(xi/n_D)` (`models.energy.w1_of_invariants`, blind to the Lode angle) lies beyond
    the steady shear state `x_c` of compression (`steady_compression_ratio`). `m > 0`: a
    critical state that the energy carries elastically at every Lode angle; `m <= 0`:
    every long enough compression ends at the yield edge."""
    x_c = steady_compression_ratio(lambda_, alpha, eta1, gamma1, kappa)
    return (xi / n_D) ** 0.5 / x_c - 1.0


def xi_of_margin(m, n_D, lambda_, alpha, eta1, gamma1, kappa=0.0):
    """The inverse of `critical_margin` in `xi`: `xi = n_D (x_c (1 + m))^2`."""
    return n_D * (steady_compression_ratio(lambda_, alpha, eta1, gamma1, kappa)
                  * (1.0 + m)) ** 2


_MARGIN_OF = ("n_D", "lambda", "alpha", "eta1", "gamma1", "kappa")  # what x_c, the edge read


def margin_inputs(value: Callable[[str], ArrayLike], has: Callable[[str], bool]) -> list:
    """`critical_margin`'s arguments after `xi`, read with `value`; `kappa` is 0 where the
    variant has no Lode factor (`has("kappa")` false)."""
    return [value(n) if n != "kappa" or has(n) else 0.0 for n in _MARGIN_OF]


def packing_gap(name: str, value: float, rho0_range: tuple[float, float] | None) -> float:
    """How far `rho_cp` lies above the densest test (`rho_lp` below the loosest), the
    quantity whose log is sampled; `ValueError` naming the limit where it is not positive."""
    if rho0_range is None:
        raise ValueError(f"'{name}' is sampled relative to the tests' initial densities: "
                         "rho0_range is needed")
    lo, hi = rho0_range
    gap = value - hi if name == "rho_cp" else lo - value
    if not gap > 0:
        side = f"above the densest test's rho0 = {hi:.1f}" if name == "rho_cp" else \
            f"below the loosest test's rho0 = {lo:.1f}"
        raise ValueError(f"{name} = {value:.1f} kg/m^3 must lie {side} kg/m^3")
    return float(gap)


def densest_top(e_c0: ArrayLike, h_s: ArrayLike, n: ArrayLike,
                initial_states: Sequence[tuple[float, float]] | None) -> jax.Array:
    """`e_top`, the bound of hypoplasticity's `e_d0` coordinate: Bauer's order below
    `e_c0` and every test looser than `e_d(p0)` (`hypoplastic.densest_admissible`)."""
    if not initial_states:
        raise ValueError("'e_d0' is sampled below the tests' densest admissible value: "
                         "initial_states is needed")
    return jnp.minimum(e_c0, densest_admissible(h_s, n, initial_states))


# Width s of `loosest_bottom`'s smooth maximum, in log void ratio: it lies above the plain
# maximum by s log 2 = 1.4 % where e_c0 and one test's bound cross, by at most
# s log(1 + tests) if all were equal; a bound 10 % below the largest moves it by 1e-4.
LOOSEST_SMOOTHING = 0.02


def loosest_bottom(e_c0: ArrayLike, h_s: ArrayLike, n: ArrayLike,
                   initial_states: Sequence[tuple[float, float]] | None) -> jax.Array:
    """`e_bottom`, the bound of hypoplasticity's `e_i0` coordinate: a smooth maximum,
    `s logsumexp(log x / s)`, of `e_c0` (Bauer's order) and every test's
    `e0 exp((3 p0/h_s)^n)` (`hypoplastic.initial_limits`), so every test starts denser
    than `e_i(p0)`. It is never below the plain maximum, so the bound holds exactly."""
    if not initial_states:
        raise ValueError("'e_i0' is sampled above the tests' loosest admissible value: "
                         "initial_states is needed")
    logs = jnp.concatenate([jnp.log(jnp.atleast_1d(e_c0)),
                            jnp.log(initial_limits(h_s, n, initial_states))])
    s = LOOSEST_SMOOTHING
    return jnp.exp(s * jax.scipy.special.logsumexp(logs / s))


def to_coordinate(name: str, value: float, free: Sequence[str], values: dict,
                  model: str = "seed", rho0_range: tuple[float, float] | None = None,
                  initial_states: Sequence[tuple[float, float]] | None = None) -> float:
    """Canonical value -> sampling coordinate (for prior locations and initial points);
    `ValueError` naming the parameter where the value lies outside the coordinate's range."""
    c = coordinate(name, free, model)
    if c == "densest":
        top = float(densest_top(values["e_c0"], values["h_s"], values["n"], initial_states))
        if not 0 < value < top:
            raise ValueError(
                f"{name} = {value:g} must lie in (0, {top:.4f}): below e_c0 = "
                f"{values['e_c0']:g} and below e0 exp((3 p0/h_s)^n) of every test, so that "
                "each starts looser than Bauer's densest e_d(p0)")
        return float(np.log(value / (top - value)))
    if c == "loosest":
        bottom = float(loosest_bottom(values["e_c0"], values["h_s"], values["n"],
                                      initial_states))
        if not value > bottom:
            raise ValueError(
                f"{name} = {value:g} must lie above {bottom:.4f}: above e_c0 = "
                f"{values['e_c0']:g} and above e0 exp((3 p0/h_s)^n) of every test (a smooth "
                "maximum), so that each starts denser than Bauer's loosest e_i(p0)")
        return float(np.log(value / bottom - 1.0))
    if c in ("log", "K", "compression", "compression_ratio") and not value > 0:
        raise ValueError(f"{name} = {value:g} must be > 0 (it is sampled as log {name})")
    if c in ("logit", "logit1m") and not 0 < value < 1:
        raise ValueError(f"{name} = {value:g} must lie in (0, 1)")
    if c in PACKING.values():
        return float(np.log(packing_gap(name, value, rho0_range)))
    if c == "margin":
        got = margin_inputs(values.__getitem__, values.__contains__)
        m = critical_margin(value, *got)
        if not m > 0:
            x_c = steady_compression_ratio(*got[1:])
            raise ValueError(
                f"{name} = {value:g} puts the energy's convexity edge u_s/Delta = "
                f"sqrt(xi/n_D) = {(value / values['n_D']) ** 0.5:.3g} at or below the "
                "steady shear state of compression (1-alpha)/(lambda Delta_r f (1-kappa)) = "
                f"{x_c:.3g}: raise xi or lambda")
        return float(np.log(m))
    if c == "logit1m":
        return float(np.log((1 - value) / value))
    if c == "identity":
        return float(value)
    if c == "logit":
        return float(np.log(value / (1 - value)))
    if c.startswith("ratio:"):
        return float(np.log(value / values[c.split(":")[1]]))
    if c == "K":
        return float(np.log(value * (1 - values["alpha"]) ** (2.0 + values["n_D"])))
    if c == "compression":
        return float(np.log(value * (1 - values["kappa"])))
    if c == "compression_ratio":
        return float(np.log(value / (values["lambda"] * (1 - values["kappa"]))))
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
    noise_scale: str = "absolute"  # or "stress": stress noise relative to each test's level
    yield_edge: str = "plastic"  # or "reject": a curve that yields adds -inf
    # with "plastic": only a yield at or after this fraction of a test's points is held,
    # an earlier one is a failed solve (`held_curves`)
    yield_hold_from: float = 0.0
    sigma_rel: float = 0.05  # half-normal scale of a relative stress noise
    solver: tuple[tuple[str, object], ...] = ()  # overrides of each scene's default solver
    rho0_range: tuple[float, float] | None = None  # lowest, highest initial density [kg/m^3]
    # `(e0, p0 [Pa])` of every test, held out too: hypoplasticity's `e_d0` lies below them
    initial_states: tuple[tuple[float, float], ...] | None = None
    model: str = "seed"  # a GSH variant or "hypoplastic" (models.families)

    def __post_init__(self) -> None:
        for name in self.free:
            if name not in registry(self.model):
                raise ValueError(f"unknown free parameter '{name}' of model '{self.model}'")
        if self.noise not in ("gaussian", "student"):
            raise ValueError(f"noise must be 'gaussian' or 'student', got {self.noise!r}")
        packing = [n for n in self.free if coordinate(n, self.free, self.model) in
                   PACKING.values()]
        if packing and self.rho0_range is None:
            raise ValueError(f"free '{packing[0]}' needs rho0_range (the tests' initial "
                             "densities)")
        limits = [n for n in self.free
                  if coordinate(n, self.free, self.model) in ("densest", "loosest")]
        if limits and not self.initial_states:
            raise ValueError(f"free '{limits[0]}' needs initial_states (the tests' e0 and p0)")
        if self.yield_edge not in YIELD_EDGES:
            raise ValueError(f"yield_edge must be one of {', '.join(YIELD_EDGES)}, got "
                             f"{self.yield_edge!r}")
        if not 0.0 <= self.yield_hold_from < 1.0:
            raise ValueError(f"yield_hold_from must lie in [0, 1), got {self.yield_hold_from}")
        if self.noise_scale not in NOISE_SCALES:
            raise ValueError(f"noise_scale must be one of {', '.join(NOISE_SCALES)}, got "
                             f"{self.noise_scale!r}")

    @property
    def hold_from(self) -> float | None:
        """The `held_curves` argument: from which fraction of a test's points a yield is
        held as plastic; None where every yield is rejected."""
        return self.yield_hold_from if self.yield_edge == "plastic" else None


def solver_for(spec: ModelSpec, scene: Scene) -> SolverConfig:
    """The scene's default solver with the spec's overrides (e.g. `(("name", "tsit5"),)`);
    an `rtol` sets `atol = rtol/1000` with it."""
    overrides = dict(spec.solver)
    rtol = overrides.pop("rtol", None)
    cfg = replace(default_solver(scene), **overrides)
    return cfg if rtol is None else cfg.with_rtol(rtol)


def default_priors(free: Sequence[str], values: dict[str, float],
                   scales: dict[str, float] | None = None,
                   model: str = "seed",
                   rho0_range: tuple[float, float] | None = None,
                   initial_states: Sequence[tuple[float, float]] | None = None
                   ) -> dict[str, Prior]:
    """Priors centred at `values` (canonical names) with scale 1 unless given."""
    scales = scales or {}
    specs = registry(model)
    return {n: Prior(to_coordinate(n, values[n], free, values, model, rho0_range,
                                   initial_states),
                     float(scales.get(n, specs[n].prior_scale))) for n in free}


def reads(c: str) -> tuple[str, ...]:
    """The parameters a coordinate `c` is relative to (to be resolved before it)."""
    if c.startswith("ratio:"):
        return (c.split(":")[1],)
    bauer = ("e_c0", "h_s", "n")
    return {"K": ("alpha", "n_D"), "densest": bauer, "loosest": bauer, "compression": ("kappa",),
            "compression_ratio": ("lambda", "kappa"), "margin": _MARGIN_OF}.get(c, ())


def constrain(spec: ModelSpec, z: dict[str, jax.Array], base: Params) -> dict[str, jax.Array]:
    """Sampling coordinates -> canonical values (ratios resolved after their reference)."""
    out: dict[str, jax.Array] = {}

    def level(n: str) -> int:  # a coordinate after those it reads
        read = [r for r in reads(coordinate(n, spec.free, spec.model)) if r in spec.free]
        return 1 + max(map(level, read)) if read else 0

    def current(n: str) -> jax.Array:  # resolved already, or fixed
        if n in out:
            return out[n]
        return base.value(n) if isinstance(base, Params) else getattr(base, n)

    for name in sorted(spec.free, key=level):
        c = coordinate(name, spec.free, spec.model)
        x = z[name]
        if c == PACKING["rho_cp"]:
            out[name] = spec.rho0_range[1] + jnp.exp(x)
        elif c == PACKING["rho_lp"]:
            out[name] = spec.rho0_range[0] - jnp.exp(x)
        elif c == "densest":
            top = densest_top(current("e_c0"), current("h_s"), current("n"),
                              spec.initial_states)
            out[name] = top * jax.nn.sigmoid(x)
        elif c == "loosest":
            bottom = loosest_bottom(current("e_c0"), current("h_s"), current("n"),
                                    spec.initial_states)
            out[name] = bottom * (1.0 + jnp.exp(x))
        elif c == "margin":
            got = margin_inputs(current, lambda n: n in out or n in base.extra)
            out[name] = xi_of_margin(jnp.exp(x), *got)
        elif c == "logit1m":
            out[name] = 1.0 - jax.nn.sigmoid(x)
        elif c == "identity":
            out[name] = x
        elif c == "logit":
            out[name] = jax.nn.sigmoid(x)
        elif c.startswith("ratio:"):
            out[name] = out[c.split(":")[1]] * jnp.exp(x)
        elif c == "compression":
            out[name] = jnp.exp(x) / (1.0 - current("kappa"))
        elif c == "compression_ratio":
            out[name] = current("lambda") * (1.0 - current("kappa")) * jnp.exp(x)
        elif c == "K":
            # w1 is homogeneous of degree 2 + n_D in u (tests/test_facts.py)
            out[name] = jnp.exp(x) / (1.0 - out["alpha"]) ** (2.0 + current("n_D"))
        else:
            out[name] = jnp.exp(x)
    return out


def with_values(base: Params, values: dict[str, jax.Array]) -> Params:
    return base.with_values(values) if isinstance(base, Params) else base._replace(**values)


def stack_scenes(scenes: Sequence[Scene]) -> list[tuple[Scene, list[int]]]:
    """Group scenes of equal structure (kind, `n`, terms, number of reversals) and stack
    each group.

    A group is simulated by one `vmap`-ped, once-compiled `simulate`. The groups' static
    strain steps are unified (their largest), so members share one solver configuration.
    """
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(scenes):
        groups.setdefault((s.kind, s.terms, s.unknown, s.n, s.reversals.shape), []).append(i)
    out = []
    for idx in groups.values():
        step = max(scenes[i].strain_step for i in idx)
        members = [replace(scenes[i], strain_step=step) for i in idx]
        out.append((jax.tree.map(lambda *x: jnp.stack(x), *members), idx))
    return out


@dataclass(frozen=True)
class Channel:
    """An observed quantity: its curve column, unit, noise site and noise prior scale."""

    name: str  # site prefix: `<name>_<group>`
    column: str  # curve column (pipeline/data/curves.py schema)
    unit: str
    sigma: str  # noise scale site
    sigma_prior: float  # half-normal scale of the noise

    def of(self, res) -> jax.Array:
        """The channel's value in a `Result` (kPa for stresses)."""
        if self.name == "q":
            return res.q / 1e3
        if self.name == "eps_v":
            return res.eps_v
        if self.name == "p":
            return res.p / 1e3
        return (res.p + 2.0 * res.q / 3.0) / 1e3  # sigma_a


CHANNELS: dict[str, Channel] = {c.name: c for c in (
    Channel("q", "q_kpa", "kPa", "sigma_q", 10.0),
    Channel("eps_v", "eps_v", "-", "sigma_v", 0.005),
    Channel("p", "p_kpa", "kPa", "sigma_p", 10.0),
    Channel("sigma_a", "sigma_a_kpa", "kPa", "sigma_a", 10.0),
)}

# What each element test measures that the model predicts: the prescribed quantities
# (eps_a, and eps_v in undrained and oedometric tests) carry no information
OBSERVED: dict[str, tuple[str, ...]] = {
    "drained_triaxial": ("q", "eps_v"),
    "undrained_triaxial": ("q", "p"),
    "isotropic_compression": ("p",),
    "oedometric": ("sigma_a",),
}


def channels_of(groups) -> tuple[str, ...]:
    """The observed channels of a problem, in `CHANNELS` order."""
    used = {c for scene, _ in groups for c in OBSERVED[scene.kind]}
    return tuple(c for c in CHANNELS if c in used)


def held_curves(res, hold_from: float | None = 0.0
                ) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
    """What the likelihood compares with data from a (batched) `Result`: `(ok, valid,
    values)`, `ok` per curve, `valid` per point and the observable channels by name.

    A curve that yields after its first point, and at or after the fraction `hold_from`
    of its points (`ModelSpec.yield_hold_from`), is continued as ideally plastic (module
    docstring): its points from `fail_index` on hold the state where it failed, and the
    curve counts as usable; so is one whose step became too stiff for RK4
    (`Status.STIFF`: liquefaction, or the approach of the yield edge). An earlier yield,
    any yield where `hold_from` is None (`yield_edge = "reject"`), and any other failure
    leave the curve unusable.
    """
    n = res.t.shape[-1]
    at = jnp.clip(res.fail_index, 0, n - 1)[..., None]
    # the first output index held: static, since `n` and `hold_from` are
    first = n if hold_from is None else max(1, math.ceil(hold_from * (n - 1) - 1e-9))
    yielded = jnp.isin(res.status, jnp.array(PLASTIC)) & (res.fail_index >= first)
    ok = (res.status == Status.OK) | yielded
    tail = yielded[..., None] & (jnp.arange(n) >= res.fail_index[..., None])

    def hold(x: jax.Array) -> jax.Array:
        # the value at `fail_index`: the state the solver held where a step failed (to one
        # substep of the yield), or the first output point flagged past it; the point
        # before it where that value is not finite
        held = jnp.take_along_axis(x, at, axis=-1)
        before = jnp.take_along_axis(x, jnp.maximum(at - 1, 0), axis=-1)
        return jnp.where(tail, jnp.where(jnp.isfinite(held), held, before), x)

    valid = (res.valid | yielded[..., None]) & ok[..., None]
    return ok, valid, {c: hold(ch.of(res)) for c, ch in CHANNELS.items()}


def noise_levels(spec: ModelSpec, kind: str, data: dict[str, jax.Array]
                 ) -> dict[str, jax.Array]:
    """Per observed channel of a test kind: the factor on its noise scale for each test
    (leading axes of `data`'s columns), 1 unless `spec.noise_scale == "stress"`, then the
    test's largest measured absolute value of a stress channel (at least 1 kPa). The data
    may be traced (NumPyro's `jit_model_args`)."""
    out = {}
    for c in OBSERVED[kind]:
        obs = jnp.asarray(data[CHANNELS[c].column], float)
        if _relative(spec, c):
            out[c] = jnp.maximum(jnp.max(jnp.abs(obs), axis=-1), 1.0)
        else:
            out[c] = jnp.ones(obs.shape[:-1])
    return out


def gsh_model(
    spec: ModelSpec,
    base: Params,
    groups: Sequence[tuple[Scene, list[int]]],
    data: Sequence[dict[str, np.ndarray]] | None = None,
    levels: Sequence[dict[str, np.ndarray]] | None = None,
) -> None:
    """NumPyro model over the stacked scene groups of `stack_scenes`.

    Sites `<channel>_{g}` (`OBSERVED[kind]`: `q` [kPa], `eps_v`, `p` [kPa], `sigma_a`
    [kPa]) have shape (tests in group g, points); `data[g]` holds the observations by
    curve column on the scenes' output grids, `data=None` draws predictions. Each
    channel has one noise scale shared by all tests, times each test's level
    (`noise_levels`: from `data` unless `levels` gives them; a `stress` noise scale
    drawing predictions needs `levels`).
    """
    if levels is None:
        if data is None and spec.noise_scale != "absolute":
            raise ValueError("a relative noise scale needs each test's level to draw data")
        levels = [noise_levels(spec, scene.kind, data[g]) if data is not None else
                  {c: jnp.ones(len(idx)) for c in OBSERVED[scene.kind]}
                  for g, (scene, idx) in enumerate(groups)]
    z = {n: numpyro.sample(f"z_{n}", dist.Normal(spec.priors[n].loc, spec.priors[n].scale))
         for n in spec.free}
    values = constrain(spec, z, base)
    for n, v in values.items():
        numpyro.deterministic(n, v)
    p = with_values(base, values)
    if is_hypoplastic(spec.model):  # Bauer's law needs e_d0 < e_c0 < e_i0
        ordered = (p.e_d0 < p.e_c0) & (p.e_c0 < p.e_i0)
        numpyro.factor("bauer_order", jnp.where(ordered, 0.0, -jnp.inf))
    sigma = {c: numpyro.sample(CHANNELS[c].sigma, dist.HalfNormal(_sigma_prior(spec, c)))
             for c in channels_of(groups)}
    n_failed = jnp.zeros((), jnp.int32)
    for g, (scene, _) in enumerate(groups):
        solver = solver_for(spec, scene)
        res = jax.vmap(lambda s: simulate(p, s, solver))(scene)  # noqa: B023
        ok, valid, predicted = held_curves(res, spec.hold_from)
        n_failed = n_failed + jnp.sum(~ok)
        numpyro.factor(f"failed_{g}", jnp.where(jnp.all(ok), 0.0, -jnp.inf))
        for c in OBSERVED[scene.kind]:
            ch = CHANNELS[c]
            mean = jnp.where(valid, predicted[c], 0.0)
            obs = None if data is None else data[g][ch.column]
            scale = sigma[c] * jnp.asarray(levels[g][c])[:, None]
            numpyro.sample(f"{c}_{g}", _noise(spec, mean, scale).mask(valid), obs=obs)
    numpyro.deterministic("n_failed", n_failed)


def _relative(spec: ModelSpec, c: str) -> bool:
    """Whether channel `c`'s noise is a fraction of each test's level."""
    return spec.noise_scale == "stress" and CHANNELS[c].unit == "kPa"


def _channel_of(sigma_name: str) -> str:
    return next(c for c, ch in CHANNELS.items() if ch.sigma == sigma_name)


def _sigma_prior(spec: ModelSpec, c: str) -> float:
    if _relative(spec, c):
        return spec.sigma_rel
    return {"q": spec.sigma_q_kpa, "eps_v": spec.sigma_v}.get(c, CHANNELS[c].sigma_prior)


def noise_unit(spec: ModelSpec, sigma_name: str) -> str:
    """The unit of the noise site `sigma_name` (a fraction of the test's level where the
    noise is relative)."""
    c = _channel_of(sigma_name)
    return "- (of the test's largest measured value)" if _relative(spec, c) \
        else CHANNELS[c].unit


def _noise(spec: ModelSpec, mean: jax.Array, sigma: jax.Array) -> dist.Distribution:
    if spec.noise == "student":
        return dist.StudentT(spec.student_df, mean, sigma)
    return dist.Normal(mean, sigma)


def noise_names(groups) -> tuple[str, ...]:
    """The noise-scale sites of a problem (`sigma_q`, `sigma_v`, ...)."""
    return tuple(CHANNELS[c].sigma for c in channels_of(groups))


def noise_prior(spec: ModelSpec, sigma_name: str) -> float:
    """The half-normal scale of the noise site `sigma_name`."""
    return _sigma_prior(spec, _channel_of(sigma_name))


def latent_names(spec: ModelSpec, groups) -> tuple[str, ...]:
    """Unconstrained coordinates sampled by NUTS: `z_<name>` and the log noise scales."""
    return (*(f"z_{n}" for n in spec.free), *(f"log_{s}" for s in noise_names(groups)))


def model_values(latent: dict[str, jax.Array]) -> dict[str, jax.Array]:
    """Latent coordinates -> the model's sample sites (noise scales exponentiated)."""
    out = {k: v for k, v in latent.items() if k.startswith("z_")}
    out.update({k[4:]: jnp.exp(v) for k, v in latent.items() if k.startswith("log_sigma")})
    return out


def make_potential(spec: ModelSpec, base: Params, groups, data):
    """`-log p(latent | data)` in unconstrained coordinates (with the log-scale Jacobian)."""
    from numpyro.infer.util import log_density

    levels = [noise_levels(spec, scene.kind, data[g]) for g, (scene, _) in enumerate(groups)]

    def potential(latent: dict[str, jax.Array]) -> jax.Array:
        lp, _ = log_density(gsh_model, (spec, base, groups),
                            {"data": data, "levels": levels}, model_values(latent))
        lp = lp + sum(v for k, v in latent.items() if k.startswith("log_sigma"))
        return jnp.where(jnp.isfinite(lp), -lp, jnp.inf)

    return potential


def simulated(spec: ModelSpec, base: Params, groups, latent: dict[str, jax.Array]) -> list:
    """Per group: the batched `Result` of its scenes at one latent point."""
    p = with_values(base, constrain(spec, {n: latent[f"z_{n}"] for n in spec.free}, base))
    return [jax.vmap(lambda s: simulate(p, s, solver_for(spec, scene)))(scene)  # noqa: B023
            for scene, _ in groups]


def curves(spec: ModelSpec, base: Params, groups, latent: dict[str, jax.Array]):
    """Per group: the observed channels' simulated values (`OBSERVED[kind]` order, zero
    where invalid) and the validity mask, at one latent point."""
    out = []
    for (scene, _), res in zip(groups, simulated(spec, base, groups, latent), strict=True):
        _, valid, values = held_curves(res, spec.hold_from)
        out.append(({c: jnp.where(valid, values[c], 0.0) for c in OBSERVED[scene.kind]},
                    valid))
    return out


def pointwise_loglik(spec: ModelSpec, mean, sigma, obs):
    """Log-likelihood of each observed point under the noise model."""
    return _noise(spec, mean, sigma).log_prob(obs)


def noise_sd(spec: ModelSpec, kind: str, data: dict, sigma: dict) -> dict[str, np.ndarray]:
    """Per observed channel of one test (`data` by curve column): the noise's scale of
    each draw, shape (draw,), the channel's noise scale (`sigma` by site name) times the
    test's level (`noise_levels`)."""
    level = noise_levels(spec, kind, data)
    return {c: np.asarray(sigma[CHANNELS[c].sigma]) * float(level[c]) for c in OBSERVED[kind]}


def loglik_by_channel(spec: ModelSpec, kind: str, data: dict, means: dict,
                      sigma: dict) -> dict[str, np.ndarray]:
    """One test's point-wise log-likelihood per observed channel, shape (draw, point):
    `means` by channel (draw, point), noise scales as in `noise_sd`. Invalid points are
    the caller's to mask."""
    sd = noise_sd(spec, kind, data, sigma)
    return {c: np.asarray(pointwise_loglik(spec, means[c], sd[c][:, None],
                                           np.asarray(data[CHANNELS[c].column])))
            for c in OBSERVED[kind]}
