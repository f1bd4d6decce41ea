"""Shared pieces of the benchmark scripts: machine description, timing, BENCHMARKS.md sections."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path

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


def host_probe() -> str:
    """How fast the host runs now: the numba ``stitch_batch`` of 100 actors (K = 90), 1 thread.

    The CPU time per actor, the median of 10 batches after one untimed; the machine is a VM
    whose speed changes with its host's other work (up to 3× on 2026-12-24), so each section
    says how fast it ran beside :data:`PROBE_QUIET_US`.
    """
    import us_core
    from benchmarks.scenes import KINDS, make_scene
    from us_core import _kernels

    if not (_kernels.USE_NUMBA and _kernels._NB is not None):
        return "Host probe: not run (numba off)."
    scenes = [make_scene(KINDS[i % 4], 100 + i, 60, 90) for i in range(100)]
    trajs, goals = [s.trajectory for s in scenes], [s.goal for s in scenes]
    us_core.stitch_batch(trajs, goals, threads=1)
    cpu = []
    for _ in range(10):
        c0 = time.process_time()
        us_core.stitch_batch(trajs, goals, threads=1)
        cpu.append((time.process_time() - c0) / len(scenes))
    low, high = PROBE_QUIET_US
    return (
        f"Host probe: numba `stitch_batch` (100 actors, K = 90, 1 thread) took "
        f"{1e6 * float(np.median(cpu)):.0f} µs CPU per actor ({low:.0f}–{high:.0f} when the "
        "host is quiet)."
    )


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
