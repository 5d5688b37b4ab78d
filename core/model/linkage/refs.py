"""How the compiled kernels of the generic model pass a ``Linkage`` and a ``Work`` to each other.

Imported by the kernel modules only (not by ``arrays``, which the config reader
imports before ``core.kernels`` has chosen the kernels' mode).
"""
from __future__ import annotations

from core.model import jit
from core.model.jit import njit


def _identity(x):
    return x


@njit(cache=True, inline='always')
def flag(value):
    """The bool ``value`` typed as a plain bool, not as the literal True or False.

    Numba compiles a kernel once more for each literal it is called with: f(True),
    f(False) and f(x > 0) are three compilations of f. A kernel called with
    ``flag(True)`` and ``flag(False)`` is compiled once.
    """
    return value == True  # noqa: E712 (the comparison is what drops the literal type)


@njit(cache=True, inline='always')
def copy_into(dst, src):
    """``dst[:] = src`` for two 1-D arrays of one length, as a loop. Numba's slice
    assignment checks the shapes with an error message it formats at run time, and
    compiling that formatting costs each process that compiles a kernel with one about
    2 s; this raises with a fixed message instead. Same values copied."""
    if src.shape[0] != dst.shape[0]:
        raise ValueError("copy_into: the arrays' lengths differ")
    for i in range(dst.shape[0]):
        dst[i] = src[i]


def _references():
    """(as_ref, views): how the compiled kernels pass a ``Linkage`` and a ``Work`` to each other.

    Numba passes a NamedTuple of arrays to a compiled callee as every field of every
    array, one argument each: some 500 for a linkage and its work, copied and
    reference-counted at every call. A kernel therefore makes ``lr = as_ref(lk)`` (a
    pointer to a copy, one argument: ``ref_type.ArraysRef``) and passes that on; it
    reads the fields through ``lk = views(lr)``, which is the ref too: ``lk.W`` loads
    that one array, as a view, where it is read. ``as_ref`` and ``views`` of a ref
    are the ref itself and of a NamedTuple a ref to a copy of it, so a kernel takes
    either, from Python or from another kernel. The views are unreferenced (as
    ``core.model.jit.borrowed``'s), so the same rule holds: a ref and its views
    live as long as the function that made the ref; never return or store one.
    In the python mode of ``core.model.jit`` both are the identity.
    """
    if jit.mode() == jit.PYTHON:
        return _identity, _identity
    from numba.extending import intrinsic

    from .ref_type import ArraysRef, store_ref

    def _ref(typingctx, value):
        if isinstance(value, ArraysRef):
            return value(value), lambda context, builder, sig, args: args[0]
        if not jit.is_arrays(value):
            return None
        return ArraysRef(value)(value), lambda context, builder, sig, args: store_ref(
            context, builder, value, args[0])

    # A kernel reads a ``Linkage`` or a ``Work`` through a ref either way: ``views`` is
    # ``as_ref``, named for what the kernel does with it (reads the fields it uses).
    ref = intrinsic(_ref)
    return ref, ref


as_ref, views = _references()
