#!/usr/bin/env bash
# Regenerate reports/accuracy/ and reports/stability/ (about 1.5 h on a 2-core machine):
# work-precision and reductions, the inference cost sweep, simulation-based calibration,
# and the stiff/extreme matrix. Run from the repository root after scripts/setup.sh.
set -euo pipefail
GSH=.venv/bin/gsh
$GSH bench accuracy --out reports/accuracy
$GSH bench infer --sweep --out reports/accuracy
$GSH bench sbc --out reports/accuracy/sbc
$GSH bench stability --out reports/stability
