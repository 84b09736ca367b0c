"""`gsh seed-figures [--out reports/seed]`: the seed's own comparisons, computed.

Fig 1 (section "The Hypoplastic Regime"): response envelopes. At a stress point
`(sigma_s, P)` of a triaxial state, a stress rate of unit magnitude is applied in every
direction `theta` of the `(sigma_s, P)` plane (`d sigma_s = cos theta`, `dP = sin theta`,
kPa, `sigma_s = sqrt(sigma*:sigma*) = sqrt(2/3) q`); the strain response is
`d gamma = (v_11 - v_33) dt`, `d epsilon = -(2 v_11 + v_33) dt` (the seed's definitions).
GSH in its hypoplastic regime (stationary `T_g`, `gamma0 = 0`, no `P_T`, no viscous
stress, the seed's ratios `1-alpha = 0.22`, `lambda1/lambda = 0.09`, `zeta1/eta1 = 0.33`,
`lambda sqrt(eta1/gamma1) = 114`: the registry defaults) beside von Wolffersdorff's
hypoplasticity (its registry defaults). Both use the one mixed control of
`models.control.solve_mixed`, stress-controlled in both directions.

Fig 2 ("The Butterfly Cycle"): the cyclic scene (5.3g) with the seed's dimensionless
parameters turned into SI values (`seed_cycle_params`), every GSH term kept but the cap,
isobaric small amplitude (a), quasi-isobaric small (b) and large (c) amplitude.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

# stress points of Fig 1: mean pressure [kPa] and stress ratio q/P (compression)
PRESSURES = (100.0, 200.0, 300.0)
RATIOS = (0.0, 0.3, 0.6)
E_FIG1 = 0.70
DIRECTIONS = 72


def _directions(n: int = DIRECTIONS) -> np.ndarray:
    return np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)


def _rate_of(theta: float) -> np.ndarray:
    """(radial, axial) stress rate [Pa/s] of unit magnitude (1 kPa/s) at angle `theta`."""
    ds, dP = math.cos(theta) * 1e3, math.sin(theta) * 1e3
    dq = math.sqrt(1.5) * ds
    return np.array([dP - dq / 3.0, dP + 2.0 * dq / 3.0])


def _stress_scene(model: str, sig2, e: float, rate2):
    """A fully stress-controlled scene whose target sits at `sig2` with rate `rate2` at
    `t = 0` (the control's drift term vanishes there)."""
    import jax.numpy as jnp

    import models
    from models.scenes import Program

    scene = models.make_scene("cyclic_triaxial", float(np.mean(sig2)) / 1e3, e,
                              model="hypoplastic" if model == "hypoplastic" else "seed",
                              n=2, terms=models.Terms(Tg="stationary", P_T=False,
                                                      viscous=False))
    prog = Program(c=jnp.asarray(sig2, float), A=jnp.zeros(2), B=jnp.asarray(rate2, float),
                   omega=jnp.asarray(1.0), ramp_time=jnp.asarray(0.0))
    return replace(scene, program=prog, drift_time=jnp.asarray(1e30))


def fig1_params():
    """GSH in the hypoplastic regime (module docstring) and hypoplasticity's defaults."""
    import models
    from models import hypoplastic

    return models.make_params({"gamma0": 0.0}), hypoplastic.make_hypo_params({})


def gsh_elastic_state(p, sig2: np.ndarray, rho: float):
    """The principal elastic strain whose rate-free stress is `sig2` (radial, axial)."""
    import jax
    import jax.numpy as jnp

    from models import energy
    from models.control import elastic_stress_part, solve2
    from models.scenes import expand, reduce
    from models.terms import Terms

    terms = Terms(Tg="stationary", P_T=False, viscous=False)

    def f(u2):
        return reduce(elastic_stress_part(expand(u2), rho, p, terms)) - jnp.asarray(sig2)

    B = float(p.B0) * float(energy.B1(rho, p))
    D0 = (float(np.mean(sig2)) / ((1 - float(p.alpha)) * B)) ** (2.0 / 3.0)
    u2 = jnp.array([-D0 / 3.0, -D0 / 3.0])
    for _ in range(50):
        u2 = u2 - solve2(jax.jacfwd(f)(u2), f(u2))
    if float(jnp.max(jnp.abs(f(u2)))) > 1e-6 * float(np.max(np.abs(sig2))):
        raise RuntimeError(f"no GSH elastic state found for the stress {sig2}")
    return expand(u2)


def response(model: str, params, sig2: np.ndarray, e: float,
             thetas: np.ndarray) -> np.ndarray:
    """`(d gamma, d epsilon)` per 1 kPa of stress in each direction `theta` at the stress
    point `sig2` [Pa] (radial, axial) and void ratio `e`; rows NaN where the control did
    not converge."""
    import jax
    import jax.numpy as jnp

    from models import hypoplastic
    from models.control import solve_mixed, solve_velocity
    from models.scenes import expand, reduce

    rho = 2650.0 / (1.0 + e)
    if model == "hypoplastic":
        sigma = expand(jnp.asarray(sig2, float))

        def solve(scene, guess=None):
            def law(v2, linear):
                return scene.program.c, reduce(hypoplastic.stress_rate(
                    sigma, e, expand(v2), params, linear))

            return solve_mixed(0.0, scene, law, newton_iters=30, guess=guess)[:2]
    else:
        u = gsh_elastic_state(params, sig2, rho)

        def solve(scene, guess=None):
            v2, _, step, _, _ = solve_velocity(0.0, u, rho, None, params, scene, newton_iters=30,
                                         guess=guess)
            return v2, step

    solve = jax.jit(solve)  # with and without a guess: two programs, compiled once each
    out = np.full((len(thetas), 2), np.nan)
    v_ok = None
    # twice round: a direction whose Newton fails from the linear guess starts again from
    # a converged neighbour (continuation in theta)
    for i in [*range(len(thetas)), *range(len(thetas))]:
        if not np.isnan(out[i, 0]):
            continue
        scene = _stress_scene(model, sig2, e, _rate_of(thetas[i]))
        v2, step = solve(scene)
        if float(step) >= 1e-8 and v_ok is not None:
            v2, step = solve(scene, v_ok)
        if float(step) < 1e-8:
            v_r, v_a = (float(x) for x in v2)
            out[i] = v_r - v_a, -(2 * v_r + v_a)  # at 1 kPa/s: per kPa
            v_ok = v2
    return out


def envelope_metrics(R: np.ndarray) -> dict[str, float]:
    """Length and angle of the envelope's longest and shortest responses, its anisotropy
    (longest/shortest), the orientation of its principal axis (second moment about its
    centre, degrees in [0, 180) from the d gamma axis) and the offset of its centre
    relative to its mean radius (the incremental nonlinearity: 0 for a linear, elliptic
    response)."""
    r = np.hypot(R[:, 0], R[:, 1])
    i, j = int(np.nanargmax(r)), int(np.nanargmin(r))
    centre = np.nanmean(R, axis=0)
    X = R[~np.isnan(R[:, 0])] - centre
    w, V = np.linalg.eigh(X.T @ X)
    axis = float(np.degrees(np.arctan2(V[1, -1], V[0, -1]))) % 180.0
    return {"r_max": float(r[i]), "angle_max_deg": float(np.degrees(np.arctan2(R[i, 1], R[i, 0]))),
            "axis_deg": axis, "axis_ratio": float(np.sqrt(w[-1] / w[0])),
            "r_min": float(r[j]), "anisotropy": float(r[i] / r[j]),
            "centre_offset": float(np.hypot(*centre) / np.nanmean(r))}


def fig1() -> tuple[pd.DataFrame, pd.DataFrame]:
    """All responses (long table) and the metrics per stress point and model."""
    gsh, hypo = fig1_params()
    thetas = _directions()
    rows, metrics = [], []
    for P in PRESSURES:
        for ratio in RATIOS:
            q = ratio * P
            sig2 = np.array([P - q / 3.0, P + 2.0 * q / 3.0]) * 1e3
            for model, prm in (("gsh", gsh), ("hypoplastic", hypo)):
                R = response(model, prm, sig2, E_FIG1, thetas)
                for th, (dg, de) in zip(thetas, R, strict=True):
                    rows.append({"model": model, "P_kpa": P, "q_over_P": ratio,
                                 "sigma_s_kpa": math.sqrt(2 / 3) * q,
                                 "theta_deg": math.degrees(th), "d_gamma": dg,
                                 "d_epsilon": de})
                metrics.append({"model": model, "P_kpa": P, "q_over_P": ratio,
                                **envelope_metrics(R)})
    return pd.DataFrame(rows), pd.DataFrame(metrics)


def plot_fig1(resp: pd.DataFrame, path: Path) -> None:
    from pipeline.plots import _pyplot, _save

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), sharex=True, sharey=True)
    for ax, model, title in zip(axes, ("gsh", "hypoplastic"),
                                ("GSH (hypoplastic regime, seed ratios)",
                                 "hypoplasticity (von Wolffersdorff)"), strict=True):
        d = resp[resp.model == model]
        scale = 40.0 / np.nanmax(np.hypot(d.d_gamma, d.d_epsilon))  # envelopes to ~40 kPa
        for (P, ratio), g in d.groupby(["P_kpa", "q_over_P"]):
            s = math.sqrt(2 / 3) * ratio * P
            x = P + scale * np.append(g.d_epsilon.to_numpy(), g.d_epsilon.iloc[0])
            y = s + scale * np.append(g.d_gamma.to_numpy(), g.d_gamma.iloc[0])
            ax.plot(x, y, lw=1.2)
            ax.plot([P], [s], "k.", ms=4)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("P [kPa]; envelope: d epsilon (same scale in each panel)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("sigma_s [kPa]; envelope: d gamma")
    fig.suptitle(f"Seed Fig 1: strain response to a 1 kPa stress increment in every "
                 f"direction of the (sigma_s, P) plane, e = {E_FIG1}", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


# --- Fig 2 -------------------------------------------------------------------------------

SEED_FIG2 = {"kappa": 18257.0, "gamma0_group": 1.07e-6, "lambda1_over_lambda": 0.09,
             "nu1_sq_half": 1.0, "lambda_group": 114.0, "e0": 0.68085, "rho0_over_cp": 0.94,
             "P_av": 70.0, "q_group_small": 10.0, "q_group_large": 100.0, "f_group": 12.0,
             "phase_deg": 58.0}
P_AV_KPA = 100.0  # the stress unit chosen: P_av = 70 B0 kappa^(-3/2) = 100 kPa
FREQUENCY = 0.1  # the time unit chosen: f = 12 gamma0/(b rho) = 0.1 Hz
GAMMA1 = 1.0e6  # the T_g unit chosen (a free scale of the seed's groups)


def seed_cycle_params() -> tuple[dict, dict]:
    """SI parameters reproducing the seed's Fig 2 groups, and the scales of its axes.

    `kappa = sqrt(zeta1 gamma1)/(rho b)`, `(gamma0/gamma1)^2 rho_cp b^2 kappa^(3/2) /
    (B0 b0)`, `lambda1/lambda`, `nu1^2/2 = eta1/(3 zeta1)`, `lambda sqrt(eta1/gamma1)`,
    `alpha = 0`, `rho0 = 0.94 rho_cp`; `B0` is read as the constant of den4 (the
    seed's groups leave open whether `B0 B1(rho0)` is meant). Three scales are free
    (stress, time, `T_g`) and set by `P_AV_KPA`, `FREQUENCY`, `GAMMA1`.
    """
    s = SEED_FIG2
    rho_s, a = 2650.0, 0.1
    rho0 = rho_s / (1 + s["e0"])
    rho_cp = rho0 / s["rho0_over_cp"]
    x_a = (1 - s["rho0_over_cp"]) ** a  # b(rho0)/b0
    unit = P_AV_KPA * 1e3 / s["P_av"]  # B0 kappa^(-3/2) [Pa]
    B0 = unit * s["kappa"] ** 1.5
    # f = 12 gamma0/(rho b) gives gamma0 = f rho b/12; the gamma0 group then fixes rho b
    c = (FREQUENCY / (s["f_group"] * GAMMA1)) ** 2 * rho_cp * s["kappa"] ** 1.5 * x_a \
        / (rho0 * B0)
    rho_b = (s["gamma0_group"] / c) ** (1 / 3)
    b0 = rho_b / (rho0 * x_a)
    gamma0 = FREQUENCY * rho_b / s["f_group"]
    zeta1 = (s["kappa"] * rho_b) ** 2 / GAMMA1
    eta1 = 3 * s["nu1_sq_half"] * zeta1
    lam = s["lambda_group"] / math.sqrt(eta1 / GAMMA1)
    nu1 = math.sqrt(2 * s["nu1_sq_half"])
    params = {"B0": B0, "rho_cp": rho_cp, "alpha": 0.0, "a": a, "b0": b0, "gamma0": gamma0,
              "gamma1": GAMMA1, "eta1": eta1, "zeta1": zeta1, "lambda": lam,
              "lambda1": s["lambda1_over_lambda"] * lam}
    q_unit = 6 * B0 / (5 * nu1 * s["kappa"] ** 1.5)  # q_ampl per unit of the seed's group
    scales = {"stress": unit, "strain": 1.0 / (nu1 * s["kappa"]), "q_unit": q_unit,
              "rho0": rho0, "e0": s["e0"]}
    return params, scales


FIG2_CASES = {  # name -> (P_ampl / q_ampl, the seed's q group)
    "a_isobaric_small": (0.0, "q_group_small"),
    "b_quasi_isobaric_small": (0.1, "q_group_small"),
    "c_quasi_isobaric_large": (0.1, "q_group_large"),
}
FIG2_CYCLES = 6


def default_cycle_params() -> tuple[dict, dict]:
    """The registry defaults (the seed's ratios of Fig 1) with the seed's Fig 2 state:
    `alpha = 0`, `rho0 = 0.94 rho_cp`; the loads keep the seed's ratios `q_ampl/P_av`
    (0.12 small, 1.2 large) about `P_av = 100 kPa`, at 0.1 Hz."""
    import models

    d = models.default_params().to_dict()
    s = SEED_FIG2
    nu1 = math.sqrt(2 * s["nu1_sq_half"])
    q_per_p = 6.0 / (5.0 * nu1 * s["P_av"])  # q_ampl / P_av per unit of the seed's q group
    rho0 = 0.94 * d["rho_cp"]
    scales = {"stress": P_AV_KPA * 1e3 / s["P_av"], "strain": 1.0 / (nu1 * s["kappa"]),
              "q_unit": q_per_p * P_AV_KPA * 1e3, "rho0": rho0, "e0": 2650.0 / rho0 - 1.0}
    return {"alpha": 0.0}, scales


def fig2(which: str = "defaults") -> tuple[pd.DataFrame, dict]:
    """The three cyclic tests of Fig 2 (GSH, every term but the cap), one long table:
    `which` is `defaults` (`default_cycle_params`) or `seed_groups` (`seed_cycle_params`)."""
    import jax

    import models

    prm, sc = default_cycle_params() if which == "defaults" else seed_cycle_params()
    p = models.make_params(prm)
    frames = []
    for name, (p_frac, group) in FIG2_CASES.items():
        q_ampl = SEED_FIG2[group] * sc["q_unit"]
        scene = models.make_scene(
            "cyclic_triaxial", P_AV_KPA, sc["e0"], P_ampl_kpa=p_frac * q_ampl / 1e3,
            q_ampl_kpa=q_ampl / 1e3, frequency=FREQUENCY, phase_deg=SEED_FIG2["phase_deg"],
            cycles=FIG2_CYCLES, n=60 * FIG2_CYCLES + 1,
            terms=models.Terms(Tg="dynamic", cap=False, P_T=True, viscous=True))
        res = models.simulate(p, scene)
        k = max(int(res.fail_index), 1)
        # the control holds the rate-free stress on the program; the outputs add the
        # viscous stress, whose size says whether the test is quasi-static
        target = jax.vmap(scene.program.target)(res.t)
        sig_r = np.asarray(res.p - res.q / 3.0)[:k]
        sig_a = np.asarray(res.p + 2.0 * res.q / 3.0)[:k]
        eps_a = np.asarray(res.eps_a)[:k]
        eps_v = np.asarray(res.eps_v)[:k]
        eps_r = (eps_v - eps_a) / 2.0  # compression positive, natural
        frames.append(pd.DataFrame({
            "case": name, "status": models.Status(int(res.status)).name,
            "t_s": np.asarray(res.t)[:k],
            "sigma_1_scaled": sig_r / sc["stress"], "sigma_3_scaled": sig_a / sc["stress"],
            # the seed's strains are int v dt (extension positive): eps = -(ours)
            "eps_1": -eps_r, "eps_3": -eps_a,
            "eps_q_scaled": (-eps_a + eps_r) / sc["strain"],
            "e_minus_e0": np.asarray(res.e)[:k] - sc["e0"], "T_g": np.asarray(res.T_g)[:k],
            "viscous_over_P": np.max(np.abs(np.asarray(target)[:k] - np.stack([sig_r, sig_a], 1)),
                                     axis=1) / (P_AV_KPA * 1e3)}))
    return pd.concat(frames, ignore_index=True), {"params": prm, "scales": sc}


def loop_shape(d: pd.DataFrame) -> dict[str, float]:
    """Numbers that tell the three patterns apart, over the last cycle: the net strain
    drift per cycle against the loop's width (sawtooth: drift along a line, no width;
    coil: drift with open loops; butterfly: two loops, i.e. `e - e0` turns twice per
    half-cycle of `eps_q`), and the number of reversals of `e - e0` per cycle."""
    t = d.t_s.to_numpy()
    period = 1.0 / FREQUENCY
    last = t >= t[-1] - period - 1e-9
    eq, de = d.eps_q_scaled.to_numpy()[last], d.e_minus_e0.to_numpy()[last]
    e1, e3 = d.eps_1.to_numpy()[last], d.eps_3.to_numpy()[last]
    drift = math.hypot(e1[-1] - e1[0], e3[-1] - e3[0])
    # the loop's width: largest distance of the (eps_3, eps_1) path from its chord
    chord = np.array([e3[-1] - e3[0], e1[-1] - e1[0]])
    if np.hypot(*chord) > 0:
        nrm = np.array([-chord[1], chord[0]]) / np.hypot(*chord)
        width = float(np.ptp((e3 - e3[0]) * nrm[0] + (e1 - e1[0]) * nrm[1]))
    else:
        width = float(np.hypot(np.ptp(e3), np.ptp(e1)))
    turns = int(np.sum(np.diff(np.sign(np.diff(de))) != 0))
    return {"strain_drift_per_cycle": drift, "loop_width": width,
            "width_over_drift": width / drift if drift > 0 else math.inf,
            "eps_q_range_scaled": float(np.ptp(eq)), "e_turns_per_cycle": turns,
            "e_change_per_cycle": float(de[-1] - de[0])}


def plot_fig2(df: pd.DataFrame, path: Path, title: str) -> None:
    from pipeline.plots import _pyplot, _save

    plt = _pyplot()
    cases = list(FIG2_CASES)
    fig, axes = plt.subplots(3, len(cases), figsize=(4.2 * len(cases), 10))
    for j, name in enumerate(cases):
        d = df[df.case == name]
        axes[0, j].plot(d.sigma_3_scaled, d.sigma_1_scaled, lw=0.8)
        axes[0, j].set_xlabel("sigma_3 / (B0 kappa^-3/2)")
        axes[0, j].set_ylabel("sigma_1 / (B0 kappa^-3/2)")
        axes[0, j].set_title(name.replace("_", " "), fontsize=10)
        axes[1, j].plot(d.eps_3, d.eps_1, lw=0.8)
        axes[1, j].set_xlabel("eps_3 = int v_zz dt")
        axes[1, j].set_ylabel("eps_1 = int v_xx dt")
        axes[2, j].plot(d.eps_q_scaled, d.e_minus_e0, lw=0.8)
        axes[2, j].set_xlabel("eps_q / (nu1 kappa)^-1")
        axes[2, j].set_ylabel("e - e0")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
            ax.ticklabel_format(style="sci", scilimits=(-3, 3))
    fig.suptitle(f"Seed Fig 2: GSH under stress cycles (5.3g), every term but the cap; {title}",
                 fontsize=11)
    fig.tight_layout()
    _save(fig, path)


def run(out: str | Path) -> int:
    """Compute both figures, their CSVs and the metrics JSON into `out`."""
    import json

    from pipeline.io import atomic_write, write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    print("Fig 1: response envelopes (GSH and hypoplasticity) ...", flush=True)
    resp, metrics = fig1()
    write_csv(resp, out / "fig1_responses.csv")
    write_csv(metrics, out / "fig1_envelopes.csv")
    plot_fig1(resp, out / "fig1_envelopes.png")
    print(metrics.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    doc = {}
    for which, stem, title in (
            ("defaults", "fig2_cycles", "registry defaults, alpha = 0, rho0 = 0.94 rho_cp"),
            ("seed_groups", "fig2_seed_groups", "the seed's dimensionless groups as read")):
        print(f"Fig 2 ({which}): stress cycles (GSH, dynamic T_g) ...", flush=True)
        cyc, setup = fig2(which)
        write_csv(cyc, out / f"{stem}.csv")
        plot_fig2(cyc, out / f"{stem}.png", title)
        shapes = {name: {"status": str(d.status.iloc[0]), "points": len(d),
                         "viscous_over_P_max": float(d.viscous_over_P.max()),
                         **(loop_shape(d) if len(d) > 2 else {})}
                  for name, d in cyc.groupby("case")}
        for name, s in shapes.items():
            print(f"  {name}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float)
                                            else f"{k} {v}" for k, v in s.items()))
        doc[which] = {"setup": setup, "shapes": shapes}
    atomic_write(out / "figures.json", lambda tmp: tmp.write_text(json.dumps(doc, indent=2)))
    print(f"wrote {out}/fig1_*.csv, fig1_envelopes.png, fig2_cycles.*, fig2_seed_groups.*, "
          "figures.json")
    return 0
