"""The model's kernels compiled by numba, or run as the plain Python they are written in.

Every kernel of ``core/model/`` is decorated with ``njit`` from here, not
numba's. In the **compiled** mode it is numba's ``njit`` (machine code, cached
on disk). In the **python** mode it returns the function itself and numba is
never imported: the same code runs in the interpreter, which for a small run
(a few hundred equilibria) is much faster than compiling it first. Which one a
process uses is fixed when the first kernel module is imported (``mode``);
``core.kernels`` chooses it from the size of the run before that.

The kernels are written so that both modes run the same arithmetic:
``borrowed`` is the identity in Python, ``prange`` is ``range``, and
``sqrt`` / ``acos`` return NaN outside their domain (numba's math does; Python's
raises). Both run the same floating-point operations in the same order (numba
fuses or reorders none without ``fastmath``) and call the same libm, so they
agree to the bit on the paper's sweeps; the tests bound the difference, and
every dataset records which mode made it. What differs is a division by zero:
the design's numpy scalars give inf or NaN (silently: their RuntimeWarnings
from the kernels are ignored), as ``error_model="numpy"`` does when compiled,
where numba's default error model raises ZeroDivisionError. The kernels test
their divisors (det == 0) where a finite design can reach zero, so only a
singular design (every stiffness zero) fails differently: an exception or a
non-finite result, each reported as a numerical failure.

This module imports numba only in the compiled mode.
"""
from __future__ import annotations

import math
import os

#: Environment variable naming the mode: "compiled", "python" or "auto" (the default).
ENV = "FINGER_KERNELS"
COMPILED, PYTHON, AUTO = "compiled", "python", "auto"
MODES = (COMPILED, PYTHON, AUTO)

_mode: str | None = None  # fixed by the first kernel decorated


class KernelModeError(RuntimeError):
    """A mode asked for after the kernels were loaded in the other one."""


def requested() -> str:
    """The mode the environment asks for (``ENV``; "auto" when unset or empty)."""
    value = os.environ.get(ENV, "").strip().lower() or AUTO
    if value not in MODES:
        raise KernelModeError(f"{ENV}={os.environ[ENV]!r}: choose one of {', '.join(MODES)}")
    return value


def mode() -> str:
    """The mode of this process: the one fixed by ``choose`` or by the first kernel
    imported; "auto" (nothing chosen yet) resolves to compiled."""
    global _mode
    if _mode is None:
        wanted = requested()
        _mode = PYTHON if wanted == PYTHON else COMPILED
    return _mode


def is_fixed() -> bool:
    """Whether the mode of this process is decided (a kernel module was imported)."""
    return _mode is not None


def choose(wanted: str) -> str:
    """Fix this process' mode to ``wanted`` (compiled or python) before any kernel is
    imported; returns the mode in force. Once fixed it stays: asking for the other
    one then raises ``KernelModeError`` (the kernels are already loaded)."""
    global _mode
    if wanted not in (COMPILED, PYTHON):
        raise ValueError(f"kernel mode {wanted!r}: choose {COMPILED} or {PYTHON}")
    if _mode is None:
        _mode = wanted
    elif _mode != wanted:
        raise KernelModeError(f"the model's kernels are already loaded {_mode} in this process; "
                              f"{wanted} needs a new process")
    return _mode


def njit(function=None, **options):
    """``numba.njit(**options)`` in the compiled mode, the function itself in the python
    mode; used as ``@njit(cache=True, ...)`` like numba's."""
    def decorate(fn):
        if mode() == PYTHON:
            return fn
        import numba
        return numba.njit(**options)(fn)
    return decorate if function is None else decorate(function)


def bound_call(kernel, args):
    """A callable that runs ``kernel`` on arguments of the types of ``args``: its compiled
    entry point for those types (compiled, or loaded from the cache, now), or, uncompiled,
    ``kernel`` itself. For a caller that calls one kernel again and again with arguments
    of fixed types (a stepper in a control loop): the dispatcher works out the type of
    every argument at each call, which for a NamedTuple of arrays takes longer than the
    kernel. The entry point checks no types: every call must pass the same types."""
    if mode() == PYTHON:
        return kernel
    from numba import typeof

    return kernel.compile(tuple(typeof(a) for a in args))


def _nan_outside(fn):
    """``fn`` (a math function), returning NaN where Python's raises a domain error."""
    def call(x):
        try:
            return fn(x)
        except ValueError:
            return math.nan
    call.__name__, call.__doc__ = fn.__name__, fn.__doc__
    return call


def _identity(x):
    return x


def _one_thread() -> int:
    return 1


def _unreferenced_view(context, builder, ty, value):
    """LLVM value of an array of type ``ty`` viewing ``value``'s memory, without a meminfo."""
    from numba.core import cgutils

    src = context.make_array(ty)(context, builder, value=value)
    dst = context.make_array(ty)(context, builder)
    dst.meminfo = cgutils.get_null_value(dst.meminfo.type)
    dst.parent = cgutils.get_null_value(dst.parent.type)
    dst.nitems, dst.itemsize, dst.data = src.nitems, src.itemsize, src.data
    dst.shape, dst.strides = src.shape, src.strides
    return dst._getvalue()


def _unreferenced_views(context, builder, ty, value):
    """LLVM value of the tuple of arrays ``value`` (of type ``ty``) as such views, each."""
    return context.make_tuple(builder, ty, [
        _unreferenced_view(context, builder, t, builder.extract_value(value, i)) for i, t in enumerate(ty)])


def is_arrays(ty) -> bool:
    """Whether the numba type ``ty`` is a tuple of arrays (a workspace, a ``Linkage``, a ``Work``)."""
    from numba import types

    return isinstance(ty, types.BaseTuple) and all(isinstance(t, types.Array) for t in ty)


def _compiled_borrowed():
    """numba's ``borrowed`` intrinsic (see ``borrowed`` in the module's names)."""
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def borrowed(typingctx, arrays):
        """An array, or a tuple of arrays (a workspace), as views that are not reference counted.

        Numba increfs and decrefs every array of every argument at each call of a
        compiled function (two atomic operations per array); with the workspace's
        22 arrays that costs more than the arithmetic of a Newton iteration or a
        QSM step. The hot loops therefore pass borrowed views to their callees.
        Rule: only borrow what the caller keeps alive for the whole call, i.e. a
        function's own arguments, and never return a borrowed view.
        """
        if isinstance(arrays, types.Array):
            def codegen(context, builder, sig, args):
                return _unreferenced_view(context, builder, arrays, args[0])
            return arrays(arrays), codegen
        if is_arrays(arrays):
            def codegen(context, builder, sig, args):
                return _unreferenced_views(context, builder, arrays, args[0])
            return arrays(arrays), codegen
        return None

    return borrowed


def _python_names() -> dict:
    import warnings

    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"core\.model\.")
    return {"sqrt": _nan_outside(math.sqrt), "acos": _nan_outside(math.acos), "prange": range,
            "borrowed": _identity, "get_num_threads": _one_thread}


def _compiled_names() -> dict:
    import numba

    return {"sqrt": math.sqrt, "acos": math.acos, "prange": numba.prange,
            "borrowed": _compiled_borrowed(), "get_num_threads": numba.get_num_threads}


#: The names whose meaning depends on the mode (``__getattr__``): ``sqrt`` and ``acos``
#: (NaN outside the domain in both modes), ``prange`` (numba's parallel range / range),
#: ``borrowed`` (a not reference-counted view of an array or tuple of arrays, which
#: spares numba's reference counting at each call / the identity) and
#: ``get_num_threads`` (numba's / 1).
MODE_NAMES = ("sqrt", "acos", "prange", "borrowed", "get_num_threads")
_names: dict | None = None


def __getattr__(name):
    """The mode-dependent names (``MODE_NAMES``), resolved, and the mode fixed, on first use."""
    global _names
    if name not in MODE_NAMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if _names is None:
        _names = _python_names() if mode() == PYTHON else _compiled_names()
    return _names[name]
