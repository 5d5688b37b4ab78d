"""The numba type of a ref (``refs.as_ref``): a pointer to a NamedTuple of arrays whose
fields are read one at a time.

Imported only when the kernels run compiled (``refs``): it imports numba.

A NamedTuple of arrays, passed or copied as a value, is every field of every array
(seven LLVM values per array, 56 arrays for a linkage and its work), and numba
reference-counts each array at every copy. A kernel that reads ``lk.W`` through an
``ArraysRef`` loads that one array from the pointer instead, as a view without a
meminfo: nothing else of the tuple is unpacked and no reference count is emitted
for it. Same loads of the same memory, so the same numbers; what shrinks is the IR
that numba builds and LLVM has to clean up, i.e. the compile time.
"""
from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.datamodel import models
from numba.core.imputils import impl_ret_borrowed
from numba.core.typing.templates import AttributeTemplate
from numba.extending import infer_getattr, lower_getattr_generic, register_model

from core.model.jit import _unreferenced_view, _unreferenced_views


class ArraysRef(types.Type):
    """A pointer to a NamedTuple of arrays (``dtype``), read field by field."""

    def __init__(self, dtype):
        self.dtype = dtype
        super().__init__(name=f"ArraysRef({dtype})")


register_model(ArraysRef)(models.PointerModel)


@infer_getattr
class _ArraysRefAttributes(AttributeTemplate):
    key = ArraysRef

    def generic_resolve(self, ref, attr):
        fields = ref.dtype.fields
        if attr in fields:
            return ref.dtype.types[fields.index(attr)]
        return None


@lower_getattr_generic(ArraysRef)
def _ref_field(context, builder, ref, value, attr):
    """Field ``attr`` of the tuple ``value`` points at: a view of that array, unreferenced."""
    index = ref.dtype.fields.index(attr)
    ty = ref.dtype.types[index]
    model = context.data_model_manager[ty]
    data = _invariant_load(builder, cgutils.gep_inbounds(builder, value, 0, index), model.get_data_type())
    array = model.from_data(builder, data)
    return impl_ret_borrowed(context, builder, ty, _unreferenced_view(context, builder, ty, array))


def _invariant_load(builder, pointer, ty):
    """The value of LLVM type ``ty`` at ``pointer``, loaded scalar by scalar, each load
    marked invariant. The tuple a ref points at is written once, before the ref is
    used, and never again: LLVM may then keep what a kernel reads of it (an array's
    data pointer, shape and strides) in registers across the stores into the arrays'
    data, which it would otherwise have to assume alias it, and hoist it out of loops.
    (One load of the whole struct would lose the mark on its shape and strides when
    LLVM splits it.)"""
    if isinstance(ty, (ir.LiteralStructType, ir.ArrayType)):
        elements = ty.elements if isinstance(ty, ir.LiteralStructType) else [ty.element] * ty.count
        value = ir.Constant(ty, ir.Undefined)
        for k, element in enumerate(elements):
            part = _invariant_load(builder, cgutils.gep_inbounds(builder, pointer, 0, k), element)
            value = builder.insert_value(value, part, k)
        return value
    load = builder.load(pointer)
    load.set_metadata("invariant.load", builder.module.add_metadata([]))
    return load


def store_ref(context, builder, ty, value):
    """An ``ArraysRef`` to a copy of the tuple ``value`` (of type ``ty``), its arrays
    unreferenced, in a slot of the function's entry block."""
    model = context.data_model_manager[ty]
    slot = cgutils.alloca_once(builder, model.get_data_type())
    builder.store(model.as_data(builder, _unreferenced_views(context, builder, ty, value)), slot)
    return slot
