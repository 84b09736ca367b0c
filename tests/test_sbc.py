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
    assert 0.90 <= np.mean(sbc.covered(theta, draws, 0.94)) <= 0.97
    assert 0.44 <= np.mean(sbc.covered(theta, draws, 0.5)) <= 0.56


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
