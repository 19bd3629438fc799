#!/usr/bin/env python3
"""Time scikit-learn's KMeans on the point sets `clash bench waypoints` clustered.

Reads JSON {"k", "max_iter", "point_sets": [[[u, v], ...], ...]} from the file given as the
only argument and prints JSON {"sets", "sklearn_kmeans_median_ms", "sklearn_kmeans_p99_ms",
"sklearn_version"}. Same K, k-means++ seeding, one initialisation, Lloyd iterations, the
same iteration cap as clash. (sklearn's `tol` is relative to the data variance; its default
is kept.) Needs numpy and scikit-learn: `pip install scikit-learn`.
"""
import json
import sys
import time

import numpy as np
import sklearn
from sklearn.cluster import KMeans


def main() -> None:
    spec = json.load(open(sys.argv[1]))
    times = []
    for pts in spec["point_sets"]:
        x = np.asarray(pts, dtype=np.float64)
        k = min(spec["k"], len(x))
        km = KMeans(n_clusters=k, init="k-means++", n_init=1, max_iter=spec["max_iter"], algorithm="lloyd", random_state=0)
        t = time.perf_counter()
        km.fit(x)
        times.append((time.perf_counter() - t) * 1000.0)
    times.sort()
    pick = lambda q: times[min(len(times) - 1, int(q * len(times)))]
    print(json.dumps({"sets": len(times), "sklearn_kmeans_median_ms": pick(0.5), "sklearn_kmeans_p99_ms": pick(0.99), "sklearn_version": sklearn.__version__}))


if __name__ == "__main__":
    main()
