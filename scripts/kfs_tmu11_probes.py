"""TMU11 at the posterior medians of `kfs-undrained-both-lode_hardening`: the probes
quoted in reports/kfs/README.md ("TMU11 with the accurate integrator"), written to
`reports/kfs/tmu11_probes.csv`. Kvaerno5 at rtol 1e-7 (an implicit reference), about
3 minutes on one core. Also `reports/kfs/neutral_line.csv`: at the medians of the
undrained-both runs, the neutral `c* = 3 lambda1 f/(alpha1 F(psi))` of steady shear
(`F` the variant's psi factor) at the loose and dense `psi` of TMU11 and TMU7 and the
steady `u_s/Delta = (1-alpha)/(lambda Delta_r f g)` of each direction
(`models/variants/lode_saturation.py`):

    .venv/bin/python scripts/kfs_tmu11_probes.py
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import models  # noqa: E402
from models import families  # noqa: E402
from models.integrate import SolverConfig  # noqa: E402
from models.variants.critical import state_parameter  # noqa: E402
from pipeline.calibration.infer import build_problem, scene_of_test  # noqa: E402
from pipeline.calibration.job import load_job  # noqa: E402

JOB = "kfs-undrained-both-lode_hardening"
REFERENCE = SolverConfig("kvaerno5", rtol=1e-7, atol=1e-10)


def neutral_line() -> None:
    from models.variants.friction import DELTA_REF

    rows = []
    for job_name in ("kfs-undrained-both-lode_hardening", "kfs-undrained-both-lode_saturation"):
        job = load_job(ROOT / "data" / "jobs" / job_name / "job.toml")
        fit = json.loads((ROOT / "reports" / "kfs" / job_name / "params_fitted.json").read_text())
        base = {**build_problem(job).base.to_dict(),
                **{k: v["median"] for k, v in fit["parameters"].items()}}
        p = families.make(job.model, base)
        f = float(np.sqrt(p.eta1 / p.gamma1))
        kappa, k_c = base["kappa"], base["k_c"]
        psi_s = base.get("psi_s", np.inf)
        for psi in (-0.2, -0.53):
            factor = 1 - k_c * (psi if np.isinf(psi_s) else psi_s * np.tanh(psi / psi_s))
            rows.append({"job": job_name, "quantity": "neutral u_s/Delta", "psi": psi,
                         "value": 3 * float(p.lambda1) * f / (float(p.alpha1) * factor)})
        for direction, g in (("compression", 1 - kappa), ("extension", 1 + kappa)):
            rows.append({"job": job_name, "quantity": f"steady u_s/Delta, {direction}",
                         "psi": np.nan, "value": (1 - float(p.alpha))
                         / (float(p.lambda_) * DELTA_REF * f * g)})
    out = ROOT / "reports" / "kfs" / "neutral_line.csv"
    tmp = out.with_suffix(".tmp")
    pd.DataFrame(rows).to_csv(tmp, index=False, float_format="%.4g")
    tmp.replace(out)
    print(pd.DataFrame(rows).to_string(index=False))
    print(f"wrote {out.relative_to(ROOT)}")


def main() -> None:
    job = load_job(ROOT / "data" / "jobs" / JOB / "job.toml")
    fit = json.loads((ROOT / "reports" / "kfs" / JOB / "params_fitted.json").read_text())
    prob = build_problem(job)
    base = {**prob.base.to_dict(), **{k: v["median"] for k, v in fit["parameters"].items()}}
    kappa = base["kappa"]
    probes = [  # (probe, test, direction, changed parameters)
        ("medians", "TMU11", None, {}),
        ("medians, compression", "TMU11", "compression", {}),
        ("kappa 0", "TMU11", None, {"kappa": 0.0}),
        ("kappa 0, compression", "TMU11", "compression", {"kappa": 0.0}),
        *[(f"alpha1 x {(1 + kappa) / (1 - kappa):.3f}", t, None,
           {"alpha1": base["alpha1"] * (1 + kappa) / (1 - kappa)})
          for t in ("TMU11", "TMU7", "TMU9")],
        ("medians", "TMU7", None, {}),
        ("medians", "TMU9", None, {}),
    ]
    tests = {t.name: t for t in (*job.tests, *job.holdout)}
    rows = []
    for probe, name, direction, change in probes:
        t = tests[name] if direction is None else replace(tests[name], direction=direction)
        p = families.make(job.model, {**base, **change})
        scene, _, data = scene_of_test(job, t, prob.base, prob.spec)
        r = models.simulate(p, scene, REFERENCE)
        for i in range(scene.n):
            rho = t.rho_s / (1.0 + float(r.e[i]))
            u = np.full(3, -float(r.Delta[i]) / 3.0)  # psi needs only Delta at u_s = 0
            rows.append({"probe": probe, "test": name, "direction": t.direction,
                         "status": models.Status(int(r.status)).name.lower(), "point": i,
                         "eps_a": float(data.eps_a.iloc[i]),
                         "p_model_kpa": float(r.p[i]) / 1e3, "q_model_kpa": float(r.q[i]) / 1e3,
                         "p_measured_kpa": float(data.p_kpa.iloc[i]),
                         "q_measured_kpa": float(data.q_kpa.iloc[i]),
                         "psi": float(state_parameter(u, rho, p))})
        print(f"{probe:28s} {name:6s} {t.direction:11s} min p' "
              f"{min(x['p_model_kpa'] for x in rows[-scene.n:]):8.1f} kPa", flush=True)
    out = ROOT / "reports" / "kfs" / "tmu11_probes.csv"
    tmp = out.with_suffix(".tmp")
    pd.DataFrame(rows).to_csv(tmp, index=False, float_format="%.5g")
    tmp.replace(out)
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    neutral_line()
    main()
