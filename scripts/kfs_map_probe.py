"""The maximum a posteriori point of KFS jobs and each fitted test's stress RMSE there,
relative to the test's peak measured stress: a look at what a variant can fit before its
(long) sampling run. The MAP is found as `gsh infer` finds it (prior screening, Adam,
Newton); the numbers are a point estimate, not a posterior (no diagnostics), and are
labelled so where reports/kfs/README.md quotes them ("The energy's exponent"):

    .venv/bin/python scripts/kfs_map_probe.py data/jobs/kfs-joint-hardening/job.toml \
        data/jobs/kfs-joint-hardening_nD/job.toml

About 7-10 minutes per joint job on one core (most of it compiling the potential).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.likelihood import CHANNELS, OBSERVED, constrain, curves  # noqa: E402
from pipeline.calibration import infer  # noqa: E402
from pipeline.calibration.job import load_job  # noqa: E402


def probe(path: str) -> None:
    t0 = time.perf_counter()
    job = load_job(path)
    prob = infer.build_problem(job)
    idx = tuple(tuple(i) for _, i in prob.groups)
    scenes = [s for s, _ in prob.groups]
    _, value_and_grad = infer._shared_potential(prob.spec, idx)
    obj = infer.Objective(value_and_grad, infer.latent_keys(prob),
                          (prob.base, scenes, prob.obs), value_and_grad=True)
    starts = infer.prior_draws(prob.spec, obj.keys, int(job.setting("map_starts")), job.seed)
    x, potential, _ = infer.find_map(obj, starts, int(job.setting("map_steps")))
    latent = dict(zip(obj.keys, x, strict=True))
    values = constrain(prob.spec, {n: latent[f"z_{n}"] for n in prob.spec.free}, prob.base)
    print(f"== {job.name}: MAP potential {potential:.2f} ({time.perf_counter() - t0:.0f} s)")
    print("   " + ", ".join(f"{k} = {float(v):.4g}" for k, v in values.items()))
    rel = []
    for (scene, ids), (sim, valid), obs in zip(prob.groups,
                                               curves(prob.spec, prob.base, prob.groups,
                                                      latent), prob.obs, strict=True):
        channel = OBSERVED[scene.kind][0]  # the stress channel: q, or sigma_a' (oedometer)
        column = CHANNELS[channel].column
        for j, i in enumerate(ids):
            v = np.asarray(valid[j])
            m, d = np.asarray(sim[channel][j])[v], obs[column][j][v]
            rel.append(np.sqrt(np.mean((m - d) ** 2)) / np.max(np.abs(obs[column][j])))
            print(f"   {job.tests[i].name:6s} {scene.kind:20s} {channel:8s} "
                  f"RMSE/peak {rel[-1]:.3f}  valid {v.mean():.2f}")
    print(f"   median over the fitted tests {np.median(rel):.3f}")


if __name__ == "__main__":
    for job_path in sys.argv[1:]:
        probe(job_path)
