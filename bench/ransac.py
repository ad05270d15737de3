"""A plain NumPy RANSAC plane fit: the comparison baseline of the ground benchmark (not a runtime
dependency of exocross)."""

import numpy as np


def ransac_plane(points: np.ndarray, *, threshold: float = 0.02, iterations: int = 200, seed: int = 0):
    """Best-consensus plane of an (N, 3) cloud, refined by least squares on its inliers.

    Returns:
        (normal, d, inlier_mask) with n . p + d = 0 and d >= 0 (normal towards the origin's side).
    """
    rng = np.random.default_rng(seed)
    best_count, best = -1, None
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        d = -n @ a
        count = np.count_nonzero(np.abs(points @ n + d) < threshold)
        if count > best_count:
            best_count, best = count, (n, d)
    n, d = best
    inliers = np.abs(points @ n + d) < threshold
    centroid = points[inliers].mean(0)
    n = np.linalg.svd(points[inliers] - centroid, full_matrices=False)[2][2]
    d = -n @ centroid
    if d < 0:
        n, d = -n, -d
    return n, d, inliers
