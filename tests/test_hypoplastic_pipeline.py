"""Hypoplasticity through the pipeline: `gsh simulate --model hypoplastic`, jobs, job init,
the likelihood's coordinates, and the seed's Fig 1 responses against closed forms."""

import json
import math

import numpy as np
import pandas as pd
import pytest

import models
from models import hypoplastic as H
from pipeline.calibration.job import parse_job
from pipeline.cli import main
from pipeline.io import UserError

from . import reference, reference_hypo
from .test_schema_jobinit import ROWS, _table

SCENE = {"kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "axial_rate": 1e-5,
         "eps_a_max": 0.05, "n": 11}


def _simulate(tmp_path, params, scene=SCENE):
    (tmp_path / "s.json").write_text(json.dumps(scene))
    (tmp_path / "p.json").write_text(json.dumps(params))
    out = tmp_path / "out.csv"
    rc = main(["simulate", "--scene", str(tmp_path / "s.json"), "--params",
               str(tmp_path / "p.json"), "--out", str(out), "--model", "hypoplastic"])
    return rc, out


def test_simulate_cli_writes_a_hypoplastic_curve(tmp_path, capsys):
    rc, out = _simulate(tmp_path, {"phi_c": 30.0})
    assert rc == 0, capsys.readouterr().err
    df = pd.read_csv(out)
    assert list(df.columns) == ["eps_a", "eps_v", "q_kpa", "p_kpa", "e", "t_s"]
    ref = models.simulate(H.make_hypo_params({"phi_c": 30.0}), models.make_scene(
        "drained_triaxial", 100.0, 0.8, eps_a_max=0.05, n=11, model="hypoplastic"))
    np.testing.assert_allclose(df.q_kpa, np.asarray(ref.q) / 1e3, rtol=1e-8)


@pytest.mark.parametrize(("params", "scene", "message"), [
    ({"B0": 4e9}, SCENE, "unknown parameter 'B0'"),
    ({"e_d0": 1.2}, SCENE, "e_d0 < e_c0 < e_i0"),
    ({}, {**SCENE, "e0": 1.3}, "outside the hypoplastic bounds"),
])
def test_simulate_cli_names_the_cause(tmp_path, capsys, params, scene, message):
    rc, out = _simulate(tmp_path, params, scene)
    err = capsys.readouterr().err
    assert rc != 0 and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_job_init_and_parse_a_hypoplastic_job(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.calibration.jobinit import init_job

    out = init_job(_table(tmp_path, ROWS), "hypoplastic", tmp_path / "h.toml",
                   e_min=0.70, e_max=1.10)
    job = load_job(out)
    assert job.model == "hypoplastic" and set(job.free) == set(H.REGISTRY)
    # the index void ratios are prior centres, not fixed values
    assert job.fixed == {}
    assert job.priors["e_d0"]["loc"] == 0.70 and job.priors["e_c0"]["loc"] == 1.10
    assert job.priors["e_i0"]["loc"] == pytest.approx(1.265)
    prob = build_problem(job)
    from models.likelihood import constrain

    z = {n: prob.spec.priors[n].loc for n in prob.spec.free}
    values = constrain(prob.spec, z, prob.base)
    for n in ("e_d0", "e_c0", "e_i0", "phi_c"):  # each coordinate maps back to its centre
        assert float(values[n]) == pytest.approx(job.priors[n]["loc"], rel=1e-12)
    # Bauer's order holds for any point of the e_d0 / e_i0 coordinates
    z2 = {**z, "e_d0": 8.0, "e_i0": -8.0}
    v2 = constrain(prob.spec, z2, prob.base)
    assert float(v2["e_d0"]) < float(v2["e_c0"]) < float(v2["e_i0"])


def _bauer(e_x0, h_s, n, p0):
    """A limit void ratio (`e_d`, `e_c`, `e_i`) at `p0` [Pa] by Bauer's law from its value
    at `p = 0`, written out here (not `H`'s)."""
    return e_x0 * math.exp(-((3.0 * p0 / h_s) ** n))


def _wide_draws(tmp_path, seed: int, count: int = 200):
    """A hypoplastic job of the three KFS tests (one held out) and `count` points of its
    sampling coordinates at three times the prior widths: yields `(spec, states, z, v)`,
    `states` the tests' `(e0, p0 [Pa])`, `v` the canonical values of `z`."""
    from models.likelihood import constrain
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.calibration.jobinit import init_job

    job = load_job(init_job(_table(tmp_path, ROWS), "hypoplastic", tmp_path / "h.toml",
                            e_min=0.70, e_max=1.10))
    prob = build_problem(job)
    spec, states = prob.spec, [(t.e0, t.p0_kpa * 1e3) for t in (*job.tests, *job.holdout)]
    assert len(spec.initial_states) == 3  # the held-out dense test bounds it too
    rng = np.random.default_rng(seed)
    for _ in range(count):
        z = {n: spec.priors[n].loc + 3.0 * spec.priors[n].scale * rng.standard_normal()
             for n in spec.free}
        yield spec, states, z, {k: float(x) for k, x in constrain(spec, z, prob.base).items()}


def _lines_through(states, v):
    """Each test's `e0 exp((3 p0/h_s)^n)`, Bauer's law written out here."""
    return [e0 * math.exp((3.0 * p0 / v["h_s"]) ** v["n"]) for e0, p0 in states]


def test_e_d0_is_sampled_below_every_tests_densest_state(tmp_path):
    """Any point of the coordinates puts every test, held out too, looser than Bauer's
    `e_d(p0)` and `e_d0 < e_c0`; the bound is the true one (draws come within 1e-3 of
    it), and the coordinate is invertible."""
    from models.likelihood import to_coordinate

    closest = 0.0
    for spec, states, z, v in _wide_draws(tmp_path, 3):
        top = min(v["e_c0"], *_lines_through(states, v))
        for e0, p0 in states:
            assert _bauer(v["e_d0"], v["h_s"], v["n"], p0) < e0
        assert v["e_d0"] < v["e_c0"]
        closest = max(closest, v["e_d0"] / top)
        back = to_coordinate("e_d0", v["e_d0"], spec.free, v, "hypoplastic", None,
                             spec.initial_states)
        assert back == pytest.approx(float(z["e_d0"]), abs=1e-6)
    assert closest > 0.999


def test_e_i0_is_sampled_above_every_tests_loosest_state(tmp_path):
    """Any point of the coordinates puts every test, held out too, denser than Bauer's
    `e_i(p0)` and `e_c0 < e_i0`; the smooth bound lies above the plain maximum by no more
    than `s log(1 + tests)`, draws come within 0.5 % of it, and the coordinate inverts."""
    from models.likelihood import LOOSEST_SMOOTHING, loosest_bottom, to_coordinate

    closest, tests_looser_than_e_c0 = math.inf, 0
    for spec, states, z, v in _wide_draws(tmp_path, 4):
        plain = max(v["e_c0"], *_lines_through(states, v))
        tests_looser_than_e_c0 += plain > v["e_c0"]
        for e0, p0 in states:
            assert e0 < _bauer(v["e_i0"], v["h_s"], v["n"], p0)
        assert v["e_c0"] < v["e_i0"]
        bottom = float(loosest_bottom(v["e_c0"], v["h_s"], v["n"], spec.initial_states))
        assert plain <= bottom <= plain * math.exp(LOOSEST_SMOOTHING * math.log(4))
        closest = min(closest, v["e_i0"] / bottom)
        back = to_coordinate("e_i0", v["e_i0"], spec.free, v, "hypoplastic", None,
                             spec.initial_states)
        assert back == pytest.approx(float(z["e_i0"]), abs=1e-6)
    assert closest < 1.005
    assert 0 < tests_looser_than_e_c0 < 200  # both sides of the maximum were drawn


def test_the_e_i0_bound_is_smooth_where_e_c0_and_a_test_cross():
    """With one test, `log e_bottom` is `s log(exp(x/s) + exp(y/s))` of `x = log e_c0`,
    `y = log b`: its derivative in `x` is the logistic weight `1/(1 + exp((y - x)/s))`,
    1/2 at the crossing, continuous, where the plain maximum jumps from 0 to 1."""
    import jax
    import jax.numpy as jnp

    from models.likelihood import LOOSEST_SMOOTHING as s
    from models.likelihood import loosest_bottom

    h_s, n, state = 2.5e9, 0.3, ((1.0, 100e3),)
    b = 1.0 * math.exp((3 * 100e3 / h_s) ** n)
    slope = jax.grad(lambda x: jnp.log(loosest_bottom(jnp.exp(x), h_s, n, state)))
    for d in (-3 * s, -0.1 * s, 0.0, 0.1 * s, 3 * s):
        x = math.log(b) + d
        want = 1.0 / (1.0 + math.exp(-d / s))
        assert float(slope(x)) == pytest.approx(want, rel=1e-9)
        bottom = float(loosest_bottom(math.exp(x), h_s, n, state))
        assert bottom == pytest.approx(
            math.exp(s * math.log(math.exp(x / s) + math.exp(math.log(b) / s))), rel=1e-12)


def test_a_prior_centre_of_e_i0_below_a_tests_loosest_state_names_the_test(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.calibration.jobinit import init_job

    job = load_job(init_job(_table(tmp_path, ROWS), "hypoplastic", tmp_path / "h.toml",
                            e_min=0.70, e_max=0.95))
    # the loose test (e0 0.9753 at 100 kPa) needs e_i0 above 0.9753 exp((3p0/h_s)^n) = 1.052
    # at the prior centres h_s = 4 GPa, n = 0.27; e_c0 = 0.95 lies below it
    job.priors["e_i0"]["loc"] = 1.0
    with pytest.raises(UserError, match=r"e_i0 = 1 must lie above 1.05.*test 'loose'"):
        build_problem(job)


def test_a_prior_centre_of_e_d0_above_a_tests_densest_state_names_the_test(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.calibration.jobinit import init_job

    # the held-out dense test (e0 0.6985 at 100 kPa) admits e_d0 < 0.6985 exp((3p0/h_s)^n)
    # = 0.754 at the prior centres h_s = 4 GPa, n = 0.27
    bound = 0.6985 * math.exp((3 * 100.4e3 / 4e9) ** 0.27)
    assert 0.75 < bound < 0.76
    job = load_job(init_job(_table(tmp_path, ROWS), "hypoplastic", tmp_path / "h.toml",
                            e_min=0.70, e_max=1.10))
    job.priors["e_d0"]["loc"] = 0.76  # as a user's edit of the file would set it
    with pytest.raises(UserError, match=r"e_d0 = 0.76 must lie in \(0, 0.75.*test 'dense'"):
        build_problem(job)


def test_the_e_d0_bound_is_where_the_dense_oedometer_test_starts_at_e_d(tmp_path):
    """The KFS dense oedometer test OE11 starts `densest` just above the coordinate's
    bound and solves just below it: the bound is the solver's wall (a -inf potential
    and 621 divergent transitions when `e_d0` was sampled as `logit(e_d0/e_c0)`)."""
    from models.integrate import default_solver
    from models.likelihood import densest_top
    from models.status import Status
    from pipeline.calibration.infer import build_problem, scene_of_test
    from pipeline.calibration.job import load_job

    from .test_schema_jobinit import KFS

    (tmp_path / "job.toml").write_text(
        '[job]\nmodel = "hypoplastic"\npoints = 11\n'
        f'[[tests]]\nname = "OE11"\nfile = "{KFS / "OE11.csv"}"\nkind = "oedometric"\n'
        'p0_kpa = 5.413\ne0 = 0.73478\n'
        '[params]\nfree = ["phi_c", "h_s", "n", "e_d0", "e_c0", "e_i0", "alpha", "beta"]\n')
    job = load_job(tmp_path / "job.toml")
    prob = build_problem(job)
    hp = H.make_hypo_params({"h_s": 2.5e9, "n": 0.22, "alpha": 1.7, "beta": 1.35,
                             "e_c0": 1.18, "e_i0": 1.26})
    top = float(densest_top(hp.e_c0, hp.h_s, hp.n, prob.spec.initial_states))
    assert top == pytest.approx(0.73478 * math.exp((3 * 5413 / 2.5e9) ** 0.22), rel=1e-12)
    scene = scene_of_test(job, job.tests[0], prob.base, prob.spec)[0]
    below = models.simulate(hp._replace(e_d0=top * (1 - 1e-6)), scene, default_solver(scene))
    above = models.simulate(hp._replace(e_d0=top * (1 + 1e-6)), scene, default_solver(scene))
    assert int(below.status) == Status.OK
    assert int(above.status) == Status.DENSEST and int(above.fail_index) == 0


def test_a_hypoplastic_job_refuses_gsh_parameters(tmp_path):
    doc = {"job": {"model": "hypoplastic"},
           "tests": [{"file": "x.csv", "kind": "drained_triaxial", "p0_kpa": 100, "e0": 0.8}],
           "params": {"free": ["B0"]}}
    with pytest.raises(UserError, match=r"unknown parameter 'B0' .*model 'hypoplastic' has phi_c"):
        parse_job(doc, tmp_path / "job.toml")


# --- the seed's Fig 1 ----------------------------------------------------------------------

def test_fig1_hypoplastic_isotropic_response_is_the_closed_form():
    """At an isotropic state a pure pressure increment gives d epsilon = 3 dP / K with
    the tangent of the tensor-form reference (tests/reference_hypo.py), solved here by
    bisection, and no shear strain."""
    from scipy.optimize import brentq

    from pipeline.studies import seed

    hp = H.make_hypo_params({})
    P, e = 150e3, 0.8
    R = seed.response("hypoplastic", hp, np.array([P, P]), e, np.array([math.pi / 2, -math.pi / 2]))
    for sign, (dg, de) in zip((1, -1), R, strict=True):
        def rate(d):
            return -reference_hypo.objective_rate(-P * np.eye(3), e, d * np.eye(3),
                                                  hp.to_dict())[0, 0] - sign * 1e3  # noqa: B023
        d = brentq(rate, -1e-3, 1e-3, xtol=1e-20)
        assert dg == pytest.approx(0.0, abs=1e-14)
        assert de == pytest.approx(-3 * d, rel=1e-9)
    # loading is softer than unloading: the |D| term of (hyp)
    assert abs(R[0, 1]) > abs(R[1, 1])


def test_fig1_gsh_without_relaxation_is_elastic():
    """With lambda = lambda1 = 0 GSH is elastic: the envelope is point-symmetric and the
    pure pressure response is the closed-form bulk stiffness of w1 (tests/reference.py)."""
    from pipeline.studies import seed

    p = models.make_params({"gamma0": 0.0, "lambda": 0.0, "lambda1": 0.0})
    P, e = 150e3, 0.8
    rho = 2650.0 / 1.8
    th = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    R = seed.response("gsh", p, np.array([P, P]), e, th)
    np.testing.assert_allclose(R[:4], -R[4:], rtol=1e-8, atol=1e-16)
    Pd = p.to_dict()
    one = 1 - Pd["alpha"]

    def pressure(Delta, rho_):
        pr, pa = reference.pi_closed(-Delta / 3, -Delta / 3, rho_, Pd)
        return one * (2 * pr + pa) / 3

    Delta = float(np.asarray(seed.gsh_elastic_state(p, np.array([P, P]), rho))[0]) * -3
    assert pressure(Delta, rho) == pytest.approx(P, rel=1e-9)
    h = 1e-7
    dP_dDelta = (pressure(Delta * (1 + h), rho) - pressure(Delta * (1 - h), rho)) / (2 * h * Delta)
    dP_drho = (pressure(Delta, rho * (1 + h)) - pressure(Delta, rho * (1 - h))) / (2 * h * rho)
    K = one * dP_dDelta + rho * dP_drho  # d Delta = (1-alpha) d eps, d rho = rho d eps
    assert R[2, 1] == pytest.approx(1e3 / K, rel=1e-6)  # theta = 90 deg: dP = 1 kPa
    assert R[2, 0] == pytest.approx(0.0, abs=1e-14)


def test_envelope_metrics_of_an_ellipse():
    from pipeline.studies import seed

    th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    R = np.stack([3 * np.cos(th), np.sin(th)], 1)
    m = seed.envelope_metrics(R)
    assert m["anisotropy"] == pytest.approx(3.0, rel=1e-6)
    assert m["centre_offset"] == pytest.approx(0.0, abs=1e-12)
    assert abs(m["angle_max_deg"]) in (0.0, 180.0)
    assert m["axis_ratio"] == pytest.approx(3.0, rel=1e-6)
    assert min(m["axis_deg"], 180 - m["axis_deg"]) == pytest.approx(0.0, abs=1e-9)



@pytest.mark.slow
def test_synthetic_hypoplastic_calibration_recovers_the_truth(tmp_path):
    """`gsh synth --model hypoplastic` then `gsh infer`: the 94 % intervals of the free
    parameters contain the values the curves were made with."""
    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import load_job

    truth = {"phi_c": 31.0, "h_s": 2.5e9, "n": 0.3, "e_d0": 0.65, "e_c0": 1.0,
             "e_i0": 1.15, "alpha": 0.2, "beta": 1.2}
    (tmp_path / "p.json").write_text(json.dumps(truth))
    scenes = []
    for p0, e0 in ((100.0, 0.70), (300.0, 0.85)):
        f = tmp_path / f"d{int(p0)}.json"
        f.write_text(json.dumps({"kind": "drained_triaxial", "p0_kpa": p0, "e0": e0,
                                 "eps_a_max": 0.2, "n": 41}))
        scenes.append(str(f))
    rc = main(["synth", "--model", "hypoplastic", "--params", str(tmp_path / "p.json"),
               "--scene", *scenes, "--out", str(tmp_path / "syn"), "--free", "phi_c,h_s,beta",
               "--noise-q-kpa", "3", "--noise-v", "5e-4"])
    assert rc == 0
    job = load_job(tmp_path / "syn" / "job.toml", output=tmp_path / "run")
    job.sampler.update(warmup=200, samples=200, map_starts=8, map_steps=50)
    run_job(job, progress=False)
    fitted = json.loads((tmp_path / "run" / "params_fitted.json").read_text())["parameters"]
    for name in ("phi_c", "h_s", "beta"):
        lo, hi = fitted[name]["hdi94"]
        assert lo <= truth[name] <= hi, (name, lo, hi)
    assert fitted["phi_c"]["hdi94"][1] - fitted["phi_c"]["hdi94"][0] < 2.0  # informative


def test_fig2_loop_shape_tells_the_patterns_apart():
    """0 reversals of e per cycle for a sawtooth (monotonic compaction), 2 for a coil,
    4 for a butterfly (two lobes per cycle)."""
    from pipeline.studies import seed

    t = np.linspace(0, 2 / seed.FREQUENCY, 401)
    w = 2 * np.pi * seed.FREQUENCY * t
    base = {"t_s": t, "eps_q_scaled": np.sin(w), "eps_1": -1e-6 * t, "eps_3": 2e-6 * t}
    shapes = {
        "sawtooth": -1e-6 * t - 1e-7 * np.abs(np.sin(w)),
        "coil": -1e-6 * t + 1e-5 * np.cos(w + 0.3),  # extremes inside the cycle
        "butterfly": -1e-7 * t + 1e-5 * np.cos(2 * w + 0.3),
    }
    turns = {k: seed.loop_shape(pd.DataFrame({**base, "e_minus_e0": v}))["e_turns_per_cycle"]
             for k, v in shapes.items()}
    assert turns == {"sawtooth": 0, "coil": 2, "butterfly": 4}


def test_the_report_counts_the_draws_that_start_a_test_outside_its_limit_states(tmp_path):
    """`outside_limit_states` against Bauer's law written out here: two draws, one with
    the loose test looser than `e_i(p0)`, one with the dense test denser than `e_d(p0)`."""
    import xarray as xr

    from pipeline.calibration.diagnostics import limit_state_warning
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.job import load_job
    from pipeline.calibration.jobinit import init_job
    from pipeline.calibration.report import outside_limit_states

    job = load_job(init_job(_table(tmp_path, ROWS), "hypoplastic", tmp_path / "h.toml",
                            e_min=0.70, e_max=1.10))
    prob = build_problem(job)
    draws = {"e_i0": [1.0, 1.1], "e_d0": [0.5, 0.76], "h_s": [4e9, 4e9], "n": [0.27, 0.27]}
    post = xr.Dataset({k: (("chain", "draw"), [v]) for k, v in draws.items()})
    got = outside_limit_states(prob, post)
    for t in (*job.tests, *job.holdout):
        f = [math.exp(-((3 * t.p0_kpa * 1e3 / 4e9) ** 0.27))] * 2
        looser = np.mean([t.e0 >= e * g for e, g in zip(draws["e_i0"], f, strict=True)])
        denser = np.mean([t.e0 <= e * g for e, g in zip(draws["e_d0"], f, strict=True)])
        assert got[t.name] == {"looser_than_e_i": looser, "denser_than_e_d": denser}
    assert got["loose"]["looser_than_e_i"] == 0.5 and got["dense"]["denser_than_e_d"] == 0.5
    assert got["medium"] == {"looser_than_e_i": 0.0, "denser_than_e_d": 0.0}
    line = limit_state_warning(got)
    assert "50% of the draws test" in line and "(and 1 more test-side pairs)" in line
    assert limit_state_warning({"medium": got["medium"]}) is None
