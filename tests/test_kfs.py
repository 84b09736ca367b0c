"""Karlsruhe fine sand records: every original file loads and validates, the committed
conversion is current, the stated conventions hold, and a tiny calibration runs."""

from __future__ import annotations

import hashlib
from pathlib import Path
from types import SimpleNamespace

import arviz as az
import numpy as np
import pandas as pd
import pytest

from pipeline.data.kfs import (
    SOURCE_FOLDERS,
    convert_triaxial,
    load_converted,
    read_all,
    read_dat,
    validate_oedometer,
)
from pipeline.io import UserError

ROOT = Path(__file__).resolve().parent.parent
KFS = ROOT / "data" / "literature" / "kfs"
ORIGINAL = KFS / "original"


@pytest.fixture(scope="module")
def records():
    return read_all(ORIGINAL)


def test_every_file_of_the_four_folders_loads(records):
    counts = {}
    for t in records:
        counts[t.source.split("/")[0]] = counts.get(t.source.split("/")[0], 0) + 1
    files = {f: len(list((ORIGINAL / f).glob("*.dat"))) for f in SOURCE_FOLDERS}
    assert counts == files
    assert files == {"TMD-all": 25, "TMU-all": 12, "TMU-MT-AP-all": 12, "OE-all": 12}


def test_committed_conversion_is_current_and_hashes_match(records):
    table = pd.read_csv(KFS / "tests.csv")
    assert list(table.test) == [t.name for t in records]
    for t in records:
        df, meta = load_converted(KFS, t.name)
        np.testing.assert_allclose(df[t.curve.columns].to_numpy(), t.curve.to_numpy(),
                                   rtol=1e-7, atol=1e-9)
        digest = hashlib.sha256((ORIGINAL / t.source).read_bytes()).hexdigest()
        assert meta["sha256"] == digest


def test_drained_strains_are_engineering_and_converted_to_natural(records):
    """The void ratio in the file is an independent record of the volume: with natural
    eps_v, `e = (1 + e0) exp(-eps_v) - 1` exactly; raw percent values read as natural
    strains would miss it by up to 1e-2 on dense specimens."""
    for t in (r for r in records if r.kind == "drained_triaxial"):
        c = t.curve
        e0 = c.e.iloc[0]
        np.testing.assert_allclose((1 + e0) * np.exp(-c.eps_v) - 1, c.e, atol=1e-8)
    dense = next(r for r in records if r.name == "TMD16")
    raw = read_dat(ORIGINAL / dense.source, SOURCE_FOLDERS["TMD-all"][1])
    wrong = (1 + raw.e[0]) * np.exp(-raw.epsv / 100) - 1
    assert np.max(np.abs(wrong - raw.e)) > 5e-3


def test_initial_states_and_directions(records):
    by = {r.name: r for r in records}
    assert by["TMD1"].e0 == pytest.approx(0.9961) and by["TMD1"].p0_kpa == pytest.approx(51.3)
    assert by["TMU7"].direction == "extension" and by["TMU7"].curve.q_kpa.iloc[-1] < 0
    assert by["TMU1"].direction == "compression" and (by["TMU1"].curve.eps_v == 0).all()
    assert by["TMU-MT1"].e0 is None  # no void ratio published for these
    oe = by["OE1"].curve
    assert (np.diff(oe.sigma_a_kpa) < 0).any()  # the unload-reload loop is kept
    assert oe.sigma_a_kpa.max() == pytest.approx(407.089)


def test_malformed_record_names_file_and_row(tmp_path):
    f = tmp_path / "TMD99.dat"
    f.write_text("a b c\n[%] [%] [%]\n\n1 2 3\n4 5\n")
    with pytest.raises(UserError, match=r"TMD99.dat: row 5: 2 columns, expected 3"):
        read_dat(f, ("a", "b", "c"))


def test_oedometer_validation_refuses_negative_stress():
    df = pd.DataFrame({"eps_a": [0.0, 0.01, 0.02], "eps_v": [0.0, 0.01, 0.02],
                       "sigma_a_kpa": [0.0, -1.0, 3.0], "e": [0.9, 0.88, 0.86]})
    with pytest.raises(UserError, match="row 3: negative stress"):
        validate_oedometer(df, "x.csv")


def test_undrained_records_keep_strictly_increasing_strain():
    raw = pd.DataFrame({"eps1": [0.0, 0.0, 0.005, 0.02, 0.02, 0.5], "u": 0.0, "p": 100.0,
                        "q": [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]})
    out = convert_triaxial(raw, "undrained_triaxial")
    # 0.005 % is below the 0.01 % thinning step; the repeated 0.02 % reading is dropped
    assert list(out.q_kpa) == [0.0, 3.0, 5.0]


def test_holdout_tests_are_parsed_apart(tmp_path):
    from pipeline.calibration.job import load_job
    from pipeline.studies.literature import job_toml

    path = tmp_path / "job.toml"
    text = job_toml("kfs-drained-seed").replace("../../literature/kfs/", f"{KFS}/")
    path.write_text(text)
    job = load_job(path)
    assert len(job.tests) == 10 and len(job.holdout) == 15
    assert not {t.name for t in job.tests} & {t.name for t in job.holdout}
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("holdout = true\n", "").replace(
        'direction = "compression"\n', 'direction = "compression"\nholdout = true\n'))
    with pytest.raises(UserError, match="every test is 'holdout'"):
        load_job(bad)


def test_a_bundled_job_that_treats_yields_otherwise_says_so_and_the_others_hold_them(tmp_path):
    from pipeline.calibration.job import load_job
    from pipeline.studies.literature import JOBS, JOBS_DIR, YIELD, job_toml

    assert set(YIELD) <= set(JOBS)
    for name in ("kfs-joint-hardening_nD", "kfs-joint-hardening"):
        path = tmp_path / f"{name}.toml"
        path.write_text(job_toml(name).replace("../../literature/kfs/", f"{KFS}/"))
        job = load_job(path)
        assert job.yield_edge == YIELD.get(name, {}).get("yield_edge", "plastic")
        assert job.yield_hold_from == YIELD.get(name, {}).get("yield_hold_from", 0.0)
    # the committed job files are the ones the writer writes
    committed = (JOBS_DIR / "kfs-joint-hardening_nD" / "job.toml").read_text()
    assert committed == job_toml("kfs-joint-hardening_nD")


def test_every_bundled_kfs_job_is_committed_as_written_and_joint_both_fits_extension():
    """No stale or missing job folder; `joint-both` fits every test the joint set fits and
    three undrained extension tests, and holds the other extension tests out."""
    import tomllib

    from pipeline.studies.literature import JOBS, JOBS_DIR, job_toml

    assert {p.parent.name for p in JOBS_DIR.glob("kfs-*/job.toml")} == set(JOBS)
    for name in JOBS:
        assert (JOBS_DIR / name / "job.toml").read_text() == job_toml(name), name

    def roles(name):
        tests = tomllib.loads(job_toml(name))["tests"]
        return ({t["name"] for t in tests if not t.get("holdout")},
                {t["name"] for t in tests if t.get("holdout")},
                {t["name"] for t in tests if t["direction"] == "extension"})

    joint_fit, _, _ = roles("kfs-joint-hardening_nD_stable")
    fit, held, extension = roles("kfs-joint-both-lode_saturation_nD_stable")
    assert joint_fit < fit and len(fit & extension) == 3
    assert extension - fit <= held and len(extension) == 6


@pytest.mark.slow
def test_smoke_calibration_on_one_kfs_test(tmp_path):
    """One measured curve, two free parameters, a few draws: the real-data path (MAP,
    NUTS, outputs, held-out prediction, LOO) runs end to end and says what it found."""
    import json

    from pipeline.calibration.infer import build_problem, run_job
    from pipeline.calibration.job import load_job
    from pipeline.calibration.predict import predictive
    from pipeline.studies.literature import loo_table

    job_text = f"""
[job]
name = "kfs-smoke"
model = "seed"
points = 11
[[tests]]
name = "TMD2"
file = "{KFS}/curves/TMD2.csv"
kind = "drained_triaxial"
p0_kpa = 100.133
e0 = 0.9753
[[tests]]
name = "TMD3"
file = "{KFS}/curves/TMD3.csv"
kind = "drained_triaxial"
p0_kpa = 201.833
e0 = 0.9751
holdout = true
[params]
free = ["lambda", "lambda1"]
[params.fixed]
rho_cp = 1580.2
rho_lp = 1290.2
xi = 1.0
[sampler]
chains = 1
warmup = 40
samples = 40
map_starts = 8
map_steps = 20
"""
    path = tmp_path / "job.toml"
    path.write_text(job_text)
    job = load_job(path, output=tmp_path / "run")
    out = run_job(job, progress=False)
    fitted = json.loads((out / "params_fitted.json").read_text())
    assert set(fitted["parameters"]) == {"lambda", "lambda1"}
    assert (out / "report.html").stat().st_size > 10_000
    post = az.from_netcdf(str(out / "posterior.nc")).posterior
    pred = predictive(build_problem(job), post, job.holdout, draws=20)
    assert pred[0]["test"] == "TMD3" and 0.0 <= pred[0]["failed_share"] <= 1.0
    if pred[0]["failed_share"] < 1.0:
        assert pred[0]["q_rmse"] > 0 and 0.0 <= pred[0]["q_coverage"] <= 1.0
        # the predictive band holds the model band: noise only widens it
        assert np.all(pred[0]["q_lo"] <= pred[0]["q_model_hi"])
        assert np.all(pred[0]["q_model_lo"] <= pred[0]["q_model_hi"])
    else:
        assert pred[0]["q_rmse"] == np.inf and pred[0]["q_coverage"] == 0.0
    # report.html and metrics.csv of the run include the held-out test, and no absolute path
    metrics = pd.read_csv(out / "metrics.csv")
    assert list(metrics.test) == ["TMD2", "TMD3"]
    assert list(metrics.role) == ["fit", "held out"]
    html_text = (out / "report.html").read_text()
    assert "TMD3" in html_text and str(tmp_path) not in html_text
    assert str(tmp_path) not in (out / "params_fitted.json").read_text()
    # whole-test LOO: one unit per fitted test, its log-likelihood summed over channels
    loo, _ = loo_table(out)
    assert loo.n_data_points == len(job.tests) == 1
    from pipeline.studies.literature import test_loglik

    ll = az.from_netcdf(str(out / "posterior.nc")).log_likelihood
    summed = np.asarray(ll["q_0"].values).sum(-1) + np.asarray(ll["eps_v_0"].values).sum(-1)
    np.testing.assert_allclose(test_loglik(az.from_netcdf(str(out / "posterior.nc")))[..., 0],
                               summed, rtol=1e-12)
    # a run's report is redrawn from its posterior alone (after a change of report code)
    from pipeline.calibration.report import redraw

    before = pd.read_csv(out / "metrics.csv")
    (out / "metrics.csv").unlink()
    (out / "report.html").unlink()
    redraw(build_problem(job), out)
    assert (out / "report.html").stat().st_size > 10_000
    pd.testing.assert_frame_equal(pd.read_csv(out / "metrics.csv"), before)


@pytest.mark.slow
def test_a_model_that_cannot_describe_a_test_is_reported_not_sampled(tmp_path):
    """Where every starting point has a test whose solve fails, the run stops with one line
    naming the test, the failure and where it happens, and writes no output folder. The
    prior is pinned (scale 1e-6) at a point where the seed model is checked to leave the
    convex region on TMU5 (undrained shear, DESIGN.md section 1), and the job rejects
    curves that yield (`yield_edge = "reject"`; held as plastic they would be finite)."""
    import models
    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import load_job

    fixed = {"rho_cp": 1580.2, "rho_lp": 1290.2}
    p = models.make_params(fixed)
    scene = models.make_scene("undrained_triaxial", 200.032, 0.946, eps_a_max=0.3, n=11)
    assert models.Status(int(models.simulate(p, scene).status)) == models.Status.YIELD
    (tmp_path / "job.toml").write_text(f"""
[job]
name = "kfs-undrained-seed-smoke"
model = "seed"
points = 11
yield_edge = "reject"
[[tests]]
name = "TMU5"
file = "{KFS}/curves/TMU5.csv"
kind = "undrained_triaxial"
p0_kpa = 200.032
e0 = 0.946
[params]
free = ["lambda"]
[params.fixed]
rho_cp = 1580.2
rho_lp = 1290.2
[params.priors.lambda]
scale = 1e-6
[sampler]
map_starts = 8
""")
    job = load_job(tmp_path / "job.toml", output=tmp_path / "run")
    with pytest.raises(UserError, match=r"no finite posterior at any of 8 starting points "
                                        r"\(prior median and draws\): TMU5 fails at 100% "
                                        r"\(yield, median eps_a"):
        run_job(job, progress=False)
    assert not (tmp_path / "run").exists() and not (tmp_path / "run.partial").exists()


def test_merge_comparison_keeps_other_models_and_pairs_the_standard_error(tmp_path):
    """Rows of a model run now replace its old row; ranks and differences are recomputed
    from elpd; the difference's standard error is the paired one where both jobs' per-test
    LOO is there, and left empty where it is not; a row of an earlier version's point-wise
    LOO (no `loo_unit`) is ranked apart, never against whole-test ELPDs."""
    from pipeline.studies.literature import LOO_FILE, merge_comparison

    rng = np.random.default_rng(1)
    a, b, c = rng.normal(-3, 1, 50), rng.normal(-2, 1, 50), rng.normal(-4, 1, 50)
    for model, x in (("alpha1", a), ("hypoplastic", b)):
        d = tmp_path / f"kfs-drained-{model}"
        d.mkdir()
        pd.DataFrame({"elpd_i": x, "pareto_k": 0.1}).to_csv(d / LOO_FILE)
    old = pd.DataFrame([
        {"set": "drained", "model": "seed", "elpd_loo": -900.0, "se": 9.0},  # point-wise
        {"set": "drained", "model": "friction", "elpd_loo": c.sum(), "se": 9.0,
         "loo_unit": "test"},
        {"set": "drained", "model": "alpha1", "elpd_loo": a.sum(), "se": 1.0,
         "loo_unit": "test"},
        {"set": "drained", "model": "hypoplastic", "elpd_loo": -5000.0, "se": 1.0,
         "loo_unit": "test"}])
    new = pd.DataFrame([{"set": "drained", "model": "hypoplastic", "elpd_loo": b.sum(),
                         "se": 1.0, "loo_unit": "test"}])
    out = merge_comparison(old, new, tmp_path).set_index("model")
    by_test = out[out.loo_unit == "test"]
    assert list(by_test.sort_values("rank").index) == ["hypoplastic", "alpha1", "friction"]
    assert out.loc["hypoplastic", "elpd_loo"] == pytest.approx(b.sum())  # the new row
    assert out.loc["alpha1", "elpd_diff"] == pytest.approx(b.sum() - a.sum())
    diff = b - a
    se = np.sqrt(np.sum((diff - diff.mean()) ** 2))  # sqrt(n var) written out
    assert out.loc["alpha1", "dse"] == pytest.approx(se)
    assert np.isnan(out.loc["friction", "dse"])  # no per-test LOO file for friction
    # the point-wise row stands alone: first of its unit, no difference to anything
    assert out.loc["seed", "loo_unit"] == "point" and out.loc["seed", "rank"] == 0
    assert out.loc["seed", "elpd_diff"] == 0.0
    # a model rerun now without a posterior (stuck) loses its old row of a posterior
    rerun = merge_comparison(old, new, tmp_path, ran=[("drained", "hypoplastic"),
                                                     ("drained", "friction")])
    assert "friction" not in set(rerun.model) and "alpha1" in set(rerun.model)


def test_a_job_that_gets_no_posterior_leaves_only_its_evidence(tmp_path, monkeypatch):
    """A rerun that is stuck replaces the folder of the posterior it had: no earlier
    `metrics.csv` or `params_fitted.json` stays to be read as this job's."""
    from pipeline.calibration import infer
    from pipeline.studies.literature import failed_job

    dest = tmp_path / "kfs-drained-seed"
    dest.mkdir()
    for f in ("metrics.csv", "params_fitted.json", "report.html"):
        (dest / f).write_text("of an earlier run")
    monkeypatch.setattr(infer, "build_problem", lambda job: SimpleNamespace(spec=None))
    monkeypatch.setattr(infer, "latent_keys", lambda prob: [])
    monkeypatch.setattr(infer, "prior_draws", lambda *a: None)
    monkeypatch.setattr(infer, "failure_table",
                        lambda prob, draws: pd.DataFrame({"test": ["TMD2"], "failed_share": [1.0]}))
    row = failed_job("kfs-drained-seed", SimpleNamespace(model="seed", seed=0),
                     "x: NUTS is stuck, no posterior returned: ...", dest)
    assert row["verdict"] == "failed: stuck sampler"
    assert sorted(p.name for p in dest.iterdir()) == ["prior_failures.csv"]


def test_kfold_refits_the_high_k_tests_without_them_and_sums_by_test(tmp_path, monkeypatch):
    """Whole-test LOO with K-fold where Pareto k is high: each such test is refitted out
    (moved to the held-out tests, its own output folder, the quick sampler), its held-out
    log density replaces the PSIS value, a failed refit keeps the PSIS value marked as
    such, and the job's ELPD is the sum over tests with ArviZ's standard error."""
    import json
    from types import SimpleNamespace

    import pipeline.calibration.infer as infer
    import pipeline.calibration.predict as predict
    from pipeline.calibration.job import load_job
    from pipeline.studies import literature

    rows = "\n".join(f"""
[[tests]]
name = "{t}"
file = "{KFS}/curves/{t}.csv"
kind = "drained_triaxial"
p0_kpa = 100.0
e0 = {e0}""" for t, e0 in (("TMD2", 0.9753), ("TMD7", 0.8622), ("TMD12", 0.8168)))
    (tmp_path / "job.toml").write_text(f"""[job]
name = "kfs-drained-seed"
model = "seed"
{rows}
[params]
free = ["lambda"]
[params.fixed]
rho_cp = 1580.2
rho_lp = 1290.2
[sampler]
warmup = 300
samples = 300
""")
    job = load_job(tmp_path / "job.toml", output=tmp_path / "run")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "diagnostics.json").write_text(json.dumps({
        "verdict": "pass", "failed": [], "rhat_max": 1.0, "ess_bulk_min": 500,
        "divergences": 0, "sampling_seconds": 1.0}))
    fake_loo = SimpleNamespace(pareto_k=np.array([0.2, 0.9, 1.3]), good_k=0.7, p=2.0,
                               elpd_i=np.array([-10.0, -20.0, -30.0]))
    monkeypatch.setattr(literature, "loo_table", lambda d: (fake_loo, None))
    import xarray as xr

    fake_dt = SimpleNamespace(observed_data=xr.Dataset({"q_0": ("p", np.zeros(31))}),
                              posterior="posterior")
    monkeypatch.setattr(az, "from_netcdf", lambda p: fake_dt)
    folds = []

    def fake_run(fold, progress=True):
        folds.append(fold)
        if fold.holdout[0].name == "TMD12":
            raise UserError("no finite posterior")
        return fold.output

    monkeypatch.setattr(infer, "run_job", fake_run)
    monkeypatch.setattr(infer, "build_problem", lambda j: j)
    monkeypatch.setattr(predict, "predictive", lambda prob, post, tests: [{"lpd": -25.0}])
    metrics = pd.DataFrame({"role": ["fit"] * 3, "kind": "drained_triaxial",
                            "stress_rmse_kpa": 1.0, "stress_rel_rmse": 0.1,
                            "stress_coverage": 0.9, "failed_share": 0.0, "lpd": -1.0,
                            "eps_v_coverage": 0.9})
    dest = tmp_path / "dest"
    dest.mkdir()
    row = literature._job_row("kfs-drained-seed", job, run_dir, metrics, dest,
                              kfold_root=tmp_path / "kfold", quick=True)
    assert [f.holdout[0].name for f in folds] == ["TMD7", "TMD12"]  # the two with k > 0.7
    assert [t.name for t in folds[0].tests] == ["TMD2", "TMD12"]
    assert folds[0].output == tmp_path / "kfold" / "fold-TMD7"
    assert folds[0].sampler["warmup"] == 100 and job.sampler["warmup"] == 300
    per_test = pd.read_csv(dest / literature.LOO_FILE)
    assert list(per_test.elpd_i) == [-10.0, -25.0, -30.0]
    assert list(per_test.method) == ["psis", "kfold", "psis (k-fold refit failed)"]
    x = np.array([-10.0, -25.0, -30.0])
    assert row["elpd_loo"] == pytest.approx(-65.0)
    assert row["elpd_loo_se"] == pytest.approx(np.sqrt(3 * np.var(x)))
    assert row["pareto_k_bad"] == 2 and row["kfold_tests"] == 1


def test_whole_test_loo_survives_a_stuck_chain():
    """A stuck chain repeats one extreme log-likelihood of a test (found on
    `kfs-undrained-hardening`: -6.3e15 in 214 draws); PSIS cannot fit that tail and the
    report crashed. Per test: the others keep ArviZ's PSIS values, the stuck one gets the
    plain importance-sampling estimate and k = inf."""
    from scipy.special import logsumexp

    from pipeline.studies.literature import _loo_per_test

    rng = np.random.default_rng(0)
    ll = rng.normal(-300.0, 3.0, (2, 300, 3))
    ll[1, :, 2] = -6.3e15  # chain 1 stuck where test 2 fails badly
    with pytest.raises(ValueError):
        az.loo(az.from_dict({"posterior": {"x": np.zeros((2, 300))},
                             "log_likelihood": {"all": ll}}), var_name="all", pointwise=True)
    res = _loo_per_test(ll)
    for i in (0, 1):
        one = az.loo(az.from_dict({"posterior": {"x": np.zeros((2, 300))},
                                   "log_likelihood": {"all": ll[..., i:i + 1]}}),
                     var_name="all", pointwise=True)
        assert res.elpd_i[i] == pytest.approx(float(np.ravel(one.elpd_i)[0]), rel=1e-12)
        assert np.isfinite(res.pareto_k[i])
    assert res.pareto_k[2] == np.inf
    want = -(logsumexp(-ll[..., 2].ravel()) - np.log(600))
    assert res.elpd_i[2] == pytest.approx(want, rel=1e-12)
