"""Hypoplasticity (models/hypoplastic.py) against its own limits and an independent
reference integration (tests/reference_hypo.py)."""

import numpy as np
import pytest

import models
from models import hypoplastic as H

from . import reference_hypo

HP = H.make_hypo_params({})


def hypo_scene(kind, p0, e0, **kw):
    return models.make_scene(kind, p0, e0, model="hypoplastic", **kw)


@pytest.mark.parametrize("e0", [0.70, 1.02])
def test_drained_compression_ends_on_the_critical_state(e0):
    """Dense (dilating) and loose (contracting) specimens reach q/p = 6 sin phi_c /
    (3 - sin phi_c) and e = e_c(p) of Bauer's law at large strain."""
    res = models.simulate(HP, hypo_scene("drained_triaxial", 100.0, e0, n=201, eps_a_max=2.0))
    assert models.Status(int(res.status)) == models.Status.OK
    M = H.critical_stress_ratio(float(HP.phi_c))
    assert abs(float(res.q[-1] / res.p[-1]) / M - 1) < 5e-3
    _, e_c, _ = H.limit_void_ratios(res.p[-1], HP)
    assert abs(float(res.e[-1]) / float(e_c) - 1) < 5e-3
    # and the path was not trivial: dense dilated, loose contracted on the way
    eps_v = np.asarray(res.eps_v)
    assert (eps_v[-1] < -0.02) if e0 < 0.8 else (eps_v[-1] > 0.002)


def test_drained_extension_ends_on_its_critical_stress_ratio():
    res = models.simulate(HP, hypo_scene("drained_triaxial", 100.0, 0.8, n=201,
                                         eps_a_max=2.0, direction="extension"))
    M_e = H.critical_stress_ratio(float(HP.phi_c), "extension")
    assert abs(abs(float(res.q[-1] / res.p[-1])) / M_e - 1) < 1e-2


def test_isotropic_compression_of_the_loosest_state_follows_e_i():
    """From e0 = e_i(p0) the void ratio stays on e_i(p) (f_b's construction)."""
    p0 = 50e3
    e_i0, _, _ = H.limit_void_ratios(p0, HP)
    res = models.simulate(HP, hypo_scene("isotropic_compression", 50.0, float(e_i0), n=101,
                                         eps_a_max=0.02, axial_rate=1e-5))
    assert models.Status(int(res.status)) == models.Status.OK
    assert float(res.p[-1]) > 10 * p0  # compressed well beyond the start
    e_i, _, _ = H.limit_void_ratios(res.p, HP)
    np.testing.assert_allclose(np.asarray(res.e), np.asarray(e_i), rtol=1e-6)


def test_rate_independent():
    curves = [models.simulate(HP, hypo_scene("drained_triaxial", 200.0, 0.75, n=41,
                                             eps_a_max=0.1, axial_rate=r)) for r in (1e-6, 1e-2)]
    for k in ("q", "eps_v", "p"):
        a, b = (np.asarray(getattr(c, k)) for c in curves)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(a)))


@pytest.mark.parametrize("kind", ["drained_triaxial", "undrained_triaxial"])
def test_agrees_with_the_scipy_reference(kind):
    n = 41
    P = HP.to_dict()
    eps_a, eps_v, q, p = reference_hypo.run(P, kind, 150e3, 0.78, 1e-5, 0.1, n)
    np.testing.assert_allclose(eps_a, np.linspace(0, 0.1, n), atol=1e-12)
    assert np.max(q) > 150e3  # sheared well beyond the start
    res = models.simulate(HP, hypo_scene(kind, 150.0, 0.78, n=n, eps_a_max=0.1,
                                         axial_rate=1e-5),
                          models.SolverConfig("tsit5", rtol=1e-10, atol=1e-13))
    assert models.Status(int(res.status)) == models.Status.OK
    np.testing.assert_allclose(np.asarray(res.q), q, rtol=0, atol=1e-7 * np.max(np.abs(q)))
    np.testing.assert_allclose(np.asarray(res.p), p, rtol=0, atol=1e-7 * np.max(np.abs(q)))
    np.testing.assert_allclose(np.asarray(res.eps_v), eps_v, rtol=0, atol=1e-9)
    # the default solver (RK4 in strain steps) is close too
    res = models.simulate(HP, hypo_scene(kind, 150.0, 0.78, n=n, eps_a_max=0.1))
    assert np.max(np.abs(np.asarray(res.q) - q)) < 1e-4 * np.max(q)


def test_gradients_match_finite_differences():
    import jax

    scene = hypo_scene("drained_triaxial", 100.0, 0.8, n=21, eps_a_max=0.1)

    def loss(x):
        hp = HP._replace(phi_c=x[0], h_s=x[1], n=x[2], e_c0=x[3], alpha=x[4], beta=x[5])
        r = models.simulate(hp, scene)
        return (r.q / 1e5).sum() + 10 * r.eps_v.sum()

    x0 = np.array([33.1, 4e9, 0.27, 1.054, 0.14, 1.0])
    g = np.asarray(jax.grad(loss)(jax.numpy.asarray(x0)))
    for i in range(len(x0)):
        h = 1e-5 * x0[i]
        e = np.zeros_like(x0)
        e[i] = h
        fd = (float(loss(x0 + e)) - float(loss(x0 - e))) / (2 * h)
        assert abs(g[i] - fd) <= 1e-5 * abs(fd) + 1e-12, (i, g[i], fd)


def test_bounds_and_status():
    with pytest.raises(models.ParamError, match="e_d0 < e_c0 < e_i0"):
        H.make_hypo_params({"e_c0": 0.6})
    with pytest.raises(models.ParamError, match="phi_c"):
        H.make_hypo_params({"phi_c": 95})
    with pytest.raises(ValueError, match="outside the hypoplastic bounds"):
        H.check_initial_state(HP, 100e3, 1.3)
    # compressing isotropically to below e_d(p) ends with that status, at a finite strain
    res = models.simulate(HP, hypo_scene("isotropic_compression", 100.0, 0.75, n=51,
                                         eps_a_max=0.3))
    assert models.Status(int(res.status)) == models.Status.DENSEST
    assert 0 < int(res.fail_index) < 51 and np.isfinite(float(res.fail_eps_a))
    # the GSH parameter container is refused for a hypoplastic scene
    with pytest.raises(ValueError, match="does not take Params"):
        models.simulate(models.default_params(), hypo_scene("drained_triaxial", 100.0, 0.8))
