"""Compile numba kernels in a second process while this one works.

numba compiles single-threaded, and a cold ``finger report`` spends most of its
time compiling: the KSM and derived-column kernels (~23 s here) and the QSM
variant kernels (~20 s). This module compiles the latter in a child process on
the other core; the kernels land in the shared on-disk cache (numba writes its
cache files atomically), and the parent loads them when it gets there, or
compiles them itself if the child is not done yet. Results do not depend on who
compiled: the cache holds the same machine code.
"""
from __future__ import annotations

import subprocess
import sys



def compile_kernels(variants: list[str]) -> None:
    """Run each kernel the report needs besides the KSM once (fills the cache).

    The kernels are called directly from the rest configuration, so the child
    does not compile the KSM the parent is compiling at the same time.
    """
    import numpy as np

    from core.model import ksm, points, qsm
    from core.model.api import rest_configuration
    from core.model.design import paper_design
    from core.model.qsm_variants import VARIANT_KERNELS, canonical_variant

    p = paper_design("a").as_vector()
    grid = np.linspace(0.015, 0.02, 6)
    psi = rest_configuration(p)
    out = np.zeros((grid.size + 32, ksm.N_ROW))
    qsm.sweep(grid, p, psi, 0, 0.0, out)
    points.stiffness_terms_rows(out[:2], p)
    for variant in variants:
        name = canonical_variant(variant)
        if name != "paper":
            VARIANT_KERNELS[name](grid, p, psi, 0, 0.0, out)


def start_background_compile(variants: list[str]) -> subprocess.Popen | None:
    """Start ``compile_kernels(variants)`` in a child process (None if it cannot start).

    The child inherits NUMBA_CACHE_DIR (set by ``core/__init__.py``), so both
    processes share one cache. Its output is discarded: it only warms the cache.
    """
    code = f"from core.warmup import compile_kernels; compile_kernels({list(variants)!r})"
    try:
        return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    except OSError:
        return None


def finish(child: subprocess.Popen | None) -> None:
    """Reap the child (it is killed if still running: the parent no longer needs it)."""
    if child is None:
        return
    if child.poll() is None:
        child.kill()
    child.wait()



