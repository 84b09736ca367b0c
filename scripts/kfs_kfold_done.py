"""K-fold by test for the folds of a `gsh literature --kfold` run that are already done.

    python scripts/kfs_kfold_done.py JOB RUN_DIR KFOLD_ROOT [--out CSV]

`gsh literature --kfold` writes a job's row only when every refit has finished; each refit
of a measured set takes 10-18 min on 2 cores. This prints, for every fitted test whose
fold (`KFOLD_ROOT/fold-<test>/posterior.nc`) exists, its whole-test PSIS estimate from the
job's run (`RUN_DIR`) beside its K-fold log predictive density (the same computation as
`literature.kfold_by_test`, which reuses those folds), and runs no refit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.calibration.job import load_job
from pipeline.studies.literature import JOBS_DIR, kfold_by_test, loo_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("job", help="bundled KFS job name, e.g. kfs-oedometer-hardening_nD")
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("kfold_root", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    job = load_job(JOBS_DIR / args.job / "job.toml", output=args.run_dir)
    loo, _ = loo_table(args.run_dir)
    k = np.asarray(loo.pareto_k).ravel()
    psis = np.asarray(loo.elpd_i, float).ravel()
    done = [t.name for t in job.tests if (args.kfold_root / f"fold-{t.name}" / "posterior.nc")
            .is_file()]
    kfold = kfold_by_test(job, done, args.kfold_root)
    rows = pd.DataFrame({"test": [t.name for t in job.tests], "pareto_k": k,
                         "elpd_psis": psis,
                         "elpd_kfold": [kfold.get(t.name, np.nan) for t in job.tests]})
    rows["kfold_minus_psis"] = rows.elpd_kfold - rows.elpd_psis
    print(f"{args.job}: Pareto k threshold {float(loo.good_k):.2f}; {len(done)} of "
          f"{int(np.sum(k > loo.good_k))} high-k tests refitted")
    print(rows.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    if args.out:
        rows.to_csv(args.out, index=False)


if __name__ == "__main__":
    main()
