#!/usr/bin/env bash
# Every split of the paper-style table: for each pair of the six bundled runs of a material,
# train on the other four (the default CV search over those four) and test on the pair. The
# headline table uses one of these 15 splits (train 00-03, test 04-05); this shows where it
# lies among all of them, so no figure rests on which two runs happened to be held out.
#
# Each split is evaluated with the baselines of the paper's Table 1, trained on the same four runs.
#
# Usage (from the repository root): scripts/all_splits.sh [--reuse] [material ...]
# --reuse keeps models already in the output folder (to re-run the evaluation alone; about 21
# min of the 22 are training). Writes target/splits/<material>-test_<a><b>-{model,eval}.json, prints one
# line per split and a summary per material: mean, median, min and max of the pooled filtered
# CSR, and per method the mean CSR and how many splits ours beats it in.
# Environment: TRAIN_ARGS adds options to every `contactd train` (e.g. "--select-filtered"),
# SPLITS_OUT sets the output folder (default target/splits).
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release -p contactd
bin=${CARGO_TARGET_DIR:-target}/release/contactd
out=${SPLITS_OUT:-target/splits}
# Word-split on purpose: several options in one variable.
# shellcheck disable=SC2206
extra=(${TRAIN_ARGS:-})
mkdir -p $out

reuse=0
if [ "${1:-}" = "--reuse" ]; then
  reuse=1
  shift
fi
materials=("$@")
[ ${#materials[@]} -eq 0 ] && materials=(shore30 shore6)
for mat in "${materials[@]}"; do
  runs=sim/runs/$mat
  for a in 0 1 2 3 4; do
    for b in $(seq $((a + 1)) 5); do
      train=()
      for j in 0 1 2 3 4 5; do
        [ "$j" -ne "$a" ] && [ "$j" -ne "$b" ] && train+=("$runs/run_0$j.mcap")
      done
      tag=$mat-test_$a$b
      if [ $reuse -eq 0 ] || [ ! -f $out/$tag-model.json ]; then
        "$bin" train --train "${train[@]}" --out $out/$tag-model.json --quiet "${extra[@]}" >/dev/null
      fi
      "$bin" eval --model $out/$tag-model.json --test $runs/run_0$a.mcap $runs/run_0$b.mcap \
        --baselines --json $out/$tag-eval.json >/dev/null
      python3 - "$mat" "$a$b" $out/$tag-eval.json $out/$tag-model.json <<'PY'
import json, sys
mat, pair, ev, model = sys.argv[1:]
e = json.load(open(ev))
c = json.load(open(model))["config"]
print(f"{mat} test {pair[0]},{pair[1]}: CSR {100 * e['csr']:.1f} % raw, "
      f"{100 * e['csr_filtered']:.1f} % filtered ({e['samples']} samples; "
      f"M={c['n_components']} {c['covariance']} reg={c['reg_covar']} {c.get('features', 'wrench')})")
PY
    done
  done
  python3 - "$mat" $out <<'PY'
import glob, json, statistics, sys
mat, out = sys.argv[1:]
evals = [json.load(open(p)) for p in sorted(glob.glob(f"{out}/{mat}-test_*-eval.json"))]
f = sorted(100 * e["csr_filtered"] for e in evals)
print(f"{mat}: {len(f)} splits; ours filtered CSR mean {statistics.mean(f):.1f} %, median "
      f"{statistics.median(f):.1f} %, min {f[0]:.1f} %, max {f[-1]:.1f} %, "
      f"{sum(v >= 97 for v in f)} of {len(f)} at >= 97 %")
mean = lambda xs: f"{100 * statistics.mean(xs):.1f}"
print(f"  {'method':<64} {'raw':>5} {'filt':>5}  ours ahead raw / filtered")
print(f"  {'ours':<64} {mean([e['csr'] for e in evals]):>5} {mean([e['csr_filtered'] for e in evals]):>5}")
for i, b in enumerate(evals[0]["baselines"]):
    if b["name"].startswith("ours"):
        continue  # the model under test itself
    rows = [e["baselines"][i] for e in evals]
    assert all(r["name"] == b["name"] for r in rows)
    raw_ahead = sum(e["csr"] > r["csr"] for e, r in zip(evals, rows))
    if b["csr_filtered"] is None:
        filt, filt_ahead = "-", "-"
    else:
        filt = mean([r["csr_filtered"] for r in rows])
        filt_ahead = sum(e["csr_filtered"] > r["csr_filtered"] for e, r in zip(evals, rows))
    print(f"  {b['name']:<64} {mean([r['csr'] for r in rows]):>5} {filt:>5}  "
          f"{raw_ahead} / {filt_ahead} of {len(evals)}")
PY
done
