"""`gsh simulate`: the file contract of DESIGN.md section 7 and every error path."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENE = {"kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "rho_s": 2650.0,
         "axial_rate": 1e-5, "eps_a_max": 0.05, "n": 11}


def write(tmp_path, name, obj):
    path = tmp_path / name
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(path)


def run(tmp_path, capsys, scene=SCENE, params=None, extra=()):
    s = write(tmp_path, "scene.json", scene)
    p = write(tmp_path, "params.json", params if params is not None else {})
    out = tmp_path / "out.csv"
    rc = main(["simulate", "--scene", s, "--params", p, "--out", str(out), *extra])
    return rc, out, capsys.readouterr()


def test_writes_the_contract_columns(tmp_path, capsys):
    rc, out, cap = run(tmp_path, capsys)
    assert rc == 0, cap.err
    df = pd.read_csv(out)
    assert list(df.columns[:5]) == ["eps_a", "eps_v", "q_kpa", "p_kpa", "e"]
    assert len(df) == 11
    np.testing.assert_allclose(df.eps_a, np.linspace(0, 0.05, 11), atol=1e-12)
    assert df.q_kpa.iloc[0] == pytest.approx(0.0, abs=1e-6)
    assert df.p_kpa.iloc[0] == pytest.approx(100.0, rel=1e-9)
    np.testing.assert_allclose(df.e, 2650.0 * np.exp(-df.eps_v) / (2650.0 / 1.8) - 1, rtol=1e-9)
    assert "drained_triaxial" in cap.out


@pytest.mark.parametrize(("scene", "params", "needle"), [
    ("{not json", {}, "malformed JSON"),
    ({**SCENE, "colour": 1}, {}, "unknown key 'colour'"),
    ({k: v for k, v in SCENE.items() if k != "e0"}, {}, "missing key 'e0'"),
    ({**SCENE, "kind": "shear_box"}, {}, "key 'kind'"),
    ({**SCENE, "e0": 1.5}, {}, "e0 = 1.5"),
    ({**SCENE, "e0": "dense"}, {}, "key 'e0' must be float"),
    ({**SCENE, "axial_rate": -1.0}, {}, "axial_rate"),
    (SCENE, {"B0": -1.0}, "'B0'"),
    (SCENE, {"Lambda": 3.0}, "unknown parameter 'Lambda'"),
    (SCENE, {"rho_lp": 1700.0}, "rho_lp"),
    (SCENE, {"alpha1": 0.5}, "alpha1"),
    (SCENE, "[1, 2]", "JSON object"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, scene, params, needle):
    rc, out, cap = run(tmp_path, capsys, scene, params)
    assert rc == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gsh: error:"), cap.err
    assert needle in lines[0]
    assert not out.exists()
    assert not list(tmp_path.glob(".out.csv*"))


def test_missing_file(tmp_path, capsys):
    p = write(tmp_path, "params.json", {})
    rc = main(["simulate", "--scene", str(tmp_path / "nope.json"), "--params", p,
               "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "file not found" in err and "nope.json" in err


def test_solver_failure_exits_nonzero_without_output(tmp_path, capsys):
    scene = {**SCENE, "kind": "undrained_triaxial", "eps_a_max": 0.2, "n": 51}
    rc, out, cap = run(tmp_path, capsys, scene)
    assert rc == 2 and "yield" in cap.err and "eps_a" in cap.err
    assert not out.exists()
    rc, out, cap = run(tmp_path, capsys, scene, extra=["--allow-partial"])
    assert rc == 0
    df = pd.read_csv(out)
    assert 1 < len(df) < 51


def test_refused_solver_is_a_user_error(tmp_path, capsys):
    rc, out, cap = run(tmp_path, capsys, {**SCENE, "Tg": "dynamic"}, extra=["--solver", "rk4"])
    assert rc == 2 and "explicit" in cap.err and not out.exists()


def test_no_traceback_from_the_console_script(tmp_path):
    s = write(tmp_path, "scene.json", {**SCENE, "e0": -3})
    p = write(tmp_path, "params.json", {})
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "simulate", "--scene", s,
                           "--params", p, "--out", str(tmp_path / "o.csv")],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_bundled_example_scenes_load():
    from pipeline.io import load_params, load_scene

    params, energy = load_params(ROOT / "data/params/example.json")
    for path in sorted((ROOT / "data/scenes").glob("*.json")):
        scene = load_scene(path, params, energy=energy)
        assert scene.n >= 2


def test_compilation_cache_folder(monkeypatch, tmp_path):
    from pipeline import cache_dir

    monkeypatch.setenv("GSH_CACHE_DIR", str(tmp_path / "c"))
    assert cache_dir() == str(tmp_path / "c")
    monkeypatch.setenv("GSH_CACHE_DIR", "")
    assert cache_dir() is None  # set empty: off
    monkeypatch.delenv("GSH_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == str(tmp_path / "xdg" / "gsh" / "jax")


def test_cli_lets_xla_see_every_core():
    """Importing the CLI must not start JAX: `main` sets XLA's host device count first, so
    that a job's chains run one per core (NUTS `pmap`), not vectorised on one device."""
    code = ("import os, sys; os.environ.pop('XLA_FLAGS', None)\n"
            "from pipeline import cli, cpu_cores\n"
            "assert 'jax' not in sys.modules\n"
            "cli._expose_cores()\n"
            "import jax\n"
            "print(jax.local_device_count(), cpu_cores())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    devices, cores = map(int, out.stdout.split())
    assert devices == cores


def test_sbc_draws_not_a_multiple_of_thin_is_refused(tmp_path, capsys):
    rc = main(["bench", "sbc", "--draws", "401", "--thin", "4", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert rc == 2 and "--draws 401 is not a multiple of --thin 4" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "s").exists()


@pytest.mark.slow
def test_bench_forward_writes_its_figures(tmp_path):
    # a subprocess: the benchmark pins its own process to one core
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "bench", "forward",
                           "--repeats", "2", "--batch", "3", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    df = pd.read_csv(out / "forward.csv").set_index("figure")
    for fig in ("compile", "forward", "batch_per_curve", "grad_over_loss",
                "speedup_one_curve", "speedup_batch", "forward_two_points",
                "grad_over_loss_two_points"):
        assert np.isfinite(df.loc[fig, "value"]) and df.loc[fig, "value"] > 0, fig
    assert df.loc["batch_size", "value"] == 3
    # the default solver against the tight reference: the README's error class
    assert df.loc["forward_q_error", "value"] < 1e-4
    # the exponent read at n_D = 1/2 is the seed's energy, to rounding
    assert df.loc["exponent_q_difference", "value"] < 1e-12
    assert set(df.commit) != {""} and df.cores.min() >= 1
    assert "at this curve's error" in df.loc["speedup_one_curve", "note"]
    printed = f"{df.loc['forward', 'value']:.3f} ms"
    assert printed in proc.stdout


@pytest.mark.slow
def test_bench_potential_times_a_jobs_value_and_gradient(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "bench", "potential",
                           "--repeats", "2", "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    df = pd.read_csv(out / "potential.csv").set_index("figure")
    for fig in ("value", "value_and_grad", "grad_over_value"):
        assert np.isfinite(df.loc[fig, "value"]) and df.loc[fig, "value"] > 0, fig
    assert df.loc["grad_over_value", "value"] == pytest.approx(
        df.loc["value_and_grad", "value"] / df.loc["value", "value"], rel=1e-9)
    # the bundled job at a prior draw: a finite potential, named, and no machine path
    assert np.isfinite(df.loc["potential", "value"]) and df.loc["value", "note"] == (
        "synthetic-drained")
    assert str(ROOT) not in proc.stdout


def test_the_fixed_part_is_the_benchmark_curve_cut_after_its_first_interval():
    import models
    from pipeline.studies.bench import bench_scene

    full, short = bench_scene(), bench_scene(2)
    assert full.n == 200 and short.n == 2
    np.testing.assert_allclose(np.asarray(short.times), np.asarray(full.times)[:2], rtol=1e-14)
    solver = models.default_solver(full)
    a, b = models.simulate(models.default_params(), full, solver), models.simulate(
        models.default_params(), short, solver)
    # the same steps to the first output point: the short curve is the long one's start
    np.testing.assert_allclose(np.asarray(b.q), np.asarray(a.q)[:2], rtol=1e-12)
    assert float(a.eps_a[-1]) == pytest.approx(0.2, rel=1e-12)


def test_cost_at_equal_error_is_exact_for_a_power_law():
    from pipeline.studies.bench import at_error

    def cost(e):  # a fourth-order method: time ~ error^(-1/4)
        return 3e-3 * e ** -0.25

    e0, e1 = 2e-6, 1e-7
    for err in (1e-6, 5e-7, 1.3e-7):
        assert at_error(err, (e0, cost(e0)), (e1, cost(e1))) == pytest.approx(cost(err),
                                                                              rel=1e-12)
    # the bracket's ends are its settings' own times
    assert at_error(e1, (e0, 1.0), (e1, 2.0)) == pytest.approx(2.0)
