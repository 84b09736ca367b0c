"""A tiny end-to-end calibration: MAP + NUTS + ArviZ outputs, failure handling.

Two free parameters, one curve, 2 chains x 300 + 1000: long enough for the verdict to pass
(ESS >= 400, r-hat <= 1.01: with 600 draws one seed gave r-hat 1.012 at ESS 1000; seeds
1, 2, 3 pass with 1000) and the truth to be recovered; the verdict's failure path is
tested on its own, and the resume path by interrupting a run inside its warmup and again
inside its draws.
"""

import json
import pickle
import shutil
from pathlib import Path

import arviz as az
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "data/jobs/synthetic-drained"

JOB = """
[job]
name = "tiny"
model = "seed"
output = "{out}"
points = 11
[[tests]]
name = "drained_200kpa"
file = "drained_200kpa.csv"
kind = "drained_triaxial"
p0_kpa = 200.0
e0 = 0.8
axial_rate = 1e-5
[params]
free = ["lambda", "lambda1"]
[params.fixed]
B0 = 5.0e9
alpha = 0.75
[sampler]
chains = 2
warmup = 300
samples = 1000
seed = 1
map_steps = 50
map_starts = 16
chunk = 200
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny job, interrupted in its warmup, rerun and interrupted after its first chunk
    of draws, then rerun to the end: each rerun must resume from the checkpoint (no new MAP
    search, no new initialisation of the sampler, the warmup where it stopped)."""
    import pipeline.calibration.infer as infer
    from pipeline.calibration.job import load_job
    from pipeline.calibration.nuts import Sampler

    tmp = tmp_path_factory.mktemp("infer")
    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp)
    (tmp / "job.toml").write_text(JOB.format(out=tmp / "out"))
    job = load_job(tmp / "job.toml")
    real_run = Sampler.run
    partial = tmp / "out.partial"

    def run_job(resumed: bool, interrupt_at: int | None = None):
        """Run the job, interrupted at the sampler's call number `interrupt_at`; a resumed
        run must not search the MAP point or initialise the sampler again. Returns the
        transitions asked of each call and the checkpoint (or the output folder)."""
        steps = []

        def run(self, state, args, n):
            steps.append(n)
            if len(steps) == interrupt_at:
                raise KeyboardInterrupt
            return real_run(self, state, args, n)

        def again(*args, **kwargs):
            pytest.fail("a resumed run searched the MAP point or initialised the sampler")

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(Sampler, "run", run)
            if resumed:
                mp.setattr(infer, "find_map", again)
                mp.setattr(Sampler, "init", again)
            if interrupt_at is None:
                return steps, infer.run_job(job, progress=False)
            with pytest.raises(KeyboardInterrupt):
                infer.run_job(job, progress=False)
        return steps, pickle.loads((partial / "checkpoint.pkl").read_bytes())

    # warmup 300 in chunks of 200: interrupted in its second chunk
    steps, ckpt = run_job(False, interrupt_at=2)
    assert steps == [200, 100] and ckpt["warmed"] == 200 and ckpt["drawn"] == 0
    # resumed: the rest of the warmup, then interrupted in the second chunk of draws
    steps, ckpt = run_job(True, interrupt_at=3)
    assert steps == [100, 200, 200] and ckpt["warmed"] == 300 and ckpt["drawn"] == 200
    assert not (tmp / "out").exists()
    steps, out = run_job(True)
    assert steps == [200, 200, 200, 200]  # the draws left: 800 of 1000
    return job, out


@pytest.mark.slow
def test_outputs_are_complete_and_round_trip(tiny_run):
    _, out = tiny_run
    for name in ("posterior.nc", "summary.csv", "params_fitted.json", "diagnostics.json",
                 "report.html"):
        assert (out / name).is_file(), name
    assert not out.with_name(out.name + ".partial").exists()
    dt = az.from_netcdf(str(out / "posterior.nc"))
    for group in ("posterior", "sample_stats", "log_likelihood", "observed_data",
                  "posterior_predictive"):
        assert group in dt.children, group
    assert dt.posterior["lambda"].shape == (2, 1000)
    assert dt.log_likelihood["q_0"].shape == (2, 1000, 11)
    summ = pd.read_csv(out / "summary.csv", index_col=0)
    assert list(summ.index) == ["lambda", "lambda1"]
    for col in ("mean", "sd", "r_hat", "ess_bulk", "ess_tail", "hdi94_lb", "hdi94_ub"):
        assert col in summ.columns
    np.testing.assert_allclose(summ.loc["lambda", "mean"],
                               float(dt.posterior["lambda"].mean()), rtol=1e-9)
    loo = az.loo(dt, var_name="q_0")
    assert np.isfinite(loo.elpd)
    # the adapted step size, one per chain, constant over the draws, in the diagnostics
    steps = dt.sample_stats["step_size"].values
    assert steps.shape == (2, 1000) and np.all(steps > 0)
    assert np.all(steps == steps[:, :1])
    diag = json.loads((out / "diagnostics.json").read_text())
    np.testing.assert_allclose(diag["step_size_per_chain"], steps[:, 0], rtol=1e-12)


@pytest.mark.slow
def test_run_passes_its_diagnostics(tiny_run):
    _, out = tiny_run
    diag = json.loads((out / "diagnostics.json").read_text())
    assert diag["verdict"] == "pass", diag["failed"]
    assert diag["rhat_max"] <= 1.01 and diag["ess_bulk_min"] >= 400
    assert diag["divergences"] == 0


def test_verdict_names_each_failed_threshold():
    from pipeline.calibration.diagnostics import verdict

    assert verdict(1.005, 450.0, 0, 0)["verdict"] == "pass"
    bad = verdict(1.2, 120.0, 3, 0)
    assert bad["verdict"] == "fail" and len(bad["failed"]) == 3
    assert any("r_hat" in f for f in bad["failed"])
    assert any("ess_bulk" in f for f in bad["failed"])
    assert any("divergent" in f for f in bad["failed"])
    assert verdict(float("nan"), 500.0, 0, 0)["verdict"] == "fail"  # NaN r-hat is no pass


def test_step_sizes_far_apart_are_named():
    from pipeline.calibration.diagnostics import STEP_SPREAD_MAX, step_size_warning

    # the synthetic new sand's chains at 500 warmup iterations (reports/new_sand)
    text = step_size_warning([0.111, 0.049])
    assert text is not None and "2.3x apart" in text and "warmup" in text
    assert step_size_warning([0.041, 0.036]) is None  # its next step (1000, at 0.99)
    assert step_size_warning([0.1]) is None  # one chain: nothing to compare
    edge = 0.05 * STEP_SPREAD_MAX
    assert step_size_warning([edge, 0.05]) is None
    assert step_size_warning([edge * 1.01, 0.05]) is not None


@pytest.mark.slow
def test_truth_inside_the_94_percent_interval(tiny_run):
    _, out = tiny_run
    truth = json.loads((BUNDLED / "truth.json").read_text())["parameters"]
    fitted = json.loads((out / "params_fitted.json").read_text())
    for name in ("lambda", "lambda1"):
        lo, hi = fitted["parameters"][name]["hdi94"]
        assert lo <= truth[name] <= hi, (name, lo, hi, truth[name])
        assert fitted["parameters"][name]["constrained_by_data"]
    prov = fitted["provenance"]
    assert len(prov["data"]) == 1 and all(len(h) == 64 for h in prov["data"].values())
    assert fitted["fixed"]["B0"] == 5.0e9


@pytest.mark.slow
def test_failed_solve_is_an_infinite_potential_not_nan(tiny_run):
    from dataclasses import replace

    from models.likelihood import make_potential
    from pipeline.calibration.infer import build_problem

    job, _ = tiny_run
    prob = build_problem(job)
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    good = {"z_lambda": jnp.log(95.0), "z_lambda1": jnp.log(11.0 / 95.0),
            "log_sigma_q": jnp.log(3.0), "log_sigma_v": jnp.log(5e-4)}
    assert np.isfinite(float(pot(good)))
    # almost no relaxation: the state is driven beyond the convex region (yield); held as
    # ideally plastic it is a poor fit, rejected it is a failed solve
    bad = {**good, "z_lambda": jnp.log(1e-3)}
    assert float(pot(good)) + 1e3 < float(pot(bad)) < np.inf
    reject = make_potential(replace(prob.spec, yield_edge="reject"), prob.base, prob.groups,
                            prob.obs)
    assert float(reject(bad)) == np.inf


def test_stuck_warmup_is_told_by_the_divergences_of_its_second_half():
    from pipeline.calibration.infer import stuck_warmup

    div = np.zeros((2, 100), bool)
    div[0, :50] = True  # early adaptation may diverge: not stuck
    assert stuck_warmup(div, 0.5) is None
    div[1, 50:90] = True  # 40 of the last 50 in chain 1
    assert stuck_warmup(div, 0.5) == ("80% of the last 50 warmup transitions of chain 1 "
                                      "diverged (more than stuck_divergent = 0.5)")
    assert stuck_warmup(div, 1.0) is None


def test_a_stuck_chain_is_stopped_naming_the_tests_that_fail_near_it(tmp_path):
    """Chains at a wall (lambda so small that the curve yields, rejected): the message names
    the test, its failure and where; no output is left behind by a stuck run."""
    from pipeline.calibration.infer import (
        _near_chains,
        _whitening,
        build_problem,
        latent_keys,
    )
    from pipeline.calibration.job import load_job

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out").replace(
        'points = 11', 'points = 11\nyield_edge = "reject"'))
    prob = build_problem(load_job(tmp_path / "job.toml"))
    keys = latent_keys(prob)
    at = {"z_lambda": np.log(1e-3), "z_lambda1": np.log(0.1), "log_sigma_q": np.log(3.0),
          "log_sigma_v": np.log(5e-4)}
    to_latent = _whitening(keys, np.array([at[k] for k in keys]), 0.01 * np.eye(len(keys)))
    msg = _near_chains(prob, to_latent, np.zeros((2, len(keys))), seed=0, n=8)
    assert msg.startswith("near the chains: drained_200kpa fails at 100% (yield, median eps_a")


def test_hessian_is_one_sided_at_the_edge_of_a_failing_region():
    """A mode next to a jump of the potential (a curve that fails a step away): the
    central difference across it is off by orders of magnitude; the one-sided one is the
    quadratic's Hessian, and the coordinate is named."""

    from pipeline.calibration.infer import Objective

    def potential(z):
        a, b = z["a"], z["b"]
        beyond = a > 1e-6  # a curve fails beyond here: a jump in value and slope
        return 0.5 * a * a + 1.5 * b * b + 0.5 * a * b + jnp.where(beyond, 7.5e3 + 1e4 * a, 0.0)

    obj = Objective(potential, ["a", "b"])
    H = obj.hessian(np.zeros(2))
    np.testing.assert_allclose(H, [[1.0, 0.5], [0.5, 3.0]], rtol=1e-6, atol=1e-6)
    assert obj.edges == ["a"]
    obj.hessian(np.array([-1.0, 0.0]))  # away from the edge: central, nothing named
    assert obj.edges == []


def test_laplace_check_names_a_jump_off_the_coordinate_axes():
    """A Gaussian potential with a jump of 10 at a tenth of a width along a diagonal (as
    the joint KFS set had, through one oedometer curve): the Hessian's finite differences
    do not see it, the check at 0.3 widths does; the same Gaussian without the jump, and a
    wall (a curve that fails), are told apart."""
    from pipeline.calibration.infer import Objective, laplace_check

    H = np.array([[4.0, 1.0], [1.0, 2.0]])
    lam, V = np.linalg.eigh(H)
    d = V[:, 0] / np.sqrt(lam[0])  # one width along the softer direction

    def smooth(z):
        x = jnp.stack([z["a"], z["b"]])
        return 0.5 * x @ jnp.asarray(H) @ x

    def stepped(z, height=10.0):
        x = jnp.stack([z["a"], z["b"]])
        return smooth(z) + jnp.where(x @ jnp.asarray(d) / (d @ d) > 0.1, height, 0.0)

    assert laplace_check(Objective(smooth, ["a", "b"]), np.zeros(2), H) is None
    obj = Objective(stepped, ["a", "b"])
    np.testing.assert_allclose(obj.hessian(np.zeros(2)), H, rtol=1e-6)
    msg = laplace_check(obj, np.zeros(2), H)
    assert msg is not None and "along 1 of 2 directions" in msg and "rises by 10" in msg
    assert "where a Gaussian rises by 0.045" in msg
    wall = laplace_check(Objective(lambda z: stepped(z, jnp.inf), ["a", "b"]), np.zeros(2), H)
    assert wall is not None and "is infinite" in wall


@pytest.mark.slow
def test_report_reuses_the_fitted_curves_it_computed_for_the_likelihood(tiny_run):
    """`metrics.csv` is computed from `build_datatree`'s curves of the fitted tests; the
    same metrics simulated again per test (`simulate_draws`, another compiled program)
    must agree: same draws picked, same solver for this one-test job."""
    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.predict import metrics_frame, predictive

    job, out = tiny_run
    post = az.from_netcdf(str(out / "posterior.nc")).posterior
    again = metrics_frame(predictive(build_problem(job), post, job.tests),
                          {t.name for t in job.tests})
    written = pd.read_csv(out / "metrics.csv")
    for col in ("stress_rmse_kpa", "stress_coverage", "eps_v_rmse", "lpd", "failed_share"):
        np.testing.assert_allclose(written[col], again[col], rtol=1e-7, err_msg=col)


def test_chains_run_one_per_core_only_with_rk4():
    """Under `pmap`, diffrax's adjoint fails on a potential built from the sampler's
    arguments (found with Tsit5 on the bundled job): such problems run vectorised."""
    from pipeline.calibration.infer import build_problem, parallel_chains
    from pipeline.calibration.job import DEFAULT_JOB, load_job

    job = load_job(DEFAULT_JOB)
    assert parallel_chains(build_problem(job))
    for solver in ({"name": "tsit5", "rtol": 1e-4}, {"name": "kvaerno5"}):
        job.solver = solver
        assert not parallel_chains(build_problem(job)), solver


def test_slowest_names_the_fewest_effective_draws_first():
    from pipeline.calibration.diagnostics import slowest, slowest_text

    ess = {"B0": 31.5, "lambda": 131.0, "lambda1": 26.0, "c_h": 417.0, "k_c": float("nan")}
    rhat = {"B0": 1.068, "lambda": 1.023, "lambda1": 1.083, "c_h": 1.004, "k_c": 1.2}
    rows = slowest(ess, rhat, k=3)
    # a NaN ESS (a chain that never moved) is the worst, then the fewest draws
    assert [r["parameter"] for r in rows] == ["k_c", "lambda1", "B0"]
    assert rows[1] == {"parameter": "lambda1", "ess_bulk": 26.0, "r_hat": 1.083}
    assert slowest_text(rows[1:2]) == "lambda1 (ESS 26, r-hat 1.083)"


def test_a_function_traced_once_is_replayed_per_shape_inside_transformations():
    """`TracedOnce` keeps one traced program per argument shape and replays it at the top
    level, under `jit`, `vmap` and `grad` alike; a second shape gets its own program."""
    import jax

    from pipeline.calibration.programs import TracedOnce

    calls = []

    def fun(x, data):
        calls.append(x.shape)  # Python runs only while tracing
        return jnp.sum(jnp.sin(x) * data["w"]), jnp.cos(x)

    traced = TracedOnce(fun)
    x, w = jnp.linspace(0.1, 0.9, 3), jnp.array([1.0, 2.0, 3.0])
    value, cos = traced(x, {"w": w})
    assert float(value) == pytest.approx(float(jnp.sum(jnp.sin(x) * w)), rel=1e-15)
    np.testing.assert_allclose(cos, jnp.cos(x), rtol=1e-15)
    grad = jax.jit(jax.grad(lambda x: traced(x, {"w": w})[0]))(x)
    np.testing.assert_allclose(grad, jnp.cos(x) * w, rtol=1e-14)
    batched = jax.vmap(lambda x: traced(x, {"w": w})[0])(jnp.stack([x, 2 * x]))
    np.testing.assert_allclose(batched, [jnp.sum(jnp.sin(s * x) * w) for s in (1, 2)],
                               rtol=1e-14)
    assert calls == [(3,)]
    traced(jnp.ones(2), {"w": jnp.ones(2)})
    assert calls == [(3,), (2,)]
    assert float(traced(jnp.ones(2), {"w": 2.0})[0]) == pytest.approx(4 * np.sin(1.0))


def test_a_value_differentiates_through_its_given_gradient():
    """`differentiable_from`: the reverse-mode derivative is the given gradient scaled by
    the cotangent (here a wrong gradient on purpose, so that only it can be seen); the
    data get none."""
    import jax

    from pipeline.calibration.infer import differentiable_from

    def value_and_grad(z, data):
        return jnp.sum(z["a"] ** 2) * data, {"a": jnp.full_like(z["a"], 7.0)}

    f = differentiable_from(value_and_grad)
    z = {"a": jnp.array([1.0, 2.0])}
    assert float(f(z, 3.0)) == 15.0
    np.testing.assert_array_equal(jax.grad(lambda z: 2.0 * f(z, 3.0))(z)["a"], [14.0, 14.0])
    np.testing.assert_array_equal(jax.vmap(jax.grad(f), in_axes=(0, None))(
        {"a": jnp.ones((3, 2))}, 3.0)["a"], np.full((3, 2), 7.0))


@pytest.mark.slow
def test_the_shared_potential_is_the_direct_one_and_its_gradient_its_derivative(tiny_run):
    """The value and gradient that the MAP and the sampler share (the data as arguments,
    traced once; compiled already by the tiny run in this process) against
    `make_potential`'s own value, evaluated directly, and against central differences of
    itself, at two points."""
    from models.likelihood import make_potential
    from pipeline.calibration.infer import _shared_potential, build_problem

    job, _ = tiny_run
    prob = build_problem(job)
    scenes = [scene for scene, _ in prob.groups]
    _, value_and_grad = _shared_potential(prob.spec, tuple(tuple(i) for _, i in prob.groups))
    direct = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    good = {"z_lambda": np.log(95.0), "z_lambda1": np.log(11.0 / 95.0),
            "log_sigma_q": np.log(3.0), "log_sigma_v": np.log(5e-4)}
    for z in (good, {k: v + 0.05 for k, v in good.items()}):
        z = {k: jnp.asarray(v) for k, v in z.items()}
        value, grad = value_and_grad(z, (prob.base, scenes, prob.obs))
        assert float(value) == pytest.approx(float(direct(z)), rel=1e-12)
        for k in z:
            h = 1e-5
            up, down = ({**z, k: z[k] + s} for s in (h, -h))
            fd = (float(value_and_grad(up, (prob.base, scenes, prob.obs))[0])
                  - float(value_and_grad(down, (prob.base, scenes, prob.obs))[0])) / (2 * h)
            assert float(grad[k]) == pytest.approx(fd, rel=1e-5, abs=1e-3), k
    # another test's data in the same shape: replayed from the same traced program, the
    # data must be its arguments, not constants of the first trace
    other = tiny_run[0].path.parent / "other"
    other.mkdir(exist_ok=True)
    shutil.copy(BUNDLED / "drained_100kpa.csv", other / "drained_200kpa.csv")
    (other / "job.toml").write_text(JOB.format(out=other / "out").replace("200.0", "100.0"))
    from pipeline.calibration.job import load_job

    prob2 = build_problem(load_job(other / "job.toml"))
    assert prob2.spec == prob.spec
    z = {k: jnp.asarray(v) for k, v in good.items()}
    value2, _ = value_and_grad(z, (prob2.base, [s for s, _ in prob2.groups], prob2.obs))
    direct2 = make_potential(prob2.spec, prob2.base, prob2.groups, prob2.obs)
    assert float(value2) == pytest.approx(float(direct2(z)), rel=1e-12)
    assert abs(float(value2) - float(direct(z))) > 1.0


@pytest.mark.slow
def test_bench_infer_writes_what_it_prints(tmp_path, capsys):
    """`gsh bench infer --out`: the printed figures land in infer.csv, each the run's own
    (ESS from its diagnostics, gradient evaluations from its posterior's sample stats)."""
    from pipeline.cli import main

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out"))
    rc = main(["bench", "infer", "--job", str(tmp_path / "job.toml"), "--quick",
               "--output", str(tmp_path / "run"), "--out", str(tmp_path / "bench")])
    printed = capsys.readouterr().out
    assert rc == 0
    df = pd.read_csv(tmp_path / "bench" / "infer.csv").set_index("figure")
    diag = json.loads((tmp_path / "run" / "diagnostics.json").read_text())
    dt = az.from_netcdf(str(tmp_path / "run" / "posterior.nc"))
    assert df.loc["ess_bulk_min", "value"] == pytest.approx(diag["ess_bulk_min"], rel=1e-9)
    assert df.loc["gradient_evaluations", "value"] == int(dt.sample_stats["n_steps"].sum())
    assert df.loc["pass", "value"] == float(diag["verdict"] == "pass")
    assert df.loc["wall", "value"] >= df.loc["sampling", "value"] > 0
    assert f"{df.loc['wall', 'value']:8.1f} s" in printed
    assert "tiny: 2 x 100 + 100" in df.loc["wall", "note"] and set(df.commit) != {""}
    assert df.loc["cache_entries_at_start", "value"] >= 0
    assert f"{int(df.loc['stored_programs_at_start', 'value'])} traced programs" in printed


def test_a_checkpoint_is_keyed_by_the_code(tmp_path, monkeypatch):
    """An edit of a source file changes the fingerprint (not a file beside the sources),
    and the job's checkpoint key follows the fingerprint of `models/` and `pipeline/`."""
    import pipeline.calibration.infer as infer
    from pipeline.calibration.job import load_job

    src = tmp_path / "src"
    (src / "sub").mkdir(parents=True)
    (src / "sub" / "a.py").write_text("x = 1\n")
    first = infer.source_fingerprint(src)
    (src / "notes.txt").write_text("not code")
    assert infer.source_fingerprint(src) == first
    (src / "sub" / "a.py").write_text("x = 2\n")
    second = infer.source_fingerprint(src)
    assert second != first
    (src / "sub" / "a.py").rename(src / "a.py")  # the same bytes elsewhere: other code
    assert infer.source_fingerprint(src) not in (first, second)

    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp_path)
    (tmp_path / "job.toml").write_text(JOB.format(out=tmp_path / "out"))
    job = load_job(tmp_path / "job.toml")
    key = infer._job_hash(job)
    assert infer._job_hash(job) == key
    monkeypatch.setattr(infer, "_code_fingerprint", lambda: "another version")
    assert infer._job_hash(job) != key


def test_chains_sharing_one_core_say_why(monkeypatch):
    import jax

    import pipeline
    import pipeline.calibration.infer as infer
    from pipeline.calibration.job import load_job

    prob = infer.build_problem(load_job(BUNDLED / "job.toml"))
    monkeypatch.setattr(pipeline, "cpu_cores", lambda: 2)
    # JAX imported before the CLI could expose the cores: one device for two chains
    monkeypatch.setattr(jax, "local_device_count", lambda: 1)
    line = infer._why_vectorised(prob, 2)
    assert "XLA sees 1 device(s) for 2 chains" in line and "device_count=2" in line
    # more chains than cores: nothing to fix, and no flag is suggested
    monkeypatch.setattr(jax, "local_device_count", lambda: 2)
    assert infer._why_vectorised(prob, 4) == "vectorised: 4 chains on 2 device(s)"
    monkeypatch.setattr(infer, "parallel_chains", lambda prob: False)
    assert "diffrax" in infer._why_vectorised(prob, 2)
    assert infer._why_vectorised(prob, 1) == "one chain"
