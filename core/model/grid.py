"""The rho0 grid of a QSM run, importable without the kernels (before ``core.model.jit``
fixes the kernel mode). SI units: rho0 and steps [m]."""
from __future__ import annotations

import math

import numpy as np


def qsm_steps(rho0_start: float, rho0_stop: float, step: float) -> int:
    """Steps of a QSM run from ``rho0_start`` to ``rho0_stop`` [m] by ``step`` [m]."""
    return int(round((rho0_stop - rho0_start) / step))


def qsm_run_points(start: float, stop: float, steps) -> int:
    """Points of the QSM runs from ``start`` to ``stop``, one run per step of ``steps``
    (each ``qsm_steps`` + 1; the command in SI: rho0 [m], or a linkage's). A step that is
    not positive and finite counts none: the config's checks report it."""
    return sum(abs(qsm_steps(start, stop, s)) + 1 for s in steps if s > 0 and math.isfinite(s))


def qsm_grid(rho0_start: float, rho0_stop: float, step: float) -> np.ndarray:
    """rho0 grid of a QSM run [m]: round((stop - start)/step) steps of ``step``."""
    n = qsm_steps(rho0_start, rho0_stop, step)
    if n < 1:
        raise ValueError(f"QSM step {step} m does not fit in [{rho0_start}, {rho0_stop}] m")
    return rho0_start + step * np.arange(n + 1)


class QSMGrid:
    """``qsm_grid`` without the array: its points made on request, ``grid[k]`` or
    ``grid[a:b]``, the same floats as the array's (each point is rho0_start + step * k)."""

    def __init__(self, rho0_start: float, rho0_stop: float, step: float):
        self.rho0_start, self.step = rho0_start, step
        self.size = qsm_steps(rho0_start, rho0_stop, step) + 1
        if self.size < 2:
            raise ValueError(f"QSM step {step} m does not fit in [{rho0_start}, {rho0_stop}] m")

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, which):
        if isinstance(which, slice):
            start, stop, stride = which.indices(self.size)
            return self.rho0_start + self.step * np.arange(start, stop, stride)
        k = range(self.size)[which]  # an index from the end counts back, as an array's
        return np.float64(self.rho0_start + self.step * float(k))
