"""How much of a `*_nD_stable` posterior's margin `m` its prior sets: the finished
run's draws reweighted (Pareto-smoothed importance sampling) to other priors on the same
support `m > 0`, everything else unchanged:

    .venv/bin/python scripts/kfs_margin_prior.py \
        data/jobs/kfs-joint-hardening_nD_stable/job.toml \
        runs/kfs-joint-hardening_nD_stable/posterior.nc \
        --reference data/jobs/kfs-joint-hardening_nD/job.toml

The run's prior is Normal in `log m` (`models.likelihood.critical_margin`). The others:
the same with twice the width, and the reference job's prior, Normal in `log xi`, as a
density in `log m` (Jacobian `d log xi / d log m = 2 m/(1+m)` at fixed `n_D`, `lambda`,
`kappa`),
cut to `m > 0`: `hardening_nD`'s prior without its yielding region. Each line gives the
margin's 5 / 50 / 95 % quantiles under that prior and the Pareto k of the weights; with
k > 0.7 the reweighting is not reliable (the other prior wants draws the run has few of),
and the line says so instead of being read as a result.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

K_RELIABLE = 0.7  # Pareto k above which importance sampling is not trusted (Vehtari et al.)


def reweighted_quantiles(x: np.ndarray, log_ratio: np.ndarray,
                         qs: tuple[float, ...]) -> tuple[list[float], float]:
    """Quantiles `qs` of draws `x` reweighted by the density ratio `exp(log_ratio)` (new
    prior over the run's), Pareto-smoothed, and the Pareto k of the weights."""
    from arviz_stats.base import array_stats

    # psislw smooths the weights exp(-ary) of leave-one-out: it is given -log ratio
    lw, k = array_stats.psislw(-np.asarray(log_ratio, float), axis=-1)
    lw = np.asarray(lw)
    order = np.argsort(x)
    w = np.exp(lw[order] - lw.max())
    cdf = np.cumsum(w) / w.sum()
    return [float(x[order][min(np.searchsorted(cdf, q), x.size - 1)]) for q in qs], float(k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("job")
    ap.add_argument("posterior")
    ap.add_argument("--reference", required=True,
                    help="a job of the same tests whose xi is sampled as log xi")
    args = ap.parse_args()

    import arviz as az

    from models.likelihood import critical_margin, margin_inputs
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job

    prob = build_problem(load_job(args.job))
    ref = build_problem(load_job(args.reference))
    post = az.from_netcdf(args.posterior).posterior
    base = prob.base

    def value(name: str) -> np.ndarray:
        if name in post:
            return np.asarray(post[name].values, float).ravel()
        return np.full(post.sizes["chain"] * post.sizes["draw"], float(base.value(name)))

    xi = value("xi")
    m = critical_margin(xi, *margin_inputs(value, lambda n: n in post or n in base.extra))
    if not (m > 0).all():
        raise SystemExit(f"{args.posterior}: {int((m <= 0).sum())} draws with m <= 0: "
                         "not a posterior sampled in the margin")
    run, old = prob.spec.priors["xi"], ref.spec.priors["xi"]

    def normal(x, prior, widen=1.0):
        s = prior.scale * widen
        return -0.5 * ((x - prior.loc) / s) ** 2 - np.log(s)

    log_run = normal(np.log(m), run)
    others = {f"Normal(log m; {run.loc:.3g}, {2 * run.scale:g}) (twice as wide)":
              normal(np.log(m), run, 2.0),
              f"Normal(log xi; {old.loc:.3g}, {old.scale:g}) on m > 0 (the reference's)":
              normal(np.log(xi), old) + np.log(2 * m / (1 + m))}
    qs = (0.05, 0.5, 0.95)
    print(f"{args.posterior}: {m.size} draws; m 5 / 50 / 95 % under")
    print(f"  the run's prior, Normal(log m; {run.loc:.3g}, {run.scale:g}): "
          + " / ".join(f"{v:.3g}" for v in np.quantile(m, qs)))
    for name, log_p in others.items():
        q, k = reweighted_quantiles(m, log_p - log_run, qs)
        note = "" if k <= K_RELIABLE else " (not reliable: k > 0.7)"
        print(f"  {name}: {' / '.join(f'{v:.3g}' for v in q)}; Pareto k {k:.2f}{note}")


if __name__ == "__main__":
    main()
