"""MuJoCo's static equilibria of an exported finger against the KSM's, measured in the same run.

Two rows on the paper linkage (a), each against the generic KSM per equilibrium on the
config's grid (measured here too):

* one equilibrium (``core.mjcf_validate.equilibrium``: Newton on MuJoCo's own spring
  forces with its loop constraints) at the middle of the sweep, in the KSM's contact
  state there, from the KSM's configuration offset by 0.01 rad per hinge;
* MuJoCo's own sweep (``engine_sweep``: tangent predictor, equilibrium, stability check,
  its contact events located on its equilibria, and the comparison's measures) on 11
  points, per grid point.

Skipped (a row saying so) without ``mujoco``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench import Row, seconds_per_call

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SWEEP_POINTS = 11


def run() -> list[Row]:
    try:
        import mujoco
    except ImportError:
        return [Row("MuJoCo equilibrium: mujoco not installed (pip install finger[mujoco])",
                    math.nan, None, None, None)]
    from bench.bench_linkage import _generic_ksm
    from core.linkage_config import load_linkage_config
    from core.mjcf_validate import START_SPREAD, Engine, engine_sweep, equilibrium
    from core.model.linkage import api, ksm

    cfg = load_linkage_config(CONFIGS / "paper-linkage.yaml")
    cl = cfg.mechanisms["a"]
    lk = cl.linkage
    kernel = _generic_ksm(cl, cfg.sweep.grid())
    t_ksm = seconds_per_call(kernel) / kernel()
    u = 0.5 * (cfg.sweep.start + cfg.sweep.stop)
    row = api.ksm_rows(lk, cl.q_closed, cl.mode_sign, np.array([u]))[-1]
    m, C = lk.tj_parent.shape[0], lk.ct_body.shape[0]
    q, mask = row[ksm.R_Q:ksm.R_Q + m], int(row[ksm.R_STATE])
    st = Engine(mujoco, cl, u)
    st.set(q)
    for c in range(C):
        if (mask >> c) & 1:
            st.switch(c)
            st.place_site(c, row[ksm.R_Q + m + 2 * c:ksm.R_Q + m + 2 * c + 2])
    start = q + START_SPREAD
    t_mj = seconds_per_call(lambda: equilibrium(st, start), rounds=5)
    grid = np.linspace(cfg.sweep.start, cfg.sweep.stop, SWEEP_POINTS)
    first = api.ksm_rows(lk, cl.q_closed, cl.mode_sign, grid[:1])[-1]
    t_sweep = seconds_per_call(lambda: engine_sweep(mujoco, cl, grid, first), rounds=3) / SWEEP_POINTS
    name = f"MuJoCo {mujoco.__version__}, exported paper linkage (a)"
    base = "baseline: the generic KSM per equilibrium; ratio = MuJoCo / KSM"
    return [Row(f"{name}: one static equilibrium from the KSM's angles + 0.01 rad [us] ({base})",
                t_mj * 1e6, None, t_ksm * 1e6, t_mj / t_ksm),
            Row(f"{name}: its own sweep with its contact events, {SWEEP_POINTS} points, per point "
                f"[us] ({base})", t_sweep * 1e6, None, t_ksm * 1e6, t_sweep / t_ksm)]


if __name__ == "__main__":
    for r in run():
        print(f"{r.name}: {r.measured:.4g} (baseline {r.baseline}, ratio {r.ratio})")
