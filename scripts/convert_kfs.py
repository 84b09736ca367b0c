"""Convert the Karlsruhe fine sand records once into `data/literature/kfs/`.

    .venv/bin/python scripts/convert_kfs.py [SOURCE]   (default ../shared/data/kfs)

Copies the original files byte for byte into `original/`, writes each record in the
project's schema to `curves/<test>.csv`, the condition table `tests.csv` (with each
original's SHA-256) and `provenance.json`. Conventions: `pipeline/data/kfs.py`.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.data.kfs import (  # noqa: E402
    SOURCE_FOLDERS,
    TMD_PROGRAMME,
    TMU_CONDITIONS,
    conditions_table,
    read_all,
    sha256,
)

DEST = ROOT / "data" / "literature" / "kfs"


def main(src: Path) -> int:
    tests = read_all(src)
    orig = DEST / "original"
    if src.resolve() != orig.resolve():  # converting from the committed copy keeps it
        if orig.exists():
            shutil.rmtree(orig)
        for folder in SOURCE_FOLDERS:
            shutil.copytree(src / folder, orig / folder)
        for f in (TMD_PROGRAMME, TMU_CONDITIONS, "README.md"):
            shutil.copy2(src / f, orig / f)
    curves = DEST / "curves"
    curves.mkdir(parents=True, exist_ok=True)
    for t in tests:
        t.curve.to_csv(curves / f"{t.name}.csv", index=False, float_format="%.8g")
    conditions_table(tests).to_csv(DEST / "tests.csv", index=False)
    prov = {
        "citation": "Wichtmann, T. & Triantafyllidis, T. (2016), An experimental database for "
                    "the development, calibration and verification of constitutive models for "
                    "sand with focus to cyclic loading: part I - tests with monotonic loading "
                    "and stress cycles. Acta Geotechnica 11:739-761, "
                    "doi:10.1007/s11440-015-0402-z",
        "sources": [
            "github.com/lambertnguyen-git/Constitutive-Soil-Models-Inversion-and-Neural-"
            "Networks, folder Karlsruhe-fine-sand-database-complete/ (MIT): TMD, TMU",
            "github.com/gagankaushikmanyam/mechanics-sand-model @1372ef2: all four folders",
            f"{TMD_PROGRAMME}: Wang H. (2026) Sand Triaxial Test Database, 4TU.ResearchData "
            "doi:10.4121/086847a6-ba39-4d66-973b-6b93028c7ad8 (CC-BY-4.0)",
            f"{TMU_CONDITIONS}: luc-sim/HySand_base @7f8f468 (MIT), model inputs, not checked "
            "against the paper",
        ],
        "material": {"rho_s": 2650.0, "d50_mm": 0.14, "Cu": 1.5, "e_min": 0.677,
                     "e_max": 1.054, "phi_c_deg": 33.1},
        "converted_by": "scripts/convert_kfs.py (conventions in pipeline/data/kfs.py)",
        "files": {str(p.relative_to(orig)): sha256(p)
                  for p in sorted(orig.rglob("*")) if p.is_file()},
    }
    (DEST / "provenance.json").write_text(json.dumps(prov, indent=2) + "\n")
    print(f"converted {len(tests)} records into {DEST}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data"
                  / "kfs"))
