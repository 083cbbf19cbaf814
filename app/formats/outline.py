"""A long profile drawn in a few thousand points: each stretch's lowest and highest sample, in
order, so a plot keeps every bump and pothole that a plain subsample would skip.

An outline is always a reduction: client keys read outlines, the samples themselves are the
owner's (admin only).  A stretch is at least `MIN_STRETCH` samples, so an outline holds at most a
quarter of them.  And a stretch is a power of two samples long, laid from the first sample (the
last stretch takes the remainder), so the outlines of one profile at any two `points` nest: each
stretch of the coarser is a union of stretches of the finer, and its extremes are among theirs.
Asking for every `points` in turn therefore gathers no more samples than the finest outline holds;
with stretches of any length, each new length would give up other samples."""

from __future__ import annotations

import numpy as np

# each stretch gives up 2 of its samples: at most a quarter of the profile
MIN_STRETCH = 8


def stretch_samples(n_samples: int, points: int) -> int:
    """The length of the stretches (samples) of an outline of ``n_samples`` in at most ``points``:
    the shortest power of two, at least `MIN_STRETCH`, of which there are at most ``points // 2``."""
    size = MIN_STRETCH
    while n_samples // size > points // 2:
        size *= 2
    return size


def outline_indices(values: np.ndarray, points: int) -> np.ndarray:
    """Sorted indices of at most ``points`` and at most a quarter of the samples of ``values`` (n,):
    of each stretch of `stretch_samples` (the last one longer by the remainder), the lowest and
    the highest (the first of equal ones), so the global extremes are always in.  A profile
    shorter than one stretch has no outline: even its two extremes would be more than a quarter."""
    n = int(values.size)
    size = stretch_samples(n, points)
    stretches = n // size
    if stretches == 0:
        return np.arange(0)
    whole = values[: (stretches - 1) * size].reshape(stretches - 1, size)
    base = np.arange(stretches - 1) * size
    last = values[(stretches - 1) * size :]
    start = (stretches - 1) * size
    picked = np.concatenate(
        [
            base + whole.argmin(axis=1),
            base + whole.argmax(axis=1),
            [start + int(last.argmin()), start + int(last.argmax())],
        ]
    )
    return np.unique(picked)
