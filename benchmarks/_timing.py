"""Shared timing helpers for the benchmark scripts."""

from __future__ import annotations

import statistics
import time


def median_ms(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` in milliseconds, after one warm-up call (first-touch page
    faults, OpenCV's thread pool)."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def paired_ms(fns, repeat: int) -> list[float]:
    """Median wall times in milliseconds of each function of ``fns``, timed in turn within every
    round (one warm-up call each first), so that a change in the machine's load falls on all of
    them alike instead of on whichever ran in the slow minute. The order is rotated each round."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    for r in range(repeat):
        for j in range(len(fns)):
            i = (j + r) % len(fns)
            t0 = time.perf_counter()
            fns[i]()
            times[i].append(time.perf_counter() - t0)
    return [1e3 * statistics.median(t) for t in times]


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, all) CPU ticks of this machine so far, from the first line of ``/proc/stat``
    (Linux; None elsewhere). Steal is time the hypervisor gave this machine's CPUs to others:
    between two readings, ``steal / all`` is the share of the wall time the benchmark did not get."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU ticks stolen by the host between two :func:`cpu_ticks` readings."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
