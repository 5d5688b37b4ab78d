"""Which kernels a run uses: numba's compiled ones, or the same Python uncompiled.

``core.model.jit`` holds the two modes; this module picks one for a run before
any kernel is imported, from the size of the run and never from the state of
numba's cache, so that one command on one config always gives the same
datasets. ``FINGER_KERNELS`` (the CLI's ``--kernels``) forces a mode; with
"auto" (the default) a run of at most ``PYTHON_MAX_WORK`` work units runs
uncompiled: a work unit is one equilibrium or one QSM step of the paper's
finger (a generic linkage's counts ``LINKAGE_WEIGHT`` units). Uncompiled, a
unit takes about a quarter of a millisecond, while loading the compiled
kernels takes about a second and compiling them, once, half a minute or more
(``make bench``, rows of ``bench/bench_compile.py``).

A run that went uncompiled under "auto" starts when it ends, unless
``FINGER_BACKGROUND_COMPILE`` is 0, one detached child that compiles the kernels
into numba's cache for the next, larger run (``core.warmup.start_detached``).

Every dataset records the mode in its provenance (``mode()``, key ``kernels``): the two
can differ at round-off (they do not on the paper's sweeps; the tests bound it).
"""
from __future__ import annotations

import math
import os

from core.model import jit

#: Largest run, in work units, that "auto" runs uncompiled (a few seconds at most).
PYTHON_MAX_WORK = 8000
#: Work units of one equilibrium or QSM step of a generic linkage (``core.model.linkage``),
#: whose kernels loop over bodies and joints: slower uncompiled than the closed forms.
LINKAGE_WEIGHT = 4
#: Environment variable: "0" keeps a run from compiling in the background.
BACKGROUND_ENV = "FINGER_BACKGROUND_COMPILE"


def choose(work: float, groups=("ksm", "qsm")) -> str:
    """Fix this process' kernel mode for a run of ``work`` units (see the module
    docstring); returns the mode ("compiled" or "python"). ``groups``: the kernel
    groups (``core.warmup.GROUPS``, "linkage") a background compile fills when the
    run goes uncompiled under "auto"."""
    wanted = jit.requested()
    if wanted != jit.AUTO:
        return jit.choose(wanted)
    if jit.is_fixed():  # kernels already loaded in this process (a library caller)
        return jit.mode()
    mode = jit.choose(auto_mode(work))
    if mode == jit.PYTHON and os.environ.get(BACKGROUND_ENV, "1").strip() != "0":
        import atexit

        from core.warmup import start_detached

        atexit.register(start_detached, groups)  # once this run is over: it keeps both cores
    return mode


def auto_mode(work: float) -> str:
    """The mode "auto" picks for a run of ``work`` units."""
    return jit.PYTHON if work <= PYTHON_MAX_WORK else jit.COMPILED


def compiled_run() -> str:
    """``choose`` for a run that needs the compiled kernels (a report, a design map)."""
    return choose(math.inf)


def mode() -> str:
    """The mode this process runs the kernels in ("compiled" or "python"), as datasets record it."""
    return jit.mode()
