"""Side by side with GA-cal on the Karlsruhe fine sand drained tests.

GA-cal (F. J. Mendez et al., Acta Geotechnica 16, 2021; Fortran, AGPL-3.0,
github.com/FraJoMen/GA-cal) calibrates the same von Wolffersdorff model with a genetic
algorithm, explicit Euler integration and a least-squares score. It is never vendored:
`python -m pipeline.studies.gacal --source DIR` compiles the Fortran files of a checkout
(`DIR/GA-cal Source code/*.f90`) with gfortran in a scratch folder, writes its input files
from the fitted tests of the bundled job `kfs-drained-hypoplastic`, runs it, and scores its
best fit with this project's integrator on the fitted and held-out tests, beside the
posterior-median curves of `gsh infer` (`reports/kfs/kfs-drained-hypoplastic/metrics.csv`).
Not part of CI (needs gfortran and the GA-cal sources).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[2]
JOB = ROOT / "data" / "jobs" / "kfs-drained-hypoplastic" / "job.toml"
SOURCES = ("Read_input", "Create_Pop", "Evaluate_Pop", "Write_out", "GA-cal_main")
# GA-cal's search domain (its Domain.txt): its example's ranges, e_c0 and the ratios
# widened to contain Karlsruhe fine sand's index values (e_d0/e_c0 = 0.642)
DOMAIN = {"phi": (25.0, 40.0, "deg"), "hs": (1.0, 9.0, "GPa"), "n": (0.20, 0.40, "-"),
          "ec0": (0.90, 1.20, "-"), "alpha": (0.05, 0.30, "-"), "beta": (1.00, 2.50, "-"),
          "rat_ed": (0.55, 0.70, "lambda_d"), "rat_ei": (1.05, 1.30, "lambda_i")}
GA_SETUP = {"number_individual__N_POP": 500, "problem_dimension__P_dim": 8,
            "numero_di_iterate__N_ITER": 20, "numero_di_Elite__N_E": 5,
            "rat_di_accopiamento__N_F": 0.5, "coeff_mutazione_fin._mu_en": 0.1,
            "coeff_mutazione_ini._mu_in": 0.5}  # its example's settings
POINTS = 31


def build(src: Path, work: Path) -> Path:
    """Compile GA-cal's Fortran sources into `work/ga-cal`."""
    folder = src / "GA-cal Source code"
    files = [folder / f"{s}.f90" for s in SOURCES]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise SystemExit(f"{folder}: missing {', '.join(missing)} (a GA-cal checkout?)")
    if shutil.which("gfortran") is None:
        raise SystemExit("gfortran not found (Debian: apt-get install gfortran)")
    exe = work / "ga-cal"
    subprocess.run(["gfortran", "-O2", "-o", str(exe), *map(str, files)], cwd=work,
                   check=True, capture_output=True)
    return exe


def write_inputs(work: Path, tests) -> None:
    """GA-cal's input files for drained triaxial tests only (its `data/` folder)."""
    from pipeline.data.curves import load_curve, resample

    data = work / "data"
    data.mkdir(parents=True, exist_ok=True)
    rows, init = [], []
    for k, t in enumerate(tests, start=1):
        r = resample(load_curve(t.file, t.strain, t.group), POINTS)
        # GA-cal: axial strain int D dt [%] (natural), volumetric (e - e0)/(1 + e0) [%]
        # negative in compression, q [MPa]
        eps_v_eng = 1.0 - np.exp(-r.eps_v.to_numpy())
        for ea, ev, q in zip(100 * r.eps_a, -100 * eps_v_eng, r.q_kpa / 1e3, strict=True):
            rows.append(f"{ea:.6f}\t{ev:.6f}\t{q:.6f}\t{k}")
        init.append(f"{t.p0_kpa:.3f},{t.p0_kpa:.3f},{t.e0:.5f}")
    (data / "TD_data.txt").write_text(
        "#_Triaxial_experimental_data______________________\n"
        "#_epsa(%)>0comp__epsv(%)<0comp___q(MPa)__________\n" + "\n".join(rows) + "\n")
    (data / "init_TD.txt").write_text(
        "#____Triaxial_initial_condition_tests__________\n"
        "#__T1(kPa)______T2(kPa)________e_(-)_____________\n" + "\n".join(init) + "\n")
    # one dummy oedometer test with zero weight: GA-cal reads at least one
    (data / "OE_data.txt").write_text(
        "#_oedometric_experimental_data___\n#___e_(-)___sigv_(MPa)___id_(-)__\n"
        "0.90\t0.010\t1\n0.899\t0.020\t1\n0.898\t0.030\t1\n")
    (data / "init_OE.txt").write_text("#____Eodometric_initial_condition_tests__\n"
                                      "#__T1(kPa)__T2(kPa)__e_(-)__\n10.0,5.0,0.90\n")
    (data / "Domain.txt").write_text(
        "#____Parameter's_domain_for_Sand_Hypoplasticity___\n"
        + "".join(f"{k},{lo},{hi},#{u}\n" for k, (lo, hi, u) in DOMAIN.items()))
    (data / "GA_setup.txt").write_text(
        "#____Parameter's_GA_regression_problem____________\n"
        + "".join(f"{k},{v}\n" for k, v in GA_SETUP.items()))
    (work / "input.txt").write_text(
        "#_____________Input_data_parameter_______________\n"
        f"Number_EDOTest,1\nNumber_TxDTest,{len(tests)}\nIntegratio_step,100\n"
        "Weight_OE,0\nWeight_TD_q,1\nWeight_TD_e,1\ndata_TD,TD_data.txt\n"
        "data_OE,OE_data.txt\ndata_Domainfile,Domain.txt\ndata_GAsetup,GA_setup.txt\n"
        "data_OE_init,init_OE.txt\ndata_TD_init,init_TD.txt\n")


def read_best_fit(log: str) -> dict[str, float]:
    """The `Best fit` row of GA-cal's output, as this project's parameter names."""
    lines = log.splitlines()
    i = max(j for j, s in enumerate(lines) if "Best fit" in s)
    vals = [float(x) for x in lines[i + 3].split()]
    phi, hs, n, ec0, alpha, beta, rat_ei, rat_ed = vals
    return {"phi_c": phi, "h_s": hs * 1e9, "n": n, "e_d0": rat_ed * ec0, "e_c0": ec0,
            "e_i0": rat_ei * ec0, "alpha": alpha, "beta": beta}


def score(job, values: dict[str, float]) -> pd.DataFrame:
    """q RMSE / peak measured q of the curve of `values` for every test of the job."""
    from pipeline.calibration.predict import point_curves

    rows = []
    for t, role, _, r, res in point_curves(job, values):
        ok = int(res.status) == 0
        q = np.asarray(res.q) / 1e3
        rmse = float(np.sqrt(np.mean((q - r.q_kpa.to_numpy()) ** 2))) if ok else math.inf
        rows.append({"test": t.name, "role": role,
                     "q_rel_rmse": rmse / float(np.max(np.abs(r.q_kpa)))})
    return pd.DataFrame(rows)


def run(source: Path, out: Path, report: Path) -> int:
    from pipeline.calibration.job import load_job

    job = load_job(JOB)
    with tempfile.TemporaryDirectory(prefix="gacal-") as tmp:
        work = Path(tmp)
        exe = build(source, work)
        write_inputs(work, job.tests)
        t0 = time.perf_counter()
        proc = subprocess.run([str(exe)], cwd=work, input="input.txt\n\n", text=True,
                              capture_output=True, timeout=3600)
        wall = time.perf_counter() - t0
        if "Best fit" not in proc.stdout:
            raise SystemExit(f"GA-cal did not finish: {proc.stdout[-500:]} {proc.stderr[-500:]}")
        best = read_best_fit(proc.stdout)
    print(f"GA-cal: {wall:.1f} s wall; best fit {best}", flush=True)
    ga = score(job, best).rename(columns={"q_rel_rmse": "gacal_q_rel_rmse"})
    ours = pd.read_csv(report / "metrics.csv")
    both = ga.merge(ours[["test", "stress_rel_rmse"]].rename(
        columns={"stress_rel_rmse": "gsh_infer_q_rel_rmse"}), on="test")
    diag = json.loads((report / "diagnostics.json").read_text())
    fitted = json.loads((report / "params_fitted.json").read_text())["parameters"]
    out.mkdir(parents=True, exist_ok=True)
    both.to_csv(out / "gacal_tests.csv", index=False, float_format="%.6g")
    summary = {
        "gacal_wall_s": wall, "gacal_evaluations": GA_SETUP["number_individual__N_POP"]
        * (GA_SETUP["numero_di_iterate__N_ITER"] + 1), "gacal_best_fit": best,
        "gsh_infer_sampling_s": diag["sampling_seconds"], "gsh_infer_verdict": diag["verdict"],
        "gsh_infer_median": {k: v["median"] for k, v in fitted.items()},
        "median_q_rel_rmse": {
            f"{who}_{role.replace(' ', '_')}": float(np.median(g[col]))
            for who, col in (("gacal", "gacal_q_rel_rmse"), ("gsh_infer", "gsh_infer_q_rel_rmse"))
            for role, g in both.groupby("role")}}
    (out / "gacal_summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", required=True, type=Path, help="a GA-cal checkout")
    ap.add_argument("--out", default=ROOT / "reports" / "peers", type=Path)
    ap.add_argument("--report", default=ROOT / "reports" / "kfs" / "kfs-drained-hypoplastic",
                    type=Path, help="the gsh infer report to compare with")
    a = ap.parse_args()
    raise SystemExit(run(a.source, a.out, a.report))
