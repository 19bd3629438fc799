#!/usr/bin/env python3
"""Time scikit-learn's KMeans and OpenCV's cv::kmeans on the point sets `clash bench
waypoints` clustered.

Reads JSON {"k", "max_iter", "point_sets": [[[u, v], ...], ...]} from the file given as the
only argument and prints JSON {"sets", "sklearn_kmeans_median_ms", "sklearn_kmeans_p99_ms",
"sklearn_version", "opencv_kmeans_median_ms", "opencv_kmeans_p99_ms", "opencv_version"}
(a library that is not installed gives nulls). Same K, k-means++ seeding, one
initialisation, Lloyd iterations, the same iteration cap as clash, one thread each (clash's
predictor runs on one). sklearn's `tol` is relative to the data variance (its default is
kept); OpenCV stops at the iteration cap or when no centre moves more than 1e-3 (clash's
tolerance, in metres), and clusters float32 points, as its API requires. Needs numpy and
scikit-learn and/or opencv-python-headless.
"""
import json
import sys
import time

import numpy as np


def pick(times, q):
    times = sorted(times)
    return times[min(len(times) - 1, int(q * len(times)))]


def main() -> None:
    spec = json.load(open(sys.argv[1]))
    sets = [np.asarray(pts, dtype=np.float64) for pts in spec["point_sets"]]
    out = {"sets": len(sets)}
    try:
        import sklearn
        from sklearn.cluster import KMeans
        try:
            from threadpoolctl import threadpool_limits
            limit = threadpool_limits(1)
        except ImportError:
            limit = None
        times = []
        for x in sets:
            k = min(spec["k"], len(x))
            km = KMeans(n_clusters=k, init="k-means++", n_init=1, max_iter=spec["max_iter"], algorithm="lloyd", random_state=0)
            t = time.perf_counter()
            km.fit(x)
            times.append((time.perf_counter() - t) * 1000.0)
        del limit
        out.update(sklearn_kmeans_median_ms=pick(times, 0.5), sklearn_kmeans_p99_ms=pick(times, 0.99), sklearn_version=sklearn.__version__)
    except ImportError:
        out.update(sklearn_kmeans_median_ms=None, sklearn_kmeans_p99_ms=None, sklearn_version=None)
    try:
        import cv2
        cv2.setNumThreads(1)
        cv2.setRNGSeed(0)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, spec["max_iter"], 1e-3)
        times = []
        for x in sets:
            x32 = x.astype(np.float32)
            k = min(spec["k"], len(x32))
            t = time.perf_counter()
            cv2.kmeans(x32, k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
            times.append((time.perf_counter() - t) * 1000.0)
        out.update(opencv_kmeans_median_ms=pick(times, 0.5), opencv_kmeans_p99_ms=pick(times, 0.99), opencv_version=cv2.__version__)
    except ImportError:
        out.update(opencv_kmeans_median_ms=None, opencv_kmeans_p99_ms=None, opencv_version=None)
    if out.get("sklearn_version") is None and out.get("opencv_version") is None:
        sys.exit("neither scikit-learn nor OpenCV is installed")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
