"""Benchmarks of ``finger``: ``python -m bench`` or ``make bench``.

``bench.__main__`` times the compiled model against plain implementations
(``bench.baseline``: scalar Python, scipy) and the CLI commands, runs the
``run()`` of every ``bench/bench_*.py`` module, and prints one table with the
machine it ran on. Speed is measured here, never asserted in the tests.

A row is ``Row(name, measured, target, baseline, ratio)``: ``name`` carries
the unit, ``target`` is a number (same unit as ``measured``), a text such as
``"<= 1; >= 30x"``, or None; ``ratio`` is baseline / measured unless the
name says otherwise. Timings are medians of several rounds, compilation
excluded (one warm-up call first) unless the row says "cold".
"""
from __future__ import annotations

import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NamedTuple

ROOT = Path(__file__).resolve().parents[1]

ROUNDS = 7  # rounds per timing; the median is reported
MIN_SECONDS = 0.05  # each round repeats the call until this much time has passed


class Row(NamedTuple):
    name: str
    measured: float
    target: float | str | None
    baseline: float | None
    ratio: float | None


def seconds_per_call(fn: Callable[[], object], rounds: int = ROUNDS, min_seconds: float = MIN_SECONDS) -> float:
    """Median over ``rounds`` of the wall time of one call of ``fn`` [s] (call once before to warm up)."""
    samples = []
    for _ in range(rounds):
        calls, t0 = 0, time.perf_counter()
        while True:
            fn()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= min_seconds:
                break
        samples.append(elapsed / calls)
    return statistics.median(samples)


def run_finger(args, env=None, cwd=None) -> tuple[float, float | None]:
    """Run ``finger ARGS`` in a new process: (wall time [s], peak RSS [MB] or None)."""
    cmd = [sys.executable, "-c", "import sys; from cli.main import main; sys.argv[0] = 'finger'; main()", *args]
    stats = tempfile.NamedTemporaryFile(suffix=".time", delete=False)
    stats.close()
    timer = shutil.which("time") or ("/usr/bin/time" if os.path.exists("/usr/bin/time") else None)
    full = [timer, "-f", "%M", "-o", stats.name, *cmd] if timer else cmd
    t0 = time.perf_counter()
    proc = subprocess.run(full, cwd=cwd or ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"finger {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    rss = None
    if timer:
        text = Path(stats.name).read_text().split()
        rss = int(text[-1]) / 1024 if text and text[-1].isdigit() else None
    os.unlink(stats.name)
    return wall, rss


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gb() -> float | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def machine() -> dict:
    """What the numbers were measured on: CPU, cores, memory, load, library versions."""
    import llvmlite
    import numba
    import numpy
    import scipy

    info = {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "cores usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "memory [GB]": None if _memory_gb() is None else round(_memory_gb(), 1),
        "os": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "llvmlite": llvmlite.__version__,
        "numba threads": numba.config.NUMBA_NUM_THREADS,
    }
    if hasattr(os, "getloadavg"):
        info["load average (1, 5, 15 min)"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return info


def closed_form_qsm(p, grid):
    """The closed-form QSM of design ``p`` along ``grid`` [m] from its KSM solution at
    grid[0], ready to time: (kernel, (psi, state, l_q)). ``kernel()`` runs ``qsm.sweep``
    into one preallocated table, so a timing measures the compiled sweep alone."""
    import numpy as np

    from core.model import api, ksm, qsm

    start = api.ksm_sweep(p, grid[:1]).rows[-1]
    psi, state, l_q = start[[ksm.C_THP, ksm.C_TH1]].copy(), int(start[ksm.C_STATE]), float(start[ksm.C_LQ])
    out = np.zeros((grid.size, ksm.N_ROW))
    return (lambda: qsm.sweep(grid, p, psi, state, l_q, out)), (psi, state, l_q)
