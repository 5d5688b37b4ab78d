"""Python entry points of the QSM variants (``qsm_variants.py``).

Same conventions as ``api.py``: arrays in, a ``Sweep`` out, and the kernels'
status codes turned into ``WorkspaceExit`` / ``EquilibriumNotFound`` naming
rho0. The paper's QSM is the variant "paper" and the default; it runs
``qsm.sweep`` itself, so ``qsm_variant_sweep(p, grid)`` equals
``api.qsm_sweep(p, grid)`` row for row. SI units: rho0 [m], angles [rad].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import ksm
from .api import Sweep, design_vector, ksm_sweep
from .errors import EquilibriumNotFound, WorkspaceExit
from .mechanism import four_bar_workspace
from .qsm_variants import MAX_EVENTS, VARIANT_KERNELS
from .variant_names import DEFAULT_VARIANT, VARIANT_DESCRIPTIONS, VARIANTS, canonical_variant

__all__ = [
    "VARIANTS", "VARIANT_DESCRIPTIONS", "DEFAULT_VARIANT", "VariantSweep",
    "canonical_variant", "qsm_variant_rows", "qsm_variant_sweep", "start_row",
]


@dataclass
class VariantSweep(Sweep):
    """A QSM ``Sweep`` that also records which variant produced it."""

    variant: str = DEFAULT_VARIANT

    def grid_only(self) -> "VariantSweep":
        """The same sweep without its event rows (rows on the rho0 grid only)."""
        base = super().grid_only()
        return VariantSweep(base.kind, base.design, base.rows, base.columns, self.variant)


def start_row(design, rho0: float) -> np.ndarray:
    """The exact KSM row (``ksm.C_*`` layout) at ``rho0`` [m], from which a QSM run starts."""
    return ksm_sweep(design_vector(design), np.array([float(rho0)])).rows[-1]


def qsm_variant_rows(design, rho0s, variant: str = DEFAULT_VARIANT, *, start=None) -> np.ndarray:
    """Rows (``ksm.C_*`` layout) of a QSM variant along ``rho0s`` [m], without derived columns.

    ``start`` is the row to start from (default: the exact KSM at rho0s[0]).
    This is the call to time: it runs only the compiled stepping loop.
    """
    p = design_vector(design)
    rho0s = np.ascontiguousarray(rho0s, dtype=np.float64)
    kernel = VARIANT_KERNELS[canonical_variant(variant)]
    row = start_row(p, rho0s[0]) if start is None else np.asarray(start, dtype=np.float64)
    out = np.zeros((rho0s.size + MAX_EVENTS, ksm.N_ROW))
    n, status, k = kernel(rho0s, p, row[[ksm.C_THP, ksm.C_TH1]].copy(),
                          int(row[ksm.C_STATE]), float(row[ksm.C_LQ]), out)
    if status != ksm.OK:
        rho0 = float(rho0s[k])
        if status == ksm.OUT_OF_WORKSPACE:
            raise WorkspaceExit(rho0, *four_bar_workspace(p))
        raise EquilibriumNotFound(rho0, 0, float("nan"),
                                  f"QSM variant {variant!r}: K_M singular or a non-finite step")
    if n > out.shape[0]:
        raise EquilibriumNotFound(float(rho0s[-1]), 0, float("nan"),
                                  f"QSM variant {variant!r}: more than {MAX_EVENTS} contact events")
    return out[:n].copy()


def qsm_variant_sweep(design, rho0s, variant: str = DEFAULT_VARIANT, *,
                      start: Sweep | None = None) -> VariantSweep:
    """A QSM variant along ``rho0s`` [m] from the KSM solution at rho0s[0] (or ``start``'s last row).

    ``variant`` is a key of ``VARIANTS`` (any order of "event", "heun",
    "corrector" joined by "+"); "paper" is the paper's algorithm (Sect. 3.3.3).
    """
    p = design_vector(design)
    key = canonical_variant(variant)
    row = None if start is None else start.rows[-1]
    rows = qsm_variant_rows(p, rho0s, key, start=row)
    return VariantSweep("qsm", p, rows, variant=key)
