"""The peers' timed optimiser loop (NumPy only: imported by each peer script, in its own
venv): iterate until the error first reaches a threshold or a time cap, the error's own
evaluation not counted."""

from __future__ import annotations

import time

import numpy as np


def median_error(x: np.ndarray, truth: np.ndarray, seen: np.ndarray) -> float:
    """Median absolute error over the `seen` entries' RGB channels."""
    return float(np.median(np.abs(x[seen] - truth[seen])))


def run_to_threshold(iterate, error, threshold: float, cap_s: float, start: float | None = None) -> dict:
    """Call `iterate()` (one iteration; it returns the current values, on the host) until
    `error(values) <= threshold` or `cap_s` seconds of iterating have passed.

    Returns iterations, seconds (all iterations), seconds_to_threshold (None if not reached),
    final_error, first_iteration_s and fitted (the last values), times without the error's
    evaluations, from `start` (a `time.perf_counter()` reading: the optimiser's creation)
    or the first iteration."""
    t0 = time.perf_counter() if start is None else start
    uncounted, it, reached, first_iteration_s = 0.0, 0, None, None
    while reached is None:
        x = iterate()
        it += 1
        if first_iteration_s is None:
            first_iteration_s = time.perf_counter() - t0
        tc = time.perf_counter()
        err = error(x)
        uncounted += time.perf_counter() - tc
        elapsed = time.perf_counter() - t0 - uncounted
        if err <= threshold:
            reached = elapsed
        elif elapsed > cap_s:
            break
    return {"iterations": it, "seconds": time.perf_counter() - t0 - uncounted, "seconds_to_threshold": reached,
            "final_error": err, "first_iteration_s": first_iteration_s, "fitted": np.array(x)}
