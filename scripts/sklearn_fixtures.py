#!/usr/bin/env python3
"""Writes the scikit-learn reference trajectories that `crates/gmm/tests/sklearn_fixtures.rs` checks.

For each case: fixed seeded data, explicit initial weights/means/precisions, then
`GaussianMixture(max_iter=k, tol=0)` so exactly k EM iterations run; we store the lower bound
after every iteration (`lower_bounds_`) and the parameters after k iterations.

Usage (outside the repo's CI; the fixtures are committed):
    python3 -m venv /work/venvs/sklearn && /work/venvs/sklearn/bin/pip install scikit-learn numpy
    /work/venvs/sklearn/bin/python scripts/sklearn_fixtures.py
"""
import json
import pathlib
import warnings

import numpy as np
import sklearn
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

OUT = pathlib.Path(__file__).resolve().parent.parent / "crates" / "gmm" / "tests" / "fixtures"


def make_data(rng, n_per, d, k):
    centres = rng.normal(scale=4.0, size=(k, d))
    xs = []
    for c in range(k):
        a = rng.normal(size=(d, d)) * 0.6
        xs.append(rng.normal(size=(n_per, d)) @ a.T + centres[c])
    x = np.concatenate(xs)
    return x[rng.permutation(len(x))]


def initial(rng, x, k, d, cov_type):
    idx = rng.choice(len(x), size=k, replace=False)
    means = x[idx] + rng.normal(scale=0.3, size=(k, d))
    w = rng.uniform(0.5, 1.5, size=k)
    w /= w.sum()
    covs = []
    for _ in range(k):
        a = rng.normal(size=(d, d))
        covs.append(a @ a.T / d + 0.5 * np.eye(d))
    covs = np.array(covs)
    if cov_type == "full":
        prec = np.linalg.inv(covs)
    elif cov_type == "tied":
        prec = np.linalg.inv(covs[0])
    elif cov_type == "diag":
        prec = 1.0 / np.array([np.diag(c) for c in covs])
    else:  # spherical
        prec = 1.0 / np.array([np.mean(np.diag(c)) for c in covs])
    return w, means, prec


def case(name, seed, d, k, n_per, cov_type, iters, reg_covar=1e-6):
    rng = np.random.default_rng(seed)
    x = make_data(rng, n_per, d, k)
    w, means, prec = initial(rng, x, k, d, cov_type)
    gm = GaussianMixture(
        n_components=k,
        covariance_type=cov_type,
        tol=0.0,
        max_iter=iters,
        reg_covar=reg_covar,
        weights_init=w,
        means_init=means,
        precisions_init=prec,
        random_state=0,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm.fit(x)
    out = {
        "name": name,
        "sklearn_version": sklearn.__version__,
        "covariance_type": cov_type,
        "dim": d,
        "n_components": k,
        "reg_covar": reg_covar,
        "iterations": iters,
        "data": x.ravel().tolist(),
        "init_weights": w.tolist(),
        "init_means": means.ravel().tolist(),
        "init_precisions": np.asarray(prec).ravel().tolist(),
        "lower_bounds": [float(v) for v in gm.lower_bounds_],
        "weights": gm.weights_.tolist(),
        "means": gm.means_.ravel().tolist(),
        "covariances": np.asarray(gm.covariances_).ravel().tolist(),
        "score": float(gm.score(x)),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.json").write_text(json.dumps(out, indent=None) + "\n")
    print(f"{name}: n={len(x)} d={d} k={k} lower bounds {out['lower_bounds'][0]:.6f} .. {out['lower_bounds'][-1]:.6f}")


if __name__ == "__main__":
    case("full_6d", 1, 6, 3, 100, "full", 10)
    case("diag_6d", 2, 6, 3, 100, "diag", 10)
    case("full_10d", 3, 10, 2, 80, "full", 8)
    case("spherical_4d", 4, 4, 3, 60, "spherical", 8)
    case("tied_4d", 5, 4, 3, 60, "tied", 8)
