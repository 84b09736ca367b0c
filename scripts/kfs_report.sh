#!/usr/bin/env bash
# Regenerate reports/kfs/ from the original Karlsruhe fine sand files: conversion, the
# bundled job files, every bundled calibration (each GSH variant and hypoplasticity on the
# drained, undrained, undrained-both, oedometer and joint sets, three of them on joint-both
# too; 78 jobs, far longer than
# the 4 h the first twelve took on 2 cores: the committed tables were built a few jobs at
# a time with --only ... --merge) and their reports.
# Extra arguments go to `gsh literature` (e.g. --reuse, --only kfs-drained-seed).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
SRC="${KFS_SOURCE:-../shared/data/kfs}"
if [ -d "$SRC" ]; then
    .venv/bin/python scripts/convert_kfs.py "$SRC"
else  # a clone without the shared folder: convert from the committed originals
    .venv/bin/python scripts/convert_kfs.py data/literature/kfs/original
fi
.venv/bin/python -c "from pipeline.studies.literature import write_jobs; write_jobs()"
.venv/bin/gsh literature --out reports/kfs "$@"
