"""`gsh export RUN_DIR --format json|csv|hdf5|netcdf`: fitted parameters for other programs.

- `json`: `{"parameters": {name: {"value", "unit", "mean", "sd", "hdi94": [lo, hi],
  "constrained_by_data"}}, "derived": {...}, "fixed": {name: value}, "model", "verdict",
  "source"}`; `value` is the posterior median, in SI units and the canonical names of
  DESIGN.md section 5; with `fixed` it is a complete parameter set.
- `csv`: the same, one row per parameter (`name, unit, value, mean, sd, hdi94_lo,
  hdi94_hi, constrained_by_data, kind`, kind free, derived or fixed); for a batch folder
  (with `summary.csv`), one row per job and parameter, with a `job` column.
- `hdf5`: the full posterior. Layout: `/posterior/<name>`, float64 `(chain, draw)`, attribute
  `unit`; `/summary`, one compound row per free or derived parameter (`name, unit, value,
  mean, sd, hdi94_lo, hdi94_hi`); root attributes
  `model`, `verdict`, `source`, `layout`.
- `netcdf`: the ArviZ InferenceData (posterior, log-likelihood, sample stats, observed
  data), as written by `az.to_netcdf`.

The output is written atomically; the default name is `<RUN_DIR>/export.<ext>`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.io import UserError, atomic_write, shown_path

FORMATS = {"json": "json", "csv": "csv", "hdf5": "h5", "netcdf": "nc"}
LAYOUT = "gsh-posterior-1"


def _read_run(run: Path) -> tuple[dict, dict]:
    for f in ("params_fitted.json", "diagnostics.json"):
        if not (run / f).is_file():
            raise UserError(f"{run}: not a completed run folder (no {f})")
    return (json.loads((run / "params_fitted.json").read_text()),
            json.loads((run / "diagnostics.json").read_text()))


def fitted_table(run: Path):
    """One row per parameter (free and derived) of a completed run."""
    import pandas as pd

    fitted, _ = _read_run(run)
    rows = []
    for kind in ("parameters", "derived"):
        for name, v in fitted.get(kind, {}).items():
            rows.append({"name": name, "unit": v["unit"], "value": v["median"],
                         "mean": v.get("mean", np.nan), "sd": v.get("sd", np.nan),
                         "hdi94_lo": v["hdi94"][0], "hdi94_hi": v["hdi94"][1],
                         "constrained_by_data": bool(v.get("constrained_by_data", True)),
                         "kind": "free" if kind == "parameters" else "derived"})
    from models.families import MODELS, registry

    model = fitted.get("provenance", {}).get("model")
    REGISTRY = registry(model if model in MODELS else "seed")
    for name, value in fitted.get("fixed", {}).items():
        rows.append({"name": name, "unit": REGISTRY[name].unit if name in REGISTRY else "",
                     "value": value, "mean": np.nan, "sd": np.nan, "hdi94_lo": np.nan,
                     "hdi94_hi": np.nan, "constrained_by_data": False, "kind": "fixed"})
    return pd.DataFrame(rows)


def export_json(run: Path) -> dict:
    fitted, diag = _read_run(run)
    df = fitted_table(run)
    doc = {"source": shown_path(run), "model": fitted.get("provenance", {}).get("model"),
           "verdict": diag["verdict"],
           "fixed": {k: float(v) for k, v in fitted.get("fixed", {}).items()}}
    for kind, key in (("free", "parameters"), ("derived", "derived")):
        doc[key] = {r["name"]: {"value": r["value"], "unit": r["unit"], "mean": r["mean"],
                                "sd": r["sd"], "hdi94": [r["hdi94_lo"], r["hdi94_hi"]],
                                "constrained_by_data": r["constrained_by_data"]}
                    for r in df[df.kind == kind].to_dict("records")}
    return doc


def export(run: str | Path, fmt: str, out: str | Path | None = None) -> Path:
    """Write the export of `run` (a run folder, or a batch folder for json/csv)."""
    run = Path(run)
    if fmt not in FORMATS:
        raise UserError(f"unknown format '{fmt}' (choose from {', '.join(FORMATS)})")
    if not run.is_dir():
        raise UserError(f"{run}: no such run folder")
    dest = Path(out) if out else run / f"export.{FORMATS[fmt]}"
    if (run / "summary.csv").is_file() and not (run / "params_fitted.json").is_file():
        return _export_batch(run, fmt, dest)
    if fmt == "json":
        doc = export_json(run)
        atomic_write(dest, lambda tmp: Path(tmp).write_text(json.dumps(doc, indent=2)))
    elif fmt == "csv":
        df = fitted_table(run)
        atomic_write(dest, lambda tmp: df.to_csv(tmp, index=False))
    elif fmt == "hdf5":
        _write_hdf5(run, dest)
    else:
        import arviz as az

        _read_run(run)
        idata = az.from_netcdf(str(run / "posterior.nc"))
        atomic_write(dest, lambda tmp: idata.to_netcdf(str(tmp)))
    return dest


def _write_hdf5(run: Path, dest: Path) -> None:
    import arviz as az
    import h5py

    fitted, diag = _read_run(run)
    df = fitted_table(run)
    post = az.from_netcdf(str(run / "posterior.nc")).posterior
    units = dict(zip(df.name, df.unit, strict=True))

    def write(tmp):
        with h5py.File(tmp, "w") as f:
            f.attrs.update(model=str(fitted.get("provenance", {}).get("model")),
                           verdict=diag["verdict"], source=shown_path(run), layout=LAYOUT)
            g = f.create_group("posterior")
            for name in df.name[df.kind == "free"]:
                d = g.create_dataset(name, data=np.asarray(post[name].values, np.float64))
                d.attrs["unit"] = units[name]
                d.attrs["dims"] = "chain,draw"
            free = df[df.kind != "fixed"]
            rec = np.array([tuple(r) for r in free[["name", "unit", "value", "mean", "sd",
                                                  "hdi94_lo", "hdi94_hi"]].itertuples(
                                                      index=False)],
                           dtype=[("name", h5py.string_dtype()), ("unit", h5py.string_dtype()),
                                  ("value", "f8"), ("mean", "f8"), ("sd", "f8"),
                                  ("hdi94_lo", "f8"), ("hdi94_hi", "f8")])
            f.create_dataset("summary", data=rec)

    atomic_write(dest, write)


def read_hdf5(path: str | Path) -> dict:
    """Read an HDF5 export back: `{"posterior": {name: (chain, draw) array}, "units",
    "summary": DataFrame, "attrs"}` (the documented layout, for other programs)."""
    import h5py
    import pandas as pd

    with h5py.File(path, "r") as f:
        post = {k: f["posterior"][k][()] for k in f["posterior"]}
        units = {k: f["posterior"][k].attrs["unit"] for k in f["posterior"]}
        s = f["summary"][()]
        summary = pd.DataFrame({n: s[n] for n in s.dtype.names})
        for n in ("name", "unit"):  # h5py returns variable-length strings as bytes
            summary[n] = [x.decode() if isinstance(x, bytes) else x for x in s[n]]
        return {"posterior": post, "units": units, "summary": summary, "attrs": dict(f.attrs)}


def _export_batch(run: Path, fmt: str, dest: Path) -> Path:
    """A batch folder: one table of every completed job's parameters."""
    import pandas as pd

    if fmt not in ("json", "csv"):
        raise UserError(f"{run}: a batch folder exports as json or csv (per-job hdf5 and "
                        "netcdf: export each job's folder)")
    summary = pd.read_csv(run / "summary.csv")
    tables = []
    for _, r in summary.iterrows():
        job_dir = run / str(r["job"])
        if (job_dir / "params_fitted.json").is_file():
            t = fitted_table(job_dir)
            t.insert(0, "job", r["job"])
            tables.append(t)
    if not tables:
        raise UserError(f"{run}: no completed job in the batch")
    df = pd.concat(tables, ignore_index=True)
    if fmt == "csv":
        atomic_write(dest, lambda tmp: df.to_csv(tmp, index=False))
    else:
        doc = {job: export_json(run / job) for job in dict.fromkeys(df.job)}
        atomic_write(dest, lambda tmp: Path(tmp).write_text(json.dumps(doc, indent=2)))
    return dest
