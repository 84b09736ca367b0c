"""Calibration on the Karlsruhe fine sand records: bundled jobs, model comparison, reports.

`gsh literature [--quick] [--only JOB] [--out reports/kfs] [--kfold]` runs each bundled
job (`data/jobs/kfs-*`, written by `write_jobs` from `JOBS`), then for each: whole-test
LOO (ArviZ's PSIS over each test's summed log-likelihood, with its standard error and
Pareto-k counts; with `--kfold` a test whose k is high is refitted out instead),
posterior predictive 94 % bands, q RMSE and log predictive density for every fitted and
held-out test, held-out coverage, prior against posterior width; and the comparison of
the models fitted to the same data (`merge_comparison`: ELPD differences to the best of
the set with their paired standard error): the GSH variants and hypoplasticity, the
baseline. `--merge` adds the jobs run now to the tables already in
the report folder (their whole-test LOO is kept in `loo_by_test.csv`, so differences
between jobs run at different times keep their paired standard error). LOO leaves out
one whole test at a time (`loo_table`); tables of earlier versions, whose LOO left out
single points, are marked `loo_unit = point` and ranked apart.

Choices that are not fitted (stated in the jobs and the report):
- `rho_cp`, `rho_lp` from the index void ratios, `rho_s/(1+e_min)` and `rho_s/(1+e_max)`;
- `alpha` fixed: element tests see `B0` and `alpha` only as `K = B0 (1-alpha)^(5/2)`;
- hypoplasticity: the index void ratios and the critical friction angle are prior centres
  (`e_d0 = e_min`, `e_c0 = e_max`, `e_i0 = 1.15 e_max`, `phi_c = 33.1 deg`), not fixed;
- the drained set is fitted on the ~100 and ~300 kPa tests of all five densities and the
  ~50, ~200 and ~400 kPa tests are held out (interpolation and extrapolation in pressure),
  to keep a job within minutes on two cores.
"""

from __future__ import annotations

import json
import shutil
from functools import partial
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd

from models.families import MODELS
from pipeline.calibration.jobinit import FREE, JobTemplate, index_values, job_text
from pipeline.data.kfs import E_MAX, E_MIN, RHO_S

ROOT = Path(__file__).resolve().parents[2]
KFS_DIR = ROOT / "data" / "literature" / "kfs"
JOBS_DIR = ROOT / "data" / "jobs"
LOO_FILE = "loo_by_test.csv"  # per job: each fitted test's elpd_i and Pareto k

DRAINED_FIT = ("TMD2", "TMD4", "TMD7", "TMD9", "TMD12", "TMD14", "TMD17", "TMD19", "TMD22",
               "TMD24")
DRAINED_ALL = tuple(f"TMD{i}" for i in range(1, 26))
SAMPLER = {"chains": 2, "warmup": 300, "samples": 300, "seed": 0}
# the settings that passed a set's first variant, reused by those that followed it: the
# undrained sets' (undrained-both lode_hardening), the oedometer set's (hardening), the
# joint set's (hardening_nD_stable)
UNDRAINED_PASSING = {"warmup": 600, "samples": 1500, "target_accept": 0.995}
OEDOMETER_PASSING = {"warmup": 1000, "samples": 3000, "target_accept": 0.99}
JOINT_PASSING = {"warmup": 400, "samples": 1200, "target_accept": 0.99}
# jobs run longer, so that the best variant of a set can pass. lode_hardening: r-hat 1.013,
# bulk ESS 226 at 300 + 300; 50 divergences at 600 + 600 on the alpha1-k_c ridge; 7 in the
# tails at 600 + 1500 and target_accept 0.95 (r-hat 1.006, ESS 729). Drained alpha1 with
# loose packing held as plastic: r-hat 1.022, ESS 184, no divergence at 300 + 300 in 405 s
LONGER = {"kfs-undrained-both-lode_hardening": UNDRAINED_PASSING,
          "kfs-drained-alpha1": {"warmup": 300, "samples": 900},
          # 23 divergences at 0.8, at the narrow end of the alpha1-k_c ridge (not a wall);
          # at 0.95 none, ESS 286 in 900 draws per chain
          "kfs-drained-hardening": {"warmup": 300, "samples": 1500, "target_accept": 0.95},
          # the oedometer set's best variant: ESS 106, r-hat 1.019 at 300 + 300; ESS 310 (c_h),
          # 3 divergences at 300 + 1500; 1 divergence at 300 + 3000 and 0.95, the chains'
          # step sizes 3x apart (an adaptation too short)
          "kfs-oedometer-hardening": OEDOMETER_PASSING,
          # critical and lode lead the oedometer set's whole-test LOO (by 4.6 +- 0.8 over
          # hardening) and failed at 300 + 300 (ESS 231 and 201; 6 divergences for
          # critical): the settings that passed hardening on the same tests
          "kfs-oedometer-critical": OEDOMETER_PASSING,
          "kfs-oedometer-lode": OEDOMETER_PASSING,
          # leads the set's LOO by 2.2 +- 7.5 over critical; r-hat 1.021, ESS 94 at 300 + 300
          "kfs-oedometer-lode_saturation": OEDOMETER_PASSING,
          # the compression-only undrained set's: r-hat 1.13, 78 divergences at 300 + 300;
          # the settings that sampled undrained-both lode_hardening to 1 divergence
          "kfs-undrained-hardening": {"warmup": 600, "samples": 1500, "target_accept": 0.99},
          # leads the set's whole-test LOO; at 300 + 300 with lambda sampled as
          # log(lambda (1-kappa)) (2.5 min): 8 divergent, where the loose TMU5 falls by 564
          # (reports/kfs/run_undrained_lode_hardening_300.log): the settings that passed
          # undrained-both lode_hardening
          "kfs-undrained-lode_hardening": UNDRAINED_PASSING,
          # lead the set's whole-test LOO beside lode_hardening (13.9 +- 54 and 10.0 +- 9.0
          # ahead of it) and failed at 300 + 300 in the compression coordinates (r-hat
          # 1.059 / 1.070, ESS 26 / 48, divergent where TMU5 falls;
          # run_undrained_lode_and_lode_saturation_300.log): the settings that passed it.
          # lode_saturation passes; lode fails by 3 divergences (r-hat 1.003, ESS 493;
          # run_undrained_lode_and_lode_saturation.log)
          "kfs-undrained-lode": UNDRAINED_PASSING,
          "kfs-undrained-lode_saturation": UNDRAINED_PASSING,
          # then first in the set's whole-test LOO (8.4 +- 4.1 ahead of lode) from a run at
          # 300 + 300 that failed (r-hat 1.040, ESS 46); at 300 + 300 lode and
          # lode_hardening were 11.8 and 11.2 above their converged elpd_loo. Passes here
          # (r-hat 1.0025, ESS 629), 13.3 below the short run (run_undrained_critical.log)
          "kfs-undrained-critical": UNDRAINED_PASSING,
          # leads undrained-both's whole-test LOO (lode_hardening 45.6 +- 27.0 behind) and
          # failed at 300 + 300 (r-hat 1.022, ESS 166, 11 divergences): the settings that
          # passed lode_hardening on the same tests
          "kfs-undrained-both-lode_saturation": UNDRAINED_PASSING,
          # the energy's exponent freed on hardening: the settings that passed hardening
          "kfs-oedometer-hardening_nD": OEDOMETER_PASSING,
          # failed at 300 + 300 (r-hat 1.040, ESS 51, 3 divergences); at 0.95 (hardening's
          # setting) one of the first 375 draws diverged; passes at 0.99 (77 min alone)
          "kfs-drained-hardening_nD": {"warmup": 300, "samples": 1500, "target_accept": 0.99},
          # the baseline on the set with the issue's targets: r-hat 1.061, ESS 62, 2
          # divergences at 300 + 300 (322 s of sampling); no hypoplastic run had passed
          "kfs-drained-hypoplastic": {"warmup": 600, "samples": 1500, "target_accept": 0.95},
          # leads the compression-only undrained set's whole-test LOO (70 +- 110 ahead of
          # lode) from a run that failed at 300 + 300 (r-hat 1.022, ESS 192, 4 divergent;
          # 216 s of sampling): the settings that passed the set's GSH variants
          "kfs-undrained-hypoplastic": UNDRAINED_PASSING,
          # the other baselines at their sets' passing settings (at 300 + 300: joint-both
          # ESS 124, joint r-hat 1.036, oedometer 73 divergent; 80-280 s of sampling each).
          # drained hypoplastic passed at 600 + 1500, 0.95 in 6 min
          "kfs-joint-both-hypoplastic": JOINT_PASSING,
          "kfs-joint-hypoplastic": JOINT_PASSING,
          # with e_d0 sampled below every test's densest state (not logit(e_d0/e_c0),
          # which gave 621 divergent transitions), 1 divergent at 0.99 (r-hat 1.0011,
          # ESS 2466) that no replay repeated: a smaller step
          "kfs-oedometer-hypoplastic": {**OEDOMETER_PASSING, "target_accept": 0.995},
          # failed at 300 + 300 (r-hat 1.025, ESS 134; 277 s of sampling): the
          # settings that passed the set's GSH variants
          "kfs-undrained-both-hypoplastic": UNDRAINED_PASSING,
          # both mechanisms: the settings that passed the oedometer and undrained-both sets
          "kfs-oedometer-lode_saturation_nD": OEDOMETER_PASSING,
          # passes at these settings (83 min alone on 2 cores; 12 divergent transitions in
          # the warmup, none in the draws)
          "kfs-undrained-both-lode_saturation_nD": UNDRAINED_PASSING,
          # smooth near its MAP once the oedometer unloading is integrated in steps of
          # 2e-4 (reports/kfs/laplace_scan_joint_hardening_nD_step2e-4.log): the settings
          # that passed the drained and undrained-both sets, with a longer warmup. Stopped
          # at 375 of 500 warmup iterations (1837 s): one chain in each of two modes, step
          # sizes 0.124 and 0.0083 (reports/kfs/modes_joint_hardening_nD.log); it cannot
          # pass r-hat as it stands. With every yield rejected (YIELD) the second mode is
          # excluded; a shorter run, to finish within a working session on 2 cores: one
          # mode (r-hat 1.008), ESS 290 and 28 divergences at the rejection's wall (59 min);
          # rerun on another machine, r-hat 1.0098, ESS 192, 58 divergences, located where
          # TMD2 or TMD7 yields just before its last point
          # (reports/kfs/run_joint_hardening_nD_reject.log, 39 min); with the late hold
          # instead (YIELD), worse (run_joint_hardening_nD_late_hold.log, 43 min)
          "kfs-joint-hardening_nD": {"warmup": 400, "samples": 800, "target_accept": 0.99},
          # hardening_nD with its critical state inside the convex region, which removes
          # the yielding region of the draws above (models/variants/hardening_nd_stable.py):
          # the same settings with more draws (ESS 192 in 2 x 800 there), every yield held;
          # passes (r-hat 1.0037, ESS 411, no divergences; 83 min alone on 2 cores)
          "kfs-joint-hardening_nD_stable": JOINT_PASSING,
          # the same with lode_saturation's Lode factor and bounded dilatancy, so that the
          # joint set is asked for extension (held out, 88 % above): the settings that
          # passed hardening_nD_stable on the same tests. With lambda sampled as log lambda,
          # step sizes 0.015/0.024 and 199 leapfrog steps at 300 of 400 warmup (stopped);
          # as log(lambda (1-kappa)) with lambda1 still relative to lambda, 0.013/0.020 and
          # 185 at the end of warmup, about 2.8 h for the draws on 2 cores (reports/kfs/
          # run_joint_lode_saturation_nD_stable_lambda1_ratio.log); with lambda1 relative to
          # lambda (1-kappa) too, 0.098/0.083 and 75 at 300 of 400 warmup (909 s)
          "kfs-joint-lode_saturation_nD_stable": JOINT_PASSING,
          # the joint set's settings, for the same variants with extension fitted too
          "kfs-joint-both-hardening_nD_stable": JOINT_PASSING,
          "kfs-joint-both-lode_saturation_nD_stable": JOINT_PASSING}
# jobs whose curves that yield are not always held as ideally plastic. In the joint
# hardening_nD posterior the hold made a second mode, the three loosest drained tests held at
# the yield edge from their points 21-25 of 30 on (reports/kfs/modes_joint_hardening_nD.log);
# rejecting every yield excluded it, but put the divergences where TMD2 or TMD7 yields
# just before its last point (run_joint_hardening_nD_reject.log; a Laplace scan had put 1 of
# 40 draws at that wall, laplace_scan_joint_hardening_nD_reject.log). Tried and worse: the
# late hold, yield_edge "plastic" with yield_hold_from 0.8 (the second mode's yields are at
# 70-83 % of the tests): r-hat 1.012, ESS 92, 89 divergences, all at the new wall, TMD2
# yielding at 73 % (reports/kfs/late_hold_joint_hardening_nD/)
YIELD = {"kfs-joint-hardening_nD": {"yield_edge": "reject"}}
# not longer: kfs-undrained-lode_hardening (leads the compression-only set's LOO, failed at
# 300 + 300) at 600 + 1500 and 0.99 had not finished 150 warmup iterations in 18 min on 2
# cores (beside another job for 7 of them); stopped
# not run to the end: kfs-joint-hardening_nD at 300 + 300 and 0.8 had step sizes of 0.002
# and trees of the maximal depth (255 leapfrog steps) at 150 of 300 warmup iterations
# (1254 s); stopped. scripts/kfs_laplace_scan.py found why: the potential jumped by 10.2
# within 0.01-0.3 Laplace widths of the MAP along 12 of 13 directions, where OE7's RK4 step
# check failed (STIFF) in its stiff first unloading interval or not; one step per interval
# was too long there (models/integrate.py, MAX_STRAIN_STEP_OEDOMETRIC)
# not longer: kfs-joint-hardening at 300 + 900 and target_accept 0.95 ran 165 leapfrog steps
# per transition in its warmup (1357 s for the first 225 iterations, beside an SBC run):
# about 2 h for the job on 2 cores; it runs at the default settings
POINTS = 31

UNDRAINED_COMPRESSION = tuple(f"TMU{i}" for i in range(1, 7))
UNDRAINED_EXTENSION = tuple(f"TMU{i}" for i in range(7, 13))
OEDOMETER_ALL = tuple(f"OE{i}" for i in range(1, 13))
OEDOMETER_FIT = ("OE1", "OE3", "OE5", "OE7", "OE9", "OE11")
# compression and extension at 100, 300 kPa and loose / dense, one of each pair fitted
UNDRAINED_BOTH_FIT = ("TMU1", "TMU3", "TMU5", "TMU8", "TMU10", "TMU12")
JOINT_FIT = ("TMD2", "TMD7", "TMD12", "TMD17", "TMD22", *UNDRAINED_COMPRESSION, "OE3", "OE7",
             "OE11")
# the joint set fits no extension test, so a Lode factor's kappa is left to its prior there
# (reports/kfs, "the Lode factor on the joint set"); this one adds undrained-both's three
JOINT_BOTH_FIT = (*JOINT_FIT, "TMU8", "TMU10", "TMU12")

# name -> (description, fitted tests, held-out tests)
SETS = {
    "drained": ("drained triaxial compression, fitted at ~100 and ~300 kPa, 5 densities",
                DRAINED_FIT, tuple(t for t in DRAINED_ALL if t not in DRAINED_FIT)),
    "undrained": ("undrained triaxial compression TMU1-6 fitted, extension TMU7-12 held out",
                  UNDRAINED_COMPRESSION, UNDRAINED_EXTENSION),
    "undrained-both": ("undrained triaxial, compression TMU1, 3, 5 and extension TMU8, 10, "
                       "12 fitted, the other six held out",
                       UNDRAINED_BOTH_FIT, tuple(t for t in (*UNDRAINED_COMPRESSION,
                                                             *UNDRAINED_EXTENSION)
                                                 if t not in UNDRAINED_BOTH_FIT)),
    "oedometer": ("oedometer tests with an unload-reload loop, every other density fitted",
                  OEDOMETER_FIT, tuple(t for t in OEDOMETER_ALL if t not in OEDOMETER_FIT)),
    "joint": ("drained (~100 kPa, 5 densities) + undrained compression + 3 oedometer tests",
              JOINT_FIT, tuple(t for t in (*DRAINED_ALL, *UNDRAINED_EXTENSION, *OEDOMETER_ALL)
                               if t not in JOINT_FIT)),
    "joint-both": ("the joint set with the undrained extension tests TMU8, 10, 12 fitted too",
                   JOINT_BOTH_FIT, tuple(t for t in (*DRAINED_ALL, *UNDRAINED_EXTENSION,
                                                     *OEDOMETER_ALL)
                                         if t not in JOINT_BOTH_FIT)),
}
# sets run for some models only: joint-both asks whether one parameter set carries
# extension too, a question for the variants with a Lode factor (against the joint set's
# passing variant without one) and for the baseline
SET_MODELS = {"joint-both": ("hardening_nD_stable", "lode_saturation_nD_stable",
                             "hypoplastic")}
JOBS = {f"kfs-{s}-{m}": (s, m) for s in SETS for m in SET_MODELS.get(s, FREE)}
# sets whose triaxial tests' median curves are checked at their peak (the oedometer tests
# of the joint sets are not)
SHEAR_SETS = ("drained", "undrained", "undrained-both", "joint", "joint-both")


def job_toml(name: str) -> str:
    """The job file of a bundled KFS job (paths relative to its folder), written by the
    same writer as `gsh job init`."""
    set_name, model = JOBS[name]
    desc, fit, held = SETS[set_name]
    fixed, loc = index_values(model, RHO_S, E_MIN, E_MAX)
    if model != "hypoplastic":  # its K = B0 (1-alpha)^(5/2) alone is seen (module docstring)
        fixed["alpha"] = 0.78
    table = pd.read_csv(KFS_DIR / "tests.csv").set_index("test")
    tests = [{"name": t, "file": f"../../literature/kfs/{table.loc[t].file}",
              "kind": table.loc[t].kind, "p0_kpa": float(table.loc[t].p0_kpa),
              "e0": float(table.loc[t].e0), "rho_s": RHO_S, "strain": "natural",
              "direction": table.loc[t].direction, "holdout": t in held}
             for t in (*fit, *held)]
    tpl = JobTemplate(name=name, model=model, output=f"runs/{name}", points=POINTS,
                      description=f"{desc}; model {model}", fixed=fixed, prior_loc=loc,
                      sampler={**SAMPLER, **LONGER.get(name, {})},
                      **YIELD.get(name, {}),
                      header="written by pipeline.studies.literature.write_jobs; regenerate, "
                      "do not edit")
    return job_text(tpl, tests)


def write_jobs() -> list[Path]:
    """Write every bundled KFS job file; returns their paths."""
    out = []
    for name in JOBS:
        path = JOBS_DIR / name / "job.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(job_toml(name))
        out.append(path)
    return out


def test_loglik(dt) -> np.ndarray:
    """Each fitted test's summed log-likelihood (every channel, every point), shape
    (chain, draw, test): the unit of whole-test leave-one-out. The sites of test `i` are
    `<channel>_<i>` (`report.build_datatree`)."""
    ll = dt.log_likelihood
    by_test: dict[int, np.ndarray] = {}
    for v in ll.data_vars:
        i = int(str(v).rsplit("_", 1)[1])
        a = np.asarray(ll[v].values)
        by_test[i] = by_test.get(i, 0.0) + a.reshape(a.shape[0], a.shape[1], -1).sum(axis=-1)
    return np.stack([by_test[i] for i in sorted(by_test)], axis=-1)


def loo_table(run_dir: Path):
    """Whole-test PSIS-LOO: each fitted test's summed log-likelihood left out at once
    (`test_loglik`). Points of one curve are not exchangeable (neighbours share the
    model's error), so point-wise LOO over the resampled points is overconfident; a
    high Pareto k of a test means its own fit leans on it, and its `elpd_i` is then
    unreliable (counted in `pareto_k_bad`; the held-out tests' `lpd_heldout` is the
    check that needs no importance sampling). Returns the ELPDData and the DataTree it
    was computed from."""
    import arviz as az

    dt = az.from_netcdf(str(run_dir / "posterior.nc"))
    post = {v: np.asarray(dt.posterior[v].values) for v in dt.posterior.data_vars}
    ll = test_loglik(dt)
    tree = az.from_dict({"posterior": post, "log_likelihood": {"all": ll}})
    try:
        return az.loo(tree, var_name="all", pointwise=True), tree
    except ValueError:  # PSIS cannot fit a tail that is one repeated value
        return _loo_per_test(ll), tree


def _loo_per_test(ll: np.ndarray) -> SimpleNamespace:
    """Whole-test PSIS-LOO one test at a time, for draws where PSIS fails on some test
    (a stuck chain repeats one extreme log-likelihood, so the tail has no spread). Such a
    test gets the plain importance-sampling estimate `-log mean exp(-ll)` and `k = inf`:
    counted as unreliable, not dropped."""
    import arviz as az
    from scipy.special import logsumexp

    elpd, k, p, good = [], [], 0.0, None
    for i in range(ll.shape[-1]):
        col = ll[..., i : i + 1]
        try:
            one = az.loo(az.from_dict({"posterior": {"x": np.zeros(col.shape[:2])},
                                       "log_likelihood": {"all": col}}),
                         var_name="all", pointwise=True)
            elpd.append(float(np.ravel(one.elpd_i)[0]))
            k.append(float(np.ravel(one.pareto_k)[0]))
            p, good = p + float(one.p), float(one.good_k)
        except ValueError:
            flat = -col.ravel()
            elpd.append(float(-(logsumexp(flat) - np.log(flat.size))))
            k.append(np.inf)
    n = ll.shape[0] * ll.shape[1]
    return SimpleNamespace(elpd_i=np.array(elpd), pareto_k=np.array(k), p=p,
                           good_k=good if good is not None else min(1 - 1 / np.log10(n), 0.7),
                           n_data_points=ll.shape[-1])


def _pair_figure(run_dir: Path, names: list[str], path: Path) -> None:
    import arviz as az

    from pipeline.calibration.report import pair_figure
    from pipeline.plots import _save, pyplot

    pyplot()
    _save(pair_figure(az.from_netcdf(str(run_dir / "posterior.nc")), names), path)


def report_job(name: str, run_dir: Path, dest: Path, redraw: bool = True,
               kfold_root: Path | None = None, quick: bool = False) -> dict:
    """Figures, metrics and copies of the run's outputs for one bundled job, and its row of
    the jobs table. `redraw=False` keeps figures and metrics already in `dest` that are
    newer than the run (the predictive pass is the expensive part). With `kfold_root`,
    tests whose Pareto k is high are refitted without them there (`kfold_by_test`)."""
    row = partial(_job_row, kfold_root=kfold_root, quick=quick)
    import shutil

    from pipeline.calibration.job import load_job
    from pipeline.io import atomic_write

    job = load_job(JOBS_DIR / name / "job.toml", output=run_dir)
    dest.mkdir(parents=True, exist_ok=True)
    current = (dest / "metrics.csv").is_file() and (
        (dest / "metrics.csv").stat().st_mtime > (run_dir / "posterior.nc").stat().st_mtime) and (
        "stress_rel_rmse" in (dest / "metrics.csv").read_text().split("\n", 1)[0])
    # (metrics of an earlier layout are recomputed)
    if not redraw and current:
        return row(name, job, run_dir, pd.read_csv(dest / "metrics.csv"), dest)
    if not (run_dir / "metrics.csv").is_file():  # a run of an earlier version: redraw it
        from pipeline.calibration.infer import build_problem
        from pipeline.calibration.report import redraw

        redraw(build_problem(job), run_dir)
    for f in ("report.html", "summary.csv", "params_fitted.json", "diagnostics.json"):
        shutil.copy2(run_dir / f, dest / f)
    import arviz as az

    from pipeline.calibration.infer import build_problem
    from pipeline.calibration.predict import metrics_frame, predictive
    from pipeline.plots import plot_predictions

    prob = build_problem(job)
    post = az.from_netcdf(str(run_dir / "posterior.nc")).posterior
    preds = predictive(prob, post, [*job.tests, *job.holdout])
    fitted = {t.name for t in job.tests}
    plot_predictions(preds, fitted, 0, f"{name}: q against eps_a (oedometer: sigma_a')",
                     dest / "q_curves.png")
    plot_predictions(preds, fitted, 1, f"{name}: eps_v-eps_a (drained), q-p' (undrained), "
                     "e-log sigma_a' (oedometer)", dest / "second_curves.png")
    _pair_figure(run_dir, job.free, dest / "pair.png")
    metrics = metrics_frame(preds, fitted)
    atomic_write(dest / "metrics.csv", lambda t: metrics.to_csv(t, index=False))
    return row(name, job, run_dir, metrics, dest)


def kfold_by_test(job, names: list[str], root: Path, quick: bool = False) -> dict[str, float]:
    """K-fold by test: for each named fitted test, the job refitted with that test held
    out, and the test's log predictive density under the refit (`predict.predictive`'s
    `lpd`). Where PSIS's Pareto k is high this replaces its estimate. A refit that finds
    no posterior (or is stuck) gives NaN, and the PSIS value stands, marked as such."""
    from dataclasses import replace

    import arviz as az

    from pipeline.calibration.infer import build_problem, run_job
    from pipeline.calibration.predict import predictive
    from pipeline.io import UserError

    out = {}
    for name in names:
        test = next(t for t in job.tests if t.name == name)
        sampler = dict(job.sampler)
        if quick:
            sampler.update(warmup=min(job.warmup, 100), samples=min(job.samples, 100))
        fold = replace(job, tests=[t for t in job.tests if t is not test], holdout=[test],
                       output=Path(root) / f"fold-{name}", sampler=sampler)
        done = (fold.output / "posterior.nc").is_file()
        print(f"  {job.name}: K-fold {'fold' if done else 'refit'} without {name}"
              + (" (done before, reused)" if done else ""), flush=True)
        try:
            run_dir = fold.output if done else run_job(fold, progress=False)
        except UserError as exc:
            print(f"  {job.name}: K-fold refit without {name} failed: {exc}", flush=True)
            out[name] = float("nan")
            continue
        post = az.from_netcdf(str(run_dir / "posterior.nc")).posterior
        out[name] = float(predictive(build_problem(fold), post, [test])[0]["lpd"])
    return out


def _job_row(name: str, job, run_dir: Path, metrics: pd.DataFrame,
             dest: Path | None = None, kfold_root: Path | None = None,
             quick: bool = False) -> dict:
    import arviz as az

    loo, _ = loo_table(run_dir)
    k = np.asarray(loo.pareto_k).ravel()
    elpd_i = np.asarray(loo.elpd_i, float).ravel().copy()
    method = np.array(["psis"] * len(k), dtype=object)
    bad = [t.name for t, kk in zip(job.tests, k, strict=True) if kk > loo.good_k]
    if kfold_root is not None and bad:
        names = [t.name for t in job.tests]
        for test, lpd in kfold_by_test(job, bad, kfold_root, quick).items():
            i = names.index(test)
            elpd_i[i], method[i] = (lpd, "kfold") if np.isfinite(lpd) else (
                elpd_i[i], "psis (k-fold refit failed)")
    obs = az.from_netcdf(str(run_dir / "posterior.nc")).observed_data
    n_points = int(sum(np.asarray(obs[v].values).size for v in obs.data_vars))
    if dest is not None:  # kept, so a later model can be compared test by test (merge)
        from pipeline.io import atomic_write

        pw = pd.DataFrame({"test": [t.name for t in job.tests], "elpd_i": elpd_i,
                           "pareto_k": k, "method": method})
        atomic_write(dest / LOO_FILE, lambda t: pw.to_csv(t, index=False))
        stale = dest / "loo_pointwise.csv"  # the point-wise LOO of earlier versions
        stale.unlink(missing_ok=True)
    diag = json.loads((run_dir / "diagnostics.json").read_text())
    from pipeline.calibration.predict import aggregate

    return {"job": name, "model": job.model, "set": JOBS[name][0], "verdict": diag["verdict"],
            "failed": "; ".join(diag["failed"]), "rhat_max": diag["rhat_max"],
            "ess_bulk_min": diag["ess_bulk_min"], "divergences": diag["divergences"],
            # the sum over tests and its standard error sqrt(n var), as ArviZ's
            "elpd_loo": float(elpd_i.sum()),
            "elpd_loo_se": float(np.sqrt(len(elpd_i) * np.var(elpd_i))),
            "p_loo": float(loo.p), "pareto_k_threshold": float(loo.good_k),
            "pareto_k_bad": len(bad), "kfold_tests": int(np.sum(method == "kfold")),
            "loo_unit": "test",
            "points": n_points, "loo_tests": int(k.size), **aggregate(metrics),
            "sampling_s": diag["sampling_seconds"], "draws": diag.get("draws")}


def failed_job(name: str, job, reason: str, dest: Path) -> dict:
    """The row of a job that has no finite posterior, with the evidence: for each fitted
    test, how often and how its solve fails over prior draws (`prior_failures.csv`)."""
    from pipeline.calibration.infer import build_problem, failure_table, latent_keys, prior_draws
    from pipeline.io import atomic_write

    prob = build_problem(job)
    tab = failure_table(prob, prior_draws(prob.spec, latent_keys(prob), 256, job.seed))
    # an earlier run's report in the folder would be read as this job's (by_test,
    # median_checks): the folder holds this run's evidence only
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    atomic_write(dest / "prior_failures.csv", lambda t: tab.to_csv(t, index=False))
    return {"job": name, "model": job.model, "set": JOBS[name][0],
            "verdict": "failed: stuck sampler" if "NUTS is stuck" in reason
            else "failed: no finite posterior", "failed": reason.split(": ", 1)[-1],
            "prior_draws_all_tests_ok": None}


def merge_comparison(old: pd.DataFrame, new: pd.DataFrame, dest: Path,
                     ran: list[tuple[str, str]] | None = None) -> pd.DataFrame:
    """`comparison.csv` rows of this run beside the existing rows of models not run now.

    `ran` names the `(set, model)` of every job run now (default: those in `new`): a job
    rerun now that got no posterior (stuck, no finite start) has no row in `new`, and its
    old row, of a posterior it no longer has, goes too.

    Ranks and `elpd_diff` are recomputed per set from `elpd_loo`; the standard error of a
    difference (`dse`) is the paired one, `sqrt(n var(elpd_i - elpd_j))`, where both jobs'
    `LOO_FILE` are in `dest` (same tests, same order), else left empty. Rows of one set
    are ranked only against rows of the same `loo_unit` (`test`; `point` for tables of
    earlier versions): ELPDs over different units are not comparable.
    """
    ran = list(zip(new.set, new.model, strict=True)) if ran is None and len(new) else ran
    if ran and len(old):
        old = old[~pd.MultiIndex.from_frame(old[["set", "model"]]).isin(ran)]
    both = pd.concat([old, new], ignore_index=True)
    both["loo_unit"] = (both["loo_unit"] if "loo_unit" in both else pd.Series(
        index=both.index, dtype=object)).fillna("point")
    out = []
    order = {s: i for i, s in enumerate(SETS)}
    units = {"test": 0, "point": 1}
    for _, g in sorted(both.groupby(["set", "loo_unit"], sort=False),
                       key=lambda x: (order.get(x[0][0], 99), units.get(x[0][1], 9))):
        set_name = g.set.iloc[0]
        g = g.sort_values("elpd_loo", ascending=False).reset_index(drop=True)
        best = g.iloc[0]
        pw = {}
        for m in g.model:
            f = dest / f"kfs-{set_name}-{m}" / LOO_FILE
            pw[m] = pd.read_csv(f).elpd_i.to_numpy() if f.is_file() else None
        for i, r in g.iterrows():
            a, b = pw.get(best.model), pw.get(r.model)
            dse = (0.0 if i == 0 else float(np.sqrt(len(a) * np.var(a - b))))\
                if a is not None and b is not None and len(a) == len(b) else np.nan
            out.append({**r.to_dict(), "rank": i, "elpd_diff": float(best.elpd_loo - r.elpd_loo),
                        "dse": dse})
    return pd.DataFrame(out)


def by_test(dest: Path) -> pd.DataFrame:
    """Per set and test: each model's stress RMSE relative to the test's peak measured
    stress (from the jobs' `metrics.csv`), side by side, with the best model named."""
    frames = []
    for job, (set_name, model) in JOBS.items():
        f = dest / job / "metrics.csv"
        if f.is_file():
            m = pd.read_csv(f)[["test", "kind", "role", "p0_kpa", "e0", "stress_rel_rmse"]]
            frames.append(m.assign(set=set_name, model=model))
    if not frames:
        return pd.DataFrame()
    long = pd.concat(frames, ignore_index=True)
    wide = long.pivot_table(index=["set", "test", "kind", "role", "p0_kpa", "e0"],
                            columns="model", values="stress_rel_rmse").reset_index()
    models_ = [m for m in MODELS if m in wide.columns]
    wide["best"] = wide[models_].idxmin(axis=1)
    order = {s: i for i, s in enumerate(SETS)}

    def key(c: pd.Series) -> pd.Series:
        if c.name == "set":
            return c.map(order)
        if c.name == "test":  # TMD2 before TMD12
            return c.map(lambda t: (t.rstrip("0123456789"), int(t[len(t.rstrip("0123456789")):])))
        return c

    return wide.sort_values(["set", "role", "test"], key=key).reset_index(drop=True)


def median_checks(dest: Path, names: list[str] | None = None) -> pd.DataFrame:
    """Per job in `dest` (of `names`, default all) and test: the posterior-median curve's
    end volumetric strain against the measured one (drained: is the sign right,
    contraction against dilation?) and its peak `|q|` relative to the measured peak, with
    the axial strain where each peaks (how soon the model's hardening ends)."""
    import jax

    from pipeline.calibration.job import load_job
    from pipeline.calibration.predict import point_curves

    rows = []
    for name, (set_name, model) in JOBS.items():
        f = dest / name / "params_fitted.json"
        if set_name not in SHEAR_SETS or (names and name not in names) or not f.is_file():
            continue
        # one compiled program per test and job: kept, they exhausted the process's memory
        # maps after a calibration ("LLVM compilation error: Cannot allocate memory")
        jax.clear_caches()
        fit = json.loads(f.read_text())
        values = {**fit.get("fixed", {}), **{k: v["median"] for k, v in fit["parameters"].items()}}
        job = load_job(JOBS_DIR / name / "job.toml")
        for t, role, scene, r, res in point_curves(job, values):
            if t.kind not in ("drained_triaxial", "undrained_triaxial"):
                continue
            k = int(res.fail_index)
            row = {"job": name, "set": set_name, "model": model, "test": t.name,
                   "role": role, "direction": t.direction, "complete": k == scene.n}
            if k > 1:
                q = np.abs(np.asarray(res.q[:k])) / 1e3
                row["peak_q_rel_error"] = float(q.max() / np.abs(r.q_kpa).max() - 1)
                row["peak_eps_a_measured"] = float(abs(r.eps_a.iloc[int(np.argmax(
                    np.abs(r.q_kpa.to_numpy())))]))
                row["peak_eps_a_model"] = float(abs(np.asarray(res.eps_a)[int(np.argmax(q))]))
                if t.kind == "drained_triaxial":
                    ev_m, ev_d = float(res.eps_v[k - 1]), float(r.eps_v.iloc[-1])
                    row.update(eps_v_end_measured=ev_d, eps_v_end_model=ev_m,
                               eps_v_end_sign_right=bool(np.sign(ev_m) == np.sign(ev_d)))
            rows.append(row)
    return pd.DataFrame(rows)


def _fmt(x, spec: str = ".3g") -> str:
    """A number for a table cell: '-' for missing, 'inf' spelled out."""
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "-"
    if isinstance(x, float) and np.isinf(x):
        return "inf"
    return format(x, spec)


def short_answer(rows: pd.DataFrame, cmp: pd.DataFrame) -> list[str]:
    """The first lines of the index, read off the tables: how many runs pass, which variant
    LOO prefers on each set (with the difference and its standard error), how close."""
    ok = rows[rows.verdict == "pass"]
    lines = [f"{len(ok)} of {len(rows)} calibrations pass their diagnostics"
             + ("." if len(ok) else ": no result here is a converged posterior; the numbers "
                "below describe where the chains were, not a fit to trust.")]
    for set_name, g in cmp.groupby("set", sort=False) if len(cmp) else []:
        # ranks are within one LOO unit: whole-test LOO where a run of this version has
        # it, point-wise (earlier versions) apart; never compared across
        if "loo_unit" in g and (g.loo_unit == "test").any():
            g = g[g.loo_unit == "test"]
        g = g.sort_values("rank")
        best = g.iloc[0]
        r = rows[(rows.set == set_name) & (rows.model == best.model)].iloc[0]
        if len(g) > 1:
            other = g.iloc[1]
            pref = (f"LOO prefers <b>{best.model}</b> over {other.model} by "
                    f"{_fmt(abs(other.elpd_diff), '.0f')} +- {_fmt(other.dse, '.0f')} (elpd)")
        elif len(cmp[cmp.set == set_name]) > 1:
            pref = (f"<b>{best.model}</b> is the only run with whole-test LOO (the others "
                    "are of earlier versions: not ranked against it)")
        else:
            pref = f"<b>{best.model}</b> is the only run of the set"
        lines.append(
            f"{set_name}: {pref}; its median q "
            f"RMSE is {_fmt(100 * r.stress_rel_rmse_fit_median, '.0f')} % of the peak "
            f"measured q on fitted tests and "
            f"{_fmt(100 * r.stress_rel_rmse_heldout_median, '.0f')} % on held-out ones"
            + (f" ({int(r.tests_failed_heldout)} held-out test(s) fail in every draw)"
               if r.tests_failed_heldout else "") + ".")
    return lines


def compact_table(rows: pd.DataFrame, cmp: pd.DataFrame) -> pd.DataFrame:
    """Model, set, verdict, RMSE fitted / held out, coverage, LOO rank: one line per job."""
    out = []
    for r in rows.itertuples():
        c = cmp[(cmp.set == r.set) & (cmp.model == r.model)] if len(cmp) else cmp
        rank = "-"
        if len(c):
            behind = abs(c.elpd_diff.iloc[0])
            units = (cmp.loo_unit if "loo_unit" in cmp else pd.Series("point", cmp.index)
                     ).fillna("point")
            unit = units[c.index[0]]
            peers = int(((cmp.set == r.set) & (units == unit)).sum())
            rank = f"{int(c['rank'].iloc[0]) + 1} of {peers}" + (
                "" if c["rank"].iloc[0] == 0
                else f" (elpd -{behind:.0f} +- {_fmt(c.dse.iloc[0], '.0f')})") + (
                "" if unit == "test" else ", point-wise LOO (earlier version)")
        if str(r.verdict).startswith("failed"):
            out.append({"set": r.set, "model": r.model, "verdict": r.verdict[8:]})
            continue
        out.append({
            "set": r.set, "model": r.model,
            "verdict": "pass" if r.verdict == "pass" else f"FAIL: {r.failed}",
            "q RMSE / peak q, fitted (median)": _fmt(100 * r.stress_rel_rmse_fit_median, ".0f")
            + " %",
            "held out (median)": _fmt(100 * r.stress_rel_rmse_heldout_median, ".0f") + " %",
            "q RMSE fitted / held out [kPa] (mean)":
                f"{_fmt(r.stress_rmse_fit_kpa, '.0f')} / {_fmt(r.stress_rmse_heldout_kpa, '.0f')}",
            "94 % band coverage fitted / held out":
                f"{_fmt(r.stress_coverage_fit, '.2f')} / {_fmt(r.stress_coverage_heldout, '.2f')}",
            "held-out tests failing": f"{int(r.tests_failed_heldout)} of {int(r.tests_heldout)}",
            "LOO rank in its set": rank})
    return pd.DataFrame(out)


def index_html(rows: pd.DataFrame, cmp: pd.DataFrame) -> str:
    import html

    def table(df: pd.DataFrame, cls: str = "") -> str:
        body = df.to_html(index=False, border=0, na_rep="-", escape=True,
                          float_format=lambda x: _fmt(x, ".4g"))
        return f"<div class='{cls}'>{body}</div>"

    def section(r) -> str:
        head = (f"<h3 id='{r.job}'>{html.escape(r.job)}</h3><p>verdict <b>"
                f"{html.escape(r.verdict)}</b> {html.escape(str(r.failed))}")
        if r.verdict.startswith("failed: "):
            return head + (f"; <a href='{r.job}/prior_failures.csv'>failures over 256 prior "
                           "draws</a></p>")
        return head + (f"; <a href='{r.job}/report.html'>full report</a>, "
                       f"<a href='{r.job}/metrics.csv'>metrics</a>, "
                       f"<a href='{r.job}/params_fitted.json'>params_fitted.json</a></p>"
                       f"<img src='{r.job}/q_curves.png' alt='{r.job}: q curves' width='100%'>"
                       f"<img src='{r.job}/second_curves.png' alt='{r.job}: second view' "
                       "width='100%'>"
                       f"<img src='{r.job}/pair.png' alt='{r.job}: pair plot' width='45%'>")

    answer = "".join(f"<li>{x}</li>" for x in short_answer(rows, cmp))
    parts = "".join(section(r) for r in rows.itertuples())
    return ("<!doctype html><html><head><meta charset='utf-8'><title>KFS calibration</title>"
            "<style>body{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 1em}"
            "td,th{padding:2px 8px;border-bottom:1px solid #ddd;font-size:90%}"
            ".wide{overflow-x:auto}</style></head><body>"
            "<h1>GSH on Karlsruhe fine sand (Wichtmann &amp; Triantafyllidis 2016)</h1>"
            f"<h2>Short answer</h2><ul>{answer}</ul>"
            f"{table(compact_table(rows, cmp))}"
            "<p>RMSE of the posterior-median curve; relative to each test's peak measured "
            "|q| (oedometer: sigma_a'). A test whose solve fails in every draw counts with "
            "RMSE inf and coverage 0. Coverage is the share of points inside the 94 % "
            "predictive band, which includes the fitted noise: wide noise makes it high "
            "without a good fit. What this means and what is missing: "
            "<a href='README.md'>README.md</a>.</p>"
            f"<h2>Jobs</h2>{parts}"
            "<h2>All numbers</h2><p><a href='by_test.csv'>by_test.csv</a>: every model's "
            "stress RMSE / peak per test, side by side. jobs.csv:</p>"
            f"{table(rows, 'wide')}<p>comparison.csv (whole-test LOO per set, differences "
            "to the best with their paired standard error):</p>"
            f"{table(cmp, 'wide') if len(cmp) else '<p>fewer than two variants run</p>'}"
            "</body></html>")


def _kept_rows(path: Path, new: pd.DataFrame, names: list[str]) -> pd.DataFrame:
    """`new` beside the rows of the table at `path` whose jobs were not run now (not in
    `names`), as they were; in `JOBS` order."""
    old = pd.read_csv(path)
    rows = pd.concat([old[~old.job.isin(names)], new], ignore_index=True)
    order = {j: i for i, j in enumerate(JOBS)}
    return rows.sort_values("job", key=lambda s: s.map(order), kind="stable").reset_index(
        drop=True)


def run(out: str | Path | None = None, only: list[str] | None = None, reuse: bool = False,
        quick: bool = False, merge: bool = False, kfold: bool = False) -> int:
    """Run the bundled KFS jobs (or reuse complete runs) and write `reports/kfs/`;
    `merge` keeps the rows of jobs not run now from the existing tables; `kfold` refits
    each job without each test whose Pareto k is high (under `runs/<job>-kfold/`)."""
    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import load_job
    from pipeline.io import UserError, atomic_write

    dest = Path(out) if out else ROOT / "reports" / "kfs"
    names = only or list(JOBS)
    for n in names:
        if n not in JOBS:
            raise UserError(f"unknown KFS job '{n}' (choose from {', '.join(JOBS)})")
    runs, rows = {}, []
    for n in names:
        job = load_job(JOBS_DIR / n / "job.toml", output=ROOT / "runs" / n)
        if quick:
            job.sampler.update(warmup=min(job.warmup, 100), samples=min(job.samples, 100))
        done = (job.output / "diagnostics.json").is_file()
        if not (reuse and done):
            print(f"gsh literature: running {n} ({len(job.tests)} fitted, "
                  f"{len(job.holdout)} held out)", flush=True)
            try:
                run_job(job)
            except UserError as exc:  # no finite posterior: reported, not hidden
                rows.append(failed_job(n, job, str(exc), dest / n))
                print(f"  {n}: FAILED: {exc}", flush=True)
                continue
        runs[n] = Path(job.output)
        rows.append(report_job(n, runs[n], dest / n, redraw=not (reuse and done),
                               kfold_root=ROOT / "runs" / f"{n}-kfold" if kfold else None,
                               quick=quick))
        r = rows[-1]
        print(f"  {n}: verdict {r['verdict']}; elpd_loo {r['elpd_loo']:.1f} +- "
              f"{r['elpd_loo_se']:.1f}; stress RMSE fit {r['stress_rmse_fit_kpa']:.1f} kPa, "
              f"held out {r['stress_rmse_heldout_kpa']:.1f} kPa; held-out stress coverage "
              f"{r['stress_coverage_heldout']:.2f}", flush=True)
    table = pd.DataFrame(rows)
    new_cmp = pd.DataFrame([{"set": r["set"], "model": r["model"], "elpd_loo": r["elpd_loo"],
                             "se": r["elpd_loo_se"], "p_loo": r["p_loo"],
                             "loo_unit": r["loo_unit"], "pareto_k_bad": r["pareto_k_bad"],
                             "kfold_tests": r["kfold_tests"]}
                            for r in rows if "elpd_loo" in r])
    old_cmp = pd.DataFrame()
    if merge and (dest / "jobs.csv").is_file():
        table = _kept_rows(dest / "jobs.csv", table, list(table.job))
        if (dest / "comparison.csv").is_file():
            old_cmp = pd.read_csv(dest / "comparison.csv")
    cmp = merge_comparison(old_cmp, new_cmp, dest, ran=[JOBS[n] for n in names])
    atomic_write(dest / "jobs.csv", lambda t: table.to_csv(t, index=False))
    atomic_write(dest / "comparison.csv", lambda t: cmp.to_csv(t, index=False))
    atomic_write(dest / "index.html", lambda t: t.write_text(index_html(table, cmp)))
    checks = median_checks(dest, names)
    if merge and (dest / "median_checks.csv").is_file():
        checks = _kept_rows(dest / "median_checks.csv", checks, names)
    atomic_write(dest / "median_checks.csv", lambda t: checks.to_csv(t, index=False,
                                                                     float_format="%.4g"))
    tests = by_test(dest)
    atomic_write(dest / "by_test.csv", lambda t: tests.to_csv(t, index=False,
                                                             float_format="%.4g"))
    print(f"  wrote {dest}/index.html, jobs.csv, comparison.csv and one folder per job")
    return 0
