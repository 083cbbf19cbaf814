"""A long profile drawn in a few thousand points: each stretch's lowest and highest sample, in
order, so a plot keeps every bump and pothole that a plain subsample would skip."""

from __future__ import annotations

import numpy as np


def outline_indices(values: np.ndarray, points: int) -> np.ndarray:
    """Sorted indices of at most ``points`` samples of ``values`` (n,): all of them when n <=
    points, else the first and last sample and, of each of ``points // 2 - 1`` equal stretches,
    the lowest and the highest (so the global extremes are always in)."""
    n = int(values.size)
    if n <= points:
        return np.arange(n)
    stretches = max(1, points // 2 - 1)
    size = -(-n // stretches)  # ceil: the last stretch may be short
    padded = np.concatenate([values, np.full(stretches * size - n, values[-1])]).reshape(stretches, size)
    base = np.arange(stretches) * size
    picked = np.concatenate([[0, n - 1], base + padded.argmin(axis=1), base + padded.argmax(axis=1)])
    return np.unique(np.minimum(picked, n - 1))
