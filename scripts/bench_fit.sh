#!/usr/bin/env bash
# Side-by-side benchmark of the paper's sweep (5 phases x M = 1..20, full covariance, tol 1e-3,
# max_iter 100, k-means init, n_init 1, seed 0): `contactd fit` (release) against scikit-learn
# GaussianMixture single-threaded, on the same CSV, in one run. Prints both totals, the speed-up
# and the per-phase mean log-likelihood difference (ours - sklearn), for every M and the worst.
#
# Usage: scripts/bench_fit.sh [run.csv] [python]
#   run.csv  default /work/shared/recordings/shore30/run_00.csv
#   python   default /work/venvs/sklearn/bin/python (needs scikit-learn, numpy, threadpoolctl)
set -euo pipefail
cd "$(dirname "$0")/.."
CSV="${1:-/work/shared/recordings/shore30/run_00.csv}"
PY="${2:-/work/venvs/sklearn/bin/python}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}"
# NO_BUILD=1 reuses an existing release binary (useful on a busy machine).
[ -n "${NO_BUILD:-}" ] || cargo build --release -q -p contactd
BIN="$CARGO_TARGET_DIR/release/contactd"
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT

echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
echo "data: $CSV"
"$BIN" fit --input "$CSV" --m 1..20 --covariance full --tol 1e-3 --max-iter 100 --threads 1 \
    --seed 0 --n-init 1 --reg-covar 1e-6 --json "$OUT/ours_t1.json" > "$OUT/ours_t1.txt"
"$BIN" fit --input "$CSV" --m 1..20 --covariance full --tol 1e-3 --max-iter 100 --threads 0 \
    --seed 0 --n-init 1 --reg-covar 1e-6 --json "$OUT/ours_tn.json" > "$OUT/ours_tn.txt"

OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PY" - "$CSV" "$OUT" <<'PYEOF'
import json, sys, time, warnings
import numpy as np
from threadpoolctl import threadpool_limits
import sklearn
from sklearn.mixture import GaussianMixture
from sklearn.exceptions import ConvergenceWarning

csv, out = sys.argv[1], sys.argv[2]
cols = None
rows = []
for line in open(csv):
    line = line.strip()
    if not line or line.startswith("#"):
        continue
    f = line.split(",")
    if cols is None:
        cols = {n.strip(): i for i, n in enumerate(f)}
        continue
    rows.append([float(f[cols[c]]) for c in ["fx", "fy", "fz", "tx", "ty", "tz", "phase"]])
a = np.array(rows)
X, ph = a[:, :6], a[:, 6].astype(int)
phases = sorted(p for p in set(ph) if p != 0)
data = {p: np.ascontiguousarray(X[ph == p]) for p in phases}
sk = {}
warnings.simplefilter("ignore", ConvergenceWarning)
with threadpool_limits(1):
    t0 = time.perf_counter()
    for m in range(1, 21):
        for p in phases:
            g = GaussianMixture(m, covariance_type="full", tol=1e-3, max_iter=100, reg_covar=1e-6,
                                n_init=1, init_params="kmeans", random_state=0).fit(data[p])
            sk[(m, p)] = (g.score(data[p]), g.n_iter_, g.converged_)
    sk_total = time.perf_counter() - t0

ours = json.load(open(f"{out}/ours_t1.json"))
ours_n = json.load(open(f"{out}/ours_tn.json"))
print(f"scikit-learn {sklearn.__version__} (1 thread):      {sk_total:8.3f} s")
print(f"contactd fit --threads 1:               {ours['total_seconds']:8.3f} s   speed-up {sk_total / ours['total_seconds']:6.1f}x")
print(f"contactd fit --threads 0 (all cores):   {ours_n['total_seconds']:8.3f} s   speed-up {sk_total / ours_n['total_seconds']:6.1f}x")
print()
print("mean log-likelihood per sample, ours - sklearn (positive = ours better):")
print("  M  " + " ".join(f"phase{p:>2}" for p in phases) + "   iters ours/sk")
worst = (np.inf, None)
it_o = it_s = 0
for e in ours["sweep"]:
    m = e["m"]
    diffs = []
    for pe in e["phases"]:
        p = pe["phase"]
        d = pe["mean_log_likelihood"] - sk[(m, p)][0]
        diffs.append(d)
        it_o += pe["iterations"]; it_s += sk[(m, p)][1]
        if d < worst[0]:
            worst = (d, (m, p))
    print(f" {m:2d}  " + " ".join(f"{d:+8.4f}" for d in diffs))
print(f"total EM iterations: ours {it_o}, sklearn {it_s}")
print(f"worst per-phase difference: {worst[0]:+.4f} nat/sample at M = {worst[1][0]}, phase {worst[1][1]}")
all_d = [pe["mean_log_likelihood"] - sk[(e["m"], pe["phase"])][0] for e in ours["sweep"] for pe in e["phases"]]
print(f"median per-phase difference: {float(np.median(all_d)):+.4f} nat/sample; "
      f"{sum(d >= -0.01 for d in all_d)} of {len(all_d)} fits within 0.01 (or better)")
print(f"largest |difference|: {max(abs(d) for d in all_d):.2e} nat/sample; "
      f"same iteration count in {sum(pe['iterations'] == sk[(e['m'], pe['phase'])][1] for e in ours['sweep'] for pe in e['phases'])} of {len(all_d)} fits")
# Identical in parallel and single-threaded runs (determinism).
same = all(a["mean_log_likelihood"] == b["mean_log_likelihood"]
           for x, y in zip(ours["sweep"], ours_n["sweep"]) for a, b in zip(x["phases"], y["phases"]))
print(f"threads=1 and threads=all give identical results: {same}")
PYEOF
