"""Benchmark of ``finger design-map``: a 100 x 100 grid over (k_p, k_1)
of mechanism (c), 201 rho0 points per design, on the default LocalCluster.

``run()`` returns rows ``(name, measured, target, baseline, ratio)``:

* the whole map, cluster start to the last part and the manifest written
  [s], against the 60 s target; baseline = the same designs run serially in
  this process (per-design time measured on a sample of the grid, in the same
  run, times the number of designs); ratio = measured / baseline (< 1: the
  cluster is faster than one process);
* its parts: cluster start (with the client's load of the numba cache), the
  slowest worker's warm-up, the compute wall time;
* the KSM + diagnostics cost per design and per core, against the serial one
  (ratio = measured / baseline: the parallel overhead, 1 when the workers
  get full cores).

With ``cold=True`` a fresh process also compiles the kernels into an empty
numba cache (what the first run after an install pays once).
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import Row  # the runner's row type

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
VARY = ("k_p=0.01:10 N*mm/rad:100:log", "k_1=0.1:10 N*mm/rad:100:log")
TARGET_S = 60.0
SAMPLE = 500  # designs timed serially for the baseline


def _spec():
    from core import design_map as dm
    from core.config import load_config

    return dm.grid_spec(load_config(PAPER), "c", VARY)


def _one_map(spec) -> tuple[float, object]:
    """Wall time [s] of one full map into a fresh folder, and its MapRun."""
    from core import design_map as dm

    with tempfile.TemporaryDirectory(prefix="bench-design-map-") as tmp:
        t0 = time.perf_counter()
        run = dm.run_design_map(spec, tmp)
        dm.write_manifest(tmp, spec, dm.manifest_study(spec, run))
        wall = time.perf_counter() - t0
    if not run.complete:
        raise RuntimeError(f"design map incomplete: {run.failed_chunks}")
    return wall, run


def _serial_per_design(spec) -> float:
    """Seconds per design in this process, on SAMPLE designs spread over the grid."""
    from core import design_map as dm

    dm.warm_up()
    step = max(1, spec.n_designs // SAMPLE)
    designs = range(0, spec.n_designs, step)
    vectors, rho0s = spec.design_vectors(designs), spec.rho0s()
    t0 = time.perf_counter()
    for p in vectors:
        dm.design_metrics(p, rho0s)
    return (time.perf_counter() - t0) / len(vectors)


def cold_compile_seconds() -> float:
    """Seconds for a fresh process to compile every kernel a map uses into an empty cache."""
    code = ("import time; t = time.perf_counter(); from core import design_map as dm; "
            "dm.warm_up(); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory(prefix="bench-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                             capture_output=True, text=True)
    return float(out.stdout.split()[-1])


def run(repeats: int = 1, cold: bool = False) -> list[Row]:
    """The benchmark rows (medians over ``repeats`` maps)."""
    spec = _spec()
    maps = [_one_map(spec) for _ in range(repeats)]
    wall = statistics.median(w for w, _ in maps)
    runs = [r for _, r in maps]
    startup = statistics.median(r.startup_seconds for r in runs)
    warm = statistics.median(max(r.warmup_seconds.values()) for r in runs)
    compute = statistics.median(r.compute_seconds for r in runs)
    workers = runs[0].workers
    serial = _serial_per_design(spec)
    n = spec.n_designs
    label = f"design map {spec.shape[0]}x{spec.shape[1]} (k_p, k_1), mechanism c, " \
            f"{spec.rho0_points} rho0, {workers} workers"
    per_core = compute * workers / n
    rows = [
        Row(f"{label}: total [s]", wall, TARGET_S, serial * n, wall / (serial * n)),
        Row("  cluster start + client cache load [s]", startup, None, None, None),
        Row("  worker warm-up, slowest [s]", warm, None, None, None),
        Row("  compute, first task to last part [s]", compute, None, serial * n / workers,
            compute / (serial * n / workers)),
        Row("  KSM + diagnostics per design per core [ms]", per_core * 1e3, None, serial * 1e3,
            per_core / serial),
    ]
    if cold:
        rows.append(Row("  numba compile into an empty cache (once) [s]", cold_compile_seconds(),
                        None, None, None))
    return rows


if __name__ == "__main__":
    for row in run(cold="--cold" in sys.argv):
        target = "" if row.target is None else f"<= {row.target:g}"
        base = "" if row.baseline is None else f"{row.baseline:.4g}"
        ratio = "" if row.ratio is None else f"{row.ratio:.3g}"
        print(f"{row.name:<72} {row.measured:>9.4g} {target:>8} {base:>9} {ratio:>6}")
