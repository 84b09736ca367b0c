"""A tiny end-to-end calibration: MAP + NUTS + ArviZ outputs, failure handling.

Short chains: the run is expected to FAIL the ESS threshold and must say so; recovery is
checked on the two well-constrained relaxation parameters only.
"""

import json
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
warmup = 60
samples = 60
seed = 1
map_steps = 150
chunk = 30
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from pipeline.infer import run_job
    from pipeline.job import load_job

    tmp = tmp_path_factory.mktemp("infer")
    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp)
    (tmp / "job.toml").write_text(JOB.format(out=tmp / "out"))
    job = load_job(tmp / "job.toml")
    return job, run_job(job, progress=False)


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
    assert dt.posterior["lambda"].shape == (2, 60)
    assert dt.log_likelihood["q_0"].shape == (2, 60, 11)
    summ = pd.read_csv(out / "summary.csv", index_col=0)
    assert list(summ.index) == ["lambda", "lambda1"]
    for col in ("mean", "sd", "r_hat", "ess_bulk", "ess_tail", "hdi94_lb", "hdi94_ub"):
        assert col in summ.columns
    np.testing.assert_allclose(summ.loc["lambda", "mean"],
                               float(dt.posterior["lambda"].mean()), rtol=1e-9)
    loo = az.loo(dt, var_name="q_0")
    assert np.isfinite(loo.elpd)


def test_verdict_reports_failed_thresholds(tiny_run):
    _, out = tiny_run
    diag = json.loads((out / "diagnostics.json").read_text())
    assert diag["ess_bulk_min"] < 400  # 120 draws cannot reach it
    assert diag["verdict"] == "fail"
    assert any("ess_bulk" in f for f in diag["failed"])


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


def test_failed_solve_is_an_infinite_potential_not_nan(tiny_run):
    from models.likelihood import make_potential
    from pipeline.infer import build_problem

    job, _ = tiny_run
    prob = build_problem(job)
    pot = make_potential(prob.spec, prob.base, prob.groups, prob.obs)
    good = {"z_lambda": jnp.log(95.0), "z_lambda1": jnp.log(11.0 / 95.0),
            "log_sigma_q": jnp.log(3.0), "log_sigma_v": jnp.log(5e-4)}
    assert np.isfinite(float(pot(good)))
    # almost no relaxation: the state is driven beyond the convex region (yield)
    bad = {**good, "z_lambda": jnp.log(1e-3)}
    assert float(pot(bad)) == np.inf
