"""Benchmark of the QSM variants: cost per step against the paper's QSM.

``run()`` returns rows ``(name, measured, target, baseline, ratio)``:

* for each variant, the time per step of its compiled kernel on mechanism (a)
  [us] at 0.2 mm (100 steps, the issue's case) and 2 um (10^4 steps, where the
  per-call overhead vanishes); baseline = the paper's QSM (``qsm.sweep``) on
  the same grid, from the same start, timed in the same rounds (interleaved);
  ratio = measured / baseline; target = 3x the baseline for event+corrector
  (the issue's bound), none for the others;
* the accuracy bought: event+corrector's largest th_p error against the exact
  KSM at 0.2 mm [rad], target 1e-6 rad, baseline = the paper QSM's error,
  ratio = baseline / measured (how many times smaller).

Medians of ``ROUNDS`` rounds; each round runs every kernel until at least
``MIN_SECONDS`` have passed. Compilation is excluded (one warm-up call each).
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from bench import MIN_SECONDS, ROUNDS, Row  # the runner's row type and timing rounds

STEPS = (0.2e-3, 2e-6)  # [m]
TARGET_RATIO = 3.0  # event+corrector at most 3x the paper QSM's cost per step
TARGET_ERROR = 1e-6  # [rad] event+corrector at 0.2 mm against the exact KSM


def _label(step: float) -> str:
    return f"{step * 1e3:g} mm" if step >= 1e-4 else f"{step * 1e6:g} um"


def _per_step_seconds(kernels: dict, grid, p, psi, state, l_q) -> dict:
    """name -> median seconds per step, all kernels timed in the same interleaved rounds."""
    out = np.zeros((grid.size + 16, 8))
    for kernel in kernels.values():
        kernel(grid, p, psi, state, l_q, out)  # compile or load from the cache
    samples = {name: [] for name in kernels}
    for _ in range(ROUNDS):
        for name, kernel in kernels.items():
            calls, t0 = 0, time.perf_counter()
            while True:
                kernel(grid, p, psi, state, l_q, out)
                calls += 1
                elapsed = time.perf_counter() - t0
                if elapsed >= MIN_SECONDS:
                    break
            samples[name].append(elapsed / calls / (grid.size - 1))
    return {name: statistics.median(v) for name, v in samples.items()}


def run() -> list[Row]:
    from core.model import api, ksm
    from core.model.design import paper_design
    from core.model.qsm_variants import VARIANT_KERNELS
    from core.variant_study import run_variant_error_study

    p = paper_design("a").as_vector()
    rows = []
    for step in STEPS:
        grid = api.qsm_grid(15e-3, 35e-3, step)
        start = api.ksm_sweep(p, grid[:1]).rows[-1]
        psi = start[[ksm.C_THP, ksm.C_TH1]].copy()
        times = _per_step_seconds(VARIANT_KERNELS, grid, p, psi, int(start[ksm.C_STATE]),
                                  float(start[ksm.C_LQ]))
        base = times["paper"]
        for name, t in times.items():
            target = TARGET_RATIO * base * 1e6 if name == "event+corrector" else None
            rows.append(Row(f"QSM {name}, mechanism (a), {_label(step)} steps: time per step [us]",
                            t * 1e6, target, base * 1e6, t / base))
    study = run_variant_error_study(p, 15e-3, 35e-3, [0.2e-3], ["paper", "event+corrector"])
    err = {r["variant"]: r["max_error_theta_p_rad"] for r in study}
    rows.append(Row("QSM event+corrector, mechanism (a), 0.2 mm: max th_p error vs exact KSM [rad]",
                    err["event+corrector"], TARGET_ERROR, err["paper"], err["paper"] / err["event+corrector"]))
    return rows


if __name__ == "__main__":
    for row in run():
        target = "" if row.target is None else f"{row.target:.4g}"
        print(f"{row.name:80s} {row.measured:12.4g} {target:>10s} {row.baseline or 0:12.4g} {row.ratio or 0:8.3g}")
