#!/usr/bin/env python3
"""scikit-learn peers on exactly the splits of scripts/generalization.sh.

For each split (a JSON line of `splits_study`, with the names of its training runs), trains
GaussianNB and HistGradientBoostingClassifier on the training runs' per-sample wrench
[fx fy fz tx ty tz] (optionally tared on the first --tare seconds, as contactd can) and scores
the per-sample CSR on every other run. No tuning on the test runs: default hyper-parameters,
HistGradientBoosting's own early stopping on a split of the training samples.

    python scripts/peers.py --csv-dir DIR --splits splits.jsonl [--tare 0.5] > peers.jsonl

DIR holds `<run name>.csv` files (`contactd export`), columns t,fx,fy,fz,tx,ty,tz,phase.
"""
import argparse
import json
import pathlib
import sys

import numpy as np
from sklearn.ensemble import HistGradientBoostingClassifier
from sklearn.naive_bayes import GaussianNB


def load(path, tare_s):
    a = np.genfromtxt(path, delimiter=",", names=True)
    x = np.column_stack([a[c] for c in ("fx", "fy", "fz", "tx", "ty", "tz")])
    y = a["phase"].astype(int)
    if tare_s > 0:
        t = a["t"]
        x = x - x[t - t[0] < tare_s].mean(axis=0)
    keep = (y > 0) & np.isfinite(x).all(axis=1)
    return x[keep], y[keep]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv-dir", required=True, type=pathlib.Path)
    ap.add_argument("--splits", required=True, type=pathlib.Path)
    ap.add_argument("--tare", type=float, default=0.0)
    args = ap.parse_args()
    runs = {p.stem: p for p in sorted(args.csv_dir.glob("*.csv"))}
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = load(runs[name], args.tare)
        return cache[name]

    for line in args.splits.read_text().splitlines():
        split = json.loads(line)
        train = split["train"]
        missing = [n for n in train if n not in runs]
        if missing:
            sys.exit(f"{args.csv_dir}: no CSV for {missing}")
        test = [n for n in runs if n not in train]
        xtr = np.vstack([get(n)[0] for n in train])
        ytr = np.concatenate([get(n)[1] for n in train])
        xte = np.vstack([get(n)[0] for n in test])
        yte = np.concatenate([get(n)[1] for n in test])
        out = {"split": split["split"], "train": train, "tare_s": args.tare, "peers": []}
        for name, clf in [
            ("scikit-learn GaussianNB", GaussianNB()),
            ("scikit-learn HistGradientBoosting", HistGradientBoostingClassifier(random_state=0)),
        ]:
            clf.fit(xtr, ytr)
            out["peers"].append({"name": name, "csr": float((clf.predict(xte) == yte).mean())})
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
