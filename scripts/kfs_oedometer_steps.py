"""The oedometer set's committed runs at the earlier RK4 step: at each run's posterior
medians, every fitted oedometer test integrated with one RK4 step per output interval
(the default before `integrate.MAX_STRAIN_STEP_OEDOMETRIC`) and with the current default,
each against Kvaerno5 at rtol 1e-9. Prints per test the status and the largest error of
`sigma_a` relative to the test's peak, `one step / default`:

    .venv/bin/python scripts/kfs_oedometer_steps.py > reports/kfs/oedometer_steps.log
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
jax.config.update("jax_enable_x64", True)

from models.integrate import SolverConfig, default_solver, simulate  # noqa: E402
from models.likelihood import with_values  # noqa: E402
from models.status import Status  # noqa: E402
from pipeline.calibration import infer  # noqa: E402
from pipeline.calibration.job import load_job  # noqa: E402

JOBS = ("kfs-oedometer-hardening_nD", "kfs-oedometer-lode_saturation_nD")


def main() -> None:
    for name in JOBS:
        job = load_job(ROOT / "data/jobs" / name / "job.toml")
        prob = infer.build_problem(job)
        fitted = json.loads((ROOT / "reports/kfs" / name / "params_fitted.json").read_text())
        p = with_values(prob.base, {k: v["median"] for k, v in fitted["parameters"].items()})
        out = []
        for t, scene in zip(job.tests, prob.scenes, strict=True):
            ref = simulate(p, scene, SolverConfig("kvaerno5", rtol=1e-9, atol=1e-12))
            exact = np.asarray(ref.p + 2 * ref.q / 3)
            errors = []
            for cfg in (SolverConfig("rk4", substeps=1), default_solver(scene)):
                r = simulate(p, scene, cfg)
                s = np.asarray(r.p + 2 * r.q / 3)
                err = np.nanmax(np.abs(s - exact)) / np.max(np.abs(exact))
                errors.append(f"{Status(int(r.status)).name} {err:.1e}")
            out.append(f"{t.name} " + " / ".join(errors))
        print(name, "|", "; ".join(out), flush=True)


if __name__ == "__main__":
    main()
