"""Error study of the QSM variants against the exact KSM (the paper's Fig. 6, extended).

For each step size the rho0 grid of ``core.model.api.qsm_grid`` is run once
with the exact KSM (located contact events; its grid rows are the reference)
and once per QSM variant; each record gives the discrepancy of th_p (and th_q)
along the sweep and the measured wall time of the variant's run (the compiled
stepping loop only, from the same KSM start row, compilation excluded).
Wall times are measurements: they belong in provenance, not in datasets that
must be reproducible byte for byte.

SI units: rho0 and steps [m], angles and errors [rad], times [s].
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from .model import ksm
from .model.api import design_vector, ksm_rows, qsm_grid
from .model.api_variants import DEFAULT_VARIANT, canonical_variant, qsm_variant_rows
from .model.qsm_variants import distal_angles, polished_rows

ERROR_FLOOR_RAD = 1e-8  # [rad] errors below this are at the exact KSM's own accuracy (its residual
#                         tolerance leaves th_p errors up to ~7e-9 rad before contact, where K_pp is
#                         small): left out of order fits; each record also measures it on its grid
POLISH_ITERATIONS = 3  # Newton iterations that take the KSM rows to round-off, for that measure
RECORD_UNITS = {
    "variant": "", "step_m": "m", "steps": "1", "rows": "1", "events": "1",
    "max_error_theta_p_rad": "rad", "max_error_rho0_m": "m", "end_error_theta_p_rad": "rad",
    "max_error_theta_q_rad": "rad", "end_error_theta_q_rad": "rad",
    "newton_iterations": "1", "wall_time_s": "s", "time_per_step_s": "s",
    "reference_error_theta_p_rad": "rad",
}


def run_variant_error_study(p, rho0_start: float, rho0_stop: float, steps, variants=(DEFAULT_VARIANT,),
                            *, repeats: int = 1, references=None) -> list[dict]:
    """One record per (step, variant): the th_p and th_q errors against the exact KSM and the wall time.

    ``reference_error_theta_p_rad`` is the KSM reference's own error on that
    grid (its rows against the same rows after ``POLISH_ITERATIONS`` more
    Newton iterations): errors below it are not the variant's.

    ``p``: FingerDesign or design vector; ``rho0_start``, ``rho0_stop`` [m];
    ``steps``: QSM step sizes [m]; ``variants``: names of
    ``core.model.api_variants.VARIANTS``; the wall time is the median of
    ``repeats`` runs; ``references``: step -> the exact KSM's rows on that
    step's grid without event rows (``reference_rows``), where already computed.
    Records are dicts with the keys of ``RECORD_UNITS``, in the order steps x
    variants as given. Raises ``ModelError`` if a run fails.
    """
    p = design_vector(p)
    names = [canonical_variant(v) for v in variants]
    _warm_up(p, rho0_start, rho0_stop, names)
    records = []
    for step in steps:
        grid = qsm_grid(rho0_start, rho0_stop, float(step))
        ref_rows = (references or {}).get(step)
        if ref_rows is None:
            ref_rows = reference_rows(p, grid)
        start = ref_rows[0]
        ref_th_q = distal_angles(ref_rows, p)
        polished = polished_rows(ref_rows, p, POLISH_ITERATIONS)
        ref_error = float(np.max(np.abs(polished[:, ksm.C_THP] - ref_rows[:, ksm.C_THP])))
        for name in names:
            times = []
            for _ in range(max(1, int(repeats))):
                t0 = time.perf_counter()
                rows = qsm_variant_rows(p, grid, name, start=start)
                times.append(time.perf_counter() - t0)
            record = _record(name, float(step), grid, rows, ref_rows, ref_th_q, p, statistics.median(times))
            record["reference_error_theta_p_rad"] = ref_error
            records.append(record)
    return records


def reference_rows(p, grid) -> np.ndarray:
    """The exact KSM's sweep rows (``ksm.C_*``; no derived columns: at 0.2 um these are
    10^5 points) on ``grid`` [m], without the rows of located contact events."""
    rows = ksm_rows(p, grid, exact=True)
    return rows[rows[:, ksm.C_EVENT] == 0.0]


def _record(name, step, grid, rows, ref_rows, ref_th_q, p, wall) -> dict:
    on_grid = rows[rows[:, ksm.C_EVENT] == 0.0]
    e_p = np.abs(on_grid[:, ksm.C_THP] - ref_rows[:, ksm.C_THP])
    e_q = np.abs(distal_angles(on_grid, p) - ref_th_q)
    k = int(np.argmax(e_p))
    return {
        "variant": name, "step_m": step, "steps": int(grid.size - 1), "rows": int(rows.shape[0]),
        "events": int(rows.shape[0] - on_grid.shape[0]),
        "max_error_theta_p_rad": float(e_p[k]), "max_error_rho0_m": float(on_grid[k, ksm.C_RHO0]),
        "end_error_theta_p_rad": float(e_p[-1]),
        "max_error_theta_q_rad": float(np.max(e_q)), "end_error_theta_q_rad": float(e_q[-1]),
        "newton_iterations": int(rows[:, ksm.C_ITER].sum()),
        "wall_time_s": float(wall), "time_per_step_s": float(wall / max(1, grid.size - 1)),
    }


def _warm_up(p, rho0_start, rho0_stop, names) -> None:
    """Compile (or load from the cache) every kernel before anything is timed."""
    grid = np.linspace(rho0_start, rho0_start + 1e-3 * (rho0_stop - rho0_start), 3)
    start = ksm_rows(p, grid[:1])[-1]
    for name in names:
        qsm_variant_rows(p, grid, name, start=start)


# --------------------------------------------------------------------------
# Orders of convergence
# --------------------------------------------------------------------------
def fit_order(steps, errors, floor: float = ERROR_FLOOR_RAD) -> float | None:
    """Least-squares slope of log(error) against log(step): the observed order.

    Points with error <= ``floor`` [rad] (the reference's own accuracy) are
    left out; None when fewer than two distinct steps remain.
    """
    s = np.asarray(steps, dtype=float)
    e = np.asarray(errors, dtype=float)
    keep = np.isfinite(e) & (e > floor) & (s > 0)
    if np.unique(s[keep]).size < 2:
        return None
    slope, _ = np.polyfit(np.log(s[keep]), np.log(e[keep]), 1)
    return float(slope)


def fitted_orders(records, key: str = "max_error_theta_p_rad", floor: float = ERROR_FLOOR_RAD) -> dict:
    """variant -> observed order of ``key`` over the records' step sizes (None if not measurable)."""
    out = {}
    for name in dict.fromkeys(r["variant"] for r in records):
        mine = [r for r in records if r["variant"] == name]
        out[name] = fit_order([r["step_m"] for r in mine], [r[key] for r in mine], floor)
    return out


def by_variant(records) -> dict:
    """variant -> its records sorted by decreasing step."""
    out = {}
    for r in records:
        out.setdefault(r["variant"], []).append(r)
    return {k: sorted(v, key=lambda r: -r["step_m"]) for k, v in out.items()}

