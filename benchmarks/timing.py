"""Timing helpers shared by the benchmark scripts (``physics.py``, ``envs.py``,
``estimator_speed.py``, ``startup.py``, ``kernel_revisions.py``).

Figures are bests (or medians with their spread), never means: on a shared machine the
fastest repetition is the one least disturbed by other load. Three ways to get one:

* :func:`best_rate`: items per second of ``run(n)`` (n steps), n calibrated so that one
  timing lasts about ``min_seconds``, best of ``repeats`` timings, after a warm-up (so
  numba's compilation or cache load is not timed);
* :func:`interleaved`: seconds per call of several cases timed in rounds, every case
  once per round, best round per case: load hits all cases alike, so their ratios are
  steadier than their absolute times (:func:`interleaved_rounds` keeps every round,
  for a median and a spread; :func:`interleaved_rates` the same with :func:`best_rate`'s
  calibrated runs, each round from a fresh start);
* :func:`best_of`: the smallest of ``repeats`` measurements (durations measured
  elsewhere, e.g. in a fresh process).

The scripts import it as ``timing`` (run as ``python benchmarks/NAME.py``, the folder is
on ``sys.path``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence


def calibrate(run: Callable[[int], None], min_seconds: float, start: int = 1) -> int:
    """A step count n >= ``start`` for which ``run(n)`` takes about ``min_seconds``.

    Multiplies the count by 4 until one run takes at least a fifth of ``min_seconds``,
    then scales it up to 1.1 ``min_seconds``.
    """
    n = start
    while True:
        begin = time.perf_counter()
        run(n)
        elapsed = time.perf_counter() - begin
        if elapsed >= 0.2 * min_seconds:
            break
        n *= 4
    return max(start, math.ceil(n * 1.1 * min_seconds / elapsed))


def best_rate(
    run: Callable[[int], None],
    min_seconds: float,
    repeats: int,
    *,
    warmup: int = 1,
    start: int = 1,
    items_per_step: int = 1,
) -> float:
    """Best items per second of ``run(n)`` over ``repeats`` timings of >= ~``min_seconds``.

    ``run(n)`` performs n steps of ``items_per_step`` items each (an env step of B copies
    is B env steps). It is called with ``warmup`` steps first (JIT, caches,
    allocations), then :func:`calibrate` (from ``start`` steps) fixes n.
    """
    run(warmup)
    n = calibrate(run, min_seconds, start)
    best = 0.0
    for _ in range(repeats):
        begin = time.perf_counter()
        run(n)
        best = max(best, n * items_per_step / (time.perf_counter() - begin))
    return best


def repeat_calls(call: Callable[[], object]) -> Callable[[int], None]:
    """``run(n)``: n calls of ``call()`` (to time a one-step function with :func:`best_rate`)."""

    def run(n: int) -> None:
        for _ in range(n):
            call()

    return run


def interleaved_rounds(
    cases: Sequence[tuple[Callable[[], object], int]], rounds: int
) -> list[list[float]]:
    """Seconds per call of each case ``(fn, number)`` in every one of ``rounds``
    interleaved rounds: one list per case, one entry per round (for a spread).

    Each case is called once first (warm-up); then each round times ``number`` calls of
    every case in turn.
    """
    for fn, _ in cases:
        fn()
    times: list[list[float]] = [[] for _ in cases]
    for _ in range(rounds):
        for index, (fn, number) in enumerate(cases):
            begin = time.perf_counter()
            for _ in range(number):
                fn()
            times[index].append((time.perf_counter() - begin) / number)
    return times


def interleaved_rates(
    cases: Sequence[Callable[[], Callable[[int], None]]],
    rounds: int,
    min_seconds: float,
    **options: int,
) -> list[list[float]]:
    """Items per second of each case in every one of ``rounds`` interleaved rounds: one
    list per case, one entry per round. A case is a factory of ``run(n)``, called anew
    for each of its timings (so each starts from its own fresh state), then timed by
    :func:`best_rate` (``repeats=1``; ``options``: its keyword arguments)."""
    rates: list[list[float]] = [[] for _ in cases]
    for _ in range(rounds):
        for index, fresh in enumerate(cases):
            rates[index].append(best_rate(fresh(), min_seconds, 1, **options))
    return rates


def interleaved(cases: Sequence[tuple[Callable[[], object], int]], rounds: int) -> list[float]:
    """Best seconds per call of each case ``(fn, number)``, timed in interleaved rounds
    (:func:`interleaved_rounds`): each case keeps its best round."""
    return [min(times) for times in interleaved_rounds(cases, rounds)]


def best_of(measure: Callable[[], float], repeats: int) -> float:
    """The smallest of ``repeats`` calls of ``measure()`` (each returns a duration, s)."""
    return min(measure() for _ in range(repeats))
