"""Reference figures for `kisgmm bench gmr`: scikit-learn's EM and the gmr library's GMR on the
same [n,6] float64 data. Not part of the build or the tests; run by hand, e.g.

    kisgmm bench gmr --save-data /tmp/bench.npy --json
    python3 scripts/compare_python.py /tmp/bench.npy

with numpy, scikit-learn and gmr importable.
"""
import json
import statistics
import sys
import time

import numpy as np
from sklearn.mixture import GaussianMixture


def main(path):
    x = np.load(path)
    assert x.ndim == 2 and x.shape[1] == 6, x.shape
    fits, lls = [], []
    for seed in range(11):
        t = time.perf_counter()
        gm = GaussianMixture(n_components=3, covariance_type="full", random_state=seed).fit(x)
        fits.append((time.perf_counter() - t) * 1e3)
        lls.append(gm.score(x))
    out = {
        "sklearn_em_fit_ms": statistics.median(fits),
        "sklearn_mean_loglik_median": statistics.median(lls),
        "sklearn_mean_loglik_best": max(lls),
    }
    try:
        from gmr import GMM

        g = GMM(n_components=3, priors=gm.weights_, means=gm.means_, covariances=gm.covariances_)
        q = x[:, :3]
        times = []
        for i in range(200):
            t = time.perf_counter()
            g.predict(np.array([0, 1, 2]), q[i % len(q)][None, :])
            times.append((time.perf_counter() - t) * 1e6)
        out["gmr_lib_query_us"] = statistics.median(times)
    except ImportError:
        pass
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1])
