"""`gsh bench sbc`: simulation-based calibration of the GSH likelihood and NUTS.

Each replication draws parameters and noise scales from the prior, simulates a noisy
drained triaxial curve with the package's own likelihood model (`gsh_model` with no
data), and samples the posterior with NUTS. If the inference is calibrated, the rank of
the truth among `L` (thinned) posterior draws is uniform on `0..L` and the central 50 %
and 94 % intervals cover the truth in 50 % and 94 % of the replications (Talts et al.
2018). Replications whose drawn truth does not simulate (status not ok) are counted and
skipped; none are dropped for any other reason.

The model is compiled once: NumPyro's `jit_model_args` makes the data an argument.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

FREE = ("B0", "lambda")
PRIOR_SCALE = 0.3  # in log coordinates: a factor 1.35
SIGMA_Q_KPA = 5.0  # half-normal prior scale of the q noise [kPa]
SIGMA_V = 1e-3  # half-normal prior scale of the eps_v noise


def problem(points: int = 21):
    """The SBC problem: one drained test (100 kPa, e0 0.8, to 10 %), free B0 and lambda."""
    import models
    from models.likelihood import ModelSpec, default_priors, stack_scenes

    scene = models.make_scene("drained_triaxial", 100.0, 0.8, eps_a_max=0.1, n=points)
    base = models.default_params()
    priors = default_priors(FREE, base.to_dict(), dict.fromkeys(FREE, PRIOR_SCALE))
    spec = ModelSpec(free=FREE, priors=priors, sigma_q_kpa=SIGMA_Q_KPA, sigma_v=SIGMA_V)
    return spec, base, stack_scenes([scene])


def ranks(truth: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """Rank of each truth among its posterior draws: `truth` (R,), `draws` (R, L) ->
    integers in `0..L` (ties, of probability zero for continuous draws, count half)."""
    below = np.sum(draws < truth[:, None], axis=1)
    ties = np.sum(draws == truth[:, None], axis=1)
    return below + ties // 2


def covered(truth: np.ndarray, draws: np.ndarray, level: float) -> np.ndarray:
    """Whether each truth lies in the central `level` interval of its `L` draws, judged
    by its rank (`covered_rank`)."""
    return covered_rank(ranks(truth, draws), draws.shape[1], level)


def covered_rank(r: np.ndarray, L: int, level: float) -> np.ndarray:
    """Whether ranks `r` in `0..L` lie in the central `level` interval: `k <= r <= L - k`,
    `k = round((1 - level)/2 (L + 1))`, which a calibrated posterior meets with probability
    `(L + 1 - 2k)/(L + 1)`, exactly `level` where `(1 - level)/2 (L + 1)` is whole (L = 99:
    94 % is ranks 3..96). The interval between the draws' empirical quantiles
    (`np.quantile`, used before) is narrower on average: at L = 99 it covers a calibrated
    truth with probability 0.921, not 0.94, which read as under-coverage."""
    k = round((1 - level) / 2 * (L + 1))
    r = np.asarray(r)
    return (r >= k) & (r <= L - k)


def uniformity_pvalue(r: np.ndarray, L: int, bins: int) -> float:
    """Chi-square test of uniform ranks on `0..L` in `bins` equal bins (needs L+1 % bins
    == 0)."""
    from scipy.stats import chi2

    counts = np.bincount(r * bins // (L + 1), minlength=bins)
    expected = len(r) / bins
    stat = float(np.sum((counts - expected) ** 2 / expected))
    return float(chi2.sf(stat, bins - 1))


def simulate_truths(reps: int, seed: int, points: int = 21) -> dict[str, np.ndarray]:
    """Prior draws of the latent sites and the noisy observations they generate."""
    import jax
    from numpyro.infer import Predictive

    from models.likelihood import gsh_model

    spec, base, groups = problem(points)
    pred = Predictive(gsh_model, num_samples=reps)(jax.random.PRNGKey(seed), spec, base,
                                                  groups, None)
    return {k: np.asarray(v) for k, v in pred.items()}


def _potential_of(spec, base, groups):
    """The problem's potential with the observations as an argument (one compilation
    for every replication)."""
    from models.likelihood import make_potential

    def potential(latent, data):
        return make_potential(spec, base, groups, data)(latent)

    return potential


def numpyro_start(keys: list[str], x: np.ndarray) -> dict:
    """A latent vector of the pipeline (`keys`: `z_<name>`, `log_sigma_<channel>`) as
    NumPyro's unconstrained sites (`init_params`): the noise scales' sites are
    `sigma_<channel>`, unconstrained by their log."""
    import jax.numpy as jnp

    return {k.removeprefix("log_"): jnp.asarray(v) for k, v in zip(keys, x, strict=True)}


NAMES = (*FREE, "sigma_q", "sigma_v")  # the quantities ranked, in `truths` names


def replication_data(truths: dict, i: int) -> list[dict]:
    """Replication `i`'s observations, as the potential and `gsh_model` take them."""
    import jax.numpy as jnp

    return [{"q_kpa": jnp.asarray(truths["q_0"][i]),
             "eps_v": jnp.asarray(truths["eps_v_0"][i])}]


def replication_truth(truths: dict, i: int) -> dict:
    """Replication `i`'s truth by latent name (`z_<free>`; the noise scales as drawn)."""
    return {**{f"z_{n}": float(truths[f"z_{n}"][i]) for n in FREE},
            **{n: float(truths[n][i]) for n in NAMES if n not in FREE}}


def replication_map(potential, spec, keys: list[str], data: list[dict], i: int):
    """Replication `i`'s MAP point as `gsh infer` finds it (64 prior starts screened,
    Adam and Newton from the best four); returns the `Objective` and the point."""
    from pipeline.calibration.infer import Objective, find_map, prior_draws

    obj = Objective(potential, keys, data)
    x, _, _ = find_map(obj, prior_draws(spec, keys, 64, 10_000 + i), 100)
    return obj, x


def run_sbc(reps: int, warmup: int, samples: int, thin: int, seed: int = 0,
            points: int = 21, log=print, on_replication=None, done: list[dict] = (),
            budget_s: float = math.inf, init: str = "median"):
    """The replications; returns (per-replication rows, summary rows, ranks by name).
    `on_replication(rows)` is called after each (e.g. to save what is done so far).
    `done`: rows of an earlier run with the same settings (its saved `sbc.csv`); their
    replications are kept, not run again, once their truths are checked to be these.
    No replication is started after `budget_s` seconds: the rows are then those done.
    `init`: where NUTS starts, the prior medians (`median`), or the MAP point found as
    `gsh infer` finds it (`map`: 64 prior starts screened, Adam and Newton from the best
    four, `infer.find_map`)."""
    import jax
    from numpyro.infer import MCMC, NUTS, init_to_median

    from models.likelihood import gsh_model, latent_names

    spec, base, groups = problem(points)
    truths = simulate_truths(reps, seed, points)
    keys = sorted(latent_names(spec, groups))
    potential = _potential_of(spec, base, groups)

    def model(data):
        gsh_model(spec, base, groups, data)

    mcmc = MCMC(NUTS(model, init_strategy=init_to_median, target_accept_prob=0.9),
                num_warmup=warmup, num_samples=samples, num_chains=1, thinning=thin,
                jit_model_args=True, progress_bar=False)
    L = samples // thin - 1  # L + 1 = samples/thin has divisors, for equal rank bins
    rows, skipped = [], 0
    earlier = {(int(r["rep"]), r["param"]): r for r in done}
    start = time.perf_counter()
    for i in range(reps):
        if int(truths["n_failed"][i]) > 0:
            skipped += 1
            continue
        if (i, NAMES[0]) in earlier:
            kept = [_recount(earlier[(i, n)]) for n in NAMES]
            if any(int(r["L"]) != L or r.get("init", "median") != init
                   or int(r.get("thin", 4)) != thin
                   or not np.isclose(float(r["truth"]), float(truths[n][i]), rtol=1e-9)
                   for r, n in zip(kept, NAMES, strict=True)):
                raise ValueError(f"replication {i} of the earlier run has other truths, "
                                 "another L, --thin or --init: not the same settings "
                                 "(seed, reps, draws, thin, init)")
            rows.extend(kept)
            continue
        if time.perf_counter() - start > budget_s:
            log(f"  stopped before replication {i + 1}: the budget of {budget_s:.0f} s is "
                "spent; the same command with the same --out continues", flush=True)
            break
        data = replication_data(truths, i)
        t0 = time.perf_counter()
        at = None
        if init == "map":  # the latent coordinates are NumPyro's unconstrained ones
            at = numpyro_start(keys, replication_map(potential, spec, keys, data, i)[1])
        mcmc.run(jax.random.PRNGKey(10_000 + i), data, init_params=at)
        post = jax.block_until_ready(mcmc.get_samples())  # dispatch is asynchronous
        wall = time.perf_counter() - t0
        div = int(np.sum(np.asarray(mcmc.get_extra_fields()["diverging"])))
        for n in NAMES:
            d = np.asarray(post[n])[None, :L]
            t = np.array([float(truths[n][i])])
            rows.append(_recount({"rep": i, "param": n, "truth": float(t[0]),
                                  "rank": int(ranks(t, d)[0]), "L": L, "init": init,
                                  "thin": thin, "divergences": div, "time_s": wall}))
        log(f"  replication {i + 1}/{reps}: {wall:5.1f} s, {div} divergences, ranks "
            + ", ".join(f"{r['param']} {r['rank']}" for r in rows[-len(NAMES):]), flush=True)
        if on_replication is not None:
            on_replication(rows)
    summary, rank_arrays = summarize(rows, skipped)
    return rows, summary, rank_arrays


def exact_quantiles(spec, base, groups, data: list[dict], truth: dict, x_map: np.ndarray,
                    cov: np.ndarray, keys: list[str], n_grid: int = 61, width: float = 8.0,
                    batch=None) -> dict:
    """The posterior distribution function at `truth` of each of the SBC problem's
    parameters, by quadrature, not by sampling: the two free parameters' sampling
    coordinates on an `n_grid` x `n_grid` grid of +-`width` Laplace standard deviations
    (`cov`, in the latent `keys`) around `x_map`, each channel's noise scale marginalised
    on a log grid (3000 points, its half-normal prior), prior and likelihood those of
    `gsh_model` with Gaussian noise of absolute scale. Also `edge_mass`: the posterior
    mass on the grid's border (large: the grid is too narrow). `batch`: the compiled
    curves of a vector of grid points (`exact_batch`)."""
    from scipy.special import logsumexp

    from models.likelihood import CHANNELS, OBSERVED, noise_prior

    a, b = (f"z_{n}" for n in spec.free)
    axes = []
    for k in (a, b):
        j = keys.index(k)
        s = math.sqrt(max(float(cov[j, j]), 1e-24))
        axes.append(np.linspace(x_map[j] - width * s, x_map[j] + width * s, n_grid))
    ga, gb = np.meshgrid(*axes, indexing="ij")
    pred, valid = (batch or exact_batch(spec, base, groups))(ga.ravel(), gb.ravel())
    valid = np.asarray(valid)[:, 0]
    log_w = np.where(valid.all(axis=1), 0.0, -np.inf)  # a failed curve: -inf, as gsh_model
    for k, g in ((a, ga), (b, gb)):
        n = k[2:]
        log_w = log_w - 0.5 * ((g.ravel() - spec.priors[n].loc) / spec.priors[n].scale) ** 2
    kind = groups[0][0].kind
    per_noise = {}  # log p(channel | theta, sigma) on the sigma grid, per grid point
    for c in OBSERVED[kind]:
        ch = CHANNELS[c]
        obs = np.asarray(data[0][ch.column])[0]
        rss = np.sum((obs - np.asarray(pred[c])[:, 0]) ** 2, axis=1)
        s0 = noise_prior(spec, ch.sigma)
        sig = np.geomspace(s0 * 1e-4, s0 * 12.0, 3000)
        n_pts = obs.size
        # Gaussian likelihood, half-normal prior, and the log grid's d sigma = sigma d log
        # sigma (the grid is even in log sigma)
        per_noise[ch.sigma] = (sig, -n_pts * np.log(sig)[None] - rss[:, None] / (
            2 * sig[None] ** 2) - sig[None] ** 2 / (2 * s0 ** 2) + np.log(sig)[None])
    marg = {s: logsumexp(logl, axis=1) for s, (_, logl) in per_noise.items()}
    log_theta = log_w + sum(marg.values())
    w = np.exp(log_theta - np.max(log_theta)).reshape(n_grid, n_grid)

    def cdf_at(x: np.ndarray, log_dens: np.ndarray, t: float) -> float:
        d = np.exp(log_dens - np.max(log_dens))
        # midpoint rule: at node k, the cells below it and half of its own (a plain
        # cumulative sum counts the whole cell: half a cell's mass too much, 0.04 here)
        return float(np.interp(t, x, (np.cumsum(d) - d / 2) / np.sum(d)))

    out = {spec.free[0]: cdf_at(axes[0], np.log(w.sum(axis=1) + 1e-300), truth[a]),
           spec.free[1]: cdf_at(axes[1], np.log(w.sum(axis=0) + 1e-300), truth[b])}
    for s, (sig, logl) in per_noise.items():
        rest = log_theta - marg[s]  # prior and the other channels, per grid point
        out[s] = cdf_at(sig, logsumexp(logl + rest[:, None], axis=0), truth[s])
    border = w[[0, -1], :].sum() + w[1:-1, [0, -1]].sum()
    out["edge_mass"] = float(border / w.sum())
    return out


def exact_batch(spec, base, groups):
    """The compiled curves (`likelihood.curves`) of a vector of the two free parameters'
    sampling coordinates."""
    import jax

    from models.likelihood import curves

    a, b = (f"z_{n}" for n in spec.free)
    return jax.jit(jax.vmap(lambda x, y: curves(spec, base, groups, {a: x, b: y})[0]))


def run_exact(reps: int, seed: int = 0, points: int = 21, log=print, L: int = 99):
    """The SBC with each posterior computed by quadrature (`exact_quantiles`) instead of
    NUTS: a check of the likelihood's calibration that no sampler enters, and, beside a
    NUTS run of the same seed, of NUTS. Rows as `run_sbc`'s (`init` "exact"; the rank is
    the distribution function at the truth times `L + 1`, floored)."""
    from models.likelihood import latent_names

    spec, base, groups = problem(points)
    truths = simulate_truths(reps, seed, points)
    keys = sorted(latent_names(spec, groups))
    potential = _potential_of(spec, base, groups)
    batch = exact_batch(spec, base, groups)
    rows, skipped = [], 0
    for i in range(reps):
        if int(truths["n_failed"][i]) > 0:
            skipped += 1
            continue
        t0 = time.perf_counter()
        data = replication_data(truths, i)
        obj, x = replication_map(potential, spec, keys, data, i)
        u = exact_quantiles(spec, base, groups, data, replication_truth(truths, i), x,
                            np.linalg.inv(obj.hessian(x)), keys, batch=batch)
        wall = time.perf_counter() - t0
        for n in NAMES:
            rows.append(_recount({"rep": i, "param": n, "truth": float(truths[n][i]),
                                  "rank": min(int(u[n] * (L + 1)), L), "L": L,
                                  "init": "exact", "quantile": u[n], "divergences": 0,
                                  "edge_mass": u["edge_mass"], "time_s": wall}))
        log(f"  replication {i + 1}/{reps}: {wall:4.1f} s, posterior quantile of the truth "
            + ", ".join(f"{n} {u[n]:.3f}" for n in NAMES)
            + (f"; {u['edge_mass']:.1e} of the mass on the grid's border (the Laplace "
               "width is too narrow: these quantiles are approximate)"
               if u["edge_mass"] > 1e-3 else ""), flush=True)
    summary, rank_arrays = summarize(rows, skipped)
    return rows, summary, rank_arrays


def _recount(row: dict) -> dict:
    """A row with `in50`, `in94` from its rank (`covered_rank`; rows of runs before it
    held the empirical-quantile interval's)."""
    r, L = int(row["rank"]), int(row["L"])
    return {**row, "in50": bool(covered_rank(r, L, 0.5)),
            "in94": bool(covered_rank(r, L, 0.94))}


def summarize(rows: list[dict], skipped: int = 0) -> tuple[list[dict], dict]:
    """Coverage and rank uniformity per parameter from the per-replication rows (also
    usable on a saved `sbc.csv` of an unfinished run)."""
    summary, rank_arrays = [], {}
    for n in dict.fromkeys(r["param"] for r in rows):
        mine = [r for r in rows if r["param"] == n]
        L = int(mine[0]["L"])
        r = np.array([int(x["rank"]) for x in mine])
        rank_arrays[n] = r
        bins = _bins(L, len(r))
        summary.append({
            "param": n, "replications": len(r), "skipped_failed_truth": skipped, "L": L,
            "coverage50": float(np.mean(covered_rank(r, L, 0.5))),
            "coverage94": float(np.mean(covered_rank(r, L, 0.94))),
            "rank_bins": bins,
            "uniformity_p": uniformity_pvalue(r, L, bins) if bins > 1 else math.nan,
        })
    return summary, rank_arrays


def _bins(L: int, reps: int) -> int:
    """The most bins (dividing L+1, at most reps/5 so that each expects 5 counts)."""
    best = 1
    for b in range(1, L + 2):
        if (L + 1) % b == 0 and b <= reps / 5:
            best = b
    return best


def plot_ranks(rank_arrays: dict, L: int, path: Path) -> None:
    """Rank histograms with the 99 % band of a uniform histogram (binomial)."""
    from scipy.stats import binom

    from pipeline.plots import _pyplot, _save

    plt = _pyplot()
    n = len(rank_arrays)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3), constrained_layout=True,
                             squeeze=False)
    for ax, (name, r) in zip(axes[0], rank_arrays.items(), strict=True):
        bins = max(_bins(L, len(r)), 1)
        counts = np.bincount(r * bins // (L + 1), minlength=bins)
        lo, hi = binom.ppf([0.005, 0.995], len(r), 1 / bins)
        ax.axhspan(lo, hi, color="grey", alpha=0.25, label="99 % band (uniform)")
        ax.bar(np.arange(bins), counts, width=0.9)
        ax.set(title=name, xlabel=f"rank bin (L = {L})", ylabel="replications")
    axes[0][0].legend(fontsize=7)
    _save(fig, path)


def run(args) -> int:
    import pandas as pd

    quick = args.quick
    reps = args.reps or (6 if quick else 50)
    out = Path(args.out) if args.out else None
    if args.exact:
        return _run_exact(args, reps, out)
    warmup, samples, thin = (150, 150, 3) if quick else (300, 400, 4)
    thin = args.thin or thin
    samples = args.draws or samples
    if samples % thin:
        from pipeline.io import UserError

        raise UserError(f"--draws {samples} is not a multiple of --thin {thin}")
    print(f"gsh bench sbc: {reps} replications, drained triaxial, free {', '.join(FREE)} "
          f"(+ noise scales), NUTS {warmup} + {samples} draws thinned by {thin}, from the "
          + ("prior medians" if args.init == "median" else "MAP (as gsh infer)"))
    done = []
    if out is not None and (out / "sbc.csv").is_file():  # an earlier run: resumed
        done = pd.read_csv(out / "sbc.csv").to_dict("records")
        print(f"  resuming: {len({r['rep'] for r in done})} replications in {out}/sbc.csv "
              "are kept")

    def save(rows):  # after every replication: a long run that stops keeps its ranks
        _save_rows(out, rows)

    t0 = time.perf_counter()
    try:
        rows, summary, rank_arrays = run_sbc(
            reps, warmup, samples, thin, seed=args.seed, on_replication=save, done=done,
            budget_s=60.0 * args.budget_min if args.budget_min is not None else math.inf,
            init=args.init)
    except ValueError as exc:
        from pipeline.io import UserError

        raise UserError(f"{out}/sbc.csv: {exc}; use another --out") from None
    _report(out, rows, summary, rank_arrays, samples // thin - 1, time.perf_counter() - t0)
    return 0


def _run_exact(args, reps: int, out: Path | None) -> int:
    print(f"gsh bench sbc --exact: {reps} replications, drained triaxial, free "
          f"{', '.join(FREE)} (+ noise scales), each posterior by quadrature (no NUTS)")
    t0 = time.perf_counter()
    rows, summary, rank_arrays = run_exact(reps, seed=args.seed)
    _report(out, rows, summary, rank_arrays, int(rows[0]["L"]) if rows else 99,
            time.perf_counter() - t0)
    if rows:
        print(f"  largest posterior mass on a grid's border: "
              f"{max(r['edge_mass'] for r in rows):.1e}")
    return 0


def _save_rows(out: Path | None, rows: list[dict]) -> None:
    import pandas as pd

    from pipeline.io import atomic_write

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        df = pd.DataFrame(rows)
        atomic_write(out / "sbc.csv", lambda tmp: df.to_csv(tmp, index=False))


def _report(out: Path | None, rows: list[dict], summary: list[dict], rank_arrays: dict,
            L: int, seconds: float) -> None:
    """Print the coverage and uniformity lines; write `sbc.csv`, `sbc_summary.csv` and
    `sbc_ranks.png` to `out`."""
    import pandas as pd

    from pipeline.io import atomic_write

    s = pd.DataFrame(summary)
    print(f"  done in {seconds:.0f} s")
    for _, r in s.iterrows():
        print(f"  {r.param:8s} coverage 50 % {r.coverage50:.2f}, 94 % {r.coverage94:.2f} "
              f"({r.replications} replications); rank uniformity p = {r.uniformity_p:.3g} "
              f"({r.rank_bins} bins)")
    if out is not None:
        _save_rows(out, rows)
        atomic_write(out / "sbc_summary.csv", lambda tmp: s.to_csv(tmp, index=False))
        plot_ranks(rank_arrays, L, out / "sbc_ranks.png")
        print(f"  wrote sbc.csv, sbc_summary.csv, sbc_ranks.png to {out}/")
