"""The facts of DESIGN.md section 6, each checked on integrated element tests."""

from dataclasses import replace

import numpy as np
import pytest

import models
from models.params import energy_terms
from models.terms import Terms

QUASI = Terms(Tg="stationary", P_T=False, viscous=False)


def test_K0_of_purely_elastic_uniaxial_strain():
    """No T_g (eta1 = zeta1 = 0): uniaxial strain from ~zero stress (1e-7 Pa) gives
    K0 = (3xi-1)/(3xi+5); with the energy's exponent `n_D` [derived], (3 xi + 2 n_D - 2)/(3
    xi + 2 n_D + 4)."""
    for xi, n_D in ((5.0 / 3.0, 0.5), (2.5, 0.5), (5.0 / 3.0, 1.5), (2.5, 2.0)):
        p = models.make_params({"xi": xi, "eta1": 0.0, "zeta1": 0.0, "n_D": n_D})
        scene = models.make_scene("oedometric", 1e-10, 0.8, axial_rate=1e-5, eps_a_max=1e-2,
                                  n=11, terms=replace(QUASI, **energy_terms({"n_D": n_D})))
        res = models.simulate(p, scene)
        assert models.Status(int(res.status)) == models.Status.OK
        s_a = np.asarray(res.p + 2 * res.q / 3)
        s_r = np.asarray(res.p - res.q / 3)
        K0 = (3 * xi + 2 * n_D - 2) / (3 * xi + 2 * n_D + 4)
        np.testing.assert_allclose(s_r[-1] / s_a[-1], K0, rtol=1e-4)
        assert np.all(np.asarray(res.T_g) == 0.0)
    # uniaxial strain has u_s/Delta = sqrt(2/3): beyond the convex region once
    # xi/n_D < 2/3 (the yield limit u_s/Delta = sqrt(xi/n_D))
    p = models.make_params({"xi": 1.0, "eta1": 0.0, "zeta1": 0.0, "n_D": 2.0})
    res = models.simulate(p, scene)
    assert models.Status(int(res.status)) == models.Status.YIELD


def test_rate_independence_without_gamma0():
    """gamma0 = 0, a = 0, no viscous stress: curves against strain do not depend on the rate."""
    p = models.make_params({"gamma0": 0.0})
    curves = []
    for rate in (1e-6, 1e-3):
        scene = models.make_scene("drained_triaxial", 200.0, 0.75, axial_rate=rate,
                                  eps_a_max=0.1, n=51, terms=QUASI)
        curves.append(models.simulate(p, scene))
    a, b = curves
    np.testing.assert_allclose(a.eps_a, b.eps_a, rtol=1e-12)
    np.testing.assert_allclose(a.q, b.q, rtol=1e-9)
    np.testing.assert_allclose(a.eps_v, b.eps_v, rtol=0, atol=1e-12)


def test_gamma0_breaks_rate_independence_at_slow_rates():
    """With gamma0 > 0, below v ~ gamma0/sqrt(eta1 gamma1) the response turns elastic (den17)."""
    p0 = models.default_params()
    crossover = 1e-5  # [1/s]
    p = models.make_params({"gamma0": crossover * float(np.sqrt(p0.eta1 * p0.gamma1))})
    q_end = []
    for rate in (1e-7, 1e-5, 1e-3):
        scene = models.make_scene("drained_triaxial", 200.0, 0.75, axial_rate=rate,
                                  eps_a_max=0.005, n=21, terms=QUASI)
        res = models.simulate(p, scene)
        assert models.Status(int(res.status)) == models.Status.OK
        q_end.append(float(res.q[-1]))
    # slower loading -> less T_g -> less relaxation -> stiffer, more elastic response
    assert q_end[0] > 1.2 * q_end[1]
    assert q_end[1] > 1.01 * q_end[2]


def test_elastic_and_reversible_without_T_g():
    """T_g -> 0 (no production): stress cycles give closed, reversible strain paths."""
    p = models.make_params({"eta1": 0.0, "zeta1": 0.0})
    kw = dict(P_ampl_kpa=10.0, q_ampl_kpa=40.0, frequency=0.1, phase_deg=58.0, cycles=2.0,
              n=81)
    scene = models.make_scene("cyclic_triaxial", 100.0, 0.8, **kw)
    tight = models.SolverConfig("kvaerno5", rtol=1e-10, atol=1e-13)
    res = models.simulate(p, scene, tight)
    assert models.Status(int(res.status)) == models.Status.OK
    assert np.max(np.abs(np.asarray(res.T_g))) == 0.0
    # after the ramp-in cycle, both cycles trace the same loop and strains come back
    i1, i2 = 40, 80  # t = 1 and 2 periods
    amplitude = np.max(np.abs(np.asarray(res.eps_a)))
    assert amplitude > 1e-4  # it did deform
    assert abs(float(res.eps_a[i2] - res.eps_a[i1])) < 1e-7 * amplitude
    assert abs(float(res.eps_v[i2] - res.eps_v[i1])) < 1e-7 * amplitude
    # with the default T_g production the same cycles ratchet: strain accumulates
    res_p = models.simulate(models.default_params(), scene, tight)
    assert abs(float(res_p.eps_v[i2] - res_p.eps_v[i1])) > 1e-3 * amplitude


def test_stationary_Tg_is_the_long_time_limit_of_the_dynamic_equation():
    p = models.default_params()
    base = dict(axial_rate=1e-5, eps_a_max=0.05, n=51)
    stat = models.simulate(p, models.make_scene(
        "drained_triaxial", 200.0, 0.75, terms=Terms(Tg="stationary"), **base))
    dyn = models.simulate(p, models.make_scene(
        "drained_triaxial", 200.0, 0.75, terms=Terms(Tg="dynamic"), **base))
    assert models.Status(int(dyn.status)) == models.Status.OK
    # T_g relaxes within ~ rho b / sqrt(eta1 gamma1) / |v| of strain; compare after that
    late = slice(10, None)
    np.testing.assert_allclose(dyn.T_g[late], stat.T_g[late], rtol=1e-3)
    np.testing.assert_allclose(dyn.q[late], stat.q[late], rtol=1e-3)
    assert float(dyn.T_g[0]) == 0.0 < float(stat.T_g[0])  # the dynamic one starts from rest


@pytest.mark.parametrize("n_D", [0.5, 1.5])
def test_B0_and_alpha_enter_only_as_B0_times_one_minus_alpha_to_the_five_halves(n_D):
    """[derived] w1 is homogeneous of degree 5/2 in u (C = 1): scaling u by c, 1-alpha by c
    and B0 by c^(-5/2) leaves every stress and strain of an element test unchanged, so
    element tests identify only K = B0 (1-alpha)^(5/2), not B0 and alpha apart. With the
    energy's exponent `n_D` the degree is `2 + n_D` (the likelihood's `K` coordinate)."""
    p = models.make_params({"n_D": n_D})
    c = 0.5
    one = 1 - float(p.alpha)
    q = p._replace(alpha=1 - c * one, B0=p.B0 * c ** -(2 + n_D))
    for kind in ("drained_triaxial", "undrained_triaxial"):
        scene = models.make_scene(kind, 150.0, 0.8, eps_a_max=0.02, n=21,
                                  terms=replace(models.DEFAULT_TERMS[kind],
                                                **energy_terms({"n_D": n_D})))
        a, b = models.simulate(p, scene), models.simulate(q, scene)
        np.testing.assert_allclose(a.q, b.q, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(a.eps_v, b.eps_v, rtol=1e-9, atol=1e-14)
        # while B0 alone does matter
        r = models.simulate(p._replace(B0=p.B0 * c ** -(2 + n_D)), scene)
        assert float(np.max(np.abs(r.q - a.q))) > 1e3
