"""Outputs of a calibration: posterior.nc, summary.csv, params_fitted.json,
diagnostics.json, figures and a self-contained report.html. Compute, then format."""

from __future__ import annotations

import base64
import hashlib
import html
import io
import json
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline import __version__
from pipeline.calibration.diagnostics import (
    limit_state_warning,
    slowest_text,
    step_size_warning,
    verdict,
    write_json,
)
from pipeline.io import atomic_write, shown_path


def preload() -> None:
    """Import ArviZ and pyplot in a background thread: 3-4 s of the bundled job's warm run
    of 35 s went to these imports after the sampling; started before the MAP, which keeps
    one of two cores busy, they are done when the report needs them."""
    import threading

    def load() -> None:
        try:
            import arviz  # noqa: F401

            from pipeline.plots import pyplot

            pyplot()
        except Exception:  # the report imports them again, and says what failed there
            pass

    threading.Thread(target=load, daemon=True).start()


def _flat(x: np.ndarray) -> np.ndarray:
    return x.reshape((-1, *x.shape[2:]))


@lru_cache(maxsize=8)
def _curves_program(spec, idx: tuple[tuple[int, ...], ...]):
    """The fitted tests' curves for a batch of draws, `(latent, base, scenes) -> per
    group (means, valid)`, compiled; one per problem structure, its traced program stored
    for later runs (`TracedOnce`). The data are arguments: one program per shape."""
    import jax

    from models.likelihood import curves
    from pipeline.calibration.programs import TracedOnce

    def per_draw(latent, base, scenes):
        return curves(spec, base, list(zip(scenes, idx, strict=True)), latent)

    return jax.jit(TracedOnce(jax.vmap(per_draw, in_axes=(0, None, None)),
                              name=f"curves {spec!r} {idx!r}"))


def build_datatree(prob, samples: dict, extra: dict, key):
    """ArviZ DataTree with posterior, sample_stats, log_likelihood, observed and predictive,
    and the fitted tests' curves of every draw (by test name: the mean per channel and the
    validity mask, draws flattened chain by chain, as `predict.predictive` takes them).

    `samples` holds the latent coordinates, shape (chain, draw). Curves are recomputed for
    every draw in one compiled, vmapped pass (with the likelihood's solvers); predictive
    draws add the inferred noise.
    """
    import arviz as az
    import jax
    import jax.numpy as jnp

    from models.likelihood import (
        CHANNELS,
        OBSERVED,
        constrain,
        loglik_by_channel,
        model_values,
        noise_names,
        noise_sd,
    )

    spec = prob.spec
    C, D = next(v for k, v in samples.items() if k.startswith("z_")).shape[:2]
    flat = {k: jnp.asarray(_flat(v)) for k, v in samples.items()}
    vals = model_values(flat)

    program = _curves_program(spec, tuple(tuple(i) for _, i in prob.groups))
    sims = program(flat, prob.base, [scene for scene, _ in prob.groups])
    canon = jax.vmap(lambda z: constrain(spec, z, prob.base))(
        {n: flat[f"z_{n}"] for n in spec.free})
    shape = lambda v: np.asarray(v).reshape((C, D, *np.asarray(v).shape[1:]))  # noqa: E731
    posterior = {n: shape(canon[n]) for n in spec.free}
    posterior.update({k: shape(vals[k]) for k in noise_names(prob.groups)})
    posterior.update({k: samples[k] for k in samples if k.startswith("z_")})
    dims, groups_pp, groups_obs, groups_ll = {}, {}, {}, {}
    failed = np.zeros(C * D, int)
    keys = jax.random.split(key, 4 * len(prob.scenes))
    fitted_curves = {}
    for i, t in enumerate(prob.job.tests):
        g, row = prob.locate(i)
        means, valid = sims[g]
        valid = np.asarray(valid)[:, row]
        failed += ~np.all(valid, axis=1)
        mean = {c: np.asarray(means[c])[:, row] for c in OBSERVED[t.kind]}
        fitted_curves[t.name] = (mean, valid)
        lls = loglik_by_channel(spec, t.kind, prob.data[i], mean, vals)
        sd = noise_sd(spec, t.kind, prob.data[i], vals)
        for j, c in enumerate(OBSERVED[t.kind]):
            sig = sd[c][:, None]
            site = f"{c}_{i}"
            dims[site] = [f"point_{i}"]
            groups_ll[site] = shape(np.where(valid, lls[c], -np.inf))
            noise = np.asarray(jax.random.normal(keys[4 * i + j], mean[c].shape)) * sig
            groups_pp[site] = shape(np.where(valid, mean[c] + noise, np.nan))
            groups_obs[site] = np.asarray(prob.data[i][CHANNELS[c].column])
    stats = {"diverging": extra["diverging"], "energy": extra["energy"],
             "n_steps": extra["num_steps"], "failed_solves": shape(failed)}
    if "step_size" in extra:  # ArviZ's name for the sampler's (adapted) step size
        stats["step_size"] = extra["step_size"]
    coords = {f"point_{i}": prob.data[i]["eps_a"] for i in range(len(prob.scenes))}
    dt = az.from_dict({"posterior": posterior, "sample_stats": stats,
                       "log_likelihood": groups_ll, "posterior_predictive": groups_pp,
                       "observed_data": groups_obs}, dims=dims, coords=coords)
    return dt, fitted_curves


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def sampled_as(name: str, coordinate: str) -> str:
    """The sampled quantity of `name` in words, for its `coordinate`
    (`models.likelihood.coordinate`)."""
    ref = coordinate.partition(":")[2]
    return {"log": f"log {name}", "logit": f"logit {name}", "logit1m": "logit(1-alpha)",
            "identity": name, "K": "log K, K = B0 (1-alpha)^(2+n_D)",
            f"ratio:{ref}": f"log({name}/{ref})",
            "densest": f"logit({name}/e_top), e_top = min(e_c0, min over the tests of "
                       "e0 exp((3 p0/h_s)^n))",
            "loosest": f"log({name}/e_bottom - 1), e_bottom = a smooth maximum of e_c0 and "
                       "the tests' e0 exp((3 p0/h_s)^n)",
            "margin": "log m, m = sqrt(xi/n_D)/x_c - 1 (convexity edge over steady shear)",
            "compression": "log(lambda (1-kappa)) (the shear relaxation of compression)",
            "compression_ratio": "log(lambda1/(lambda (1-kappa))) (against compression's "
                                 "shear relaxation)",
            "above:rho0": f"log({name} - max rho0 of the tests)",
            "below:rho0": f"log(min rho0 of the tests - {name})"}[coordinate]


def outside_limit_states(prob, posterior) -> dict[str, dict[str, float]]:
    """Per test (held out too), the share of hypoplastic draws in which it starts outside
    Bauer's `(e_d(p0), e_i(p0))` (hyp): `{"looser_than_e_i": .., "denser_than_e_d": ..}`.
    The `e_d0` and `e_i0` coordinates exclude both (`models.likelihood`); a job whose
    limit void ratios are fixed, or a posterior of an earlier version, can have either.
    `{}` for GSH."""
    from models.families import is_hypoplastic
    from models.hypoplastic import limit_void_ratios

    if not is_hypoplastic(prob.spec.model):
        return {}

    def draws(n: str):
        if n in prob.spec.free:
            return np.asarray(posterior[n].values, float).ravel()
        return np.asarray(getattr(prob.base, n), float)

    hp = prob.base._replace(**{n: draws(n) for n in ("e_i0", "e_d0", "h_s", "n")})
    out = {}
    for t in (*prob.job.tests, *prob.job.holdout):
        e_i, _, e_d = (np.asarray(x) for x in limit_void_ratios(t.p0_kpa * 1e3, hp))
        out[t.name] = {"looser_than_e_i": float(np.mean(t.e0 >= e_i)),
                       "denser_than_e_d": float(np.mean(t.e0 <= e_d))}
    return out


def summarize(prob, dt, sampling_s: float) -> tuple:
    import arviz as az

    from models.families import registry
    from models.likelihood import coordinate, noise_names, noise_unit

    REGISTRY = registry(prob.spec.model)

    names = list(prob.spec.free)
    noise = list(noise_names(prob.groups))
    summ = az.summary(dt, var_names=[*names, *noise], ci_prob=0.94,
                      ci_kind="hdi", round_to="none")
    rhat = float(np.nanmax(summ["r_hat"].to_numpy(float)))
    ess = float(np.nanmin(summ["ess_bulk"].to_numpy(float)))
    div = int(np.sum(dt.sample_stats["diverging"].values))
    n_failed = int(np.sum(dt.sample_stats["failed_solves"].values))
    bfmi = np.atleast_1d(np.asarray(az.bfmi(dt)["energy"].values, float)).tolist()
    diag = verdict(rhat, ess, div, n_failed,
                   by_quantity=(summ["ess_bulk"].to_dict(), summ["r_hat"].to_dict()))
    diag["bfmi_per_chain"] = bfmi
    warnings = [f"low BFMI {min(bfmi):.2f} (< 0.3)"] if min(bfmi) < 0.3 else []
    warnings += [w for w in str(dt.attrs.get("map_warnings", "")).split("\n") if w]
    if "divergences_located" in dt.attrs:
        diag["divergences_located"] = json.loads(dt.attrs["divergences_located"])
        warnings.append(f"where the divergences are: {diag['divergences_located']['line']}")
    if "step_size" in dt.sample_stats:  # absent from runs written before it was kept
        steps = np.asarray(dt.sample_stats["step_size"].values, float).mean(axis=1).tolist()
        diag["step_size_per_chain"] = steps
        warnings += [w for w in [step_size_warning(steps)] if w]
    limits = outside_limit_states(prob, dt.posterior)
    if limits:
        diag["outside_limit_states"] = limits
        warnings += [w for w in [limit_state_warning(limits)] if w]
    if warnings:
        diag["warnings"] = warnings
    diag["sampling_seconds"] = sampling_s
    diag["draws"] = int(dt.posterior.sizes["draw"]) * int(dt.posterior.sizes["chain"])
    fitted = {"parameters": {}, "noise": {}, "fixed": {}, "provenance": {}}
    for n in names:
        x = np.asarray(dt.posterior[n].values).ravel()
        z = np.asarray(dt.posterior[f"z_{n}"].values).ravel()
        lo, hi = summ.loc[n, "hdi94_lb"], summ.loc[n, "hdi94_ub"]
        width_ratio = float(np.std(z) / prob.spec.priors[n].scale)
        c = coordinate(n, prob.spec.free, prob.spec.model)
        fitted["parameters"][n] = {
            "sampled_as": sampled_as(n, c),
            "median": float(np.median(x)), "mean": float(np.mean(x)), "sd": float(np.std(x)),
            "hdi94": [float(lo), float(hi)], "unit": REGISTRY[n].unit,
            "posterior_to_prior_width": width_ratio,
            **constraint(width_ratio, diag),
        }
        if c == "K":
            # the data constrain K, not B0: B0's marginal inherits the prior of 1 - alpha
            fitted["parameters"][n].update(constraint(np.inf, diag))
            fitted["parameters"][n]["note"] = "only K = B0 (1-alpha)^(2+n_D) is identified"
            k = np.exp(z)
            fitted["derived"] = {"K": {
                "definition": "B0 (1-alpha)^(2+n_D)", "median": float(np.median(k)),
                "mean": float(np.mean(k)), "sd": float(np.std(k)),
                "hdi94": [float(v) for v in np.exp(az.hdi(z, prob=0.94))], "unit": "Pa",
                "posterior_to_prior_width": width_ratio, **constraint(width_ratio, diag)}}
    for n in noise:
        x = np.asarray(dt.posterior[n].values).ravel()
        fitted["noise"][n] = {"median": float(np.median(x)), "mean": float(np.mean(x)),
                              "sd": float(np.std(x)),
                              "hdi94": [float(summ.loc[n, "hdi94_lb"]),
                                        float(summ.loc[n, "hdi94_ub"])],
                              "unit": noise_unit(prob.spec, n),
                              "r_hat": float(summ.loc[n, "r_hat"]),
                              "ess_bulk": float(summ.loc[n, "ess_bulk"])}
    fitted["fixed"] = {k: v for k, v in prob.base.to_dict().items() if k not in names}
    job = prob.job
    fitted["provenance"] = {
        "job_file": shown_path(job.path), "job_sha256": _sha(job.path), "model": job.model,
        "package_version": __version__, "seed": job.seed,
        "data": {shown_path(t.file, job.path.parent): _sha(t.file) for t in job.tests},
        "verdict": diag["verdict"],
    }
    return summ, diag, fitted


def constraint(width_ratio: float, diag: dict) -> dict:
    """Whether the data constrain a parameter: its posterior sd in the sampling coordinate
    below half the prior's, said only of a run that passed its diagnostics."""
    if diag["verdict"] != "pass":
        return {"constraint": "not assessed: diagnostics failed", "constrained_by_data": False}
    ok = bool(width_ratio < 0.5)
    return {"constraint": "data" if ok else "prior", "constrained_by_data": ok}


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return base64.b64encode(buf.getvalue()).decode()


def pair_figure(dt, names: list[str]):
    """Pair plot of the posterior draws of `names`: marginals on the diagonal, scatter
    below it."""
    import matplotlib.pyplot as plt

    k = len(names)
    fig, axes = plt.subplots(k, k, figsize=(2.2 * k, 2.2 * k), squeeze=False,
                             constrained_layout=True)
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            ax = axes[i, j]
            xa = np.asarray(dt.posterior[a].values).ravel()
            xb = np.asarray(dt.posterior[b].values).ravel()
            if i == j:
                ax.hist(xa, bins=30)
            elif i > j:
                ax.plot(xb, xa, ".", ms=1, alpha=0.4)
            else:
                ax.axis("off")
            if i == k - 1:
                ax.set_xlabel(b)
            if j == 0:
                ax.set_ylabel(a)
    return fig


def figures(prob, dt) -> dict[str, str]:
    """Trace, pair and posterior predictive figures as base64 PNGs."""
    from models.likelihood import noise_names
    from pipeline.plots import pyplot

    plt = pyplot()
    names = [*prob.spec.free, *noise_names(prob.groups)]
    out = {}
    fig, axes = plt.subplots(len(names), 2, figsize=(10, 1.8 * len(names)), squeeze=False,
                             constrained_layout=True)
    for i, n in enumerate(names):
        x = np.asarray(dt.posterior[n].values)
        for c in range(x.shape[0]):
            axes[i, 0].plot(x[c], lw=0.5)
            axes[i, 1].hist(x[c], bins=30, histtype="step")
        axes[i, 0].set_ylabel(n)
    axes[0, 0].set_title("trace per chain")
    axes[0, 1].set_title("marginal per chain")
    out["trace"] = _png(fig)
    plt.close(fig)
    if len(prob.spec.free) >= 2:
        fig = pair_figure(dt, list(prob.spec.free))
        out["pair"] = _png(fig)
        plt.close(fig)
    return out


def prediction_figures(preds: list[dict], fitted: set[str]) -> dict[str, str]:
    """The field's views of every test (fitted and held out) as base64 PNGs."""
    import tempfile

    from pipeline.plots import plot_predictions

    out = {}
    with tempfile.TemporaryDirectory() as d:
        for which, title in ((0, "q against eps_a (oedometer: sigma_a')"),
                             (1, "eps_v-eps_a (drained), q-p' (undrained), e-log sigma_a' "
                                 "(oedometer)")):
            path = Path(d) / f"{which}.png"
            if plot_predictions(preds, fitted, which, title, path):
                out[f"curves: {title}"] = base64.b64encode(path.read_bytes()).decode()
    return out


def write_outputs(prob, samples, extra, folder: Path, sampling_s: float, key,
                  map_warnings: list[str] = (), divergences: dict | None = None) -> None:
    """The outputs of a finished run: `posterior.nc`, then its summaries and report;
    `map_warnings` (`infer.laplace_check`) and where the divergences are (`divergences`,
    `infer.locate_divergences`) are kept in `posterior.nc`'s attributes, so a redrawn
    report keeps them."""
    dt, curves = build_datatree(prob, samples, extra, key)
    if map_warnings:
        dt.attrs["map_warnings"] = "\n".join(map_warnings)
    if divergences:
        dt.attrs["divergences_located"] = json.dumps(divergences, default=float)
    dt.to_netcdf(str(folder / "posterior.nc"))
    write_summaries(prob, dt, folder, sampling_s, curves)


def redraw(prob, folder: Path) -> None:
    """Rewrite the summaries, metrics and `report.html` of a complete run from its
    `posterior.nc` (after a change of the report code; the draws are kept)."""
    import arviz as az

    dt = az.from_netcdf(str(folder / "posterior.nc"))
    sampling_s = json.loads((folder / "diagnostics.json").read_text())["sampling_seconds"]
    write_summaries(prob, dt, folder, sampling_s)


def write_summaries(prob, dt, folder: Path, sampling_s: float,
                    curves: dict | None = None) -> None:
    """`summary.csv`, `params_fitted.json`, `diagnostics.json`, `metrics.csv` and
    `report.html` of a run's DataTree (`curves`: the fitted tests' curves of every draw,
    from `build_datatree`, else simulated again)."""
    from pipeline.calibration.predict import metrics_frame, predictive

    summ, diag, fitted = summarize(prob, dt, sampling_s)
    table = summ.loc[list(prob.spec.free)]
    atomic_write(folder / "summary.csv", lambda tmp: table.to_csv(tmp, index_label="parameter"))
    write_json(folder / "params_fitted.json", fitted)
    write_json(folder / "diagnostics.json", diag)
    preds = predictive(prob, dt.posterior, [*prob.job.tests, *prob.job.holdout], curves=curves)
    fitted_names = {t.name for t in prob.job.tests}
    metrics = metrics_frame(preds, fitted_names)
    atomic_write(folder / "metrics.csv", lambda tmp: metrics.to_csv(tmp, index=False))
    figs = {**prediction_figures(preds, fitted_names), **figures(prob, dt)}
    atomic_write(folder / "report.html", lambda tmp: tmp.write_text(
        render_html(prob, summ, diag, fitted, figs, metrics)))


def _num(x: float, spec: str = ".4g") -> str:
    if x is None or not np.isfinite(x):
        return "inf" if x is not None and np.isinf(x) else "-"
    return format(x, spec)


def render_html(prob, summ, diag, fitted, figs, metrics) -> str:
    job = prob.job
    ok = diag["verdict"] == "pass"

    def row(name, v, what, rhat, ess, constrained):
        return (f"<tr><td>{html.escape(name)}<br><small>{html.escape(what)}</small></td>"
                f"<td>{_num(v['median'])}</td><td>{_num(v['sd'], '.3g')}</td>"
                f"<td>[{_num(v['hdi94'][0])}, {_num(v['hdi94'][1])}]</td>"
                f"<td>{html.escape(v['unit'])}</td><td>{rhat}</td><td>{ess}</td>"
                f"<td>{html.escape(constrained)}</td></tr>")

    rows = "".join(row(n, v, f"sampled as {v['sampled_as']}", f"{summ.loc[n, 'r_hat']:.3f}",
                       f"{summ.loc[n, 'ess_bulk']:.0f}", v["constraint"])
                   for n, v in fitted["parameters"].items())
    rows += "".join(row(f"{n} (derived)", v, v["definition"], "", "", v["constraint"])
                    for n, v in fitted.get("derived", {}).items())
    rows += "".join(row(n, v, "noise scale of the channel (half-normal prior)",
                        f"{v['r_hat']:.3f}", f"{v['ess_bulk']:.0f}", "noise (not material)")
                    for n, v in fitted["noise"].items())
    spec_of = {t.name: t for t in (*job.tests, *job.holdout)}
    tests = "".join(
        f"<tr><td>{html.escape(m.test)}</td><td>{m.role}</td><td>{m.kind}</td>"
        f"<td>{m.p0_kpa:g}</td><td>{m.e0:g}</td>"
        f"<td><code>{html.escape(shown_path(spec_of[m.test].file, job.path.parent))}</code></td>"
        f"<td>{m.stress_channel}</td><td>{_num(m.stress_rmse_kpa, '.3g')}</td>"
        f"<td>{_num(100 * m.stress_rel_rmse, '.0f')}{' %' * bool(np.isfinite(m.stress_rel_rmse))}"
        "</td>"
        f"<td>{_num(m.stress_coverage, '.2f')}</td><td>{m.failed_share:.0%}</td></tr>"
        for m in metrics.itertuples())
    img = "".join(f"<h3>{html.escape(k)}</h3><img src='data:image/png;base64,{v}' "
                  f"alt='{html.escape(k)}' style='max-width:100%'>" for k, v in figs.items())
    fails = "".join(f"<li>{html.escape(f)}</li>" for f in diag["failed"]) or "<li>none</li>"
    notes = (f"<p>Slowest to mix: {html.escape(slowest_text(diag['slowest']))}.</p>"
             if "slowest" in diag else "")
    notes += "".join(f"<p>Warning: {html.escape(w)}.</p>" for w in diag.get("warnings", []))
    gate = ("" if ok else "<p class='fail'><b>The chains did not pass their diagnostics.</b> "
            "The values below describe where the chains were, not a converged posterior: no "
            "parameter is called constrained, and the numbers are not a calibration to use. "
            "Try more warmup and draws, tighter priors, or fewer free parameters.</p>")
    return f"""<!doctype html><html><head><meta charset="utf-8">
<title>GSH calibration: {html.escape(job.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}}
td,th{{padding:2px 8px;border-bottom:1px solid #ddd}}
.pass{{color:#060}} .fail{{color:#a00}}</style>
</head><body>
<h1>GSH calibration: {html.escape(job.name)}</h1>
<p>Model <b>{html.escape(job.model)}</b>; {len(job.tests)} test(s) fitted,
{len(job.holdout)} held out; {job.chains} chains x {job.samples} draws after {job.warmup}
warmup; noise {html.escape(job.noise)}; each curve resampled to {job.points} points.
Sampling took {diag['sampling_seconds']:.0f} s.</p>
<h2>Verdict: <span class="{'pass' if ok else 'fail'}">{diag['verdict'].upper()}</span></h2>
<p>Pass needs max r-hat &le; 1.01, min bulk ESS &ge; 400 and no divergences, over every
sampled quantity (the noise scales included). Measured: max r-hat {diag['rhat_max']:.3f},
min bulk ESS {diag['ess_bulk_min']:.0f}, {diag['divergences']} divergences, BFMI per chain
{', '.join(f'{b:.2f}' for b in diag['bfmi_per_chain'])}. Failed checks:</p><ul>{fails}</ul>
{notes}
{gate}
<h2>Every sampled quantity (posterior median, sd, 94 % HDI)</h2>
<table><tr><th>quantity</th><th>median</th><th>sd</th><th>94 % HDI</th><th>unit</th>
<th>r-hat</th><th>ESS bulk</th><th>constrained by the data?</th></tr>{rows}</table>
<p>"data" means the posterior sd in the sampling coordinate is below half the prior's;
"prior" that the prior dominates and the value is not a finding of the data. It is said
only of a run that passed. With both B0 and alpha free, element tests see only
K = B0 (1-alpha)^(5/2) (the energy is homogeneous of degree 5/2 in u): K is the finding,
B0 and alpha separately are not.
Fixed parameters: <code>{html.escape(json.dumps(fitted['fixed']))}</code></p>
<h2>Tests: fit and prediction</h2>
<table><tr><th>test</th><th>role</th><th>kind</th><th>p0 [kPa]</th><th>e0</th><th>file</th>
<th>stress</th><th>RMSE [kPa]</th><th>RMSE / peak</th><th>94 % coverage</th>
<th>draws failing</th></tr>{tests}</table>
<p>RMSE of the posterior-median curve against the curve resampled to the job's points;
coverage: the share of points inside the 94 % predictive band (model + fitted noise). A
test that fails in every draw has RMSE inf and coverage 0. In the figures the dark band is
the model's own spread (no noise), the light band the predictive one; signs: compression
positive.</p>
{img}
</body></html>"""
