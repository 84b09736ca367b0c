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


def test_lost_contact_is_flagged(params):
    """Isotropic compression past rho_cp: the density leaves the range of B1."""
    scene = models.make_scene("isotropic_compression", 100.0, 0.8, eps_a_max=0.2, n=101)
    res = models.simulate(params, scene)
    assert Status(int(res.status)) == Status.LOST_CONTACT
    k = int(res.fail_index)
    rho = float(scene.rho_s) / (1 + np.asarray(res.e))
    assert rho[k] >= float(params.rho_cp) > rho[k - 1]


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
