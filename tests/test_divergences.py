"""Divergences located by test: leapfrog replays against closed forms, the blame on
potentials whose parts are known, and the per-test fit against the likelihood."""

import shutil

import numpy as np
import pytest
from scipy import stats

from models.status import Status
from pipeline.calibration.divergences import MAX_DELTA_ENERGY, locate, replay

STIFF = 1e4  # curvature of the stiff direction: leapfrog is stable for step < 2/sqrt(STIFF)


def quadratic(w):
    return 0.5 * (STIFF * w[0] ** 2 + w[1] ** 2), np.array([STIFF * w[0], w[1]])


@pytest.mark.parametrize("h, diverges", [(1.9, False), (2.1, True)])
def test_a_replay_diverges_exactly_beyond_leapfrogs_stability_limit(h, diverges):
    """For a harmonic potential of curvature k, leapfrog's amplitude stays bounded for
    step * sqrt(k) < 2 and grows geometrically beyond (eigenvalues of its one-step map)."""
    rng = np.random.default_rng(0)
    end, steps, dh = replay(quadratic, np.array([0.01, 0.5]), h / np.sqrt(STIFF), np.eye(2),
                            rng, max_steps=256)
    if diverges:
        # growth factor |lambda| = 1.88 per step at h = 2.1: 1000 is passed within 30 steps
        assert end is not None and dh > MAX_DELTA_ENERGY and steps < 30
    else:
        assert end is None and steps == 256 and abs(dh) < MAX_DELTA_ENERGY / 10


def test_a_replay_stops_where_the_potential_becomes_infinite():
    def walled(w):
        if w[0] >= 1.0:
            return np.inf, np.zeros(2)
        return 0.5 * w @ w, w.copy()

    end, steps, dh = replay(walled, np.array([0.99, 0.0]), 0.3, np.eye(2),
                            np.random.default_rng(3), max_steps=100)
    assert end is not None and end[0] >= 1.0 and dh == np.inf and steps < 100


def two_tests(wall: float, held: float = np.inf):
    """Potential and fit of two 'tests': A stiff along w0 (its curve held as plastic from
    a yield beyond |w0| = `held`), B soft along w1 and failing (a yield) beyond w1 =
    `wall`; no prior."""

    def parts(rows):
        rows = np.atleast_2d(rows)
        ll = np.stack([-0.5 * STIFF * rows[:, 0] ** 2, -0.5 * rows[:, 1] ** 2], axis=1)
        ok = np.stack([np.ones(len(rows), bool), rows[:, 1] < wall], axis=1)
        status = np.where(ok, Status.OK, Status.YIELD)
        status[:, 0] = np.where(np.abs(rows[:, 0]) > held, Status.YIELD, Status.OK)
        return {"loglik": np.where(ok, ll, -np.inf), "ok": ok, "status": status,
                "fail_eps_a": np.where(ok, 0.2, 0.05)}

    def potential(w):
        ll = parts(w)["loglik"][0]
        return -ll.sum(), np.array([STIFF * w[0], w[1]])

    return potential, parts


def draws_near(w0, n=20):
    w = np.tile(np.asarray(w0, float), (2, n, 1))
    div = np.zeros((2, n), bool)
    div[0, 3] = div[1, 7] = True
    return w, div, np.full((2, n), 10)


def test_divergences_are_blamed_on_the_stiff_test_or_the_wall():
    # step beyond the stability limit of A's curvature, no wall within reach: A
    potential, fit = two_tests(wall=50.0)
    w, div, steps = draws_near([0.01, 0.0])
    out = locate(potential, fit, ["A", "B"], w, div, steps, np.full(2, 2.1 / np.sqrt(STIFF)),
                 np.stack([np.eye(2)] * 2), budget=400)
    assert out["divergent_draws"] == 2 and out["draws_replayed"] == 2
    assert out["diverged"] > 0 and {r["test"] for r in out["at"]} == {"A"}
    assert all(r["how"] == "falls" and r["fall"] > MAX_DELTA_ENERGY / 2 for r in out["at"])
    assert "the log-likelihood of test A falls most" in out["line"]
    assert "held" not in out["line"] and not any("held" in r for r in out["at"])
    # the same where A's curve is held from a yield away from the draws: said so
    held_potential, held_fit = two_tests(wall=50.0, held=0.05)
    out = locate(held_potential, held_fit, ["A", "B"], w, div, steps,
                 np.full(2, 2.1 / np.sqrt(STIFF)), np.stack([np.eye(2)] * 2), budget=400)
    held = [r for r in out["at"] if "held" in r]
    assert held and all(r["held"] == "yield" and r["eps_a"] == 0.2 for r in held)
    assert f"its curve held as plastic from yield at eps_a 0.2 in {len(held)} of them" in (
        out["line"])
    # along A's stiff coordinate, here named in a coordinate system of its own
    out = locate(potential, fit, ["A", "B"], w, div, steps, np.full(2, 2.1 / np.sqrt(STIFF)),
                 np.stack([np.eye(2)] * 2), budget=400,
                 coordinates=(["b", "a"], lambda rows: rows[:, ::-1] * 3.0))
    first, name = out["direction"].split()[:2]
    assert name == "a" and float(first) > 0.95 and out["line"].endswith(
        f"they ran along ({out['direction']})")
    # a stable step, draws next to B's wall: B fails there, named with its status
    potential, fit = two_tests(wall=1.0)
    w, div, steps = draws_near([0.0, 0.95])
    out = locate(potential, fit, ["A", "B"], w, div, steps, np.full(2, 0.01),
                 np.stack([np.eye(2)] * 2), budget=400)
    assert out["diverged"] > 0 and {(r["test"], r["how"]) for r in out["at"]} == {("B", "fails")}
    assert "where test B fails (yield at eps_a 0.05)" in out["line"]
    assert out["gradients"] <= 400 and out["replays"] <= 8  # 2 draws, 4 replays each


def test_divergences_no_replay_reproduces_are_said_to_be_rare():
    potential, fit = two_tests(wall=50.0)
    w, div, steps = draws_near([0.0, 0.0])
    out = locate(potential, fit, ["A", "B"], w, div, steps, np.full(2, 0.5 / np.sqrt(STIFF)),
                 np.stack([np.eye(2)] * 2), budget=100)
    assert out["diverged"] == 0 and out["at"] == [] and "rare momenta" in out["line"]
    assert locate(potential, fit, ["A", "B"], w, np.zeros_like(div), steps, np.ones(2),
                  np.stack([np.eye(2)] * 2), budget=100) is None


def test_the_fit_by_test_and_the_prior_add_up_to_the_potential(tmp_path):
    """`fit_by_test` on a real job against the compiled potential: the prior written out
    here (Normal in each coordinate, half-normal noise scales with their log Jacobian)
    plus the tests' log-likelihoods is minus the potential; a rejected yield is a failed,
    infinite test."""
    from models.likelihood import noise_prior
    from pipeline.calibration.infer import build_problem, fit_by_test, latent_keys, objective
    from pipeline.calibration.job import load_job
    from tests.test_infer import BUNDLED, JOB

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out").replace(
        'points = 11', 'points = 11\nyield_edge = "reject"'))
    prob = build_problem(load_job(tmp_path / "job.toml"))
    keys = latent_keys(prob)
    good = {"z_lambda": np.log(95.0), "z_lambda1": np.log(11.0 / 95.0),
            "log_sigma_q": np.log(3.0), "log_sigma_v": np.log(5e-4)}
    bad = {**good, "z_lambda": np.log(1e-3)}  # yields: rejected by this job
    rows = np.array([[p[k] for k in keys] for p in (good, bad)])
    fit = fit_by_test(prob, rows)
    _, obj = objective(prob)
    prior = 0.0
    for k in keys:
        if k.startswith("z_"):
            pr = prob.spec.priors[k[2:]]
            prior += stats.norm(pr.loc, pr.scale).logpdf(good[k])
        else:
            prior += stats.halfnorm(scale=noise_prior(prob.spec, k[4:])).logpdf(
                np.exp(good[k])) + good[k]
    assert fit["ok"][0, 0] and np.isfinite(fit["loglik"][0, 0])
    assert -obj(rows[0])[0] == pytest.approx(fit["loglik"][0, 0] + prior, rel=1e-9)
    assert not fit["ok"][1, 0] and fit["loglik"][1, 0] == -np.inf
    assert fit["status"][1, 0] == Status.YIELD and 0 < abs(fit["fail_eps_a"][1, 0]) < 0.2
    assert obj(rows[1])[0] == np.inf


@pytest.mark.slow
def test_a_run_with_divergent_transitions_says_where_they_are(tmp_path):
    """Through `run_job`: transitions flagged divergent (here by hand, on draws of a
    posterior that has none) are replayed after the draws and the outcome reaches
    `diagnostics.json`, its warnings and the report; these replays find no divergence."""
    import json

    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import load_job
    from pipeline.calibration.nuts import Sampler
    from tests.test_infer import BUNDLED, JOB

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out").replace(
        "samples = 1000", "samples = 100\ndivergence_replays = 200").replace(
        "warmup = 300", "warmup = 100"))
    real_run = Sampler.run

    def run(self, state, args, n):
        state, d = real_run(self, state, args, n)
        if int(np.ravel(state.i)[0]) > self.warmup:  # draws: the third of each chain's
            flags = np.array(d.diverging)
            flags[:, 2] = True
            d = d._replace(diverging=flags)
        return state, d

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Sampler, "run", run)
        out = run_job(load_job(tmp_path / "job.toml"), progress=False)
    diag = json.loads((out / "diagnostics.json").read_text())
    loc = diag["divergences_located"]
    assert diag["divergences"] == 2 and "2 divergent transitions" in diag["failed"]
    assert loc["divergent_draws"] == 2 and loc["draws_replayed"] == 2
    assert 0 < loc["gradients"] <= 200 and loc["replays"] <= 8
    assert loc["diverged"] == 0 and "rare momenta" in loc["line"]
    assert f"where the divergences are: {loc['line']}" in diag["warnings"]
    assert "where the divergences are" in (out / "report.html").read_text()


@pytest.mark.slow
def test_a_stuck_warmup_with_no_test_failing_near_it_is_replayed_from_the_chains(tmp_path):
    """The stuck-warmup stop (forced here: the tiny job's warmup is healthy) where no test
    fails near the chains: its one line adds what replays from the chains' positions find,
    and no output is left behind."""
    import pipeline.calibration.infer as infer
    from pipeline.calibration.job import load_job
    from pipeline.io import UserError
    from tests.test_infer import BUNDLED, JOB

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out").replace(
        "warmup = 300", "warmup = 100\ndivergence_replays = 100"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(infer, "stuck_warmup", lambda div, threshold: "forced")
        with pytest.raises(UserError) as err:
            infer.run_job(load_job(tmp_path / "job.toml"), progress=False)
    msg = str(err.value)
    assert "NUTS is stuck, no posterior returned: forced; no test fails near the chains" in msg
    assert "; replayed from the chains: " in msg
    assert "leapfrog replays from 2 of the 2 divergent draws diverged" in msg
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()
