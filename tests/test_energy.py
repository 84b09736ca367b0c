"""The energy and its AD derivatives against closed forms and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import models
from models import energy

from . import reference


def triaxial_u(Delta, ratio):
    """Principal strain with -u_ll = Delta and u_s/Delta = ratio, axial more compressed."""
    # u = diag(u_r, u_r, u_a): u_s^2 = (2/3) (u_r - u_a)^2
    d = ratio * Delta / np.sqrt(2.0 / 3.0)
    u_a = (-Delta - 2 * d) / 3.0
    return jnp.array([u_a + d, u_a + d, u_a])


@pytest.mark.parametrize(("xi", "n_D"), [(5.0 / 3.0, 0.5), (1.0, 0.5), (3.0, 0.5),
                                         (5.0 / 3.0, 0.25), (5.0 / 3.0, 1.0), (5.0 / 3.0, 2.0)])
@pytest.mark.parametrize("Delta", [1e-4, 2e-3])
def test_convexity_lost_exactly_at_sqrt_2xi(xi, n_D, Delta):
    """At `u_s/Delta = sqrt(2 xi)` for the seed's energy; `sqrt(xi/n_D)` with the exponent
    `n_D` (models/variants/hardening_nd.py)."""
    p = models.make_params({"xi": xi, "n_D": n_D})
    rho = 1500.0
    edge = np.sqrt(xi / n_D)
    inside = energy.min_stiffness_eigenvalue(triaxial_u(Delta, edge * 0.999), rho, p)
    outside = energy.min_stiffness_eigenvalue(triaxial_u(Delta, edge * 1.001), rho, p)
    assert inside > 0 > outside
    # a general (non-principal) shear state: the criterion depends on u_s/Delta only
    dev = np.array([[0.3, 0.5, -0.2], [0.5, -0.1, 0.4], [-0.2, 0.4, -0.2]])
    dev = dev / np.sqrt(np.sum(dev**2))
    for f, sign in ((0.999, 1), (1.001, -1)):
        u = -Delta / 3 * np.eye(3) + f * edge * Delta * dev
        assert sign * energy.min_stiffness_eigenvalue(jnp.asarray(u), rho, p) > 0


def test_principal_min_eigenvalue_matches_full_eigensolve(params):
    rng = np.random.default_rng(0)
    for _ in range(20):
        Delta = 10 ** rng.uniform(-5, -2.5)
        u = triaxial_u(Delta, rng.uniform(0, 2.5)) * (1 + 0 * Delta)
        u = u.at[1].add(rng.normal() * 1e-2 * Delta)  # break the triaxial symmetry too
        full = energy.min_stiffness_eigenvalue(u, 1500.0, params)
        fast = energy.min_stiffness_eigenvalue_principal(u, 1500.0, params)
        np.testing.assert_allclose(fast, full, rtol=1e-9, atol=1e-9 * abs(float(full)))


@pytest.mark.parametrize(("xi", "n_D"), [(5.0 / 3.0, 0.5), (2.5, 0.5), (5.0 / 3.0, 0.25),
                                         (5.0 / 3.0, 1.0), (5.0 / 3.0, 2.0)])
def test_stress_ratio_at_the_convexity_edge(xi, n_D):
    """In triaxial compression q/p reaches sqrt(3/xi) at the edge; pi_s/P = sqrt(2/xi).
    With the exponent `n_D`: sqrt(3/(2 xi n_D)) and 1/sqrt(xi n_D), the largest ratios."""
    p = models.make_params({"xi": xi, "n_D": n_D})
    edge = np.sqrt(xi / n_D)
    u = triaxial_u(1e-3, edge)
    pi = energy.elastic_stress(u, 1500.0, p)
    P = jnp.sum(pi) / 3
    q = pi[2] - pi[0]
    np.testing.assert_allclose(q / P, np.sqrt(3 / (2 * xi * n_D)), rtol=1e-10)
    pi_s = jnp.sqrt(jnp.sum((pi - P) ** 2))
    np.testing.assert_allclose(pi_s / P, 1 / np.sqrt(xi * n_D), rtol=1e-10)
    for f in (0.9, 1.1):  # the maximum of q/p along the ray
        pi_f = energy.elastic_stress(triaxial_u(1e-3, f * edge), 1500.0, p)
        assert float((pi_f[2] - pi_f[0]) / (jnp.sum(pi_f) / 3)) < float(q / P)


@pytest.mark.parametrize("n_D", [0.5, 0.25, 1.0, 2.0])
def test_stress_equals_closed_form(params, n_D):
    """Against the closed form written in tests/reference.py, for the seed's energy and
    for the exponent `n_D` of models/variants/hardening_nd.py."""
    params = params._replace(n_D=n_D)
    P = params.to_dict()
    rng = np.random.default_rng(1)
    for _ in range(10):
        Delta, ratio = 10 ** rng.uniform(-5, -2), rng.uniform(-1.5, 1.5)
        rho = rng.uniform(1300, 1600)
        # ratio < 0 is extension (axial less compressed than radial)
        s = ratio * Delta / np.sqrt(6)
        u = jnp.array([-Delta / 3 + s, -Delta / 3 + s, -Delta / 3 - 2 * s])
        pi = energy.elastic_stress(u, rho, params)
        pr, pa = reference.pi_closed(float(u[0]), float(u[2]), rho, P)
        np.testing.assert_allclose([pi[0], pi[1], pi[2]], [pr, pr, pa], rtol=1e-11)


def test_stiffness_equals_finite_difference_of_stress(params):
    u = triaxial_u(1e-3, 0.8)
    M = energy.stiffness(u, 1500.0, params)
    h = 1e-9
    for j in range(3):
        e = jnp.zeros(3).at[j].set(h)
        fd = -(energy.elastic_stress(u + e, 1500.0, params)
               - energy.elastic_stress(u - e, 1500.0, params)) / (2 * h)
        np.testing.assert_allclose(M[:, j], fd, rtol=1e-6)


def test_cap_factor_limits():
    base = {"k1": 1e-5, "k2": 0.0, "k3": 0.0, "Delta1": 1e-4}  # Delta0 = 1.5e-2 at rho 1500
    p = models.make_params(base)
    u_small = triaxial_u(1e-4, 0.5)
    w_cap = energy.w1_diag(u_small, 1500.0, p, use_C=True)
    w_nocap = energy.w1_diag(u_small, 1500.0, p, use_C=False)
    np.testing.assert_allclose(w_cap, w_nocap, rtol=1e-12)  # Delta << Delta0: C = 1
    u_big = triaxial_u(3e-2, 0.5)
    assert energy.w1_diag(u_big, 1500.0, p, use_C=True) < 1e-30 * energy.w1_diag(u_big, 1500.0, p)
    # the cap destroys convexity near Delta0 (virgin consolidation)
    assert energy.min_stiffness_eigenvalue(triaxial_u(1.5e-2, 0.0), 1500.0, p, True) < 0


@pytest.mark.parametrize("a", [0.1, 0.3])
def test_P_T_from_energy_equals_den11(a):
    p = models.make_params({"a": a, "b0": 0.7})
    for rho in (1300.0, 1550.0):
        T_g = 3e-4
        closed = (a * rho * 0.7 * T_g**2 * (1 - rho / float(p.rho_cp)) ** (a - 1)
                  * rho / (2 * float(p.rho_cp)))
        np.testing.assert_allclose(energy.P_T(T_g, rho, p, a), closed, rtol=1e-12)
    assert abs(energy.P_T(T_g, 1500.0, p, 0.0)) < 1e-12 * closed


def test_no_nan_in_tension(params):
    u = jnp.array([1e-4, 1e-4, 1e-4])  # Delta < 0
    assert energy.w1_diag(u, 1500.0, params) == 0.0
    g = jax.grad(energy.w1_diag)(u, 1500.0, params)
    assert np.all(np.isfinite(g))


def test_principal_energy_equals_tensor_energy(params):
    u = jnp.array([-4e-4, -4e-4, -9e-4])
    np.testing.assert_allclose(energy.w1_diag(u, 1500.0, params),
                               energy.w1(jnp.diag(u), 1500.0, params), rtol=1e-14)


@pytest.mark.parametrize("use_C", [False, True])
def test_principal_response_matches_the_tensor_hessian(use_C):
    """`pi`, `M`, `G` and `d pi/d rho`, assembled from the invariant derivatives, against
    AD of the energy as a function of the whole strain tensor (Mandel Hessian) and central
    differences in the density."""
    p = models.make_params({"k1": 2e-5, "k2": 0.5, "k3": 0.0, "Delta1": 2e-3})
    rng = np.random.default_rng(3)
    for _ in range(8):
        Delta = 10 ** rng.uniform(-4, -2.5)
        u = triaxial_u(Delta, rng.uniform(0, 2.0)).at[1].add(rng.normal() * 0.1 * Delta)
        rho = rng.uniform(1400, 1600)
        r = energy.principal_response(u, rho, p, use_C)
        H = energy.stiffness_mandel(jnp.diag(u), rho, p, use_C)
        scale = float(jnp.max(jnp.abs(H)))
        np.testing.assert_allclose(r.M, H[:3, :3], atol=1e-12 * scale)
        np.testing.assert_allclose(r.G, jnp.diagonal(H)[3:], atol=1e-12 * scale)
        np.testing.assert_allclose(r.pi, -jax.grad(energy.w1)(jnp.diag(u), rho, p, use_C)
                                   .diagonal(), rtol=1e-12)
        h = 1e-3
        fd = (energy.elastic_stress(u, rho + h, p, use_C)
              - energy.elastic_stress(u, rho - h, p, use_C)) / (2 * h)
        np.testing.assert_allclose(r.dpi_drho, fd, rtol=1e-6)


def test_axisymmetric_min_eigenvalue_matches_full_eigensolve(params):
    rng = np.random.default_rng(5)
    for _ in range(20):
        u = triaxial_u(10 ** rng.uniform(-5, -2.5), rng.uniform(0, 2.5))
        full = energy.min_stiffness_eigenvalue(u, 1500.0, params)
        fast = energy.min_eigenvalue_axisymmetric(energy.principal_response(u, 1500.0, params))
        np.testing.assert_allclose(fast, full, rtol=1e-12, atol=1e-12 * abs(float(full)))


def test_seed_energy_at_the_hertz_exponent(params):
    """`n_D = 1/2` is the seed's `B sqrt(Delta)(2 Delta^2/5 + u_s^2/xi)` (den2), and `B0`
    is the stress scale at `Delta_r` whatever `n_D`: at `Delta = Delta_r` every exponent
    gives the same isotropic stress."""
    rng = np.random.default_rng(11)
    for _ in range(10):
        D, us2, rho = 10 ** rng.uniform(-5, -2), 10 ** rng.uniform(-9, -5), rng.uniform(1300, 1600)
        B = float(params.B0 * energy.B1(rho, params))
        seed = B * np.sqrt(D) * (0.4 * D * D + us2 / float(params.xi))
        for exponent, n_D in ((True, 0.5), (False, 9.0)):  # without the factor, n_D unread
            np.testing.assert_allclose(
                energy.w1_of_invariants(D, us2, rho, params._replace(n_D=n_D),
                                        exponent=exponent), seed, rtol=1e-14)
        # and so are the derivatives the integrator assembles pi and M from
        u = jnp.asarray(triaxial_u(D, rng.uniform(0, 1.5)))
        general = energy.principal_response(u, rho, params)
        seed_r = energy.principal_response(u, rho, params, exponent=False)
        for a, b in zip(general, seed_r, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-13 * float(jnp.max(jnp.abs(a))))
    u = -energy.DELTA_REF / 3 * jnp.ones(3)
    P = [float(jnp.sum(energy.elastic_stress(u, 1500.0, params._replace(n_D=n))) / 3)
         for n in (0.5, 1.0, 2.0)]
    np.testing.assert_allclose(P, P[0], rtol=1e-13)
