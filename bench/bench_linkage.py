"""The generic linkage model against the paper's closed forms, measured in the same run.

Rows: the KSM sweep and the QSM step of the paper's finger through the generic
path (``configs/paper-linkage.yaml``) beside the closed-form kernels on the same
grid, and the KSM of the three-phalanx finger. The ratio is generic / closed form.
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
    three_kernel = _generic_ksm(three.mechanisms["stick"], three.sweep.grid())
    n_three = three_kernel()
    t_three = seconds_per_call(three_kernel) / n_three
    return [
        Row("generic KSM, paper's finger as a linkage (a), 201 points + 2 events, per equilibrium [us] "
            "(baseline: the closed forms, same grid; ratio = generic / closed)",
            t_generic * 1e6, 3.0, t_closed * 1e6, t_generic / t_closed),
        Row(f"generic KSM, three-phalanx finger (stick), {three.sweep.points} points, per equilibrium [us]",
            t_three * 1e6, 6.0, None, None),
    ]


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


def run() -> list[Row]:
    from core.linkage_config import load_linkage_config

    paper = load_linkage_config(CONFIGS / "paper-linkage.yaml")
    three = load_linkage_config(CONFIGS / "three-phalanx.yaml")
    return _ksm_rows(paper, three) + _qsm_rows(paper)


if __name__ == "__main__":
    for row in run():
        print(f"{row.name}: {row.measured:.3g} (target {row.target}, baseline {row.baseline}, ratio {row.ratio})")
