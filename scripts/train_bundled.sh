#!/usr/bin/env bash
# Reproduces the bundled classifier models config/models/shore30.json and shore6.json
# (and, at the end, the behaviour prior config/models/prior.json):
# trained with the default procedure (`contactd train` with no other flag: run-grouped 6-fold CV
# over tare, feature set, M and covariance, one-SE rule, calibration, novelty threshold) on
# every bundled run of each material except 04 and 05, which stay held out for testing (and for
# `contactd demo`). Then evaluates them with the baselines and draws the figures into
# docs/bench/classifier/.
#
# Usage (from the repository root): scripts/train_bundled.sh
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build --release -p contactd
bin=${CARGO_TARGET_DIR:-target}/release/contactd
mkdir -p config/models docs/bench/classifier target/classifier

for mat in shore30 shore6; do
  runs=sim/runs/$mat
  train=$(ls $runs/run_*.mcap | grep -v -e run_04 -e run_05)
  "$bin" train --train $train --out config/models/$mat.json --report target/classifier/$mat-report.json
  "$bin" eval --model config/models/$mat.json --test $runs/run_04.mcap $runs/run_05.mcap \
    --baselines --json target/classifier/$mat-eval.json
  "$bin" plot --kind csr-vs-m target/classifier/$mat-report.json \
    --eval target/classifier/$mat-eval.json -o docs/bench/classifier/classifier-$mat-csr-vs-m.png
  "$bin" plot --kind outputs $runs/run_04.mcap --model config/models/$mat.json \
    -o docs/bench/classifier/classifier-$mat-outputs-run04.png
  "$bin" plot --kind confusion-filtered target/classifier/$mat-eval.json \
    -o docs/bench/classifier/classifier-$mat-confusion.png
  "$bin" plot --kind calibration target/classifier/$mat-eval.json \
    -o docs/bench/classifier/classifier-$mat-calibration.png
done

# The bundled behaviour prior config/models/prior.json (used by `contactd demo` by default and by
# the prior end-to-end test): one wrench-only GMM/GMR over both materials, trained on the same
# runs 00-03 (M chosen by leave-one-run-out CV over the default candidates 2..12), runs 04-05
# held out. About 28 KB; deterministic (seeded EM, one thread).
"$bin" prior train \
  --train sim/runs/shore30/run_00.mcap sim/runs/shore30/run_01.mcap sim/runs/shore30/run_02.mcap sim/runs/shore30/run_03.mcap \
          sim/runs/shore6/run_00.mcap sim/runs/shore6/run_01.mcap sim/runs/shore6/run_02.mcap sim/runs/shore6/run_03.mcap \
  --out config/models/prior.json --report target/classifier/prior-report.json --threads 1
