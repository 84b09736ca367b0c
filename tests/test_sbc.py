"""Simulation-based calibration: the rank statistics against an exact posterior (where
uniformity is known to hold, and known to fail when the posterior is shifted), and a
few replications of the GSH problem (what four replications can support)."""

import numpy as np
import pytest

from pipeline.studies import sbc


def _normal_sbc(shift: float, reps: int = 400, L: int = 99, seed: int = 1):
    """theta ~ N(0,1), y ~ N(theta, 1): posterior N(y/2, 1/2), drawn exactly (+ shift)."""
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=reps)
    y = theta + rng.normal(size=reps)
    draws = y[:, None] / 2 + shift + np.sqrt(0.5) * rng.normal(size=(reps, L))
    return theta, draws


def test_rank_statistics_on_an_exact_posterior():
    theta, draws = _normal_sbc(0.0)
    r = sbc.ranks(theta, draws)
    assert r.min() >= 0 and r.max() <= 99
    assert sbc.uniformity_pvalue(r, 99, 10) > 1e-3
    assert 0.91 <= np.mean(sbc.covered(theta, draws, 0.94)) <= 0.97
    assert 0.44 <= np.mean(sbc.covered(theta, draws, 0.5)) <= 0.56


def test_coverage_by_rank_is_exact_where_the_quantile_interval_is_not():
    """20000 replications of an exact posterior: the rank-based 94 % coverage is 0.94
    (binomial sd 0.0017); the interval between the 99 draws' empirical 3 % and 97 %
    quantiles covers 0.921 in expectation (order statistics 3.94 and 96.06 of 100)."""
    theta, draws = _normal_sbc(0.0, reps=20000)
    assert abs(np.mean(sbc.covered(theta, draws, 0.94)) - 0.94) < 0.006
    assert abs(np.mean(sbc.covered(theta, draws, 0.5)) - 0.5) < 0.012
    lo, hi = np.quantile(draws, [0.03, 0.97], axis=1)
    assert abs(np.mean((theta >= lo) & (theta <= hi)) - 0.921) < 0.006


def test_rank_statistics_detect_a_biased_posterior():
    theta, draws = _normal_sbc(0.7)  # one posterior sd
    assert sbc.uniformity_pvalue(sbc.ranks(theta, draws), 99, 10) < 1e-6
    assert np.mean(sbc.covered(theta, draws, 0.5)) < 0.4


def test_bins_divide_the_ranks():
    assert sbc._bins(99, 50) == 10
    assert sbc._bins(99, 100) == 20
    assert sbc._bins(49, 4) == 1


@pytest.mark.slow
def test_small_gsh_sbc():
    rows, summary, ranks = sbc.run_sbc(reps=4, warmup=100, samples=100, thin=2, seed=3,
                                       points=11, log=lambda *a, **k: None)
    L = 100 // 2 - 1
    assert {s["param"] for s in summary} == {"B0", "lambda", "sigma_q", "sigma_v"}
    for s in summary:
        assert s["replications"] + s["skipped_failed_truth"] == 4
        # 94 % intervals: fewer than 2 of 4 covered has probability < 1e-3 if calibrated
        assert s["coverage94"] * s["replications"] >= 2
    for r in ranks.values():
        assert np.all((r >= 0) & (r <= L))
    assert len(rows) == 4 * summary[0]["replications"]
    assert all(row["L"] == L and 0 <= row["rank"] <= L for row in rows)

    # resumed with every replication done: nothing is sampled again, the same ranks come
    # back; a budget of 0 starts none; rows of other truths are refused
    quiet = {"points": 11, "log": lambda *a, **k: None}
    again, _, _ = sbc.run_sbc(reps=4, warmup=100, samples=100, thin=2, seed=3, done=rows,
                              budget_s=0.0, **quiet)
    assert again == rows
    part, summary_part, _ = sbc.run_sbc(reps=4, warmup=100, samples=100, thin=2, seed=3,
                                        done=rows[:4], budget_s=0.0, **quiet)
    assert part == rows[:4] and summary_part[0]["replications"] == 1
    other = [{**r, "truth": 1.1 * r["truth"]} for r in rows]  # e.g. another seed's
    with pytest.raises(ValueError, match="other truths"):
        sbc.run_sbc(reps=4, warmup=100, samples=100, thin=2, seed=3, done=other,
                    budget_s=0.0, **quiet)


def test_map_start_is_numpyros_unconstrained_point():
    """The pipeline's potential at a latent vector equals NumPyro's own potential energy
    at the start handed to it (`numpyro_start`): names, the log of the noise scales and
    its Jacobian agree, so `--init map` starts NUTS where the MAP search ended."""
    from numpyro.infer.util import potential_energy

    from models.likelihood import gsh_model, latent_names
    from pipeline.calibration.infer import prior_draws

    spec, base, groups = sbc.problem(11)
    truths = sbc.simulate_truths(1, 0, 11)
    data = [{"q_kpa": truths["q_0"][0], "eps_v": truths["eps_v_0"][0]}]
    keys = sorted(latent_names(spec, groups))
    for x in prior_draws(spec, keys, 3, 5):
        ours = float(sbc._potential_of(spec, base, groups)(dict(zip(keys, x, strict=True)),
                                                            data))
        theirs = float(potential_energy(lambda d: gsh_model(spec, base, groups, d), (data,),
                                        {}, sbc.numpyro_start(keys, x)))
        assert np.isfinite(ours)
        np.testing.assert_allclose(ours, theirs, rtol=1e-9)


def test_exact_quantiles_where_the_curves_carry_no_parameter():
    """Curves that do not depend on the parameters: each parameter's posterior is its
    prior (a normal distribution function at the truth), and the noise scale's is the
    half-normal prior times the Gaussian likelihood of the observations about 0, here
    integrated by `scipy.integrate.quad`, not on a grid."""
    from scipy.integrate import quad
    from scipy.stats import norm

    from models.likelihood import latent_names

    spec, base, groups = sbc.problem(11)
    keys = sorted(latent_names(spec, groups))
    rng = np.random.default_rng(4)
    obs_q, obs_v = rng.normal(0, 3.0, 11), rng.normal(0, 2e-3, 11)
    data = [{"q_kpa": obs_q[None], "eps_v": obs_v[None]}]
    x_map = np.zeros(len(keys))
    cov = np.eye(len(keys))
    for n in spec.free:
        j = keys.index(f"z_{n}")
        x_map[j], cov[j, j] = spec.priors[n].loc, spec.priors[n].scale ** 2

    def flat(x, y):  # (grid points, 1 test, 11 points), all valid
        zeros = np.zeros((len(x), 1, 11))
        return {"q": zeros, "eps_v": zeros}, np.ones((len(x), 1, 11), bool)

    a, b = spec.free
    truth = {f"z_{a}": spec.priors[a].loc + 0.7 * spec.priors[a].scale,
             f"z_{b}": spec.priors[b].loc - 1.3 * spec.priors[b].scale,
             "sigma_q": 2.5, "sigma_v": 3e-3}
    u = sbc.exact_quantiles(spec, base, groups, data, truth, x_map, cov, keys, batch=flat)
    # a 61-point grid over +-8 sd (cells of 0.27 sd), midpoint rule: ~1e-3 in the cdf
    assert u[a] == pytest.approx(norm.cdf(0.7), abs=0.01)
    assert u[b] == pytest.approx(norm.cdf(-1.3), abs=0.01)

    def noise_cdf(obs, s0, t):
        dens = lambda s: s ** -obs.size * np.exp(-np.sum(obs ** 2) / (2 * s * s)  # noqa: E731
                                                 - s * s / (2 * s0 * s0))
        top = 40 * s0
        return quad(dens, 1e-9 * s0, t, limit=200)[0] / quad(dens, 1e-9 * s0, top,
                                                              limit=200)[0]

    assert u["sigma_q"] == pytest.approx(noise_cdf(obs_q, sbc.SIGMA_Q_KPA, 2.5), abs=2e-3)
    assert u["sigma_v"] == pytest.approx(noise_cdf(obs_v, sbc.SIGMA_V, 3e-3), abs=2e-3)
    assert u["edge_mass"] < 1e-10


@pytest.mark.slow
def test_exact_quantiles_agree_with_nuts():
    """One replication of the SBC problem: NUTS's posterior (2000 draws from the MAP)
    puts the truth at the quantiles the quadrature gives, within their Monte Carlo
    error."""
    import jax
    from numpyro.infer import MCMC, NUTS, init_to_median

    from models.likelihood import gsh_model, latent_names

    spec, base, groups = sbc.problem(21)
    truths = sbc.simulate_truths(100, 0, 21)
    i = 62  # a truth in the tail of its posterior's sigma_q (0.96): a sharp comparison
    keys = sorted(latent_names(spec, groups))
    data = sbc.replication_data(truths, i)
    obj, x = sbc.replication_map(sbc._potential_of(spec, base, groups), spec, keys, data, i)
    truth = sbc.replication_truth(truths, i)
    u = sbc.exact_quantiles(spec, base, groups, data, truth, x,
                            np.linalg.inv(obj.hessian(x)), keys)
    mcmc = MCMC(NUTS(lambda d: gsh_model(spec, base, groups, d), target_accept_prob=0.9,
                     init_strategy=init_to_median),
                num_warmup=300, num_samples=2000, progress_bar=False, jit_model_args=True)
    mcmc.run(jax.random.PRNGKey(10_000 + i), data, init_params=sbc.numpyro_start(keys, x))
    post = mcmc.get_samples()
    for n in sbc.NAMES:
        draws = np.asarray(post[f"z_{n}"] if n in sbc.FREE else post[n])
        # ESS of several hundred: the quantile's Monte Carlo sd is below 0.02
        assert np.mean(draws < truth[f"z_{n}" if n in sbc.FREE else n]) == pytest.approx(
            u[n], abs=0.05), n
