"""Figures people would rather look at than read: q and eps_v against eps_a."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.io import atomic_write


def plot_curves(curves: dict[str, pd.DataFrame], path: str | Path) -> None:
    """Two panels, `q(eps_a)` and `eps_v(eps_a)`, one line per curve; PNG written atomically."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for label, df in curves.items():
        a1.plot(100 * df.eps_a, df.q_kpa, label=label)
        a2.plot(100 * df.eps_a, 100 * df.eps_v, label=label)
    a1.set(xlabel="axial strain eps_a [%]", ylabel="q [kPa]")
    a2.set(xlabel="axial strain eps_a [%]", ylabel="volumetric strain eps_v [%] (contraction +)")
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    a1.legend(fontsize=8)
    _save(fig, path)


def pyplot():
    """matplotlib's pyplot on the file-only Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def plot_work_precision(df: pd.DataFrame, path: str | Path, model_target: float) -> None:
    """Log-log error against run time, one column per scene, one line per (terms, solver):
    top row the solver's own error (`err_norm_self`, judged against the solver target 1),
    bottom row the error against the full model (`err_norm`, judged against the model
    target 10); each target drawn where it is judged, the Pareto front circled, the
    scene's default starred."""
    plt = pyplot()
    scenes = list(dict.fromkeys(df.scene))
    fig, axes = plt.subplots(2, len(scenes), figsize=(4.2 * len(scenes), 7.5),
                             constrained_layout=True, squeeze=False)
    rows = (("err_norm_self", 1.0, "solver error / 1e-4 stress, 1e-5 strain",
             "solver target"),
            ("err_norm", model_target, "error vs full model / 1e-4 stress, 1e-5 strain",
             f"model target (x{model_target:g})"))
    for k, (col, target, ylabel, tname) in enumerate(rows):
        for ax, sc in zip(axes[k], scenes, strict=True):
            g = df[(df.scene == sc) & (df[col] > 0)]
            for (terms, solver), h in g.groupby(["terms_name", "solver"], sort=False):
                h = h.sort_values("time_s")
                ax.loglog(h.time_s * 1e3, h[col], "-", marker=".", label=f"{terms}, {solver}")
            if col == "err_norm":
                front = g[g.pareto].sort_values("time_s")
                ax.loglog(front.time_s * 1e3, front[col], "o", mfc="none", mec="k", ms=9,
                          label="Pareto front")
            d = g[g.is_default]
            ax.loglog(d.time_s * 1e3, d[col], "*", color="red", ms=14, label="default")
            ax.axhline(target, color="k", ls="--", lw=1, label=f"{tname}: below passes")
            ax.set(title=sc, xlabel="run time after JIT [ms]", ylabel=ylabel)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=6)
    _save(fig, path)


def _loglog_lines(df: pd.DataFrame, by: list[str], x: str, y: str, path: str | Path,
                  title: str, xlabel: str, ylabel: str, xscale: float = 1.0,
                  target: bool = False) -> None:
    """One log-log line per group of `by`, sorted in `x`; a dashed line at 1 if `target`."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4), constrained_layout=True)
    for key, h in df.groupby(by, sort=False):
        h = h.sort_values(x)
        label = ", ".join(key) if isinstance(key, tuple) else str(key)
        ax.loglog(h[x] * xscale, h[y], "-", marker="o", ms=3, label=label)
    if target:
        ax.axhline(1.0, color="grey", ls="--", lw=1, label="target")
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    _save(fig, path)


def plot_gradient_precision(df: pd.DataFrame, path: str | Path) -> None:
    """Relative error of the reverse-mode gradient against its run time."""
    _loglog_lines(df, ["terms_name", "solver"], "time_s", "err_grad_rel", path,
                  "drained: gradient of a least-squares loss", "value+gradient time [ms]",
                  "relative gradient error (same terms, tight reference)", xscale=1e3)


def plot_validity(df: pd.DataFrame, path: str | Path) -> None:
    """Error of each reduction against the full model over the axial strain rate."""
    _loglog_lines(df, ["reduction"], "axial_rate", "err_norm", path,
                  "drained triaxial: reductions vs full model", "axial rate [1/s]",
                  "error / target", target=True)


def plot_inference_cost(df: pd.DataFrame, path: str | Path) -> None:
    """Posterior-mean error and 94 % HDI width (relative to the truth) against wall time."""
    plt = pyplot()
    params = list(dict.fromkeys(df.param))
    fig, axes = plt.subplots(2, len(params), figsize=(3.2 * len(params), 5.5),
                             constrained_layout=True, squeeze=False)
    for j, name in enumerate(params):
        g = df[df.param == name]
        for (setting, draws), h in g.groupby(["setting", "draws_per_chain"], sort=False):
            lbl = f"{setting}, {draws} draws"
            mk = "o" if h.truth_in_hdi94.all() else "x"
            axes[0][j].loglog(h.wall_s, h.rel_error_mean, mk, label=lbl)
            axes[1][j].loglog(h.wall_s, h.rel_width_hdi94, mk, label=lbl)
        axes[0][j].set(title=name, ylabel="|mean - truth| / truth")
        axes[1][j].set(xlabel="wall time [s]", ylabel="94 % HDI width / truth")
        for ax in (axes[0][j], axes[1][j]):
            ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=6, title="x: truth outside HDI", title_fontsize=6)
    _save(fig, path)


def plot_peers(df: pd.DataFrame, path: str | Path) -> None:
    """Per parameter: the 94 % interval and mean of each tool against the noise level, the
    truth as a line; a last panel with wall time (inference and process overhead)."""
    plt = pyplot()
    params = list(dict.fromkeys(df.param))
    tools = list(dict.fromkeys(df.tool))
    levels = sorted(df.noise_q_kpa.unique())
    fig, axes = plt.subplots(1, len(params) + 1, figsize=(4.2 * (len(params) + 1), 3.8),
                             constrained_layout=True)
    for ax, name in zip(axes, params, strict=False):
        g = df[df.param == name]
        for j, tool in enumerate(tools):
            h = g[g.tool == tool].sort_values("noise_q_kpa")
            x = [levels.index(v) + (j - 0.5 * (len(tools) - 1)) * 0.15 for v in h.noise_q_kpa]
            ax.errorbar(x, h["mean"], yerr=[h["mean"] - h.lo94, h.hi94 - h["mean"]], fmt="o",
                        capsize=4, label=tool)
        ax.axhline(g.truth.iloc[0], color="k", ls="--", lw=1, label="truth")
        ax.set(title=name, xlabel="noise on q [kPa]", xticks=range(len(levels)),
               xticklabels=[f"{v:g}" for v in levels])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[-1]
    w = df.groupby(["tool", "noise_q_kpa"], sort=False)[["inference_s", "overhead_s"]].first()
    w = w.reset_index()
    for j, tool in enumerate(tools):
        h = w[w.tool == tool].sort_values("noise_q_kpa")
        x = [levels.index(v) + (j - 0.5 * (len(tools) - 1)) * 0.35 for v in h.noise_q_kpa]
        ax.bar(x, h.inference_s, width=0.33, label=f"{tool}: inference")
        ax.bar(x, h.overhead_s, width=0.33, bottom=h.inference_s, hatch="//", alpha=0.5,
               label=f"{tool}: process overhead")
    ax.set(title="wall time [s]", xlabel="noise on q [kPa]", xticks=range(len(levels)),
           xticklabels=[f"{v:g}" for v in levels])
    ax.legend(fontsize=7)
    _save(fig, path)


# The views of the field, per test kind: (x, y) of each panel, the first against eps_a.
VIEWS: dict[str, tuple[tuple[str, str], ...]] = {
    "drained_triaxial": (("eps_a", "q"), ("eps_a", "eps_v")),
    "undrained_triaxial": (("eps_a", "q"), ("p", "q")),
    "oedometric": (("eps_a", "sigma_a"), ("sigma_a", "e")),
    "isotropic_compression": (("eps_a", "p"),),
}
AXES = {  # label (units, sign convention) and the factor from the stored value
    "eps_a": ("axial strain eps_a [%] (compression +)", 100.0),
    "eps_v": ("volumetric strain eps_v [%] (contraction +)", 100.0),
    "q": ("q = sigma_a' - sigma_r' [kPa]", 1.0),
    "p": ("p' = (sigma_a' + 2 sigma_r')/3 [kPa]", 1.0),
    "sigma_a": ("axial stress sigma_a' [kPa]", 1.0),
    "e": ("void ratio e [-]", 1.0),
}


def _legs(x: np.ndarray) -> list[slice]:
    """Index ranges of the monotonic legs of a path (an oedometer's unload-reload), so a
    band is filled leg by leg instead of across the turns."""
    d = np.sign(np.diff(x))
    # point i turns the path when the steps before and after it differ in sign
    turns = [i for i in range(1, len(d)) if d[i] * d[i - 1] < 0]
    edges = [0, *turns, len(x) - 1]
    return [slice(a, b + 1) for a, b in itertools.pairwise(edges)]


def _series(pr: dict, name: str) -> dict:
    """Data, median, bands and draws of one axis quantity of a prediction."""
    if name == "eps_a":
        return {"data": pr["eps_a"], "grid": True}
    if name == "e":
        return {"data": pr["e_data"], "median": pr["e_grid"], "draws_same": pr["e_grid"]}
    out = {"data": pr[f"{name}_data"]}
    for k in ("median", "lo", "hi", "model_lo", "model_hi", "draws"):
        if f"{name}_{k}" in pr:
            out[k] = pr[f"{name}_{k}"]
    return out


def _panel(ax, pr: dict, xname: str, yname: str, show_legend: bool) -> None:
    xl, xs = AXES[xname]
    yl, ys = AXES[yname]
    X, Y = _series(pr, xname), _series(pr, yname)
    if X["data"] is not None and Y["data"] is not None:
        ax.plot(xs * X["data"], ys * Y["data"], ".", ms=2.5, color="k", label="data", zorder=3)
    if X.get("grid") and "median" in Y:
        x = xs * pr["eps_a"]
        for leg in _legs(pr["eps_a"]):
            ax.fill_between(x[leg], ys * Y["lo"][leg], ys * Y["hi"][leg], color="C0",
                            alpha=0.18, lw=0,
                            label="94 % predictive (model + noise)" if leg.start == 0 else None)
            ax.fill_between(x[leg], ys * Y["model_lo"][leg], ys * Y["model_hi"][leg],
                            color="C0", alpha=0.45, lw=0,
                            label="94 % model (no noise)" if leg.start == 0 else None)
        ax.plot(x, ys * Y["median"], "-", color="C3", lw=1, label="posterior median")
    elif "median" in X and "median" in Y:
        xd = X.get("draws", X.get("draws_same"))
        yd = Y.get("draws", Y.get("draws_same"))
        if xd is not None and yd is not None:
            xd, yd = np.atleast_2d(xd), np.atleast_2d(yd)
            k = max(len(xd), len(yd))
            for i in range(k):
                ax.plot(xs * xd[min(i, len(xd) - 1)], ys * yd[min(i, len(yd) - 1)], "-",
                        color="C0", lw=0.5, alpha=0.3,
                        label="model, 20 draws (no noise)" if i == 0 else None)
        ax.plot(xs * X["median"], ys * Y["median"], "-", color="C3", lw=1,
                label="posterior median")
    if xname == "sigma_a":
        ax.set_xscale("log")
    ax.set_xlabel(xl, fontsize=6)
    ax.set_ylabel(yl, fontsize=6)
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)
    if show_legend:
        ax.legend(fontsize=5)


def plot_predictions(preds: list[dict], fitted: set[str], which: int, title: str,
                     path: str | Path) -> bool:
    """One panel per test in its field view number `which` (`VIEWS`): data, posterior
    median, 94 % model band and 94 % predictive band; failed tests say so. False if no test
    has such a view."""
    preds = [p for p in preds if len(VIEWS[p["kind"]]) > which]
    if not preds:
        return False
    plt = pyplot()
    cols = min(5, len(preds))
    rows = -(-len(preds) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False,
                             constrained_layout=True)
    for i, (ax, pr) in enumerate(zip(axes.ravel(), preds, strict=False)):
        xname, yname = VIEWS[pr["kind"]][which]
        _panel(ax, pr, xname, yname, show_legend=i == 0)
        role = "fit" if pr["test"] in fitted else "held out"
        fail = ""
        if pr["failed_share"] >= 1:
            fail = ", FAILS in every draw"
        elif pr["failed_share"] > 0:
            fail = f", {pr['failed_share']:.0%} of draws fail"
        ax.set_title(f"{pr['test']} ({role}) p0 {pr['p0_kpa']:.0f} kPa, e0 {pr['e0']:.3f}{fail}",
                     fontsize=7, color="#a00" if fail else "k")
    for ax in axes.ravel()[len(preds):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    _save(fig, path)
    return True


STATUS_COLOURS = {"ok": "C2", "yield": "C1", "close_packing": "C4", "control": "C3",
                  "limit": "C6", "nonfinite": "k", "lost_contact": "C5", "max_steps": "C7",
                  "solver": "C8"}


def plot_stability(df: pd.DataFrame, path: str | Path) -> None:
    """`gsh bench stability` at a glance: per case the share of output points that are valid
    (the bar), coloured by the status the run reports, the strain where it stops, the run
    time, and whether the status is the expected one."""
    plt = pyplot()
    df = df.iloc[::-1].reset_index(drop=True)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 0.38 * len(df) + 1.4), sharey=True,
                                 gridspec_kw={"width_ratios": [3, 2]}, constrained_layout=True)
    share = df.valid_points / df.points
    colours = [STATUS_COLOURS.get(s, "C9") for s in df.status]
    ax.barh(df.index, share, color=colours)
    for i, r in df.iterrows():
        where = "" if r.status == "ok" else (
            f"  {r.status} at eps_a {r.fail_eps_a:.3g}" if np.isfinite(r.fail_eps_a)
            else f"  {r.status} at point {int(r.valid_points)}/{int(r.points)}")
        flag = "" if r.as_expected else "  UNEXPECTED"
        bad = "  UNFLAGGED NON-FINITE" if r.unflagged_nonfinite else ""
        ax.text(min(share[i], 1.0) + 0.01, i, where + flag + bad, va="center", fontsize=7)
    ax.set_yticks(df.index, df.case, fontsize=7)
    ax.set_xlim(0, 1.6)
    ax.set_xlabel("share of output points valid (bar colour: reported status)")
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=c, label=s) for s, c in STATUS_COLOURS.items()
                       if s in set(df.status)], fontsize=7, loc="lower right")
    bx.barh(df.index, 1e3 * df.time_s, color="0.5")
    bx.set_xscale("log")
    bx.set_xlabel("time per solve [ms], compiled\n(float32: its whole process)", fontsize=8)
    ax.set_title("stiff and extreme cases: what each run reports", fontsize=9)
    _save(fig, path)
