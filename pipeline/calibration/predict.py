"""Posterior predictions per test, fitted and held out, and the metrics read from them.

For each test: the model curve of every posterior draw (no noise), its median and 94 %
band (what the model says), the 94 % predictive band (the model plus the inferred noise:
where a new measurement would fall), the RMSE of the median curve, that RMSE relative to
the test's peak measured stress, the share of data inside the predictive band, the
share of draws whose solve failed, and the test's log predictive density `lpd` (the log of
the posterior mean of the likelihood of the whole curve, every channel together; of a
held-out test, an honest out-of-sample score; a yielding curve held as in the
likelihood, `models.likelihood.held_curves`). A test that fails in every draw has no curve: its RMSE
is infinite and its coverage 0, so it counts as failed in every aggregate instead of
dropping out of it. One function serves `report.html` of `gsh infer` and the studies.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

BAND = (0.03, 0.97)  # the 94 % bands


def _summarise(row: dict, chans, data: dict, means: dict, sig: dict, good: np.ndarray,
               rng) -> dict:
    for c in chans:
        d = data[c]
        row[f"{c}_data"] = d
        if not good.any():
            row[f"{c}_rmse"], row[f"{c}_coverage"], row[f"{c}_rel_rmse"] = np.inf, 0.0, np.inf
            continue
        m = means[c][good]
        noisy = m + rng.normal(size=m.shape) * sig[c][good][:, None]
        row[f"{c}_median"] = np.median(m, axis=0)
        row[f"{c}_model_lo"], row[f"{c}_model_hi"] = np.quantile(m, BAND, axis=0)
        row[f"{c}_lo"], row[f"{c}_hi"] = np.quantile(noisy, BAND, axis=0)
        row[f"{c}_draws"] = m[: min(20, len(m))]
        row[f"{c}_coverage"] = float(np.mean((d >= row[f"{c}_lo"]) & (d <= row[f"{c}_hi"])))
        rmse = float(np.sqrt(np.mean((row[f"{c}_median"] - d) ** 2)))
        row[f"{c}_rmse"] = rmse
        row[f"{c}_rel_rmse"] = rmse / max(float(np.max(np.abs(d))), 1e-300)
    return row


def predictive(prob, posterior, tests, draws: int = 200, seed: int = 0,
               curves: dict | None = None) -> list[dict]:
    """Per test of `tests` (fitted or held out): the arrays and metrics described above.

    `posterior` is the ArviZ posterior (canonical names and noise scales, chain x draw);
    `draws` of it are simulated, one compiled vmapped call per test, except for the tests
    in `curves` (test name -> mean per channel and validity mask of every draw, flattened
    chain by chain: `report.build_datatree`'s), whose curves are taken from there.
    """
    from scipy.special import logsumexp

    from models.likelihood import CHANNELS, OBSERVED, held_curves, loglik_by_channel, noise_sd
    from pipeline.calibration.infer import scene_of_test, simulate_draws

    rng = np.random.default_rng(seed)
    total = posterior.sizes["chain"] * posterior.sizes["draw"]
    pick = rng.choice(total, size=min(draws, total), replace=False)

    def flat(name):
        return np.asarray(posterior[name].values).reshape(-1)[pick]

    vals = {n: flat(n) for n in prob.spec.free}
    out = []
    for t in tests:
        scene, _, r = scene_of_test(prob.job, t, prob.base, prob.spec)
        if curves is not None and t.name in curves:
            # a curve's points are all valid where it is usable, none where it is not
            values = {c: v[pick] for c, v in curves[t.name][0].items()}
            valid = curves[t.name][1][pick]
            good = valid.any(axis=1)
        else:
            res = simulate_draws(prob, scene, vals)
            ok, valid, values = held_curves(res, prob.spec.hold_from)
            good = np.asarray(ok)
        chans = OBSERVED[t.kind]
        eps_a = r.eps_a.to_numpy()
        row = {"test": t.name, "kind": t.kind, "p0_kpa": t.p0_kpa, "e0": t.e0,
               "direction": t.direction, "channels": chans, "eps_a": eps_a,
               "failed_share": float(1 - good.mean()),
               # an oedometer's void ratio is kinematic: e = (1+e0) exp(-eps_v), eps_v = eps_a
               "e_grid": (1 + t.e0) * np.exp(-eps_a) - 1,
               "e_data": r["e"].to_numpy() if "e" in r else None}
        data = {c: r[CHANNELS[c].column].to_numpy() for c in chans}
        means = {c: np.asarray(values[c]) for c in chans}
        columns = {CHANNELS[c].column: data[c] for c in chans}
        sigma = {CHANNELS[c].sigma: flat(CHANNELS[c].sigma) for c in chans}
        sig = noise_sd(prob.spec, t.kind, columns, sigma)
        ll = sum(np.sum(np.where(np.asarray(valid), v, 0.0), axis=1) for v in
                 loglik_by_channel(prob.spec, t.kind, columns, means, sigma).values())
        row["lpd"] = float(logsumexp(np.where(good, ll, -np.inf)) - np.log(len(good)))
        out.append(_summarise(row, chans, data, means, sig, good, rng))
    return out


def metrics_frame(preds: list[dict], fitted: set[str]) -> pd.DataFrame:
    """One row per test: role, failed share, RMSE and coverage per channel (`metrics.csv`).

    `stress_*` columns are those of the test's first channel (q; oedometer sigma_a')."""
    rows = []
    for p in preds:
        first = p["channels"][0]
        row = {"test": p["test"], "kind": p["kind"],
               "role": "fit" if p["test"] in fitted else "held out", "p0_kpa": p["p0_kpa"],
               "e0": p["e0"], "failed_share": p["failed_share"],
               "stress_channel": first, "stress_rmse_kpa": p.get(f"{first}_rmse", np.nan),
               "stress_coverage": p.get(f"{first}_coverage", np.nan),
               "stress_rel_rmse": p.get(f"{first}_rel_rmse", np.nan),
               "lpd": p.get("lpd", np.nan)}
        for c in ("q", "eps_v", "p", "sigma_a"):
            row[f"{c}_rmse"] = p.get(f"{c}_rmse", np.nan)
            row[f"{c}_coverage"] = p.get(f"{c}_coverage", np.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def aggregate(metrics: pd.DataFrame) -> dict:
    """Fitted and held-out summaries of `metrics_frame`: mean and median stress RMSE,
    median relative RMSE, mean coverage, tests failing in every draw. Failed tests are in
    every figure (RMSE inf, coverage 0)."""
    out = {}
    for role, tag in (("fit", "fit"), ("held out", "heldout")):
        m = metrics[metrics.role == role]
        n = len(m)
        out[f"stress_rmse_{tag}_kpa"] = float(m.stress_rmse_kpa.mean()) if n else np.nan
        out[f"stress_rmse_{tag}_median_kpa"] = float(m.stress_rmse_kpa.median()) if n else np.nan
        out[f"stress_rel_rmse_{tag}_median"] = float(m.stress_rel_rmse.median()) if n else np.nan
        out[f"stress_coverage_{tag}"] = float(m.stress_coverage.mean()) if n else np.nan
        out[f"tests_failed_{tag}"] = int((m.failed_share >= 1.0).sum()) if n else 0
        out[f"tests_{tag}"] = n
    held = metrics[metrics.role == "held out"]
    drained = held[held.kind == "drained_triaxial"]
    out["eps_v_coverage_heldout"] = float(drained.eps_v_coverage.mean()) if len(drained) \
        else np.nan
    out["heldout_failed_share"] = float(held.failed_share.mean()) if len(held) else np.nan
    # the held-out tests' summed log predictive density: out of sample, no PSIS involved
    out["lpd_heldout"] = float(held.lpd.sum()) if len(held) and "lpd" in held else np.nan
    return out


def point_curves(job, values: dict[str, float]):
    """For every test of `job` (fitted, then held out): `(test, role, scene, data, res)`,
    the curve of the one parameter set `values` (canonical names; the rest as the job
    fixes them) and the test's data resampled to the job's points."""
    import models
    from models import families
    from pipeline.calibration.infer import build_problem, scene_of_test

    prob = build_problem(job)
    params = families.make(job.model, {**prob.base.to_dict(), **values})
    for t in (*job.tests, *job.holdout):
        scene, _, data = scene_of_test(job, t, prob.base, prob.spec)
        yield t, "fit" if t in job.tests else "held out", scene, data, models.simulate(
            params, scene)
