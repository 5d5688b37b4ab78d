"""The kinematics and statics kernels as Python calls them: one compiled signature each.

A kernel compiles once per argument types. The kernels pass a ``Linkage`` and a
``Work`` to each other as refs (``refs.as_ref``), while Python passes the
NamedTuples themselves, so a kernel called from both compiles twice: once for
refs, once for the NamedTuples by value, its callees' by-value copies with it.
Each function here is a thin kernel that makes the refs and calls the kernel of
the same name on them, so that the kernel is compiled for refs only, the
version the KSM, the QSM and the derived columns run. Same arithmetic, same
numbers. Python code (config loading, the API, drawings) calls these.
"""
from __future__ import annotations

from core.model.jit import njit

from . import kinematics, statics
from .refs import as_ref, flag


@njit(cache=True)
def pose(lk, wk):
    """``kinematics.pose``."""
    kinematics.pose(as_ref(lk), as_ref(wk))


@njit(cache=True)
def closure_residual(lk, wk):
    """``kinematics.closure_residual``: |Phi|_inf [m]."""
    return kinematics.closure_residual(as_ref(lk), as_ref(wk))


@njit(cache=True)
def closure_jacobian(lk, wk):
    """``kinematics.closure_jacobian``."""
    kinematics.closure_jacobian(as_ref(lk), as_ref(wk))


@njit(cache=True)
def configure(lk, wk, psi, mode_sign, second=True):
    """``kinematics.configure``: False outside the workspace of ``mode_sign``."""
    return kinematics.configure(as_ref(lk), as_ref(wk), psi, mode_sign, flag(second))


@njit(cache=True)
def statics_into(lk, wk, command, want_K):
    """``statics.statics_into``: V [J]."""
    return statics.statics_into(as_ref(lk), as_ref(wk), command, flag(want_K))


@njit(cache=True)
def transmission_into(lk, wk, out):
    """``statics.transmission_into``: T into ``out``."""
    statics.transmission_into(as_ref(lk), as_ref(wk), out)
