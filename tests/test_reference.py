"""The JAX integrator against the independent SciPy reference (tests/reference.py)."""

import numpy as np
import pytest

import models
from models.terms import Terms

from . import reference

REDUCED = Terms(Tg="stationary", P_T=False, viscous=False)
CASES = [
    ("drained_triaxial", 100.0, 0.80, 0.10),
    ("drained_triaxial", 300.0, 0.70, 0.05),
    ("undrained_triaxial", 300.0, 0.80, 0.01),
]
SOLVERS = [
    models.SolverConfig("rk4", substeps=16),
    models.SolverConfig("tsit5", rtol=1e-10, atol=1e-13),
]


@pytest.mark.parametrize(("kind", "p0", "e0", "eps_max"), CASES)
def test_agrees_with_scipy_radau(params, kind, p0, e0, eps_max):
    P = params.to_dict()
    n = 41
    eps_a, eps_v, q = reference.run(P, kind, p0 * 1e3, e0, 2650.0, 1e-5, eps_max, n)
    # the curve is not trivial: shear stress and (for drained) volume change developed
    assert np.max(q) > 0.3 * p0 * 1e3
    if kind == "drained_triaxial":
        assert np.max(np.abs(eps_v)) > 1e-3
    scene = models.make_scene(kind, p0, e0, axial_rate=1e-5, eps_a_max=eps_max, n=n,
                              terms=REDUCED)
    for solver in SOLVERS:
        res = models.simulate(params, scene, solver)
        assert models.Status(int(res.status)) == models.Status.OK, solver.name
        np.testing.assert_allclose(np.asarray(res.eps_a), eps_a, rtol=0, atol=1e-12)
        err_q = np.max(np.abs(np.asarray(res.q) - q)) / np.max(np.abs(q))
        err_v = np.max(np.abs(np.asarray(res.eps_v) - eps_v))
        assert err_q <= 1e-6, (solver.name, err_q)
        assert err_v <= 1e-8, (solver.name, err_v)
