"""Outputs of the integrator on a fixed set of scenes, saved before a change of the core
and compared after it (issue 15: "every existing test scene unchanged to 1e-8 relative").

    .venv/bin/python scripts/core_outputs.py save /tmp/before.npz
    .venv/bin/python scripts/core_outputs.py compare /tmp/before.npz

The scenes: every scene kind at the default parameters (seed terms, and dynamic `T_g`
where the kind allows it), and four fitted tests of each of a set of committed KFS jobs at two
points, the job's prior centres and its posterior medians (`reports/kfs/JOB/
params_fitted.json`), each with the solver the job's likelihood uses. Saved per scene:
the output channels, status, first failing index and where it failed, and the gradient
of a sum of the curves in two parameters. `compare` prints the largest difference of
each quantity relative to its scene's scale and exits non-zero above `--rtol`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import models  # noqa: E402

CHANNELS = ("q", "p", "eps_v", "e", "eps_a", "T_g", "min_eig")
EVENTS = ("status", "fail_index", "fail_eps_a")
JOBS = ("kfs-drained-hardening_nD", "kfs-drained-lode", "kfs-undrained-lode_hardening",
        "kfs-oedometer-hardening_nD", "kfs-joint-both-lode_saturation_nD_stable",
        "kfs-drained-hypoplastic")
TESTS_PER_JOB = 4  # spread over the job's tests: each test's scene compiles apart


def _default_cases():
    p = models.default_params()
    cases = []
    for kind in ("drained_triaxial", "undrained_triaxial", "oedometric",
                 "isotropic_compression"):
        for terms in (models.DEFAULT_TERMS[kind], models.Terms(Tg="dynamic"),
                      models.Terms(Tg="stationary")):
            scene = models.make_scene(kind, 100.0, 0.7, axial_rate=1e-5, eps_a_max=0.1,
                                      n=51, terms=terms)
            cases.append((f"default/{kind}/{terms.label()}", p, scene,
                          models.default_solver(scene)))
    for terms in (models.DEFAULT_TERMS["cyclic_triaxial"], models.Terms(Tg="stationary")):
        scene = models.make_scene("cyclic_triaxial", 100.0, 0.7, q_ampl_kpa=20.0,
                                  cycles=2.0, n=81, terms=terms)
        cases.append((f"default/cyclic/{terms.label()}", p, scene,
                      models.default_solver(scene)))
    return cases


def _job_cases(name: str):
    from models import families
    from models.likelihood import solver_for
    from pipeline.calibration import infer
    from pipeline.calibration.job import load_job

    job = load_job(ROOT / "data" / "jobs" / name / "job.toml")
    prob = infer.build_problem(job)
    fitted = json.loads((ROOT / "reports" / "kfs" / name / "params_fitted.json").read_text())
    medians = {k: v["median"] for k, v in fitted["parameters"].items() if k in job.free}
    centre = prob.base
    values = {**centre.to_dict(), **medians}
    at_median = families.make(job.model, {k: v for k, v in values.items()
                                          if k in job.free or k in job.fixed
                                          or k in job.priors})
    cases = []
    pick = np.unique(np.linspace(0, len(job.tests) - 1, TESTS_PER_JOB).round().astype(int))
    for label, p in (("centre", centre), ("median", at_median)):
        for i in pick:
            t, scene = job.tests[i], prob.scenes[i]
            cases.append((f"{name}/{label}/{t.name}", p, scene, solver_for(prob.spec, scene)))
    return cases


def _loss(x, p, scene, solver, names):
    q = p._replace(**{n: getattr(p, n) * x[i] for i, n in enumerate(names)})
    r = models.simulate(q, scene, solver)
    w = jnp.where(r.valid, 1.0, 0.0)
    return jnp.sum(w * r.q) / 1e5 + jnp.sum(w * r.eps_v) * 100


_grad = jax.jit(jax.grad(_loss), static_argnums=(3, 4))  # scenes of one structure: one program


def _run(p, scene, solver) -> dict[str, np.ndarray]:
    res = models.simulate(p, scene, solver)
    out = {c: np.asarray(getattr(res, c)) for c in CHANNELS}
    out.update({c: np.asarray(getattr(res, c)) for c in EVENTS})
    names = tuple(n for n in ("B0", "lambda_", "K", "h_s") if hasattr(p, n))[:2]
    out["grad"] = np.asarray(_grad(jnp.ones(len(names)), p, scene, solver, names))
    return out


def collect() -> dict[str, np.ndarray]:
    saved = {}
    cases = _default_cases()
    for name in JOBS:
        cases += _job_cases(name)
    for label, p, scene, solver in cases:
        for k, v in _run(p, scene, solver).items():
            saved[f"{label}:{k}"] = v
        print(f"  {label}: status {int(saved[label + ':status'])}", flush=True)
    return saved


def compare(before: dict, after: dict, rtol: float) -> int:
    worst: dict[str, tuple[float, str]] = {}
    changed_events = []
    for key, a in before.items():
        label, what = key.rsplit(":", 1)
        b = after.get(key)
        if b is None:
            print(f"missing in the new outputs: {key}")
            return 1
        if what in ("status", "fail_index"):
            if not np.array_equal(a, b):
                changed_events.append(f"{label}: {what} {a} -> {b}")
            continue
        valid = np.arange(a.shape[-1]) < int(before[f"{label}:fail_index"]) if a.ndim else True
        a_, b_ = (a[valid], b[valid]) if a.ndim and what != "grad" else (a, b)
        if a_.size == 0:
            continue
        if what == "fail_eps_a" and not (np.isfinite(a_).all() or np.isfinite(b_).all()):
            continue
        scale = max(float(np.max(np.abs(a_))), 1e-300)
        d = float(np.max(np.abs(a_ - b_))) / scale if np.isfinite(a_).all() else (
            0.0 if np.array_equal(np.isfinite(a_), np.isfinite(b_)) else np.inf)
        if d > worst.get(what, (-1.0, ""))[0]:
            worst[what] = (d, label)
    for what, (d, label) in sorted(worst.items()):
        print(f"  {what:10s} largest relative difference {d:.2e} ({label})")
    for line in changed_events:
        print("  changed: " + line)
    bad = changed_events or any(d > rtol for d, _ in worst.values())
    print(f"{len(before)} arrays compared: " + ("DIFFER" if bad else f"same to {rtol:g}"))
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("save", "compare"))
    ap.add_argument("file")
    ap.add_argument("--rtol", type=float, default=1e-8)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    outputs = collect()
    if args.action == "save":
        np.savez(args.file, **outputs)
        print(f"wrote {len(outputs)} arrays to {args.file}")
        return 0
    return compare(dict(np.load(args.file)), outputs, args.rtol)


if __name__ == "__main__":
    raise SystemExit(main())
