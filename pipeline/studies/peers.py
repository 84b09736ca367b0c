"""`gsh bench peers`: the same synthetic calibration by this tool (NUTS) and GrainLearning.

GrainLearning (PyPI `grainlearning` 2.x, the iterative Bayesian filter: sequential Monte
Carlo over a Halton / Gaussian-mixture ensemble) pins `numpy < 2` while JAX needs
`numpy >= 2`, so it runs in its own virtual environment (`.peers-venv`, created here on
first use) and drives `scripts/peers_grainlearning.py`. Its callback calls this project's
integrator in a separate process, one batched (`vmap`-ped) call per iteration over all
the iteration's samples (`python -m pipeline.studies.peers evaluate`); that process's start,
imports and compilation are measured and reported apart from the model evaluation, so the
comparison is of the inference methods.

Both tools see the same data (the bundled drained job's three scenes, noise levels of
`NOISE_LEVELS`), the same forward model (the default reduced terms and solver) and the
same parameter ranges (`RANGES`): GrainLearning samples them uniformly; NUTS has Normal
priors in `log` coordinates centred on the ranges' geometric middle with two standard
deviations to either end (the closest this tool's prior family comes). Intervals are
equal-tailed 94 % for both (GrainLearning's are weighted quantiles of its last ensemble).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
JOB_DIR = ROOT / "data" / "jobs" / "synthetic-drained"
GL_SCRIPT = ROOT / "scripts" / "peers_grainlearning.py"
GL_VENV = ROOT / ".peers-venv"
GL_REQUIREMENT = "grainlearning>=2,<3"

FREE = ("B0", "lambda", "lambda1")
RANGES = {"B0": (1.0e9, 2.0e10), "lambda": (30.0, 300.0), "lambda1": (3.0, 40.0)}
NOISE_LEVELS = (  # (q noise [kPa], eps_v noise [-])
    (1.0, 5e-5),
    (4.0, 2e-4),
    (16.0, 8e-4),
)
GL_SETTINGS = {"num_samples": 100, "num_iter": 10, "ess_target": 0.3,
               "max_num_components": 2, "seed": 0}
FAILED_VALUE = 1e6  # a failed solve's outputs: far from any data, so its weight is ~0


def gl_python() -> Path:
    """The interpreter of the GrainLearning venv, created (numpy < 2) if missing."""
    py = GL_VENV / "bin" / "python"
    if py.is_file() and subprocess.run([str(py), "-c", "import grainlearning"],
                                       capture_output=True).returncode == 0:
        return py
    base = next((shutil.which(p) for p in ("python3.11", "python3.12", "python3")
                 if shutil.which(p)), None)
    if base is None:
        raise RuntimeError("no python3 to create the GrainLearning venv")
    print(f"  creating {GL_VENV} with {base} and installing {GL_REQUIREMENT}", flush=True)
    subprocess.run([base, "-m", "venv", str(GL_VENV)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", GL_REQUIREMENT], check=True)
    return py


def prior_table(names=FREE) -> dict[str, dict[str, float]]:
    """Job priors matching `RANGES`: canonical `loc` at the geometric middle, `scale` a
    quarter of the log range (ratio coordinates: the two scales added in quadrature)."""
    mid = {n: math.sqrt(lo * hi) for n, (lo, hi) in RANGES.items()}
    sd = {n: math.log(hi / lo) / 4.0 for n, (lo, hi) in RANGES.items()}
    out = {}
    for n in names:
        scale = sd[n]
        if n == "lambda1" and "lambda" in names:  # sampled as log(lambda1/lambda)
            scale = math.hypot(sd["lambda1"], sd["lambda"])
        out[n] = {"loc": mid[n], "scale": scale}
    return out


def make_data(folder: Path, noise_q: float, noise_v: float, seed: int) -> Path:
    """Synthetic curves of the bundled job's truth and scenes at one noise level; returns
    the job file, with this benchmark's free parameters and priors."""
    from pipeline.data.synth import make_synthetic

    truth = json.loads((JOB_DIR / "truth.json").read_text())["parameters"]
    params = folder / "truth_params.json"
    folder.mkdir(parents=True, exist_ok=True)
    params.write_text(json.dumps(truth))
    scenes = sorted((JOB_DIR / "scenes").glob("*.json"))
    make_synthetic(params, scenes, folder, noise_q_kpa=noise_q, noise_v=noise_v, seed=seed,
                   free=FREE)
    job = (folder / "job.toml").read_text()
    pri = "".join(f"\n[params.priors.{n}]\nloc = {v['loc']!r}\nscale = {v['scale']!r}\n"
                  for n, v in prior_table().items())
    job = job.replace("\n[sampler]", pri + "\n[sampler]")
    (folder / "job.toml").write_text(job)
    return folder / "job.toml"


def evaluate(job_path: Path, x: np.ndarray) -> tuple[np.ndarray, dict]:
    """The job's curves for each row of `x` (canonical values of `FREE`), one batched call.

    Returns `sim` of shape (samples, 2 * tests, points - 1): per test `q` [kPa] and
    `eps_v`, without the first point (`q = 0` there, which GrainLearning's relative noise
    model cannot weigh), and timings.
    """
    t0 = time.perf_counter()
    import jax
    import jax.numpy as jnp

    from models.integrate import simulate
    from models.likelihood import solver_for, with_values
    from models.status import Status
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job

    t_import = time.perf_counter() - t0
    # an iteration's process compiles the same program as the last one: reuse it from disk
    jax.config.update("jax_compilation_cache_dir", str(job_path.parent / "jax-cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    prob = build_problem(load_job(job_path))

    def one(vals):
        p = with_values(prob.base, vals)
        out = [None] * len(prob.scenes)
        for scene, idx in prob.groups:
            solver = solver_for(prob.spec, scene)
            res = jax.vmap(lambda s: simulate(p, s, solver))(scene)  # noqa: B023
            ok = (res.status == Status.OK)[:, None] & res.valid
            q = jnp.where(ok, res.q / 1e3, FAILED_VALUE)
            v = jnp.where(ok, res.eps_v, FAILED_VALUE)
            for row, i in enumerate(idx):
                out[i] = (q[row, 1:], v[row, 1:], jnp.all(ok[row]))
        sims = jnp.concatenate([jnp.stack([q, v]) for q, v, _ in out])
        return sims, jnp.all(jnp.stack([k for _, _, k in out]))

    run = jax.jit(jax.vmap(one))
    vals = {n: jnp.asarray(x[:, i], float) for i, n in enumerate(FREE)}
    t1 = time.perf_counter()
    jax.block_until_ready(run(vals))
    t_compile = time.perf_counter() - t1
    t2 = time.perf_counter()
    sims, ok = jax.block_until_ready(run(vals))
    t_eval = time.perf_counter() - t2
    return np.asarray(sims), {"import_s": t_import, "compile_s": t_compile, "eval_s": t_eval,
                              "failed": int((~np.asarray(ok)).sum()), "samples": len(x)}


def observations(job_path: Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The job's data on the evaluation grid: (2 * tests, points - 1), `eps_a`, names."""
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job

    prob = build_problem(load_job(job_path))
    obs, names = [], []
    for t, d in zip(prob.job.tests, prob.data, strict=True):
        obs += [d["q_kpa"][1:], d["eps_v"][1:]]
        names += [f"q_{t.name}", f"eps_v_{t.name}"]
    return np.stack(obs), prob.data[0]["eps_a"][1:], names


def summarize_draws(x: np.ndarray, truth: float, weights: np.ndarray | None = None) -> dict:
    """Mean, equal-tailed 94 % interval (weighted quantiles for an ensemble), truth inside."""
    w = np.full(len(x), 1.0 / len(x)) if weights is None else weights / weights.sum()
    order = np.argsort(x)
    cdf = np.cumsum(w[order]) - 0.5 * w[order]
    lo, hi = np.interp([0.03, 0.97], cdf, x[order])
    mean = float(np.sum(w * x))
    return {"truth": truth, "mean": mean, "rel_error_mean": abs(mean - truth) / abs(truth),
            "lo94": float(lo), "hi94": float(hi), "rel_width94": float(hi - lo) / abs(truth),
            "truth_in_94": bool(lo <= truth <= hi)}


def run_nuts(job_path: Path, out: Path, truth: dict) -> list[dict]:
    import arviz as az

    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import load_job

    job = load_job(job_path, output=out)
    t0 = time.perf_counter()
    run = run_job(job, progress=False)
    wall = time.perf_counter() - t0
    dt = az.from_netcdf(str(run / "posterior.nc"))
    diag = json.loads((run / "diagnostics.json").read_text())
    n_grad = int(dt.sample_stats["n_steps"].values.sum())
    rows = []
    for n in FREE:
        r = summarize_draws(dt.posterior[n].values.ravel(), truth[n])
        rows.append({"tool": "gsh (NUTS)", "param": n, **r, "wall_s": wall,
                     "inference_s": wall, "overhead_s": 0.0,
                     "evaluations": n_grad, "evaluation_kind": "gradient (draws only)",
                     "verdict": diag["verdict"], "failed": "; ".join(diag["failed"])})
    return rows


def run_grainlearning(job_path: Path, work: Path, truth: dict, seed: int) -> list[dict]:
    py = gl_python()
    work.mkdir(parents=True, exist_ok=True)
    obs, ctrl, names = observations(job_path)
    np.savez(work / "obs.npz", obs=obs, ctrl=ctrl, names=np.asarray(names))
    result = work / "gl_result.json"
    cmd = [str(py), str(GL_SCRIPT), "--job", str(job_path), "--work", str(work),
           "--evaluator", sys.executable, "--root", str(ROOT), "--out", str(result),
           "--names", ",".join(FREE),
           "--ranges", json.dumps([RANGES[n] for n in FREE]),
           "--settings", json.dumps({**GL_SETTINGS, "seed": seed})]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ,
                          "PYTHONPATH": ""})
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"GrainLearning run failed:\n{proc.stdout[-2000:]}\n"
                           f"{proc.stderr[-4000:]}")
    res = json.loads(result.read_text())
    calls = res["calls"]
    call_s = sum(c["call_s"] for c in calls)
    eval_s = sum(c["eval_s"] for c in calls)
    overhead = call_s - eval_s  # process start, imports, job parsing, compilation
    x, w = np.asarray(res["params"]), np.asarray(res["weights"])
    rows = []
    for i, n in enumerate(FREE):
        r = summarize_draws(x[:, i], truth[n], w)
        rows.append({"tool": "GrainLearning (IBF)", "param": n, **r, "wall_s": wall,
                     "inference_s": wall - overhead, "overhead_s": overhead,
                     "evaluations": int(sum(c["samples"] for c in calls)),
                     "evaluation_kind": "forward", "verdict": res["stop"],
                     "iterations": len(calls), "ess_last": res["ess"],
                     "failed_solves": int(sum(c["failed"] for c in calls))})
    return rows


def run(out: str | Path | None, quick: bool = False) -> int:
    import pandas as pd

    from pipeline.io import atomic_write
    from pipeline.plots import plot_peers

    dest = Path(out) if out else ROOT / "reports" / "peers"
    truth = json.loads((JOB_DIR / "truth.json").read_text())["parameters"]
    levels = NOISE_LEVELS[:1] if quick else NOISE_LEVELS
    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (nq, nv) in enumerate(levels):
            work = Path(tmp) / f"noise{k}"
            job = make_data(work, nq, nv, seed=k)
            label = {"noise_q_kpa": nq, "noise_v": nv}
            print(f"  noise q {nq:g} kPa, eps_v {nv:g}: NUTS ...", flush=True)
            rows += [{**label, **r} for r in run_nuts(job, work / "nuts", truth)]
            print(f"  noise q {nq:g} kPa, eps_v {nv:g}: GrainLearning ...", flush=True)
            rows += [{**label, **r} for r in run_grainlearning(job, work / "gl", truth, k)]
            df = pd.DataFrame(rows)
            for _, r in df[df.noise_q_kpa == nq].iterrows():
                print(f"    {r.tool:20s} {r.param:8s} mean err {r.rel_error_mean:8.2%} "
                      f"width {r.rel_width94:8.2%} truth in 94%: {r.truth_in_94} "
                      f"({r.wall_s:.0f} s wall, {r.evaluations} evaluations)", flush=True)
            dest.mkdir(parents=True, exist_ok=True)
            atomic_write(dest / "peers.csv", lambda t, df=df: df.to_csv(t, index=False))
            plot_peers(df, dest / "peers.png")
    print(f"  wrote peers.csv and peers.png to {dest}/")
    return 0


def _main(argv: list[str]) -> int:
    """`python -m pipeline.studies.peers evaluate JOB IN.npy OUT.npy`: the evaluator process."""
    if len(argv) != 4 or argv[0] != "evaluate":
        print("usage: python -m pipeline.studies.peers evaluate JOB IN.npy OUT.npy",
              file=sys.stderr)
        return 2
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    job, src, dst = Path(argv[1]), Path(argv[2]), Path(argv[3])
    sims, info = evaluate(job, np.load(src))
    np.save(dst, sims)
    dst.with_suffix(".json").write_text(json.dumps(info))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
