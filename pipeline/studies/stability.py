"""`gsh bench stability`: the integrator on stiff and extreme cases.

Each case is data (scene, parameter overrides, kept terms); for each the integrator and
its reverse-mode gradient are run and the outcome recorded: the status (ok, or the
flag and the strain where it applies), whether every output at the valid points is
finite, whether the gradient is finite, and the time after compilation. The property
checked everywhere: no NaN or Inf leaves the integrator unflagged, i.e. outputs at valid
points are finite, and a curve whose status is ok has a finite gradient.

`small=True` gives the cheap versions used by the regression tests.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Case:
    """One stiff or extreme case: a scene (make_scene arguments), parameter overrides,
    term overrides, and the status a correct integrator must report (None: any status,
    as long as non-finite values are flagged)."""

    name: str
    what: str
    scene: dict
    params: dict = field(default_factory=dict)
    terms: dict = field(default_factory=dict)
    expect: str | None = None
    small_scene: dict = field(default_factory=dict)  # overrides for the CI version


DRAINED = {"kind": "drained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "eps_a_max": 0.05, "n": 51}
EDGE = 3.0  # prior edges: 3 prior scales (factor e^3) from the defaults


def cases() -> list[Case]:
    from models.params import make_params

    p = make_params({})
    e_cp = 2650.0 / (float(p.rho_cp) * (1 - 1e-3)) - 1.0  # rho0 0.1 % below rho_cp
    e_lp = 2650.0 / (float(p.rho_lp_star) * (1 + 1e-3)) - 1.0  # 0.1 % above rho*_lp
    out = []
    for b0 in (1e-1, 1e-3, 1e-5):
        out.append(Case(
            f"stiff_Tg_b0_{b0:.0e}", "dynamic T_g, relaxation far faster than loading",
            DRAINED, {"b0": b0}, {"Tg": "dynamic"}, "ok", {"eps_a_max": 0.01, "n": 11}))
    out += [
        Case("gamma0_zero", "no linear T_g loss (gamma0 = 0)", DRAINED, {"gamma0": 0.0},
             expect="ok"),
        Case("gamma0_large", "gamma0 = 1e3: T_g (and relaxation) almost nil", DRAINED,
             {"gamma0": 1e3}),
        Case("gamma0_zero_dynamic", "gamma0 = 0 with dynamic T_g", DRAINED, {"gamma0": 0.0},
             {"Tg": "dynamic"}, "ok", {"eps_a_max": 0.01, "n": 11}),
        Case("near_rho_cp", "density 0.1 % below rho_cp (dilates into it)",
             {**DRAINED, "e0": e_cp}),
        Case("near_rho_lp", "density 0.1 % above rho*_lp (B1 -> 0, very soft)",
             {**DRAINED, "e0": e_lp}),
        Case("p0_1Pa", "confining pressure 1 Pa (Delta -> 0, sqrt(Delta) singular)",
             {**DRAINED, "p0_kpa": 1e-3}),
        Case("undrained_beyond_convexity", "undrained to 10 %: leaves the convex region",
             {"kind": "undrained_triaxial", "p0_kpa": 100.0, "e0": 0.8, "eps_a_max": 0.10,
              "n": 101}, expect="yield", small_scene={"n": 26}),
        Case("fast_loading", "axial rate 10/s, all terms: viscous stress and P_T dominant",
             {**DRAINED, "axial_rate": 10.0}, terms={"Tg": "dynamic", "P_T": True,
                                                     "viscous": True},
             small_scene={"eps_a_max": 0.01, "n": 11}),
        Case("cycles_1000", "1000 stress cycles, dynamic T_g: compacts to rho_cp",
             {"kind": "cyclic_triaxial", "p0_kpa": 100.0, "e0": 0.8, "q_ampl_kpa": 30.0,
              "frequency": 0.1, "cycles": 1000.0, "n": 8001},
             small_scene={"cycles": 10.0, "n": 81}),
    ]
    for sign, label in ((1, "high"), (-1, "low")):
        f = float(np.exp(sign * EDGE))
        out.append(Case(
            f"prior_edge_{label}", f"B0, lambda, lambda1 at {label} prior edges (x e^{sign * 3})",
            DRAINED, {"B0": float(p.B0) * f, "lambda": float(p.lambda_) * f,
                      "lambda1": float(p.lambda1) * f}))
    return out


def run_case(case: Case, small: bool = False, repeats: int = 3) -> dict:
    """Simulate and differentiate one case; a row of the stability table."""
    import jax
    import jax.numpy as jnp

    import models
    from models.params import field_of, make_params
    from models.terms import Terms

    p = make_params(case.params)
    sc = {**case.scene, **(case.small_scene if small else {})}
    kind = sc.pop("kind")
    terms = replace(models.DEFAULT_TERMS[kind], **case.terms) if case.terms else None
    scene = models.make_scene(kind, terms=terms, **sc)
    names = ("B0", "lambda", "lambda1")

    def loss(logs):
        q = p._replace(**{field_of(n): getattr(p, field_of(n)) * jnp.exp(logs[i])
                          for i, n in enumerate(names)})
        r = models.simulate(q, scene)
        ok = r.valid
        return (jnp.sum(jnp.where(ok, r.q / 1e5, 0.0) ** 2)
                + jnp.sum(jnp.where(ok, 100 * r.eps_v, 0.0) ** 2)), r

    x = jnp.zeros(len(names))
    sim = jax.jit(lambda x: loss(x)[1])
    grad = jax.jit(jax.grad(lambda x: loss(x)[0]))
    t0 = time.perf_counter()
    res = jax.block_until_ready(sim(x))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = jax.block_until_ready(sim(x))
        times.append(time.perf_counter() - t0)
    g = np.asarray(grad(x))
    status = models.Status(int(res.status))
    valid = np.asarray(res.valid)
    outs = [np.asarray(getattr(res, k)) for k in ("q", "p", "eps_v", "eps_a", "e", "T_g")]
    finite_valid = bool(all(np.all(np.isfinite(o[valid])) for o in outs))
    grad_finite = bool(np.all(np.isfinite(g)))
    unflagged = (not finite_valid) or (status == models.Status.OK and not grad_finite)
    fail_eps = float(res.fail_eps_a)
    expected = case.expect is None or case.expect == status.name.lower()
    return {
        "case": case.name, "what": case.what, "kind": kind,
        "terms": scene.terms.label() if hasattr(scene.terms, "label") else str(scene.terms),
        "status": status.name.lower(), "reason": status.message,
        "fail_eps_a": fail_eps,
        "fail_time_s": float(res.t[min(int(res.fail_index), scene.n - 1)])
        if int(res.fail_index) < scene.n else math.nan,
        "valid_points": int(valid.sum()), "points": int(valid.size),
        "outputs_finite_at_valid": finite_valid, "gradient_finite": grad_finite,
        "unflagged_nonfinite": bool(unflagged), "expected_status": case.expect or "any",
        "as_expected": bool(expected), "time_s": float(np.median(times)),
        "compile_s": compile_s, "stiffness_ratio": _stiffness_ratio(p, scene, Terms),
    }


_FLOAT32 = """
import json, sys
import jax
import models
jax.config.update("jax_enable_x64", False)  # after models, which turns it on
import jax.numpy as jnp
import numpy as np
spec = json.loads(sys.argv[1])
kind = spec.pop("kind")
to32 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32)
                              if getattr(x, "dtype", None) == jnp.float64 else x, t)
r = models.simulate(to32(models.default_params()), to32(models.make_scene(kind, **spec)))
print(json.dumps({"dtype": str(r.q.dtype), "status": int(r.status),
                  "fail_index": int(r.fail_index), "q": np.asarray(r.q, float).tolist()}))
"""


def float32_row(small: bool = False) -> dict:
    """The drained case in single precision (a separate process: x64 is process-wide),
    against double precision: the status and the relative error of `q`."""
    import json
    import subprocess
    import sys

    import models

    sc = {**DRAINED, **({"n": 11, "eps_a_max": 0.01} if small else {})}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _FLOAT32, json.dumps(sc)],
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"case": "float32", "status": "failed", "reason": last, "time_s": wall,
                "unflagged_nonfinite": False, "as_expected": False}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    spec = dict(sc)
    ref = models.simulate(models.default_params(), models.make_scene(spec.pop("kind"), **spec))
    q32, q64 = np.array(out["q"]), np.asarray(ref.q)
    k = out["fail_index"]
    status = models.Status(out["status"])
    err = float(np.max(np.abs(q32[:k] - q64[:k])) / np.max(np.abs(q64))) if k else math.nan
    finite = bool(np.all(np.isfinite(q32[:k])))
    return {
        "case": "float32", "what": "drained case in single precision vs double",
        "kind": DRAINED["kind"], "status": status.name.lower(), "reason": status.message,
        "dtype": out["dtype"], "valid_points": k, "points": len(q32),
        "outputs_finite_at_valid": finite, "err_q_rel_vs_float64": err,
        "unflagged_nonfinite": not finite, "as_expected": True, "time_s": wall,
    }


def _stiffness_ratio(p, scene, Terms) -> float:
    """T_g relaxation rate over loading rate at the stationary state of the loading: the
    stiffness of the dynamic T_g equation (n7 linearised about its stationary root)."""
    import jax.numpy as jnp

    from models import energy, transport

    v = jnp.array([0.0, 0.0, float(jnp.max(jnp.abs(scene.v_prescribed))) + 1e-30])
    T = transport.Tg_stationary(v, p)
    rate = (p.gamma0 + 2 * p.gamma1 * T) / energy.rho_b(scene.rho0, p, p.a)
    vmag = float(jnp.max(jnp.abs(scene.v_prescribed)))
    if vmag == 0:  # stress-controlled cycles: the loading rate is the cycle frequency
        vmag = float(scene.program.omega)
    return float(rate / vmag)


def run(out_dir: str | None, small: bool = False) -> int:
    """Run every case, print the table, write `stability.csv` (and a figure) to `out_dir`."""
    import pandas as pd

    from pipeline.io import atomic_write

    rows = []
    for case in cases():
        row = run_case(case, small=small)
        rows.append(row)
        where = ("" if row["status"] == "ok" else
                 f"at point {row['valid_points']}/{row['points']}, t = {row['fail_time_s']:.4g} s"
                 + (f", eps_a {row['fail_eps_a']:.4g}" if math.isfinite(row["fail_eps_a"])
                    else ""))
        print(f"  {row['case']:28s} {row['status']:12s} {where:44s}"
              f"  finite {row['outputs_finite_at_valid']!s:5s} grad finite "
              f"{row['gradient_finite']!s:5s} {row['time_s'] * 1e3:9.1f} ms"
              f"  stiffness {row['stiffness_ratio']:.1e}"
              + ("" if row["as_expected"] else f"  UNEXPECTED (wanted {row['expected_status']})"),
              flush=True)
    row = float32_row(small)
    rows.append(row)
    print(f"  {'float32':28s} {row['status']:12s} q error vs float64 "
          f"{row.get('err_q_rel_vs_float64', math.nan):.2e} ({row.get('dtype', '?')}), "
          f"{row['time_s']:.1f} s incl. a fresh process", flush=True)
    df = pd.DataFrame(rows)
    bad = int(df.unflagged_nonfinite.sum())
    print(f"  unflagged non-finite results: {bad}; unexpected statuses: "
          f"{int((~df.as_expected).sum())}")
    if out_dir:
        from pathlib import Path

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "stability.csv", lambda tmp: df.to_csv(tmp, index=False))
        from pipeline.plots import plot_stability

        plot_stability(df, out / "stability.png")
        print(f"  wrote {out / 'stability.csv'} and stability.png")
    return 0 if bad == 0 else 1
