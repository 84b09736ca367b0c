"""The maximum a posteriori point of KFS jobs and each fitted test's stress RMSE there,
relative to the test's peak measured stress: a look at what a variant can fit before its
(long) sampling run. The MAP is found as `gsh infer` finds it (prior screening, Adam,
Newton); the numbers are a point estimate, not a posterior (no diagnostics), and are
labelled so where reports/kfs/README.md quotes them ("The energy's exponent"):

    .venv/bin/python scripts/kfs_map_probe.py --out reports/kfs/map_probes.csv \
        data/jobs/kfs-joint-hardening/job.toml data/jobs/kfs-joint-hardening_nD/job.toml

prints each job's MAP and writes one row per fitted test (`job, model, start, potential,
test, kind, channel, rmse_over_peak, valid`) to `--out` and the MAP's parameters (`job,
start, parameter, value`) beside it (`*_params.csv`), both replaced whole when the last job
is done. About 7-10 minutes per joint job on one core (most of it compiling the potential).

With `--checkpoint runs/JOB.partial/checkpoint.pkl` (one job; a `gsh infer` run stopped
or still running) the modes are instead polished (Adam, Newton) from the MAP the run
started at and from each chain's current position: where chains sit in different modes,
this names them, with the tests that yield in each and each mode's Laplace mass
(`-potential - log det(H)/2`, the log of its share of the posterior up to a constant),
and prints the potential on the straight line from the first mode to each chain's
position (0 to 1.2 times the distance): the barrier between them.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.likelihood import CHANNELS, OBSERVED, constrain, curves  # noqa: E402
from pipeline.calibration import infer  # noqa: E402
from pipeline.calibration.job import load_job  # noqa: E402
from pipeline.io import write_csv  # noqa: E402


def starts_of(prob, obj, checkpoint: Path | None) -> list[tuple[str, np.ndarray]]:
    """Where to polish from: the global search's starts (no checkpoint), or the
    checkpoint's MAP and each of its chains' positions."""
    job = prob.job
    if checkpoint is None:
        starts = infer.prior_draws(prob.spec, obj.keys, int(job.setting("map_starts")),
                                   job.seed)
        return [("map", starts)]
    ck = pickle.loads(Path(checkpoint).read_bytes())
    keys, x_map, L = infer._laplace(ck)
    if keys != obj.keys:
        raise SystemExit(f"{checkpoint}: not a checkpoint of this job's latent coordinates")
    w = np.asarray(ck["state"].z).reshape(job.chains, -1)
    return [("map", x_map[None])] + [(f"chain {c}", (x_map + L @ w[c])[None])
                                     for c in range(job.chains)]


def probe(path: str, checkpoint: Path | None = None) -> tuple[list[dict], list[dict]]:
    """The job's MAP (or the checkpoint's modes): a row per fitted test and a row per
    parameter, for each mode."""
    t0 = time.perf_counter()
    job = load_job(path)
    prob = infer.build_problem(job)
    _, obj = infer.objective(prob)
    rows, params, modes = [], [], []
    for label, starts in starts_of(prob, obj, checkpoint):
        x, potential, _ = infer.find_map(obj, starts, int(job.setting("map_steps")))
        modes.append((label, starts[0] if len(starts) == 1 else x, x))
        latent = dict(zip(obj.keys, x, strict=True))
        values = constrain(prob.spec, {n: latent[f"z_{n}"] for n in prob.spec.free},
                           prob.base)
        lam = np.linalg.eigvalsh(obj.hessian(x))
        mass = -potential - 0.5 * float(np.sum(np.log(np.maximum(lam, 1e-300))))
        print(f"== {job.name} ({label}): potential {potential:.2f}, Laplace log mass "
              f"{mass:.2f} ({time.perf_counter() - t0:.0f} s)")
        print("   " + ", ".join(f"{k} = {float(v):.4g}" for k, v in values.items()))
        params += [{"job": job.name, "start": label, "parameter": k, "value": float(v)}
                   for k, v in values.items()]
        status = {n: f"{s}@{k}" for n, (s, k, _) in infer.test_results(prob, latent).items()}
        rel = []
        for (scene, ids), (sim, valid), obs in zip(prob.groups,
                                                   curves(prob.spec, prob.base, prob.groups,
                                                          latent), prob.obs, strict=True):
            channel = OBSERVED[scene.kind][0]  # the stress channel: q, or sigma_a'
            column = CHANNELS[channel].column
            for j, i in enumerate(ids):
                v = np.asarray(valid[j])
                m, d = np.asarray(sim[channel][j])[v], obs[column][j][v]
                rel.append(np.sqrt(np.mean((m - d) ** 2)) / np.max(np.abs(obs[column][j])))
                rows.append({"job": job.name, "model": job.model, "start": label,
                             "potential": float(potential), "laplace_log_mass": mass,
                             "test": job.tests[i].name, "kind": scene.kind,
                             "channel": channel, "rmse_over_peak": float(rel[-1]),
                             "valid": float(v.mean()), "status": status[job.tests[i].name]})
                print(f"   {job.tests[i].name:6s} {scene.kind:20s} {channel:8s} "
                      f"RMSE/peak {rel[-1]:.3f}  valid {v.mean():.2f}  {status[job.tests[i].name]}")
        print(f"   median over the fitted tests {np.median(rel):.3f}")
    for label, start, _ in modes[1:]:  # the barrier between the first mode and each start
        print(f"   the potential on the line from the first mode to {label}'s start "
              "(s = 1), and the tests not OK:")
        for s in np.linspace(0.0, 1.2, 13):
            x = modes[0][2] + s * (start - modes[0][2])
            bad = [f"{name} {s}@{k}" for name, (s, k, _) in
                   infer.test_results(prob, obj.latent(x)).items() if s != "OK"]
            print(f"     s {s:.1f}: {obj(x)[0]:.2f} {', '.join(bad)}")
    return rows, params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("jobs", nargs="+", help="job.toml files")
    ap.add_argument("--out", type=Path, help="CSV of the fitted tests' RMSE at each MAP")
    ap.add_argument("--checkpoint", type=Path,
                    help="one job: polish the modes of this run checkpoint's chains")
    args = ap.parse_args()
    if args.checkpoint and len(args.jobs) != 1:
        ap.error("--checkpoint takes one job")
    rows, params = [], []
    for job_path in args.jobs:
        r, p = probe(job_path, args.checkpoint)
        rows += r
        params += p
    if args.out:
        write_csv(pd.DataFrame(rows), args.out)
        write_csv(pd.DataFrame(params), args.out.with_name(f"{args.out.stem}_params.csv"))


if __name__ == "__main__":
    main()
