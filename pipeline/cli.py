"""The `gsh` command line: simulate, infer, job init, synth, batch, export, literature, bench.

User errors (bad file, unknown key, unphysical value, solver failure) print one line,
`gsh: error: ...`, and exit with status 2, writing nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

# nothing here imports JAX (pipeline.io does, through models): `main` first lets XLA see
# every core (`_expose_cores`), which it can only do before JAX starts
from pipeline import compilation_cache


def _solver_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--solver", default=None,
                    help="rk4 | tsit5 | kvaerno5 | kvaerno5-fixed (default: the scene's)")
    ap.add_argument("--rtol", type=float, default=None,
                    help="relative tolerance of adaptive solvers (default 1e-6; atol = rtol/1000)")
    ap.add_argument("--substeps", type=int, default=None,
                    help="steps per output interval of fixed-step solvers "
                         "(default: steps of at most 1e-3 strain)")


def _solver(args, scene):
    import models

    cfg = models.default_solver(scene)
    auto_substeps = models.default_solver(scene.with_terms(replace(scene.terms, Tg="stationary")))
    changes = {}
    if args.solver is not None:
        changes.update(name=args.solver, substeps=auto_substeps.substeps)
    if args.substeps is not None:
        changes.update(substeps=args.substeps)
    try:
        cfg = replace(cfg, **changes)
        if args.rtol is not None:
            cfg = cfg.with_rtol(args.rtol)
        models.integrate.check_solver(scene, cfg)
    except ValueError as exc:
        from pipeline.io import UserError

        raise UserError(f"--solver: {exc}") from None
    return cfg


def cmd_simulate(args) -> int:
    import jax

    import models
    from pipeline.io import UserError, load_params, load_scene, result_frame, write_csv

    params, energy = load_params(args.params, model=args.model)
    scene = load_scene(args.scene, params, model=args.model, energy=energy)
    if args.full:
        scene = scene.with_terms(scene.terms.full())
    solver = _solver(args, scene)
    t0 = time.perf_counter()
    res = jax.jit(models.simulate, static_argnums=2)(params, scene, solver)
    res.q.block_until_ready()
    wall = time.perf_counter() - t0
    status = models.Status(int(res.status))
    k = int(res.fail_index)
    if status != models.Status.OK and not (args.allow_partial and k > 1):
        at = (f" at eps_a = {float(res.fail_eps_a):.4g}, t = {float(res.fail_t):.4g} s"
              if k < scene.n else "")
        raise UserError(f"simulation failed{at} (point {k} of {scene.n}): "
                        f"{status.message}"
                        + ("; --allow-partial writes the valid part" if k > 1 else ""))
    df = result_frame(res, upto=k, granular=not scene.terms.hypoplastic)
    write_csv(df, args.out)
    if args.plot:
        from pipeline.plots import plot_curves

        plot_curves({Path(args.scene).stem: df}, args.plot)
    print(f"{scene.kind} ({scene.terms.label()}, model {scene.terms.model}), solver {solver.name}: "
          f"{status.message}, {k} of {scene.n} points in {wall:.2f} s (incl. compilation)")
    last = df.iloc[-1]
    print(f"  end: eps_a = {last.eps_a:.4g}, q = {last.q_kpa:.4g} kPa, p = {last.p_kpa:.4g} kPa, "
          f"eps_v = {last.eps_v:.4g}, e = {last.e:.4g}; max q = {df.q_kpa.max():.4g} kPa")
    print(f"  wrote {args.out}" + (f" and {args.plot}" if args.plot else ""))
    return 0


def cmd_infer(args) -> int:
    from pipeline.calibration.diagnostics import slowest_text
    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import DEFAULT_JOB, load_job

    path = Path(args.job) if args.job else DEFAULT_JOB
    if args.job is None:
        print(f"gsh infer: no job given, running the bundled default {path}")
    job = load_job(path, output=args.output)
    if args.quick:
        job.sampler.update(warmup=min(job.warmup, 100), samples=min(job.samples, 100))
    t0 = time.perf_counter()
    out = run_job(job, progress=not args.quiet)
    import json

    diag = json.loads((out / "diagnostics.json").read_text())
    fitted = json.loads((out / "params_fitted.json").read_text())
    print(f"[{job.name}] verdict {diag['verdict'].upper()}"
          + (f" ({'; '.join(diag['failed'])})" if diag["failed"] else "")
          + f" in {time.perf_counter() - t0:.0f} s; wrote {out}/")
    if "slowest" in diag:
        print(f"  slowest to mix: {slowest_text(diag['slowest'])}; more draws ([sampler] "
              "samples), or fix what the tests do not constrain (report.html)")
    for warning in diag.get("warnings", []):
        print(f"  warning: {warning}")
    for n, v in {**fitted["parameters"], **fitted.get("derived", {})}.items():
        flag = "" if v.get("constraint", "data") == "data" else f"  ({v['constraint']})"
        what = f"  = {v['definition']}" if "definition" in v else ""
        print(f"  {n:8s} median {v['median']:.4g}  94% HDI [{v['hdi94'][0]:.4g}, "
              f"{v['hdi94'][1]:.4g}] {v['unit']}{flag}{what}")
    return 0


SYNTH_FREE = ("B0", "alpha", "lambda", "lambda1")


def cmd_synth(args) -> int:
    from pipeline.calibration.jobinit import FREE
    from pipeline.data.synth import make_synthetic

    default = FREE[args.model] if args.model == "hypoplastic" else SYNTH_FREE
    free = default if args.free is None else args.free.split(",")
    out = make_synthetic(args.params, args.scene, args.out, args.noise_q_kpa, args.noise_v,
                         args.seed, tuple(free), args.model)
    print(f"wrote {len(args.scene)} synthetic curves, truth.json and job.toml to {out}/")
    return 0


def cmd_batch(args) -> int:
    from pipeline.calibration.batch import run_batch

    _, rows = run_batch(args.batch, scheduler=args.scheduler, workers=args.workers)
    return 1 if any(r["state"] == "failed" for r in rows) else 0


def cmd_export(args) -> int:
    from pipeline.data.export import export

    dest = export(args.run, args.format, args.out)
    print(f"wrote {dest}")
    return 0


def cmd_job_init(args) -> int:
    from pipeline.calibration.jobinit import init_job
    from pipeline.io import UserError

    def pairs(option: str, items: list[str], example: str | None) -> dict[str, str | None]:
        """NAME=VALUE items; with no `example` a bare NAME is allowed (its value None)."""
        out: dict[str, str | None] = {}
        for item in items:
            k, eq, v = item.partition("=")
            if not eq and example is not None:
                raise UserError(f"{option} {item}: write KEY=VALUE, e.g. {example}")
            out[k.strip()] = v.strip() or None
        return out

    out = init_job(args.tests, args.model, args.out, name=args.name, e_min=args.e_min,
                   e_max=args.e_max, force=args.force, fix=pairs("--fix", args.fix, None),
                   sampler=pairs("--sampler", args.sampler, "target_accept=0.95"),
                   prior=pairs("--prior", args.prior, "phi_c=31.5"),
                   solver=pairs("--solver", args.solver, "substeps=6"))
    print(f"wrote {out}; check its priors and fixed values, then run: gsh infer {out}")
    return 0


def cmd_literature(args) -> int:
    from pipeline.studies import literature

    return literature.run(args.out, only=args.only, reuse=args.reuse, quick=args.quick,
                          merge=args.merge, kfold=args.kfold)


def cmd_seed_figures(args) -> int:
    from pipeline.studies import seed

    return seed.run(args.out)


def cmd_bench(args) -> int:
    from pipeline.studies import bench

    return bench.run(args)


def build_parser() -> argparse.ArgumentParser:
    from models.families import MODELS
    ap = argparse.ArgumentParser(prog="gsh", description=(
        "Granular Solid Hydrodynamics element tests and their calibration."))
    sub = ap.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("simulate", help="simulate one element test (scene) to a CSV curve")
    sp.add_argument("--scene", required=True, help="scene JSON (keys: docs/inputs.md)")
    sp.add_argument("--params", required=True, help="parameter JSON, canonical names, SI")
    sp.add_argument("--out", required=True, help="output CSV")
    sp.add_argument("--model", default="seed", choices=list(MODELS),
                    help="a GSH variant or 'hypoplastic' (default seed)")
    sp.add_argument("--full", action="store_true",
                    help="keep every term (dynamic T_g, P_T, viscous stress)")
    sp.add_argument("--plot", default=None, help="also write a PNG of the curves")
    sp.add_argument("--allow-partial", action="store_true",
                    help="on failure, write the valid part of the curve instead of nothing")
    _solver_args(sp)
    sp.set_defaults(func=cmd_simulate)

    ip = sub.add_parser("infer", help="Bayesian calibration of a job file (NUTS)")
    ip.add_argument("job", nargs="?", default=None,
                    help="job TOML (default: the bundled synthetic drained job)")
    ip.add_argument("--output", default=None, help="output folder (default: the job's)")
    ip.add_argument("--quick", action="store_true", help="at most 100 warmup + 100 draws")
    ip.add_argument("--quiet", action="store_true", help="no progress output")
    ip.set_defaults(func=cmd_infer)

    yp = sub.add_parser("synth", help="synthetic curves with noise from a parameter file")
    yp.add_argument("--params", required=True)
    yp.add_argument("--scene", required=True, nargs="+", help="one or more scene JSON files")
    yp.add_argument("--out", required=True, help="output folder")
    yp.add_argument("--noise-q-kpa", type=float, default=3.0)
    yp.add_argument("--noise-v", type=float, default=5e-4)
    yp.add_argument("--seed", type=int, default=0)
    yp.add_argument("--free", default=None,
                    help="comma-separated free parameters of the written job (default "
                    f"{','.join(SYNTH_FREE)}; hypoplastic: all eight)")
    yp.add_argument("--model", default="seed", choices=list(MODELS))
    yp.set_defaults(func=cmd_synth)

    jp = sub.add_parser("job", help="write job files").add_subparsers(dest="job_command",
                                                                     required=True)
    jip = jp.add_parser("init", help="a complete, commented job from a table of tests "
                        "(columns: docs/inputs.md)")
    jip.add_argument("tests", help="CSV table, one row per test: name, file, kind, p0_kpa, e0 "
                     "[, rho_s, axial_rate, strain, direction, holdout]; files relative to it")
    jip.add_argument("--model", required=True, choices=list(MODELS))
    jip.add_argument("--out", required=True, help="the job file to write")
    jip.add_argument("--name", default=None, help="job name (default: from --out)")
    jip.add_argument("--e-min", type=float, default=None,
                     help="the sand's minimum void ratio (sets rho_cp = rho_s/(1+e_min))")
    jip.add_argument("--e-max", type=float, default=None,
                     help="the sand's maximum void ratio (sets rho_lp = rho_s/(1+e_max))")
    jip.add_argument("--fix", action="append", default=[], metavar="NAME[=VALUE]",
                     help="take a free parameter out of the calibration, at VALUE (its unit) or "
                     "at its prior median; repeatable (what a report's 'not constrained by "
                     "the data' suggests)")
    jip.add_argument("--prior", action="append", default=[], metavar="NAME=VALUE",
                     help="move a free parameter's prior centre to VALUE, in its unit "
                     "(docs/inputs.md; phi_c in degrees), e.g. another sand's measured "
                     "phi_c=31.5; repeatable")
    jip.add_argument("--sampler", action="append", default=[], metavar="KEY=VALUE",
                     help="a [sampler] setting, e.g. samples=1500 or target_accept=0.95; "
                     "repeatable")
    jip.add_argument("--solver", action="append", default=[], metavar="KEY=VALUE",
                     help="a [solver] setting, e.g. substeps=6 (smaller RK4 steps where a "
                     "report names a 'stiff' step); repeatable")
    jip.add_argument("--force", action="store_true", help="overwrite an existing job file")
    jip.set_defaults(func=cmd_job_init)

    tp = sub.add_parser("batch", help="run many calibration jobs on Dask (local or cluster)")
    tp.add_argument("batch", help="batch TOML listing job files or inline jobs")
    tp.add_argument("--scheduler", default=None,
                    help="address of a running Dask scheduler (default: a LocalCluster)")
    tp.add_argument("--workers", type=int, default=None,
                    help="LocalCluster workers (default: batch.workers, else the cores)")
    tp.set_defaults(func=cmd_batch)

    xp = sub.add_parser("export", help="fitted parameters / posterior for other programs")
    xp.add_argument("run", help="a run folder of gsh infer (or a batch folder: json, csv)")
    xp.add_argument("--format", required=True, choices=["json", "csv", "hdf5", "netcdf"])
    xp.add_argument("--out", default=None, help="output file (default RUN/export.<ext>)")
    xp.set_defaults(func=cmd_export)

    lp = sub.add_parser("literature", help="calibrate GSH on the Karlsruhe fine sand records "
                        "(bundled jobs data/jobs/kfs-*) and write reports/kfs")
    lp.add_argument("--out", default=None, help="report folder (default reports/kfs)")
    lp.add_argument("--only", nargs="+", default=None, help="run only these bundled jobs")
    lp.add_argument("--reuse", action="store_true",
                    help="reuse complete runs in runs/<job> (and their figures and metrics "
                    "where newer than the run) instead of sampling again")
    lp.add_argument("--quick", action="store_true", help="at most 100 warmup + 100 draws")
    lp.add_argument("--merge", action="store_true",
                    help="keep the other jobs' rows of the existing jobs.csv and "
                    "comparison.csv in --out (e.g. add one model without rerunning the rest)")
    lp.add_argument("--kfold", action="store_true",
                    help="refit each job without each fitted test whose Pareto k is high and "
                    "use that test's held-out log density in the LOO (one calibration per test)")
    lp.set_defaults(func=cmd_literature)

    fp = sub.add_parser("seed-figures", help="the seed's Fig 1 (response envelopes, GSH and "
                        "hypoplasticity) and Fig 2 (stress cycles), with their data")
    fp.add_argument("--out", default="reports/seed", help="folder (default reports/seed)")
    fp.set_defaults(func=cmd_seed_figures)

    bp = sub.add_parser("bench", help="benchmarks (print measured figures)")
    bp.add_argument("which", choices=["forward", "potential", "infer", "stability", "accuracy",
                                      "sbc", "peers"],
                    help="forward: speed of the integrator; potential: a job's potential, "
                    "its value against its value and gradient; infer: the bundled calibration; "
                    "stability: stiff and extreme cases; accuracy: error against run time "
                    "and the cost of reductions; sbc: simulation-based calibration; peers: "
                    "side by side with GrainLearning (own venv, not in CI)")
    bp.add_argument("--repeats", type=int, default=20)
    bp.add_argument("--reps", type=int, default=None,
                    help="sbc: replications (default 50, quick 6)")
    bp.add_argument("--seed", type=int, default=0,
                    help="sbc, potential: seed of the prior draws")
    bp.add_argument("--budget-min", type=float, default=None,
                    help="sbc: start no replication after this many minutes (the same "
                         "command with the same --out resumes)")
    bp.add_argument("--init", choices=["median", "map"], default="median",
                    help="sbc: NUTS starts at the prior medians (plain NumPyro) or at the "
                    "MAP point found as gsh infer finds it")
    bp.add_argument("--draws", type=int, default=None,
                    help="sbc: NUTS draws per replication (default 400, quick 150)")
    bp.add_argument("--thin", type=int, default=None,
                    help="sbc: keep every this many draws for the ranks (default 4, quick 3)")
    bp.add_argument("--exact", action="store_true",
                    help="sbc: each posterior by quadrature on a grid instead of NUTS (the "
                    "likelihood's calibration, no sampler; compare with a NUTS run of the "
                    "same --seed)")
    bp.add_argument("--batch", type=int, default=256)
    bp.add_argument("--job", default=None,
                    help="infer, potential: job file (default: the bundled one)")
    bp.add_argument("--output", default=None, help="infer: output folder")
    bp.add_argument("--quick", action="store_true",
                    help="infer: at most 100 + 100 draws; stability, accuracy, sbc: the small "
                    "(CI) versions")
    bp.add_argument("--sweep", action="store_true",
                    help="infer: posterior error and width against wall time over solver "
                    "settings and draw counts (writes inference_cost.csv to --out)")
    bp.add_argument("--out", default=None,
                    help="forward, potential, infer, stability, accuracy, sbc, peers: folder "
                    "for the CSV tables and figures (forward.csv, infer.csv, ...)")
    bp.set_defaults(func=cmd_bench)
    return ap


def _expose_cores() -> None:
    """Let XLA see each CPU core as a device (before JAX is imported), so that NUTS chains
    run in parallel, one per core, instead of vectorised on one."""
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and "jax" not in sys.modules:
        from pipeline import cpu_cores

        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={cpu_cores()}"


def main(argv: list[str] | None = None) -> int:
    _expose_cores()
    compilation_cache()
    from pipeline.io import UserError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"gsh: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gsh: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
