"""Calibration job files (`gsh infer JOB.toml`): parsing and validation.

The keys, their defaults and meanings are those of `pipeline.schema.JOB` (rendered into
`docs/inputs.md`). Every problem raises `UserError` naming the job file and the key.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from models.families import MODELS, registry
from models.integrate import SOLVERS
from models.likelihood import NOISE_SCALES, YIELD_EDGES
from pipeline.io import UserError, read_text
from pipeline.schema import JOB, SCENE_KINDS, default, keys

DEFAULT_JOB = Path(__file__).resolve().parents[2] / "data/jobs/synthetic-drained/job.toml"

JOB_KEYS, TEST_KEYS, PARAM_KEYS = keys("job"), keys("tests"), keys("params")
SAMPLER_KEYS, SOLVER_KEYS, PRIOR_KEYS = keys("sampler"), keys("solver"), keys("priors")


@dataclass
class TestSpec:
    """One measured curve of a job and its test metadata (soil-mechanics units)."""

    file: Path
    kind: str
    p0_kpa: float
    e0: float
    rho_s: float = default("tests", "rho_s")
    axial_rate: float = default("tests", "axial_rate")
    strain: str = default("tests", "strain")
    direction: str = default("tests", "direction")
    name: str = ""
    group: str | None = None  # the test's group in an HDF5 store (file *.h5, *.hdf5)


@dataclass
class Job:
    path: Path
    name: str
    model: str
    output: Path
    tests: list[TestSpec]  # the curves of the likelihood
    free: list[str]
    fixed: dict[str, float]
    priors: dict[str, dict[str, float]]
    points: int = default("job", "points")
    noise: str = default("job", "noise")
    noise_scale: str = default("job", "noise_scale")
    yield_edge: str = default("job", "yield_edge")
    yield_hold_from: float = default("job", "yield_hold_from")
    sampler: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)  # overrides of the scene defaults
    source: str = ""  # the parsed document, canonical: what a checkpoint must match
    holdout: list[TestSpec] = field(default_factory=list)  # predicted and scored, not fitted

    def setting(self, name: str):
        """A `[sampler]` value, or its default in `pipeline.schema` (None: computed)."""
        return self.sampler.get(name, default("sampler", name))

    @property
    def chains(self) -> int:
        return int(self.setting("chains"))

    @property
    def warmup(self) -> int:
        return int(self.setting("warmup"))

    @property
    def samples(self) -> int:
        return int(self.setting("samples"))

    @property
    def seed(self) -> int:
        return int(self.setting("seed"))


def _check_keys(where: str, table: dict, allowed: set[str], path: Path) -> None:
    if not isinstance(table, dict):
        raise UserError(f"{path}: [{where}] must be a table")
    bad = sorted(set(table) - allowed)
    if bad:
        raise UserError(f"{path}: unknown key '{where}.{bad[0]}' "
                        f"(known: {', '.join(sorted(allowed))})")


def _num(path: Path, key: str, value: Any, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UserError(f"{path}: key '{key}' must be a number, got {value!r}")
    if positive and not value > 0:
        raise UserError(f"{path}: key '{key}' must be positive, got {value}")
    return float(value)


def _choice(path: Path, table: dict, key: str, choices: tuple[str, ...]) -> str:
    value = table.get(key, default("job", key))
    if value not in choices:
        raise UserError(f"{path}: key 'job.{key}' must be one of {', '.join(choices)}, "
                        f"not {value!r}")
    return value


def load_job(path: str | Path, output: str | Path | None = None) -> Job:
    """Parse and check a job file; relative data paths are taken from the job's folder."""
    path = Path(path)
    text = read_text(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: malformed TOML ({exc})") from None
    return parse_job(doc, path, output)


def parse_job(doc: dict, path: Path, output: str | Path | None = None,
              base: Path | None = None) -> Job:
    """Check a parsed job document; `path` names it in errors (a job file, or the batch
    file holding it inline), `base` resolves relative data paths (default: its folder)."""
    _check_keys("top level", doc, set(JOB) - {"priors"}, path)
    for key in ("job", "tests", "params"):
        if key not in doc:
            raise UserError(f"{path}: missing [{key}]" if key != "tests"
                            else f"{path}: missing [[tests]]")
    j = doc["job"]
    _check_keys("job", j, JOB_KEYS, path)
    model = j.get("model", default("job", "model"))
    if model not in MODELS:
        raise UserError(f"{path}: key 'job.model' = {model!r} is not one of "
                        f"{', '.join(MODELS)}")
    known = registry(model)
    noise, noise_scale, yield_edge = (_choice(path, j, k, c) for k, c in (
        ("noise", ("gaussian", "student")), ("noise_scale", NOISE_SCALES),
        ("yield_edge", YIELD_EDGES)))
    hold_from = _num(path, "job.yield_hold_from",
                     j.get("yield_hold_from", default("job", "yield_hold_from")), positive=False)
    if not 0 <= hold_from < 1:
        raise UserError(f"{path}: key 'job.yield_hold_from' must lie in [0, 1), got {hold_from}")
    if "yield_hold_from" in j and yield_edge != "plastic":
        raise UserError(f"{path}: key 'job.yield_hold_from' needs yield_edge = \"plastic\" "
                        f"(a rejected yield is never held)")
    points = j.get("points", default("job", "points"))
    if not isinstance(points, int) or points < 5:
        raise UserError(f"{path}: key 'job.points' must be an integer >= 5")
    base = path.parent if base is None else base
    tests: list[TestSpec] = []
    holdout: list[TestSpec] = []
    if not isinstance(doc["tests"], list) or not doc["tests"]:
        raise UserError(f"{path}: [[tests]] must list at least one test")
    for i, t in enumerate(doc["tests"]):
        where = f"tests[{i}]"
        _check_keys(where, t, TEST_KEYS, path)
        for key in (k.name for k in JOB["tests"] if k.required):
            if key not in t:
                raise UserError(f"{path}: missing key '{where}.{key}'")
        if t["kind"] not in SCENE_KINDS:
            raise UserError(f"{path}: key '{where}.kind' = {t['kind']!r} is not a monotonic "
                            f"scene ({', '.join(SCENE_KINDS)})")
        if not isinstance(t.get("holdout", False), bool):
            raise UserError(f"{path}: key '{where}.holdout' must be true or false")
        if t.get("strain", default("tests", "strain")) not in ("natural", "engineering"):
            raise UserError(f"{path}: key '{where}.strain' must be 'natural' or 'engineering'")
        f = Path(t["file"])
        (holdout if t.get("holdout", False) else tests).append(TestSpec(
            file=f if f.is_absolute() else base / f, kind=t["kind"],
            p0_kpa=_num(path, f"{where}.p0_kpa", t["p0_kpa"]),
            e0=_num(path, f"{where}.e0", t["e0"]),
            rho_s=_num(path, f"{where}.rho_s", t.get("rho_s", TestSpec.rho_s)),
            axial_rate=_num(path, f"{where}.axial_rate", t.get("axial_rate", TestSpec.axial_rate)),
            strain=t.get("strain", TestSpec.strain),
            direction=t.get("direction", TestSpec.direction),
            name=t.get("name", t.get("group", f.stem)), group=t.get("group")))
    if not tests:
        raise UserError(f"{path}: every test is 'holdout'; at least one must be fitted")
    prm = doc["params"]
    _check_keys("params", prm, PARAM_KEYS, path)
    free = prm.get("free", [])
    if not isinstance(free, list) or not free or not all(isinstance(x, str) for x in free):
        raise UserError(f"{path}: key 'params.free' must be a non-empty list of names")
    for name in free:
        if name not in known:
            raise UserError(f"{path}: key 'params.free' names unknown parameter '{name}' "
                            f"(model '{model}' has {', '.join(known)})")
    fixed = prm.get("fixed", {})
    _check_keys("params.fixed", fixed, set(known), path)
    both = sorted(set(free) & set(fixed))
    if both:
        raise UserError(f"{path}: parameter '{both[0]}' is both free and fixed")
    priors = prm.get("priors", {})
    _check_keys("params.priors", priors, set(free), path)
    for name, pr in priors.items():
        _check_keys(f"params.priors.{name}", pr, PRIOR_KEYS, path)
        if "scale" in pr:
            _num(path, f"params.priors.{name}.scale", pr["scale"])
    sampler = doc.get("sampler", {})
    _check_keys("sampler", sampler, SAMPLER_KEYS, path)
    for key in ("chains", "warmup", "samples"):
        if key in sampler and (not isinstance(sampler[key], int) or sampler[key] < 1):
            raise UserError(f"{path}: key 'sampler.{key}' must be a positive integer")
    if "divergence_replays" in sampler and (not isinstance(sampler["divergence_replays"], int)
                                            or sampler["divergence_replays"] < 0):
        raise UserError(f"{path}: key 'sampler.divergence_replays' must be an integer >= 0")
    if "stuck_divergent" in sampler and not 0 < _num(
            path, "sampler.stuck_divergent", sampler["stuck_divergent"]) <= 1:
        raise UserError(f"{path}: key 'sampler.stuck_divergent' must lie in (0, 1]")
    solver = doc.get("solver", {})
    _check_keys("solver", solver, SOLVER_KEYS, path)
    if "name" in solver and solver["name"] not in SOLVERS:
        raise UserError(f"{path}: key 'solver.name' = {solver['name']!r} is not one of "
                        f"{', '.join(SOLVERS)}")
    if "rtol" in solver and not 0 < _num(path, "solver.rtol", solver["rtol"]) < 1:
        raise UserError(f"{path}: key 'solver.rtol' must lie in (0, 1)")
    if "substeps" in solver and (not isinstance(solver["substeps"], int)
                                 or solver["substeps"] < 1):
        raise UserError(f"{path}: key 'solver.substeps' must be a positive integer")
    out = Path(output) if output else Path(j.get("output", f"runs/{j.get('name', path.stem)}"))
    return Job(path=path, name=j.get("name", path.stem), model=model, output=out,
               tests=tests, free=list(free), fixed={k: float(v) for k, v in fixed.items()},
               priors=priors, points=points, noise=noise, noise_scale=noise_scale,
               yield_edge=yield_edge, yield_hold_from=hold_from, sampler=sampler,
               solver=solver,
               source=json.dumps(doc, sort_keys=True, default=str), holdout=holdout)
