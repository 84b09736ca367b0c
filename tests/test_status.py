"""A result carries its status: failures are flagged where they happen, never raised."""

import jax
import jax.numpy as jnp
import numpy as np

import models
from models import Status


def test_yield_is_flagged_with_its_strain(params):
    """Isochoric shear in the seed model leaves the convex region (DESIGN.md section 1)."""
    scene = models.make_scene("undrained_triaxial", 100.0, 0.8, eps_a_max=0.2, n=101)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.YIELD
    k = int(res.fail_index)
    assert 1 < k < scene.n
    assert float(res.min_eig[k]) <= 0 < float(res.min_eig[k - 1])
    assert np.all(np.asarray(res.valid)[:k]) and not np.any(np.asarray(res.valid)[k:])
    np.testing.assert_allclose(res.fail_eps_a, res.eps_a[k])
    # up to the flagged point q/p stays within the convexity bound sqrt(3/xi)
    qp = np.asarray(res.q / res.p)[:k]
    assert np.max(qp) <= np.sqrt(3 / float(params.xi)) + 1e-9


def test_close_packing_is_flagged(params):
    """Isotropic compression reaches rho_cp at eps_v = ln(rho_cp/rho0) exactly (strain
    control prescribes the density), where B(rho) diverges (den4)."""
    scene = models.make_scene("isotropic_compression", 100.0, 0.8, eps_a_max=0.2, n=101)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.CLOSE_PACKING
    k = int(res.fail_index)
    eps_v_cp = np.log(float(params.rho_cp) / float(scene.rho0))
    eps_v = 3 * np.asarray(res.eps_a)  # v = (v_a, v_a, v_a)
    assert eps_v[k] >= eps_v_cp > eps_v[k - 1]
    assert np.all(np.isfinite(np.asarray(res.p)[:k]))


def test_lost_contact_is_flagged(params):
    """Isotropic expansion from 100 kPa: Delta reaches 0 (grains out of contact)."""
    scene = models.make_scene("isotropic_compression", 100.0, 0.8, eps_a_max=0.01, n=101,
                              direction="extension")
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.LOST_CONTACT
    k = int(res.fail_index)
    assert 1 < k < scene.n
    assert float(res.p[k - 1]) < 100e3


def test_complete_curve_is_ok_and_finite(params):
    scene = models.make_scene("drained_triaxial", 100.0, 0.8, n=51)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.OK and int(res.fail_index) == scene.n
    assert np.isnan(float(res.fail_eps_a))
    for x in (res.q, res.p, res.eps_v, res.e, res.T_g):
        assert np.all(np.isfinite(np.asarray(x)))
    # total strains and density agree: eps_v = ln(rho/rho0) is integrated independently
    # of eps_a through mass conservation
    assert float(res.eps_v[-1]) > 0.01


def test_gradient_of_failed_curve_is_finite_under_a_mask(params):
    scene = models.make_scene("undrained_triaxial", 100.0, 0.8, eps_a_max=0.2, n=51)

    def loss(B0):
        r = models.simulate(params._replace(B0=B0), scene)
        return jnp.sum(jnp.where(r.valid, r.q, 0.0) ** 2)

    g = jax.grad(loss)(params.B0)
    assert np.isfinite(float(g))
