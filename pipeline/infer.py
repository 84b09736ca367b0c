"""`gsh infer JOB.toml`: MAP initialisation (optax), NUTS (NumPyro), ArviZ outputs.

The output folder is built under `<output>.partial` and renamed when complete; an
interrupted run resumes from the checkpoint kept there (after warmup and after each
chunk of draws).
"""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .data import load_curve_csv, resample
from .io import UserError, atomic_write
from .job import Job

RHAT_MAX = 1.01
ESS_MIN = 400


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
    import models
    from models.likelihood import ModelSpec, Prior, stack_scenes, to_coordinate
    from models.params import ParamError, has_cap, make_params
    from models.scenes import check_initial_state

    if job.model == "seed" and job.fixed.get("alpha1", 0.0) != 0.0:
        raise UserError(f"{job.path}: 'alpha1' is used only by the model 'alpha1'")
    if job.model == "seed" and "alpha1" in job.free:
        raise UserError(f"{job.path}: 'alpha1' cannot be free with model 'seed'")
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
    priors = {n: Prior(to_coordinate(n, values[n], job.free, values),
                       float(job.priors.get(n, {}).get("scale", 1.0))) for n in job.free}
    spec = ModelSpec(free=tuple(job.free), priors=priors, noise=job.noise)
    scenes, data, curves = [], [], []
    for t in job.tests:
        df = load_curve_csv(t.file, t.strain)
        curves.append(df)
        r = resample(df, job.points)
        scene = models.make_scene(t.kind, t.p0_kpa, t.e0, rho_s=t.rho_s,
                                  axial_rate=t.axial_rate, eps_a_max=float(abs(r.eps_a.iloc[-1])),
                                  n=job.points, direction=t.direction,
                                  terms=replace(models.DEFAULT_TERMS[t.kind], model=job.model,
                                                cap=has_cap({**job.fixed, **job.priors})))
        try:
            check_initial_state(base, scene)
        except ValueError as exc:
            raise UserError(f"{job.path}: test '{t.name}': {exc}") from None
        scenes.append(scene)
        data.append({"q_kpa": r.q_kpa.to_numpy(), "eps_v": r.eps_v.to_numpy(),
                     "eps_a": r.eps_a.to_numpy()})
    groups = stack_scenes(scenes)
    obs = [{k: np.stack([data[i][k] for i in idx]) for k in ("q_kpa", "eps_v")}
           for _, idx in groups]
    return Problem(job, base, scenes, data, curves, spec, groups, obs)


def _map_init(prob: Problem, potential, steps: int):
    """Maximum a posteriori point by Adam on the potential, from the prior medians.

    Only `value_and_grad(potential)` is compiled (the optax update is a few scalars and runs
    eagerly), so the Laplace step below reuses the same executable.
    """
    import jax
    import jax.numpy as jnp
    import optax

    x = {f"z_{n}": jnp.asarray(prob.spec.priors[n].loc) for n in prob.spec.free}
    x["log_sigma_q"] = jnp.log(jnp.asarray(prob.spec.sigma_q_kpa))
    x["log_sigma_v"] = jnp.log(jnp.asarray(prob.spec.sigma_v))
    value_and_grad = jax.jit(jax.value_and_grad(potential))
    opt = optax.adam(0.05)
    state = opt.init(x)
    best = (np.inf, x)
    for _ in range(steps):
        v, g = value_and_grad(x)
        if np.isfinite(float(v)) and float(v) < best[0]:
            best = (float(v), x)
        g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
        upd, state = opt.update(g, state)
        x = optax.apply_updates(x, upd)
    return jax.device_get(best[1]), best[0], value_and_grad


def laplace_covariance(value_and_grad, x: dict, h: float = 1e-4) -> np.ndarray | None:
    """Inverse Hessian of the potential at `x` (keys in sorted order), or None.

    The Hessian comes from central differences of the compiled gradient (2 evaluations per
    coordinate: no second-order program to compile). Eigenvalues are floored at 1e-8 of
    the largest so that a flat (prior-dominated) or slightly non-convex direction still
    gives a usable matrix; None if a gradient is not finite. Used as NUTS' initial inverse
    mass matrix: with identity scaling the early warmup runs at the step size of the
    best-constrained coordinate and fills trees of depth 8.
    """
    import jax.numpy as jnp

    keys = sorted(x)
    x0 = np.array([float(x[k]) for k in keys])

    def grad_at(vec):
        _, g = value_and_grad({k: jnp.asarray(vec[i]) for i, k in enumerate(keys)})
        return np.array([float(g[k]) for k in keys])

    n = len(keys)
    H = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        H[:, i] = (grad_at(x0 + e) - grad_at(x0 - e)) / (2 * h)
    if not np.all(np.isfinite(H)):
        return None
    H = 0.5 * (H + H.T)
    lam, V = np.linalg.eigh(H)
    if lam[-1] <= 0:
        return None
    lam = np.maximum(lam, 1e-8 * lam[-1])
    return (V / lam) @ V.T


def _job_hash(job: Job) -> str:
    h = hashlib.sha256(job.path.read_bytes())
    for t in job.tests:
        h.update(Path(t.file).read_bytes())
    return h.hexdigest()[:16]


def run_job(job: Job, progress: bool = True) -> Path:
    """Run a calibration job; returns its output folder."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer import MCMC, NUTS

    from models.likelihood import make_potential

    prob = build_problem(job)
    out = Path(job.output)
    partial = out.with_name(out.name + ".partial")
    partial.mkdir(parents=True, exist_ok=True)
    ckpt_path = partial / "checkpoint.pkl"
    jhash = _job_hash(job)
    ckpt = None
    if ckpt_path.exists():
        ckpt = pickle.loads(ckpt_path.read_bytes())
        if ckpt.get("hash") != jhash:
            ckpt = None
    t0 = time.perf_counter()
    key = jax.random.PRNGKey(job.seed)
    k_map, k_mcmc, k_pp = jax.random.split(key, 3)
    potential = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    map_steps = int(job.sampler.get("map_steps", 300))
    if ckpt is None:
        if progress:
            print(f"[{job.name}] MAP initialisation ({map_steps} Adam steps)", flush=True)
        init, map_pot, value_and_grad = _map_init(prob, potential, map_steps)
        cov = laplace_covariance(value_and_grad, init)
        if progress:
            print(f"[{job.name}] MAP potential {map_pot:.2f}; Laplace mass matrix "
                  + ("used" if cov is not None else "not usable (identity)"), flush=True)
        ckpt = {"hash": jhash, "init": jax.device_get(init), "map_potential": map_pot,
                "laplace_cov": cov, "state": None, "samples": [], "extra": [], "drawn": 0,
                "elapsed": 0.0}
    kernel = NUTS(potential_fn=potential, dense_mass=True,
                  inverse_mass_matrix=(None if ckpt.get("laplace_cov") is None
                                       else jnp.asarray(ckpt["laplace_cov"])),
                  target_accept_prob=float(job.sampler.get("target_accept", 0.8)),
                  max_tree_depth=int(job.sampler.get("max_tree_depth", 8)))
    # chains start from draws of the Laplace approximation (else near the MAP point), so
    # that r-hat can see disagreement between them
    keys = sorted(ckpt["init"])
    jitter = np.asarray(jax.random.normal(k_map, (job.chains, len(keys))))
    cov = ckpt.get("laplace_cov")
    jitter = jitter @ np.linalg.cholesky(cov).T if cov is not None else 0.01 * jitter
    init = {k: jnp.asarray(ckpt["init"][k]) + jitter[:, i] for i, k in enumerate(keys)}
    chunk = int(job.sampler.get("chunk", max(50, job.samples // 4)))
    fields = ("diverging", "energy", "num_steps")
    # one MCMC object: its compiled sampler is reused for every chunk
    mcmc = MCMC(kernel, num_warmup=job.warmup, num_samples=chunk, num_chains=job.chains,
                chain_method="vectorized", progress_bar=progress)
    if ckpt["state"] is None:
        if progress:
            print(f"[{job.name}] NUTS warmup: {job.chains} chains x {job.warmup}", flush=True)
        mcmc.warmup(k_mcmc, init_params=init, extra_fields=fields)
        ckpt["state"] = jax.device_get(mcmc.post_warmup_state)
        ckpt["elapsed"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        ckpt_path.write_bytes(pickle.dumps(ckpt))
    while ckpt["drawn"] < job.samples:
        if job.samples - ckpt["drawn"] < chunk:
            mcmc.num_samples = job.samples - ckpt["drawn"]
        mcmc.post_warmup_state = ckpt["state"]
        if progress:
            print(f"[{job.name}] NUTS draws {ckpt['drawn'] + 1}-{ckpt['drawn'] + mcmc.num_samples}"
                  f" of {job.samples}", flush=True)
        mcmc.run(ckpt["state"].rng_key, extra_fields=fields)
        ckpt["samples"].append(jax.device_get(mcmc.get_samples(group_by_chain=True)))
        ckpt["extra"].append(jax.device_get(mcmc.get_extra_fields(group_by_chain=True)))
        ckpt["state"] = jax.device_get(mcmc.last_state)
        ckpt["drawn"] += mcmc.num_samples
        ckpt["elapsed"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        ckpt_path.write_bytes(pickle.dumps(ckpt))
    sampling_s = ckpt["elapsed"]
    samples = {k: np.concatenate([s[k] for s in ckpt["samples"]], axis=1)
               for k in ckpt["samples"][0]}
    extra = {k: np.concatenate([s[k] for s in ckpt["extra"]], axis=1)
             for k in ckpt["extra"][0]}
    from .report import write_outputs

    write_outputs(prob, samples, extra, partial, sampling_s, k_pp)
    ckpt_path.unlink()
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)
    return out


def verdict(rhat_max: float, ess_bulk_min: float, divergences: int, n_failed: int) -> dict:
    """Pass when max r-hat <= 1.01, min bulk ESS >= 400 and no divergences."""
    failed = []
    if not rhat_max <= RHAT_MAX:
        failed.append(f"max r_hat {rhat_max:.3f} > {RHAT_MAX}")
    if not ess_bulk_min >= ESS_MIN:
        failed.append(f"min ess_bulk {ess_bulk_min:.0f} < {ESS_MIN}")
    if divergences > 0:
        failed.append(f"{divergences} divergent transitions")
    return {"verdict": "pass" if not failed else "fail", "failed": failed,
            "rhat_max": rhat_max, "ess_bulk_min": ess_bulk_min, "divergences": divergences,
            "failed_solves_in_draws": n_failed,
            "thresholds": {"rhat_max": RHAT_MAX, "ess_bulk_min": ESS_MIN, "divergences": 0}}


def write_json(path: Path, obj) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2, default=float)))
