#!/usr/bin/env bash
# A real second sand (issue "GSH that describes real sand", item 7), as a new user runs it:
# the drained triaxial curves of the Fundao dam's sand tailings, three fitted and six held
# out, `gsh job init --model hardening_nD` (the variant that passes on the drained KFS
# tests) with every default as shipped, `gsh infer`. The curves are not in this repository
# (scripts/fundao_tests.py says where they are published and how they are read); pass
# their file:
#   bash scripts/fundao.sh PATH/TO/test_results.csv
# Index void ratios of these tailings are not published with the curves: e_min 0.55 and
# e_max 1.00 bracket every initial void ratio (0.595-0.882) and every void ratio the
# curves reach; they are a user's choice, not measured values.
# Then the user's next step that the first run's report suggests: B0 is not narrowed by
# three tests with the exponent n_D free (posterior as wide as its prior, the B0-n_D
# ridge) and transitions diverged along that ridge (reports/fundao/README.md), so the
# Hertz energy (`hardening`, n_D = 1/2) at a higher target acceptance and twice the draws.
# Writes reports/fundao/ (first run) and reports/fundao/hardening/ (next step): the runs'
# tables, job files and logs. The third step follows the first run's line on its
# divergences (all on TX-19, the loose test at 50 kPa, along the B0-n_D ridge): the first
# run's job with the loose TX-18 (100 kPa) fitted too, reports/fundao/four_tests/. The
# fourth is the baseline on the first run's table: `gsh job init --model hypoplastic` with
# the same index void ratios as prior centres, every default as shipped,
# reports/fundao/hypoplastic/; then the next step its report names (the chains' step sizes
# 51x apart: a longer warmup), reports/fundao/hypoplastic_warmup/. The third step's next one:
# its run failed on ESS (341 < 400) with 4 divergent transitions where TX-19's solve stops on
# a stiff step, so the same job with twice the draws at a higher target acceptance,
# reports/fundao/four_tests_longer/ (0.95), reports/fundao/four_tests_strict/ (0.99); the
# last one's 2 divergent transitions hold TX-19 from a `stiff` RK4 step at eps_a 0.010, so
# the same at half the RK4 step (--solver substeps=6), reports/fundao/four_tests_fine/; that
# one's divergences hold TX-19 from a stiff step again (earlier, at eps_a 0.0086): the
# approach of the yield edge, so the variant with its critical state inside the convex
# region (hardening_nD_stable, as on the joint KFS set), reports/fundao/four_tests_stable/.
#   bash scripts/fundao.sh PATH/TO/test_results.csv          every step, in this order
#   bash scripts/fundao.sh PATH/TO/test_results.csv --first  the first step only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --next   the second step only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --third  the third step only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --third-next  its next step only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --third-strict  the one after only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --third-fine  and the one after that
#   bash scripts/fundao.sh PATH/TO/test_results.csv --stable  and the last
#   bash scripts/fundao.sh PATH/TO/test_results.csv --baseline  the hypoplastic baseline only
#   bash scripts/fundao.sh PATH/TO/test_results.csv --baseline-next  its next step only
set -euo pipefail
STEPS=(--first --next --third --third-next --third-strict --third-fine --stable --baseline
       --baseline-next)
if [[ $# -lt 1 || ! -f "$1" ]]; then
    echo "usage: bash scripts/fundao.sh PATH/TO/test_results.csv [$(IFS='|'; echo "${STEPS[*]}")] (file not found: ${1:-none})" >&2
    exit 2
fi
step="${2:-all}"
if [[ "$step" != all && " ${STEPS[*]} " != *" $step "* ]]; then
    echo "fundao.sh: unknown option $step (${STEPS[*]})" >&2
    exit 2
fi
SRC="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
cd "$(dirname "$0")/.."
ROOT="$PWD"
bash scripts/setup.sh
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
.venv/bin/python scripts/fundao_tests.py "$SRC" "$WORK/lab"

run() {  # run MODEL DEST NAME [job init options...]
    local model="$1" dest="$2" name="$3"
    shift 3
    .venv/bin/gsh job init "$WORK/lab/tests.csv" --model "$model" --name "$name" \
        --out "$WORK/lab/$name.toml" --e-min 0.55 --e-max 1.0 "$@"
    (cd "$WORK" && "$ROOT/.venv/bin/gsh" infer "lab/$name.toml") 2>&1 | tee "$WORK/infer.log"
    mkdir -p "$dest"
    cp "$WORK/runs/$name"/{diagnostics.json,metrics.csv,params_fitted.json,summary.csv} \
        "$WORK/infer.log" "$dest/"
    cp "$WORK/lab/$name.toml" "$dest/job.toml"
    cp "$WORK/lab/tests.csv" "$dest/"
    echo "wrote $dest/"
}

four() {  # four MODEL FOLDER NAME [job init options...]: TX-18 fitted too, reports/fundao/FOLDER
    local model="$1" folder="$2" name="$3"
    shift 3
    .venv/bin/python scripts/fundao_tests.py "$SRC" "$WORK/lab" --also-fit TX-18
    run "$model" "reports/fundao/$folder" "$name" "$@"
}

if [[ "$step" == all || "$step" == --first ]]; then
    run hardening_nD reports/fundao fundao-hardening_nD
fi
if [[ "$step" == all || "$step" == --next ]]; then
    run hardening reports/fundao/hardening fundao-hardening --sampler target_accept=0.95 --sampler samples=1000
fi
if [[ "$step" == all || "$step" == --third ]]; then
    four hardening_nD four_tests fundao-hardening_nD-four
fi
if [[ "$step" == all || "$step" == --third-next ]]; then
    four hardening_nD four_tests_longer fundao-hardening_nD-four-longer \
        --sampler samples=1000 --sampler target_accept=0.95
fi
if [[ "$step" == all || "$step" == --third-strict ]]; then
    four hardening_nD four_tests_strict fundao-hardening_nD-four-strict \
        --sampler samples=1000 --sampler target_accept=0.99
fi
if [[ "$step" == all || "$step" == --third-fine ]]; then
    four hardening_nD four_tests_fine fundao-hardening_nD-four-fine \
        --sampler samples=1000 --sampler target_accept=0.99 --solver substeps=6
fi
if [[ "$step" == all || "$step" == --stable ]]; then
    four hardening_nD_stable four_tests_stable fundao-hardening_nD_stable-four \
        --sampler samples=1000 --sampler target_accept=0.99
fi
if [[ "$step" == all || "$step" == --baseline ]]; then
    .venv/bin/python scripts/fundao_tests.py "$SRC" "$WORK/lab"
    run hypoplastic reports/fundao/hypoplastic fundao-hypoplastic
fi
if [[ "$step" == all || "$step" == --baseline-next ]]; then
    # the table as written at the start, or reset by --baseline before it
    run hypoplastic reports/fundao/hypoplastic_warmup fundao-hypoplastic-warmup --sampler warmup=1000
fi
