#!/usr/bin/env bash
# The new-sand check (issue "GSH that describes real sand", item 7), as a new user runs
# it: three drained tests of a sand the variants' defaults were never tuned on, its index
# void ratios as rho_cp and rho_lp, `gsh job init --model hardening`, `gsh infer`; then
# the user's next step that the report suggests: the parameter the data do not narrow
# (h_c: posterior as wide as its prior, but shifted to 2 e-folds below the prior median)
# fixed at the first run's posterior median, 4.9e8 Pa (reports/new_sand/params_fitted.json),
# and a longer run at a higher target acceptance; then, as that still diverged with the
# two chains' step sizes 2.3x apart (an adaptation too short), the step the report named
# next: twice the warmup and target_accept 0.99, what the KFS drained runs needed.
# No measured curves of a second sand are at hand, so the "sand" is synthetic: von
# Wolffersdorff hypoplasticity with parameter values of the kind published for Toyoura
# sand (data/new_sand/hypoplastic_truth.json; e_min 0.61, e_max 0.98), 5 kPa and 5e-4
# noise. A model mismatch like real data's (hypoplastic truth, GSH fitted), NOT a real
# sand. Writes reports/new_sand/ (first run), reports/new_sand/fixed_h_c/ (next step) and
# reports/new_sand/fixed_h_c_0.99/ (the third), each with the run's tables and its log.
#   bash scripts/new_sand.sh            all three steps
#   bash scripts/new_sand.sh --next     the second step only
#   bash scripts/new_sand.sh --third    the third step only
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"
bash scripts/setup.sh
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
.venv/bin/gsh synth --model hypoplastic --params data/new_sand/hypoplastic_truth.json \
    --scene data/new_sand/scene_dense.json data/new_sand/scene_medium.json \
    data/new_sand/scene_loose.json --out "$WORK" --noise-q-kpa 5 --noise-v 0.0005 --seed 1
cp data/new_sand/tests.csv "$WORK/"

run() {  # run NAME DEST [job init options...]
    local name="$1" dest="$2"
    shift 2
    .venv/bin/gsh job init "$WORK/tests.csv" --model hardening --name "$name" \
        --out "$WORK/$name/job.toml" --e-min 0.61 --e-max 0.98 "$@"
    (cd "$WORK" && "$ROOT/.venv/bin/gsh" infer "$name/job.toml") 2>&1 | tee "$WORK/infer.log"
    mkdir -p "$dest"
    cp "$WORK/runs/$name"/{diagnostics.json,metrics.csv,params_fitted.json,summary.csv} \
        "$WORK/infer.log" "$WORK/$name/job.toml" "$dest/"
    echo "wrote $dest/"
}

step="${1:-all}"
case "$step" in all | --next | --third) ;; *) echo "new_sand.sh: unknown option $step (--next or --third)" >&2; exit 2 ;; esac
if [[ "$step" == all ]]; then
    run hardening reports/new_sand
fi
if [[ "$step" == all || "$step" == --next ]]; then
    run hardening_fixed_h_c reports/new_sand/fixed_h_c --fix h_c=4.9e8 \
        --sampler target_accept=0.95 --sampler samples=1500
fi
if [[ "$step" == all || "$step" == --third ]]; then
    run hardening_fixed_h_c_0.99 reports/new_sand/fixed_h_c_0.99 --fix h_c=4.9e8 \
        --sampler target_accept=0.99 --sampler warmup=1000 --sampler samples=1500
fi
