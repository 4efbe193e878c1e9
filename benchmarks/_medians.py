"""The report shared by the two-way benchmarks: one median line per variant, in the order they were timed."""

from __future__ import annotations

import statistics
from collections.abc import Callable


def print_medians(samples: dict[str, list[float]], fmt: Callable[[float], str]) -> list[float]:
    """Print `  <name> <fmt(median)>` per variant (names padded to one column); return the medians."""
    width = max(len(k) for k in samples)
    medians = [statistics.median(v) for v in samples.values()]
    for name, m in zip(samples, medians, strict=True):
        print(f"  {name:{width}s} {fmt(m)}")
    return medians
