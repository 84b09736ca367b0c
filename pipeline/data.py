"""Measured or synthetic curves: the schema, loaders, validation, strain conversion.

A curve is a pandas DataFrame with columns `eps_a`, `eps_v`, `q_kpa` and optionally
`p_kpa`, `e`: natural strains, compression positive (DESIGN.md section 4), stresses in kPa.
A source that gives engineering strains (`dH/H0`, `dV/V0`) is converted on load:
`eps_nat = -ln(1 - eps_eng)`. Every problem names the file, the column and the row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .io import UserError

REQUIRED = ("eps_a", "eps_v", "q_kpa")
OPTIONAL = ("p_kpa", "e")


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


HDF5_SUFFIXES = (".h5", ".hdf5")


def write_curves_hdf5(path: str | Path, curves: dict[str, tuple[pd.DataFrame, dict]]) -> None:
    """An HDF5 store of many tests: one group per test, named by the test.

    Layout: `/<test>/<column>` 1-D float64 datasets (`eps_a`, `eps_v`, `q_kpa`, optional
    `p_kpa`, `e`); the group's attributes hold the test's metadata (e.g. `kind`,
    `p0_kpa`, `e0`, `rho_s`, `axial_rate`, `strain`, `provenance`). Written atomically.
    """
    import h5py

    from .io import atomic_write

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
        df = validate_curve(_read_hdf5_curve(path, group), f"{path}:{group}", first_row=1)
    else:
        try:
            df = pd.read_csv(path, comment="#")
        except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
            raise UserError(f"{path}: cannot parse CSV ({exc})") from None
        df = validate_curve(df, str(path))
    if strain == "engineering":
        df["eps_a"] = engineering_to_natural(df.eps_a)
        df["eps_v"] = engineering_to_natural(df.eps_v)
    return df


def resample(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """The curve at `n` evenly spaced axial strains from 0 to its last one (linear interp).

    Dense measured curves give strongly correlated residuals under misfit; a set number of
    points keeps the likelihood's weight per test fixed and matches the simulation grid.
    """
    mag = np.abs(df.eps_a.to_numpy())
    grid = np.linspace(0.0, mag[-1], n)
    sign = np.sign(df.eps_a.to_numpy()[-1]) or 1.0
    out = {"eps_a": sign * grid}
    for col in df.columns:
        if col != "eps_a":
            x0 = np.concatenate([[0.0], mag]) if mag[0] > 0 else mag
            y = df[col].to_numpy()
            y0 = np.concatenate([[y[0]], y]) if mag[0] > 0 else y
            out[col] = np.interp(grid, x0, y0)
    return pd.DataFrame(out)
