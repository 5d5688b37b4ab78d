"""``python -m bench``: the project's benchmark table, plus every ``bench/bench_*.py``.

    python -m bench                 # everything (several minutes: CLI runs, cold compiles)
    python -m bench --no-cli        # model kernels only
    python -m bench --only core     # this module's rows; --only NAME picks bench_NAME.py
    python -m bench --only cli      # the commands' rows (bench_commands.py)

Each figure is one row: measured (median of several rounds),
target, baseline measured in the same run, ratio = baseline / measured.
Baselines: a plain scalar-Python implementation of the same QSM step
(``bench.baseline``), and ``scipy.optimize.root`` (hybr, finite-difference
Jacobian) warm-started with the same tangent predictor for the KSM.
"""
from __future__ import annotations

import argparse
import importlib
import math
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench import Row, closed_form_qsm, machine, seconds_per_call

ROOT = Path(__file__).resolve().parents[1]
GRID = (15e-3, 35e-3)  # the paper's rho0 sweep [m] (reading R11, docs/reading.md)
PAPER_MATLAB = ("paper (Matlab): KSM about 10 ms per configuration; QSM below 0.3 ms per step; "
                "100 steps 30 ms, 10^3 0.20 s, 10^4 2 s, 10^5 20 s")


# --------------------------------------------------------------------------
# Model kernels
# --------------------------------------------------------------------------
def _qsm_rows(p) -> list[Row]:
    from bench.baseline import PlainFinger
    from core.model import api, ksm, qsm

    rows = []
    grid = api.qsm_grid(*GRID, 0.2e-6)  # 10^5 steps
    kernel, (psi, state, l_q) = closed_form_qsm(p, grid)
    kernel()
    per_step = seconds_per_call(kernel, rounds=5, min_seconds=0.0) / (grid.size - 1)
    # Plain Python on the 20 um grid (10^3 steps through all three contact states).
    coarse = api.qsm_grid(*GRID, 20e-6)
    plain = PlainFinger(p)
    ref = np.zeros((coarse.size, ksm.N_ROW))
    qsm.sweep(coarse, p, psi, state, l_q, ref)
    path = plain.qsm_sweep(coarse, psi[0], psi[1], state, l_q)
    dev = max(abs(a - b) for r, q in zip(path, ref) for a, b in zip(r[:2], q[[ksm.C_THP, ksm.C_TH1]]))
    if dev > 1e-9 or [r[2] for r in path] != list(ref[:, ksm.C_STATE]):
        raise RuntimeError(f"plain-Python QSM baseline disagrees with the compiled one ({dev:.3g} rad)")
    base = seconds_per_call(lambda: plain.qsm_sweep(coarse, psi[0], psi[1], state, l_q),
                            rounds=3, min_seconds=0.0) / (coarse.size - 1)
    rows.append(Row("QSM step, mechanism (a), 10^5 steps of 0.2 um, compiled qsm.sweep [us/step]",
                    per_step * 1e6, "<= 1; >= 30x", base * 1e6, base / per_step))
    e2e = seconds_per_call(lambda: api.qsm_sweep(p, grid, start=None), rounds=3, min_seconds=0.0)
    rows.append(Row("QSM 10^5 steps, api.qsm_sweep incl. KSM start + derived columns [s]",
                    e2e, None, 20.0, 20.0 / e2e))
    return rows


def _ksm_rows(p) -> list[Row]:
    from bench.baseline import PlainFinger, scipy_ksm
    from core.model import api, ksm, statics
    from core.model.design import I_KRHO, I_L

    grid = np.linspace(*GRID, 201)
    start = api.rest_configuration(p)
    out = np.zeros((grid.size + 2 * api.MAX_EVENTS, ksm.N_ROW))
    kernel = lambda: ksm.sweep(grid, p, start, 0, 0.0, True, out)  # noqa: E731
    n_rows = kernel()[0]
    per_point = seconds_per_call(kernel) / n_rows
    rows_ = out[:n_rows]
    grid_rows = rows_[rows_[:, ksm.C_EVENT] == 0.0]
    plain = PlainFinger(p)
    tol = [ksm.RESIDUAL_TOL * p[I_KRHO] * r[ksm.C_RHO0] * p[I_L] for r in grid_rows]

    def worst(sol):  # max |S|_inf / tolerance over the grid
        return max(max(abs(s) for s in plain.residual(x[0], x[1], r[ksm.C_RHO0], int(r[ksm.C_STATE]),
                                                       r[ksm.C_LQ])) / t for x, r, t in zip(sol, grid_rows, tol))

    # scipy's loosest xtol that still meets the KSM's residual tolerance at every point.
    xtol = next((x for x in (1e-9, 1e-10, 1e-11, 1e-12, 1e-13) if worst(scipy_ksm(plain, grid_rows, xtol=x)) <= 1.0),
                None)
    if xtol is None:
        raise RuntimeError("scipy baseline misses the KSM tolerance even at xtol = 1e-13")
    n = len(grid_rows) - 1
    base = seconds_per_call(lambda: scipy_ksm(plain, grid_rows, xtol=xtol), rounds=3, min_seconds=0.0) / n
    compiled_S = lambda a, b, r0, st, lq: statics.residual(a, b, r0, p, st, lq)  # noqa: E731
    base_c = seconds_per_call(lambda: scipy_ksm(plain, grid_rows, residual=compiled_S, xtol=xtol),
                              rounds=3, min_seconds=0.0) / n
    return [
        Row(f"KSM exact sweep, mechanism (a), 201 points + 2 events, per equilibrium [us] "
            f"(baseline: scipy root, hybr, FD Jacobian, xtol {xtol:g}, on a plain-Python S)",
            per_point * 1e6, "<= 5; >= 100x", base * 1e6, base / per_point),
        # Not the baseline (a user writes S in Python), shown for scale: how much
        # of the ratio is the compiled S, how much the compiled Newton and predictor.
        Row("  for scale, not a target: scipy root on this tool's compiled S [us]", per_point * 1e6, None,
            base_c * 1e6, base_c / per_point),
    ]


def _perturbed(rng, n):
    """n designs around the paper's mechanisms a-d (stiffnesses +-2 %), with the nominal
    exact-KSM solution at a random grid point of each: (P, rho0, guess, state, l_q)."""
    from core.model import api, ksm
    from core.model.design import I_K1, I_KCP, I_KCQ, I_KRHO, paper_design

    grid = np.linspace(*GRID, 201)
    nominal = []
    for m in "abcd":
        p = paper_design(m).as_vector()
        r = api.ksm_sweep(p, grid).rows
        nominal.append((p, r[r[:, ksm.C_EVENT] == 0.0]))
    which = rng.integers(0, 4, n)
    point = rng.integers(1, grid.size, n)
    P = np.array([nominal[w][0] for w in which])
    for i in (I_K1, I_KRHO, I_KCP, I_KCQ):
        P[:, i] *= 1.0 + 0.02 * rng.uniform(-1.0, 1.0, n)
    R = np.array([nominal[w][1][j] for w, j in zip(which, point)])
    return (P, R[:, ksm.C_RHO0].copy(), R[:, [ksm.C_THP, ksm.C_TH1]].copy(),
            R[:, ksm.C_STATE].astype(np.int64), R[:, ksm.C_LQ].copy())


def _with_threads(k, fn):
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(min(k, numba.config.NUMBA_NUM_THREADS))
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


def _batch_rows() -> list[Row]:
    import numba

    from core.model import api, batch

    rng = np.random.default_rng(5)
    n = 20000
    P, rho0, guess, state, l_q = _perturbed(rng, n)
    solve = lambda: batch.solve(P, rho0, guess, state, l_q, check=False)  # noqa: E731
    res = solve()
    ok = res.ok.mean()
    t1 = _with_threads(1, lambda: seconds_per_call(solve, rounds=5, min_seconds=0.0)) / n
    threads = numba.config.NUMBA_NUM_THREADS
    tk = _with_threads(threads, lambda: seconds_per_call(solve, rounds=5, min_seconds=0.0)) / n
    m = 500
    base = seconds_per_call(lambda: [api.solve_equilibrium(P[i], rho0[i], guess[i], state[i], l_q[i])
                                     for i in range(m)], rounds=3, min_seconds=0.0) / m
    rows = [
        Row(f"batch.solve: {n} independent (design, rho0) equilibria, Newton from a nominal solution, "
            f"1 thread [us per equilibrium] ({ok:.1%} converged; baseline: api.solve_equilibrium loop)",
            t1 * 1e6, 2.0, base * 1e6, base / t1),
        Row(f"  same, {threads} threads [us per equilibrium per core]", tk * threads * 1e6, 2.0, t1 * 1e6,
            t1 / (tk * threads)),
    ]
    grid = np.linspace(*GRID, 201)
    D = P[:64]
    sweeps = lambda: batch.ksm_sweeps(D, grid, check=False)  # noqa: E731
    counts = sweeps().counts.sum()
    s1 = _with_threads(1, lambda: seconds_per_call(sweeps, rounds=3, min_seconds=0.0)) / counts
    sk = _with_threads(threads, lambda: seconds_per_call(sweeps, rounds=3, min_seconds=0.0)) / counts
    rows.append(Row(f"batch.ksm_sweeps: 64 designs x 201 points (exact KSM), 1 thread [us per equilibrium]",
                    s1 * 1e6, 2.0, None, None))
    rows.append(Row(f"  same, {threads} threads [us per equilibrium per core]", sk * threads * 1e6, 2.0,
                    s1 * 1e6, s1 / (sk * threads)))
    pts = lambda: batch.ksm_points(P[:200], rho0[:200], check=False)  # noqa: E731
    pts()
    tp = _with_threads(1, lambda: seconds_per_call(pts, rounds=3, min_seconds=0.0)) / 200
    rows.append(Row("batch.ksm_points: equilibria from the open finger (approach in 0.5 mm steps), "
                    "1 thread [us per equilibrium]", tp * 1e6, None, None, None))
    return rows


def _stepper_rows(p) -> list[Row]:
    from bench.baseline import PlainFinger
    from core.model import ksm
    from core.model.stepper import QSMStepper

    n, d = 5000, 0.2e-6
    first = QSMStepper(p, GRID[0])
    x0 = first.row()
    samples, plain_samples = [], []
    plain = PlainFinger(p)
    for _ in range(5):
        s = QSMStepper(p, GRID[0], psi=x0[[ksm.C_THP, ksm.C_TH1]], state=int(x0[ksm.C_STATE]), l_q=x0[ksm.C_LQ])
        s.step(d)
        t0 = time.perf_counter()
        for _ in range(n):
            s.step(d)
        samples.append((time.perf_counter() - t0) / n)
        a, b, st, lq, r = x0[ksm.C_THP], x0[ksm.C_TH1], int(x0[ksm.C_STATE]), x0[ksm.C_LQ], GRID[0]
        t0 = time.perf_counter()
        for _ in range(n // 10):
            a, b, st, lq = plain.qsm_step(a, b, r, d, st, lq)
            r += d
        plain_samples.append((time.perf_counter() - t0) / (n // 10))
    t, base = statistics.median(samples), statistics.median(plain_samples)
    return [Row("QSMStepper.step(drho0) called from Python, mechanism (a) [us per call] "
                "(baseline: plain-Python step)", t * 1e6, 5.0, base * 1e6, base / t)]


def core_rows() -> list[Row]:
    from core.model.design import paper_design

    p = paper_design("a").as_vector()
    return _qsm_rows(p) + _ksm_rows(p) + _batch_rows() + _stepper_rows(p)


# --------------------------------------------------------------------------
# Other benchmark modules and the table
# --------------------------------------------------------------------------
def module_rows(only=None) -> list[tuple[str, list[Row]]]:
    """(module, rows) of every bench/bench_*.py with a ``run()``, errors as a row."""
    out = []
    for path in sorted(Path(__file__).parent.glob("bench_*.py")):
        name = path.stem
        if only is not None and name.removeprefix("bench_") not in only and name not in only:
            continue
        try:
            rows = [Row(*tuple(r)[:5]) for r in importlib.import_module(f"bench.{name}").run()]
        except Exception as exc:  # a broken helper module must not hide the other rows
            rows = [Row(f"{name}: FAILED {type(exc).__name__}: {exc}", math.nan, None, None, None)]
        out.append((name, rows))
    return out


def _met(row: Row) -> str:
    """'yes' / 'NO' against the target ('<= X' on measured, '>= Nx' on ratio), '' without one."""
    if row.target is None or row.measured is None or math.isnan(row.measured):
        return ""
    checks = []
    if isinstance(row.target, (int, float)):
        checks.append(row.measured <= row.target)
    else:
        for part in str(row.target).split(";"):
            m = re.match(r"\s*(<=|>=)\s*([0-9.eE+-]+)\s*(x?)", part)
            if not m:
                continue
            value = float(m.group(2))
            if m.group(3):
                checks.append(row.ratio is not None and row.ratio >= value)
            else:
                checks.append(row.measured <= value if m.group(1) == "<=" else row.measured >= value)
    return "" if not checks else ("yes" if all(checks) else "NO")


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return f"{x:.4g}"


def print_table(sections, info: dict, seconds: float) -> None:
    rows = [(title, r) for title, rs in sections for r in rs]
    width = max([len(r.name) for _, r in rows] + [20])
    head = f"{'figure':<{width}}  {'measured':>10}  {'target':>14}  {'baseline':>10}  {'ratio':>8}  met"
    print("finger benchmark  " + time.strftime("%Y-%m-%d %H:%M"))
    for k, v in info.items():
        print(f"  {k}: {v}")
    print()
    print(head)
    print("-" * len(head))
    current = None
    for title, r in rows:
        if title != current:
            print(f"[{title}]")
            current = title
        print(f"{r.name:<{width}}  {_fmt(r.measured):>10}  {_fmt(r.target):>14}  {_fmt(r.baseline):>10}  "
              f"{_fmt(r.ratio):>8}  {_met(r)}")
    print()
    print("ratio: in the model-kernel rows baseline / measured (times faster); bench_*.py rows define "
          "their own (see each module). Medians of several rounds; compilation excluded unless 'cold'.")
    print(PAPER_MATLAB)
    print(f"benchmark wall time {seconds:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="'core', 'cli' and/or bench_*.py module names (default: all)")
    ap.add_argument("--no-cli", action="store_true", help="skip the CLI command timings (bench_commands.py)")
    args = ap.parse_args(argv)
    only = set(args.only or [])
    t0 = time.perf_counter()
    info = machine()
    sections = []
    if not only or "core" in only:
        sections.append(("model kernels (bench/__main__.py)", core_rows()))
    modules = None if not only else {*only - {"core", "cli"}, *({"commands"} if "cli" in only else ())}
    if args.no_cli:
        modules = (modules or {p.stem.removeprefix("bench_") for p in Path(__file__).parent.glob("bench_*.py")}) - {"commands"}
    sections += module_rows(modules)
    print_table(sections, info, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
