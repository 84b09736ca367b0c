"""The input schema (one source for parser and docs) and `gsh job init`."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline import schema
from pipeline.calibration.job import load_job
from pipeline.calibration.jobinit import init_job
from pipeline.cli import main
from pipeline.io import UserError

ROOT = Path(__file__).resolve().parents[1]
KFS = ROOT / "data" / "literature" / "kfs" / "curves"


def test_docs_page_is_current():
    committed = (ROOT / "docs" / "inputs.md").read_text()
    assert committed == schema.render_markdown(), "run: python -m pipeline.schema"


def test_every_documented_default_is_the_one_used(tmp_path):
    """A job that gives only the required keys gets the schema's defaults in its scenes and
    sampler, so what docs/inputs.md says is what runs."""
    from pipeline.calibration.infer import build_problem

    shutil.copy(KFS / "TMD2.csv", tmp_path / "a.csv")
    (tmp_path / "job.toml").write_text(
        '[job]\n[[tests]]\nfile = "a.csv"\nkind = "drained_triaxial"\np0_kpa = 100.1\n'
        'e0 = 0.9753\n[params]\nfree = ["lambda"]\n')
    job = load_job(tmp_path / "job.toml")
    prob = build_problem(job)
    scene = prob.scenes[0]
    assert float(scene.rho_s) == schema.default("tests", "rho_s")
    assert scene.n == schema.default("job", "points")
    # the axial rate sets the time scale: t_end = path length / rate
    assert float(scene.t_end) == pytest.approx(float(prob.data[0]["eps_a"][-1])
                                               / schema.default("tests", "axial_rate"))
    assert prob.spec.noise == schema.default("job", "noise")
    for k in ("chains", "warmup", "samples", "seed", "map_starts", "map_steps"):
        assert job.setting(k) == schema.default("sampler", k)
    assert job.model == schema.default("job", "model")


def test_parser_refuses_a_key_the_schema_does_not_have(tmp_path):
    (tmp_path / "job.toml").write_text('[job]\nbogus = 1\n[[tests]]\nfile = "a.csv"\n'
                                       '[params]\nfree = ["lambda"]\n')
    with pytest.raises(UserError, match=r"unknown key 'job.bogus'"):
        load_job(tmp_path / "job.toml")


def _table(tmp_path: Path, rows: str) -> Path:
    d = tmp_path / "lab"
    d.mkdir(exist_ok=True)
    for n in ("TMD2", "TMD7", "TMD12", "TMU1"):
        shutil.copy(KFS / f"{n}.csv", d / f"{n}.csv")
    (d / "no_p.csv").write_text("eps_a,eps_v,q_kpa\n0,0,0\n0.01,0,50\n0.02,0,80\n")
    path = d / "tests.csv"
    path.write_text("name,file,kind,p0_kpa,e0,direction,holdout\n" + rows)
    return path


ROWS = ("loose,TMD2.csv,drained_triaxial,100.133,0.9753,compression,\n"
        "medium,TMD7.csv,drained_triaxial,101.633,0.8622,,\n"
        "dense,TMD12.csv,drained_triaxial,100.4,0.6985,,true\n")


def test_job_init_writes_a_job_that_runs_as_written(tmp_path):
    from pipeline.calibration.infer import build_problem

    table = _table(tmp_path, ROWS)
    out = init_job(table, "alpha1", tmp_path / "jobs" / "sand.toml", e_min=0.677, e_max=1.054)
    job = load_job(out)
    assert [t.name for t in job.tests] == ["loose", "medium"]
    assert [t.name for t in job.holdout] == ["dense"]
    assert all(t.file.resolve().is_file() for t in (*job.tests, *job.holdout))
    assert job.model == "alpha1" and "alpha1" in job.free
    assert job.fixed["rho_cp"] == pytest.approx(2650 / 1.677, abs=0.05)
    assert job.fixed["rho_lp"] == pytest.approx(2650 / 2.054, abs=0.05)
    # every free parameter has a prior written out, with its loc in the parameter's unit
    assert set(job.priors) == set(job.free)
    prob = build_problem(job)
    assert len(prob.scenes) == 2


@pytest.mark.parametrize("model", ["friction", "critical", "lode"])
def test_job_init_for_a_registered_variant(tmp_path, model):
    """A variant's registered free set, own parameters and their priors reach the job and
    the likelihood; the potential at the prior centre is finite on real sand."""
    from models.likelihood import coordinate, make_potential
    from models.variants import VARIANTS
    from pipeline.calibration.infer import Objective, build_problem, latent_keys, prior_draws

    table = _table(tmp_path, ROWS)
    job = load_job(init_job(table, model, tmp_path / "j.toml", e_min=0.677, e_max=1.054))
    assert list(job.free) == list(VARIANTS[model].free)
    prob = build_problem(job)
    for name, spec in VARIANTS[model].specs.items():
        if name in job.free:
            assert coordinate(name, job.free, model) == spec.coordinate
            assert job.priors[name]["scale"] == pytest.approx(spec.prior_scale)
    keys = latent_keys(prob)
    obj = Objective(make_potential(prob.spec, prob.base, prob.groups, prob.obs), keys)
    centre = prior_draws(prob.spec, keys, 1, 0)[0]  # the prior medians
    assert np.isfinite(obj(centre)[0])


@pytest.mark.slow
def test_job_init_gives_the_map_search_finite_starting_points(tmp_path):
    """`gsh infer` needs a finite potential at some of its screened starts (prior medians
    and prior draws); the written priors must give it that on a real sand."""
    from models.likelihood import make_potential
    from pipeline.calibration.infer import Objective, build_problem, latent_keys, prior_draws

    table = _table(tmp_path, ROWS)
    job = load_job(init_job(table, "alpha1", tmp_path / "j.toml", e_min=0.677, e_max=1.054))
    prob = build_problem(job)
    keys = latent_keys(prob)
    obj = Objective(make_potential(prob.spec, prob.base, prob.groups, prob.obs), keys)
    starts = prior_draws(prob.spec, keys, int(job.setting("map_starts")), job.seed)
    values = np.array([obj(x)[0] for x in starts])
    assert np.isfinite(values).sum() >= 4  # the MAP search polishes the 4 best


@pytest.mark.parametrize("rows, message", [
    ("a,TMD2.csv,drained_triaxial,abc,0.97,,\n", r"row 2: column 'p0_kpa' must be a number"),
    ("a,TMD2.csv,drained_triaxial,100,0.97,sideways,\n", r"row 2: column 'direction'"),
    ("a,TMD2.csv,drained_triaxial,100,,,\n", r"row 2: column 'e0' is empty"),
    ("a,TMD2.csv,drained_triaxial,100,0.97,,\na,TMD7.csv,drained_triaxial,100,0.86,,\n",
     r"row 3: test name 'a' repeats"),
    ("a,missing.csv,drained_triaxial,100,0.97,,\n", r"missing.csv: file not found"),
    ("a,TMD2.csv,drained_triaxial,100,0.97,,true\n", r"every test is a holdout"),
    # a record without p_kpa, which an undrained test is fitted to
    ("a,no_p.csv,undrained_triaxial,100,0.97,,\n", r"lacks column 'p_kpa'"),
    ("a,TMD2.csv,drained_triaxial,100,1.5,,\n", r"e0 = 1.5 .*outside .*--e-min and --e-max"),
])
def test_job_init_errors_name_the_cause(tmp_path, rows, message):
    table = _table(tmp_path, rows)
    out = tmp_path / "job.toml"
    with pytest.raises(UserError, match=message):
        init_job(table, "seed", out)
    assert not out.exists()


def test_job_init_cli_refuses_to_overwrite(tmp_path, capsys):
    table = _table(tmp_path, ROWS)
    out = tmp_path / "job.toml"
    assert main(["job", "init", str(table), "--model", "seed", "--out", str(out)]) == 0
    first = out.read_text()
    assert main(["job", "init", str(table), "--model", "alpha1", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_text() == first
    assert main(["job", "init", str(table), "--model", "alpha1", "--out", str(out),
                 "--force"]) == 0
    assert 'model = "alpha1"' in out.read_text()


def test_job_init_fix_and_sampler(tmp_path):
    """`--fix NAME` takes a parameter out of the calibration at its prior median (the
    written prior's loc), `--fix NAME=VALUE` at VALUE; `--sampler` sets [sampler] keys."""
    table = _table(tmp_path, ROWS)
    plain = load_job(init_job(table, "hardening", tmp_path / "a.toml", e_min=0.677,
                              e_max=1.054))
    out = tmp_path / "b.toml"
    assert main(["job", "init", str(table), "--model", "hardening", "--out", str(out),
                 "--e-min", "0.677", "--e-max", "1.054", "--fix", "h_c", "--fix", "c_h=2.5",
                 "--sampler", "target_accept=0.95", "--sampler", "samples=1500"]) == 0
    job = load_job(out)
    assert list(job.free) == [n for n in plain.free if n not in ("h_c", "c_h")]
    assert job.fixed["h_c"] == pytest.approx(plain.priors["h_c"]["loc"])
    assert job.fixed["c_h"] == 2.5
    assert "h_c" not in job.priors and "c_h" not in job.priors
    assert job.setting("target_accept") == 0.95 and job.samples == 1500
    assert job.fixed["rho_cp"] == plain.fixed["rho_cp"]


def test_job_init_solver_reaches_the_scenes(tmp_path):
    """`--solver` writes a `[solver]` table that the job reads and every fitted scene's
    solver follows (substeps 6 where the default for these curves is fewer)."""
    from models.integrate import default_solver
    from models.likelihood import solver_for
    from pipeline.calibration.infer import build_problem

    table = _table(tmp_path, ROWS)
    plain = build_problem(load_job(init_job(table, "hardening", tmp_path / "a.toml")))
    assert "[solver]" not in (tmp_path / "a.toml").read_text()
    out = tmp_path / "b.toml"
    assert main(["job", "init", str(table), "--model", "hardening", "--out", str(out),
                 "--solver", "substeps=6"]) == 0
    job = load_job(out)
    assert job.solver == {"substeps": 6}
    prob = build_problem(job)
    for s0, s in zip(plain.scenes, prob.scenes, strict=True):
        assert solver_for(plain.spec, s0) == default_solver(s0)
        assert default_solver(s0).substeps < 6
        assert solver_for(prob.spec, s).substeps == 6 and solver_for(prob.spec, s).name == "rk4"


def test_job_init_prior_moves_a_centre_and_keeps_its_width(tmp_path):
    """`--prior NAME=VALUE` moves the written prior's centre (its unit the registry's:
    `phi_c` in degrees), keeps its width, and the other centres as without it."""
    table = _table(tmp_path, ROWS)
    plain = load_job(init_job(table, "hypoplastic", tmp_path / "a.toml", e_min=0.677,
                              e_max=1.054))
    out = tmp_path / "b.toml"
    assert main(["job", "init", str(table), "--model", "hypoplastic", "--out", str(out),
                 "--e-min", "0.677", "--e-max", "1.054", "--prior", "phi_c=31.5",
                 "--prior", "n=0.3"]) == 0
    job = load_job(out)
    assert plain.priors["phi_c"]["loc"] == pytest.approx(33.1)
    assert job.priors["phi_c"]["loc"] == 31.5 and job.priors["n"]["loc"] == 0.3
    for name in job.free:
        assert job.priors[name]["scale"] == plain.priors[name]["scale"], name
        if name not in ("phi_c", "n"):
            assert job.priors[name]["loc"] == plain.priors[name]["loc"], name


@pytest.mark.parametrize("extra, message", [
    (["--fix", "phi_c"], "--fix phi_c: not a free parameter of hardening"),
    (["--fix", "h_c", "--prior", "h_c=0.5"], "--prior h_c: not a free parameter of this job"),
    (["--prior", "h_c=big"], "--prior h_c=big: the prior centre is not a number"),
    (["--prior", "h_c"], "--prior h_c: write KEY=VALUE"),
    (["--prior", "lambda=-3"], "the prior centres (--e-min/--e-max, --prior):"),
    (["--solver", "steps=3"], "--solver steps: unknown key"),
    (["--solver", "substeps=1.5"], "--solver substeps=1.5: must be an integer"),
    (["--solver", "name=euler"], "--solver name=euler: one of rk4"),
    (["--fix", "h_c=big"], "--fix h_c=big: the value is not a number"),
    (["--sampler", "samples"], "--sampler samples: write KEY=VALUE"),
    (["--sampler", "steps=3"], "--sampler steps: unknown key"),
    (["--sampler", "warmup=1.5"], "--sampler warmup=1.5: must be an integer"),
])
def test_job_init_fix_and_sampler_errors(tmp_path, capsys, extra, message):
    table = _table(tmp_path, ROWS)
    out = tmp_path / "j.toml"
    assert main(["job", "init", str(table), "--model", "hardening", "--out", str(out),
                 *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_curve_loader_uses_the_schema_columns(tmp_path):
    from pipeline.data.curves import load_curve

    f = tmp_path / "c.csv"
    f.write_text("eps_a,eps_v\n0,0\n0.01,0.001\n0.02,0.002\n")
    with pytest.raises(UserError, match=r"missing column 'q_kpa'"):
        load_curve(f)
    assert "q_kpa" in schema.required_columns("drained_triaxial")
    assert "p_kpa" in schema.required_columns("undrained_triaxial")


def test_scene_defaults_are_make_scene_defaults():
    import inspect

    from models.scenes import make_scene

    sig = inspect.signature(make_scene).parameters
    for k in schema.SCENE:
        if k.name in sig and not k.required:
            assert sig[k.name].default == k.default, k.name
    for k in schema.JOB["tests"]:
        if k.name in ("rho_s", "axial_rate", "direction"):
            assert sig[k.name].default == k.default, k.name
