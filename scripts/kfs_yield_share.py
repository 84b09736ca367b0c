"""Where a finished run's posterior draws reach the yield edge: per fitted test and chain,
the share of draws whose solve does not end OK (yield, loose packing, a stiff step), its
statuses, the axial strain where it stops (5 / 50 / 95 % over those draws) and the share
of those the likelihood could use (held as plastic) rather than rejected:

    .venv/bin/python scripts/kfs_yield_share.py data/jobs/kfs-joint-hardening_nD/job.toml \
        runs/kfs-joint-hardening_nD/posterior.nc --every 4 \
        --out reports/kfs/late_hold_joint_hardening_nD/yield_share.csv

The curves are recomputed with `infer.fit_by_test` (the likelihood's solves at the finest
strain step of each test kind). A few minutes on one core for a joint job (compiling).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def latents(prob, posterior) -> np.ndarray:
    """The draws in `latent_keys` order, (chain x draw, key); noise scales in log."""
    from pipeline.calibration.infer import latent_keys

    cols = []
    for k in latent_keys(prob):
        if k.startswith("log_"):
            cols.append(np.log(np.asarray(posterior[k[4:]].values)))
        else:
            cols.append(np.asarray(posterior[k].values))
    return np.stack(cols, axis=-1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("job")
    ap.add_argument("posterior", help="the run's posterior.nc")
    ap.add_argument("--every", type=int, default=4, help="use every n-th draw of each chain")
    ap.add_argument("--out", type=Path, help="CSV, one row per test and chain")
    args = ap.parse_args()

    import arviz as az
    import pandas as pd

    from models.status import Status
    from pipeline.calibration.infer import build_problem, fit_by_test
    from pipeline.calibration.job import load_job

    job = load_job(args.job)
    prob = build_problem(job)
    lat = latents(prob, az.from_netcdf(args.posterior).posterior)[:, :: args.every]
    chains, draws = lat.shape[:2]
    fit = fit_by_test(prob, lat.reshape(chains * draws, -1))
    rows = []
    for c in range(chains):
        part = slice(c * draws, (c + 1) * draws)
        for i, t in enumerate(job.tests):
            st = fit["status"][part, i]
            off = st != int(Status.OK)
            e = fit["fail_eps_a"][part, i][off]
            rows.append({
                "test": t.name, "chain": c, "draws": draws, "not_ok_share": off.mean(),
                "statuses": " ".join(sorted({Status(int(s)).name.lower() for s in st[off]})),
                "eps_a_5": np.quantile(e, 0.05) if off.any() else np.nan,
                "eps_a_50": np.median(e) if off.any() else np.nan,
                "eps_a_95": np.quantile(e, 0.95) if off.any() else np.nan,
                "held_share": fit["ok"][part, i][off].mean() if off.any() else np.nan})
    table = pd.DataFrame(rows)
    shown = table[table.not_ok_share > 0]
    print(f"{job.name}: {chains} chains x {draws} draws (every {args.every}th)")
    print(shown.to_string(index=False, float_format=lambda x: f"{x:.3g}") if len(shown)
          else "every draw's curves end OK")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        table.to_csv(args.out, index=False)


if __name__ == "__main__":
    main()
