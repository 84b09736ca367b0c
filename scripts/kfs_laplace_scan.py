"""How far the Laplace approximation at a job's MAP holds: the potential along each
eigen-direction of the MAP's Hessian and at independent draws of the Laplace
approximation, against the Gaussian's own values. A look at why NUTS takes tiny steps on
a job (the joint KFS set: step sizes of 0.002 in the whitened coordinates), not part of a
calibration:

    .venv/bin/python scripts/kfs_laplace_scan.py data/jobs/kfs-joint-hardening_nD/job.toml \
        --out reports/kfs/laplace_scan_joint_hardening_nD.csv

For a Gaussian posterior the potential rises by t^2/2 at t Laplace widths along any
direction, and by about d/2 (d latent coordinates) at a draw of the approximation; a
direction where it rises by far more at small t is narrower than the Hessian says (a
kink, a cliff, or curvature the finite-difference Hessian does not see), and it sets
the step size NUTS can take. The MAP is found as `gsh infer` finds it, or read with the
Laplace covariance from a run's checkpoint (`--checkpoint runs/<job>.partial/checkpoint.pkl`:
no MAP search, the directions NUTS was whitened with). For each direction, the first step
where the potential jumps (a rise above 1 and above three times the Gaussian's) is
explained test by test: the status and failure index of each curve on both sides, the
largest change of its stress, and the tests whose log-likelihood falls most (what they
leave of the rise is the prior's).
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

from pipeline.calibration import infer  # noqa: E402
from pipeline.calibration.job import load_job  # noqa: E402
from pipeline.io import write_csv  # noqa: E402

STEPS = (-1.0, -0.3, -0.1, -0.03, -0.01, 0.01, 0.03, 0.1, 0.3, 1.0)


def explain(prob, obj, x0: np.ndarray, x1: np.ndarray) -> str:
    """The tests whose curve changes between two nearby points, most changed first."""
    a, b = infer.test_results(prob, obj.latent(x0)), infer.test_results(prob, obj.latent(x1))
    parts = []
    for name in a:
        (sa, ia, qa), (sb, ib, qb) = a[name], b[name]
        scale = np.nanmax(np.abs(qa)) + 1e-300
        diff = np.abs(np.where(np.isfinite(qa) & np.isfinite(qb), qa - qb, 0.0))
        k = int(np.argmax(diff))
        parts.append((diff[k] / scale, f"{name} {sa}@{ia}->{sb}@{ib} max change "
                      f"{diff[k] / scale:.2e} of its peak at point {k}"))
    fit = infer.fit_by_test(prob, np.stack([x0, x1]))
    drop = fit["loglik"][0] - fit["loglik"][1]  # -inf - -inf (fails on both sides) is nan
    drop = np.where(np.isnan(drop), 0.0, drop)
    order = np.argsort(-np.abs(drop))[:3]
    falls = ", ".join(f"{prob.job.tests[i].name} {drop[i]:+.3g}" for i in order)
    return ("; ".join(t for _, t in sorted(parts, reverse=True)[:3])
            + f"; log-likelihood falls by {np.sum(drop):.3g} in all ({falls})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("job", help="job.toml")
    ap.add_argument("--out", type=Path, help="CSV: one row per evaluated point")
    ap.add_argument("--draws", type=int, default=20, help="Laplace draws to evaluate")
    ap.add_argument("--explain", action="store_true",
                    help="name the tests whose curves change where the potential jumps")
    ap.add_argument("--checkpoint", type=Path,
                    help="a run's checkpoint.pkl: its MAP and Laplace covariance, no search")
    args = ap.parse_args()
    t0 = time.perf_counter()
    job = load_job(args.job)
    prob = infer.build_problem(job)
    _, obj = infer.objective(prob)
    if args.checkpoint:
        ckpt = pickle.loads(args.checkpoint.read_bytes())
        names, x_map, _ = infer._laplace(ckpt)  # the point NUTS was whitened about
        if ckpt.get("laplace_cov") is None or names != obj.keys:
            sys.exit(f"{args.checkpoint}: no Laplace covariance, or the latent coordinates "
                     f"of another job")
        v_map, _ = obj(x_map)
        H = np.linalg.inv(ckpt["laplace_cov"])  # the floored Hessian NUTS was whitened with
    else:
        starts = infer.prior_draws(prob.spec, obj.keys, int(job.setting("map_starts")),
                                   job.seed)
        x_map, v_map, _ = infer.find_map(obj, starts, int(job.setting("map_steps")))
        H = obj.hessian(x_map)
    lam, V, widths = infer.laplace_directions(H)
    print(f"== {job.name}: MAP potential {v_map:.2f} ({time.perf_counter() - t0:.0f} s); "
          f"Hessian eigenvalues {', '.join(f'{x:.3g}' for x in lam)}"
          + (f"; one-sided along {', '.join(obj.edges)}" if obj.edges else ""), flush=True)
    if args.explain:
        at_map = infer.test_results(prob, obj.latent(x_map))
        print("   at the MAP: " + ", ".join(f"{n} {s}@{k}" for n, (s, k, _) in at_map.items()),
              flush=True)
    rows = []
    for i in range(len(lam)):
        width = widths[i]
        what = infer.direction_text(obj.keys, V[:, i])
        rises, explained = [], False
        for t in sorted(STEPS, key=abs):
            v, _ = obj(x_map + t * width * V[:, i])
            gauss = t * t / 2 * lam[i] * width ** 2
            if args.explain and not explained and v - v_map > max(1.0, 3 * gauss):
                print(f"   direction {i:2d}, jump of {v - v_map:.3g} at t = {t:g}: "
                      + explain(prob, obj, x_map, x_map + t * width * V[:, i]), flush=True)
                explained = True
            rows.append({"job": job.name, "kind": "direction", "index": i,
                         "eigenvalue": float(lam[i]), "t": t, "rise": float(v - v_map),
                         "gaussian": gauss, "direction": what})
            rises.append((t, v - v_map))
        rises.sort()
        print(f"   direction {i:2d} (eigenvalue {lam[i]:.3g}; {what}): rise at t = "
              + ", ".join(f"{t:g}: {r:.3g}" for t, r in rises),
              flush=True)
    cov = infer.laplace_covariance(H)
    L = np.linalg.cholesky(cov)
    rng = np.random.default_rng(job.seed)
    d = len(obj.keys)
    for k in range(args.draws):
        w = rng.standard_normal(d)
        v, _ = obj(x_map + L @ w)
        rows.append({"job": job.name, "kind": "draw", "index": k, "eigenvalue": np.nan,
                     "t": float(np.linalg.norm(w)), "rise": float(v - v_map),
                     "gaussian": float(w @ (L.T @ H @ L) @ w / 2), "direction": ""})
    draws = [r for r in rows if r["kind"] == "draw"]
    rise = np.array([r["rise"] for r in draws])
    print(f"   {args.draws} Laplace draws: rise median {np.median(rise):.3g} "
          f"(Gaussian {np.median([r['gaussian'] for r in draws]):.3g}, d/2 = {d / 2:g}), "
          f"max {np.max(rise):.3g}, infinite {int(np.sum(~np.isfinite(rise)))}", flush=True)
    if args.out:
        write_csv(pd.DataFrame(rows), args.out)


if __name__ == "__main__":
    main()
