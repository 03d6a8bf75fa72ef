"""The timer the benchmark scripts share: median and best seconds per call, after a warm-up."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def timed_steps(step: Callable[[], None], seconds: float, repeats: int) -> tuple[float, float]:
    """Median and best seconds per call over ``repeats`` runs of about ``seconds`` each, after a
    warm-up (the best is the steadier figure where other jobs share the cores)."""
    t0 = time.perf_counter()
    step()
    step()
    per = max((time.perf_counter() - t0) / 2, 1e-7)
    count = max(3, int(seconds / per))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(count):
            step()
        samples.append((time.perf_counter() - t0) / count)
    return statistics.median(samples), min(samples)
