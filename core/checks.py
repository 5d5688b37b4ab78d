"""The diagnostics of ``finger check``: the geometry of each mechanism, a trial
exact-KSM sweep and the design diagnostics of ``core.diagnostics``. Problems are
collected, not raised. Angles [rad], lengths [m].
"""
from __future__ import annotations

import os
import pickle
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
    """``check_mechanism`` for each mechanism (all by default).

    With the kernels uncompiled, the trial sweeps are most of a check's time: the
    mechanisms are then shared among this process and forked children, one per core
    (``check_workers``). A mechanism a child found a problem in is checked here again,
    so that its errors are this process' own; the same code runs either way."""
    choose_kernels(config, mechanisms)
    names = select_mechanisms(config, mechanisms)
    workers = check_workers(len(names))
    children = [_ForkedChecks(config, names[k::workers]) for k in range(1, workers)]
    try:
        checks = {n: check_mechanism(config, n) for n in names[::workers]}
    finally:
        found = [child.results() for child in children]
    for results in found:
        checks.update(results)
    return [checks.get(n) or check_mechanism(config, n) for n in names]


def check_workers(mechanisms: int) -> int:
    """Processes that share a check of ``mechanisms``: ``core.processes.fork_workers``
    (one per core available, where the system can fork) when the kernels run
    uncompiled, else one (compiled, a trial sweep takes about a millisecond)."""
    from core import kernels
    from core.processes import fork_workers

    if mechanisms < 2 or kernels.mode() != "python":
        return 1
    return fork_workers(most=mechanisms)


class _ForkedChecks:
    """``check_mechanism`` of ``names`` in a forked child; ``results`` waits for it and
    returns those without a problem, by name (none if the child failed)."""

    def __init__(self, config: StudyConfig, names: list[str]):
        read, write = os.pipe()
        self._pid = os.fork()
        if self._pid == 0:
            os.close(read)
            _child_checks(config, names, write)
        os.close(write)
        self._read = read

    def results(self) -> dict[str, MechanismCheck]:
        with os.fdopen(self._read, "rb") as pipe:
            data = pipe.read()
        _, status = os.waitpid(self._pid, 0)
        return pickle.loads(data) if status == 0 and data else {}


def _child_checks(config: StudyConfig, names: list[str], write: int) -> None:
    """The forked child: its checks, pickled to ``write``; it ends here, whatever happens
    (``os._exit``: none of the parent's exit handlers or buffers run twice)."""
    from core.processes import quiet_child

    status = 1
    try:
        quiet_child()
        found = {}
        for name in names:
            check = check_mechanism(config, name)
            if check.ok:
                found[name] = check
        with os.fdopen(write, "wb") as pipe:
            pickle.dump(found, pipe)
        status = 0
    finally:
        os._exit(status)
