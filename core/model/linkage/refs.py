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


def _references():
    """(as_ref, views): how the compiled kernels pass a ``Linkage`` and a ``Work`` to each other.

    Numba passes a NamedTuple of arrays to a compiled callee as every field of every
    array, one argument each: some 500 for a linkage and its work, copied at every
    call. A kernel that calls others therefore makes ``lr = as_ref(lk)`` (a pointer
    to its copy, one argument) and passes that on; each kernel reads the fields
    through ``lk = views(lr)`` (LLVM loads only the fields it uses). ``as_ref`` of a
    ref is the ref itself and ``views`` of a NamedTuple its views, so a kernel takes
    either, from Python or from another kernel. The views are unreferenced (as
    ``core.model.jit.borrowed``'s), so the same rule holds: a ref and its views
    live as long as the function that made the ref; never return or store one.
    In the python mode of ``core.model.jit`` both are the identity.
    """
    if jit.mode() == jit.PYTHON:
        return _identity, _identity
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    from core.model.jit import _unreferenced_view

    def _arrays(ty):
        return isinstance(ty, types.BaseTuple) and all(isinstance(t, types.Array) for t in ty)

    def _unreferenced(context, builder, ty, value):
        # Views whose meminfo is a constant null: LLVM then drops every reference count
        # numba emits for them, and every field a kernel does not read.
        return context.make_tuple(builder, ty, [
            _unreferenced_view(context, builder, t, builder.extract_value(value, i)) for i, t in enumerate(ty)])

    @intrinsic
    def as_ref(typingctx, value):
        if isinstance(value, types.CPointer) and _arrays(value.dtype):
            return value(value), lambda context, builder, sig, args: args[0]
        if not _arrays(value):
            return None

        def codegen(context, builder, sig, args):
            model = context.data_model_manager[value]
            slot = cgutils.alloca_once(builder, model.get_data_type())  # in the entry block
            builder.store(model.as_data(builder, _unreferenced(context, builder, value, args[0])), slot)
            return slot
        return types.CPointer(value)(value), codegen

    @intrinsic
    def views(typingctx, ref):
        if _arrays(ref):
            return ref(ref), lambda context, builder, sig, args: _unreferenced(context, builder, ref, args[0])
        if not (isinstance(ref, types.CPointer) and _arrays(ref.dtype)):
            return None

        def codegen(context, builder, sig, args):
            model = context.data_model_manager[ref.dtype]
            return _unreferenced(context, builder, ref.dtype, model.from_data(builder, builder.load(args[0])))
        return ref.dtype(ref), codegen

    return as_ref, views


as_ref, views = _references()
