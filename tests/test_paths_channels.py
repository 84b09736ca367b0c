"""Strain paths with turns (oedometer unload-reload) and the observed channels per test kind.

Independent checks: without relaxation GSH is hyperelastic, so an unload-reload loop
must retrace the loading curve exactly; the likelihood of an undrained test is compared
with the Gaussian log-densities written out by hand (SciPy).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import models
from models.scenes import leg_intervals
from pipeline.data.curves import resample, strain_path


def sigma_a(res) -> np.ndarray:
    return np.asarray(res.p + 2 * res.q / 3) / 1e3


def test_leg_intervals_share_the_grid():
    for path, n in (((0.03, 0.01, 0.04), 81), ((0.04, 0.0399, 0.045), 41), ((0.2,), 11)):
        k = leg_intervals(path, n)
        assert sum(k) == n - 1 and min(k) >= 1
    assert leg_intervals((0.03, 0.01, 0.04), 81) == [30, 20, 30]
    with pytest.raises(ValueError, match="too small"):
        leg_intervals((0.03, 0.01, 0.04), 3)


def test_elastic_unload_reload_retraces_loading():
    p = models.make_params({"lambda": 0.0, "lambda1": 0.0})
    s = models.make_scene("oedometric", 5.0, 0.9, eps_path=(0.03, 0.01, 0.04), n=81)
    r = models.simulate(p, s)
    assert models.Status(int(r.status)) == models.Status.OK
    ea, sa = np.asarray(r.eps_a), sigma_a(r)
    path = np.concatenate([np.linspace(0, 0.03, 31), np.linspace(0.03, 0.01, 21)[1:],
                           np.linspace(0.01, 0.04, 31)[1:]])
    np.testing.assert_allclose(ea, path, atol=1e-12)
    # the same strain on loading, unloading and reloading: the same stress
    for strain in (0.01, 0.02, 0.03):
        idx = np.flatnonzero(np.isclose(ea, strain, atol=1e-12))
        assert len(idx) >= 2
        np.testing.assert_allclose(sa[idx], sa[idx[0]], rtol=1e-9)


def test_relaxation_leaves_a_hysteresis_loop():
    """With the transport terms, unloading and reloading dissipate: at a strain of the
    unload leg the stress is below the loading curve's, and reloading is stiffer than
    first loading (the soil-mechanics picture of an unload-reload loop)."""
    p = models.default_params()
    s = models.make_scene("oedometric", 50.0, 0.85, eps_path=(0.02, 0.018, 0.03), n=121)
    r = models.simulate(p, s)
    assert models.Status(int(r.status)) == models.Status.OK
    ea, sa = np.asarray(r.eps_a), sigma_a(r)
    k = leg_intervals((0.02, 0.018, 0.03), 121)
    load, unload = slice(0, k[0] + 1), slice(k[0], k[0] + k[1] + 1)
    e_mid = 0.019
    s_load = np.interp(e_mid, ea[load], sa[load])
    s_unload = np.interp(e_mid, ea[unload][::-1], sa[unload][::-1])
    assert s_unload < s_load
    i0 = k[0] + k[1]
    reload_stiffness = (sa[i0 + 1] - sa[i0]) / (ea[i0 + 1] - ea[i0])
    j = int(np.argmin(np.abs(ea[load] - 0.018)))
    first_stiffness = (sa[j + 1] - sa[j]) / (ea[j + 1] - ea[j])
    assert reload_stiffness > first_stiffness


def test_strain_path_and_resample_put_turns_on_the_grid():
    df = pd.DataFrame({"eps_a": [0, 0.01, 0.03, 0.03, 0.02, 0.01, 0.015, 0.04],
                       "y": np.arange(8.0)})
    assert strain_path(df.eps_a.to_numpy()) == (0.03, 0.01, 0.04)
    r = resample(df, 9)
    np.testing.assert_allclose(r.eps_a, [0, 0.01, 0.02, 0.03, 0.02, 0.01, 0.02, 0.03, 0.04],
                               atol=1e-12)
    assert r.y.iloc[5] == pytest.approx(5.0)  # the turn's own reading
    mono = pd.DataFrame({"eps_a": [-0.001, -0.01, -0.02], "y": [1.0, 2.0, 3.0]})
    assert strain_path(mono.eps_a.to_numpy()) == (0.02,)
    np.testing.assert_allclose(resample(mono, 5).eps_a, [0, -0.005, -0.01, -0.015, -0.02])


def test_undrained_likelihood_uses_q_and_p_not_eps_v(tmp_path):
    """The potential of an undrained job equals minus the log-density written out by hand:
    Normal priors on the coordinates, half-normal noise priors with their log-Jacobian,
    and Gaussian q and p' terms (no eps_v term: it is prescribed, zero)."""
    import jax.numpy as jnp
    from scipy import stats

    from models.likelihood import make_potential
    from pipeline.calibration.infer import build_problem, latent_keys
    from pipeline.calibration.job import load_job

    p = models.make_params({"alpha1": 0.0})
    scene = models.make_scene("undrained_triaxial", 200.0, 0.8, eps_a_max=0.01, n=11)
    res = models.simulate(p, scene)
    assert models.Status(int(res.status)) == models.Status.OK
    rng = np.random.default_rng(1)
    q = np.asarray(res.q) / 1e3 + rng.normal(0, 2.0, 11)
    pp = np.asarray(res.p) / 1e3 + rng.normal(0, 2.0, 11)
    pd.DataFrame({"eps_a": np.asarray(res.eps_a), "eps_v": 0.0, "q_kpa": q,
                  "p_kpa": pp}).to_csv(tmp_path / "u.csv", index=False)
    (tmp_path / "job.toml").write_text(
        '[job]\nname = "u"\npoints = 11\n[[tests]]\nfile = "u.csv"\n'
        'kind = "undrained_triaxial"\np0_kpa = 200.0\ne0 = 0.8\n'
        '[params]\nfree = ["lambda"]\n')
    prob = build_problem(load_job(tmp_path / "job.toml"))
    assert latent_keys(prob) == ["log_sigma_p", "log_sigma_q", "z_lambda"]
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    lat = {"z_lambda": jnp.log(130.0), "log_sigma_q": jnp.log(3.0),
           "log_sigma_p": jnp.log(4.0)}
    got = float(pot(lat))
    r2 = models.simulate(p._replace(lambda_=130.0), prob.scenes[0])
    mq, mp = np.asarray(r2.q) / 1e3, np.asarray(r2.p) / 1e3
    d = prob.data[0]
    pr = prob.spec.priors["lambda"]
    logp = (stats.norm.logpdf(np.log(130.0), pr.loc, pr.scale)
            + stats.halfnorm.logpdf(3.0, scale=10.0) + np.log(3.0)
            + stats.halfnorm.logpdf(4.0, scale=10.0) + np.log(4.0)
            + stats.norm.logpdf(d["q_kpa"], mq, 3.0).sum()
            + stats.norm.logpdf(d["p_kpa"], mp, 4.0).sum())
    assert got == pytest.approx(-logp, rel=1e-9)


def test_adaptive_solver_steps_onto_the_turns_of_a_strain_path():
    """Tsit5 with the turns as jump times: the elastic loop retraces loading to its
    tolerance, and the strain at the turn is hit exactly (no step straddles the kink)."""
    p = models.make_params({"lambda": 0.0, "lambda1": 0.0})
    s = models.make_scene("oedometric", 5.0, 0.9, eps_path=(0.03, 0.01, 0.04), n=81)
    r = models.simulate(p, s, models.SolverConfig("tsit5", rtol=1e-8, atol=1e-11))
    assert models.Status(int(r.status)) == models.Status.OK
    ea, sa = np.asarray(r.eps_a), sigma_a(r)
    assert abs(ea[30] - 0.03) < 1e-12 and abs(ea[50] - 0.01) < 1e-12
    for strain in (0.01, 0.02, 0.03):
        idx = np.flatnonzero(np.isclose(ea, strain, atol=1e-10))
        assert len(idx) >= 2
        np.testing.assert_allclose(sa[idx], sa[idx[0]], rtol=1e-7)


def test_default_solver_follows_the_stiff_oedometer_unloading():
    """KFS OE7 at the joint MAP of `hardening_nD` (reports/kfs/map_probes_params.csv):
    sigma_a halves in the first interval after the turn. With one RK4 step per interval
    the step check failed there (STIFF, and the likelihood's plastic hold froze the rest
    of the curve: a jump of 10 in the joint potential); the default solver must follow the
    curve to its end, as an independent adaptive implicit solve does."""
    from dataclasses import replace

    from models import families
    from models.integrate import SolverConfig, default_solver

    values = {"B0": 6.156674489e9, "xi": 3.260727436, "lambda": 144.1827447,
              "alpha1": 75.84523657, "k_c": 4.54004856, "h_c": 8.403703937e8,
              "c_h": 12.50767005, "n_D": 1.705684783, "lambda1": 25.79252503,
              "alpha": 0.78, "rho_cp": 1580.2, "rho_lp": 1290.2}
    p = families.make("hardening_nD", values)
    terms = replace(models.DEFAULT_TERMS["oedometric"], model="hardening_nD", exponent=True)
    s = models.make_scene("oedometric", 5.413, 0.83859, eps_path=(0.011513302, 0.0066191046,
                                                                    0.013007607),
                          n=31, terms=terms)
    r = models.simulate(p, s, default_solver(s))
    ref = models.simulate(p, s, SolverConfig("kvaerno5", rtol=1e-9, atol=1e-12))
    assert models.Status(int(ref.status)) == models.Status.OK
    assert models.Status(int(r.status)) == models.Status.OK
    sa, sref = sigma_a(r), sigma_a(ref)
    assert sref[16] < 0.6 * sref[15]  # the stiff first unloading interval
    assert np.max(np.abs(sa - sref)) < 1e-3 * np.max(sref)
