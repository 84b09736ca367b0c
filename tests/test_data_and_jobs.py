"""Curve loading/validation and job-file errors: one line naming the file, key or row."""

import numpy as np
import pandas as pd
import pytest

from pipeline.calibration.job import load_job
from pipeline.data.curves import engineering_to_natural, load_curve, resample
from pipeline.io import UserError

GOOD = pd.DataFrame({"eps_a": [0.0, 0.01, 0.02, 0.03], "eps_v": [0.0, 0.001, 0.002, 0.0025],
                     "q_kpa": [0.0, 50.0, 80.0, 90.0]})


def csv(tmp_path, df, name="c.csv"):
    path = tmp_path / name
    df.to_csv(path, index=False)
    return path


def test_engineering_strain_is_converted(tmp_path):
    df = load_curve(csv(tmp_path, GOOD), strain="engineering")
    np.testing.assert_allclose(df.eps_a, -np.log(1 - GOOD.eps_a))
    np.testing.assert_allclose(engineering_to_natural([0.1]), [0.1053605156578263])


@pytest.mark.parametrize(("change", "needle"), [
    (lambda d: d.drop(columns="q_kpa"), "missing column 'q_kpa'"),
    (lambda d: d.assign(q_kpa=[0.0, np.nan, 1.0, 2.0]), "column 'q_kpa' row 3"),
    (lambda d: d.assign(eps_a=[0.0, 0.02, 0.01, 0.03]), "column 'eps_a' row 4"),
    (lambda d: d.assign(eps_a=[0.0, 1.0, 2.0, 3.0]), "percent"),
    (lambda d: d.assign(q_kpa=[0.0, 5e5, 8e5, 9e5]), "kPa"),
    (lambda d: d.iloc[:2], "at least 3"),
])
def test_validation_names_file_column_row(tmp_path, change, needle):
    path = csv(tmp_path, change(GOOD.copy()))
    with pytest.raises(UserError, match=needle) as err:
        load_curve(path)
    assert str(path) in str(err.value)


def test_resample_keeps_ends_and_interpolates():
    r = resample(GOOD, 7)
    np.testing.assert_allclose(r.eps_a, np.linspace(0, 0.03, 7))
    np.testing.assert_allclose(r.q_kpa.iloc[[0, 2, 4, 6]], GOOD.q_kpa)


JOB = """
[job]
name = "t"
model = "seed"
[[tests]]
file = "c.csv"
kind = "drained_triaxial"
p0_kpa = 100.0
e0 = 0.8
[params]
free = ["B0", "alpha"]
[params.fixed]
xi = 1.6
[sampler]
chains = 2
"""


@pytest.mark.parametrize(("old", "new", "needle"), [
    ('model = "seed"', 'model = "hypo"', "job.model"),
    ('kind = "drained_triaxial"', 'kind = "shear_box"', "tests[0].kind"),
    ("p0_kpa = 100.0", "p0_kpa = -1.0", "tests[0].p0_kpa"),
    ("e0 = 0.8", "", "tests[0].e0"),
    ('free = ["B0", "alpha"]', 'free = ["B0", "Lambda"]', "unknown parameter 'Lambda'"),
    ("xi = 1.6", "B0 = 1e9", "both free and fixed"),
    ("xi = 1.6", "colour = 1", "params.fixed.colour"),
    ("chains = 2", "chains = 0", "sampler.chains"),
    ("chains = 2", "chainz = 2", "sampler.chainz"),
    ("chains = 2", "divergence_replays = -1", "sampler.divergence_replays"),
    ("chains = 2", "divergence_replays = 1.5", "sampler.divergence_replays"),
    ('name = "t"', 'name = "t', "malformed TOML"),
    ('model = "seed"', 'model = "seed"\nyield_hold_from = 1.0', r"yield_hold_from' must lie in"),
    ('model = "seed"', 'model = "seed"\nyield_hold_from = "late"', "yield_hold_from' must be a"),
    ('model = "seed"', 'model = "seed"\nyield_edge = "reject"\nyield_hold_from = 0.8',
     'yield_hold_from\' needs yield_edge = "plastic"'),
    ("chains = 2", 'chains = 2\n[solver]\nname = "euler"', "solver.name"),
    ("chains = 2", "chains = 2\n[solver]\nrtol = 2.0", "solver.rtol"),
    ("chains = 2", "chains = 2\n[solver]\nsubsteps = 0", "solver.substeps"),
    ("chains = 2", "chains = 2\n[solver]\natol = 1e-9", "solver.atol"),
])
def test_job_errors_name_the_key(tmp_path, old, new, needle):
    csv(tmp_path, GOOD)
    path = tmp_path / "job.toml"
    path.write_text(JOB.replace(old, new))
    with pytest.raises(UserError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        load_job(path)


def test_job_paths_are_relative_to_the_job(tmp_path):
    csv(tmp_path, GOOD)
    path = tmp_path / "job.toml"
    path.write_text(JOB)
    job = load_job(path)
    assert job.tests[0].file == tmp_path / "c.csv"
    assert job.free == ["B0", "alpha"] and job.fixed == {"xi": 1.6} and job.chains == 2


def test_job_solver_overrides_reach_the_likelihood(tmp_path):
    from models.likelihood import solver_for
    from pipeline.calibration.infer import build_problem

    csv(tmp_path, GOOD)
    path = tmp_path / "job.toml"
    path.write_text(JOB + '[solver]\nname = "tsit5"\nrtol = 1e-5\n')
    prob = build_problem(load_job(path))
    cfg = solver_for(prob.spec, prob.scenes[0])
    assert (cfg.name, cfg.rtol, cfg.atol) == ("tsit5", 1e-5, 1e-8)
    path.write_text(JOB)  # no overrides: the scene's default solver
    prob = build_problem(load_job(path))
    assert solver_for(prob.spec, prob.scenes[0]).name == "rk4"


def test_hdf5_store_round_trip_and_errors(tmp_path):
    from pipeline.data.curves import read_hdf5_metadata, write_curves_hdf5

    df = load_curve(csv(tmp_path, GOOD))
    meta = {"kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "provenance": "test"}
    store = tmp_path / "tests.h5"
    write_curves_hdf5(store, {"T1": (df, meta), "T2": (df * 2, {**meta, "p0_kpa": 200.0})})
    back = load_curve(store, group="T2")
    np.testing.assert_array_equal(back.q_kpa.to_numpy(), 2 * df.q_kpa.to_numpy())
    md = read_hdf5_metadata(store)
    assert md["T2"]["p0_kpa"] == 200.0 and md["T1"]["kind"] == "drained_triaxial"
    with pytest.raises(UserError, match="no group 'T3'"):
        load_curve(store, group="T3")
    with pytest.raises(UserError, match="needs the test's group"):
        load_curve(store)
    bad = df.copy()
    bad.loc[2, "q_kpa"] = np.nan
    write_curves_hdf5(tmp_path / "bad.h5", {"T1": (bad, meta)})
    with pytest.raises(UserError, match=r"bad.h5:T1: column 'q_kpa' row 3"):
        load_curve(tmp_path / "bad.h5", group="T1")


def test_job_reads_a_test_from_an_hdf5_store(tmp_path):
    from pipeline.calibration.infer import build_problem
    from pipeline.data.curves import write_curves_hdf5

    df = load_curve(csv(tmp_path, GOOD))
    write_curves_hdf5(tmp_path / "store.h5", {"T1": (df, {"kind": "drained_triaxial"})})
    (tmp_path / "job.toml").write_text(
        '[job]\nname = "h5"\nmodel = "seed"\noutput = "out"\npoints = 7\n'
        '[[tests]]\nfile = "store.h5"\ngroup = "T1"\nkind = "drained_triaxial"\n'
        'p0_kpa = 100.0\ne0 = 0.8\n[params]\nfree = ["lambda"]\n')
    prob = build_problem(load_job(tmp_path / "job.toml"))
    assert prob.job.tests[0].name == "T1"
    np.testing.assert_allclose(prob.data[0]["eps_a"][-1], GOOD.eps_a.iloc[-1])
    assert len(prob.data[0]["q_kpa"]) == 7
