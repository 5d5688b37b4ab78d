"""MuJoCo's static equilibrium of an exported finger against the KSM's, measured in the same run.

MuJoCo's equilibrium (``core.mjcf_validate.equilibrium``: Newton on MuJoCo's own spring
forces with its loop constraints, from the KSM's configuration offset by 0.01 rad per
hinge) at the middle of the paper linkage's sweep, against the KSM per equilibrium of
the same mechanism. Skipped (a row saying so) without ``mujoco``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench import Row, seconds_per_call

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def run() -> list[Row]:
    try:
        import mujoco
    except ImportError:
        return [Row("MuJoCo equilibrium: mujoco not installed (pip install finger[mujoco])",
                    math.nan, None, None, None)]
    from bench.bench_linkage import _generic_ksm
    from core.linkage_config import load_linkage_config
    from core.mjcf import export_mjcf
    from core.mjcf_validate import START_SPREAD, _Statics, equilibrium
    from core.model.linkage import api, ksm

    cfg = load_linkage_config(CONFIGS / "paper-linkage.yaml")
    cl = cfg.mechanisms["a"]
    lk = cl.linkage
    kernel = _generic_ksm(cl, cfg.sweep.grid())
    t_ksm = seconds_per_call(kernel) / kernel()
    u = 0.5 * (cfg.sweep.start + cfg.sweep.stop)
    row = api.ksm_rows(lk, cl.q_closed, cl.mode_sign, np.array([u]))[-1]
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    mask = int(row[ksm.R_STATE])
    state = np.array([(mask >> c) & 1 for c in range(C)], np.int64)
    st = _Statics(mujoco, cl, export_mjcf(cl, u, contact_state=state,
                                           contact_pt=row[ksm.R_Q + m:].reshape(C, 2)))
    start = row[ksm.R_Q:ksm.R_Q + m] + START_SPREAD
    t_mj = seconds_per_call(lambda: equilibrium(st, start, lk.scale[0], lk.scale[1]), rounds=5)
    return [Row(f"MuJoCo {mujoco.__version__} static equilibrium of the exported paper linkage (a), "
                "from the KSM's angles + 0.01 rad [us] (baseline: the generic KSM per equilibrium; "
                "ratio = MuJoCo / KSM)", t_mj * 1e6, None, t_ksm * 1e6, t_mj / t_ksm)]


if __name__ == "__main__":
    for r in run():
        print(f"{r.name}: {r.measured:.4g} (baseline {r.baseline}, ratio {r.ratio})")
