"""The benchmarks' host probe: which calls count as run at the quiet host's speed."""

from __future__ import annotations

import time
from collections.abc import Iterator
from functools import partial

from benchmarks.common import PROBE_QUIET_LIMIT_US, HostProbe

QUIET, SLOW = PROBE_QUIET_LIMIT_US, PROBE_QUIET_LIMIT_US + 1.0


class Scripted(HostProbe):
    """A probe whose readings are given (no kernel runs), budget ``budget`` seconds."""

    def __init__(self, readings: list[float], budget: float = 30.0) -> None:
        self.available = True
        self.deadline = time.monotonic() + budget
        self._readings: Iterator[float] = iter(readings)
        self.reads = 0

    def read(self, batches: int = 3) -> float:
        self.reads += 1
        return next(self._readings)


def counting(n: int) -> tuple[list, list[int]]:
    """Calls that return their index (``n`` of them), and the log of their runs."""
    log: list[int] = []

    def call(i: int) -> int:
        log.append(i)
        return i

    return [lambda i=i: call(i) for i in range(n)], log


def test_at_quiet_speed_keeps_only_blocks_between_two_quiet_readings() -> None:
    calls, log = counting(3)
    # block=0: one call per block. Slow (wait), quiet+quiet (call 0 kept), quiet+slow (call 1
    # dropped), slow (wait), quiet+quiet (call 1 again), quiet+quiet (call 2).
    probe = Scripted([SLOW, QUIET, QUIET, QUIET, SLOW, SLOW, QUIET, QUIET, QUIET, QUIET])
    got, dropped = probe.at_quiet_speed(calls, block=0.0)
    assert got == [0, 1, 2]
    assert dropped == 1
    assert log == [0, 1, 1, 2]  # the dropped block's call ran again
    assert probe.reads == 10


def test_at_quiet_speed_gives_none_past_the_budget() -> None:
    calls, log = counting(2)
    probe = Scripted([SLOW] * 10_000, budget=0.05)
    got, dropped = probe.at_quiet_speed(calls, block=0.001)
    assert got == [None, None]
    assert (dropped, log) == (0, [])


def test_at_quiet_speed_runs_nothing_without_numba() -> None:
    calls, log = counting(2)
    probe = Scripted([])
    probe.available = False
    assert probe.at_quiet_speed(calls) == ([None, None], 0)
    assert log == []


def test_tagged_runs_each_call_once_and_marks_its_block() -> None:
    calls, log = counting(4)
    # Readings around the blocks of one call: q | q | s | q | q.
    probe = Scripted([QUIET, QUIET, SLOW, QUIET, QUIET])
    got, quiet_at = probe.tagged(calls, block=0.0)
    assert got == [0, 1, 2, 3] and log == [0, 1, 2, 3]
    assert quiet_at == [True, False, False, True]


def test_tagged_marks_nothing_quiet_without_numba() -> None:
    calls, log = counting(3)
    probe = Scripted([])
    probe.available = False
    got, quiet_at = probe.tagged(calls, block=0.0)
    assert got == [0, 1, 2] and quiet_at == [False] * 3


def test_pass_pair_runs_each_pass_in_a_row_and_alternates_which_goes_first() -> None:
    from benchmarks.bench_formulations import _pass_pair, _passes

    log: list[str] = []

    def call(name: str, i: int) -> int:
        log.append(f"{name}{i}")
        return i

    calls = [partial(call, "b", i) for i in range(3)]
    refs = [partial(call, "o", i) for i in range(3)]
    even = _pass_pair(calls, refs, 0)
    assert log == ["b0", "b1", "b2", "o0", "o1", "o2"]
    log.clear()
    _pass_pair(calls, refs, 1)
    assert log == ["o0", "o1", "o2", "b0", "b1", "b2"]
    # Per call: wall, CPU, the reference's wall on the same scene, the call's result.
    assert [r[3] for r in even] == [0, 1, 2]
    assert all(w >= 0.0 and c >= 0.0 and o >= 0.0 for w, c, o, _ in even)
    log.clear()
    wall, cpu, other, results = _passes(calls, refs, 3)
    # Two untimed passes, then three timed ones: each call once per pass.
    assert log.count("b0") == 5 and log.count("o2") == 5
    assert len(wall) == len(cpu) == len(other) == 9 and results == [0, 1, 2] * 3


def test_quiet_cell_counts_the_calls_of_the_passes_kept() -> None:
    from benchmarks.bench_formulations import _quiet_cell

    # Each pass: two calls of 100 and 300 µs beside references of 1 ms; block=0.5 s keeps
    # both passes in one block between two quiet readings.
    def one_pass() -> list[tuple[float, float, float, None]]:
        return [(1e-4, 1e-4, 1e-3, None), (3e-4, 3e-4, 1e-3, None)]

    probe = Scripted([QUIET, QUIET, QUIET])
    assert _quiet_cell(probe, [one_pass, one_pass]) == "200 µs (0.20, 4 calls in 2/2 passes)"
    assert _quiet_cell(Scripted([SLOW], budget=0.0), [one_pass]) == "–"
    # Single calls (:func:`_pair`'s figures), per actor of a batch of 10.
    single = [lambda: (2e-3, 2e-3, 4e-3, None)] * 3
    assert _quiet_cell(Scripted([QUIET] * 4), single, 10) == "200 µs (0.50, 3/3)"
    # Alone (nothing beside it): no ratio.
    assert _quiet_cell(Scripted([QUIET] * 4), single, 10, beside=False) == "200 µs (3/3)"
