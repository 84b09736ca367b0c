"""`gsh job init TESTS.csv --model NAME --out JOB.toml`: a complete job from a table of tests.

The table has one row per test (columns `pipeline.schema.TEST_TABLE`); the job written
names every key a user may want to change, with a comment saying what it means, and the
model's free parameters with their priors. The bundled KFS jobs are written by the same
function (`pipeline.studies.literature.write_jobs`), so there is one job writer.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pipeline.io import UserError
from pipeline.schema import JOB, TEST_TABLE, default


# The free parameters a calibration of each model starts from, the priors that differ
# from "registry default, registered scale in the sampling coordinate", and the fixed
# values: each GSH variant registers its own (models.variants). `alpha` stays fixed
# there: element tests see `B0` and `alpha` only through `K = B0 (1-alpha)^(5/2)`
# (tests/test_facts.py), so freeing both adds a direction the data cannot see.
# Hypoplasticity: all eight of its parameters are free; the index void ratios and the
# critical friction angle are measured, so their priors are narrow (a few per cent) but
# not fixed; h_s, n, alpha, beta have wide priors around middle values for quartz sands.
# `e_d0` is sampled below the densest test's e0 exp((3 p0/h_s)^n) (models.likelihood): its
# scale 0.6 gives the KFS jobs' priors the lower 3 % quantile (0.53-0.57) that
# `logit(e_d0/e_c0)` at 0.3 gave, which had put 13-19 % of its mass above that bound.
def _tables() -> tuple[dict, dict, dict]:
    from models.families import HYPOPLASTIC
    from models.variants import VARIANTS

    free = {n: list(v.free) for n, v in VARIANTS.items()}
    priors = {n: dict(v.priors) for n, v in VARIANTS.items()}
    fixed = {n: dict(v.fixed) for n, v in VARIANTS.items()}
    free[HYPOPLASTIC] = ["phi_c", "h_s", "n", "e_d0", "e_c0", "e_i0", "alpha", "beta"]
    priors[HYPOPLASTIC] = {
        "phi_c": {"scale": 0.05}, "h_s": {"scale": 1.0}, "n": {"scale": 0.3},
        "e_d0": {"scale": 0.6}, "e_c0": {"scale": 0.05}, "e_i0": {"scale": 0.5},
        "alpha": {"scale": 0.5}, "beta": {"scale": 0.5}}
    fixed[HYPOPLASTIC] = {}
    return free, priors, fixed


FREE, PRIORS, FIXED = _tables()
E_I0_PER_E_C0 = 1.15  # Herle & Gudehus' rule for e_i0 when only e_max is known
# the [sampler] keys a written job states even at their defaults
SAMPLER_WRITTEN = {k: default("sampler", k) for k in ("chains", "warmup", "samples", "seed")}


def index_values(model: str, rho_s: float, e_min: float, e_max: float
                 ) -> tuple[dict[str, float], dict[str, float]]:
    """`(fixed, prior centres)` from a sand's index void ratios: GSH's packing densities
    (prior centres where the model samples them, else fixed), or hypoplasticity's
    `e_d0 = e_min`, `e_c0 = e_max`, `e_i0 = 1.15 e_max` (prior centres)."""
    from models.families import is_hypoplastic

    if is_hypoplastic(model):
        return {}, {"e_d0": e_min, "e_c0": e_max, "e_i0": round(E_I0_PER_E_C0 * e_max, 4)}
    packing = {"rho_cp": round(rho_s / (1 + e_min), 1), "rho_lp": round(rho_s / (1 + e_max), 1)}
    free = FREE.get(model, [])
    return ({k: v for k, v in packing.items() if k not in free},
            {k: v for k, v in packing.items() if k in free})


@dataclass
class JobTemplate:
    """What a job file says beyond its tests."""

    name: str
    model: str
    output: str
    points: int = default("job", "points")
    # measured curves at several pressures: each test's stress noise relative to its level
    noise_scale: str = "stress"
    yield_edge: str | None = None  # None: not written (the schema's default)
    yield_hold_from: float | None = None  # None: not written (the schema's default)
    description: str = ""
    fixed: dict[str, float] = field(default_factory=dict)
    prior_loc: dict[str, float] = field(default_factory=dict)  # centres beside the defaults
    free: tuple[str, ...] | None = None  # None: the model's registered free parameters
    sampler: dict[str, int | float] = field(default_factory=lambda: dict(SAMPLER_WRITTEN))
    solver: dict[str, str | int | float] = field(default_factory=dict)  # `[solver]`, if any
    header: str = ""


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v)) if isinstance(v, float) else repr(v)


def _meaning(section: str, name: str) -> str:
    return next(k.meaning for k in JOB[section] if k.name == name)


def job_text(tpl: JobTemplate, tests: list[dict]) -> str:
    """A commented job file; `tests` are dicts of `[[tests]]` keys (paths as written)."""
    from models.families import registry

    if tpl.model not in FREE:
        raise UserError(f"unknown model '{tpl.model}' (choose from {', '.join(FREE)})")
    REGISTRY = registry(tpl.model)
    c = "" if not tpl.header else f"# {tpl.header}\n"
    lines = [c + "# A calibration job: `gsh infer` this file. Every key is described in "
             "docs/inputs.md.", "[job]",
             f"name = {_toml(tpl.name)}",
             f"model = {_toml(tpl.model)}  # {', '.join(FREE)}",
             f"output = {_toml(tpl.output)}  # relative to where gsh runs",
             f"points = {tpl.points}  # {_meaning('job', 'points')}",
             f"noise_scale = {_toml(tpl.noise_scale)}  # {_meaning('job', 'noise_scale')}"]
    if tpl.yield_edge is not None:
        lines.append(f"yield_edge = {_toml(tpl.yield_edge)}  # {_meaning('job', 'yield_edge')}")
    if tpl.yield_hold_from is not None:
        lines.append(f"yield_hold_from = {_toml(float(tpl.yield_hold_from))}  # "
                     f"{_meaning('job', 'yield_hold_from')}")
    if tpl.description:
        lines.append(f"description = {_toml(tpl.description)}")
    lines.append("")
    for t in tests:
        lines.append("[[tests]]")
        for k in TEST_TABLE:
            if t.get(k.name) is not None and not (k.name == "holdout" and not t[k.name]):
                lines.append(f"{k.name} = {_toml(t[k.name])}")
        lines.append("")
    free = list(tpl.free) if tpl.free is not None else FREE[tpl.model]
    where = "models/hypoplastic.py" if tpl.model == "hypoplastic" else "models/params.py"
    lines += ["[params]", "# calibrated; the others are fixed below or take their registry "
              f"defaults ({where})", f"free = {json.dumps(free)}", "",
              "[params.fixed]  # SI units"]
    fixed = {**FIXED[tpl.model], **tpl.fixed}
    for k, v in fixed.items():
        lines.append(f"{k} = {_toml(float(v))}  # [{REGISTRY[k].unit}] {REGISTRY[k].doc}")
    for n in free:
        pr = PRIORS[tpl.model].get(n, {})
        loc = prior_median(tpl.model, n, tpl.prior_loc)
        lines += ["", f"[params.priors.{n}]  # {REGISTRY[n].doc}",
                  f"loc = {_toml(loc)}  # prior median [{REGISTRY[n].unit}]",
                  f"scale = {_toml(float(pr.get('scale', REGISTRY[n].prior_scale)))}  "
                  "# sd in the sampling coordinate (docs/inputs.md)"]
    lines += ["", "[sampler]  # pass needs max r-hat <= 1.01, bulk ESS >= 400, no divergences"]
    lines += [f"{k} = {_toml(v)}  # {_meaning('sampler', k)}" for k, v in tpl.sampler.items()]
    if tpl.solver:
        lines += ["", "[solver]  # overrides each scene's default solver settings"]
        lines += [f"{k} = {_toml(v)}  # {_meaning('solver', k)}" for k, v in tpl.solver.items()]
    return "\n".join(lines) + "\n"


def read_test_table(path: Path) -> list[dict]:
    """Rows of a table of tests, checked; `UserError` names the table, row and column."""
    from pipeline.data.curves import load_curve
    from pipeline.schema import required_columns

    if not path.is_file():
        raise UserError(f"{path}: file not found")
    try:
        df = pd.read_csv(path, comment="#", dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot parse CSV ({exc})") from None
    known = {k.name: k for k in TEST_TABLE}
    bad = [c for c in df.columns if c.strip() not in known]
    if bad:
        raise UserError(f"{path}: unknown column '{bad[0]}' (known: {', '.join(known)})")
    df.columns = [c.strip() for c in df.columns]
    for k in TEST_TABLE:
        if k.required and k.name not in df.columns:
            raise UserError(f"{path}: missing column '{k.name}'")
    if df.empty:
        raise UserError(f"{path}: no tests listed")
    rows, names = [], set()
    for i, raw in df.iterrows():
        where = f"{path}: row {i + 2}"
        row: dict = {}
        for col, cell in raw.items():
            k, cell = known[col], cell.strip()
            if cell == "":
                if k.required:
                    raise UserError(f"{where}: column '{col}' is empty")
                continue
            if k.type == "number":
                try:
                    x = float(cell)
                except ValueError:
                    raise UserError(f"{where}: column '{col}' must be a number, got {cell!r}"
                                    ) from None
                if not (math.isfinite(x) and x > 0):
                    raise UserError(f"{where}: column '{col}' must be positive, got {cell}")
                row[col] = x
            elif k.type == "boolean":
                if cell.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise UserError(f"{where}: column '{col}' must be true or false")
                row[col] = cell.lower() in ("true", "1", "yes")
            else:
                if k.choices and cell not in k.choices:
                    raise UserError(f"{where}: column '{col}' = {cell!r} is not one of "
                                    f"{', '.join(k.choices)}")
                row[col] = cell
        if row["name"] in names:
            raise UserError(f"{where}: test name '{row['name']}' repeats")
        names.add(row["name"])
        f = Path(row["file"])
        f = f if f.is_absolute() else path.parent / f
        curve = load_curve(f, row.get("strain", default("tests", "strain")))
        missing = [c for c in required_columns(row["kind"]) if c not in curve]
        if missing:
            raise UserError(f"{where}: {f} lacks column '{missing[0]}', which a "
                            f"{row['kind']} test needs (docs/inputs.md)")
        row["_path"] = f
        rows.append(row)
    if all(r.get("holdout", False) for r in rows):
        raise UserError(f"{path}: every test is a holdout; at least one must be fitted")
    return rows


def _number(label: str, v: str | float, message: str = "not a number") -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise UserError(f"{label}: {message}") from None


def _section_settings(section: str, given: dict[str, str | float]) -> dict:
    """`--sampler` / `--solver` KEY=VALUE pairs checked against the schema's `[section]`
    keys: their names, types (integer, number, string) and choices."""
    out: dict[str, str | int | float] = {}
    for k, v in given.items():
        key = next((s for s in JOB[section] if s.name == k), None)
        if key is None:
            raise UserError(f"--{section} {k}: unknown key (known: "
                            f"{', '.join(s.name for s in JOB[section])})")
        if key.type == "string":
            if key.choices and v not in key.choices:
                raise UserError(f"--{section} {k}={v}: one of {', '.join(key.choices)}")
            out[k] = str(v)
            continue
        x = _number(f"--{section} {k}={v}", v)
        if key.type == "integer" and x != int(x):
            raise UserError(f"--{section} {k}={v}: must be an integer")
        out[k] = int(x) if key.type == "integer" else x
    return out


def prior_median(model: str, name: str, prior_loc: dict[str, float]) -> float:
    """The prior median a job of `model` gives the free parameter `name` (`prior_loc`:
    centres that differ from the model's registered ones)."""
    from models.families import registry

    return float(prior_loc.get(name, PRIORS[model].get(name, {}).get(
        "loc", registry(model)[name].default)))


def init_job(table: str | Path, model: str, out: str | Path, name: str | None = None,
             e_min: float | None = None, e_max: float | None = None,
             force: bool = False, fix: dict[str, str | float | None] | None = None,
             sampler: dict[str, str | float] | None = None,
             prior: dict[str, str | float] | None = None,
             solver: dict[str, str | float] | None = None) -> Path:
    """Write a job for the tests of `table` to `out` and return its path.

    `e_min`, `e_max` (index void ratios of the sand) set `rho_cp = rho_s/(1+e_min)` and
    `rho_lp = rho_s/(1+e_max)`; without them the registry's densities are used, and a test
    whose `e0` lies outside them is refused with the remedy. `fix` takes free parameters
    out of the calibration, each at the value given or, for `None`, at its prior median
    (what a report's "not constrained by the data" suggests); `sampler` overrides
    `[sampler]` keys; `prior` moves free parameters' prior centres (in their registered
    units, e.g. another sand's measured `phi_c` in degrees), their widths kept; `solver`
    writes a `[solver]` table (e.g. more RK4 substeps where a step is `stiff`).
    """
    from models import families
    from models.scenes import check_initial_state, make_scene

    table, out = Path(table), Path(out)
    if out.exists() and not force:
        raise UserError(f"{out}: exists (use --force to overwrite)")
    if model not in FREE:
        raise UserError(f"unknown model '{model}' (choose from {', '.join(FREE)})")
    rows = read_test_table(table)
    rho_s = {r.get("rho_s", default("tests", "rho_s")) for r in rows}
    fixed: dict[str, float] = {}
    prior_loc: dict[str, float] = {}
    if (e_min is None) != (e_max is None):
        raise UserError("--e-min and --e-max go together (the sand's index void ratios)")
    if e_min is not None:
        if not 0 < e_min < e_max:
            raise UserError(f"--e-min {e_min} must be positive and below --e-max {e_max}")
        if len(rho_s) > 1:
            raise UserError(f"{table}: tests of different rho_s ({sorted(rho_s)}) share one "
                            "sand's index densities")
        fixed, prior_loc = index_values(model, rho_s.pop(), e_min, e_max)
    free = list(FREE[model])
    for n, v in (fix or {}).items():
        if n not in free:
            raise UserError(f"--fix {n}: not a free parameter of {model} (free: "
                            f"{', '.join(FREE[model])})")
        free.remove(n)
        fixed[n] = (prior_median(model, n, prior_loc) if v is None
                    else _number(f"--fix {n}={v}", v, "the value is not a number"))
        prior_loc.pop(n, None)
    if not free:
        raise UserError(f"--fix: every free parameter of {model} is fixed; nothing to "
                        "calibrate")
    for n, v in (prior or {}).items():
        if n not in free:
            raise UserError(f"--prior {n}: not a free parameter of this job (free: "
                            f"{', '.join(free)})")
        prior_loc[n] = _number(f"--prior {n}={v}", v, "the prior centre is not a number")
    settings = {**SAMPLER_WRITTEN, **_section_settings("sampler", sampler or {})}
    solver_settings = _section_settings("solver", solver or {})
    try:
        params = families.make(model, {**FIXED[model], **fixed, **prior_loc})
    except ValueError as exc:
        raise UserError(f"the prior centres (--e-min/--e-max, --prior): {exc}") from None
    for r in rows:
        scene = make_scene(r["kind"], r["p0_kpa"], r["e0"],
                           rho_s=r.get("rho_s", default("tests", "rho_s")), model=model)
        try:
            check_initial_state(params, scene)
        except ValueError as exc:
            raise UserError(f"{table}: test '{r['name']}': {exc}; give the sand's index void "
                            "ratios with --e-min and --e-max") from None
    name = name or (out.stem if out.stem != "job" else out.parent.name)
    base = out.parent.resolve()
    tests = []
    for r in rows:
        t = {k: v for k, v in r.items() if not k.startswith("_")}
        t["file"] = Path(os.path.relpath(r["_path"].resolve(), base)).as_posix()
        tests.append(t)
    tpl = JobTemplate(name=name, model=model, output=f"runs/{name}", fixed=fixed,
                      prior_loc=prior_loc, free=tuple(free), sampler=settings,
                      solver=solver_settings,
                      header=f"written by gsh job init from {table.name}")
    text = job_text(tpl, tests)
    from pipeline.calibration.job import load_job
    from pipeline.io import atomic_write

    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: tmp.write_text(text))
    try:
        load_job(out)  # what was written must parse as written
    except UserError:
        out.unlink()
        raise
    return out
