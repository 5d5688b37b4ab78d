"""The paper's QSM one step at a time for any linkage, for control loops (Sect. 3.3.3).

``LinkageQSMStepper`` holds a ``Work`` posed at the current configuration (q,
contact states, frozen material points), the command u and the event values of
the contacts; each ``step`` makes one compiled call of ``qsm.paper_step`` -- the
same step ``qsm.sweep`` runs, so a stepper driven along a grid reproduces
``api.qsm_rows`` row for row. It is ``core.model.stepper.QSMStepper`` for a
linkage described in YAML::

    cl = load_linkage_config("configs/three-phalanx.yaml").mechanisms["stick"]
    s = LinkageQSMStepper.at_equilibrium(cl.linkage, cl.q_closed, cl.mode_sign, 0.5)
    for _ in range(1000):
        psi = s.step(1e-3)          # motor angle command += 1 mrad

Units: the command u in the actuator's unit ([m], [rad] or [N*m]), angles [rad].
"""
from __future__ import annotations

import numpy as np

from core.model.errors import LinkageWorkspaceExit
from core.model.jit import bound_call, njit
from . import api, ksm
from .kinematics import configure
from .qsm import paper_step
from .refs import as_ref, copy_into, flag, views


@njit(cache=True)
def _advance(lk, wk, psi, u, du, mode, T, g_before, g_after, backup):
    """One paper QSM step of psi (and ``wk``) in place from the command u; returns its status.

    On failure psi, q and the contact states are as before the step (``wk`` posed there again)."""
    lr, wr = as_ref(lk), as_ref(wk)  # passed on to the kernels called below
    lk, wk = views(lr), views(wr)
    copy_into(backup, psi)
    states, q = wk.state.copy(), wk.q.copy()
    status = paper_step(lr, wr, psi, u, du, mode, T, g_before, g_after)
    if status != ksm.OK:
        copy_into(psi, backup)
        copy_into(wk.state, states)
        copy_into(wk.q, q)
        configure(lr, wr, psi, mode, flag(True))
        copy_into(wk.q, q)  # lambda as it was to the bit (closure moved it by round-off)
    return status


class LinkageQSMStepper:
    """Advance the paper's QSM of a linkage one command increment per call.

    ``lk``: the compiled ``Linkage``; ``mode_sign``: its assembly mode;
    ``start_row``: the sweep row (``ksm.R_*``) to start from, an equilibrium at its
    command (``at_equilibrium`` makes one with the exact KSM).
    """

    def __init__(self, lk, mode_sign: float, start_row):
        self._lk, self._mode = lk, float(mode_sign)
        start_row = np.asarray(start_row, dtype=np.float64)
        self._wk, self._psi = api.work_from_row(lk, start_row)
        self._u = float(start_row[ksm.R_U])
        n, C = self._psi.shape[0], lk.ct_body.shape[0]
        self._T, self._backup = np.empty(n), np.empty(n)
        self._g_before, self._g_after = np.empty(C), np.empty(C)
        if not configure(lk, self._wk, self._psi, self._mode):
            raise LinkageWorkspaceExit(self._u)
        ksm.event_values_into(lk, self._wk, self._g_before)
        self._step = bound_call(_advance, self._step_arguments(0.0))

    def _step_arguments(self, du: float) -> tuple:
        """``_advance``'s arguments for a step of ``du`` from the current command (the
        same types at every step: ``bound_call``)."""
        return (self._lk, self._wk, self._psi, self._u, du, self._mode, self._T,
                self._g_before, self._g_after, self._backup)

    @classmethod
    def at_equilibrium(cls, lk, q_closed, mode_sign: float, u: float) -> "LinkageQSMStepper":
        """A stepper from the exact KSM equilibrium at the command ``u``, reached from the
        rest configuration ``q_closed`` (contact events on the way located)."""
        row = api.ksm_rows(lk, q_closed, mode_sign, [float(u)])[-1]
        return cls(lk, mode_sign, row)

    def step(self, du: float) -> np.ndarray:
        """u += du; returns the new psi [rad] (a view, valid until the next step)."""
        return self._advance(float(du), self._u + du)

    def step_to(self, u: float) -> np.ndarray:
        """One step to the command ``u`` exactly (du = u - the current command)."""
        return self._advance(float(u) - self._u, float(u))

    def _advance(self, du: float, u_new: float) -> np.ndarray:
        status = self._step(*self._step_arguments(du))
        if status != ksm.OK:
            api._raise_for(status, self._u, self._lk)
        self._u = u_new
        return self._psi

    @property
    def psi(self) -> np.ndarray:
        """The generalized coordinates [rad] (a copy)."""
        return self._psi.copy()

    @property
    def q(self) -> np.ndarray:
        """Every tree joint's angle [rad], psi and lambda (a copy)."""
        return self._wk.q.copy()

    @property
    def command(self) -> float:
        return self._u

    @property
    def contact_state(self) -> int:
        """Bitmask of the established contacts (bit c: contact c)."""
        return int(sum(1 << c for c, s in enumerate(self._wk.state) if s))

    def row(self) -> np.ndarray:
        """The current point as a sweep row (``ksm.R_*``, as ``qsm.sweep`` writes it)."""
        out = np.zeros((1, ksm.row_width(self._lk)))
        ksm._write_row(self._lk, self._wk, out, 0, self._u, 0.0, 0.0, 0.0)
        return out[0]
