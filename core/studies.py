"""The study API in one namespace, for callers that use several of its parts.

The studies live in ``core.study_plan`` (what a study will run and write,
checked before any work), ``core.runs`` (running and timing them),
``core.study_output`` (writing them as Parquet + MCAP with a manifest) and
``core.checks`` (``finger check``'s diagnostics).
"""
from core.checks import PAPER_WORKSPACE, MechanismCheck, check_config, check_mechanism
from core.runs import (
    KERNEL_ARITHMETIC, ErrorStudy, RunResult, StudyFailed, compile_in_children, iter_sweep,
    run_error_study, run_ksm, run_qsm, run_qsm_variants, run_sweep, warm_up,
)
from core.study_output import (
    StudyOutput, error_study, machine_info, sweep_study, tool_version, write_run,
)
from core.study_plan import (
    DEFAULT_ERROR_MECHANISM, MODELS, PAPER_VARIANT, SWITCHING, Progress, StudyInputError,
    canonical_variants, choose_kernels, default_config_path, error_study_ticks,
    planned_error_files, planned_sweep_files, qsm_points, qsm_run_name, reach_problems,
    run_files, run_work, select_mechanisms, step_label, sweep_variant, validate,
)

__all__ = [
    "DEFAULT_ERROR_MECHANISM", "KERNEL_ARITHMETIC", "MODELS", "PAPER_VARIANT", "PAPER_WORKSPACE",
    "SWITCHING", "ErrorStudy", "MechanismCheck", "Progress", "RunResult", "StudyFailed",
    "StudyInputError", "StudyOutput", "canonical_variants", "check_config", "check_mechanism",
    "choose_kernels", "compile_in_children", "default_config_path", "error_study",
    "error_study_ticks", "iter_sweep", "machine_info", "planned_error_files",
    "planned_sweep_files", "qsm_points", "qsm_run_name", "reach_problems", "run_error_study",
    "run_files", "run_ksm", "run_qsm", "run_qsm_variants", "run_sweep", "run_work",
    "select_mechanisms", "step_label", "sweep_study", "sweep_variant", "tool_version",
    "validate", "warm_up",
]
