"""Reverse-mode gradients through every offered solver against central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import models
from models.params import stack_params
from models.terms import Terms

NAMES = ("B0", "alpha", "lambda_", "lambda1", "xi")
STATIONARY = models.make_scene("drained_triaxial", 100.0, 0.8, eps_a_max=0.05, n=11)
DYNAMIC = models.make_scene("drained_triaxial", 100.0, 0.8, eps_a_max=0.05, n=11,
                            terms=Terms(Tg="dynamic"))
CASES = {
    "rk4-stationary": (STATIONARY, models.SolverConfig("rk4")),
    "tsit5-stationary": (STATIONARY, models.SolverConfig("tsit5", rtol=1e-10, atol=1e-12)),
    "kvaerno5-dynamic": (DYNAMIC, models.SolverConfig("kvaerno5", rtol=1e-10, atol=1e-12)),
}


def curve_loss(scene, solver, params):
    def loss(logs):
        p = params._replace(**{k: getattr(params, k) * jnp.exp(logs[i])
                               for i, k in enumerate(NAMES)})
        r = models.simulate(p, scene, solver)
        return jnp.sum((r.q / 1e5) ** 2) + jnp.sum((100 * r.eps_v) ** 2)

    return loss


@pytest.mark.parametrize("case", list(CASES))
def test_gradient_matches_central_differences(params, case):
    scene, solver = CASES[case]
    loss = curve_loss(scene, solver, params)
    x = jnp.zeros(len(NAMES))
    g = np.asarray(jax.grad(loss)(x))
    f = jax.jit(loss)

    def central(h):
        return np.array([(f(x.at[i].set(h)) - f(x.at[i].set(-h))) / (2 * h)
                         for i in range(len(NAMES))])

    if solver.fixed:
        fd = central(1e-5)
    else:
        # adaptive solvers: the accepted step sequence changes with the parameters, which
        # puts noise of ~1e-9 absolute on the loss, too much for h = 1e-5; Richardson's
        # extrapolation of h = 2e-3 and 1e-3 has truncation error O(h^4) instead
        fd = (4 * central(1e-3) - central(2e-3)) / 3
    assert np.all(np.abs(fd) > 1e-3)  # every parameter matters for this loss
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))


def test_explicit_solver_on_stiff_scene_is_refused(params):
    for name in ("rk4", "tsit5"):
        with pytest.raises(ValueError, match="explicit"):
            models.simulate(params, DYNAMIC, models.SolverConfig(name))


def test_vmap_over_parameter_sets_equals_single_runs(params):
    sets = [params._replace(B0=params.B0 * s, lambda_=params.lambda_ / s)
            for s in (0.8, 1.0, 1.3)]
    res = jax.vmap(lambda p: models.simulate(p, STATIONARY))(stack_params(sets))
    for i, p in enumerate(sets):
        one = models.simulate(p, STATIONARY)
        np.testing.assert_allclose(res.q[i], one.q, rtol=1e-12)
        np.testing.assert_allclose(res.eps_v[i], one.eps_v, rtol=1e-12, atol=1e-15)
    assert res.status.shape == (3,)
    assert float(jnp.max(jnp.abs(res.q[0] - res.q[2]))) > 1e3  # the batch members differ
