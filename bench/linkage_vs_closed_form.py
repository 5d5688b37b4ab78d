"""The paper's finger through the generic model against the closed forms: the largest differences.

``python -m bench.linkage_vs_closed_form`` prints, per mechanism of
``configs/paper-linkage.yaml``, the largest |difference| over the config's sweep of
psi and lambda [rad], of the contact events [m], and of K_M and T (relative to
each matrix's largest entry), with the closed forms of ``core.model.qg2011``;
then, per QSM variant and step, the largest |difference| of psi [rad] and of the
event commands [m] between the generic variant and the closed-form one, over the
four mechanisms. ``tests/test_linkage_paper.py`` and ``tests/test_linkage_variants.py``
assert the same quantities against the issue's bounds.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper-linkage.yaml"


def differences(m: str, config) -> dict:
    from core.model import api
    from core.model.design import paper_design
    from core.model.linkage import api as lapi
    from core.model.linkage import ksm as lksm
    from core.model.qg2011 import four_bar
    from core.model.stiffness import generalized_stiffness, transmission

    cl = config.mechanisms[m]
    grid = config.sweep.grid()
    rows = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid)
    ref = api.ksm_sweep(paper_design(m), grid).rows
    p = paper_design(m).as_vector()
    q0 = lksm.R_Q
    lam = np.array([four_bar(t, p)[:2] for t in ref[:, 2]])
    ev, ev_ref = rows[rows[:, lksm.R_EVENT] == 1, 0], ref[ref[:, 5] == 1, 0]
    dk = dt = 0.0
    for i in range(rows.shape[0]):
        r = rows[i]
        mq = cl.linkage.tj_parent.shape[0]
        states = [(int(r[lksm.R_STATE]) >> c) & 1 for c in range(2)]
        _, _, K, T = lapi.statics_at(cl.linkage, r[q0:q0 + mq], states, r[q0 + mq:].reshape(2, 2),
                                     r[0], cl.mode_sign)
        args = (ref[i, 1], ref[i, 2], ref[i, 0], p, int(ref[i, 3]), ref[i, 4])
        K_ref, T_ref = generalized_stiffness(*args), transmission(*args)
        dk = max(dk, np.abs(K - K_ref).max() / np.abs(K_ref).max())
        dt = max(dt, np.abs(T - T_ref).max() / np.abs(T_ref).max())
    return {"rows": rows.shape[0], "psi_rad": np.abs(rows[:, q0:q0 + 2] - ref[:, 1:3]).max(),
            "lambda_rad": np.abs(rows[:, q0 + 2:q0 + 4] - lam).max(),
            "events_m": np.abs(ev - ev_ref).max(), "K_M_rel": dk, "T_rel": dt}


def variant_differences(config, step: float) -> dict:
    """variant -> (largest |psi(generic) - psi(closed form)| [rad], largest |event command
    difference| [m]) over the mechanisms of ``config``, the QSM at ``step`` [m]."""
    from core.model import api, ksm
    from core.model.api_variants import VARIANTS, qsm_variant_rows
    from core.model.design import paper_design
    from core.model.linkage import api as lapi
    from core.model.linkage import ksm as lksm

    grid = api.qsm_grid(config.sweep.start, config.sweep.stop, step)
    out = {v: (0.0, 0.0) for v in VARIANTS}
    for m, cl in config.mechanisms.items():
        start = lapi.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid[:1])[-1]
        for v in VARIANTS:
            rows = lapi.qsm_variant_rows(cl.linkage, start, cl.mode_sign, grid, v)
            ref = qsm_variant_rows(paper_design(m), grid, v)
            if rows.shape[0] != ref.shape[0]:  # a different row count: not the same run
                out[v] = (np.inf, np.inf)
                continue
            d_psi = np.abs(rows[:, lksm.R_Q:lksm.R_Q + 2] - ref[:, [ksm.C_THP, ksm.C_TH1]]).max()
            d_u = np.abs(rows[:, lksm.R_U] - ref[:, ksm.C_RHO0]).max()
            out[v] = (max(out[v][0], d_psi), max(out[v][1], d_u))
    return out


def main() -> int:
    from core.linkage_config import load_linkage_config

    config = load_linkage_config(CONFIG)
    print(f"{'mech':>4} {'rows':>5} {'psi [rad]':>10} {'lambda [rad]':>12} {'events [m]':>10} "
          f"{'K_M (rel)':>10} {'T (rel)':>10}")
    for m in config.mechanisms:
        d = differences(m, config)
        print(f"{m:>4} {d['rows']:>5} {d['psi_rad']:10.2e} {d['lambda_rad']:12.2e} {d['events_m']:10.2e} "
              f"{d['K_M_rel']:10.2e} {d['T_rel']:10.2e}")
    for step in (0.2e-3, 20e-6):
        print(f"QSM variants at {step * 1e3:g} mm, all mechanisms: {'variant':<22} {'psi [rad]':>10} {'events [m]':>10}")
        for v, (d_psi, d_u) in variant_differences(config, step).items():
            print(f"{'':>36} {v:<22} {d_psi:10.2e} {d_u:10.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
