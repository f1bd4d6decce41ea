"""Shared pieces of the benchmark scripts: machine description, timing, BENCHMARKS.md sections."""

from __future__ import annotations

import functools
import importlib.metadata
import math
import os
import platform
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np

BENCHMARKS_MD = Path(__file__).resolve().parents[1] / "BENCHMARKS.md"
PACKAGES = ("numpy", "shapely", "scipy", "numba", "osqp", "casadi", "cvxpy", "clarabel")


def quiet(load_before: float) -> str:
    """How quiet the machine was when a run started, from the 1-min load average then."""
    if load_before < 0.8:
        return "otherwise quiet"
    return (
        "not quiet when the run started (another job, or a benchmark that ran just before: "
        "the 1-min average keeps it for a minute)"
    )


#: The host probe's figure on this machine when its host is quiet (2026-12-24, several runs).
PROBE_QUIET_US = (44.0, 47.0)


#: A probe reading up to this is the host at its quiet speed (the quiet figure's top, 1.3×):
#: the figures "at the quiet host's speed" keep only times taken between two such readings.
PROBE_QUIET_LIMIT_US = 60.0

T = TypeVar("T")


class HostProbe:
    """The host probe: numba ``stitch_batch`` of 100 actors (K = 90) on 1 thread, CPU per actor.

    The machine is a VM whose speed changes with its host's other work, also when nothing else
    runs in it: 1.3–3× slower than its quiet speed (:data:`PROBE_QUIET_US`) for spells of
    seconds to minutes. So each section says how fast the host ran, and a target's figure is
    also measured at the host's quiet speed (:meth:`at_quiet_speed`, :meth:`tagged`).
    ``available`` is false without numba (then nothing is read); ``budget`` is how long
    [s] the quiet passes of this probe may take in all, waiting included.
    """

    def __init__(self, budget: float = 300.0) -> None:
        import us_core
        from benchmarks.scenes import KINDS, make_scene
        from us_core import _kernels

        self.available = _kernels._NB is not None
        self._kernels = _kernels
        scenes = [make_scene(KINDS[i % 4], 100 + i, 60, 90) for i in range(100)]
        self._args = ([s.trajectory for s in scenes], [s.goal for s in scenes])
        self._stitch = us_core.stitch_batch
        self.deadline = time.monotonic() + budget
        if self.available:
            self.read(1)  # the JIT, untimed

    def read(self, batches: int = 3) -> float:
        """µs of CPU per actor, the median of ``batches`` batches (3: about 15–40 ms).

        Always on the compiled path, also while a benchmark times the numpy one.
        """
        cpu = []
        before, self._kernels.USE_NUMBA = self._kernels.USE_NUMBA, True
        try:
            for _ in range(batches):
                c0 = time.process_time()
                self._stitch(*self._args, threads=1)
                cpu.append((time.process_time() - c0) / len(self._args[0]))
        finally:
            self._kernels.USE_NUMBA = before
        return 1e6 * float(np.median(cpu))

    def at_quiet_speed(
        self, calls: Sequence[Callable[[], T]], block: float = 0.5
    ) -> tuple[list[T | None], int]:
        """Each call's result from a run at the host's quiet speed (None where none came).

        The calls run in order, in blocks of about ``block`` seconds between two readings; a
        block counts only when both are within :data:`PROBE_QUIET_LIMIT_US`, else its calls
        run again in a later block (so a call must give the same figure when repeated: no
        first-call caches in it). While the host is slow it is only read, every ``block``
        seconds. Past the probe's ``budget`` the calls left get None. Also returns how many
        blocks were discarded.
        """
        out: list[T | None] = [None] * len(calls)
        nxt, dropped = 0, 0
        while self.available and nxt < len(calls) and time.monotonic() < self.deadline:
            if self.read() > PROBE_QUIET_LIMIT_US:
                time.sleep(block)
                continue
            start, t0 = nxt, time.monotonic()
            got: list[T] = []
            while nxt < len(calls) and (not got or time.monotonic() - t0 < block):
                got.append(calls[nxt]())
                nxt += 1
            if self.read() <= PROBE_QUIET_LIMIT_US:
                out[start:nxt] = got
            else:
                nxt, dropped = start, dropped + 1
        return out, dropped

    def tagged(
        self, calls: Sequence[Callable[[], T]], block: float = 0.5
    ) -> tuple[list[T], list[bool]]:
        """Each call's result from one run as it comes, and whether the host was quiet then.

        For calls that must run once (a first call that builds a cache): they run in order
        in blocks of about ``block`` seconds between readings, and a call counts as at quiet
        speed when both readings around its block are within :data:`PROBE_QUIET_LIMIT_US`.
        """
        out: list[T] = []
        quiet_at: list[bool] = []
        before = self.read() if self.available else math.inf
        while len(out) < len(calls):
            start, t0 = len(out), time.monotonic()
            while len(out) < len(calls) and (len(out) == start or time.monotonic() - t0 < block):
                out.append(calls[len(out)]())
            after = self.read() if self.available else math.inf
            quiet_at += [max(before, after) <= PROBE_QUIET_LIMIT_US] * (len(out) - start)
            before = after
        return out, quiet_at


@functools.cache
def _probe() -> HostProbe:
    return HostProbe()


def host_probe() -> str:
    """How fast the host runs now (:class:`HostProbe`): the median of 10 batches."""
    probe = _probe()
    if not probe.available:
        return "Host probe: not run (numba off)."
    low, high = PROBE_QUIET_US
    return (
        f"Host probe: numba `stitch_batch` (100 actors, K = 90, 1 thread) took "
        f"{probe.read(10):.0f} µs CPU per actor ({low:.0f}–{high:.0f} when the host is quiet)."
    )


def quiet_pass(probe: HostProbe, calls: Sequence[Callable[[], T]]) -> list[T]:
    """:meth:`HostProbe.at_quiet_speed` of ``calls``: the results that came (in order)."""
    got, _ = probe.at_quiet_speed(calls)
    return [g for g in got if g is not None]


def machine() -> str:
    """One paragraph naming the machine, the Python, the package versions and the host probe."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    versions = []
    for name in PACKAGES:
        try:
            versions.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{name} (not installed)")
    blas = " ".join(f"{k}={os.environ[k]}" for k in ("OPENBLAS_CORETYPE",) if k in os.environ)
    return (
        f"Machine: {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}; {', '.join(versions)}"
        + (f"; {blas}" if blas else "")
        + f". Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
        + host_probe()
    )


def timings(fn: Callable[[], object], repeats: int, warmup: int = 3) -> np.ndarray:
    """Wall times [s] of ``repeats`` calls after ``warmup`` untimed ones (perf_counter_ns)."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = (time.perf_counter_ns() - t0) * 1e-9
    return out


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_section(
    name: str, body: str, path: Path = BENCHMARKS_MD, after: str | None = None
) -> None:
    """Replace (or add) the section between ``<!-- name:start -->`` and ``<!-- name:end -->``.

    A new section goes right after section ``after`` where that one exists, else at the end.
    """
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    block = f"{start}\n{body.strip()}\n{end}"
    head = "# Benchmarks\n\nWritten by the scripts in `benchmarks/`; each refreshes its section.\n"
    text = path.read_text() if path.exists() else head
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    later = f"<!-- {after}:end -->" if after else None
    if pattern.search(text):
        text = pattern.sub(lambda _: block, text)
    elif later and later in text:
        text = text.replace(later, f"{later}\n\n{block}", 1)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.write_text(text)
