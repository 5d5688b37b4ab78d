"""What a study will run, checked before any work: its mechanisms, QSM steps and
variants, the names of the files it writes, and the kernel mode its size asks for.

* ``select_mechanisms`` / ``reach_problems`` / ``validate``: the mechanisms asked
  for exist and can reach their object (ConfigError naming the key otherwise);
* ``qsm_points`` / ``plan_sweep`` / ``plan_error_study``: the QSM grids of the
  steps, from 2 to ``MAX_POINTS`` points (StudyInputError otherwise);
* ``planned_sweep_files`` / ``planned_error_files``: the files a study writes,
  known before it runs, so that an existing file is refused before any work;
* ``choose_kernels``: the kernel mode (``core.kernels``) from the size of the run.

Units: SI, radians.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from core.config import ConfigError, StudyConfig, step_problem

#: Models a sweep can run (the CLI's ``--model`` choices).
MODELS = {
    "ksm": "kinemastatic model: exact equilibrium at every rho0 (Sect. 3.3.2)",
    "qsm": "quasi-static model: explicit steps along T, end-of-step contact test (Sect. 3.3.3)",
}
#: KSM contact switching modes (the CLI's ``--switching`` choices) -> ``exact`` flag.
SWITCHING = {"exact": True, "paper": False}
#: Mechanism run by ``finger error-study`` when none is named (Fig. 6).
DEFAULT_ERROR_MECHANISM = "a"
#: The paper's QSM (Sect. 3.3.3): the default variant everywhere.
PAPER_VARIANT = "paper"
#: Timed runs per (variant, step) in the variant error study, the median kept: the
#: fewest whose steps add up to VARIANT_TIMED_STEPS (a 100-step run lasts ~0.1 ms, where
#: one measurement is noise; one run of 10^5 steps lasts ~0.1 s, a measurement of its own).
VARIANT_TIMED_STEPS = 20_000
#: Runs per variant the kernel choice (``choose_kernels``) counts for the variant study.
VARIANT_TIMING_REPEATS = 3


def variant_timing_repeats(steps: int) -> int:
    """Timed runs of a variant over ``steps`` QSM steps (the median of them is kept)."""
    return max(1, math.ceil(VARIANT_TIMED_STEPS / max(1, steps)))


Progress = Callable[[str], None]  # called with a short label after each unit of work


class StudyInputError(ValueError):
    """A study request that cannot be run as given (a step, a mechanism name): exit 2."""


def default_config_path() -> Path:
    """The paper's config, ``configs/paper.yaml``.

    Looked up in the source tree next to the package (editable install, repo
    checkout), then as installed data (``<prefix>/share/finger/configs``).
    """
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "configs" / "paper.yaml", here / "configs" / "paper.yaml",
                  Path(sys.prefix) / "share" / "finger" / "configs" / "paper.yaml"]
    for path in candidates:
        if path.is_file():
            return path
    raise StudyInputError("the paper's config (configs/paper.yaml) is not installed; "
                          "give a CONFIG file")


def qsm_run_name(mechanism: str, step: float, variant: str = PAPER_VARIANT) -> str:
    """File stem of a QSM run: qsm_a_20um (the paper's QSM), qsm_a_0.2mm_event+corrector."""
    stem = f"qsm_{mechanism}_{step_label(step)}"
    return stem if variant == PAPER_VARIANT else f"{stem}_{variant}"


def canonical_variants(variants) -> list[str]:
    """QSM variant names as registry keys (``core.model.api_variants.VARIANTS``), in the
    order given, each once. StudyInputError for an unknown name."""
    from core.model.variant_names import canonical_variant

    names = []
    for v in variants:
        try:
            key = canonical_variant(v)
        except ValueError as exc:
            raise StudyInputError(str(exc)) from None
        if key not in names:
            names.append(key)
    if not names:
        raise StudyInputError("no QSM variant given")
    return names


def step_label(step: float) -> str:
    """A QSM step [m] as used in file names: 2e-4 -> '0.2mm', 2e-5 -> '20um', 2e-7 -> '0.2um'."""
    for unit, scale, lower in (("mm", 1e-3, 1e-4), ("um", 1e-6, 1e-7), ("nm", 1e-9, 0.0)):
        if step >= lower:
            return f"{float(f'{step / scale:.12g}'):g}{unit}"
    return f"{step:g}m"


def _raw(config: StudyConfig) -> dict:
    try:
        data = yaml.safe_load(config.text)
    except yaml.YAMLError:
        data = None
    return data if isinstance(data, dict) else {}


def _source(config: StudyConfig, mechanism: str, section: str, key: str) -> tuple[str, object]:
    """Dotted key and raw value of a finger quantity as the file states it:
    the mechanism's override if it has one, else the base finger's."""
    raw = _raw(config)
    over = ((raw.get("mechanisms") or {}).get(mechanism) or {}).get(section) or {}
    if isinstance(over, dict) and key in over:
        return f"mechanisms.{mechanism}.{section}.{key}", over[key]
    base = ((raw.get("finger") or {}).get(section) or {})
    return f"finger.{section}.{key}", base.get(key) if isinstance(base, dict) else None


def sweep_key(config: StudyConfig, rho0: float) -> tuple[str, object]:
    """The sweep bound to blame for a failure at ``rho0`` [m], with its raw value."""
    sweep = _raw(config).get("sweep") or {}
    key = "rho0_start" if rho0 <= config.sweep.rho0_start else "rho0_stop"
    return f"sweep.{key}", sweep.get(key) if isinstance(sweep, dict) else None


def select_mechanisms(config: StudyConfig, names=None) -> list[str]:
    """The mechanisms named (all of the config's by default), checked to exist."""
    if not names:
        return list(config.mechanisms)
    for name in names:
        if name not in config.mechanisms:
            raise ConfigError(str(config.path), f"mechanisms.{name}",
                              f"no such mechanism; this config has: {', '.join(config.mechanisms)}")
    return list(dict.fromkeys(names))


def reach_problems(config: StudyConfig, mechanism: str) -> list[ConfigError]:
    """What the finger cannot reach, each a ConfigError naming the key (empty if none).

    * th_10 must lie inside the four-bar workspace (Eq. 12), where the finger starts;
    * p_c must lie on the first phalanx: l_p = |p_c| <= m = h + e (Eq. 16);
    * q_c: at the first contact (th_p = th_pc), the angle th_qc at which the
      second phalanx meets q_c (wrapped to (-pi, pi], as the contact rule uses
      it) must be within the range of th_q = th_2 + phi - pi over the
      workspace, or the second phalanx never meets q_c.
    """
    p = config.mechanisms[mechanism].design.as_vector()
    problems = []
    for check in (_rest_angle_problem, _first_contact_problem, _second_contact_problem):
        found = check(p)  # (section, key, message) or None
        if found:
            section, key, message = found
            dotted, value = _source(config, mechanism, section, key)
            problems.append(ConfigError(str(config.path), dotted,
                                        f"mechanism {mechanism}: {message}", value))
    return problems


def _rest_angle_problem(p):
    from core.model.design import I_TH10
    from core.model.qg2011 import four_bar_workspace

    lo, hi = four_bar_workspace(p)
    if not lo < p[I_TH10] < hi:
        return ("rest_angles", "th_10", f"th_10 = {p[I_TH10]:.4f} rad is outside the four-bar "
                                        f"workspace [{lo:.4f}, {hi:.4f}] rad")
    return None


def _first_contact_problem(p):
    from core.model.design import I_LP, I_M

    if p[I_LP] > p[I_M]:
        return ("object", "p_c", f"the first phalanx cannot reach p_c: |p_c| = "
                                 f"{p[I_LP] * 1e3:.4g} mm exceeds its length m = h + e = "
                                 f"{p[I_M] * 1e3:.4g} mm")
    return None


def _second_contact_problem(p):
    from core.model.design import I_PHI, I_THPC
    from core.model.qg2011 import four_bar, four_bar_workspace, second_contact_angle, wrap_angle

    lo, hi = four_bar_workspace(p)
    th_1 = np.linspace(lo, hi, 2001)[1:-1]
    th_q = np.array([four_bar(t, p)[0] for t in th_1]) + p[I_PHI] - math.pi
    th_q = th_q[np.isfinite(th_q)]
    if th_q.size == 0:
        return None  # the four-bar closes nowhere: _rest_angle_problem reports it
    q_lo, q_hi = float(th_q.min()), float(th_q.max())
    th_qc = wrap_angle(second_contact_angle(p[I_THPC], p))
    if not q_lo <= th_qc <= q_hi:
        return ("object", "q_c", f"the second phalanx cannot reach q_c: it needs th_q = "
                                 f"{th_qc:.4f} rad at the first contact, the four-bar allows "
                                 f"[{q_lo:.4f}, {q_hi:.4f}] rad")
    return None


def validate(config: StudyConfig, mechanisms) -> None:
    """Raise the first reach problem of any of ``mechanisms`` (ConfigError, exit 2)."""
    for name in mechanisms:
        problems = reach_problems(config, name)
        if problems:
            raise problems[0]


def check_qsm_step(config: StudyConfig, step: float) -> None:
    """StudyInputError if a QSM step [m] is unusable over the config's sweep (its grid
    must have from 2 to ``MAX_POINTS`` points)."""
    if not (step > 0 and math.isfinite(step)):
        raise StudyInputError(f"QSM step {step!r} m: must be a positive length")
    problem = step_problem(step, config.sweep)
    if problem:
        raise StudyInputError(f"QSM step {step_label(step)} {problem} of {config.path}")


def qsm_points(config: StudyConfig, step: float) -> np.ndarray:
    """The QSM grid [m] of a step over the config's sweep (``check_qsm_step`` first)."""
    from core.model.grid import qsm_grid

    check_qsm_step(config, step)
    return qsm_grid(config.sweep.rho0_start, config.sweep.rho0_stop, step)


def sweep_variant(config: StudyConfig, model: str, variant: str | None) -> str | None:
    """The QSM variant of a sweep: ``variant``, else the config's ``qsm.variant``;
    None for the KSM (StudyInputError if one is given for it)."""
    if model != "qsm":
        if variant is not None:
            raise StudyInputError("a QSM variant applies to the QSM only (--model qsm)")
        return None
    return canonical_variants([variant if variant is not None else config.qsm_variant])[0]


def choose_kernels(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
                   variants: int = 1) -> str:
    """Fix the kernel mode (``core.kernels.choose``) for a run from its size
    (``run_work``), before any kernel is imported. Returns the mode."""
    from core import kernels

    return kernels.choose(run_work(config, mechanisms, model, steps, variants))


def run_work(config: StudyConfig, mechanisms=None, model: str = "ksm", steps=None,
             variants: int = 1) -> int:
    """The size of a run of ``model`` on ``mechanisms`` in ``core.kernels`` work units:
    the KSM's points, or each QSM step's points,
    each with its exact KSM reference, for each of ``variants``."""
    from core.model.grid import qsm_run_points

    names = select_mechanisms(config, mechanisms)
    sw = config.sweep
    if model == "qsm":
        work = 2 * qsm_run_points(sw.rho0_start, sw.rho0_stop, steps or config.qsm_steps) * variants
    else:
        work = sw.points
    return work * len(names)


def plan_sweep(config, mechanisms, model, steps, check_reach=True):
    """Mechanism names and QSM steps of a sweep, checked (reach only if ``check_reach``)."""
    if model not in MODELS:
        raise StudyInputError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}")
    names = select_mechanisms(config, mechanisms)
    if check_reach:
        validate(config, names)
    steps = list(config.qsm_steps if not steps else steps) if model == "qsm" else []
    for step in steps:
        check_qsm_step(config, step)
    return names, steps


def plan_error_study(config, mechanism, steps, check_reach=True):
    """The mechanism name and QSM steps of an error study, checked."""
    if mechanism is None:
        mechanism = default_error_mechanism(config)
    name = select_mechanisms(config, [mechanism])[0]
    if check_reach:
        validate(config, [name])
    steps = list(config.qsm_steps if not steps else steps)
    for step in steps:
        check_qsm_step(config, step)
    return name, steps


def default_error_mechanism(config: StudyConfig) -> str:
    return (DEFAULT_ERROR_MECHANISM if DEFAULT_ERROR_MECHANISM in config.mechanisms
            else next(iter(config.mechanisms)))


def kept_variants(names: list[str], variant_runs: bool) -> list[str]:
    """The variants whose runs an error study keeps (and writes): all, or the paper's only."""
    return names if variant_runs else [v for v in names if v == PAPER_VARIANT]


def run_files(names) -> list[str]:
    """The files of runs with these stems: a Parquet table and an MCAP recording each."""
    return [f"{stem}.{ext}" for stem in names for ext in ("parquet", "mcap")]


def distinct_runs(runs: list[tuple[str, float | None]]) -> list[str]:
    """The stems of runs given as (stem, step [m]); StudyInputError, before any work,
    when two runs would write the same files (steps that differ by less than their
    file names show: 0.2 mm and 0.20000001 mm are both qsm_a_0.2mm)."""
    seen: dict[str, float | None] = {}
    for stem, step in runs:
        if stem in seen:
            steps = f"steps {seen[stem]!r} m and {step!r} m" if step is not None else "two runs"
            raise StudyInputError(f"{steps} would both be written as {stem}.parquet; "
                                  "give steps whose names differ (or each step once)")
        seen[stem] = step
    return list(seen)


def planned_sweep_files(config, mechanisms=None, model="ksm", steps=None, exact=True,
                        variant=None) -> list[str]:
    """The file names ``sweep_study`` will write (nothing is computed)."""
    names, steps = plan_sweep(config, mechanisms, model, steps, check_reach=False)
    variant = sweep_variant(config, model, variant)
    if model == "ksm":
        stems = [f"ksm_{n}" + ("" if exact else "_paper") for n in names]
    else:
        stems = distinct_runs([(qsm_run_name(n, s, variant), s) for n in names for s in steps])
    return run_files(stems)


def planned_error_files(config, mechanism=None, steps=None, variants=None,
                        variant_runs: bool = True) -> list[str]:
    """The file names ``error_study`` will write (nothing is computed): each run's
    Parquet + MCAP, ``error_<m>.parquet`` when the paper's QSM runs, and
    ``variants_<m>.parquet`` when ``variants`` are given."""
    name, steps = plan_error_study(config, mechanism, steps, check_reach=False)
    names = canonical_variants(variants if variants is not None else [PAPER_VARIANT])
    files = run_files(distinct_runs([(qsm_run_name(name, s, v), s) for s in steps
                                      for v in kept_variants(names, variant_runs)]))
    if PAPER_VARIANT in names:
        files.append(f"error_{name}.parquet")
    if variants is not None:
        files.append(f"variants_{name}.parquet")
    return files


def error_study_ticks(config, mechanism=None, steps=None, variants=None,
                      variant_runs: bool = True) -> int:
    """How many times ``error_study`` calls ``progress``: twice per run (computed,
    written), once more for the variant error study."""
    files = planned_error_files(config, mechanism, steps, variants, variant_runs)
    runs = sum(f.endswith(".mcap") for f in files)
    return 2 * runs + (variants is not None)


def tick(progress: Progress | None, label: str) -> None:
    if progress is not None:
        progress(label)
