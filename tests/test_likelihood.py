"""The likelihood's treatment of real data: the yield edge and stress-scaled noise.

Checked against hand-built results and against the Gaussian log density written out with
SciPy, not against the code's own intermediate values.
"""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import halfnorm, norm

from models import Status
from models.integrate import Result

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "data/jobs/synthetic-drained"


def _result(status, fail_index, n=6):
    m = len(status)
    q = np.arange(m * n, dtype=float).reshape(m, n) * 1e3 + 1e3
    fields = {f: q * (i + 1) for i, f in enumerate(
        ("eps_a", "eps_v", "q", "p", "e", "T_g", "Delta", "u_s", "min_eig"))}
    fields["q"] = q.copy()
    fields["q"][3, 4:] = np.inf  # a non-finite value past a failure
    return Result(t=np.tile(np.arange(n, dtype=float), (m, 1)), **fields,
                  status=jnp.asarray(status, jnp.int32),
                  fail_index=jnp.asarray(fail_index, jnp.int32),
                  fail_t=jnp.zeros(m), fail_eps_a=jnp.zeros(m))


def test_a_late_hold_keeps_only_the_yields_from_its_fraction_of_the_points_on():
    """`hold_from`: a yield at output index k of n points is held where k / (n - 1) >=
    hold_from (and k >= 1), an earlier one is unusable; None rejects every yield."""
    from models.likelihood import held_curves

    res = _result([Status.YIELD, Status.YIELD, Status.YIELD, Status.OK, Status.LOOSE,
                   Status.STIFF], [1, 2, 3, 6, 2, 4])  # n = 6 points: index / 5
    for hold_from, held in ((0.0, [1, 1, 1, 1, 1, 1]), (0.4, [0, 1, 1, 1, 1, 1]),
                            (0.41, [0, 0, 1, 1, 0, 1]), (0.6, [0, 0, 1, 1, 0, 1]),
                            (0.8, [0, 0, 0, 1, 0, 1]), (0.99, [0, 0, 0, 1, 0, 0]),
                            (None, [0, 0, 0, 1, 0, 0])):
        ok, valid, _ = held_curves(res, hold_from)
        assert list(np.asarray(ok).astype(int)) == held, hold_from
        assert (np.asarray(valid).all(axis=1) == np.asarray(held, bool)).all()
    # where held, the values are those of the plain hold
    q0 = np.asarray(held_curves(res, 0.0)[2]["q"])
    np.testing.assert_array_equal(np.asarray(held_curves(res, 0.6)[2]["q"])[2], q0[2])
    # a fraction that is exact in decimal but not in binary: 0.8 of 31 points is index 24
    n = 31
    res = _result([Status.YIELD] * 4, [23, 24, 25, 30], n=n)
    assert list(np.asarray(held_curves(res, 0.8)[0])) == [False, True, True, True]


def test_yielded_curves_are_held_at_the_failure_state_others_stay_unusable():
    from models.likelihood import held_curves

    res = _result([Status.OK, Status.YIELD, Status.YIELD, Status.CONTROL, Status.NONFINITE,
                   Status.YIELD], [6, 3, 0, 4, 2, 5])
    ok, valid, values = held_curves(res)
    assert list(np.asarray(ok)) == [True, True, False, True, False, True]
    valid = np.asarray(valid)
    assert valid[0].all() and valid[1].all() and valid[3].all() and valid[5].all()
    assert not valid[2].any() and not valid[4].any()  # yield at the first point; NaN
    q, q_in = np.asarray(values["q"]), np.asarray(res.q) / 1e3  # channels are in kPa
    np.testing.assert_array_equal(q[0], q_in[0])  # a complete curve is untouched
    # up to the failure the computed curve, from it on the state held where it failed
    np.testing.assert_array_equal(q[1], [q_in[1, 0], q_in[1, 1], q_in[1, 2]] + [q_in[1, 3]] * 3)
    # a held value that is not finite falls back to the last point before the failure
    np.testing.assert_array_equal(q[3], [*q_in[3, :4], q_in[3, 3], q_in[3, 3]])
    np.testing.assert_array_equal(q[5], [*q_in[5, :5], q_in[5, 5]])
    assert np.all(np.isfinite(np.where(valid, q, 0.0)))


def _problem(tmp_path, noise_scale):
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job

    text = (BUNDLED / "job.toml").read_text().replace(
        'points = 41', f'points = 11\nnoise_scale = "{noise_scale}"')
    for f in BUNDLED.glob("*.csv"):
        (tmp_path / f.name).write_text(f.read_text())
    (tmp_path / "job.toml").write_text(text)
    return build_problem(load_job(tmp_path / "job.toml", output=tmp_path / "out"))


@pytest.fixture(scope="module")
def stress_problem(tmp_path_factory):
    return _problem(tmp_path_factory.mktemp("stress_noise"), "stress")


def _latent(prob, sigma_q):
    from models.likelihood import to_coordinate

    truth = {"B0": 5e9, "alpha": 0.75, "lambda": 95.0, "lambda1": 11.0}
    values = {**prob.base.to_dict(), **truth}
    z = {f"z_{n}": jnp.asarray(to_coordinate(n, values[n], prob.spec.free, values))
         for n in prob.spec.free}
    return {**z, "log_sigma_q": jnp.log(sigma_q), "log_sigma_v": jnp.log(1e-3)}


def test_stress_noise_is_relative_to_each_tests_largest_measured_q(stress_problem):
    """The potential's change with `sigma_q` equals the Gaussian log density written out
    with each test's own scale `sigma_q * max|q_obs|`, plus the half-normal prior and the
    log-scale Jacobian: the scaling is per test and nowhere else."""
    from models.likelihood import curves, make_potential

    prob = stress_problem
    assert prob.spec.noise_scale == "stress" and prob.spec.sigma_rel == 0.05
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    a, b = _latent(prob, 0.02), _latent(prob, 0.07)
    (means, valid), = curves(prob.spec, prob.base, prob.groups, a)  # one group: 3 tests
    assert np.asarray(valid).all()
    q_obs = np.asarray(prob.obs[0]["q_kpa"])
    level = np.abs(q_obs).max(axis=1)
    assert level.max() > 1.5 * level.min()  # the tests' levels differ

    def logp(s, lev):
        ll = norm.logpdf(q_obs, np.asarray(means["q"]), s * lev[:, None]).sum()
        return ll + halfnorm.logpdf(s, scale=0.05) + np.log(s)

    expected = -(logp(0.02, level) - logp(0.07, level))
    assert float(pot(a) - pot(b)) == pytest.approx(expected, rel=1e-9)
    # one common level (their mean) would give another number: the check can fail
    common = np.full(3, level.mean())
    assert float(pot(a) - pot(b)) != pytest.approx(-(logp(0.02, common) - logp(0.07, common)),
                                                   rel=1e-3)


def test_absolute_noise_is_unchanged_in_kpa(tmp_path):
    from models.likelihood import make_potential, noise_levels, noise_unit

    prob = _problem(tmp_path, "absolute")
    lev = noise_levels(prob.spec, "drained_triaxial", prob.obs[0])
    np.testing.assert_array_equal(lev["q"], np.ones(3))
    assert noise_unit(prob.spec, "sigma_q") == "kPa"
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    assert np.isfinite(float(pot(_latent(prob, 3.0))))


def test_a_job_refuses_an_unknown_noise_scale(tmp_path):
    from pipeline.io import UserError

    with pytest.raises(UserError, match=r"key 'job.noise_scale' must be one of absolute, "
                                        r"stress, not 'relative'"):
        _problem(tmp_path, "relative")


def test_a_curve_that_yields_gives_a_finite_potential_on_both_sides_of_its_end(tmp_path):
    """With too little relaxation the drained curves reach the yield edge inside the test:
    the potential stays finite there (ideally plastic continuation), and moving the yield
    strain across output points changes it by steps of the order of its smooth change,
    not by a wall."""
    from models.likelihood import make_potential
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job

    text = (BUNDLED / "job.toml").read_text().replace('points = 41', 'points = 11')
    for f in BUNDLED.glob("*.csv"):
        (tmp_path / f.name).write_text(f.read_text())
    (tmp_path / "job.toml").write_text(text)
    prob = build_problem(load_job(tmp_path / "job.toml", output=tmp_path / "out"))
    import jax

    pot = jax.jit(make_potential(prob.spec, prob.base, prob.groups, prob.obs))
    base = _latent(prob, 30.0)
    base["log_sigma_v"] = jnp.log(5e-3)
    from pipeline.calibration.infer import failure_table, latent_keys

    lams = np.geomspace(20.0, 95.0, 25)
    points = [{**base, "z_lambda": jnp.log(x)} for x in lams]
    rows = np.array([[float(pt[k]) for k in latent_keys(prob)] for pt in points])
    shares = failure_table(prob, rows[[0, -1]])  # the three tests at both ends of the scan
    assert (shares.failed_share > 0).any(), shares  # some curve yields inside the test ...
    assert shares.status.isin(["yield", "control", "limit"]).any()
    vals = np.array([float(pot(pt)) for pt in points])
    assert np.all(np.isfinite(vals))  # ... and the potential stays finite
    steps = np.abs(np.diff(vals))
    assert np.max(steps) < 5 * np.median(steps)
    # rejecting a yield instead puts a wall there
    from dataclasses import replace

    reject = make_potential(replace(prob.spec, yield_edge="reject"), prob.base, prob.groups,
                            prob.obs)
    assert float(reject(points[0])) == np.inf
    # a late hold: finite while the earliest yield (the likelihood's own solves) lies at or
    # after the held fraction of its test's points, a wall once it lies before it
    from models.likelihood import PLASTIC, simulated

    res = simulated(prob.spec, prob.base, prob.groups, points[0])
    fails = np.concatenate([np.asarray(r.fail_index)[np.isin(np.asarray(r.status), PLASTIC)]
                            for r in res])
    first, n = int(fails.min()), res[0].t.shape[-1]
    assert 1 <= first < n - 1  # a yield inside the tests, not at their first point

    def late(frac):
        return float(make_potential(replace(prob.spec, yield_hold_from=frac), prob.base,
                                    prob.groups, prob.obs)(points[0]))

    assert late(first / (n - 1)) == pytest.approx(float(pot(points[0])), rel=1e-12)
    assert late((first + 0.5) / (n - 1)) == np.inf


def _packing_job(tmp_path, extra=""):
    from pipeline.calibration.job import load_job

    text = (BUNDLED / "job.toml").read_text().replace('points = 41', 'points = 11')
    text = text.replace('free = ["B0", "alpha", "lambda", "lambda1"]',
                        'free = ["lambda", "lambda1", "n_B", "rho_cp", "rho_lp"]'
                        ).replace("rho_cp = 1620.0\nrho_lp = 1250.0\nn_B = 0.15\n", "") + extra
    for f in BUNDLED.glob("*.csv"):
        (tmp_path / f.name).write_text(f.read_text())
    (tmp_path / "job.toml").write_text(text)
    return load_job(tmp_path / "job.toml", output=tmp_path / "out")


@pytest.mark.slow
def test_free_packing_densities_admit_every_test_by_construction(tmp_path):
    """`rho_cp` and `rho_lp` sampled relative to the tests' initial densities: any latent
    value gives `rho_lp < rho0 < rho_cp` for each test (fitted and held out), the prior
    centre maps back to itself, and the potential's gradient in those coordinates is the
    central difference of the potential."""
    import jax

    from models.likelihood import constrain, make_potential
    from pipeline.calibration.infer import build_problem, latent_keys, prior_draws

    prob = build_problem(_packing_job(tmp_path))
    rho0 = [t.rho_s / (1 + t.e0) for t in prob.job.tests]
    assert prob.spec.rho0_range == (min(rho0), max(rho0))
    rng = np.random.default_rng(0)
    for _ in range(20):
        z = {n: jnp.asarray(rng.normal(0.0, 3.0)) for n in prob.spec.free}
        v = constrain(prob.spec, z, prob.base)
        assert float(v["rho_lp"]) < min(rho0) and float(v["rho_cp"]) > max(rho0)
    centre = constrain(prob.spec, {n: jnp.asarray(prob.spec.priors[n].loc)
                                   for n in prob.spec.free}, prob.base)
    assert float(centre["rho_cp"]) == pytest.approx(1620.0, rel=1e-12)  # registry default
    assert float(centre["rho_lp"]) == pytest.approx(1250.0, rel=1e-12)
    keys = latent_keys(prob)
    x0 = prior_draws(prob.spec, keys, 1, 0)[0]
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)

    def f(x):
        return pot({k: x[i] for i, k in enumerate(keys)})

    x0 = jnp.asarray(x0)
    assert np.isfinite(float(f(x0)))
    g = np.asarray(jax.grad(f)(x0))
    for name in ("z_rho_cp", "z_rho_lp", "z_n_B"):
        i = keys.index(name)
        h = 1e-5
        e = jnp.zeros_like(x0).at[i].set(h)
        fd = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-6), name


def test_a_prior_centre_that_excludes_a_test_is_named_in_one_line(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.io import UserError

    job = _packing_job(tmp_path, "\n[params.priors.rho_cp]\nloc = 1450.0\n")
    with pytest.raises(UserError, match=r"prior centre rho_cp = 1450.0 kg/m\^3 must lie above "
                                        r"the densest test's rho0 = 1472.2 kg/m\^3 \(test "
                                        r"'drained_100kpa', e0 = 0.8\)"):
        build_problem(job)


@pytest.mark.parametrize("model", ["critical", "lode", "hardening", "lode_hardening"])
def test_alpha1_is_sampled_in_log_where_it_is_a_dilatancy(model):
    """In the critical-state variants `alpha1 > 0` by their physics: any latent value maps to
    a positive `alpha1`, `exp` of the latent, and the prior centre maps back to itself; in
    `alpha1` and `friction` (either sign allowed) it stays sampled as itself."""
    from models import make_params
    from models.likelihood import ModelSpec, Prior, constrain, coordinate, to_coordinate

    free = ("alpha1", "k_c")
    assert coordinate("alpha1", free, model) == "log"
    assert coordinate("alpha1", free, "alpha1") == coordinate("alpha1", free, "friction") \
        == "identity"
    base = make_params({"alpha1": 30.0})
    values = base.to_dict()
    z0 = to_coordinate("alpha1", 30.0, free, values, model)
    assert z0 == pytest.approx(np.log(30.0), rel=1e-14)
    spec = ModelSpec(free=free, priors={n: Prior(0.0, 1.0) for n in free}, model=model)
    for z in (-40.0, -3.0, 0.0, z0, 5.0):
        v = constrain(spec, {"alpha1": jnp.asarray(z), "k_c": jnp.asarray(0.0)}, base)
        assert float(v["alpha1"]) == pytest.approx(np.exp(z), rel=1e-14)
        assert float(v["alpha1"]) > 0.0


def test_xi_sampled_as_a_margin_keeps_the_convexity_edge_beyond_the_steady_shear_state():
    """`hardening_nD_stable`: any latent `z` maps to the `xi` whose edge `sqrt(xi/n_D)` lies
    `exp(z)` beyond `x_c = (1-alpha)/(lambda Delta_r sqrt(eta1/gamma1))` (written out here),
    with `lambda`, `n_D` free or read from the fixed values; the prior centre maps back to
    itself, and a centre at or below the steady state is refused naming `xi`."""
    from models import families
    from models.likelihood import ModelSpec, Prior, constrain, coordinate, to_coordinate

    model = "hardening_nD_stable"
    free = ("xi", "lambda", "n_D")
    assert coordinate("xi", free, model) == "margin"
    assert coordinate("xi", free, "hardening_nD") == "log"
    base = families.make(model, {"n_D": 1.7, "lambda": 140.0, "xi": 2.5, "eta1": 2.0e6})
    values = base.to_dict()
    f = np.sqrt(2.0e6 / 1.0e6)

    def x_c(lam):
        return (1.0 - 0.78) / (lam * 2e-3 * f)

    spec = ModelSpec(free=free, priors={n: Prior(0.0, 1.0) for n in free}, model=model)
    z0 = {n: jnp.asarray(to_coordinate(n, values[n], free, values, model)) for n in free}
    assert float(z0["xi"]) == pytest.approx(np.log(np.sqrt(2.5 / 1.7) / x_c(140.0) - 1),
                                            rel=1e-12)
    assert float(constrain(spec, z0, base)["xi"]) == pytest.approx(2.5, rel=1e-12)
    for lam, n_D in ((50.0, 0.4), (300.0, 2.5)):
        for z in (-20.0, -3.0, 0.0, 2.0):
            zz = {"xi": jnp.asarray(z),
                  "lambda": jnp.asarray(to_coordinate("lambda", lam, free, values, model)),
                  "n_D": jnp.asarray(to_coordinate("n_D", n_D, free, values, model))}
            xi = float(constrain(spec, zz, base)["xi"])
            assert np.sqrt(xi / n_D) > x_c(lam)
            if z > -5:
                assert np.sqrt(xi / n_D) / x_c(lam) - 1 == pytest.approx(np.exp(z), rel=1e-10)
    alone = ModelSpec(free=("xi",), priors={"xi": Prior(0.0, 1.0)}, model=model)
    xi = float(constrain(alone, {"xi": jnp.asarray(0.0)}, base)["xi"])
    assert np.sqrt(xi / 1.7) == pytest.approx(2.0 * x_c(140.0), rel=1e-12)
    with pytest.raises(ValueError, match=r"^xi = 0.3 puts the energy's convexity edge u_s/"
                                         r"Delta = sqrt\(xi/n_D\) = 0.42 at or below"):
        to_coordinate("xi", 0.3, free, values, model)


def test_the_margin_of_a_variant_with_a_lode_factor_is_taken_against_compression():
    """`lode_saturation_nD_stable`: the edge `sqrt(xi/n_D)` lies `exp(z)` beyond the steady
    state of compression `x_c/(1-kappa)` (`x_c` written out here), `kappa` free or read from
    the fixed values; `hardening_nD_stable`'s margin, without a Lode factor, is against
    `x_c` itself."""
    from models import families
    from models.likelihood import ModelSpec, Prior, constrain, to_coordinate

    model = "lode_saturation_nD_stable"
    free = ("xi", "kappa", "n_D")
    base = families.make(model, {"n_D": 1.2, "lambda": 140.0, "xi": 2.5, "kappa": 0.2})
    values = base.to_dict()
    x_c = (1.0 - 0.78) / (140.0 * 2e-3)  # eta1 = gamma1
    spec = ModelSpec(free=free, priors={n: Prior(0.0, 1.0) for n in free}, model=model)
    z0 = {n: jnp.asarray(to_coordinate(n, values[n], free, values, model)) for n in free}
    assert float(jnp.exp(z0["xi"])) == pytest.approx(np.sqrt(2.5 / 1.2) * 0.8 / x_c - 1,
                                                     rel=1e-12)
    assert float(constrain(spec, z0, base)["xi"]) == pytest.approx(2.5, rel=1e-12)
    for kappa in (0.05, 0.4):
        for z in (-2.0, 0.0, 1.5):
            zz = {"xi": jnp.asarray(z), "n_D": z0["n_D"],
                  "kappa": jnp.asarray(to_coordinate("kappa", kappa, free, values, model))}
            xi = float(constrain(spec, zz, base)["xi"])
            assert np.sqrt(xi / 1.2) * (1 - kappa) / x_c - 1 == pytest.approx(np.exp(z),
                                                                              rel=1e-10)
    alone = ModelSpec(free=("xi",), priors={"xi": Prior(0.0, 1.0)}, model=model)
    xi = float(constrain(alone, {"xi": jnp.asarray(0.0)}, base)["xi"])
    assert np.sqrt(xi / 1.2) == pytest.approx(2.0 * x_c / 0.8, rel=1e-12)
    other = families.make("hardening_nD_stable", {"n_D": 1.2, "lambda": 140.0})
    alone = ModelSpec(free=("xi",), priors={"xi": Prior(0.0, 1.0)}, model="hardening_nD_stable")
    xi = float(constrain(alone, {"xi": jnp.asarray(0.0)}, other)["xi"])
    assert np.sqrt(xi / 1.2) == pytest.approx(2.0 * x_c, rel=1e-12)


def test_lambda_sampled_as_what_compression_sees():
    """`lode_saturation_nD_stable`: `lambda` is sampled as `log(lambda (1-kappa))` (written
    out here), resolved after `kappa` whatever the order of the free names, and before the
    margin that reads it; with `kappa` fixed it is read from the fixed values. `lambda1` is
    sampled as `log(lambda1/(lambda (1-kappa)))`, relative to the same product."""
    from models import families
    from models.likelihood import ModelSpec, Prior, constrain, coordinate, to_coordinate

    model = "lode_saturation_nD_stable"
    base = families.make(model, {"n_D": 1.2, "lambda": 140.0, "xi": 2.5, "kappa": 0.2,
                                 "lambda1": 30.0})
    values = base.to_dict()
    for free in (("xi", "lambda", "kappa"), ("kappa", "xi", "lambda"), ("lambda", "xi"),
                 ("lambda1", "xi", "kappa", "lambda")):
        assert coordinate("lambda", free, model) == "compression"
        spec = ModelSpec(free=free, priors={n: Prior(0.0, 1.0) for n in free}, model=model)
        z0 = {n: jnp.asarray(to_coordinate(n, values[n], free, values, model)) for n in free}
        assert float(z0["lambda"]) == pytest.approx(np.log(140.0 * 0.8), rel=1e-12)
        back = constrain(spec, z0, base)
        assert float(back["lambda"]) == pytest.approx(140.0, rel=1e-12)
        assert float(back["xi"]) == pytest.approx(2.5, rel=1e-12)
        if "lambda1" in free:
            assert float(z0["lambda1"]) == pytest.approx(np.log(30.0 / (140.0 * 0.8)),
                                                         rel=1e-12)
            assert float(back["lambda1"]) == pytest.approx(30.0, rel=1e-12)
        z = {**z0, "lambda": jnp.asarray(np.log(50.0))}
        if "kappa" in free:
            z["kappa"] = jnp.asarray(np.log(0.4 / 0.6))
        kappa = 0.4 if "kappa" in free else 0.2
        out = constrain(spec, z, base)
        assert float(out["lambda"]) == pytest.approx(50.0 / (1 - kappa), rel=1e-12)
        x_c = (1.0 - 0.78) / (50.0 * 2e-3)  # lambda (1-kappa) = 50; eta1 = gamma1
        m = np.sqrt(float(out["xi"]) / 1.2) / x_c - 1
        assert m == pytest.approx(float(jnp.exp(z0["xi"])), rel=1e-10)
        if "lambda1" in free:  # relative to the product, not to lambda
            assert float(out["lambda1"]) == pytest.approx(50.0 * 30.0 / 112.0, rel=1e-12)
    # every Lode variant whose compression reads lambda (1-kappa) alone; not lode_volume
    # (g on 1/tau1 too) nor a variant without a Lode factor
    for lode in ("lode", "lode_hardening", "lode_saturation", "lode_saturation_nD", model):
        assert coordinate("lambda", ("lambda",), lode) == "compression"
        assert coordinate("lambda1", ("lambda", "lambda1"), lode) == "compression_ratio"
    for other in ("lode_volume", "lode_dilatancy", "hardening_nD_stable"):
        assert coordinate("lambda", ("lambda",), other) == "log"
        assert coordinate("lambda1", ("lambda", "lambda1"), other) == "ratio:lambda"


def test_a_prior_centre_outside_a_log_coordinate_is_named_in_one_line(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.io import UserError

    text = (BUNDLED / "job.toml").read_text().replace('model = "seed"', 'model = "critical"')
    text = text.replace('free = ["B0", "alpha", "lambda", "lambda1"]',
                        'free = ["lambda", "alpha1"]').replace("alpha1 = 0.0\n", "")
    text += "\n[params.priors.alpha1]\nloc = -2.0\n"
    for f in BUNDLED.glob("*.csv"):
        (tmp_path / f.name).write_text(f.read_text())
    (tmp_path / "job.toml").write_text(text)
    with pytest.raises(UserError, match=r"prior centre of alpha1 = -2 must be > 0 \(it is "
                                        r"sampled as log alpha1\) with model 'critical'"):
        build_problem(load_job(tmp_path / "job.toml", output=tmp_path / "out"))


def test_every_sampling_coordinate_is_named_in_the_report():
    """Each free parameter of every registered model has its sampled quantity in words
    (`params_fitted.json`'s `sampled_as`); `kappa`'s logit once had none and the report of
    a `lode_hardening` run stopped with a KeyError after its sampling."""
    from models.families import is_hypoplastic
    from models.likelihood import coordinate
    from pipeline.calibration.jobinit import FREE
    from pipeline.calibration.report import sampled_as

    seen = set()
    for model, free in FREE.items():
        free = free if is_hypoplastic(model) else [*free, "rho_cp", "rho_lp", "n_B"]
        for n in free:
            c = coordinate(n, free, model)
            seen.add(c)
            assert n in sampled_as(n, c) or c == "logit1m", (model, n, c)
    assert {"log", "logit", "identity"} <= seen
