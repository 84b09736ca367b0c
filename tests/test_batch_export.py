"""`gsh batch` on a local Dask cluster (three tiny jobs, one made to fail; killed and
rerun), and the round trips of `gsh export`."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import arviz as az
import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "data/jobs/synthetic-drained"

TINY = """
[job]
model = "seed"
points = 11
[[tests]]
file = "drained_200kpa.csv"
kind = "drained_triaxial"
p0_kpa = 200.0
e0 = {e0}
[params]
free = ["lambda", "lambda1"]
[params.fixed]
B0 = 5.0e9
alpha = 0.75
[sampler]
chains = 1
warmup = 40
samples = 40
seed = {seed}
map_steps = 10
map_starts = 4
chunk = 20
"""

BATCH = """
[batch]
name = "tiny-batch"
output = "{out}"
# one worker: the jobs run one after the other, so that the kill after the first one
# finds the other unfinished (a and c share their programs: on two workers they finished
# within the same fraction of a second)
workers = 1

[[jobs]]
file = "a.toml"
name = "a"

[[jobs]]
file = "bad.toml"
name = "bad"

# inline; the structure and data of a.toml (another seed), so that a job compiled in one
# process is served by the persistent cache to the other
[[jobs]]
name = "c"
[jobs.job]
model = "seed"
points = 11
[[jobs.tests]]
file = "drained_200kpa.csv"
kind = "drained_triaxial"
p0_kpa = 200.0
e0 = 0.8
[jobs.params]
free = ["lambda", "lambda1"]
[jobs.params.fixed]
B0 = 5.0e9
alpha = 0.75
[jobs.sampler]
chains = 1
warmup = 40
samples = 40
map_steps = 10
map_starts = 4
chunk = 20
"""


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("batch")
    shutil.copy(BUNDLED / "drained_200kpa.csv", tmp)
    (tmp / "a.toml").write_text(TINY.format(e0=0.8, seed=1))
    (tmp / "bad.toml").write_text(TINY.format(e0=5.0, seed=2))  # rho0 below rho_lp: fails
    (tmp / "batch.toml").write_text(BATCH.format(out=tmp / "out"))
    return tmp


@pytest.fixture(scope="module")
def batch_run(batch_dir):
    """Killed (SIGKILL to the whole process group, the Dask worker included) as soon as its
    first job is complete, then rerun to the end in this process."""
    from pipeline.calibration.batch import run_batch

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "batch",
                             str(batch_dir / "batch.toml")], cwd=batch_dir, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    out = batch_dir / "out"
    # a cold compile in two workers beside another test process can take many minutes
    deadline = time.time() + 1500
    done = []
    while time.time() < deadline and proc.poll() is None and not done:
        done = [d.name for d in out.glob("*")
                if (d / "diagnostics.json").is_file() and not d.name.endswith(".partial")]
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    summary, rows = run_batch(batch_dir / "batch.toml", log=lambda *a, **k: None)
    return {"done_before_kill": done, "summary": summary, "rows": rows, "out": out}


@pytest.mark.slow
def test_batch_survives_a_kill_and_isolates_the_failing_job(batch_run):
    assert len(batch_run["done_before_kill"]) == 1, "killed before (or after) a job completed"
    rows = {r["job"]: r for r in batch_run["rows"]}
    first = batch_run["done_before_kill"][0]
    other = ({"a", "c"} - {first}).pop()
    assert rows[first]["state"] == "skipped (complete)"  # not redone after the kill
    assert rows[other]["state"] == "done"
    assert rows["bad"]["state"] == "failed" and "e0 = 5" in rows["bad"]["error"]
    df = pd.read_csv(batch_run["summary"])
    assert list(df.job) == ["a", "bad", "c"]
    assert {"verdict", "wall_s", "lambda_median", "lambda_hdi94_lo"} <= set(df.columns)
    for name in ("a", "c"):
        assert (batch_run["out"] / name / "posterior.nc").is_file()
        assert not (batch_run["out"] / f"{name}.partial").exists()
    assert not (batch_run["out"] / "bad").exists()  # no half-written output folder


@pytest.mark.slow
def test_rerun_skips_completed_jobs(batch_dir, batch_run):
    from pipeline.calibration.batch import run_batch

    _, rows = run_batch(batch_dir / "batch.toml", log=lambda *a, **k: None)
    states = {r["job"]: r["state"] for r in rows}
    assert states == {"a": "skipped (complete)", "bad": "failed", "c": "skipped (complete)"}


def test_batch_file_errors_name_the_entry(tmp_path):
    from pipeline.calibration.batch import load_batch
    from pipeline.io import UserError

    (tmp_path / "b.toml").write_text('[[jobs]]\nfile = "x.toml"\ncolour = 1\n')
    with pytest.raises(UserError, match=r"jobs\[0\]: unknown key 'colour'"):
        load_batch(tmp_path / "b.toml")
    (tmp_path / "b.toml").write_text('[[jobs]]\nfile = "a.toml"\n[[jobs]]\nfile = "a.toml"\n')
    (tmp_path / "a.toml").write_text(TINY.format(e0=0.8, seed=1))
    with pytest.raises(UserError, match="appears twice"):
        load_batch(tmp_path / "b.toml")


@pytest.mark.slow
def test_export_round_trips(batch_run, tmp_path):
    from pipeline.data.export import export, read_hdf5

    run = batch_run["out"] / "a"
    fitted = json.loads((run / "params_fitted.json").read_text())
    post = az.from_netcdf(str(run / "posterior.nc")).posterior

    doc = json.loads(export(run, "json", tmp_path / "a.json").read_text())
    for n, v in fitted["parameters"].items():
        assert doc["parameters"][n]["value"] == v["median"]
        assert doc["parameters"][n]["hdi94"] == v["hdi94"]
        assert doc["parameters"][n]["unit"] == v["unit"]
    assert doc["fixed"]["B0"] == 5.0e9 and doc["verdict"] in ("pass", "fail")

    df = pd.read_csv(export(run, "csv", tmp_path / "a.csv")).set_index("name")
    assert df.loc["lambda", "value"] == pytest.approx(fitted["parameters"]["lambda"]["median"],
                                                      rel=1e-15)
    assert df.loc["B0", "kind"] == "fixed"

    h5 = read_hdf5(export(run, "hdf5", tmp_path / "a.h5"))
    np.testing.assert_array_equal(h5["posterior"]["lambda"], post["lambda"].values)
    assert h5["units"]["lambda"] == "s/m^2" and h5["attrs"]["layout"] == "gsh-posterior-1"
    assert h5["summary"].set_index("name").loc["lambda1", "value"] == pytest.approx(
        fitted["parameters"]["lambda1"]["median"])

    nc = az.from_netcdf(str(export(run, "netcdf", tmp_path / "a.nc")))
    np.testing.assert_array_equal(nc.posterior["lambda1"].values, post["lambda1"].values)

    combined = pd.read_csv(export(batch_run["out"], "csv", tmp_path / "all.csv"))
    assert set(combined.job) == {"a", "c"}  # the failed job has nothing to export


def test_export_errors(tmp_path):
    from pipeline.data.export import export
    from pipeline.io import UserError

    with pytest.raises(UserError, match="not a completed run folder"):
        export(tmp_path, "json")
    with pytest.raises(UserError, match="unknown format"):
        export(tmp_path, "xlsx")
    assert not list(tmp_path.iterdir())  # nothing written
