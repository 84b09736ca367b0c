"""Measured or synthetic curves: the schema, loaders, validation, strain conversion.

A curve is a pandas DataFrame with columns `eps_a`, `eps_v`, `q_kpa` and optionally
`p_kpa`, `e`: natural strains, compression positive, stresses in kPa (the columns of each
test kind: `pipeline.schema.CURVE_COLUMNS`, rendered into `docs/inputs.md`).
An oedometer record has `eps_a`, `eps_v` (= `eps_a`), `sigma_a_kpa` (axial effective
stress) and `e` instead, and its strain may reverse (unload-reload).
A source that gives engineering strains (`dH/H0`, `dV/V0`) is converted on load:
`eps_nat = -ln(1 - eps_eng)`. Every problem names the file, the column and the row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.io import UserError
from pipeline.schema import CURVE_COLUMNS, required_columns

# a triaxial record: what every triaxial kind needs, and the columns it may add
REQUIRED = required_columns("drained_triaxial")
OPTIONAL = tuple(k.name for k in CURVE_COLUMNS["drained_triaxial"] if not k.required)
OEDOMETER = required_columns("oedometric")


def engineering_to_natural(eps_eng: np.ndarray) -> np.ndarray:
    """Natural (logarithmic) strain of an engineering strain, compression positive."""
    return -np.log1p(-np.asarray(eps_eng, dtype=float))


def validate_curve(df: pd.DataFrame, source: str, first_row: int = 2) -> pd.DataFrame:
    """Check the schema; returns the curve with float columns. `UserError` names the problem."""
    for col in REQUIRED:
        if col not in df.columns:
            raise UserError(f"{source}: missing column '{col}' (need {', '.join(REQUIRED)})")
    cols = [c for c in (*REQUIRED, *OPTIONAL) if c in df.columns]
    out = pd.DataFrame(index=df.index)
    for col in cols:
        vals = pd.to_numeric(df[col], errors="coerce")
        bad = np.flatnonzero(~np.isfinite(vals.to_numpy(dtype=float)))
        if bad.size:
            raise UserError(f"{source}: column '{col}' row {bad[0] + first_row}: not a finite "
                            f"number ({df[col].iloc[bad[0]]!r})")
        out[col] = vals.astype(float)
    if len(out) < 3:
        raise UserError(f"{source}: only {len(out)} rows; a curve needs at least 3")
    mag = np.abs(out.eps_a.to_numpy())
    steps = np.diff(mag)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        raise UserError(f"{source}: column 'eps_a' row {back[0] + first_row + 1}: axial strain "
                        "not increasing (monotonic tests need a strictly increasing |eps_a|)")
    if np.max(mag) > 1.0:
        raise UserError(f"{source}: column 'eps_a' reaches {np.max(mag):g}; strains are "
                        "fractions, not percent")
    if np.max(np.abs(out.q_kpa)) > 1e5:
        raise UserError(f"{source}: column 'q_kpa' reaches {np.max(np.abs(out.q_kpa)):g}; "
                        "stresses are expected in kPa")
    return out.reset_index(drop=True)


def validate_oedometer(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """Oedometer schema: finite `eps_a`, `eps_v`, `sigma_a_kpa`, `e`; `eps_v = eps_a`;
    stresses >= 0; strains are fractions. The strain path may reverse (unloading)."""
    for col in OEDOMETER:
        if col not in df:
            raise UserError(f"{source}: missing column '{col}'")
        bad = np.flatnonzero(~np.isfinite(df[col].to_numpy(float)))
        if bad.size:
            raise UserError(f"{source}: column '{col}' row {bad[0] + 2}: not a finite number")
    if np.max(np.abs(df.eps_a - df.eps_v)) > 1e-12:
        raise UserError(f"{source}: an oedometer test has eps_v = eps_a")
    if (df.sigma_a_kpa < 0).any():
        row = int(np.flatnonzero(df.sigma_a_kpa.to_numpy() < 0)[0]) + 2
        raise UserError(f"{source}: column 'sigma_a_kpa' row {row}: negative stress")
    if np.max(np.abs(df.eps_a)) > 1.0:
        raise UserError(f"{source}: column 'eps_a' exceeds 1; strains are fractions")
    return df.reset_index(drop=True)


HDF5_SUFFIXES = (".h5", ".hdf5")


def write_curves_hdf5(path: str | Path, curves: dict[str, tuple[pd.DataFrame, dict]]) -> None:
    """An HDF5 store of many tests: one group per test, named by the test.

    Layout: `/<test>/<column>` 1-D float64 datasets (`eps_a`, `eps_v`, `q_kpa`, optional
    `p_kpa`, `e`); the group's attributes hold the test's metadata (e.g. `kind`,
    `p0_kpa`, `e0`, `rho_s`, `axial_rate`, `strain`, `provenance`). Written atomically.
    """
    import h5py

    from pipeline.io import atomic_write

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            for name, (df, meta) in curves.items():
                g = f.create_group(name)
                for col in df.columns:
                    g.create_dataset(col, data=df[col].to_numpy(float))
                for k, v in meta.items():
                    g.attrs[k] = v

    atomic_write(Path(path), write)


def read_hdf5_metadata(path: str | Path) -> dict[str, dict]:
    """Test name -> metadata attributes of every group in an HDF5 store."""
    import h5py

    with h5py.File(path, "r") as f:
        return {name: {k: (v.item() if hasattr(v, "item") else v) for k, v in g.attrs.items()}
                for name, g in f.items()}


def _read_hdf5_curve(path: Path, group: str | None) -> pd.DataFrame:
    import h5py

    if not group:
        raise UserError(f"{path}: an HDF5 store needs the test's group name ('group')")
    try:
        with h5py.File(path, "r") as f:
            if group not in f:
                raise UserError(f"{path}: no group '{group}' (has: {', '.join(f.keys())})")
            g = f[group]
            return pd.DataFrame({k: np.asarray(g[k], float) for k in g.keys()})
    except OSError as exc:
        raise UserError(f"{path}: cannot read HDF5 ({exc})") from None


def _validate(df: pd.DataFrame, source: str, first_row: int = 2) -> pd.DataFrame:
    """An oedometer record (`sigma_a_kpa`, no `q_kpa`) or a triaxial curve."""
    if "sigma_a_kpa" in df.columns and "q_kpa" not in df.columns:
        return validate_oedometer(df, source)
    return validate_curve(df, source, first_row)


def load_curve(path: str | Path, strain: str = "natural", group: str | None = None
               ) -> pd.DataFrame:
    """A curve from CSV or from a group of an HDF5 store, validated; engineering strains
    converted to natural ones. Errors name the file (and group), column and row."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: file not found")
    if strain not in ("natural", "engineering"):
        raise UserError(f"{path}: strain must be 'natural' or 'engineering', got {strain!r}")
    if path.suffix.lower() in HDF5_SUFFIXES:
        # rows of a dataset counted from 1 (a CSV's from 2, after its header)
        df = _validate(_read_hdf5_curve(path, group), f"{path}:{group}", first_row=1)
    else:
        try:
            df = pd.read_csv(path, comment="#")
        except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
            raise UserError(f"{path}: cannot parse CSV ({exc})") from None
        df = _validate(df, str(path))
    if strain == "engineering":
        df["eps_a"] = engineering_to_natural(df.eps_a)
        df["eps_v"] = engineering_to_natural(df.eps_v)
    return df


def strain_path(eps_a: np.ndarray) -> tuple[float, ...]:
    """The turning strains and the last one of an axial strain record (magnitudes along
    its first direction): `(eps_end,)` for a monotonic test, e.g. `(0.04, 0.035, 0.045)`
    for load, unload, reload (the `eps_path` of `models.make_scene`)."""
    eps = np.asarray(eps_a, float)
    sign = np.sign(eps[np.flatnonzero(eps)[0]]) if np.any(eps) else 1.0
    x = sign * eps
    turns, direction = [], 0.0
    for i in range(1, len(x)):
        step = np.sign(x[i] - x[i - 1])
        if step != 0 and direction != 0 and step != direction:
            turns.append(float(x[i - 1]))  # the last point before the direction changed
        direction = step or direction
    return (*turns, float(x[-1]))


def resample(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """The curve at `n` points along its axial strain path from 0 (linear interpolation).

    A monotonic curve gets `n` evenly spaced axial strains from 0 to its last one; a path
    with turns (an unload-reload loop) shares the `n - 1` intervals among its legs as the
    scene does (`models.scenes.leg_intervals`), so every turn is a grid point. Dense
    measured curves give strongly correlated residuals under misfit; a set number of
    points keeps the likelihood's weight per test fixed and matches the simulation grid.
    """
    from models.scenes import leg_intervals

    eps = df.eps_a.to_numpy(float)
    path = strain_path(eps)
    sign = np.sign(eps[np.flatnonzero(eps)[0]]) if np.any(eps) else 1.0
    x = sign * eps
    if x[0] != 0:  # the record starts after the origin: hold its first values there
        x = np.concatenate([[0.0], x])
        df = pd.concat([df.iloc[:1], df], ignore_index=True)
    s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x)))])  # path length
    corners = [0.0, *path]
    grid_s, s0 = [np.zeros(1)], 0.0
    for a, b, k in zip(corners[:-1], corners[1:], leg_intervals(path, n), strict=True):
        grid_s.append(s0 + np.linspace(0.0, abs(b - a), k + 1)[1:])
        s0 += abs(b - a)
    grid = np.concatenate(grid_s)
    out = {"eps_a": sign * np.interp(grid, s, x)}
    for col in df.columns:
        if col != "eps_a":
            out[col] = np.interp(grid, s, df[col].to_numpy(float))
    return pd.DataFrame(out)
