"""Benchmark of ``finger design-map`` on a linkage config: configs/three-phalanx.yaml,
mechanism stick, a 100 x 100 grid of (return_2 stiffness, actuator stiffness), 201
command points per design, on a LocalCluster of 2 workers (core.linkage_design_map,
fast path): the map of 10^4 designs whose target is <= 30 s warm on 2 cores, measured
whole (manifest included).

``run()`` returns rows ``(name, measured, target, baseline, ratio)``. The baseline
of the map is its designs' cost in this process, one after the other (the cost per
design measured on SAMPLE designs spread over the grid, times the designs): ratio =
measured / baseline, so 0.5 is two workers with no overhead.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench import Row  # the runner's row type

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "three-phalanx.yaml"
VARY = ("linkage.springs.return_2.stiffness=50:800 N/m:100:log",
        "linkage.actuator.stiffness=0.05:1 N*m/rad:100:log")
POINTS, WORKERS, TARGET_S = 201, 2, 30.0
SAMPLE = 400  # designs timed serially for the baseline (every 25th of the grid)


def _spec(chunk_size: int = 0):
    from core import linkage_design_map as ldm
    from core.linkage_config import load_linkage_config

    return ldm.grid_spec(load_linkage_config(CONFIG), "stick", VARY, chunk_size, points=POINTS)


def _one_map(spec) -> tuple[float, object]:
    """Wall time [s] of one full map into a fresh folder (manifest included), and its MapRun."""
    from core import linkage_design_map as ldm

    with tempfile.TemporaryDirectory(prefix="bench-linkage-map-") as tmp:
        t0 = time.perf_counter()
        run = ldm.run_design_map(spec, tmp, n_workers=WORKERS)
        ldm.write_manifest(tmp, spec, ldm.manifest_study(spec, run))
        wall = time.perf_counter() - t0
    if not run.complete:
        raise RuntimeError(f"linkage design map incomplete: {run.failed_chunks}")
    return wall, run


def serial_per_design(spec, fast: bool | None = None) -> float:
    """Seconds per design in this process on SAMPLE designs spread over the grid."""
    from core import linkage_design_map as ldm

    ldm.warm_up()
    step = max(1, spec.n_designs // SAMPLE)
    designs = list(range(0, spec.n_designs, step))
    varied = spec.varied(designs)
    t0 = time.perf_counter()
    for k in range(len(designs)):
        ldm.design_row(spec, {n: float(v[k]) for n, v in varied.items()}, fast=fast)
    return (time.perf_counter() - t0) / len(designs)


def run(repeats: int = 1) -> list[Row]:
    """The benchmark rows (medians over ``repeats`` maps of 10^4 designs)."""
    spec = _spec()  # the default chunking: about 64 chunks, balanced over the workers
    maps = [_one_map(spec) for _ in range(repeats)]
    runs = [r for _, r in maps]
    wall = statistics.median(w for w, _ in maps)
    startup = statistics.median(r.startup_seconds for r in runs)
    compute = statistics.median(r.compute_seconds for r in runs)
    workers = runs[0].workers
    n = spec.n_designs
    in_chunks = statistics.median(r.chunk_seconds for r in runs) / n  # a worker's own time
    serial = serial_per_design(spec)
    slow = serial_per_design(spec, fast=False)
    label = (f"linkage design map, three-phalanx, {spec.shape[0]}x{spec.shape[1]} designs x "
             f"{spec.sweep.points} points on {workers} cores")
    return [
        Row(f"{label}: total, measured, warm [s]", wall, TARGET_S, serial * n, wall / (serial * n)),
        Row("  cluster start + worker warm-up [s]", startup, None, None, None),
        Row("  compute, first task to last part [s]", compute, None, serial * n / workers,
            compute / (serial * n / workers)),
        Row("  KSM + diagnostics per design per core, fast path [ms]", compute / n * workers * 1e3,
            None, serial * 1e3, compute / n * workers / serial),
        Row("  same, inside the workers' chunks (sum of chunk times / designs) [ms]",
            in_chunks * 1e3, None, serial * 1e3, in_chunks / serial),
        Row("  per design, this process, recompiling every design [ms]", slow * 1e3, None,
            serial * 1e3, slow / serial),
    ]


if __name__ == "__main__":
    for row in run():
        target = "" if row.target is None else f"<= {row.target:g}"
        base = "" if row.baseline is None else f"{row.baseline:.4g}"
        ratio = "" if row.ratio is None else f"{row.ratio:.3g}"
        print(f"{row.name:<100} {row.measured:>9.4g} {target:>8} {base:>9} {ratio:>6}")
