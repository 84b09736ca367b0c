"""Files in and out: scene and parameter JSON, curve CSV. Conversions happen here only.

Every problem with a user's file raises `UserError` with one line naming the file and the
key; outputs are written atomically (a temporary file renamed into place), so a failed
run leaves no partial file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import models
from models.params import ParamError, energy_terms
from models.scenes import KINDS, Scene, check_initial_state, make_scene
from pipeline.schema import SCENE


class UserError(Exception):
    """A problem with the user's input; the CLI prints it as one line and exits non-zero."""


_TYPES = {"number": float, "integer": int, "string": str, "table": dict, "boolean": bool}
SCENE_KEYS = {k.name: _TYPES[k.type] for k in SCENE}  # docs/inputs.md, "Scene files"
TERMS_KEYS = {"Tg": str, "P_T": bool, "viscous": bool}
REQUIRED_SCENE_KEYS = tuple(k.name for k in SCENE if k.required)


def read_text(path: str | Path) -> str:
    """The text of a user's file, or `UserError` naming the file (missing, unreadable)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: file not found")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None


def read_json(path: str | Path) -> dict[str, Any]:
    """A JSON object from `path`, or `UserError` naming the file and the problem."""
    path = Path(path)
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a JSON object of keys")
    return data


def _typed(path: Path, key: str, value: Any, typ: type) -> Any:
    if typ is float and isinstance(value, int | float) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise UserError(f"{path}: key '{key}' must be finite, got {value}")
        return float(value)
    if typ is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, typ) and (typ is not int or not isinstance(value, bool)):
        return value
    raise UserError(f"{path}: key '{key}' must be {typ.__name__}, got {value!r}")


def scene_from_dict(
    data: dict[str, Any], source: str | Path = "scene", model: str = "seed",
    energy: Mapping[str, bool] | None = None,
) -> Scene:
    """Build a `Scene` from the scene keys of docs/inputs.md (soil-mechanics units and signs);
    `energy`: the energy's terms the parameters need (`load_params`), else neither."""
    path = Path(source)
    unknown = sorted(set(data) - set(SCENE_KEYS))
    if unknown:
        raise UserError(f"{path}: unknown key '{unknown[0]}' (known: {', '.join(SCENE_KEYS)})")
    for key in REQUIRED_SCENE_KEYS:
        if key not in data:
            raise UserError(f"{path}: missing key '{key}'")
    kw = {k: _typed(path, k, v, SCENE_KEYS[k]) for k, v in data.items()}
    if kw["kind"] not in KINDS:
        raise UserError(f"{path}: key 'kind' = {kw['kind']!r} is not one of {', '.join(KINDS)}")
    base = models.DEFAULT_TERMS[kw["kind"]]
    overrides = dict(kw.pop("terms", {}))
    bad = sorted(set(overrides) - set(TERMS_KEYS))
    if bad:
        raise UserError(f"{path}: unknown key 'terms.{bad[0]}' (known: {', '.join(TERMS_KEYS)})")
    for k, v in overrides.items():
        _typed(path, f"terms.{k}", v, TERMS_KEYS[k])
    if "Tg" in kw:
        overrides["Tg"] = kw.pop("Tg")
    if overrides.get("Tg", "stationary") not in ("dynamic", "stationary"):
        raise UserError(f"{path}: key 'Tg' must be 'dynamic' or 'stationary'")
    terms = replace(base, **overrides, model=model, **(energy or {}))
    kw.pop("name", None)
    kw.pop("description", None)
    try:
        return make_scene(terms=terms, **kw)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None


def load_params(path: str | Path,
                model: str = "seed") -> tuple[models.Params, dict[str, bool]]:
    """Parameters of `model` from a JSON file of canonical names; returns `(params,
    energy)`, `energy` the static terms they need (`models.params.energy_terms`: the cap,
    the exponent; a hypoplastic set needs neither)."""
    from models import families

    data = read_json(path)
    foreign = families.foreign_parameter(model, data)
    if foreign:
        name, users = foreign
        raise UserError(f"{path}: key '{name}' is used only by the models "
                        f"{', '.join(users)} (--model {users[0]})")
    try:
        params = families.make(model, data)
    except ParamError as exc:
        raise UserError(f"{path}: {exc} (model '{model}')") from None
    if families.is_hypoplastic(model):
        return params, {}
    return params, energy_terms(data)


def load_scene(path: str | Path, params: models.Params, model: str = "seed",
               energy: Mapping[str, bool] | None = None) -> Scene:
    """A scene file, checked against the parameters (initial density in range)."""
    scene = scene_from_dict(read_json(path), path, model=model, energy=energy)
    try:
        check_initial_state(params, scene)
    except ValueError as exc:
        raise UserError(f"{path}: {exc}") from None
    return scene


def result_frame(res: models.Result, upto: int | None = None,
                 granular: bool = True) -> pd.DataFrame:
    """Curve table in file units: strains natural, compression positive, stresses in kPa;
    `granular=False` leaves out `T_g` (hypoplasticity has none)."""
    k = res.t.shape[0] if upto is None else upto
    col = lambda x: np.asarray(x)[:k]  # noqa: E731
    df = pd.DataFrame({
        "eps_a": col(res.eps_a), "eps_v": col(res.eps_v), "q_kpa": col(res.q) / 1e3,
        "p_kpa": col(res.p) / 1e3, "e": col(res.e), "T_g": col(res.T_g), "t_s": col(res.t),
    })
    return df if granular else df.drop(columns="T_g")


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> None:
    """Call `write(tmp)` on a temporary file beside `path`, then rename it into place."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{path}: cannot create the output folder ({exc.strerror})") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_csv(df: pd.DataFrame, path: str | Path) -> None:
    """Write a curve table atomically, full float precision."""
    atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.10g"))


def shown_path(path: str | Path, base: str | Path | None = None) -> str:
    """A path as outputs show it, never absolute: relative to `base` (e.g. a job's folder)
    or else to the current directory when it lies inside one of them; else, with `base`,
    relative to it with `..` steps; else the bare name."""
    path = Path(path).resolve()
    cwd = Path.cwd().resolve()
    for start in ([Path(base).resolve()] if base is not None else []) + [cwd]:
        if path.is_relative_to(start):
            return path.relative_to(start).as_posix()
    if base is not None:
        return Path(os.path.relpath(path, Path(base).resolve())).as_posix()
    return path.name
