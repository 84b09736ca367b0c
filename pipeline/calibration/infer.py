"""`gsh infer JOB.toml`: MAP initialisation (optax), NUTS (NumPyro), ArviZ outputs.

The output folder is built under `<output>.partial` and renamed when complete; an
interrupted run resumes from the checkpoint kept there (after warmup and after each
chunk of draws).
"""

from __future__ import annotations

import hashlib
import pickle
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.calibration.job import Job
from pipeline.data.curves import load_curve, resample, strain_path
from pipeline.io import UserError
from pipeline.schema import required_columns

CHECKPOINT_VERSION = 3  # a checkpoint of another layout is not resumed


@dataclass
class Problem:
    """A job turned into arrays: scenes, data on the scene grids, the model spec."""

    job: Job
    base: object
    scenes: list
    data: list[dict]  # per test: q_kpa, eps_v, eps_a on the scene's grid
    curves: list
    spec: object
    groups: list  # stacked scenes of equal structure, with their test indices
    obs: list  # per group: stacked q_kpa and eps_v

    @property
    def model_args(self) -> tuple:
        return (self.spec, self.base, self.groups)

    def locate(self, i: int) -> tuple[int, int]:
        """Group and row of test `i`."""
        for g, (_, idx) in enumerate(self.groups):
            if i in idx:
                return g, idx.index(i)
        raise IndexError(i)


def build_problem(job: Job) -> Problem:
    from functools import partial

    from models import families
    from models.likelihood import CHANNELS, OBSERVED, ModelSpec, Prior, stack_scenes, to_coordinate
    from models.params import ParamError

    make_params = partial(families.make, job.model)

    foreign = families.foreign_parameter(job.model, job.fixed, job.free)
    if foreign:
        name, users = foreign
        how = "cannot be free" if name in job.free else "cannot be set"
        raise UserError(f"{job.path}: '{name}' {how} with model '{job.model}' (used only "
                        f"by the models {', '.join(users)})")
    try:
        base = make_params(job.fixed)
    except ParamError as exc:
        raise UserError(f"{job.path}: params.fixed: {exc}") from None
    values = base.to_dict()
    for name, pr in job.priors.items():
        if "loc" in pr:
            values[name] = float(pr["loc"])
    try:
        base = make_params({k: v for k, v in values.items()
                            if k in job.fixed or k in job.free or k in job.priors})
    except ParamError as exc:
        raise UserError(f"{job.path}: params.priors: {exc}") from None
    values = base.to_dict()
    # every test, held out too: the packing densities must admit each initial state
    rho0 = {t.name: t.rho_s / (1.0 + t.e0) for t in (*job.tests, *job.holdout)}
    rho0_range = (min(rho0.values()), max(rho0.values()))
    # hypoplasticity's e_d0 below each test's e0 exp((3 p0/h_s)^n): `e0` at `p0`. Only
    # there: the spec keys the compiled potential (`_shared_potential`), and GSH jobs that
    # differ in their tests' data alone share one program
    initial_states = (tuple((t.e0, t.p0_kpa * 1e3) for t in (*job.tests, *job.holdout))
                      if families.is_hypoplastic(job.model) else None)
    priors = {}
    for n in job.free:
        try:
            priors[n] = Prior(to_coordinate(n, values[n], job.free, values, job.model,
                                            rho0_range, initial_states),
                              float(job.priors.get(n, {}).get("scale", 1.0)))
        except ValueError as exc:
            if n not in ("rho_cp", "rho_lp", "e_d0", "e_i0"):
                raise UserError(f"{job.path}: prior centre of {exc} with model "
                                f"'{job.model}'") from None
            # the limit that admits no test: name the test that bounds it
            if n in ("e_d0", "e_i0"):  # the order about e_c0 was checked by make_params
                from models.hypoplastic import initial_limits

                b = dict(zip((t.name for t in (*job.tests, *job.holdout)),
                             np.asarray(initial_limits(values["h_s"], values["n"],
                                                       initial_states)), strict=True))
                which = (min if n == "e_d0" else max)(b, key=b.get)
            else:
                which = (max if n == "rho_cp" else min)(rho0, key=rho0.get)
            e0 = next(t.e0 for t in (*job.tests, *job.holdout) if t.name == which)
            raise UserError(f"{job.path}: prior centre {exc} (test '{which}', e0 = {e0:g})"
                            ) from None
    spec = ModelSpec(free=tuple(job.free), priors=priors, noise=job.noise,
                     noise_scale=job.noise_scale, yield_edge=job.yield_edge,
                     yield_hold_from=job.yield_hold_from, model=job.model,
                     solver=tuple(sorted(job.solver.items())), rho0_range=rho0_range,
                     initial_states=initial_states)
    scenes, data, curves = [], [], []
    for t in job.tests:
        scene, df, r = scene_of_test(job, t, base, spec)
        curves.append(df)
        scenes.append(scene)
        cols = [CHANNELS[c].column for c in OBSERVED[t.kind]]
        missing = [c for c in required_columns(t.kind) if c not in r]
        if missing:
            raise UserError(f"{t.file}: a {t.kind} test needs column '{missing[0]}' "
                            "(docs/inputs.md)")
        data.append({"eps_a": r.eps_a.to_numpy(), **{c: r[c].to_numpy() for c in cols}})
    groups = stack_scenes(scenes)
    obs = [{CHANNELS[c].column: np.stack([data[i][CHANNELS[c].column] for i in idx])
            for c in OBSERVED[scene.kind]} for scene, idx in groups]
    return Problem(job, base, scenes, data, curves, spec, groups, obs)


def scene_of_test(job: Job, t, base, spec):
    """A test's scene (initial state from its metadata, the job's model and terms), its
    validated curve and the curve resampled to the job's points. `UserError` names it."""
    import models
    from models.likelihood import solver_for
    from models.params import energy_terms
    from models.scenes import check_initial_state

    df = load_curve(t.file, t.strain, t.group)
    r = resample(df, job.points)
    scene = models.make_scene(t.kind, t.p0_kpa, t.e0, rho_s=t.rho_s,
                              axial_rate=t.axial_rate, eps_path=strain_path(r.eps_a.to_numpy()),
                              n=job.points, direction=t.direction,
                              terms=replace(models.DEFAULT_TERMS[t.kind], model=job.model,
                                            **energy_terms({**job.fixed, **job.priors},
                                                           job.free)))
    try:
        check_initial_state(base, scene)
        models.integrate.check_solver(scene, solver_for(spec, scene))
    except ValueError as exc:
        raise UserError(f"{job.path}: test '{t.name}': {exc}") from None
    return scene, df, r


@lru_cache(maxsize=8)
def _value_and_grad(potential):
    """The compiled value and gradient of a potential, shared by `Objective`s of it."""
    import jax

    return jax.jit(jax.value_and_grad(potential))


class Objective:
    """The potential of a problem as a function of one vector (latent names in sorted
    order), with its gradient; one compiled `value_and_grad` serves Adam, the Newton
    polish, the Hessian and the starting points.

    NUTS does not call back into it: a `pure_callback` into this program from the
    sampler's parallel chains deadlocked (bundled job, at the start of the warmup: both
    of XLA's CPU pool threads inside callbacks, each callback's execution waiting for a
    free pool thread). The sampler differentiates the potential itself (README,
    "Calibration")."""

    def __init__(self, potential, keys: list[str], *args, value_and_grad: bool = False):
        self.keys = keys
        self.args = args  # the potential's other arguments (data), traced: one compilation
        # `value_and_grad`: `potential` is already its compiled value and gradient
        self._vg = potential if value_and_grad else _value_and_grad(potential)
        self.edges: list[str] = []  # coordinates where the last Hessian met a jump

    def latent(self, x: np.ndarray) -> dict:
        # NumPy values, not device arrays: the compiled call transfers them itself, and
        # one `device_get` brings value and gradient back (a quarter less per evaluation
        # than a device array per coordinate and a `float` per entry, bundled job)
        x = np.asarray(x, float)
        return {k: x[..., i] for i, k in enumerate(self.keys)}

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        import jax

        v, g = jax.device_get(self._vg(self.latent(x), *self.args))
        return float(v), np.array([g[k] for k in self.keys], float)

    def hessian(self, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
        """Differences of the gradient (no second-order program to compile): central, or
        one-sided away from a jump of the potential.

        A mode can lie at the edge of a region where a curve fails (the potential jumps
        there: a held or rejected curve); a central difference across that edge gave
        entries of 4e8 and a Laplace covariance 1e-4 of the posterior width, which NUTS
        then crossed with trees of maximal depth. The coordinates where a side jumped are
        kept in `self.edges`.
        """
        n = len(x)
        H = np.empty((n, n))
        v0, g0 = self(x)
        self.edges = []
        for i in range(n):
            e = np.zeros(n)
            e[i] = h
            (vp, gp), (vm, gm) = self(x + e), self(x - e)
            # a smooth potential changes by ~ g h (plus h^2 terms); far more is a jump
            jump = max(1.0, 100.0 * abs(g0[i]) * h)
            up, down = abs(vp - v0) <= jump, abs(vm - v0) <= jump
            if up == down:  # both smooth, or both across a jump
                H[:, i] = (gp - gm) / (2 * h)
            else:
                self.edges.append(self.keys[i])
                H[:, i] = (gp - g0) / h if up else (g0 - gm) / h
        return 0.5 * (H + H.T)


def latent_keys(prob: Problem) -> list[str]:
    from models.likelihood import latent_names

    return sorted(latent_names(prob.spec, prob.groups))


def objective(prob: Problem) -> tuple[Callable, Objective]:
    """The problem's differentiable potential (`_shared_potential`) and its `Objective`
    over the latent vector, the data passed as arguments: what the MAP, the Hessian and
    the sampler of `run_job` evaluate, and the scripts that look at a job's MAP."""
    idx = tuple(tuple(i) for _, i in prob.groups)
    # the data are arguments of the compiled programs, not constants: one per shape
    scenes = [scene for scene, _ in prob.groups]
    differentiable, value_and_grad = _shared_potential(prob.spec, idx)
    return differentiable, Objective(value_and_grad, latent_keys(prob),
                                     (prob.base, scenes, prob.obs), value_and_grad=True)


def prior_draws(spec, keys: list[str], n: int, seed: int) -> np.ndarray:
    """The prior medians and `n - 1` prior draws of the `ModelSpec` `spec` as latent
    vectors (rows, `keys` order)."""
    from models.likelihood import noise_prior

    rng = np.random.default_rng(seed)
    loc = {f"z_{k}": spec.priors[k].loc for k in spec.free}
    scale = {f"z_{k}": spec.priors[k].scale for k in spec.free}
    x = np.empty((n, len(keys)))
    for j, k in enumerate(keys):
        if k.startswith("z_"):
            x[:, j] = loc[k] + scale[k] * rng.standard_normal(n)
            x[0, j] = loc[k]
        else:  # half-normal noise scales, sampled as logs; row 0 at the prior scale
            s0 = noise_prior(spec, k[4:])
            x[:, j] = np.log(s0 * np.abs(rng.standard_normal(n)) + 1e-12)
            x[0, j] = np.log(s0)
    return x


def prior_failures(prob: Problem, starts: np.ndarray, n: int = 64) -> str:
    """Which tests fail at the starting points, how and where (for an error message)."""
    tab = failure_table(prob, starts[:n])
    bad = tab[tab.failed_share > 0].sort_values("failed_share", ascending=False)
    return "; ".join(f"{r.test} fails at {r.failed_share:.0%} ({r.status}, median eps_a "
                     f"{r.median_fail_eps_a:.3g})" for r in bad.head(6).itertuples()) + (
        f"; and {len(bad) - 6} more tests" if len(bad) > 6 else "")


def simulate_draws(prob: Problem, scene, values: dict):
    """`simulate` of one scene for every parameter draw in `values` (canonical names ->
    arrays), one vmapped call with the problem's solver for the scene. The scene is an
    argument of the compiled program, not a constant in it: tests of one structure (kind,
    points, terms, turns) share one compilation."""
    from dataclasses import replace

    from models.likelihood import solver_for

    # the solver of the fitted tests of this kind (their group's strain step, as in the
    # likelihood), or finer: tests then share one compiled program instead of one each
    steps = [s.strain_step for s in prob.scenes if s.kind == scene.kind]
    solver = solver_for(prob.spec, replace(scene, strain_step=max([scene.strain_step, *steps])))
    # the static strain step only chose the solver (done); unified so it splits no cache
    return _simulate_many(prob.base, values, replace(scene, strain_step=0.0), solver)


def _simulate_many(base, values: dict, scene, solver):
    import jax

    global _SIMULATE_MANY
    if _SIMULATE_MANY is None:
        from models.integrate import simulate
        from models.likelihood import with_values

        def many(base, values, scene, solver):
            return jax.vmap(lambda v: simulate(with_values(base, v), scene, solver))(values)

        _SIMULATE_MANY = jax.jit(many, static_argnums=3)
    return _SIMULATE_MANY(base, values, scene, solver)


_SIMULATE_MANY = None


def test_results(prob: Problem, latent: dict) -> dict[str, tuple[str, int, np.ndarray]]:
    """Per fitted test at one latent point: its status name, failure index (the number
    of points computed) and its stress channel's values (as solved, not held)."""
    from models.likelihood import CHANNELS, OBSERVED, simulated
    from models.status import Status

    out = {}
    for (scene, ids), res in zip(prob.groups, simulated(prob.spec, prob.base, prob.groups,
                                                        latent), strict=True):
        stress = np.asarray(CHANNELS[OBSERVED[scene.kind][0]].of(res))
        for j, i in enumerate(ids):
            out[prob.job.tests[i].name] = (Status(int(res.status[j])).name,
                                           int(res.fail_index[j]), stress[j])
    return out


def fit_by_test(prob: Problem, latents: np.ndarray) -> dict[str, np.ndarray]:
    """Per fitted test at each latent point (rows, `latent_keys` order), arrays of shape
    (point, test): `loglik`, the test's log-likelihood summed over its usable points
    (`-inf` where the likelihood cannot use its curve); `ok`, whether it can (a yield held
    as plastic counts where the job holds yields); `status`, its solve's `Status`; and
    `fail_eps_a`, the axial strain where the solve stopped.

    The curves come from `simulate_draws` (the finest strain step of the test's kind), so
    the sum over tests is the likelihood's to within that step's error, not to rounding."""
    import jax
    import jax.numpy as jnp

    from models.likelihood import constrain, held_curves, loglik_by_channel, model_values

    spec, keys = prob.spec, latent_keys(prob)
    col = {k: jnp.asarray(latents[:, i]) for i, k in enumerate(keys)}
    vals = jax.vmap(lambda zz: constrain(spec, zz, prob.base))(
        {k[2:]: v for k, v in col.items() if k.startswith("z_")})
    sigma = model_values({k: v for k, v in col.items() if k.startswith("log_sigma")})
    shape = (len(latents), len(prob.scenes))
    out = {"loglik": np.zeros(shape), "ok": np.zeros(shape, bool),
           "status": np.zeros(shape, int), "fail_eps_a": np.zeros(shape)}
    for i, (t, scene) in enumerate(zip(prob.job.tests, prob.scenes, strict=True)):
        res = simulate_draws(prob, scene, vals)
        ok, valid, values = held_curves(res, spec.hold_from)
        means = {c: np.where(valid, np.asarray(v), 0.0) for c, v in values.items()}
        for ll in loglik_by_channel(spec, t.kind, prob.data[i], means, sigma).values():
            out["loglik"][:, i] += np.where(valid, ll, 0.0).sum(axis=1)
        out["ok"][:, i] = np.asarray(ok)
        out["loglik"][~out["ok"][:, i], i] = -np.inf
        out["status"][:, i] = np.asarray(res.status)
        out["fail_eps_a"][:, i] = np.asarray(res.fail_eps_a)
    return out


def failure_table(prob: Problem, latents: np.ndarray):
    """Per test: the share of the latent points (rows, `latent_keys` order) at which its
    solve fails, the commonest failure status and the median axial strain of failure."""
    import pandas as pd

    from models.status import Status

    fit = fit_by_test(prob, latents)
    rows = []
    for i, t in enumerate(prob.job.tests):
        st, eps = fit["status"][:, i], fit["fail_eps_a"][:, i]
        bad = st != Status.OK
        common = np.bincount(st[bad]).argmax() if bad.any() else 0
        rows.append({"test": t.name, "failed_share": float(bad.mean()),
                     "status": Status(int(common)).name.lower(),
                     "median_fail_eps_a": float(np.median(np.abs(eps[bad])))
                     if bad.any() else float("nan")})
    return pd.DataFrame(rows)


def find_map(obj: Objective, starts: np.ndarray, adam_steps: int, keep: int = 4
             ) -> tuple[np.ndarray, float, np.ndarray | None]:
    """Maximum a posteriori point from several starting points.

    The potential is screened at every start (one gradient evaluation each); from the
    `keep` best, Adam then Newton (`local_map`) run to a mode and the lowest is returned.
    Several starts because the posterior can have a false basin at the edge of the region
    where the solve fails (e.g. a curve that reaches yield): measured on the bundled job,
    Adam + Newton from the prior medians alone stopped there at potential -96, against
    -495 at the mode near the truth.
    """
    v0 = np.array([obj(x)[0] for x in starts])
    order = [i for i in np.argsort(v0) if np.isfinite(v0[i])][:keep]
    if not order:
        return starts[0], np.inf, None
    return min((local_map(obj, starts[i], adam_steps) for i in order), key=lambda r: r[1])


def local_map(obj: Objective, x: np.ndarray, adam_steps: int, newton_steps: int = 30,
             gtol: float = 1e-3) -> tuple[np.ndarray, float, np.ndarray | None]:
    """A local mode from `x`: Adam (optax), then Newton.

    Adam brings the point into the basin; Levenberg-Marquardt steps on the finite-difference
    Hessian then converge to the mode (Adam alone stalls many posterior widths away in the
    tightly constrained coordinates). Stops when the Newton decrement `g^T H^-1 g` is below
    `gtol`. Returns the point, its potential and the Hessian there (None if not usable).
    """
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.adam(0.05)
    update = jax.jit(opt.update)
    state = opt.init(jnp.asarray(x))
    best_v, best_x = np.inf, x
    for _ in range(adam_steps):
        v, g = obj(x)
        if np.isfinite(v) and v < best_v:
            best_v, best_x = v, x
        upd, state = update(jnp.asarray(np.where(np.isfinite(g), g, 0.0)), state)
        x = x + np.asarray(upd)
    x, v = best_x, best_v
    mu = 1e-3
    H = None
    for _ in range(newton_steps):
        v, g = obj(x)
        H = obj.hessian(x)
        if not np.all(np.isfinite(H)) or not np.all(np.isfinite(g)):
            return x, v, None
        lam, V = np.linalg.eigh(H)
        if lam[0] > 0 and g @ (V / lam) @ V.T @ g < gtol:
            break
        while mu < 1e8:  # damped step: shrink it until the potential decreases
            shift = mu * max(1.0, abs(lam[-1]))
            step = -(V / np.maximum(lam + shift, 1e-12 * abs(lam[-1]))) @ V.T @ g
            v_new, _ = obj(x + step)
            if np.isfinite(v_new) and v_new < v:
                x, mu = x + step, max(mu / 10, 1e-9)
                break
            mu *= 10
        else:
            break
    v, _ = obj(x)
    return x, v, H


LAPLACE_FLOOR = 0.25  # no Laplace direction wider than twice the unit prior scale


def laplace_directions(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Hessian's eigenvalues, eigen-directions (columns) and the Laplace widths along
    them, `1/sqrt(max(eigenvalue, LAPLACE_FLOOR))`."""
    lam, V = np.linalg.eigh(H)
    return lam, V, 1.0 / np.sqrt(np.maximum(lam, LAPLACE_FLOOR))


def laplace_covariance(H: np.ndarray | None) -> np.ndarray | None:
    """Inverse Hessian of the potential at the mode, the Laplace approximation's covariance.

    Eigenvalues are floored at `LAPLACE_FLOOR`, so a flat, prior-dominated or slightly
    non-convex direction still gives a usable matrix. None if `H` is missing.
    """
    if H is None:
        return None
    _, V, width = laplace_directions(H)
    return (V * width**2) @ V.T


def direction_text(keys: list[str], v: np.ndarray, k: int = 3) -> str:
    """A direction of the latent space by its `k` largest components: '+0.95 z_h_c ...'."""
    top = sorted(zip(np.abs(v), keys, v, strict=True), reverse=True)[:k]
    return " ".join(f"{c:+.2f} {n}" for _, n, c in top)


LAPLACE_CHECK_WIDTHS = 0.3  # where a Gaussian rises by 0.045: a jump of the potential shows


def laplace_check(obj: Objective, x_map: np.ndarray, H: np.ndarray | None,
                  t: float = LAPLACE_CHECK_WIDTHS) -> str | None:
    """One line when the potential is not smooth near the MAP, else None: evaluated at
    `t` Laplace widths on both sides along each eigen-direction of `H`, it should rise by
    about `t^2/2`; a rise above 1 and three times that is a jump (a curve that fails or
    changes its status there), which NUTS meets with tiny steps or divergences.
    `scripts/kfs_laplace_scan.py --explain` names the curves."""
    if H is None:
        return None
    lam, V, width = laplace_directions(H)
    v_map, _ = obj(x_map)
    jumps = []  # (rise, direction, side, the Gaussian's rise)
    for i in range(len(lam)):
        gauss = t * t / 2 * lam[i] * width[i] ** 2
        for s in (-t, t):
            v, _ = obj(x_map + s * width[i] * V[:, i])
            rise = v - v_map if np.isfinite(v) else np.inf
            if rise > max(1.0, 3.0 * gauss):
                jumps.append((rise, i, s, gauss))
    if not jumps:
        return None
    rise, i, s, gauss = max(jumps)
    what = "is infinite (a curve fails)" if not np.isfinite(rise) else f"rises by {rise:.3g}"
    return (f"the potential is not smooth near the MAP along {len({j[1] for j in jumps})} "
            f"of {len(lam)} directions: at {s:+g} Laplace widths along "
            f"({direction_text(obj.keys, V[:, i])}) it {what} where a Gaussian rises by "
            f"{gauss:.2g}; NUTS will take small steps there (a curve fails or changes "
            "its status near the mode: scripts/kfs_laplace_scan.py --explain names it)")


def _laplace(ckpt: dict) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Latent names, MAP point and Cholesky factor of the Laplace covariance (or a small
    multiple of the identity where the Hessian was not usable)."""
    keys = sorted(ckpt["init"])
    x_map = np.array([float(ckpt["init"][k]) for k in keys])
    cov = ckpt.get("laplace_cov")
    L = np.linalg.cholesky(cov) if cov is not None else 0.01 * np.eye(len(keys))
    return keys, x_map, L


def _starting_points(obj: Objective, x_map: np.ndarray, L: np.ndarray, key, chains: int,
                     tries: int = 20) -> dict:
    """Independent draws of the Laplace approximation (whitened), one per chain, so that
    r-hat can see disagreement between chains, with the potential and its gradient (in
    the whitened coordinates) there. A draw where the potential or its gradient is not
    finite (e.g. the solve fails there) is pulled halfway to the MAP point and tried again:
    a chain started at zero density would never move."""
    import jax

    w = np.array(jax.random.normal(key, (chains, len(x_map))))
    pe, grad = np.zeros(chains), np.zeros_like(w)
    for c in range(chains):
        for _ in range(tries):
            v, g = obj(x_map + L @ w[c])
            if np.isfinite(v) and np.all(np.isfinite(g)):
                break
            w[c] *= 0.5
        pe[c], grad[c] = v, L.T @ g
    return {"w": w, "potential": pe, "grad": grad}


def _whitening(keys: list[str], x_map: np.ndarray, L: np.ndarray):
    """`w -> {key: x_map + L w}` for a trailing axis of `w` (jax or numpy arrays)."""

    def to_latent(w, xp=None):
        import jax.numpy as jnp

        xp = jnp if xp is None else xp
        x = xp.asarray(x_map) + w @ xp.asarray(L).T
        return {k: x[..., i] for i, k in enumerate(keys)}

    return to_latent


def stuck_warmup(diverging: np.ndarray, threshold: float) -> str | None:
    """Why a warmup is stuck, or None: `diverging` (chain, warmup iteration) has more than
    `threshold` divergent transitions in its second half in some chain. Such a chain sits
    at a wall (a region where solves fail) or in a funnel; its draws are not a posterior."""
    half = np.asarray(diverging, bool)[:, diverging.shape[1] // 2:]
    share = half.mean(axis=1) if half.size else np.zeros(len(diverging))
    worst = int(np.argmax(share))
    if share[worst] <= threshold:
        return None
    return (f"{share[worst]:.0%} of the last {half.shape[1]} warmup transitions of chain "
            f"{worst} diverged (more than stuck_divergent = {threshold:g})")


NO_FAILURE_NEAR = "no test fails near the chains"


def _near_chains(prob: Problem, to_latent, w: np.ndarray, seed: int, n: int = 64) -> str:
    """Which tests fail near the chains' positions `w` (whitened, one row per chain)."""
    rng = np.random.default_rng(seed)
    near = np.repeat(w, -(-n // len(w)), axis=0)[:n]
    near = near + 0.5 * rng.standard_normal(near.shape)
    lat = to_latent(near, np)
    rows = np.stack([lat[k] for k in latent_keys(prob)], axis=1)
    found = prior_failures(prob, rows, n)
    return (f"near the chains: {found}" if found else f"{NO_FAILURE_NEAR} (an "
            "ill-conditioned posterior: too many free parameters for these tests?)")


def parallel_chains(prob: Problem) -> bool:
    """Whether the chains may run one per core: only where every scene integrates with
    RK4 (diffrax's adjoint under `pmap` fails, `pipeline.calibration.nuts`)."""
    from models.likelihood import solver_for

    return all(solver_for(prob.spec, scene).name == "rk4" for scene, _ in prob.groups)


def _why_vectorised(prob: Problem, chains: int) -> str:
    """The progress line's reason for chains that share one core."""
    import jax

    if chains < 2:
        return "one chain"
    if not parallel_chains(prob):
        return "vectorised: a diffrax solver cannot run under pmap"
    from pipeline import cpu_cores

    devices, wanted = jax.local_device_count(), min(chains, cpu_cores())
    if devices < wanted:
        # the CLI exposes one device per core, but only before JAX is first imported
        return (f"vectorised: XLA sees {devices} device(s) for {chains} chains; run from "
                "the command line, or set XLA_FLAGS=--xla_force_host_platform_device_count="
                f"{wanted} before importing JAX")
    return f"vectorised: {chains} chains on {devices} device(s)"


@lru_cache(maxsize=8)
def _shared_potential(spec, idx: tuple[tuple[int, ...], ...]):
    """The problem's potential as a function of `(latent, (base, scenes, obs))`, and its
    compiled value and gradient, one pair per problem structure.

    The potential differentiates through its value and gradient (`custom_vjp`), traced
    once (`TracedOnce`) for the MAP and the sampler together, and stored for later
    processes. The data are arguments: a second data set of the same shape reuses the
    MAP's compiled program too."""
    import jax

    from models.likelihood import make_potential
    from pipeline.calibration.programs import TracedOnce

    def potential(latent, data):
        base, scenes, obs = data
        return make_potential(spec, base, list(zip(scenes, idx, strict=True)), obs)(latent)

    traced = TracedOnce(jax.value_and_grad(potential), name=f"potential {spec!r} {idx!r}")
    return differentiable_from(traced), jax.jit(traced)


def differentiable_from(value_and_grad):
    """The value of `value_and_grad(latent, data)` as a function whose reverse-mode
    derivative in `latent` is its gradient (no derivative of its own is traced); the data
    carry none."""
    import jax

    @jax.custom_vjp
    def value(latent, data):
        return value_and_grad(latent, data)[0]

    def backward(grad, cotangent):
        return jax.tree.map(lambda g: cotangent * g, grad), None

    value.defvjp(value_and_grad, backward)
    return value


@lru_cache(maxsize=8)
def _potential_gen(potential, names: tuple[str, ...]):
    """The sampler's potential of a whitened position, built from its arguments (the
    problem's parameters, scenes, observations and whitening): one function per problem
    structure (`potential` from `_shared_potential`), so that the sampler's compiled
    programs are shared."""

    def gen(base, scenes, obs, x_map, L):
        to_latent = _whitening(names, x_map, L)
        return lambda w: potential(to_latent(w), (base, scenes, obs))

    return gen


def locate_divergences(prob: Problem, obj: Objective, ckpt: dict, w: np.ndarray,
                       extra: dict, budget: int, seed: int) -> dict | None:
    """`divergences.locate` for a run's positions `w` (chain, draw, whitened coordinate)
    and their sample stats `extra` (`diverging`, `num_steps`): replays in the sampler's
    whitened coordinates with the step sizes and mass matrices of its state in the
    checkpoint `ckpt`, the tests' fit from `fit_by_test`."""
    from pipeline.calibration.divergences import locate

    _, x_map, L = _laplace(ckpt)
    chains, dim = w.shape[0], w.shape[-1]
    adapt = ckpt["state"].adapt_state  # positions are arrays: one dense matrix per chain
    inv_mass = np.asarray(adapt.inverse_mass_matrix, float).reshape(chains, dim, dim)

    def potential(wi: np.ndarray) -> tuple[float, np.ndarray]:
        v, g = obj(x_map + L @ wi)
        return v, L.T @ g

    def to_latent(rows: np.ndarray) -> np.ndarray:
        return x_map + rows @ L.T

    return locate(potential, lambda rows: fit_by_test(prob, to_latent(rows)),
                  [t.name for t in prob.job.tests], w, extra["diverging"],
                  extra["num_steps"], np.asarray(adapt.step_size, float).ravel(), inv_mass,
                  budget, seed, coordinates=(obj.keys, to_latent))


def _checkpoint(ckpt: dict, path: Path, state, t0: float) -> float:
    """Store the sampler's state and the time spent; returns the new start time."""
    import jax

    ckpt["state"] = jax.device_get(state)
    ckpt["elapsed"] += time.perf_counter() - t0
    path.write_bytes(pickle.dumps(ckpt))
    return time.perf_counter()


def _progress_line(phase: str, done: int, total: int, state, d, seconds: float) -> str:
    """One line per call of the sampler: how far, its time (compilation included on the
    first call), step size (per chain), tree size, divergences."""
    step = np.asarray(state.adapt_state.step_size).ravel()
    return (f"  {phase} {done}/{total} ({seconds:.1f} s): step size "
            f"{' '.join(f'{s:.3g}' for s in step)}, {d.num_steps.mean():.1f} leapfrog steps "
            f"per transition, {int(d.diverging.sum())} divergent")


def source_fingerprint(*roots: Path) -> str:
    """A hash of the Python sources under `roots` (their paths and bytes): a checkpoint
    made by other code describes another posterior, whatever its job file says."""
    h = hashlib.sha256()
    for root in roots:
        for f in sorted(Path(root).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=1)
def _code_fingerprint() -> str:
    import models
    import pipeline

    return source_fingerprint(*(Path(m.__file__).parent for m in (models, pipeline)))


def _job_hash(job: Job) -> str:
    """The job file, its data, the settings changed in memory (`--quick`, benchmarks) and
    the code (`models/`, `pipeline/`): a checkpoint of another setting or version is not
    resumed."""
    from models.likelihood import coordinate

    h = hashlib.sha256(job.source.encode())
    h.update(_code_fingerprint().encode())
    h.update(repr((sorted(job.sampler.items()), sorted(job.solver.items()))).encode())
    h.update(repr([coordinate(n, job.free, job.model) for n in job.free]).encode())
    for t in job.tests:  # held-out tests do not change the posterior
        h.update(Path(t.file).read_bytes())
    return h.hexdigest()[:16]


def run_job(job: Job, progress: bool = True) -> Path:
    """Run a calibration job; returns its output folder."""
    import jax
    import jax.numpy as jnp

    from pipeline.calibration.nuts import sampler_for

    prob = build_problem(job)
    out = Path(job.output)
    partial = out.with_name(out.name + ".partial")
    partial.mkdir(parents=True, exist_ok=True)
    ckpt_path = partial / "checkpoint.pkl"
    jhash = _job_hash(job)
    ckpt = None
    if ckpt_path.exists():
        ckpt = pickle.loads(ckpt_path.read_bytes())
        if ckpt.get("hash") != jhash or ckpt.get("version") != CHECKPOINT_VERSION:
            ckpt = None
            if progress:
                print(f"[{job.name}] the checkpoint in {partial} is of another job file, "
                      "data or code version: starting over", flush=True)
    t0 = time.perf_counter()
    key = jax.random.PRNGKey(job.seed)
    k_map, k_mcmc, k_pp = jax.random.split(key, 3)
    differentiable, obj = objective(prob)
    _, scenes, _ = obj.args[0]  # the data are arguments of the compiled programs
    map_steps = int(job.setting("map_steps"))
    gen = _potential_gen(differentiable, tuple(obj.keys))
    sampler = sampler_for(gen, job.warmup, job.chains, float(job.setting("target_accept")),
                          int(job.setting("max_tree_depth")), parallel=parallel_chains(prob))
    chunk = int(job.setting("chunk") or max(50, job.samples // 4))
    if ckpt is None:
        if progress:
            print(f"[{job.name}] MAP: prior screening, {map_steps} Adam steps and Newton from "
                  "the best starts", flush=True)
        starts = prior_draws(prob.spec, obj.keys, int(job.setting("map_starts")), job.seed)
        from pipeline.calibration.report import preload

        preload()
        x_map, map_pot, H = find_map(obj, starts, map_steps)
        if not np.isfinite(map_pot):
            shutil.rmtree(partial)  # nothing to resume: no half-written folder is left
            raise UserError(f"{job.path}: no finite posterior at any of {len(starts)} starting "
                            f"points (prior median and draws): {prior_failures(prob, starts)}")
        if H is not None:  # at the winning mode (the last Hessian may be another start's)
            H = obj.hessian(x_map)
        cov = laplace_covariance(H)
        rough = laplace_check(obj, x_map, H)
        if progress:
            print(f"[{job.name}] MAP potential {map_pot:.2f}; Laplace covariance "
                  + ("used" if cov is not None else "not usable (identity)"), flush=True)
            if obj.edges:
                print(f"[{job.name}] the mode lies at the edge of a region where a curve "
                      f"fails (along {', '.join(obj.edges)}): its Hessian is one-sided there",
                      flush=True)
            if rough:
                print(f"[{job.name}] warning: {rough}", flush=True)
        ckpt = {"hash": jhash, "version": CHECKPOINT_VERSION,
                "init": dict(zip(obj.keys, x_map, strict=True)), "map_potential": map_pot,
                "laplace_cov": cov, "state": None, "samples": [], "extra": [], "drawn": 0,
                "elapsed": 0.0, "map_warnings": [rough] if rough else []}
        ckpt["start"] = _starting_points(obj, *_laplace(ckpt)[1:], k_map, job.chains)
    # NUTS runs in whitened coordinates w, x = x_map + L w with L L^T the Laplace covariance:
    # the posterior is then near a standard normal, and NumPyro's mass-matrix regularisation
    # (shrinkage towards 1e-3 I) no longer swamps tightly constrained, correlated directions,
    # which otherwise forced small steps and trees of depth 8 in the early warmup
    names, x_map, L = _laplace(ckpt)
    to_latent = _whitening(names, x_map, L)
    args = (prob.base, scenes, prob.obs, jnp.asarray(x_map), jnp.asarray(L))
    if ckpt["state"] is None:
        start = ckpt["start"]
        state = sampler.init(start["w"], start["potential"], start["grad"], k_mcmc, args)
        ckpt.update(state=jax.device_get(state), warmed=0, warmup_div=[])
    else:  # resumed: the kernel is set up by tracing its initialisation
        sampler.prepare(ckpt["start"]["w"], k_mcmc, args)
    from pipeline.calibration.report import write_outputs

    if progress and ckpt["warmed"] < job.warmup:
        print(f"[{job.name}] NUTS warmup: {job.chains} chains x {job.warmup} "
              f"({'one per core' if sampler.parallel else _why_vectorised(prob, job.chains)})",
              flush=True)

    def advance(phase: str, count: str, total: int, keep) -> None:
        """Chunks of the sampler until `ckpt[count]` reaches `total`, each kept (`keep`)
        and checkpointed."""
        nonlocal t0
        while ckpt[count] < total:
            steps = min(chunk, total - ckpt[count])
            t_run = time.perf_counter()
            state, d = sampler.run(ckpt["state"], args, steps)
            keep(d)
            ckpt[count] += steps
            t0 = _checkpoint(ckpt, ckpt_path, state, t0)
            if progress:
                print(_progress_line(phase, ckpt[count], total, state, d, t0 - t_run),
                      flush=True)

    replays = int(job.setting("divergence_replays"))  # gradients to locate divergences
    advance("warmup", "warmed", job.warmup, lambda d: ckpt["warmup_div"].append(d.diverging))
    if ckpt["warmup_div"]:  # checked once, when the warmup ends
        div, ckpt["warmup_div"] = np.concatenate(ckpt["warmup_div"], axis=1), []
        stuck = stuck_warmup(div, float(job.setting("stuck_divergent")))
        if stuck:
            w = np.asarray(ckpt["state"].z).reshape(job.chains, -1)
            near = _near_chains(prob, to_latent, w, job.seed)
            if near.startswith(NO_FAILURE_NEAR) and replays:
                # no wall: where the chains' own trajectories break down says more
                located = locate_divergences(
                    prob, obj, ckpt, w[:, None], {
                        "diverging": np.ones((job.chains, 1), bool),
                        "num_steps": np.asarray(ckpt["state"].num_steps).reshape(-1, 1)},
                    replays, job.seed)
                near += f"; replayed from the chains: {located['line']}"
            shutil.rmtree(partial)  # nothing half-written is left behind
            raise UserError(f"{job.path}: NUTS is stuck, no posterior returned: {stuck}; "
                            f"{near}")

    def keep_draws(d) -> None:
        ckpt["samples"].append(d.z)
        ckpt["extra"].append({"diverging": d.diverging, "energy": d.energy,
                              "num_steps": d.num_steps})

    advance("draws", "drawn", job.samples, keep_draws)
    sampling_s = ckpt["elapsed"]
    extra = {k: np.concatenate([s[k] for s in ckpt["extra"]], axis=1)
             for k in ckpt["extra"][0]}
    drawn = np.concatenate(ckpt["samples"], axis=1)
    located = None
    if extra["diverging"].any() and replays > 0:
        if progress:
            print(f"[{job.name}] {int(extra['diverging'].sum())} divergent transitions: "
                  f"replaying some to find where ({replays} gradients at most)", flush=True)
        located = locate_divergences(prob, obj, ckpt, drawn, extra, replays, job.seed)
        if progress:
            print(f"[{job.name}] {located['line']}", flush=True)
    samples = to_latent(drawn, np)
    # fixed after the warmup: one value per chain, kept per draw as ArviZ expects
    step = np.asarray(ckpt["state"].adapt_state.step_size, float).ravel()
    extra["step_size"] = np.broadcast_to(step[:, None], extra["diverging"].shape).copy()
    write_outputs(prob, samples, extra, partial, sampling_s, k_pp,
                  map_warnings=ckpt.get("map_warnings", []), divergences=located)
    ckpt_path.unlink()
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)
    return out
