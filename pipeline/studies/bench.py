"""`gsh bench forward`: speed of the integrator, measured in one run on one machine.

Prints compile time, time per curve after JIT, vmapped throughput, the gradient/forward
time ratio, the cost of reading the energy's exponent `n_D` at 1/2 (`Terms.exponent`) and
the ratio against SciPy's `solve_ivp` (LSODA and Radau) on the same equations, each with
its `q` error against a tight-tolerance solution. The forward pass, the loss and its gradient
are also split into a fixed part (the test cut after its first output interval, where the
call's dispatch, the initial state and the graded first steps are) and what each further
interval adds; the gradient's ratio per interval is what a long curve's ratio tends to.
The ratio to SciPy is at equal error: SciPy's time
interpolated (log-log) between its two tolerances whose errors bracket this curve's (the
more exact of them alone had made SciPy pay for digits this curve does not have). Timings are
medians of repeats in this process, pinned to one CPU core. With `--out` the same figures
go to `forward.csv` (one row per figure, with the machine, the commit and the date), so a
number quoted in the README can be traced to a file.
"""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _median_time(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def machine() -> dict[str, str]:
    """What a timing was measured on: CPU, cores this process may use, versions, commit."""
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    here = Path(__file__).parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=here, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, cwd=here, timeout=10).stdout
        if commit and dirty.strip():
            commit += "+uncommitted"  # the timing is of code that no commit holds
    except (OSError, subprocess.SubprocessError):
        commit = ""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": cpu, "cores": str(cores), "python": platform.python_version(),
            "jax": jax.__version__, "commit": commit or "unknown",
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")}


def write_figures(rows: list[dict], out: str | Path, name: str, **setting) -> Path:
    """The figures a benchmark printed, one row each, with the run's `setting` and
    `machine()` on every row."""
    import pandas as pd

    from pipeline.io import write_csv

    facts = {**setting, **machine()}
    path = Path(out) / name
    write_csv(pd.DataFrame([{**r, "note": r.get("note", ""), **facts} for r in rows]), path)
    return path


def _scipy_curve(method, rtol, p, scene):
    """The same equations (the package's vector field, compiled) integrated by SciPy."""
    import jax
    import jax.numpy as jnp
    from scipy.integrate import solve_ivp

    from models import integrate as I
    from models.rates import static_stress
    from models.scenes import expand

    solver = I.SolverConfig("tsit5")
    rhs = jax.jit(lambda t, y: I._rates(t, y, p, scene, solver)[0])
    D0 = float(I.initial_Delta(p, scene))
    y0 = np.array([-D0 / 3, -D0 / 3, float(scene.rho0), 0.0, 0.0])
    scale = np.array([D0, D0, float(scene.rho0), 0.2, 0.2])
    ts = np.asarray(scene.times)
    rhs(0.0, jnp.asarray(y0)).block_until_ready()

    def f(t, z):
        return np.asarray(rhs(t, jnp.asarray(z * scale))) / scale

    def run():
        return solve_ivp(f, (0.0, float(scene.t_end)), y0 / scale, method=method, t_eval=ts,
                         rtol=rtol, atol=rtol * 1e-3)

    sol = run()
    ys = sol.y.T * scale

    @jax.jit
    def q_of(ys):
        def one(y):
            s = static_stress(expand(y[0:2]), y[2], 0.0, p, scene.terms)
            return s[2] - s[0]

        return jax.vmap(one)(ys)

    return run, np.asarray(q_of(jnp.asarray(ys))), sol.nfev


def at_error(err: float, looser: tuple[float, float], tighter: tuple[float, float]) -> float:
    """The time of a solver at error `err`, interpolated in log-log between two of its
    settings `(error, time)` whose errors bracket `err`: the cost at equal error."""
    (e0, t0), (e1, t1) = looser, tighter
    s = (np.log(err) - np.log(e0)) / (np.log(e1) - np.log(e0))
    return float(np.exp(np.log(t0) + s * (np.log(t1) - np.log(t0))))


def bench_scene(n: int = 200):
    """The benchmark's curve: a drained triaxial test to 20 % axial strain in 200 points;
    with fewer `n`, the same test cut after `n - 1` of its output intervals (its drift
    correction's time, a tenth of a test's duration, kept the whole test's)."""
    import equinox as eqx

    import models

    def test(n: int):
        return models.make_scene("drained_triaxial", 100.0, 0.8, axial_rate=1e-5,
                                 eps_a_max=0.2 * (n - 1) / 199, n=n)

    return eqx.tree_at(lambda s: s.drift_time, test(n), test(200).drift_time)


def curve_times(p, scene, solver, reps: int) -> dict:
    """Compile time (the first call), then medians of `reps` calls after JIT: the forward
    pass, a loss over its `q` and `eps_v`, and the loss's gradient; with the curve (`res`)."""
    import jax
    import jax.numpy as jnp

    import models

    def loss(p):
        r = models.simulate(p, scene, solver)
        return jnp.sum((r.q / 1e5) ** 2) + jnp.sum((100 * r.eps_v) ** 2)

    sim = jax.jit(lambda p: models.simulate(p, scene, solver))
    t0 = time.perf_counter()
    res = sim(p)
    res.q.block_until_ready()
    compile_s = time.perf_counter() - t0
    f_loss, g_loss = jax.jit(loss), jax.jit(jax.grad(loss))
    f_loss(p).block_until_ready()
    jax.block_until_ready(g_loss(p))
    return {"res": res, "compile": compile_s,
            "forward": _median_time(lambda: sim(p).q.block_until_ready(), reps),
            "loss": _median_time(lambda: f_loss(p).block_until_ready(), reps),
            "grad": _median_time(lambda: jax.block_until_ready(g_loss(p)), reps)}


def pin_one_core() -> str:
    """Pin this process to its first allowed core (timings of one thread, not of the
    machine's load); says whether it could."""
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        return "pinned to one core"
    except (AttributeError, OSError):
        return "not pinned (no sched_setaffinity)"


def run_potential(args) -> int:
    """A job's potential (the negative log posterior NUTS samples) at a prior draw: its
    value alone, and value and gradient as the MAP and the sampler evaluate them. The ratio
    is the gradient's cost in the job's own terms, curves and solvers."""
    import jax

    from pipeline.calibration.infer import build_problem, objective, prior_draws
    from pipeline.calibration.job import DEFAULT_JOB, load_job
    from pipeline.io import UserError

    pinned = pin_one_core()
    job = load_job(args.job or DEFAULT_JOB)
    prob = build_problem(job)
    potential, obj = objective(prob)
    # both compiled alike and timed to the result on the device: the ratio is the
    # gradient's, not the Python around a call (the draws are screened with the value
    # program, so no third program is compiled for them)
    value, value_and_grad = jax.jit(potential), jax.jit(jax.value_and_grad(potential))
    draws = prior_draws(prob.spec, obj.keys, 16, args.seed)
    finite = [lat for lat in map(obj.latent, draws)
              if np.isfinite(float(value(lat, *obj.args)))]
    if not finite:
        raise UserError(f"no finite potential at 16 prior draws of job {job.name} (seed "
                        f"{args.seed}): every draw's curves failed; try another --seed")
    latent = finite[0]
    v0 = float(value(latent, *obj.args))
    jax.block_until_ready(value_and_grad(latent, *obj.args))
    t_v = _median_time(lambda: jax.block_until_ready(value(latent, *obj.args)), args.repeats)
    t_g = _median_time(lambda: jax.block_until_ready(value_and_grad(latent, *obj.args)),
                       args.repeats)
    print(f"gsh bench potential: {job.name} ({len(obj.keys)} latent coordinates, "
          f"{len(job.tests)} curves) at a prior draw; {pinned}; median of {args.repeats}")
    print(f"  value               {t_v * 1e3:8.3f} ms   (potential {v0:.6g})")
    print(f"  value and gradient  {t_g * 1e3:8.3f} ms   = {t_g / t_v:.2f}x the value")
    if args.out:
        rows = [{"figure": "value", "value": t_v * 1e3, "unit": "ms", "note": job.name},
                {"figure": "value_and_grad", "value": t_g * 1e3, "unit": "ms",
                 "note": "as the MAP and the sampler evaluate it"},
                {"figure": "grad_over_value", "value": t_g / t_v, "unit": "ratio"},
                {"figure": "potential", "value": v0, "unit": "nats",
                 "note": f"at the first finite of 16 prior draws, seed {args.seed}"}]
        path = write_figures(rows, args.out, "potential.csv", pinned=pinned,
                             repeats=args.repeats)
        print(f"  wrote {path}")
    return 0


def run(args) -> int:
    if args.which == "infer":
        return run_infer(args)
    if args.which == "potential":
        return run_potential(args)
    if args.which == "stability":
        from pipeline.studies import stability

        print("gsh bench stability" + (" (small cases)" if args.quick else ""))
        return stability.run(args.out, small=args.quick)
    if args.which == "accuracy":
        from pipeline.studies import accuracy

        print("gsh bench accuracy" + (" (quick: two scenes, few settings)" if args.quick else ""))
        return accuracy.run(args.out, quick=args.quick)
    if args.which == "sbc":
        from pipeline.studies import sbc

        return sbc.run(args)
    if args.which == "peers":
        from pipeline.studies import peers

        print("gsh bench peers: this tool (NUTS) and GrainLearning on one synthetic problem"
              + (" (quick: one noise level)" if args.quick else ""))
        return peers.run(args.out, quick=args.quick)
    pinned = pin_one_core()
    import jax
    import jax.numpy as jnp

    import models
    from models.params import stack_params

    reps = args.repeats
    p = models.default_params()
    scene = bench_scene()
    solver = models.default_solver(scene)
    print(f"gsh bench forward: drained triaxial, 200 points to 20 % strain, default terms "
          f"({scene.terms.label()}), solver {solver.name} x{solver.substeps}; {pinned}; "
          f"median of {reps} repeats")

    times = curve_times(p, scene, solver, reps)
    res, compile_s, t_fwd = times["res"], times["compile"], times["forward"]
    t_loss, t_grad = times["loss"], times["grad"]
    # the same test cut after its first interval: what a curve costs that is not per interval
    fixed = curve_times(p, bench_scene(2), solver, reps)
    marginal = {k: (times[k] - fixed[k]) / (scene.n - 2) for k in ("forward", "loss", "grad")}

    ref = models.simulate(p, scene, models.SolverConfig("tsit5", rtol=1e-12, atol=1e-15))
    qmax = float(jnp.max(jnp.abs(ref.q)))
    err = float(jnp.max(jnp.abs(res.q - ref.q))) / qmax

    B = args.batch
    rng = np.random.default_rng(0)
    sets = [p._replace(B0=p.B0 * f1, lambda_=p.lambda_ * f2)
            for f1, f2 in rng.uniform(0.8, 1.25, size=(B, 2))]
    batch = stack_params(sets)
    simb = jax.jit(jax.vmap(lambda p: models.simulate(p, scene, solver)))
    simb(batch).q.block_until_ready()
    t_batch = _median_time(lambda: simb(batch).q.block_until_ready(), max(3, reps // 5))

    rows = [{"figure": "compile", "value": compile_s, "unit": "s"},
            {"figure": "forward", "value": t_fwd * 1e3, "unit": "ms"},
            {"figure": "forward_q_error", "value": err, "unit": "relative"},
            {"figure": "batch_per_curve", "value": t_batch / B * 1e3, "unit": "ms"},
            {"figure": "batch_size", "value": B, "unit": "curves"},
            {"figure": "grad_over_loss", "value": t_grad / t_loss, "unit": "ratio"},
            {"figure": "forward_two_points", "value": fixed["forward"] * 1e3, "unit": "ms",
             "note": "the test cut after its first interval: the part not per interval"},
            {"figure": "forward_per_interval", "value": marginal["forward"] * 1e6,
             "unit": "us", "note": f"(forward - forward_two_points) / {scene.n - 2}"},
            {"figure": "grad_over_loss_two_points", "value": fixed["grad"] / fixed["loss"],
             "unit": "ratio"},
            {"figure": "grad_over_loss_per_interval",
             "value": marginal["grad"] / marginal["loss"], "unit": "ratio",
             "note": "what one more output interval adds to the gradient over what it adds "
                     "to the loss: the ratio a long curve tends to"}]
    print(f"  compile (first call)          {compile_s:8.2f} s")
    print(f"  forward, one curve            {t_fwd * 1e3:8.3f} ms   (target <= 1 ms); "
          f"q error {err:.1e}")
    print(f"  vmapped batch of {B}          {t_batch * 1e3:8.1f} ms   = {B / t_batch:,.0f} "
          f"curves/s, {t_batch / B * 1e3:.3f} ms per curve")
    print(f"  gradient / forward            {t_grad / t_loss:8.2f}      (target <= 2); "
          f"grad {t_grad * 1e3:.3f} ms, loss {t_loss * 1e3:.3f} ms")
    print(f"    of it, with 2 points        {fixed['forward'] * 1e3:8.3f} ms   forward; "
          f"gradient / loss {fixed['grad'] / fixed['loss']:.2f}")
    print(f"    and per output interval     {marginal['forward'] * 1e6:8.3f} us   forward; "
          f"gradient / loss {marginal['grad'] / marginal['loss']:.2f} (a long curve's limit)")

    # what leaving the energy's exponent out saves where n_D stays 1/2 (exact, not a
    # reduction: the curves agree to rounding)
    general = scene.with_terms(replace(scene.terms, exponent=True))
    sim_n = jax.jit(lambda p: models.simulate(p, general, solver))
    res_n = sim_n(p)
    t_n = _median_time(lambda: sim_n(p).q.block_until_ready(), reps)
    d_n = float(jnp.max(jnp.abs(res_n.q - res.q))) / qmax
    print(f"  with the exponent n_D read    {t_n * 1e3:8.3f} ms   = {t_n / t_fwd:.2f}x the "
          f"scene without it (Terms.exponent); q differs by {d_n:.1e}")
    rows += [{"figure": "exponent_over_forward", "value": t_n / t_fwd, "unit": "ratio"},
             {"figure": "exponent_q_difference", "value": d_n, "unit": "relative"}]

    print("  SciPy solve_ivp on the same equations (compiled JAX right-hand side):")
    matched = {}
    for method in ("LSODA", "Radau"):
        # (rtol, run, error, evaluations) of the last tolerance less exact than this curve
        looser = None
        for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
            run_s, q, nfev = _scipy_curve(method, rtol, p, scene)
            e = float(np.max(np.abs(q - np.asarray(ref.q)))) / qmax
            if e > err and rtol != 1e-9:
                looser = (rtol, run_s, e, nfev)
                continue
            t = _median_time(run_s, max(3, reps // 5))
            print(f"    {method:5s} rtol {rtol:.0e}: {t * 1e3:8.1f} ms, q error {e:.1e}, "
                  f"{nfev} evaluations")
            rows += [{"figure": f"scipy_{method}", "value": t * 1e3, "unit": "ms",
                      "note": f"rtol {rtol:.0e}, q error {e:.1e}, {nfev} evaluations"}]
            matched[method] = (t, e, f"rtol {rtol:.0e}")
            if looser is not None and e < err:
                r0, run0, e0, n0 = looser
                t0 = _median_time(run0, max(3, reps // 5))
                print(f"    {method:5s} rtol {r0:.0e}: {t0 * 1e3:8.1f} ms, q error {e0:.1e}, "
                      f"{n0} evaluations")
                rows += [{"figure": f"scipy_{method}_looser", "value": t0 * 1e3, "unit": "ms",
                          "note": f"rtol {r0:.0e}, q error {e0:.1e}, {n0} evaluations"}]
                matched[method] = (at_error(err, (e0, t0), (e, t)), err,
                                   f"rtol {r0:.0e} .. {rtol:.0e}, interpolated")
            break
    method = min(matched, key=lambda m: matched[m][0])
    t_sp, e_sp, how = matched[method]
    print(f"  speed-up vs SciPy at this curve's error ({method} {how}: {t_sp * 1e3:.1f} ms at "
          f"error {e_sp:.1e}): one curve {t_sp / t_fwd:,.0f}x (target >= 100), per curve in "
          f"the batch {t_sp / (t_batch / B):,.0f}x (target >= 300)")
    rows += [{"figure": "scipy_at_this_error", "value": t_sp * 1e3, "unit": "ms",
              "note": f"{method} {how}, error {e_sp:.1e}"},
             {"figure": "speedup_one_curve", "value": t_sp / t_fwd, "unit": "ratio",
              "note": f"against {method} at this curve's error ({how})"},
             {"figure": "speedup_batch", "value": t_sp / (t_batch / B), "unit": "ratio",
              "note": f"against {method} at this curve's error ({how})"}]
    if args.out:
        path = write_figures(rows, args.out, "forward.csv", pinned=pinned, repeats=reps)
        print(f"  wrote {path}")
    return 0


INFER_SWEEP = (  # (label, solver overrides, draws per chain)
    ("rk4 x1", {"name": "rk4", "substeps": 1}, 500),
    ("rk4 default", {}, 100),
    ("rk4 default", {}, 500),
    ("tsit5 1e-4", {"name": "tsit5", "rtol": 1e-4}, 500),
)


def infer_sweep(args) -> int:
    """Posterior error and width against wall time over solver settings and draw counts,
    on a synthetic job with known truth (`truth.json` beside the job)."""
    import json
    import tempfile
    from pathlib import Path

    import arviz as az
    import pandas as pd

    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import DEFAULT_JOB, load_job
    from pipeline.io import atomic_write
    from pipeline.plots import plot_inference_cost

    path = Path(args.job or DEFAULT_JOB)
    truth = json.loads((path.parent / "truth.json").read_text())["parameters"]
    dest = Path(args.out) if args.out else None
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, solver, draws) in enumerate(INFER_SWEEP):
            job = load_job(path, output=Path(tmp) / f"run{i}")
            job.solver = dict(solver)
            job.sampler.update(samples=draws)
            t0 = time.perf_counter()
            out = run_job(job, progress=False)
            wall = time.perf_counter() - t0
            diag = json.loads((out / "diagnostics.json").read_text())
            post = az.from_netcdf(str(out / "posterior.nc")).posterior
            values = {n: post[n].values.ravel() for n in job.free}
            if "B0" in values and "alpha" in values:
                values["K"] = values["B0"] * (1 - values["alpha"]) ** 2.5
                truth["K"] = truth["B0"] * (1 - truth["alpha"]) ** 2.5
            for n, x in values.items():
                lo, hi = az.hdi(x, prob=0.94)
                rows.append({"setting": label, "draws_per_chain": draws, "param": n,
                             "truth": truth[n], "mean": float(x.mean()),
                             "rel_error_mean": abs(float(x.mean()) - truth[n]) / abs(truth[n]),
                             "rel_width_hdi94": float(hi - lo) / abs(truth[n]),
                             "truth_in_hdi94": bool(lo <= truth[n] <= hi),
                             "wall_s": wall, "verdict": diag["verdict"],
                             "ess_bulk_min": diag["ess_bulk_min"]})
            print(f"  {label:12s} {draws:4d} draws/chain: {wall:6.1f} s, verdict "
                  f"{diag['verdict']}; " + ", ".join(
                      f"{r['param']} err {r['rel_error_mean']:.1e} width "
                      f"{r['rel_width_hdi94']:.1e}" for r in rows[-len(values):]), flush=True)
            if dest is not None:  # after every setting: a long sweep that stops keeps its rows
                df = pd.DataFrame(rows)
                dest.mkdir(parents=True, exist_ok=True)
                atomic_write(dest / "inference_cost.csv",
                             lambda t, df=df: df.to_csv(t, index=False))
                plot_inference_cost(df, dest / "inference_cost.png")
    if dest is not None:
        print(f"  wrote inference_cost.csv and inference_cost.png to {dest}/")
    return 0


def run_infer(args) -> int:
    """Wall time, gradient evaluations and ESS per second of the bundled calibration job."""
    import json

    import arviz as az

    from pipeline.calibration.infer import run_job
    from pipeline.calibration.job import DEFAULT_JOB, load_job

    if args.sweep:
        print("gsh bench infer --sweep: posterior error and width against wall time")
        return infer_sweep(args)
    job = load_job(args.job or DEFAULT_JOB, output=args.output)
    if args.quick:
        job.sampler.update(warmup=min(job.warmup, 100), samples=min(job.samples, 100))
    print(f"gsh bench infer: {job.path} ({len(job.free)} free, {len(job.tests)} curves, "
          f"{job.chains} chains x {job.warmup} warmup + {job.samples} draws)")
    from pipeline import cache_dir

    cache = cache_dir()  # cold or warm: how many compiled programs were there to load
    cached = len(list(Path(cache).glob("*-cache"))) if cache and Path(cache).is_dir() else 0
    stored = len(list(Path(cache, "exported").glob("*.jaxexport"))) if cache else 0
    t0 = time.perf_counter()
    out = run_job(job, progress=False)
    wall = time.perf_counter() - t0
    diag = json.loads((out / "diagnostics.json").read_text())
    dt = az.from_netcdf(str(out / "posterior.nc"))
    n_grad = int(dt.sample_stats["n_steps"].values.sum())
    print(f"  wall time            {wall:8.1f} s (MAP and NUTS with their compilation "
          f"{diag['sampling_seconds']:.1f} s; issue 15: <= 60 s with an empty "
          "compilation cache, <= 30 s warm)")
    print(f"  gradient evaluations {n_grad:8d} in the draws (warmup not counted)")
    print(f"  cache at the start   {cached:8d} compiled, {stored} traced programs"
          + ("" if cache else " (cache off)"))
    print(f"  min bulk ESS         {diag['ess_bulk_min']:8.0f}  -> "
          f"{diag['ess_bulk_min'] / wall:.2f} ESS/s over the wall time")
    print(f"  verdict              {diag['verdict']}"
          + (f" ({'; '.join(diag['failed'])})" if diag["failed"] else ""))
    if args.out:
        note = f"{job.name}: {job.chains} x {job.warmup} + {job.samples}"
        rows = [{"figure": "wall", "value": wall, "unit": "s", "note": note},
                {"figure": "sampling", "value": diag["sampling_seconds"], "unit": "s",
                 "note": "MAP and NUTS with their compilation (diagnostics.json sampling_seconds)"},
                {"figure": "gradient_evaluations", "value": n_grad, "unit": "count",
                 "note": "in the draws"},
                {"figure": "ess_bulk_min", "value": diag["ess_bulk_min"], "unit": "count"},
                {"figure": "ess_per_s", "value": diag["ess_bulk_min"] / wall, "unit": "1/s",
                 "note": "over the wall time"},
                {"figure": "pass", "value": float(diag["verdict"] == "pass"), "unit": "bool",
                 "note": "; ".join(diag["failed"])},
                {"figure": "cache_entries_at_start", "value": cached, "unit": "count",
                 "note": "JAX persistent compilation cache (0: a cold run)"
                 if cache else "cache off (GSH_CACHE_DIR empty)"},
                {"figure": "stored_programs_at_start", "value": stored, "unit": "count",
                 "note": "traced programs in the cache's exported/ (0: traced afresh)"}]
        print(f"  wrote {write_figures(rows, args.out, 'infer.csv')}")
    truth_path = job.path.parent / "truth.json"
    if truth_path.is_file():  # synthetic job: is the truth inside the 94 % HDI?
        truth = json.loads(truth_path.read_text())["parameters"]
        fitted = json.loads((out / "params_fitted.json").read_text())
        for n, v in fitted["parameters"].items():
            lo, hi = v["hdi94"]
            inside = "inside" if lo <= truth[n] <= hi else "OUTSIDE"
            flag = "" if v.get("constraint", "data") == "data" else f" ({v['constraint']})"
            print(f"  truth {n:8s} {truth[n]:.4g} {inside} 94% HDI [{lo:.4g}, {hi:.4g}]{flag}")
    return 0
