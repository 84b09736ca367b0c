"""`gsh batch BATCH.toml`: many calibration jobs on Dask distributed.

A batch file lists jobs, each a job file or a job written inline:

    [batch]
    name = "kfs-drained"
    output = "runs/kfs-drained"   # every job's folder and summary.csv go here
    workers = 2                   # optional: default, the machine's cores

    [[jobs]]
    file = "jobs/dense.toml"      # relative to the batch file

    [[jobs]]
    name = "loose"                # inline: the tables of a job file, under jobs
    [jobs.job]
    model = "seed"
    [[jobs.tests]]
    ...

Jobs run on a `LocalCluster` (one single-threaded worker process per core) or on an
existing scheduler (`--scheduler tcp://host:port`). Each job writes `<output>/<name>/`
atomically (`run_job` builds it under `.partial` and renames it when complete), so a rerun
skips completed jobs and resumes interrupted ones from their checkpoints. A failing job
is reported in the summary and does not stop the others.
"""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

from pipeline import cpu_cores
from pipeline.calibration.job import Job, load_job, parse_job
from pipeline.io import UserError, atomic_write, read_text

BATCH_KEYS = {"name", "output", "workers", "description"}
ENTRY_KEYS = {"file", "name", "job", "tests", "params", "sampler", "solver"}


def load_batch(path: str | Path) -> tuple[dict, list[Job]]:
    """Parse a batch file and every job in it; errors name the batch file and the entry."""
    path = Path(path)
    try:
        doc = tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: malformed TOML ({exc})") from None
    unknown = sorted(set(doc) - {"batch", "jobs"})
    if unknown:
        raise UserError(f"{path}: unknown table '{unknown[0]}' (allowed: batch, jobs)")
    meta = doc.get("batch", {})
    bad = sorted(set(meta) - BATCH_KEYS)
    if bad:
        raise UserError(f"{path}: unknown key 'batch.{bad[0]}'")
    entries = doc.get("jobs", [])
    if not isinstance(entries, list) or not entries:
        raise UserError(f"{path}: [[jobs]] must list at least one job")
    if "workers" in meta and (not isinstance(meta["workers"], int) or meta["workers"] < 1):
        raise UserError(f"{path}: key 'batch.workers' must be a positive integer")
    out = Path(meta.get("output", f"runs/{meta.get('name', path.stem)}"))
    jobs: list[Job] = []
    for i, e in enumerate(entries):
        where = f"{path}: jobs[{i}]"
        bad = sorted(set(e) - ENTRY_KEYS)
        if bad:
            raise UserError(f"{where}: unknown key '{bad[0]}'")
        if "file" in e:
            if set(e) - {"file", "name"}:
                raise UserError(f"{where}: a job given by 'file' takes no inline tables")
            f = Path(e["file"])
            job = load_job(f if f.is_absolute() else path.parent / f)
        else:
            inline = {k: v for k, v in e.items() if k != "name"}
            inline.setdefault("job", {})
            inline["job"] = {**inline["job"], "name": e.get("name", inline["job"].get("name"))}
            if inline["job"]["name"] is None:
                raise UserError(f"{where}: an inline job needs a 'name'")
            job = parse_job(inline, path, base=path.parent)
        job.name = e.get("name", job.name)
        job.output = out / job.name
        jobs.append(job)
    names = [j.name for j in jobs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"{path}: job name '{dup[0]}' appears twice (outputs would collide)")
    meta = {**meta, "output": out, "name": meta.get("name", path.stem), "path": path}
    return meta, jobs


def run_one(job: Job) -> dict:
    """One job in a worker: its summary row; exceptions become a failed row."""
    import json

    t0 = time.perf_counter()
    out = Path(job.output)
    row = {"job": job.name, "model": job.model, "tests": len(job.tests),
           "free": ",".join(job.free), "output": str(out)}
    if (out / "diagnostics.json").is_file():
        row["state"] = "skipped (complete)"
    else:
        try:
            from pipeline import compilation_cache
            from pipeline.calibration.infer import run_job

            # a worker is a fresh process: without this it compiles every program cold
            compilation_cache()

            run_job(job, progress=False)
            row["state"] = "done"
        except Exception as exc:  # one failing job must not stop the batch
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return {**row, "state": "failed", "error": f"{type(exc).__name__}: {msg}",
                    "wall_s": time.perf_counter() - t0}
    diag = json.loads((out / "diagnostics.json").read_text())
    fitted = json.loads((out / "params_fitted.json").read_text())
    row.update(wall_s=time.perf_counter() - t0, verdict=diag["verdict"],
               rhat_max=diag["rhat_max"], ess_bulk_min=diag["ess_bulk_min"],
               divergences=diag["divergences"], sampling_s=diag.get("sampling_seconds"))
    for n, v in {**fitted["parameters"], **fitted.get("derived", {})}.items():
        row[f"{n}_median"] = v["median"]
        row[f"{n}_hdi94_lo"], row[f"{n}_hdi94_hi"] = v["hdi94"]
    return row


def run_batch(path: str | Path, scheduler: str | None = None, workers: int | None = None,
              log=print) -> tuple[Path, list[dict]]:
    """Run every job of a batch; returns the summary path and its rows."""
    import pandas as pd
    from distributed import Client, LocalCluster, as_completed

    meta, jobs = load_batch(path)
    out = meta["output"]
    out.mkdir(parents=True, exist_ok=True)
    n = workers or meta.get("workers") or min(cpu_cores(), len(jobs))
    t0 = time.perf_counter()
    cluster = None
    if scheduler:
        client = Client(scheduler)
        where = f"scheduler {scheduler}"
    else:
        # one single-threaded process per job slot: JAX and XLA are not shared across jobs
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        where = f"local cluster, {n} workers"
    log(f"gsh batch {meta['name']}: {len(jobs)} jobs on {where}; outputs in {out}/")
    rows = []
    try:
        futures = {client.submit(run_one, j, key=f"job-{j.name}", pure=False): j for j in jobs}
        for k, fut in enumerate(as_completed(futures), 1):
            job = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # a worker lost, e.g. killed
                row = {"job": job.name, "state": "failed",
                       "error": f"worker lost: {type(exc).__name__}: {exc}"}
            rows.append(row)
            what = (f"verdict {row['verdict'].upper()}" if "verdict" in row
                    else row.get("error", ""))
            log(f"  [{k}/{len(jobs)}] {job.name}: {row['state']}, {what} "
                f"({row.get('wall_s', float('nan')):.0f} s)", flush=True)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    order = {j.name: i for i, j in enumerate(jobs)}
    rows.sort(key=lambda r: order[r["job"]])
    df = pd.DataFrame(rows)
    summary = out / "summary.csv"
    atomic_write(summary, lambda tmp: df.to_csv(tmp, index=False))
    failed = sum(r["state"] == "failed" for r in rows)
    log(f"gsh batch: {len(rows) - failed} of {len(rows)} jobs complete, {failed} failed, in "
        f"{time.perf_counter() - t0:.0f} s; wrote {summary}")
    cols = [c for c in ("job", "state", "verdict", "wall_s", "rhat_max", "ess_bulk_min",
                        "divergences") if c in df]
    log(df[cols].to_string(index=False))
    return summary, rows
