"""Exceptions of the model: a failed equilibrium is an error, never a NaN."""
from __future__ import annotations


class ModelError(Exception):
    """Base class of the numerical failures of the model."""


class EquilibriumNotFound(ModelError):
    """Newton on S(psi, rho0) = 0 did not converge."""

    def __init__(self, rho0: float, iterations: int, residual: float, detail: str = ""):
        self.rho0, self.iterations, self.residual = rho0, iterations, residual
        msg = (f"no static equilibrium found at rho0 = {rho0 * 1e3:.6g} mm "
               f"(Newton stopped after {iterations} iterations, |S| = {residual:.3g} N*m)")
        super().__init__(msg + (f": {detail}" if detail else ""))


class WorkspaceExit(ModelError):
    """th_1 left the range where the four-bar closes (Eq. 12)."""

    def __init__(self, rho0: float, th_1_min: float, th_1_max: float):
        self.rho0, self.th_1_min, self.th_1_max = rho0, th_1_min, th_1_max
        super().__init__(
            f"th_1 leaves the four-bar workspace [{th_1_min:.4f}, {th_1_max:.4f}] rad "
            f"at rho0 = {rho0 * 1e3:.6g} mm")


class LinkageWorkspaceExit(WorkspaceExit):
    """A linkage's loops cannot close at the commanded value: it leaves its workspace."""

    def __init__(self, command: float):
        self.rho0 = self.command = command
        ModelError.__init__(self, f"the linkage's loops cannot close (it leaves its workspace) "
                                  f"at the command {command:.9g} (SI units)")


class LinkageEquilibriumNotFound(EquilibriumNotFound):
    """Newton on S(psi, u) = 0 of a linkage did not converge at the commanded value u."""

    def __init__(self, command: float, detail: str = ""):
        self.rho0 = self.command = command
        self.iterations, self.residual = 0, float("nan")
        ModelError.__init__(self, f"no static equilibrium found at the command {command:.9g} (SI units)"
                                  + (f": {detail}" if detail else ""))
