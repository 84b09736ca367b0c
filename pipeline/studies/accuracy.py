"""`gsh bench accuracy`: error against run time, and what leaving out terms costs.

Work-precision: for each scene, kept-terms setting and solver (tolerances `1e-3 .. 1e-10`
for adaptive solvers, step counts for fixed-step ones), the error of the observables
against a reference solution of the **full model** (every term, Kvaerno5 at rtol 1e-11)
and the run time after compilation (median of repeats, this process). A reduced model's
error therefore includes what the reduction leaves out: the table answers "what does
this setting cost, and how far from the full GSH equations is its answer".

The tolerance is a traced argument of the compiled function (one compilation per scene,
terms and solver, not per tolerance); step counts are static (one compilation each).

Errors (at the points valid in both curves):

- `err_q_rel`: `max|q - q_ref| / max|q_ref|` where `q` is observed (strain-controlled
  triaxial and oedometric scenes; NaN where `q` is prescribed or zero);
- `err_p_rel`: the same for `p` (isotropic compression's stress observable);
- `err_epsv_abs`, `err_epsa_abs`: absolute errors of the natural strains;
- `err_norm`: the largest of the scene's observed errors, each divided by its target
  (`TARGET_STRESS_REL` for the stress, `TARGET_STRAIN_ABS` for strains). The Pareto
  front is over (time, `err_norm`).
- `err_norm_self`: the same against a tight solution of the row's own terms: the
  solver's error alone.

Two targets: the solver's own error `err_norm_self <= 1` (1e-4 relative stress, 1e-5
strain) and the model error against the full equations `err_norm <= MODEL_FACTOR` (1e-3
relative stress, 1e-4 strain: ten times below a laboratory's load-cell and volume-change
resolution). The recommended setting of a scene is the cheapest meeting both.

Also written: `reductions.csv` (each reduction's error against the full model and the
time it saves, both at the scene's default solver and at tight tolerance),
`validity.csv` (the same errors against the axial strain rate, for the region of
validity), and `gradient_precision.csv` (error of the reverse-mode gradient against run
time). `quick=True` is the small version used by the tests.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

TARGET_STRESS_REL = 1e-4
TARGET_STRAIN_ABS = 1e-5
MODEL_FACTOR = 10.0  # the model-error target relative to the solver-error target
TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
RK4_SUBSTEPS = (1, 2, 4, 8, 16, 32)
IMPLICIT_FIXED_SUBSTEPS = (1, 2, 4, 8)
REF_RTOL = 1e-11

SCENES = {
    "drained": {"kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "eps_a_max": 0.10,
                "n": 51},
    "undrained": {"kind": "undrained_triaxial", "p0_kpa": 100.0, "e0": 0.8,
                  "eps_a_max": 0.015, "n": 31},
    "isotropic": {"kind": "isotropic_compression", "p0_kpa": 100.0, "e0": 0.8,
                  "eps_a_max": 0.01, "n": 31},
    "oedometric": {"kind": "oedometric", "p0_kpa": 100.0, "e0": 0.8, "eps_a_max": 0.02,
                   "n": 31},
    "cyclic": {"kind": "cyclic_triaxial", "p0_kpa": 100.0, "e0": 0.8, "q_ampl_kpa": 30.0,
               "frequency": 0.1, "cycles": 3.0, "n": 61},
}
# which observables each scene has (the others are prescribed by the control)
OBSERVED = {
    "drained_triaxial": ("q", "eps_v"), "undrained_triaxial": ("q",),
    "isotropic_compression": ("p",), "oedometric": ("q", "p"),
    "cyclic_triaxial": ("eps_a", "eps_v"),
}
RATES = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)


@dataclass(frozen=True)
class Setting:
    """One point of the sweep: kept terms, solver, and its tolerance or step count."""

    terms_name: str  # full | default | reduced | Tg=stationary | a=0 | no-viscous
    terms: object
    solver: str
    rtol: float = 1e-6
    substeps: int = 1


def full_terms(kind: str):
    import models

    return models.DEFAULT_TERMS[kind].full()


def term_settings(kind: str) -> dict:
    """The kept-terms settings swept for a scene: full, the scene default, all reduced."""
    import models

    full = full_terms(kind)
    out = {"full": full}
    default = models.DEFAULT_TERMS[kind]
    reduced = replace(full, Tg="stationary", P_T=False, viscous=False)
    if default != full:
        out["default"] = default
    if reduced not in out.values():
        out["reduced"] = reduced
    return out


def single_reductions(kind: str) -> dict:
    full = full_terms(kind)
    return {"Tg=stationary": replace(full, Tg="stationary"), "a=0": replace(full, P_T=False),
            "no-viscous": replace(full, viscous=False),
            "all three": replace(full, Tg="stationary", P_T=False, viscous=False)}


def _median_time(f, budget_s: float = 0.5, min_repeats: int = 3, max_repeats: int = 15
                 ) -> float:
    times: list[float] = []
    while len(times) < min_repeats or (sum(times) < budget_s and len(times) < max_repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def traced_tolerance(scene, solver: str, substeps: int):
    """`f(p, rtol) -> Result` for one solver, the tolerance a traced argument: compiled once
    for a whole tolerance sweep (the jitted `simulate` takes the solver as static)."""
    import models
    from models.integrate import simulate

    base = models.SolverConfig(solver, substeps=substeps)
    models.integrate.check_solver(scene, base)
    return lambda p, rtol: simulate.__wrapped__(p, scene, base.with_rtol(rtol))


class Runner:
    """Compiled simulations, cached per (scene, terms, solver name, step count); the
    tolerance is an argument so that a tolerance sweep compiles once."""

    def __init__(self, params):
        self.p = params
        self._cache: dict = {}

    def function(self, scene, solver: str, substeps: int):
        import jax

        key = (scene.kind, scene.terms, scene.n, solver, substeps)
        if key not in self._cache:
            # the scene is an argument too: scenes of equal structure share the compilation
            self._cache[key] = jax.jit(
                lambda p, sc, rtol: traced_tolerance(sc, solver, substeps)(p, rtol))
        return self._cache[key]

    def __call__(self, scene, s: Setting, p=None):
        import jax
        import jax.numpy as jnp

        f = self.function(scene, s.solver, s.substeps)
        p = self.p if p is None else p
        rtol = jnp.asarray(s.rtol)
        res = jax.block_until_ready(f(p, scene, rtol))
        t = _median_time(lambda: jax.block_until_ready(f(p, scene, rtol)))
        return res, t


def errors(res, ref, kind: str) -> dict:
    """Errors of `res` against `ref` at the points valid in both (see module docstring)."""
    import models

    out = {"err_q_rel": math.nan, "err_p_rel": math.nan, "err_epsv_abs": math.nan,
           "err_epsa_abs": math.nan, "err_norm": math.nan}
    ok = np.asarray(res.valid) & np.asarray(ref.valid)
    if int(res.status) != models.Status.OK or not ok.any():
        return out
    norms = []
    for name in ("q", "p", "eps_v", "eps_a"):
        a, b = np.asarray(getattr(res, name))[ok], np.asarray(getattr(ref, name))[ok]
        if name in ("q", "p"):
            scale = float(np.max(np.abs(b)))
            e = float(np.max(np.abs(a - b))) / scale if scale > 0 else math.nan
            out[f"err_{name}_rel"] = e
            target = TARGET_STRESS_REL
        else:
            e = float(np.max(np.abs(a - b)))
            out[f"err_{name.replace('_', '')}_abs"] = e
            target = TARGET_STRAIN_ABS
        if name in OBSERVED[kind]:
            norms.append(e / target)
    out["err_norm"] = max(norms)
    return out


def build_scene(name: str, terms, **overrides):
    import models

    sc = {**SCENES[name], **overrides}
    kind = sc.pop("kind")
    return models.make_scene(kind, terms=terms, **sc)


def _settings_for(terms_name: str, terms, quick: bool) -> list[Setting]:
    tols = (1e-3, 1e-6) if quick else TOLERANCES
    out = []
    if terms.dynamic:
        out += [Setting(terms_name, terms, "kvaerno5", r) for r in tols]
        out += [Setting(terms_name, terms, "kvaerno5-fixed", 1e-8, k)
                for k in ((1,) if quick else IMPLICIT_FIXED_SUBSTEPS)]
    else:
        out += [Setting(terms_name, terms, "rk4", substeps=k)
                for k in ((1, 4) if quick else RK4_SUBSTEPS)]
        out += [Setting(terms_name, terms, "tsit5", r) for r in tols]
        if not quick:
            out += [Setting(terms_name, terms, "kvaerno5", r) for r in tols[::2]]
    return out


def _is_default(scene, s: Setting) -> bool:
    import models

    d = models.default_solver(scene)
    if scene.terms != models.DEFAULT_TERMS[scene.kind]:
        return False
    if d.name != s.solver:
        return False
    return d.substeps == s.substeps if d.fixed else math.isclose(d.rtol, s.rtol)


def _step_columns(s: Setting) -> dict:
    """Solver, and its tolerance (adaptive and implicit) or step count (fixed step)."""
    fixed = s.solver in ("rk4", "kvaerno5-fixed")
    return {"solver": s.solver, "rtol": s.rtol if s.solver != "rk4" else math.nan,
            "substeps": s.substeps if fixed else math.nan}


def _row(name, scene, s: Setting, res, t, ref, ref_self) -> dict:
    import models

    return {
        "scene": name, "kind": scene.kind, "model_terms": scene.terms.label(),
        "terms_name": s.terms_name, **_step_columns(s), **errors(res, ref, scene.kind),
        "err_norm_self": errors(res, ref_self, scene.kind)["err_norm"], "time_s": t,
        "status": models.Status(int(res.status)).name.lower(),
        "is_default": _is_default(scene, s),
    }


def _tight(name: str, terms) -> Setting:
    """A tight solution of the given terms (Kvaerno5 if T_g is dynamic, else Tsit5)."""
    return Setting(name, terms, "kvaerno5" if terms.dynamic else "tsit5", REF_RTOL)


def reference(runner: Runner, name: str, **overrides):
    scene = build_scene(name, full_terms(SCENES[name]["kind"]), **overrides)
    res, t = runner(scene, Setting("full", scene.terms, "kvaerno5", REF_RTOL))
    return scene, res, t


def work_precision(runner: Runner, names, quick: bool, log=print) -> list[dict]:
    rows = []
    for name in names:
        kind = SCENES[name]["kind"]
        _, ref, t_ref = reference(runner, name)
        log(f"  {name}: reference (full model, kvaerno5 rtol {REF_RTOL:g}) {t_ref * 1e3:.1f} ms")
        for terms_name, terms in term_settings(kind).items():
            scene = build_scene(name, terms)
            ref_self, _ = runner(scene, _tight(terms_name, terms))
            for s in _settings_for(terms_name, terms, quick):
                res, t = runner(scene, s)
                row = _row(name, scene, s, res, t, ref, ref_self)
                rows.append(row)
                log(f"    {terms_name:8s} {s.solver:14s} "
                    + (f"x{s.substeps:<3d}      " if not math.isnan(row["substeps"])
                       else f"rtol {s.rtol:.0e} ")
                    + f"err_norm {row['err_norm']:9.2e} (solver alone {row['err_norm_self']:9.2e})"
                    f"  {t * 1e3:9.2f} ms  {row['status']}",
                    flush=True)
    return rows


def pareto(df):
    """Rows not dominated in (time, err_norm) within their scene: a boolean Series."""
    import pandas as pd

    mask = pd.Series(False, index=df.index)
    for _, g in df.dropna(subset=["err_norm"]).groupby("scene"):
        best = math.inf
        for i, r in g.sort_values(["time_s", "err_norm"]).iterrows():
            if r.err_norm < best:
                mask[i] = True
                best = r.err_norm
    return mask


def recommend(df):
    """Per scene: the cheapest row meeting both targets, and the default."""
    out = []
    for scene, g in df.groupby("scene", sort=False):
        ok = g[(g.err_norm_self <= 1.0) & (g.err_norm <= MODEL_FACTOR)]
        best = ok.loc[ok.time_s.idxmin()] if len(ok) else None
        d = g[g.is_default]
        dflt = d.iloc[0] if len(d) else None
        out.append({
            "scene": scene,
            "cheapest_meeting_target": None if best is None else _describe(best),
            "its_time_s": math.nan if best is None else best.time_s,
            "its_err_norm": math.nan if best is None else best.err_norm,
            "default": None if dflt is None else _describe(dflt),
            "default_time_s": math.nan if dflt is None else dflt.time_s,
            "default_err_norm": math.nan if dflt is None else dflt.err_norm,
        })
    import pandas as pd

    return pd.DataFrame(out)


def _describe(r) -> str:
    step = f"x{int(r.substeps)}" if not math.isnan(r.substeps) else f"rtol {r.rtol:.0e}"
    return f"{r.model_terms} {r.solver} {step}"


def reductions(runner: Runner, names, quick: bool, log=print) -> list[dict]:
    """Each reduction's error against the full model and the time it saves."""
    import models

    rows = []
    for name in names:
        kind = SCENES[name]["kind"]
        full_scene, ref, _ = reference(runner, name)
        full_default = models.default_solver(full_scene)
        _, t_full = runner(full_scene, Setting("full", full_scene.terms, full_default.name,
                                               full_default.rtol, full_default.substeps))
        for rname, terms in single_reductions(kind).items():
            scene = build_scene(name, terms)
            res, _ = runner(scene, _tight(rname, terms))
            d = models.default_solver(scene)
            res_d, t_d = runner(scene, Setting(rname, terms, d.name, d.rtol, d.substeps))
            e, e_d = errors(res, ref, kind), errors(res_d, ref, kind)
            rows.append({
                "scene": name, "reduction": rname, "model_terms": terms.label(),
                **{f"{k}_tight": v for k, v in e.items()},
                "err_norm_default_solver": e_d["err_norm"], "default_solver": d.name,
                "time_full_default_s": t_full, "time_reduced_default_s": t_d,
                "speedup": t_full / t_d,
                "status": models.Status(int(res.status)).name.lower(),
            })
            log(f"  {name:10s} {rname:14s} err_norm (tight) {e['err_norm']:9.2e}  "
                f"time {t_full * 1e3:8.2f} -> {t_d * 1e3:8.2f} ms ({t_full / t_d:6.1f}x)",
                flush=True)
    return rows


def validity(runner: Runner, quick: bool, log=print) -> list[dict]:
    """Errors of each reduction against the full model over axial strain rates (drained)."""
    rows = []
    for rate in (RATES[:1] + RATES[-1:]) if quick else RATES:
        _, ref, _ = reference(runner, "drained", axial_rate=rate)
        for rname, terms in single_reductions("drained_triaxial").items():
            s = build_scene("drained", terms, axial_rate=rate)
            res, _ = runner(s, _tight(rname, terms))
            e = errors(res, ref, "drained_triaxial")
            rows.append({"scene": "drained", "axial_rate": rate, "b0": float(runner.p.b0),
                         "reduction": rname, **e})
        log(f"  rate {rate:.0e}/s: " + ", ".join(
            f"{r['reduction']} {r['err_norm']:.1e}" for r in rows[-4:]), flush=True)
    return rows


def b0_validity(runner: Runner, names, quick: bool, log=print) -> list[dict]:
    """Stationary T_g against the full model (from rest, `T_g = 0`) as the heat capacity
    scale `b0` shrinks: the reduction misses the start-up transient of `T_g`, whose
    length in strain grows with `b0`."""
    rows = []
    for b0 in (0.1, 0.01) if quick else (0.1, 0.03, 0.01, 0.003, 0.001):
        p = runner.p._replace(b0=np.float64(b0))
        for name in names:
            kind = SCENES[name]["kind"]
            full = build_scene(name, full_terms(kind))
            ref, _ = runner(full, _tight("full", full.terms), p=p)
            terms = replace(full.terms, Tg="stationary")
            res, _ = runner(build_scene(name, terms), _tight("Tg=stationary", terms), p=p)
            rows.append({"scene": name, "b0": b0, "reduction": "Tg=stationary",
                         **errors(res, ref, kind)})
        log(f"  b0 {b0:g}: " + ", ".join(f"{r['scene']} {r['err_norm']:.1e}"
                                          for r in rows[-len(names):]), flush=True)
    return rows


def cap_reduction(runner: Runner, log=print) -> list[dict]:
    """`C = 1` against an illustrative cap at distance `x` (in widths `Delta1`) from the
    most compressed state of the drained scene: the error is set by `1 - C ~ e^(-2x)`."""
    import jax.numpy as jnp

    import models
    from models.params import make_params

    terms = full_terms("drained_triaxial")
    scene = build_scene("drained", terms)
    res0, _ = runner(scene, Setting("full", terms, "kvaerno5", REF_RTOL))
    d_max = float(jnp.max(res0.Delta))
    rows = []
    for x in (1.0, 2.0, 3.0, 5.0, 7.0):
        width = 0.5 * d_max
        values = {**runner.p.to_dict(), "k1": (d_max + x * width) / float(scene.rho0),
                  "k2": 0.0, "k3": 0.0, "Delta1": width}
        p_cap = make_params(values)
        cap_scene = build_scene("drained", replace(terms, cap=True))
        ref, _ = runner(cap_scene, Setting("full", cap_scene.terms, "kvaerno5", REF_RTOL),
                        p=p_cap)
        e = errors(res0, ref, "drained_triaxial")
        rows.append({"scene": "drained", "reduction": "C=1", "cap_distance_widths": x, **e,
                     "status_with_cap": models.Status(int(ref.status)).name.lower(),
                     "valid_points_with_cap": int(np.sum(np.asarray(ref.valid)))})
        log(f"  C=1 with the cap {x:g} widths away: err_norm {e['err_norm']:.2e}", flush=True)
    return rows


def gradient_precision(params, quick: bool, log=print) -> list[dict]:
    """Reverse-mode gradient of a least-squares loss over (log B0, log lambda,
    log lambda1) on the drained scene, against the same terms at tight tolerance."""
    import jax
    import jax.numpy as jnp

    names = ("B0", "lambda_", "lambda1")
    x0 = jnp.zeros(3)
    rows = []
    for terms_name, terms in term_settings("drained_triaxial").items():
        scene = build_scene("drained", terms)

        def make(solver, substeps, scene=scene):
            sim = traced_tolerance(scene, solver, substeps)

            def loss(x, tol):
                p = params._replace(**{n: getattr(params, n) * jnp.exp(x[i])
                                       for i, n in enumerate(names)})
                r = sim(p, tol)
                return jnp.sum((r.q / 1e5) ** 2) + jnp.sum((100 * r.eps_v) ** 2)

            return jax.jit(jax.value_and_grad(loss))

        tight = _tight(terms_name, terms)
        g_ref = np.asarray(make(tight.solver, 1)(x0, jnp.asarray(tight.rtol))[1])
        for s in _settings_for(terms_name, terms, quick):
            if s.solver == "kvaerno5" and not terms.dynamic:
                continue
            f = make(s.solver, s.substeps)
            rtol = jnp.asarray(s.rtol)
            _, g = jax.block_until_ready(f(x0, rtol))
            t = _median_time(lambda f=f, tol=rtol: jax.block_until_ready(f(x0, tol)))
            g = np.asarray(g)
            err = float(np.linalg.norm(g - g_ref) / np.linalg.norm(g_ref))
            rows.append({"scene": "drained", "model_terms": scene.terms.label(),
                         "terms_name": terms_name, **_step_columns(s),
                         "err_grad_rel": err, "time_s": t})
            log(f"    gradient {terms_name:8s} {s.solver:14s} err {err:9.2e}  "
                f"{t * 1e3:9.2f} ms", flush=True)
    return rows


def _md_table(df) -> str:
    def cell(x):
        return f"{x:.3g}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |"
              for row in df.itertuples(index=False)]
    return "\n".join(lines)


def summary_markdown(rec, red) -> str:
    """The generated tables of the report (the conclusions are in its README)."""
    r = rec.assign(its_time_ms=rec.its_time_s * 1e3, default_time_ms=rec.default_time_s * 1e3)
    r = r[["scene", "cheapest_meeting_target", "its_time_ms", "its_err_norm", "default",
           "default_time_ms", "default_err_norm"]]
    d = red.assign(q_rel=red.err_q_rel_tight, p_rel=red.err_p_rel_tight,
                   eps_v=red.err_epsv_abs_tight, eps_a=red.err_epsa_abs_tight,
                   full_ms=red.time_full_default_s * 1e3,
                   reduced_ms=red.time_reduced_default_s * 1e3)
    d = d[["scene", "reduction", "q_rel", "p_rel", "eps_v", "eps_a", "err_norm_tight",
           "full_ms", "reduced_ms", "speedup"]]
    return (f"# Generated by `gsh bench accuracy` (targets: solver error {TARGET_STRESS_REL:g} "
            f"relative stress and {TARGET_STRAIN_ABS:g} strain, `err_norm <= 1`; model error "
            f"{MODEL_FACTOR:g} times those)\n\n## Cheapest setting per scene and the "
            f"default\n\n{_md_table(r)}\n\n## Reductions against the full model (tight "
            f"tolerance; time at each model's default solver)\n\n{_md_table(d)}\n")


def run(out_dir: str | None, quick: bool = False, log=print) -> int:
    """Run the sweeps, print them, write each CSV (and figure) to `out_dir` as soon as its
    section is done, so that a long run that stops keeps what it measured."""
    import pandas as pd

    import models
    from pipeline import plots
    from pipeline.io import atomic_write

    out = Path(out_dir) if out_dir else None
    if out:
        out.mkdir(parents=True, exist_ok=True)

    def save(fname: str, df, plot=None) -> None:
        if out is not None and len(df):
            atomic_write(out / fname, lambda tmp: df.to_csv(tmp, index=False))
            if plot is not None:
                plot(df, out / fname.replace(".csv", ".png"))
            log(f"  wrote {out / fname}", flush=True)

    p = models.default_params()
    runner = Runner(p)
    names = ("drained", "undrained") if quick else tuple(SCENES)
    log("work-precision (error against the full model, time after JIT):")
    wp = pd.DataFrame(work_precision(runner, names, quick, log))
    wp["pareto"] = pareto(wp)
    save("work_precision.csv", wp, partial(plots.plot_work_precision,
                                           model_target=MODEL_FACTOR))
    rec = recommend(wp)
    save("recommended.csv", rec)
    log("reductions (against the full model):")
    save("reductions.csv", pd.DataFrame(reductions(runner, names, quick, log)))
    log("region of validity (drained, against the axial strain rate):")
    save("validity.csv", pd.DataFrame(validity(runner, quick, log)), plots.plot_validity)
    log("stationary T_g against the heat-capacity scale b0:")
    save("validity_b0.csv", pd.DataFrame(b0_validity(runner, ("drained", "undrained"),
                                                     quick, log)))
    if not quick:
        log("C = 1 against an illustrative cap:")
        save("cap_reduction.csv", pd.DataFrame(cap_reduction(runner, log)))
    log("reverse-mode gradient (drained):")
    save("gradient_precision.csv", pd.DataFrame(gradient_precision(p, quick, log)),
         plots.plot_gradient_precision)
    if out is not None:
        red = pd.read_csv(out / "reductions.csv")
        md = summary_markdown(rec, red)
        atomic_write(out / "summary.md", lambda tmp: tmp.write_text(md))
        log(f"  wrote {out / 'summary.md'}")
    log(f"cheapest setting per scene meeting both targets (solver error <= {TARGET_STRESS_REL:g}"
        f" relative stress, {TARGET_STRAIN_ABS:g} strain; model error <= {MODEL_FACTOR:g} x "
        "those):")
    for _, r in rec.iterrows():
        log(f"  {r.scene:10s} {r.cheapest_meeting_target}: {r.its_time_s * 1e3:.2f} ms, "
            f"err_norm {r.its_err_norm:.2f} | default {r.default}: "
            f"{r.default_time_s * 1e3:.2f} ms, err_norm {r.default_err_norm:.2f}")
    return 0
