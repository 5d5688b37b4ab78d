"""The ``finger`` commands as a user runs them: wall time and peak memory of each, in
a process of its own, and the import time of the modules they load.

One row per warm command with its target (numba's cache filled by an earlier run;
the median of ``WARM_RUNS``); the first runs on an empty numba cache are
``bench.bench_compile``'s rows. Peak memory is the largest resident set of the runs
(``/usr/bin/time -f %M``). Import rows: ``python -c "import M"`` minus
``python -c pass``, median of ``IMPORT_RUNS`` processes (docs/performance.md).
"""
from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import ROOT, Row, run_finger

PAPER = str(ROOT / "configs" / "paper.yaml")
WARM_RUNS = 3
IMPORT_RUNS = 5
#: Modules timed on import: what the commands load, and what they no longer load.
IMPORTS = ("numpy", "yaml", "click", "pyarrow.parquet", "mcap.writer", "tqdm", "scipy.linalg",
           "numba", "pandas", "matplotlib.pyplot", "pint", "core.config", "core.runs",
           "core.datasets", "core.model.api", "cli.main")


def import_seconds(module: str) -> float:
    """Median wall time of importing ``module`` in a fresh interpreter, less its start [s]."""
    def wall(code: str) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True)
        return time.perf_counter() - t0

    start = statistics.median(wall("pass") for _ in range(IMPORT_RUNS))
    return max(0.0, statistics.median(wall(f"import {module}") for _ in range(IMPORT_RUNS)) - start)


def _importable(module: str) -> bool:
    code = f"import importlib.util, sys; sys.exit(importlib.util.find_spec({module.split('.')[0]!r}) is None)"
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


def _help_imports() -> list[str]:
    """The heavy modules ``finger --help`` imports (none, by design)."""
    code = ("import sys\nfrom cli.main import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(' '.join(m for m in ('numpy', 'numba', 'pyarrow', 'yaml', 'core.model') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.split("\n")[-2].split() if out.stdout.strip() else []


def _runs(args_of, n: int, env=None) -> tuple[float, float]:
    """(median wall [s], largest peak RSS [MB]) of ``n`` runs of ``finger args_of(k)``."""
    walls, peak = [], 0.0
    for k in range(n):
        wall, rss = run_finger(args_of(k), env=env)
        walls.append(wall)
        peak = max(peak, rss or 0.0)
    return statistics.median(walls), peak


def compile_bytecode() -> None:
    """Write the bytecode of ``core`` and ``cli``, as an installed package has it (pip
    compiles it at install): with PYTHONDONTWRITEBYTECODE set, as in this project's
    sessions, every run would otherwise compile the sources again."""
    subprocess.run([sys.executable, "-m", "compileall", "-q", "core", "cli"], cwd=ROOT, check=True,
                   capture_output=True)


def command_rows(tmp: Path) -> list[Row]:
    out = lambda name: (lambda k: str(tmp / f"{name}-{k}"))  # noqa: E731
    rows = []
    compile_bytecode()
    help_wall, _ = _runs(lambda k: ["--help"], WARM_RUNS)
    heavy = _help_imports()
    rows.append(Row(f"finger --help [s]; heavy modules it imports: {', '.join(heavy) or 'none'}",
                    help_wall, None, None, None))
    run_finger(["-q", "sweep", PAPER, "-m", "a", "-o", out("fill")(0)])  # fills numba's cache
    wall, peak = _runs(lambda k: ["-q", "sweep", PAPER, "-m", "a", "-o", out("sweep")(k)], WARM_RUNS)
    rows.append(Row("warm `finger sweep configs/paper.yaml -m a` [s]", wall, 0.4, None, None))
    rows.append(Row("  its peak memory [MB]", peak, 150.0, None, None))
    wall, _ = _runs(lambda k: ["-q", "check", PAPER], WARM_RUNS)
    rows.append(Row("warm `finger check configs/paper.yaml` [s]", wall, 0.4, None, None))
    wall, peak = _runs(lambda k: ["-q", "error-study", "-o", out("error-study")(k)], WARM_RUNS)
    rows.append(Row("warm `finger error-study` (paper defaults: 111,100 QSM steps + exact KSM at "
                    f"each, datasets written) [s]; peak {peak:.0f} MB", wall, 2.0, None, None))
    wall, peak = _runs(lambda k: ["-q", "report", "-o", out("report")(k)], WARM_RUNS)
    rows.append(Row(f"warm `finger report`, empty output folder [s]; peak {peak:.0f} MB",
                    wall, 6.0, None, None))
    wall, peak = _runs(lambda k: ["-q", "sweep", PAPER, "-m", "a", "--model", "qsm", "--step", "0.02um",
                                  "-o", out("qsm")(k)], 1)
    rows.append(Row("`finger sweep configs/paper.yaml -m a --model qsm --step 0.02um` (10^6 steps) [s]",
                    wall, 4.0, None, None))
    rows.append(Row("  its peak memory [MB]", peak, 300.0, None, None))
    return rows


def import_rows() -> list[Row]:
    rows = []
    for module in IMPORTS:
        if not _importable(module):
            rows.append(Row(f"import {module} [s]: not installed", math.nan, None, None, None))
            continue
        rows.append(Row(f"import {module} [s]", import_seconds(module), None, None, None))
    return rows


def run() -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench-commands-") as tmp:
        return command_rows(Path(tmp)) + import_rows()


if __name__ == "__main__":  # python -m bench.bench_commands
    for row in run():
        print(f"{row.name:<100} {row.measured:10.3f}  {row.target if row.target is not None else '-'}")
