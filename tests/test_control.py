"""The mixed control with stationary `T_g` in closed form (`control.solve_stationary`):
its rates satisfy the control as the integrator's rate equations state it, its
determinant has the sign of the full Jacobian, and the structure it relies on holds for
every variant."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import models
from models import rates, transport
from models.control import elastic_stress_part, solve_velocity
from models.scenes import expand
from models.variants import VARIANTS, get_variant

from .test_variants import _params, _random_states, _terms

MODELS = ("seed", "alpha1", "hardening_nD", "lode_saturation_nD_stable")


def _setup(model: str, direction: str):
    scene = models.make_scene("drained_triaxial", 100.0, 0.7, direction=direction, n=11,
                              terms=_terms(model, P_T=False, viscous=False))
    return _params(model), scene


def _radial_residual(v_r, u, rho, p, scene, t=0.0):
    """The drained control on the radial stress, written from the rate equations: the
    rate of `sigma^s_r` along the state rates (a forward derivative of the stress), with
    n9's `T_g` of the rates, minus the program's rate and its drift term."""
    v_a = scene.prescribed_rate(t)[1]
    v = jnp.stack([v_r, v_r, v_a])
    T_g = transport.Tg_stationary(v, p)
    du = rates.elastic_strain_rate(u, v, rho, T_g, p, scene.terms)
    drho = rates.density_rate(rho, v)
    sig, dsig = jax.jvp(lambda u_, r_: elastic_stress_part(u_, r_, p, scene.terms), (u, rho),
                        (du, drho))
    target, target_rate = scene.program.target_and_rate(t)
    return dsig[0] - target_rate[0] - (target[0] - sig[0]) / scene.drift_time


@pytest.mark.parametrize("direction", ["compression", "extension"])
@pytest.mark.parametrize("model", MODELS)
def test_closed_form_rates_are_the_root_of_the_control(model, direction):
    """At random convex states the closed form's radial rate agrees with a bracketed root
    (brentq) of the control's residual to 1e-9 relative, and its `det` has the sign of
    the residual's slope there (the full Jacobian, `T_g(v)` included)."""
    p, scene = _setup(model, direction)
    us, rhos, _ = _random_states(np.random.default_rng(3), k=12)
    f = jax.jit(lambda v_r, u, rho: _radial_residual(v_r, u, rho, p, scene))
    solve = jax.jit(lambda u, rho: solve_velocity(0.0, u, rho, None, p, scene))
    v_a = float(scene.prescribed_rate(0.0)[1])
    checked = 0
    for u, rho in zip(us, rhos, strict=True):
        v2, T_g, step, det, folded = solve(jnp.asarray(u), rho)
        if bool(folded):
            continue
        v_r = float(v2[0])
        assert float(step) == 0.0
        np.testing.assert_allclose(float(v2[1]), v_a, rtol=1e-14)
        np.testing.assert_allclose(float(T_g), float(transport.Tg_stationary(
            jnp.stack([v2[0], v2[0], v2[1]]), p)), rtol=1e-12)
        g = lambda x, u=u, rho=rho: float(f(x, jnp.asarray(u), rho))  # noqa: E731
        w = 1e-3 * max(abs(v_r), abs(v_a))
        assert g(v_r - w) * g(v_r + w) < 0, "no sign change of the residual about the root"
        root = brentq(g, v_r - w, v_r + w, xtol=1e-14 * abs(v_a), rtol=1e-14)
        np.testing.assert_allclose(v_r, root, rtol=1e-9, atol=1e-9 * abs(v_a))
        slope = (g(v_r + w) - g(v_r - w)) / (2 * w)
        assert np.sign(slope) == np.sign(float(det))
        checked += 1
    assert checked >= 8


def test_no_rates_is_folded():
    """A control with no rates (the relaxation driven by `|v_s|` outweighs the elastic
    stiffness: `lambda1` 1e4 times the default at the isotropic start) is reported as
    folded with no step to use, and the residual indeed keeps one sign on a wide grid."""
    p, scene = _setup("seed", "compression")
    p = p._replace(lambda1=p.lambda1 * 1e4)
    D0 = float(models.integrate.initial_Delta(p, scene))
    u = -D0 / 3.0 * jnp.ones(3)
    v2, _, step, _, folded = solve_velocity(0.0, u, scene.rho0, None, p, scene)
    assert bool(folded) and not np.isfinite(float(step))
    assert np.all(np.isfinite(np.asarray(v2)))
    v_a = float(scene.prescribed_rate(0.0)[1])
    grid = v_a + abs(v_a) * np.linspace(-50.0, 50.0, 401)
    r = jax.vmap(lambda x: _radial_residual(x, u, scene.rho0, p, scene))(jnp.asarray(grid))
    assert np.all(np.asarray(r) > 0) or np.all(np.asarray(r) < 0)


@pytest.mark.parametrize("model", list(VARIANTS))
def test_relaxation_is_proportional_to_Tg_and_the_strain_rate_linear(model):
    """What the closed form needs of a variant (models/variants/base.py): `1/tau` and
    `1/tau1` are `T_g` times functions of the state, and the reversible strain rate is
    linear in `v`."""
    p = _params(model)
    var = get_variant(model)
    us, rhos, Ts = _random_states(np.random.default_rng(5), k=10)
    rng = np.random.default_rng(6)
    for u, rho, T in zip(us, rhos, Ts, strict=True):
        u = jnp.asarray(u)
        one = np.asarray(var.relaxation(u, rho, T, p))
        np.testing.assert_allclose(np.asarray(var.relaxation(u, rho, 3.0 * T, p)), 3.0 * one,
                                   rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(var.relaxation(u, rho, 0.0, p)), 0.0)
        a, b = (jnp.asarray(expand(jnp.asarray(rng.normal(size=2)))) for _ in range(2))
        lin = var.strain_rate(u, 2.0 * a - b, rho, p)
        np.testing.assert_allclose(np.asarray(lin), np.asarray(
            2.0 * var.strain_rate(u, a, rho, p) - var.strain_rate(u, b, rho, p)),
            rtol=1e-12, atol=1e-18)
