"""The one timer of the benchmarks: wall seconds by ``time.perf_counter`` around a call
(the steps of a system, a list build), per particle-step, and the median and range of
repeats that every report gives."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def seconds(call: Callable[[], object]) -> float:
    """Wall seconds of one ``call()``."""
    t0 = time.perf_counter()
    call()
    return time.perf_counter() - t0


def step_seconds(system, steps: int, method: str, threads: int) -> float:
    """Wall seconds of ``system.step(steps, method, threads)`` (the system advances)."""
    return seconds(lambda: system.step(steps, method, threads))


def ns_per_particle_step(wall: float, steps: int, n: int) -> float:
    """Nanoseconds per particle-step of ``wall`` seconds for ``steps`` steps of ``n``."""
    return 1e9 * wall / (steps * n)


def summary(values: list[float]) -> dict:
    """``{"median", "min", "max"}`` of repeated measurements."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}
