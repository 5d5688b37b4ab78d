"""The generic linkage model against the paper's closed forms, measured in the same run.

Rows: the KSM sweep, the QSM step and every QSM variant's step of the paper's
finger through the generic path (``configs/paper-linkage.yaml``) beside the
closed-form kernels on the same grid, the stepper called from Python beside the
closed-form ``QSMStepper``, the KSM of the three-phalanx finger, and the batch
KSM of many three-phalanx designs beside a loop of single sweeps. The ratio is
generic / closed form (batch: batch / loop).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench import Row, closed_form_qsm, seconds_per_call

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _generic_ksm(cl, grid):
    from core.model.linkage import api, ksm
    from core.model.linkage.arrays import new_work
    from core.model.linkage.kinematics import configure

    lk = cl.linkage
    out = np.zeros((grid.size + 64, ksm.row_width(lk)))
    psi0 = np.ascontiguousarray(cl.q_closed[lk.psi_idx])

    def kernel():
        wk = new_work(lk)
        wk.q[:] = cl.q_closed
        configure(lk, wk, psi0, cl.mode_sign)
        return ksm.sweep(lk, wk, grid, psi0.copy(), api.unloaded_command(lk, wk), cl.mode_sign, True, out)[0]
    return kernel


def _ksm_rows(paper, three) -> list[Row]:
    from core.model import api, ksm
    from core.model.design import paper_design

    grid = paper.sweep.grid()
    p = paper_design("a").as_vector()
    out = np.zeros((grid.size + 2 * api.MAX_EVENTS, ksm.N_ROW))
    start = api.rest_configuration(p)
    closed = lambda: ksm.sweep(grid, p, start, 0, 0.0, True, out)[0]  # noqa: E731
    n_closed = closed()
    t_closed = seconds_per_call(closed) / n_closed
    generic = _generic_ksm(paper.mechanisms["a"], grid)
    n_generic = generic()
    t_generic = seconds_per_call(generic) / n_generic
    rows = [Row("generic KSM, paper's finger as a linkage (a), 201 points + 2 events, per equilibrium [us] "
                "(baseline: the closed forms, same grid; ratio = generic / closed)",
                t_generic * 1e6, 3.0, t_closed * 1e6, t_generic / t_closed)]
    for contacts in ("stick", "frictionless"):
        kernel = _generic_ksm(three.mechanisms[contacts], three.sweep.grid())
        n_three = kernel()
        t_three = seconds_per_call(kernel) / n_three
        rows.append(Row(f"generic KSM, three-phalanx finger ({contacts}), {three.sweep.points} points "
                        f"+ {n_three - three.sweep.points} events, per equilibrium [us]",
                        t_three * 1e6, 6.0, None, None))
    return rows


def _qsm_rows(paper) -> list[Row]:
    from core.model import api
    from core.model.design import paper_design
    from core.model.linkage import api as lapi
    from core.model.linkage import ksm as lksm
    from core.model.linkage import qsm as lqsm

    p = paper_design("a").as_vector()
    grid = api.qsm_grid(0.015, 0.035, 0.2e-6)  # 10^5 steps
    closed, _ = closed_form_qsm(p, grid)
    closed()
    t_closed = seconds_per_call(closed, rounds=3, min_seconds=0.0) / (grid.size - 1)
    cl = paper.mechanisms["a"]
    lk = cl.linkage
    first = lapi.ksm_rows(lk, cl.q_closed, cl.mode_sign, grid[:1])[-1]
    lout = np.zeros((grid.size, lksm.row_width(lk)))
    m = lk.tj_parent.shape[0]

    def generic():
        wk = lapi.start_work(lk, first[lksm.R_Q:lksm.R_Q + m])
        return lqsm.sweep(lk, wk, grid, np.ascontiguousarray(first[lksm.R_Q:lksm.R_Q + m][lk.psi_idx]),
                          cl.mode_sign, lout)
    generic()
    t_generic = seconds_per_call(generic, rounds=3, min_seconds=0.0) / (grid.size - 1)
    return [Row("generic QSM step, paper's finger as a linkage (a), 10^5 steps of 0.2 um [us/step] "
                "(baseline: the closed-form qsm.sweep; ratio = generic / closed)",
                t_generic * 1e6, 1.5, t_closed * 1e6, t_generic / t_closed)]


def _variant_rows(paper) -> list[Row]:
    """Each QSM variant's time per step, generic and closed form, on the same 2 um grid
    (10^4 steps) from the same KSM start, timed in the same rounds."""
    from core.model import api, ksm
    from core.model.design import paper_design
    from core.model.linkage import api as lapi
    from core.model.linkage import ksm as lksm
    from core.model.linkage import qsm_variants as lvariants
    from core.model.qsm_variants import VARIANT_KERNELS

    p = paper_design("a").as_vector()
    grid = api.qsm_grid(0.015, 0.035, 2e-6)
    start = api.ksm_sweep(p, grid[:1]).rows[-1]
    psi, state, l_q = start[[ksm.C_THP, ksm.C_TH1]].copy(), int(start[ksm.C_STATE]), float(start[ksm.C_LQ])
    out = np.zeros((grid.size + 16, ksm.N_ROW))
    cl = paper.mechanisms["a"]
    lk = cl.linkage
    first = lapi.ksm_rows(lk, cl.q_closed, cl.mode_sign, grid[:1])[-1]
    lout = np.zeros((grid.size + lapi.MAX_EVENT_ROWS, lksm.row_width(lk)))
    tol = lksm.EVENT_TOL * (grid[-1] - grid[0])
    rows = []
    for name, closed_kernel in VARIANT_KERNELS.items():
        if name == "paper":
            continue
        flags = lvariants.VARIANT_FLAGS[name]

        def generic(flags=flags):
            wk, psi0 = lapi.work_from_row(lk, first)
            return lvariants.variant_sweep(lk, wk, grid, psi0, cl.mode_sign, *flags, tol, lout)

        def closed(kernel=closed_kernel):
            return kernel(grid, p, psi, state, l_q, out)
        generic(), closed()
        t_closed = seconds_per_call(closed, rounds=3, min_seconds=0.0) / (grid.size - 1)
        t_generic = seconds_per_call(generic, rounds=3, min_seconds=0.0) / (grid.size - 1)
        rows.append(Row(f"generic QSM {name}, paper's finger as a linkage (a), 10^4 steps of 2 um "
                        "[us/step] (baseline: the closed-form variant; ratio = generic / closed)",
                        t_generic * 1e6, None, t_closed * 1e6, t_generic / t_closed))
    return rows


def _stepper_rows(paper, three) -> list[Row]:
    """``LinkageQSMStepper.step`` called from Python, beside the closed-form ``QSMStepper``."""
    from core.model.design import paper_design
    from core.model.linkage.stepper import LinkageQSMStepper
    from core.model.stepper import QSMStepper

    d = 0.2e-6  # [m] per call: 10^5 calls of a timing stay far inside the sweep
    closed = QSMStepper(paper_design("a"), 0.015)
    cl = paper.mechanisms["a"]
    generic = LinkageQSMStepper.at_equilibrium(cl.linkage, cl.q_closed, cl.mode_sign, 0.015)
    t_closed = seconds_per_call(lambda: closed.step(d), rounds=3)
    t_generic = seconds_per_call(lambda: generic.step(d), rounds=3)
    cl3 = three.mechanisms["stick"]
    s3 = LinkageQSMStepper.at_equilibrium(cl3.linkage, cl3.q_closed, cl3.mode_sign, 0.2)
    t_three = seconds_per_call(lambda: s3.step(1e-6), rounds=3)
    return [Row("LinkageQSMStepper.step(du) from Python, paper's finger as a linkage (a) [us per call] "
                "(baseline: the closed-form QSMStepper.step; ratio = generic / closed)",
                t_generic * 1e6, None, t_closed * 1e6, t_generic / t_closed),
            Row("LinkageQSMStepper.step(du) from Python, three-phalanx finger (stick) [us per call]",
                t_three * 1e6, None, None, None)]


def _batch_rows(three) -> list[Row]:
    """``linkage.batch.ksm_sweeps`` of N three-phalanx designs (actuator stiffness varied)
    beside N calls of ``api.ksm_rows`` on the same designs, same grid."""
    from core.model.jit import get_num_threads
    from core.model.linkage import api as lapi
    from core.model.linkage import batch

    cl = three.mechanisms["stick"]
    lk = cl.linkage
    count = 64
    designs = [lk._replace(act_k=np.array([k]), scale=np.array([lk.scale[0], k]))
               for k in np.linspace(0.15, 0.3, count)]
    grid = three.sweep.grid()
    q = [cl.q_closed] * count

    def batched():
        return int(batch.ksm_sweeps(designs, q, cl.mode_sign, grid).counts.sum())

    def looped():
        return sum(lapi.ksm_rows(d, cl.q_closed, cl.mode_sign, grid).shape[0] for d in designs)
    points = batched()
    looped()
    t_batch = seconds_per_call(batched, rounds=3, min_seconds=0.0) / points
    t_loop = seconds_per_call(looped, rounds=3, min_seconds=0.0) / points
    return [Row(f"linkage.batch.ksm_sweeps, {count} three-phalanx designs x {grid.size} points, "
                f"{get_num_threads()} threads [us per equilibrium] (baseline: a loop of api.ksm_rows; "
                "ratio = batch / loop)", t_batch * 1e6, None, t_loop * 1e6, t_batch / t_loop)]


def run() -> list[Row]:
    from core.linkage_config import load_linkage_config

    paper = load_linkage_config(CONFIGS / "paper-linkage.yaml")
    three = load_linkage_config(CONFIGS / "three-phalanx.yaml")
    return (_ksm_rows(paper, three) + _qsm_rows(paper) + _variant_rows(paper)
            + _stepper_rows(paper, three) + _batch_rows(three))


if __name__ == "__main__":
    for row in run():
        print(f"{row.name}: {row.measured:.3g} (target {row.target}, baseline {row.baseline}, ratio {row.ratio})")
