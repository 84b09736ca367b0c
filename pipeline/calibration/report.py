"""Outputs of a calibration: posterior.nc, summary.csv, params_fitted.json,
diagnostics.json, figures and a self-contained report.html. Compute, then format."""

from __future__ import annotations

import base64
import hashlib
import html
import io
import json
from pathlib import Path

import numpy as np

from pipeline import __version__
from pipeline.calibration.diagnostics import verdict, write_json
from pipeline.io import atomic_write


def _flat(x: np.ndarray) -> np.ndarray:
    return x.reshape((-1, *x.shape[2:]))


def build_datatree(prob, samples: dict, extra: dict, key):
    """ArviZ DataTree with posterior, sample_stats, log_likelihood, observed and predictive.

    `samples` holds the latent coordinates, shape (chain, draw). Curves are recomputed for
    every draw in one compiled, vmapped pass; predictive draws add the inferred noise.
    """
    import arviz as az
    import jax
    import jax.numpy as jnp

    from models.likelihood import (
        CHANNELS,
        OBSERVED,
        constrain,
        curves,
        model_values,
        noise_names,
        pointwise_loglik,
    )

    spec = prob.spec
    C, D = next(v for k, v in samples.items() if k.startswith("z_")).shape[:2]
    flat = {k: jnp.asarray(_flat(v)) for k, v in samples.items()}
    vals = model_values(flat)

    def per_draw(latent):
        return curves(spec, prob.base, prob.groups, latent)

    sims = jax.jit(jax.vmap(per_draw))(flat)
    canon = jax.vmap(lambda z: constrain(spec, z, prob.base))(
        {n: flat[f"z_{n}"] for n in spec.free})
    shape = lambda v: np.asarray(v).reshape((C, D, *np.asarray(v).shape[1:]))  # noqa: E731
    posterior = {n: shape(canon[n]) for n in spec.free}
    posterior.update({k: shape(vals[k]) for k in noise_names(prob.groups)})
    posterior.update({k: samples[k] for k in samples if k.startswith("z_")})
    dims, groups_pp, groups_obs, groups_ll = {}, {}, {}, {}
    failed = np.zeros(C * D, int)
    keys = jax.random.split(key, 4 * len(prob.scenes))
    for i, t in enumerate(prob.job.tests):
        g, row = prob.locate(i)
        means, valid = sims[g]
        valid = np.asarray(valid)[:, row]
        failed += ~np.all(valid, axis=1)
        for j, c in enumerate(OBSERVED[t.kind]):
            ch = CHANNELS[c]
            mean = np.asarray(means[c])[:, row]
            sig = np.asarray(vals[ch.sigma])[:, None]
            site = f"{c}_{i}"
            obs = np.asarray(prob.data[i][ch.column])
            dims[site] = [f"point_{i}"]
            ll = np.asarray(pointwise_loglik(spec, mean, sig, obs))
            groups_ll[site] = shape(np.where(valid, ll, -np.inf))
            noise = np.asarray(jax.random.normal(keys[4 * i + j], mean.shape)) * sig
            groups_pp[site] = shape(np.where(valid, mean + noise, np.nan))
            groups_obs[site] = obs
    stats = {"diverging": extra["diverging"], "energy": extra["energy"],
             "n_steps": extra["num_steps"], "failed_solves": shape(failed)}
    coords = {f"point_{i}": prob.data[i]["eps_a"] for i in range(len(prob.scenes))}
    return az.from_dict({"posterior": posterior, "sample_stats": stats,
                         "log_likelihood": groups_ll, "posterior_predictive": groups_pp,
                         "observed_data": groups_obs}, dims=dims, coords=coords)


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def summarize(prob, dt, sampling_s: float) -> tuple:
    import arviz as az

    from models.likelihood import CHANNELS, noise_names
    from models.params import REGISTRY


    names = list(prob.spec.free)
    noise = list(noise_names(prob.groups))
    summ = az.summary(dt, var_names=[*names, *noise], ci_prob=0.94,
                      ci_kind="hdi", round_to="none")
    rhat = float(np.nanmax(summ["r_hat"].to_numpy(float)))
    ess = float(np.nanmin(summ["ess_bulk"].to_numpy(float)))
    div = int(np.sum(dt.sample_stats["diverging"].values))
    n_failed = int(np.sum(dt.sample_stats["failed_solves"].values))
    bfmi = np.atleast_1d(np.asarray(az.bfmi(dt)["energy"].values, float)).tolist()
    diag = verdict(rhat, ess, div, n_failed)
    diag["bfmi_per_chain"] = bfmi
    if min(bfmi) < 0.3:
        diag["warnings"] = [f"low BFMI {min(bfmi):.2f} (< 0.3)"]
    diag["sampling_seconds"] = sampling_s
    diag["draws"] = int(dt.posterior.sizes["draw"]) * int(dt.posterior.sizes["chain"])
    fitted = {"parameters": {}, "noise": {}, "fixed": {}, "provenance": {}}
    for n in names:
        x = np.asarray(dt.posterior[n].values).ravel()
        z = np.asarray(dt.posterior[f"z_{n}"].values).ravel()
        lo, hi = summ.loc[n, "hdi94_lb"], summ.loc[n, "hdi94_ub"]
        width_ratio = float(np.std(z) / prob.spec.priors[n].scale)
        from models.likelihood import coordinate

        fitted["parameters"][n] = {
            "sampled_as": {"log": f"log {n}", "logit1m": "logit(1-alpha)", "identity": n,
                           "K": "log K, K = B0 (1-alpha)^(5/2)"}.get(
                coordinate(n, prob.spec.free), coordinate(n, prob.spec.free).replace(
                    "ratio:", f"log({n}/") + ")"),
            "median": float(np.median(x)), "mean": float(np.mean(x)), "sd": float(np.std(x)),
            "hdi94": [float(lo), float(hi)], "unit": REGISTRY[n].unit,
            "posterior_to_prior_width": width_ratio,
            "constrained_by_data": bool(width_ratio < 0.5),
        }
        if coordinate(n, prob.spec.free) == "K":
            # the data constrain K, not B0: B0's marginal inherits the prior of 1 - alpha
            fitted["parameters"][n]["constrained_by_data"] = False
            fitted["parameters"][n]["note"] = "only K = B0 (1-alpha)^(5/2) is identified"
            k = np.exp(z)
            fitted["derived"] = {"K": {
                "definition": "B0 (1-alpha)^(5/2)", "median": float(np.median(k)),
                "mean": float(np.mean(k)), "sd": float(np.std(k)),
                "hdi94": [float(v) for v in np.exp(az.hdi(z, prob=0.94))], "unit": "Pa",
                "posterior_to_prior_width": width_ratio,
                "constrained_by_data": bool(width_ratio < 0.5)}}
    units = {ch.sigma: ch.unit for ch in CHANNELS.values()}
    for n in noise:
        x = np.asarray(dt.posterior[n].values).ravel()
        fitted["noise"][n] = {"median": float(np.median(x)), "unit": units[n]}
    fitted["fixed"] = {k: v for k, v in prob.base.to_dict().items() if k not in names}
    job = prob.job
    fitted["provenance"] = {
        "job_file": str(job.path), "job_sha256": _sha(job.path), "model": job.model,
        "package_version": __version__, "seed": job.seed,
        "data": {str(t.file): _sha(t.file) for t in job.tests},
        "verdict": diag["verdict"],
    }
    return summ, diag, fitted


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from models.likelihood import CHANNELS, OBSERVED, noise_names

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
    T = len(prob.scenes)
    labels = {"q": ("q [kPa]", 1.0), "eps_v": ("eps_v [%]", 100.0), "p": ("p' [kPa]", 1.0),
              "sigma_a": ("sigma_a' [kPa]", 1.0)}
    fig, axes = plt.subplots(T, 2, figsize=(10, 3 * T), squeeze=False, constrained_layout=True)
    for i, t in enumerate(prob.job.tests):
        ea = 100 * np.abs(prob.data[i]["eps_a"])
        chans = OBSERVED[t.kind]
        for j in range(2):
            ax = axes[i, j]
            if j >= len(chans):
                ax.axis("off")
                continue
            c = chans[j]
            label, scale = labels[c]
            pp = np.asarray(dt.posterior_predictive[f"{c}_{i}"].values)
            pp = pp.reshape(-1, pp.shape[-1]) * scale
            lo, mid, hi = np.percentile(pp, [3, 50, 97], axis=0)
            ax.fill_between(ea, lo, hi, alpha=0.3, label="94 % predictive")
            ax.plot(ea, mid, label="predictive median")
            raw = prob.curves[i]
            ax.plot(100 * np.abs(raw.eps_a), raw[CHANNELS[c].column] * scale, "k.", ms=2,
                    label="data")
            ax.set(xlabel="eps_a [%]", ylabel=label,
                   title=f"{t.name} ({t.kind}, p0 {t.p0_kpa:g} kPa, e0 {t.e0:g})")
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    out["predictive"] = _png(fig)
    plt.close(fig)
    return out


def write_outputs(prob, samples, extra, folder: Path, sampling_s: float, key) -> None:

    dt = build_datatree(prob, samples, extra, key)
    summ, diag, fitted = summarize(prob, dt, sampling_s)
    dt.to_netcdf(str(folder / "posterior.nc"))
    table = summ.loc[list(prob.spec.free)]
    atomic_write(folder / "summary.csv", lambda tmp: table.to_csv(tmp, index_label="parameter"))
    write_json(folder / "params_fitted.json", fitted)
    write_json(folder / "diagnostics.json", diag)
    figs = figures(prob, dt)
    atomic_write(folder / "report.html", lambda tmp: tmp.write_text(
        render_html(prob, summ, diag, fitted, figs)))


def render_html(prob, summ, diag, fitted, figs) -> str:
    job = prob.job
    ok = diag["verdict"] == "pass"
    rows = "".join(
        f"<tr><td>{html.escape(n)}<br><small>sampled as {html.escape(v['sampled_as'])}"
        f"</small></td><td>{v['median']:.4g}</td><td>{v['sd']:.3g}</td>"
        f"<td>[{v['hdi94'][0]:.4g}, {v['hdi94'][1]:.4g}]</td><td>{html.escape(v['unit'])}</td>"
        f"<td>{summ.loc[n, 'r_hat']:.3f}</td><td>{summ.loc[n, 'ess_bulk']:.0f}</td>"
        f"<td>{'yes' if v['constrained_by_data'] else 'no (prior-dominated)'}</td></tr>"
        for n, v in fitted["parameters"].items())
    rows += "".join(
        f"<tr><td>{html.escape(n)} (derived)<br><small>{html.escape(v['definition'])}</small>"
        f"</td><td>{v['median']:.4g}</td><td>{v['sd']:.3g}</td>"
        f"<td>[{v['hdi94'][0]:.4g}, {v['hdi94'][1]:.4g}]</td><td>{html.escape(v['unit'])}</td>"
        f"<td></td><td></td>"
        f"<td>{'yes' if v['constrained_by_data'] else 'no (prior-dominated)'}</td></tr>"
        for n, v in fitted.get("derived", {}).items())
    tests = "".join(
        f"<li>{html.escape(t.name)}: {t.kind}, p0 = {t.p0_kpa:g} kPa, e0 = {t.e0:g}, "
        f"strain {t.strain}, file <code>{html.escape(str(t.file))}</code></li>" for t in job.tests)
    img = "".join(f"<h2>{k}</h2><img src='data:image/png;base64,{v}' style='max-width:100%'>"
                  for k, v in figs.items())
    fails = "".join(f"<li>{html.escape(f)}</li>" for f in diag["failed"]) or "<li>none</li>"
    return f"""<!doctype html><html><head><meta charset="utf-8">
<title>GSH calibration: {html.escape(job.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}
td,th{{padding:2px 8px;border-bottom:1px solid #ddd}}
.pass{{color:#060}} .fail{{color:#a00}}</style>
</head><body>
<h1>GSH calibration: {html.escape(job.name)}</h1>
<p>Model <b>{html.escape(job.model)}</b>; {len(job.tests)} test(s); {job.chains} chains x
{job.samples} draws after {job.warmup} warmup; noise {html.escape(job.noise)};
each curve resampled to {job.points} points. Sampling took {diag['sampling_seconds']:.0f} s.</p>
<h2>Verdict: <span class="{'pass' if ok else 'fail'}">{diag['verdict'].upper()}</span></h2>
<p>Pass needs max r-hat &le; 1.01, min bulk ESS &ge; 400 and no divergences. Measured: max r-hat
{diag['rhat_max']:.3f}, min bulk ESS {diag['ess_bulk_min']:.0f}, {diag['divergences']}
divergences, BFMI per chain {', '.join(f'{b:.2f}' for b in diag['bfmi_per_chain'])}.
Failed checks:</p><ul>{fails}</ul>
<h2>Fitted parameters (posterior median, sd, 94 % HDI)</h2>
<table><tr><th>parameter</th><th>median</th><th>sd</th><th>94 % HDI</th><th>unit</th>
<th>r-hat</th><th>ESS bulk</th><th>constrained by the data?</th></tr>{rows}</table>
<p>"Constrained" means the posterior sd in the sampling coordinate is below half the
prior's; otherwise the prior dominates and the value is not a finding of the data. With
both B0 and alpha free, element tests see only K = B0 (1-alpha)^(5/2) (the energy is
homogeneous of degree 5/2 in u): K is the finding, B0 and alpha separately are not.
Fixed parameters: <code>{html.escape(json.dumps(fitted['fixed']))}</code></p>
<h2>Tests</h2><ul>{tests}</ul>
{img}
</body></html>"""
