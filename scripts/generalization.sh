#!/usr/bin/env bash
# The classifier on runs it has never seen, over many splits of the bundled runs: for each
# material, SPLITS random splits of 4 training runs / the other 20 as test (default training,
# `contactd eval --baselines` peers, and the scikit-learn peers of scripts/peers.py on exactly
# the same splits), plus learning curves for 2, 8 and 16 training runs. Writes JSON lines per
# split and summary.md / summary.json (mean, worst split, 10th percentile, spread, and how
# often ours beats every peer) into OUT.
#
# Usage (from the repository root): scripts/generalization.sh
#   SPLITS=20 CURVE_SPLITS="2:8 8:6 16:4" OUT=target/generalization PYTHON=.venv/bin/python
set -euo pipefail
cd "$(dirname "$0")/.."
SPLITS=${SPLITS:-20}
CURVE_SPLITS=${CURVE_SPLITS-"2:8 8:6 16:4"}
OUT=${OUT:-target/generalization}
PYTHON=${PYTHON:-.venv/bin/python}
mkdir -p "$OUT"
cargo build --release -p contactd -p contactd-classifier --example splits_study
target=${CARGO_TARGET_DIR:-target}
study=$target/release/examples/splits_study
bin=$target/release/contactd

for mat in shore30 shore6; do
  csv=$OUT/csv/$mat
  mkdir -p "$csv"
  for f in sim/runs/$mat/run_*.mcap; do
    name=${mat}_$(basename "$f" .mcap)
    [ -f "$csv/$name.csv" ] || "$bin" export "$f" -o "$csv/$name.csv" >/dev/null
  done
  echo "== $mat: $SPLITS splits of 4 training runs"
  "$study" sim/runs/$mat --splits "$SPLITS" --train 4 --seed 1 --out "$OUT/$mat-k4.jsonl"
  "$PYTHON" scripts/peers.py --csv-dir "$csv" --splits "$OUT/$mat-k4.jsonl" > "$OUT/$mat-k4-peers.jsonl"
  "$PYTHON" scripts/peers.py --csv-dir "$csv" --splits "$OUT/$mat-k4.jsonl" --tare 0.5 > "$OUT/$mat-k4-peers-tared.jsonl"
  for kn in $CURVE_SPLITS; do
    k=${kn%%:*}; n=${kn##*:}
    echo "== $mat: learning curve, $n splits of $k training runs"
    "$study" sim/runs/$mat --splits "$n" --train "$k" --seed 2 --out "$OUT/$mat-k$k.jsonl"
    "$PYTHON" scripts/peers.py --csv-dir "$csv" --splits "$OUT/$mat-k$k.jsonl" > "$OUT/$mat-k$k-peers.jsonl"
  done
done
"$PYTHON" - "$OUT" <<'PY'
import json, pathlib, statistics, sys
out = pathlib.Path(sys.argv[1])
def rows(p):
    return [json.loads(l) for l in p.read_text().splitlines()] if p.exists() else []
def stats(v):
    v = sorted(v)
    return {"mean": statistics.fmean(v), "worst": v[0], "p10": v[max(0, int(0.1 * len(v)) - (1 if len(v) >= 10 else 0))],
            "best": v[-1], "sd": statistics.pstdev(v), "n": len(v)}
summary, md = {}, ["# Generalization over many splits", ""]
for mat in ["shore30", "shore6"]:
    for f in sorted(out.glob(f"{mat}-k*.jsonl"), key=lambda p: int(p.stem.split("-k")[1].split("-")[0])):
        # Only the splits themselves (not the peers or variant files beside them).
        if not f.stem.split("-k")[1].isdigit():
            continue
        k = int(f.stem.split("-k")[1])
        splits = rows(f)
        if not splits:
            continue
        peers = {r["split"]: r for r in rows(out / f"{mat}-k{k}-peers.jsonl")}
        peers_t = {r["split"]: r for r in rows(out / f"{mat}-k{k}-peers-tared.jsonl")}
        methods = {"ours": [s["csr"] for s in splits], "ours (filtered)": [s["csr_filtered"] for s in splits]}
        per_split = []
        for s in splits:
            others = {b["name"]: b["csr"] for b in s["baselines"] if not b["name"].startswith("ours")}
            for src, tag in [(peers, ""), (peers_t, " (tared)")]:
                for p in src.get(s["split"], {}).get("peers", []):
                    others[p["name"] + tag] = p["csr"]
            for name, v in others.items():
                methods.setdefault(name, []).append(v)
            # The paper's DSM picks M on the test runs: reported, not a fair opponent.
            fair = [v for n, v in others.items() if "optimistic" not in n]
            per_split.append(s["csr"] > max(fair) if fair else True)
        key = f"{mat}/k{k}"
        summary[key] = {name: stats(v) for name, v in methods.items() if v}
        summary[key]["ours beats every fair peer (fraction of splits)"] = sum(per_split) / max(1, len(per_split))
        summary[key]["ece"] = stats([s["ece"] for s in splits])
        summary[key]["ece_filtered"] = stats([s["ece_filtered"] for s in splits])
        summary[key]["unknown_rate"] = stats([s["unknown_rate"] for s in splits])
        summary[key]["train_time_s"] = stats([s["train_time_s"] for s in splits])
        md += [f"## {mat}, {k} training runs ({len(splits)} splits, test = the other {24 - k})", "",
               "| method | mean | worst | p10 | best | sd |", "|---|---|---|---|---|---|"]
        for name, st in sorted(summary[key].items(), key=lambda kv: -kv[1]["mean"] if isinstance(kv[1], dict) and "mean" in kv[1] and kv[0] not in ("ece", "ece_filtered", "unknown_rate", "train_time_s") else 1):
            if name in ("ece", "ece_filtered", "unknown_rate", "train_time_s") or not isinstance(st, dict):
                continue
            md.append(f"| {name} | {100*st['mean']:.2f} | {100*st['worst']:.2f} | {100*st['p10']:.2f} | {100*st['best']:.2f} | {100*st['sd']:.2f} |")
        s = summary[key]
        md += ["", f"ours beats every fair peer (raw CSR) in {100*s['ours beats every fair peer (fraction of splits)']:.0f} % of splits; "
               f"ECE raw {s['ece']['mean']:.3f} (worst {max(x['ece'] for x in splits):.3f}), filtered {s['ece_filtered']['mean']:.3f} "
               f"(worst {max(x['ece_filtered'] for x in splits):.3f}); unknown-contact false alarms {100*s['unknown_rate']['mean']:.3f} % "
               f"(worst {100*max(x['unknown_rate'] for x in splits):.3f} %); training {s['train_time_s']['mean']:.1f} s per split.", ""]
(out / "summary.json").write_text(json.dumps(summary, indent=1))
(out / "summary.md").write_text("\n".join(md) + "\n")
print("\n".join(md))
PY
