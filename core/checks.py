"""The diagnostics of ``finger check``: the geometry of each mechanism, a trial
exact-KSM sweep and the design diagnostics of ``core.diagnostics``. Problems are
collected, not raised. Angles [rad], lengths [m].
"""
from __future__ import annotations

from dataclasses import dataclass

from core.config import ConfigError, StudyConfig
from core.runs import StudyFailed, run_ksm
from core.study_plan import choose_kernels, reach_problems, select_mechanisms

#: The paper's printed four-bar workspace [rad] (Sect. 3.2.1; reading R7, docs/reading.md).
PAPER_WORKSPACE = (0.9818, 1.8177)


@dataclass
class MechanismCheck:
    """Diagnostics of one mechanism (``finger check``). Angles [rad], lengths [m]."""

    name: str
    workspace: tuple[float, float]
    rest_closure: tuple[float, float, float]  # th_2..th_4 closing the four-bar at th_10
    rest_angles: tuple[float, float, float]  # th_20..th_40 as configured
    th_pc: float
    th_qc: float
    l_p: float
    l_q: float
    m: float
    sweep_th_1: tuple[float, float] | None  # th_1 range visited by the KSM sweep
    events_rho0: list[float]  # rho0 of each located contact event [m]
    problems: list[Exception]
    diagnostics: object = None  # core.diagnostics.Diagnostics of the exact KSM sweep

    @property
    def closure_residual(self) -> tuple[float, float, float]:
        """Configured rest angle minus the closing one [rad] (reading R8, docs/reading.md)."""
        return tuple(r - c for r, c in zip(self.rest_angles, self.rest_closure))

    @property
    def ok(self) -> bool:
        return not self.problems


def check_mechanism(config: StudyConfig, name: str) -> MechanismCheck:
    """Geometry diagnostics, a trial KSM sweep and the design diagnostics
    (``core.diagnostics.diagnose_design``, which never raises) of one mechanism;
    problems are collected (ConfigError for invalid input, StudyFailed for Newton),
    not raised."""
    from core.diagnostics import diagnose_design
    from core.model.design import I_LP, I_M, I_TH10, I_TH20, I_TH30, I_TH40, I_THPC
    from core.model.qg2011 import (
        four_bar, four_bar_workspace, second_contact_angle, second_contact_distance,
    )

    p = config.mechanisms[name].design.as_vector()
    lo, hi = four_bar_workspace(p)
    problems: list[Exception] = list(reach_problems(config, name))
    th_pc = float(p[I_THPC])
    visited, events, run = None, [], None
    if not problems:
        try:
            run = run_ksm(config, name, exact=True)
            visited = (float(run.sweep["theta_1"].min()), float(run.sweep["theta_1"].max()))
            events = [float(r) for r in run.sweep.events[:, 0]]
        except (ConfigError, StudyFailed) as exc:
            problems.append(exc)
    return MechanismCheck(
        name=name, workspace=(float(lo), float(hi)),
        rest_closure=tuple(float(v) for v in four_bar(p[I_TH10], p)),
        rest_angles=(float(p[I_TH20]), float(p[I_TH30]), float(p[I_TH40])),
        th_pc=th_pc, th_qc=float(second_contact_angle(th_pc, p)), l_p=float(p[I_LP]),
        l_q=float(second_contact_distance(th_pc, p)), m=float(p[I_M]),
        sweep_th_1=visited, events_rho0=events, problems=problems,
        # The trial sweep's own diagnostics (the same sweep); diagnose_design says where
        # and why a sweep that could not run fails.
        diagnostics=run.diagnostics if run is not None else diagnose_design(p, config.sweep.rho0_grid()))


def check_config(config: StudyConfig, mechanisms=None) -> list[MechanismCheck]:
    """``check_mechanism`` for each mechanism (all by default)."""
    choose_kernels(config, mechanisms)
    return [check_mechanism(config, n) for n in select_mechanisms(config, mechanisms)]
