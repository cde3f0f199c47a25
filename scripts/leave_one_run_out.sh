#!/usr/bin/env bash
# Leave-one-run-out over all six bundled runs of each material: for each run, train on the
# other five (the default CV search over those five) and test on the one left out. A second
# look at how the classifier generalises to an unseen run, beside the fixed split of the
# paper-style table (train 00-03, test 04-05), which stays the headline.
#
# Usage (from the repository root): scripts/leave_one_run_out.sh [material ...]
# Writes target/loo/<material>-run_<k>-eval.json and prints one line per held-out run.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release -p contactd
bin=${CARGO_TARGET_DIR:-target}/release/contactd
mkdir -p target/loo

materials=("$@")
[ ${#materials[@]} -eq 0 ] && materials=(shore30 shore6)
for mat in "${materials[@]}"; do
  runs=sim/runs/$mat
  for k in 0 1 2 3 4 5; do
    train=()
    for j in 0 1 2 3 4 5; do
      [ "$j" -ne "$k" ] && train+=("$runs/run_0$j.mcap")
    done
    "$bin" train --train "${train[@]}" --out target/loo/$mat-run_0$k-model.json --quiet >/dev/null
    "$bin" eval --model target/loo/$mat-run_0$k-model.json --test $runs/run_0$k.mcap \
      --json target/loo/$mat-run_0$k-eval.json >/dev/null
    python3 - "$mat" "$k" target/loo/$mat-run_0$k-eval.json target/loo/$mat-run_0$k-model.json <<'EOF'
import json, sys
mat, k, ev, model = sys.argv[1:]
e = json.load(open(ev))
m = json.load(open(model))
c = m["config"]
print(f"{mat} run_0{k}: CSR {100 * e['csr']:.1f} % raw, {100 * e['csr_filtered']:.1f} % filtered"
      f" ({e['samples']} samples; M={c['n_components']} {c['covariance']}"
      f" reg={c['reg_covar']} {c.get('features', 'wrench')})")
EOF
  done
done
