"""Convert the Fundao sand-tailings triaxial curves into a table of tests for `gsh job init`.

The source is not in this repository: `examples/data/test_results.csv` of the public
GitHub repository xzzgameboy/FLAC_soiltest (commit 687435f; SRK Consulting's NorSand
example, its code under CC BY-SA 4.0), curves of the sand tailings of the Fundao dam as
tested for the Fundao Tailings Dam Review Panel (Morgenstern et al. 2016, Appendix D),
digitised there. Columns: test_ID, behaviour, p_kPa, q_kPa, strain_axial, strain_vol,
void_ratio, u_kPa; strains as fractions, strain_vol negative in contraction (the loose
tests' is negative, the dense tests' turns positive), void_ratio = e0 + strain_vol in
every row (computed, not measured; not used here).

Only the drained tests are written (curve columns `eps_a`, `eps_v` = -strain_vol, `q_kpa`,
`p_kpa`; `strain = engineering`), FIT fitted and the others held out:

    .venv/bin/python scripts/fundao_tests.py test_results.csv OUT_DIR [--also-fit TX-18,...]

`--also-fit` fits the named tests too (a user who adds tests where the report says the
three do not carry the posterior).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

# one loose test at low pressure, one medium-dense at high, one dense: the three a lab
# would send; the six others (e0 0.73-0.81 at 100-600 kPa, 0.60 at 600 kPa) are predicted
FIT = ("TX-19", "TX-12", "TX-11")


def main(src: str, out: str, also: tuple[str, ...] = ()) -> int:
    data = pd.read_csv(src)
    fit = (*FIT, *also)
    need = {"test_ID", "behaviour", "p_kPa", "q_kPa", "strain_axial", "strain_vol"}
    if not need <= set(data.columns):
        print(f"{src}: columns {sorted(need - set(data.columns))} missing", file=sys.stderr)
        return 1
    drained = data[data.behaviour == "Drained"]
    unknown = sorted(set(fit) - set(drained.test_ID))
    if unknown:  # before anything is written
        print(f"{src}: no drained test {unknown[0]}", file=sys.stderr)
        return 1
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, g in drained.groupby("test_ID", sort=False):
        g = g.drop_duplicates("strain_axial")
        curve = pd.DataFrame({"eps_a": g.strain_axial, "eps_v": -g.strain_vol,
                              "q_kpa": g.q_kPa, "p_kpa": g.p_kPa})
        curve.to_csv(out_dir / f"{name}.csv", index=False)
        rows.append({"name": name, "file": f"{name}.csv", "kind": "drained_triaxial",
                     "p0_kpa": float(g.p_kPa.iloc[0]), "e0": float(g.void_ratio.iloc[0]),
                     "strain": "engineering", "direction": "compression",
                     "holdout": "" if name in fit else "true"})
    table = pd.DataFrame(rows)
    table.to_csv(out_dir / "tests.csv", index=False)
    print(f"wrote {len(rows)} drained tests ({', '.join(fit)} fitted) to {out_dir}/tests.csv")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[3] == "--also-fit":
        sys.exit(main(sys.argv[1], sys.argv[2], tuple(sys.argv[4].split(","))))
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1], sys.argv[2]))
