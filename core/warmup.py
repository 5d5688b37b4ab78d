"""Compile numba kernels in short-lived child processes, not in the one that uses them.

numba compiles single-threaded, and on an empty cache a ``finger report``
spends most of its time compiling: the KSM, derived-column and stiffness
kernels (the "ksm" group) and the QSM variant kernels (the "qsm" group). Each
group compiles in a child
process of its own, the two at once on the machine's two cores; the kernels
land in the shared on-disk cache (numba writes its cache files atomically) and
the parent only loads them, after waiting for the children
(``core.studies.compile_in_children``, called by ``finger report``,
``error-study`` and ``sweep`` before their studies).

Why children, for memory: numba keeps the LLVM modules of everything a process
compiled for the life of that process, so a process that compiled the KSM is
much larger than one that loaded the same kernels from the cache, and the
report's datasets and figures would come on top of that. A child gives that
memory back when it exits, so a cold run peaks no higher than a warm one. The
times and peak memory of cold and warm runs are in ``make bench``'s output
(quoted, with its date, in the README's performance table).

A group whose kernels are all in the cache (``is_cached``) starts no child, so
a warm run neither waits nor spends the other core on loading. Results do not
depend on who compiled: the cache holds the same machine code, and if a child
fails the parent compiles what it calls itself (slower and larger, same numbers).
"""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: The kernel groups, in the order the report needs them.
GROUPS = ("ksm", "qsm")


def _design_and_grid():
    import numpy as np

    from core.model.design import paper_design

    return paper_design("a").as_vector(), np.linspace(0.015, 0.02, 6)


def compile_ksm_kernels() -> None:
    """Run, once, each kernel the KSM studies and the report's checks call (fills the cache):
    the exact KSM sweep with its derived columns, the stiffness terms the datasets
    record, the rho and th_q of a streamed QSM run's reference, the variant study's
    polish and th_q helpers, and the small geometry
    functions the studies and tables call from Python.

    Called with the same argument types as by the report, so the cached signatures
    are the ones it loads.
    """
    from core.model import api, points, qg2011
    from core.model.ksm import C_TH1, C_THP
    from core.model.qsm_variants import distal_angles, polished_rows

    p, grid = _design_and_grid()
    sweep = api.ksm_sweep(p, grid)  # ksm.sweep and points.evaluate
    points.stiffness_terms_rows(sweep.rows[:2], p)
    points.actuator_and_distal(sweep.rows, p)
    polished_rows(sweep.rows, p, 1)
    distal_angles(sweep.rows, p)
    th_p, th_1 = float(sweep.rows[0, C_THP]), float(sweep.rows[0, C_TH1])
    qg2011.four_bar_workspace(p)
    qg2011.four_bar(th_1, p)
    qg2011.wrap_angle(qg2011.second_contact_angle(th_p, p))
    qg2011.actuator_length(th_p, th_1, p)


def compile_qsm_kernels(variants: list[str]) -> None:
    """Run each QSM kernel of ``variants`` (the paper's always) once (fills the cache).

    The kernels are called directly from the rest configuration, so this does not
    compile the KSM the "ksm" child is compiling at the same time.
    """
    import numpy as np

    from core.model import ksm
    from core.model.api import rest_configuration

    p, grid = _design_and_grid()
    psi = rest_configuration(p)
    out = np.zeros((grid.size + 32, ksm.N_ROW))
    for kernel in qsm_kernels(variants):
        kernel(grid, p, psi, 0, 0.0, out)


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


def group_kernels(group: str, variants: list[str]) -> list:
    """The dispatchers whose compilation dominates ``group`` (what ``is_cached`` checks)."""
    if group == "ksm":
        from core.model import ksm, points
        from core.model.qsm_variants import distal_angles, polished_rows
        return [ksm.sweep, points.evaluate, points.stiffness_terms_rows, points.actuator_and_distal,
                polished_rows, distal_angles]
    from core.model import qsm
    from core.model.qsm_variants import variant_sweep
    # Every variant but the paper's runs the one compiled variant_sweep.
    return [qsm.sweep] + ([variant_sweep] if any(v != "paper" for v in variants) else [])


def is_cached(dispatcher) -> bool:
    """Whether numba's on-disk cache holds machine code of ``dispatcher`` for its current
    source and this CPU (for any signature), read from the cache's index without
    loading anything. False when it cannot tell (numba's cache internals are not a
    public API): the caller then compiles in a child, which is only slower."""
    try:
        cache = dispatcher._cache
        index = cache._cache_file._load_index()  # {} if missing or made from another source
        codegen = dispatcher.targetctx.codegen()
        return any(key[1:] == cache._index_key(key[0], codegen)[1:] for key in index)
    except Exception:  # noqa: BLE001 - any failure means "don't know"
        return False


@dataclass
class Warmup:
    """The children compiling kernel groups for this process: group -> process."""

    children: dict[str, subprocess.Popen] = field(default_factory=dict)

    def wait(self, group: str) -> None:
        """Block until the child compiling ``group`` (if any) exits: its kernels are then
        in the cache (or, if it failed, this process compiles them when it calls them)."""
        child = self.children.get(group)
        if child is not None:
            child.wait()

    def finish(self) -> None:
        """Reap every child (one still running is killed: the parent no longer needs it)."""
        for child in self.children.values():
            if child.poll() is None:
                child.kill()
            child.wait()


def start_background_compile(variants: list[str], groups=GROUPS) -> Warmup:
    """Start one child per group of ``groups`` whose kernels are not all cached.

    The children inherit NUMBA_CACHE_DIR (set by ``core/__init__.py``), so they
    share the parent's cache. Their output is discarded: they only fill the cache.
    A child that cannot start is left out (the parent then compiles that group).
    """
    calls = {"ksm": "compile_ksm_kernels()", "qsm": f"compile_qsm_kernels({list(variants)!r})"}
    warmup = Warmup()
    for group in groups:
        if all(is_cached(k) for k in group_kernels(group, variants)):
            continue
        code = f"from core.warmup import {calls[group].split('(')[0]}; {calls[group]}"
        try:
            warmup.children[group] = subprocess.Popen(
                [sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        except OSError:
            pass
    return warmup


# --------------------------------------------------------------------------
# Compiling in the background for the next run (``core.kernels``)
# --------------------------------------------------------------------------
#: The groups a detached compile knows: the closed-form finger's, and the generic linkage's.
DETACHED_GROUPS = ("ksm", "qsm", "linkage")
LOCK_NAME = "finger-compile.lock"


def compile_linkage_kernels() -> None:
    """Run, once, the generic model's KSM, QSM and derived columns on
    configs/three-phalanx.yaml (fills the cache)."""
    import numpy as np

    from core.linkage_config import load_linkage_config
    from core.linkage_design_map import warm_up
    from core.model.linkage import api

    warm_up()
    cfg = load_linkage_config(Path(__file__).resolve().parents[1] / "configs" / "three-phalanx.yaml")
    cl = next(iter(cfg.mechanisms.values()))
    grid = np.linspace(cfg.sweep.start, cfg.sweep.start + 0.01 * (cfg.sweep.stop - cfg.sweep.start), 3)
    rows = api.ksm_rows(cl.linkage, cl.q_closed, cl.mode_sign, grid)
    api.qsm_rows(cl.linkage, rows[0], cl.mode_sign, grid)


def _stamp(folder: Path, group: str) -> Path:
    """The file saying ``group`` was compiled into ``folder`` by these sources and this numba."""
    from importlib.metadata import version

    from core.numba_cache import sources_digest

    return folder / f"finger-{group}-{sources_digest()}-numba{version('numba')}.compiled"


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
                for group in closed:
                    warmup.wait(group)
                    if warmup.children.get(group) is None or warmup.children[group].returncode == 0:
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
