"""`gsh synth`: synthetic curves from known parameters, with a documented noise model.

Noise: independent Gaussian, `q_kpa + N(0, noise_q_kpa^2)` and `eps_v + N(0, noise_v^2)`
at every point; `eps_a` exact. The truth (parameters, noise, seed) is stored beside the
curves in `truth.json`, and a job file listing the curves is written for `gsh infer`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.io import UserError, atomic_write, load_params, load_scene, result_frame, write_csv


def make_synthetic(params_path, scene_paths, out_dir, noise_q_kpa=3.0, noise_v=5e-4, seed=0,
                   free=("B0", "alpha", "lambda", "lambda1"), model="seed") -> Path:
    import models

    out = Path(out_dir)
    params, energy = load_params(params_path, model=model)
    cap = energy.get("cap", False)
    rng = np.random.default_rng(seed)
    tests = []
    curves = {}
    for sp in scene_paths:
        scene = load_scene(sp, params, model=model, energy=energy)
        if scene.kind == "cyclic_triaxial":
            raise UserError(f"{sp}: synthetic calibration data need a monotonic scene")
        res = models.simulate(params, scene)
        status = models.Status(int(res.status))
        if status != models.Status.OK:
            raise UserError(f"{sp}: the truth itself fails ({status.message}); "
                            "choose another scene or parameters")
        df = result_frame(res)[["eps_a", "eps_v", "q_kpa", "p_kpa", "e"]]
        df["q_kpa"] += rng.normal(0.0, noise_q_kpa, len(df))
        df["eps_v"] += rng.normal(0.0, noise_v, len(df))
        df.loc[0, ["q_kpa", "eps_v"]] = [df.q_kpa[0], df.eps_v[0]]
        curves[Path(sp).stem] = (df, scene)
    out.mkdir(parents=True, exist_ok=True)
    for name, (df, scene) in curves.items():
        write_csv(df, out / f"{name}.csv")
        tests.append(
            f'[[tests]]\nname = "{name}"\nfile = "{name}.csv"\nkind = "{scene.kind}"\n'
            f"p0_kpa = {float(scene.p0) / 1e3!r}\ne0 = {float(scene.e0)!r}\n"
            f"rho_s = {float(scene.rho_s)!r}\n"
            f"axial_rate = {abs(float(scene.v_prescribed[1]))!r}\nstrain = \"natural\"\n")
    cap_names = ("k1", "k2", "k3", "Delta1")
    truth_params = {k: v for k, v in params.to_dict().items() if cap or k not in cap_names}
    truth = {"parameters": truth_params, "cap_C_used": cap,
             "noise": {"q_kpa": noise_q_kpa, "eps_v": noise_v},
             "seed": seed, "model": model, "noise_model": __doc__.split("Noise: ")[1].split(
                 "\n\n")[0].replace("\n", " ")}
    atomic_write(out / "truth.json", lambda tmp: tmp.write_text(json.dumps(truth, indent=2)))
    fixed = {k: v for k, v in params.to_dict().items() if k not in free and k not in cap_names}
    fixed_toml = "\n".join(f"{k} = {v!r}" for k, v in fixed.items())
    job = (f'[job]\nname = "{out.name}"\nmodel = "{model}"\noutput = "runs/{out.name}"\n'
           f"points = 41\n\n" + "\n".join(tests) +
           f"\n[params]\nfree = {json.dumps(list(free))}\n\n[params.fixed]\n{fixed_toml}\n\n"
           "[sampler]\nchains = 2\nwarmup = 500\nsamples = 500\nseed = 0\n")
    atomic_write(out / "job.toml", lambda tmp: tmp.write_text(job))
    return out
