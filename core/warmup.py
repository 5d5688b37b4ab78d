"""Compile numba kernels in short-lived child processes, not in the one that uses them.

numba compiles single-threaded, and on an empty cache a ``finger report``
spends most of its time compiling: the KSM, derived-column and stiffness
kernels (the "ksm" group) and the QSM variant kernels with the variant study's
polish (the "qsm" group). Two children compile them at once on the machine's
two cores, the groups' tasks split between them so that the two take about as
long (``TASKS``; the generic linkage's "linkage" group likewise); the kernels
land in the shared on-disk cache (numba writes
its cache files atomically) and the parent only loads them. The parent waits
for a group's kernels to be in the cache, not for the child to exit, so that
``finger report`` runs its KSM studies while the QSM's kernels still compile
(``compile_groups``, through ``core.runs.compile_in_children``, called by
``finger report``, ``error-study`` and ``sweep`` before their studies).

Why children, for memory: numba keeps the LLVM modules of everything a process
compiled for the life of that process, so a process that compiled the KSM is
much larger than one that loaded the same kernels from the cache, and the
report's datasets and figures would come on top of that. A child gives that
memory back when it exits, so a cold run peaks no higher than a warm one. The
times and peak memory of cold and warm runs are in ``make bench``'s output
(quoted, with its date, in the README's performance table).

A task whose kernels are all in the cache (``is_cached``) is left out, and a
child with no task starts not at all, so a warm run neither waits nor spends the
other core on loading. Results do not depend on who compiled: the cache holds
the same machine code, and if a child fails the parent compiles what it calls
itself (slower and larger, same numbers).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

#: The kernel groups, in the order the report needs them: "ksm", what a KSM sweep runs
#: (the sweep, its derived columns and stiffness terms, the checks' geometry), and
#: "qsm", what the QSM runs and error studies add (the QSM variants, the variant
#: study's polish and th_q).
GROUPS = ("ksm", "qsm")

#: The compile tasks: task -> (its group, the child it compiles in). The KSM sweep's
#: own kernels are about half of the whole; every other task goes to the second
#: child, so that two children compiling everything take about as long as each other
#: and the kernels the second child's tasks share (the stiffness and workspace
#: kernels of the QSM and the stiffness terms, the Newton iteration of the QSM
#: variants and the polish) compile once. A task runs its kernels from the rest
#: configuration or from QSM rows, never through the KSM sweep, which the first
#: child is compiling at the same time. Tasks of one child run in this order. The
#: generic linkage's kernels ("linkage", ``core.linkage_study.choose_kernels``)
#: split the same way: its config loading and KSM in one child, its QSM and derived
#: columns in the other.
TASKS = {"ksm_sweep": ("ksm", 0), "stiffness_terms": ("ksm", 1),
         "qsm_sweeps": ("qsm", 1), "polish": ("qsm", 1),
         "linkage_ksm": ("linkage", 0), "linkage_qsm": ("linkage", 1)}


def _design_and_grid():
    import numpy as np

    from core.model.design import paper_design

    return paper_design("a").as_vector(), np.linspace(0.015, 0.02, 6)


def compile_ksm_sweep(variants=()) -> None:
    """Run, once, the exact KSM sweep with its derived columns and the small geometry
    functions the studies and tables call from Python (fills the cache)."""
    from core.model import api, qg2011
    from core.model.ksm import C_TH1, C_THP

    p, grid = _design_and_grid()
    sweep = api.ksm_sweep(p, grid)  # ksm.sweep and points.evaluate
    th_p, th_1 = float(sweep.rows[0, C_THP]), float(sweep.rows[0, C_TH1])
    qg2011.four_bar_workspace(p)
    qg2011.four_bar(th_1, p)
    qg2011.wrap_angle(qg2011.second_contact_angle(th_p, p))
    qg2011.actuator_length(th_p, th_1, p)


def _qsm_rows(variants=(), kernels=None):
    """Rows (the KSM's row layout) of the paper's QSM on a short grid from the rest
    configuration, after running each kernel of ``kernels`` (default: the paper's) there."""
    import numpy as np

    from core.model import ksm
    from core.model.api import rest_configuration

    p, grid = _design_and_grid()
    psi = rest_configuration(p)
    out = np.zeros((grid.size + 32, ksm.N_ROW))
    n = 0
    for kernel in kernels or qsm_kernels(["paper"]):
        n = kernel(grid, p, psi, 0, 0.0, out)[0]
    return out[:n], p


def compile_stiffness_terms(variants=()) -> None:
    """Run, once, the stiffness terms the datasets record, the rho and th_q of a
    streamed QSM run's reference and the recordings' float text (fills the cache)."""
    from core.model import float_text, points

    rows, p = _qsm_rows()
    points.stiffness_terms_rows(rows[:2], p)
    points.actuator_and_distal(rows, p)
    float_text.json_literals(rows[0])


def compile_qsm_sweeps(variants) -> None:
    """Run each QSM kernel of ``variants`` (the paper's always) once (fills the cache)."""
    _qsm_rows(kernels=qsm_kernels(list(variants)))


def compile_polish(variants=()) -> None:
    """Run, once, the variant study's polish and th_q of reference rows (fills the cache)."""
    from core.model.qsm_variants import distal_angles, polished_rows

    rows, p = _qsm_rows()
    polished_rows(rows, p, 1)
    distal_angles(rows, p)


#: The linkage config whose kernels the warm-up compiles (any linkage's have the same types).
_LINKAGE_EXAMPLE = Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml"


def _linkage_types():
    """(types of a ``Linkage`` and a ``Work`` as Python passes them, the same as the
    kernels pass them to each other (refs), the scalar and array types of the other
    arguments by name): those of every linkage, read from the example's base linkage
    before its loops are closed (no kernel runs)."""
    from numba import typeof, types

    from core.linkage_config import unclosed_linkage
    from core.model.linkage import arrays
    from core.model.linkage.ref_type import ArraysRef

    lk = unclosed_linkage(_LINKAGE_EXAMPLE)
    value = (typeof(lk), typeof(arrays.new_work(lk)))
    ref = tuple(ArraysRef(t) for t in value)
    scalars_and_arrays = SimpleNamespace(
        index=types.int64, real=types.float64, flag=types.boolean, default_true=types.Omitted(True),
        vector=types.float64[::1], matrix=types.float64[:, ::1])
    return value, ref, scalars_and_arrays


def linkage_compile_plan() -> dict[str, list]:
    """What the two "linkage" children compile, stage by stage: stage -> [(kernel,
    argument types)], the types those of the kernel's callers (a kernel compiled for
    other types would be compiled again when called). Compiled without being run,
    each stage in order, the stages in ``LINKAGE_STAGES`` order per child:

    - "kinematics": the loop closure and its derivatives, which every other kernel
      calls;
    - "ksm": the KSM sweep, the longest to compile;
    - "statics": the statics, the transmission, the event values and contact switches
      that the KSM and the QSM share, and what loading a config runs of the statics
      (the cut joints' angles, the actuator's unloaded command): none of them calls
      the kinematics, so the other child compiles them meanwhile;
    - "loading and qsm": what loading a config runs of the kinematics, the paper QSM
      and the derived columns, once the kinematics are cached.
    """
    from core.model.linkage import api, entry, kinematics, ksm, points, qsm, statics

    value, ref, t = _linkage_types()
    return {
        "kinematics": [(kinematics.configure, (*ref, t.vector, t.real, t.flag))],
        "ksm": [(ksm.sweep, (*value, t.vector, t.vector, t.real, t.real, t.flag, t.matrix))],
        "statics": [
            (statics.statics_into, (*ref, t.real, t.flag)),
            (statics.transmission_into, (*ref, t.vector)),
            (ksm.event_values_into, (*ref, t.vector)),
            (ksm._foot_on_segment, (*ref, t.index)),
            (ksm.switch_contact, (*ref, t.index)),
            (ksm._write_row, (*ref, t.matrix, t.index, t.real, t.real, t.real, t.real)),
            (statics.joint_angle, (*value, t.index)),
            (entry.statics_into, (*value, t.real, t.flag)),
            (api.unloaded_command, value)],
        "loading and qsm": [
            (entry.pose, value),
            (entry.closure_residual, value),
            (entry.closure_jacobian, value),
            (entry.configure, (*value, t.vector, t.real, t.default_true)),
            (kinematics.assembly_sign, value),
            (qsm.sweep, (*value, t.vector, t.vector, t.real, t.matrix)),
            (points._evaluate, (*value, t.matrix, t.real, t.matrix))],
    }


#: Each "linkage" child's stages of ``linkage_compile_plan``, in order.
LINKAGE_STAGES = {"linkage_ksm": ("kinematics", "ksm"), "linkage_qsm": ("statics", "loading and qsm")}
#: Longest wait [s] of the linkage's QSM child for the other one's kinematics.
LINKAGE_LOAD_WAIT = 300.0


def _compile_stage(plan: dict, stage: str) -> None:
    for kernel, argument_types in plan[stage]:
        kernel.compile(argument_types)


def compile_linkage_ksm(variants=()) -> None:
    """Compile the generic model's kinematics, then its KSM sweep (``linkage_compile_plan``)."""
    plan = linkage_compile_plan()
    for stage in LINKAGE_STAGES["linkage_ksm"]:
        _compile_stage(plan, stage)


def compile_linkage_qsm(variants=()) -> None:
    """Compile the generic model's statics, then, once the other child has cached the
    kinematics (``wait_for_sibling``), what loading a config runs, the QSM and the
    derived columns (``linkage_compile_plan``)."""
    from core.model.linkage import kinematics

    plan = linkage_compile_plan()
    first, then = LINKAGE_STAGES["linkage_qsm"]
    _compile_stage(plan, first)
    wait_for_sibling(kinematics.configure)
    _compile_stage(plan, then)


#: Environment variable: the process id of the child started before this one (its sibling).
SIBLING_ENV = "FINGER_COMPILE_SIBLING"


def wait_for_sibling(kernel, timeout: float = LINKAGE_LOAD_WAIT) -> bool:
    """Wait until ``kernel`` is cached, while the sibling child (``SIBLING_ENV``) that
    compiles it runs, for at most ``timeout`` seconds; True when it is cached. Without
    a sibling (one process compiling every task in turn), or once it has exited or
    died, this process compiles what it then calls itself."""
    pid = os.environ.get(SIBLING_ENV, "")
    deadline = time.monotonic() + timeout
    while not is_cached(kernel):
        if not (pid.isdigit() and _is_running(int(pid))) or time.monotonic() >= deadline:
            return False
        time.sleep(POLL_SECONDS)
    return True


def _is_running(pid: int) -> bool:
    """Whether process ``pid`` exists and has not exited (a zombie has)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: whether the process exists
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass
        return True


def compile_tasks(tasks, variants) -> None:
    """Run the compile ``tasks`` (keys of ``TASKS``) in this order (a child's whole work)."""
    for task in tasks:
        globals()[f"compile_{task}"](variants)


def compile_ksm_kernels() -> None:
    """Run, once, every kernel of the "ksm" group (fills the cache)."""
    compile_tasks(tasks_of(["ksm"]), [])


def compile_qsm_kernels(variants: list[str]) -> None:
    """Run, once, every kernel of the "qsm" group for ``variants`` (fills the cache)."""
    compile_tasks(tasks_of(["qsm"]), variants)


def tasks_of(groups) -> list[str]:
    """The compile tasks of ``groups``, in ``TASKS`` order."""
    return [task for task, (group, _) in TASKS.items() if group in groups]


def qsm_kernels(variants: list[str]) -> list:
    """The QSM kernels of ``variants``, the paper's ``qsm.sweep`` first."""
    from core.model import qsm
    from core.model.qsm_variants import VARIANT_KERNELS, canonical_variant

    kernels = [qsm.sweep]
    for variant in variants:
        kernel = VARIANT_KERNELS[canonical_variant(variant)]
        if kernel not in kernels:
            kernels.append(kernel)
    return kernels


def task_kernels(task: str, variants: list[str]) -> list:
    """The dispatchers whose compilation dominates ``task`` (what ``is_cached`` checks)."""
    from core.model import float_text, ksm, points, qsm
    from core.model.qsm_variants import distal_angles, polished_rows, variant_sweep

    if task == "ksm_sweep":
        return [ksm.sweep, points.evaluate]
    if task == "stiffness_terms":
        return [points.stiffness_terms_rows, points.actuator_and_distal, float_text.write_literals]
    if task == "polish":
        return [polished_rows, distal_angles]
    if task.startswith("linkage"):
        from core.model.linkage import ksm as lksm
        from core.model.linkage import points as lpoints
        from core.model.linkage import qsm as lqsm

        return [lksm.sweep] if task == "linkage_ksm" else [lqsm.sweep, lpoints._evaluate]
    # Every variant but the paper's runs the one compiled variant_sweep.
    return [qsm.sweep] + ([variant_sweep] if any(v != "paper" for v in variants) else [])


def group_kernels(group: str, variants: list[str]) -> list:
    """The dispatchers whose compilation dominates ``group``."""
    return [k for task in tasks_of([group]) for k in task_kernels(task, variants)]


def is_cached(dispatcher) -> bool:
    """Whether numba's on-disk cache holds machine code of ``dispatcher`` for its current
    source and this CPU (for any signature), read from the cache's index without
    loading anything. False when it cannot tell (numba's cache internals are not a
    public API): the caller then compiles in a child, which is only slower."""
    try:
        cache = dispatcher._cache
        files = cache._cache_file
        index = files._load_index()  # {} if missing or made from another source
        codegen = dispatcher.targetctx.codegen()
        # numba writes an entry's index before its data file (atomically): both must be there.
        return any(key[1:] == cache._index_key(key[0], codegen)[1:]
                   and os.path.exists(files._data_path(name)) for key, name in index.items())
    except Exception:  # noqa: BLE001 - any failure means "don't know"
        return False


#: Seconds between two looks at the cache while a child compiles what is waited for.
POLL_SECONDS = 0.1


def _canonical(variants) -> set[str]:
    """The QSM variants named, by their registry keys (a name it does not know as given)."""
    from core.model.variant_names import canonical_variant

    names = set()
    for v in variants:
        try:
            names.add(canonical_variant(v))
        except ValueError:
            names.add(v)
    return names


@dataclass
class Child:
    """A child process compiling ``tasks`` (keys of ``TASKS``), in that order, for ``variants``."""

    process: subprocess.Popen
    tasks: list[str]
    variants: list[str] = field(default_factory=list)

    def serves(self, group: str) -> bool:
        return any(TASKS[task][0] == group for task in self.tasks)

    def covers(self, task: str, variants: list[str]) -> bool:
        """Whether this child compiles ``task`` for ``variants`` (the QSM's depend on them)."""
        return task in self.tasks and (task != "qsm_sweeps"
                                       or _canonical(variants) <= _canonical(self.variants))

    def has_compiled(self, group: str) -> bool:
        """Whether the kernels of this child's tasks of ``group`` are all in the cache."""
        return all(is_cached(k) for task in self.tasks if TASKS[task][0] == group
                   for k in task_kernels(task, self.variants))


@dataclass
class Warmup:
    """The children compiling kernel groups for this process."""

    children: list[Child] = field(default_factory=list)

    def of(self, group: str) -> list[Child]:
        """The children compiling tasks of ``group`` (none when it was all cached)."""
        return [child for child in self.children if child.serves(group)]

    def wait(self, group: str) -> None:
        """Block until the children compiling ``group`` (if any) have cached its kernels or
        exited: they are then in the cache (or, if one failed, this process compiles them
        when it calls them). A child whose later tasks belong to another group may go on
        compiling them."""
        for child in self.of(group):
            while child.process.poll() is None and not child.has_compiled(group):
                time.sleep(POLL_SECONDS)

    def succeeded(self, group: str) -> bool:
        """Whether every child compiling ``group`` exited cleanly (once they exited)."""
        return all(child.process.returncode == 0 for child in self.of(group))

    def finish(self) -> None:
        """Reap every child (one still running is killed: the parent no longer needs it)."""
        for child in self.children:
            if child.process.poll() is None:
                child.process.kill()
            child.process.wait()


def start_background_compile(variants: list[str], groups=GROUPS, skip=()) -> Warmup:
    """Start the children (``TASKS``: at most two) compiling the tasks of ``groups``
    whose kernels are not all cached, but for those a child of ``skip`` is compiling.

    The children inherit NUMBA_CACHE_DIR (set by ``core/__init__.py``), so they
    share the parent's cache. Their output is discarded: they only fill the cache.
    A child that cannot start is left out (the parent then compiles its tasks).
    """
    todo = [t for t in tasks_of(groups) if not any(child.covers(t, variants) for child in skip)
            and not all(is_cached(k) for k in task_kernels(t, variants))]
    warmup = Warmup()
    for slot in sorted({TASKS[t][1] for t in todo}):
        tasks = [t for t in todo if TASKS[t][1] == slot]
        code = f"from core.warmup import compile_tasks; compile_tasks({tasks!r}, {list(variants)!r})"
        env = {k: v for k, v in os.environ.items() if k != SIBLING_ENV}
        if warmup.children:  # a task may wait for what the child before compiles
            env[SIBLING_ENV] = str(warmup.children[-1].process.pid)
        try:
            process = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=env)
        except OSError:
            continue
        warmup.children.append(Child(process, tasks, list(variants)))
    return warmup


#: The children this process started with ``compile_groups`` that may still be compiling.
_running = Warmup()


def compile_groups(variants: list[str], groups=GROUPS, wait_for=None) -> None:
    """Have the kernels of ``groups`` that the cache lacks compiled in children, and wait
    for those of ``wait_for`` (default: all of ``groups``).

    A child still compiling a group not waited for goes on while this process runs what
    it already has (a KSM study while the QSM's kernels compile); a later call naming
    that group waits for the same child instead of starting another, and a child
    still running when this process exits is killed. First waits for a detached
    compile left running by an earlier run (``wait_for_detached``): it fills the same cache.
    """
    wait_for_detached()
    busy = [child for child in _running.children if child.process.poll() is None]
    started = start_background_compile(variants, groups, skip=busy)
    if started.children and not _running.children:
        import atexit

        atexit.register(_running.finish)
    _running.children += started.children
    for group in groups if wait_for is None else wait_for:
        _running.wait(group)
    _running.children = [c for c in _running.children if c.process.poll() is None]


# --------------------------------------------------------------------------
# Compiling in the background for the next run (``core.kernels``)
# --------------------------------------------------------------------------
#: The groups a detached compile knows: the closed-form finger's, and the generic linkage's.
DETACHED_GROUPS = ("ksm", "qsm", "linkage")
LOCK_NAME = "finger-compile.lock"


def compile_linkage_kernels() -> None:
    """Run, once, the generic model's design-map fast path, and compile the "linkage"
    group's tasks (``linkage_compile_plan``) one after the other in this process
    (fills the cache)."""
    from core.linkage_design_map import warm_up

    warm_up()
    compile_tasks(tasks_of(["linkage"]), [])


def _stamp(folder: Path, group: str) -> Path:
    """The file saying ``group`` was compiled into ``folder`` by these sources and this numba."""
    from core import installed_version
    from core.numba_cache import sources_digest

    return folder / f"finger-{group}-{sources_digest()}-numba{installed_version('numba')}.compiled"


def _cache_folder() -> Path | None:
    folder = os.environ.get("NUMBA_CACHE_DIR")  # set by core/__init__.py (core.numba_cache)
    return Path(folder) if folder else None


def start_detached(groups) -> bool:
    """Start one silent, detached child (``python -m core.warmup GROUP ...``) compiling the
    kernel ``groups`` whose stamp is missing from numba's cache folder; it outlives this
    process. Returns whether one started. Nothing starts when every stamp is there, and a
    child that finds another one holding the lock exits at once: one compiles at a time.
    """
    folder = _cache_folder()
    if folder is None:
        return False
    todo = [g for g in groups if g in DETACHED_GROUPS and not _stamp(folder, g).exists()]
    if not todo:
        return False
    env = {**os.environ, "FINGER_KERNELS": "compiled"}
    try:
        subprocess.Popen([sys.executable, "-m", "core.warmup", *todo], env=env,
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True,
                         cwd=Path(__file__).resolve().parents[1])
    except OSError:
        return False
    return True


def compile_detached(groups) -> None:
    """The detached child: holding the lock, compile each group (the closed form's two at
    once, in children of their own, as ``finger report`` does) and stamp it. Lowered
    priority; killed at any point it leaves the cache as good as before (numba writes
    each file atomically, and a group is stamped only once it is complete)."""
    import fcntl

    folder = _cache_folder()
    if folder is None:
        return
    try:
        os.nice(10)
    except OSError:
        pass
    with open(folder / LOCK_NAME, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return  # another child is compiling
        closed = [g for g in groups if g in GROUPS]
        if closed:
            warmup = start_background_compile(["paper"], groups=closed)
            try:
                for child in warmup.children:
                    child.process.wait()
                for group in closed:
                    if warmup.succeeded(group):
                        _stamp(folder, group).touch()
            finally:
                warmup.finish()
        if "linkage" in groups:
            compile_linkage_kernels()
            _stamp(folder, "linkage").touch()


def wait_for_detached(timeout: float | None = None) -> bool:
    """Block until no detached compile holds the lock of numba's cache folder (or
    ``timeout`` [s] passed): True when none does. For a run that is about to compile
    the same kernels itself, and for tests and benchmarks that must not race one."""
    import fcntl
    import time

    folder = _cache_folder()
    if folder is None or not (folder / LOCK_NAME).exists():
        return True
    deadline = None if timeout is None else time.monotonic() + timeout
    with open(folder / LOCK_NAME, "a") as lock:
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_SH | fcntl.LOCK_NB)
                fcntl.flock(lock, fcntl.LOCK_UN)
                return True
            except OSError:
                if deadline is not None and time.monotonic() > deadline:
                    return False
                time.sleep(0.2)


if __name__ == "__main__":  # python -m core.warmup GROUP ... (started by start_detached)
    compile_detached(sys.argv[1:])
