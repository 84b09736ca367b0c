"""GrainLearning's side of `gsh bench peers`, run by the GrainLearning venv's Python.

GrainLearning (numpy < 2) and JAX (numpy >= 2) cannot share an environment, so the
callback hands each iteration's whole ensemble to the project's evaluator in a separate
process (`python -m pipeline.studies.peers evaluate`, one batched call) and reads the curves
back. Each call's wall time and the evaluator's own timings are recorded, so the caller
can separate process overhead (start, imports, compilation) from model evaluation.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np
from grainlearning import BayesianCalibration
from grainlearning.dynamic_systems import DynamicSystem


def main() -> int:
    ap = argparse.ArgumentParser()
    for key in ("job", "work", "evaluator", "root", "out", "names", "ranges", "settings"):
        ap.add_argument(f"--{key}", required=True)
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    names = args.names.split(",")
    ranges = json.loads(args.ranges)
    st = json.loads(args.settings)
    obs = np.load(work / "obs.npz")
    calls: list[dict] = []

    def callback(calib) -> None:
        x = np.asarray(calib.system.param_data, float)
        src, dst = work / f"in{len(calls)}.npy", work / f"out{len(calls)}.npy"
        np.save(src, x)
        t0 = time.perf_counter()
        subprocess.run([args.evaluator, "-m", "pipeline.studies.peers", "evaluate", args.job,
                        str(src), str(dst)], cwd=args.root, check=True)
        info = json.loads(dst.with_suffix(".json").read_text())
        calls.append({**info, "call_s": time.perf_counter() - t0})
        calib.system.set_sim_data(np.load(dst))

    calib = BayesianCalibration.from_dict({
        "num_iter": st["num_iter"],
        "callback": callback,
        "system": {
            "system_type": DynamicSystem,
            "param_names": names,
            "param_min": [r[0] for r in ranges],
            "param_max": [r[1] for r in ranges],
            "num_samples": st["num_samples"],
            "obs_names": [str(n) for n in obs["names"]],
            "ctrl_name": "eps_a",
            "obs_data": obs["obs"],
            "ctrl_data": obs["ctrl"],
            "sim_name": "gsh_drained",
        },
        "inference": {
            # noise of each observable scaled by its largest value (q in kPa and eps_v
            # differ by 1e5); the default, scaling by each point's own value, cannot weigh
            # points near zero
            "Bayes_filter": {"ess_target": st["ess_target"], "scale_cov_with_max": True},
            "sampling": {"max_num_components": st["max_num_components"],
                         "covariance_type": "full", "random_state": st["seed"]},
        },
        "save_fig": -1,
    })
    t0 = time.perf_counter()
    calib.run()
    wall = time.perf_counter() - t0
    post = np.asarray(calib.inference.Bayes_filter.posteriors)[-1]
    met = calib.num_iter < st["num_iter"] or len(calls) < st["num_iter"]
    out = {"params": np.asarray(calib.system.param_data).tolist(), "weights": post.tolist(),
           "ess": float(1.0 / np.sum(post ** 2) / len(post)),
           "sigma": float(calib.system.sigma_max),
           "calls": calls, "wall_s": wall,
           "stop": "stopping criterion met" if met else f"ran all {st['num_iter']} iterations"}
    Path(args.out).write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
