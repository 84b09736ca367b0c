"""Karlsruhe fine sand (Wichtmann & Triantafyllidis 2016): the original `.dat` records read
into the project's curve schema, and the test-condition table.

Conventions the conversion assumes (also in `data/literature/kfs/README.md`):
- strains in the files are percent and engineering (`dH/H0`, `dV/V0`); they are converted
  to natural strains, `eps_nat = -ln(1 - eps_eng)`, compression positive. For the drained
  tests the assumption is checked: the void-ratio column equals `e0 - (1 + e0) epsv_eng`
  to 1e-9 (`check_drained_void_ratio`), which a natural `epsv` would miss by up to 1e-2;
- stresses are effective stresses in kPa (`p`, `q`, `sigma'`); the undrained files give
  total stresses and pore pressure too, kept as `u_kpa`; back pressure ~200-800 kPa;
- rows whose axial strain does not increase in magnitude (repeated readings at the start
  of the undrained records) are dropped, keeping the first: the schema needs a strictly
  monotonic `|eps_a|` for monotonic tests; the dense undrained records (up to 40,000 rows)
  are thinned to axial-strain steps of at least `MIN_STEP` (0.01 % strain), which keeps
  every feature a calibration on 41-201 points can see;
- oedometer records keep their unload-reload loop in file order (`sigma_a_kpa` is the
  axial effective stress; the lateral stress was not measured). They start at the first
  reading of at least `OEDOMETER_START_KPA` (5 kPa; the seating below it is not
  element behaviour, and the readings below it at the bottom of the unload loop, where
  the model's grains would lose contact, are dropped too), strains counted from there,
  `e0` the void ratio there; the model starts there from an isotropic state at that
  stress (K0 = 1, an assumption: the initial lateral stress is not known).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.data.curves import engineering_to_natural, validate_curve, validate_oedometer
from pipeline.io import UserError

SOURCE_FOLDERS = {  # folder -> (kind, columns of the .dat file)
    "TMD-all": ("drained_triaxial", ("eps1", "epsv", "eps3", "epsq", "e", "q", "p", "eta")),
    "TMU-all": ("undrained_triaxial",
                ("eps1", "u", "sigma3", "sigma3_eff", "sigma1", "sigma1_eff", "p", "q")),
    "TMU-MT-AP-all": ("undrained_triaxial",
                      ("eps1", "sigma3", "sigma3_eff", "sigma1", "sigma1_eff", "u", "p", "q")),
    "OE-all": ("oedometric", ("sigma1", "eps1", "e")),
}
TMD_PROGRAMME = "KFS_TMD_test_programme_from_4TU_Wang2026.csv"
TMU_CONDITIONS = "KFS_undrained_and_cyclic_conditions_from_HySand_base.csv"
RHO_S = 2650.0  # grain density, Gs = 2.65
E_MIN, E_MAX = 0.677, 1.054
OEDOMETER_START_KPA = 5.0  # first oedometer point used: below it the seating dominates


@dataclass(frozen=True)
class KfsTest:
    """One converted record: its curve in the project schema and its conditions."""

    name: str
    kind: str
    direction: str
    curve: pd.DataFrame
    source: str  # folder/file of the original record
    sha256: str
    e0: float | None  # void ratio at the start of shearing / loading (None: not known)
    p0_kpa: float
    e0_source: str


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_dat(path: str | Path, columns: tuple[str, ...]) -> pd.DataFrame:
    """A whitespace-separated record with two header lines (names, units); `UserError`
    naming the file and the row if a row does not have the expected numeric columns."""
    path = Path(path)
    rows = []
    for i, line in enumerate(path.read_text(errors="replace").splitlines()[2:], start=3):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != len(columns):
            raise UserError(f"{path}: row {i}: {len(parts)} columns, expected {len(columns)}")
        try:
            rows.append([float(x) for x in parts])
        except ValueError:
            raise UserError(f"{path}: row {i}: not a number ({line.strip()!r})") from None
    if not rows:
        raise UserError(f"{path}: no data rows")
    return pd.DataFrame(rows, columns=list(columns))


MIN_STEP = 1e-4


def _monotonic(df: pd.DataFrame, col: str = "eps1", min_step: float = 0.0) -> pd.DataFrame:
    """Rows whose `|col|` [%] exceeds the last kept one by more than `min_step` [fraction]
    (the last row is always kept)."""
    mag = np.abs(df[col].to_numpy()) / 100
    keep, last = [0], mag[0]
    for i in range(1, len(mag)):
        if mag[i] > last + min_step or (i == len(mag) - 1 and mag[i] > last):
            keep.append(i)
            last = mag[i]
    return df.iloc[keep].reset_index(drop=True)


def check_drained_void_ratio(raw: pd.DataFrame, tol: float = 1e-6) -> float:
    """Largest deviation of the void-ratio column from the engineering-strain relation
    `e = e0 - (1 + e0) epsv`; `UserError` if it exceeds `tol` (the strains would then not
    be engineering strains and the conversion would be wrong)."""
    e0 = raw.e.iloc[0]
    dev = float(np.max(np.abs(e0 - (1 + e0) * raw.epsv / 100 - raw.e)))
    if dev > tol:
        raise UserError(f"void ratio disagrees with engineering epsv by {dev:.2e}")
    return dev


def convert_triaxial(raw: pd.DataFrame, kind: str) -> pd.DataFrame:
    """A triaxial record in the project schema: natural strains, effective p and q [kPa]."""
    raw = _monotonic(raw, min_step=0.0 if kind == "drained_triaxial" else MIN_STEP)
    out = pd.DataFrame({"eps_a": np.sign(raw.eps1) * engineering_to_natural(
        np.abs(raw.eps1) / 100)})
    if kind == "drained_triaxial":
        out["eps_v"] = engineering_to_natural(raw.epsv / 100)
    else:  # undrained: no volume change by construction
        out["eps_v"] = 0.0
    out["q_kpa"] = raw.q
    out["p_kpa"] = raw.p
    if "e" in raw:
        out["e"] = raw.e
    if "u" in raw:
        out["u_kpa"] = raw.u
    return out


def oedometer_start(raw: pd.DataFrame) -> int:
    """Row of the first reading at `OEDOMETER_START_KPA` or more."""
    return int(np.argmax(raw.sigma1.to_numpy() >= OEDOMETER_START_KPA))


def convert_oedometer(raw: pd.DataFrame) -> pd.DataFrame:
    """An oedometer record at `OEDOMETER_START_KPA` or more (from the first such reading
    on, and without the readings below it at the bottom of the unload loop): natural
    axial (= volumetric) strain counted from there, axial effective stress, void ratio, in
    file order (loading, unloading, reloading)."""
    raw = raw.iloc[oedometer_start(raw):]
    raw = raw[raw.sigma1 >= OEDOMETER_START_KPA]  # also the bottom of the unload loop
    eps = engineering_to_natural(raw.eps1.to_numpy() / 100)
    eps = eps - eps[0]
    return pd.DataFrame({"eps_a": eps, "eps_v": eps, "sigma_a_kpa": raw.sigma1.to_numpy(),
                         "e": raw.e.to_numpy()})


def validate_any(df: pd.DataFrame, kind: str, source: str) -> pd.DataFrame:
    """The schema check of a converted record of any of the four kinds."""
    if kind == "oedometric":
        return validate_oedometer(df, source)
    out = validate_curve(df, source)
    for col in ("u_kpa",):
        if col in df:
            out[col] = df[col].to_numpy(float)
    return out


def _conditions(src: Path) -> tuple[dict[str, tuple[float, float]], dict[str, tuple[float, float]]]:
    """(TMD: name -> (e0, p0), TMU: name -> (e0, p0)) from the two condition tables."""
    tmd = pd.read_csv(src / TMD_PROGRAMME, comment="#")
    tmd_c = {r.test_id: (float(r["e_0[-]"]), (float(r["sigma_v0[kPa]"])
                                              + 2 * float(r["sigma_r0[kPa]"])) / 3)
             for _, r in tmd.iterrows()}
    tmu = pd.read_csv(src / TMU_CONDITIONS, comment="#")
    tmu = tmu[tmu.series == "TMU"]
    tmu_c = {f"TMU{int(r.test)}": (float(r.e0_derived), float(r.p0_kPa))
             for _, r in tmu.iterrows()}
    return tmd_c, tmu_c


def read_all(src: str | Path) -> list[KfsTest]:
    """Every record of the four folders under `src` (the shared data folder), converted
    and validated, with its initial state from the condition tables or the file itself."""
    src = Path(src)
    tmd_c, tmu_c = _conditions(src)
    out = []
    for folder, (kind, columns) in SOURCE_FOLDERS.items():
        files = sorted((src / folder).glob("*.dat"),
                       key=lambda f: (f.stem.rstrip("0123456789"),
                                      int("0" + f.stem[len(f.stem.rstrip("0123456789")):])))
        if not files:
            raise UserError(f"{src / folder}: no .dat files")
        for f in files:
            raw = read_dat(f, columns)
            name = f.stem
            where = f"{folder}/{f.name}"
            if kind == "oedometric":
                curve = validate_oedometer(convert_oedometer(raw), where)
                first = oedometer_start(raw)
                e0, p0, e0_src = float(raw.e.iloc[first]), float(raw.sigma1.iloc[first]), \
                    f"void-ratio column at sigma1 >= {OEDOMETER_START_KPA:g} kPa (row {first})"
                direction = "compression"
            else:
                if kind == "drained_triaxial":
                    try:
                        check_drained_void_ratio(raw)
                    except UserError as exc:
                        raise UserError(f"{where}: {exc}") from None
                curve = validate_any(convert_triaxial(raw, kind), kind, where)
                direction = "extension" if raw.eps1.iloc[-1] < 0 else "compression"
                p_first = float(raw.p.iloc[0])
                if name in tmd_c:
                    e0, p0 = tmd_c[name]
                    e0_src = "4TU programme e_0; p0 = (sigma_v0 + 2 sigma_r0)/3"
                elif name in tmu_c:
                    e0, p0 = tmu_c[name][0], p_first
                    e0_src = "HySand_base input v0 - 1 (not checked against the paper); " \
                             "p0 = first p' of the record"
                else:
                    e0, p0, e0_src = None, p_first, "not known (no void ratio published here)"
            out.append(KfsTest(name, kind, direction, curve, where, sha256(f), e0, p0, e0_src))
    return out


def conditions_table(tests: list[KfsTest]) -> pd.DataFrame:
    """The test-condition table written beside the converted curves."""
    return pd.DataFrame([{
        "test": t.name, "kind": t.kind, "direction": t.direction, "p0_kpa": round(t.p0_kpa, 3),
        "e0": t.e0, "Dr0": None if t.e0 is None else round((E_MAX - t.e0) / (E_MAX - E_MIN), 3),
        "rows": len(t.curve), "eps_a_last": float(t.curve.eps_a.iloc[-1]),
        "file": f"curves/{t.name}.csv", "source": t.source, "sha256": t.sha256,
        "e0_source": t.e0_source} for t in tests])


def load_converted(folder: str | Path, name: str) -> tuple[pd.DataFrame, dict]:
    """A converted record and its row of the condition table, validated on load."""
    folder = Path(folder)
    table = pd.read_csv(folder / "tests.csv")
    row = table[table.test == name]
    if row.empty:
        raise UserError(f"{folder / 'tests.csv'}: no test '{name}'")
    meta = row.iloc[0].to_dict()
    path = folder / meta["file"]
    df = pd.read_csv(path, comment="#")
    return validate_any(df, meta["kind"], str(path)), meta
