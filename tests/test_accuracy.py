"""Work-precision machinery: the error formulas, the Pareto front, and the solvers'
convergence (RK4's fourth order, adaptive tolerances), on cheap scenes."""

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import models
from pipeline.studies import accuracy as A


def _res(q, p, eps_v, eps_a, status=0, valid=None):
    n = len(q)
    return SimpleNamespace(q=np.array(q, float), p=np.array(p, float),
                           eps_v=np.array(eps_v, float), eps_a=np.array(eps_a, float),
                           status=status, valid=np.ones(n, bool) if valid is None else valid)


def test_errors_formulas_and_observed_channels():
    ref = _res([0, 100, 200], [100, 133, 167], [0, 1e-3, 2e-3], [0, 0.01, 0.02])
    res = _res([0, 101, 199], [100, 133, 168], [0, 1e-3 + 3e-6, 2e-3], [0, 0.01, 0.02])
    e = A.errors(res, ref, "drained_triaxial")
    assert e["err_q_rel"] == pytest.approx(1 / 200)
    assert e["err_p_rel"] == pytest.approx(1 / 167)
    assert e["err_epsv_abs"] == pytest.approx(3e-6)
    # drained observes q and eps_v: the larger of 0.005/1e-4 and 3e-6/1e-5
    assert e["err_norm"] == pytest.approx(max(0.005 / A.TARGET_STRESS_REL, 0.3))
    # isotropic compression observes p only
    assert A.errors(res, ref, "isotropic_compression")["err_norm"] == pytest.approx(
        (1 / 167) / A.TARGET_STRESS_REL)
    # a failed curve has no error, and invalid points are not compared
    assert np.isnan(A.errors(_res([0, 1, 2], [1, 1, 1], [0, 0, 0], [0, 0, 0], status=3),
                             ref, "drained_triaxial")["err_norm"])
    res.valid = np.array([True, False, True])
    assert A.errors(res, ref, "drained_triaxial")["err_q_rel"] == pytest.approx(1 / 200)


def test_pareto_front_and_recommendation():
    df = pd.DataFrame({
        "scene": ["a"] * 4 + ["b"] * 2,
        "time_s": [1.0, 2.0, 3.0, 4.0, 1.0, 2.0],
        "err_norm": [5.0, 0.5, 0.8, 0.1, 2.0, 3.0],
        "err_norm_self": [5.0, 0.5, 0.8, 0.1, 0.5, 0.5],
        "model_terms": ["t"] * 6, "solver": ["s"] * 6, "rtol": [1e-3] * 6,
        "substeps": [np.nan] * 6, "is_default": [False, False, True, False, True, False],
    })
    assert list(A.pareto(df)) == [True, True, False, True, True, False]
    rec = A.recommend(df).set_index("scene")
    assert rec.loc["a", "its_time_s"] == 2.0  # the cheapest with both errors in target
    assert rec.loc["a", "default_time_s"] == 3.0
    # scene b: the solver error meets its target and the model error is within 10x
    assert rec.loc["b", "its_time_s"] == 1.0


@pytest.fixture(scope="module")
def undrained():
    runner = A.Runner(models.default_params())
    terms = models.DEFAULT_TERMS["undrained_triaxial"]
    scene = A.build_scene("undrained", terms)
    ref, _ = runner(scene, A._tight("default", terms))
    return runner, scene, ref


def test_rk4_is_fourth_order(undrained):
    runner, scene, ref = undrained
    err = [A.errors(runner(scene, A.Setting("d", scene.terms, "rk4", substeps=k))[0], ref,
                    scene.kind)["err_q_rel"] for k in (1, 2)]
    assert 8.0 < err[0] / err[1] < 32.0  # halving the step: 2^4 = 16


def test_traced_tolerance_is_the_solver_tolerance(undrained):
    runner, scene, ref = undrained
    res, _ = runner(scene, A.Setting("d", scene.terms, "tsit5", 1e-6))
    direct = models.simulate(models.default_params(), scene,
                             models.SolverConfig("tsit5", rtol=1e-6, atol=1e-9))
    np.testing.assert_allclose(np.asarray(res.q), np.asarray(direct.q), rtol=1e-12, atol=1e-9)
    loose, tight = (A.errors(runner(scene, A.Setting("d", scene.terms, "tsit5", r))[0], ref,
                             scene.kind)["err_q_rel"] for r in (1e-4, 1e-8))
    assert tight < 1e-2 * loose


def test_fixed_step_implicit_solver_converges():
    """Kvaerno5 with fixed steps on the stiff dynamic-T_g equation (it returned NaN with
    the chord root finder: full Newton now)."""
    p = models.default_params()
    terms = A.full_terms("undrained_triaxial")
    scene = A.build_scene("undrained", terms)
    ref = models.simulate(p, scene, models.SolverConfig("kvaerno5", rtol=1e-10, atol=1e-13))
    errs = []
    for k in (1, 4):
        r = models.simulate(p, scene, models.SolverConfig("kvaerno5-fixed", rtol=1e-8,
                                                          atol=1e-11, substeps=k))
        assert int(r.status) == models.Status.OK
        errs.append(A.errors(r, ref, scene.kind)["err_q_rel"])
    assert errs[1] < errs[0] / 4
