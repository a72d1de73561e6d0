"""DAQP's C functions called from the compiled code (numba intrinsics on the addresses the
packing finds at run time, so that the compiled code can be cached on disk), and the jit
settings every compiled part shares.

Numba's disk cache keys a function on its own file only: :mod:`.kernel`, which compiles this
module's and :mod:`.bnb`'s functions (and :mod:`.abi`'s constants) into its kernels, carries a
digest of the three files (``PARTS_DIGEST``), which a test checks, so that a change here
changes the kernel's file too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import carray, njit, types
from numba.extending import intrinsic

from .abi import I_BINARY, I_FLAG, I_FVAL, I_ITER, I_NODES, I_TIME

i8p = ir.IntType(8).as_pointer()


@intrinsic
def c_update(typingctx: Any, addr: Any, mask: Any, work: Any, qp: Any) -> Any:
    """``int daqp_update_ldp(int mask, DAQPWorkspace*, DAQPProblem*)`` at ``addr``."""
    sig = types.int32(types.int64, types.int32, types.int64, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), i8p, i8p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, [args[1], builder.inttoptr(args[2], i8p), builder.inttoptr(args[3], i8p)])

    return sig, codegen


@intrinsic
def c_solve(typingctx: Any, addr: Any, res: Any, work: Any) -> Any:
    """``void daqp_solve(DAQPResult*, DAQPWorkspace*)`` at ``addr``."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], i8p), builder.inttoptr(args[2], i8p)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def c_cleanup(typingctx: Any, addr: Any, n_clean: Any, work: Any) -> Any:
    """``void daqp_node_cleanup_workspace(int n_clean, DAQPWorkspace*)`` at ``addr``."""
    sig = types.void(types.int64, types.int32, types.int64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [ir.IntType(32), i8p])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [args[1], builder.inttoptr(args[2], i8p)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def c_remove(typingctx: Any, addr: Any, work: Any, index: Any) -> Any:
    """``void daqp_remove_constraint(DAQPWorkspace*, int)`` at ``addr``."""
    sig = types.void(types.int64, types.int64, types.int32)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [i8p, ir.IntType(32)])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], i8p), args[2]])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def c_add(typingctx: Any, addr: Any, work: Any, index: Any, lam: Any) -> Any:
    """``void daqp_add_constraint(DAQPWorkspace*, int, double)`` at ``addr``."""
    sig = types.void(types.int64, types.int64, types.int32, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.VoidType(), [i8p, ir.IntType(32), ir.DoubleType()])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], i8p), args[2], args[3]])
        return context.get_dummy_value()

    return sig, codegen


_jit = njit(cache=True, nogil=True)


@njit(cache=True, nogil=True, inline="always")  # (compiled into its caller)
def _result(res_i: np.ndarray, ints: np.ndarray) -> tuple[int, float, int, int, float]:
    """DAQP's exit flag, solve time, iterations, nodes (an MIQP's) and objective, from its
    result struct (``res_i``, its int32 words)."""
    res_f = res_i.view(np.float64)
    nodes = res_i[ints[I_NODES]] if ints[I_BINARY] else 0
    return res_i[ints[I_FLAG]], res_f[ints[I_TIME]], res_i[ints[I_ITER]], nodes, res_f[ints[I_FVAL]]


# --- the kernels' arrays from one table of addresses (the entries of :mod:`.kernel`) -----------
#
# Numba's dispatcher types and unboxes every argument of a call from Python, about 0.12 µs an
# array: the kernels' 19 arrays cost more than DAQP's own solve at the paper's size. An entry
# takes the step's y, r and out and one int64 table of the other arrays' addresses and shapes
# (``fast.layout.address_table``: three entries an array, address, rows, columns), makes
# the arrays again over the same memory (no copy) and calls the kernel: the same compiled
# kernel on the same data, four arguments to unbox. The table's owner keeps the arrays alive.


@intrinsic
def _pointer_of(typingctx: Any, addr: Any, dtype: Any) -> Any:
    """The address ``addr`` (int64) as a pointer to ``dtype`` (a numpy scalar type)."""
    sig = types.CPointer(dtype.instance_type)(addr, dtype)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


_pointer: Any = _pointer_of  # (called as _pointer(addr, dtype) in compiled code)


@_jit
def unpack(t: np.ndarray, a: int) -> tuple[Any, ...]:
    """θ, v, mats, F, ints and the result's integers from table entries ``a, a + 1, …``."""
    i = 3 * a
    return (
        carray(_pointer(t[i], np.float64), t[i + 1]),
        carray(_pointer(t[i + 3], np.float64), t[i + 4]),
        carray(_pointer(t[i + 6], np.float64), t[i + 7]),
        carray(_pointer(t[i + 9], np.float64), t[i + 10]),
        carray(_pointer(t[i + 12], np.int64), t[i + 13]),
        carray(_pointer(t[i + 15], np.int32), t[i + 16]),
    )


@_jit
def unpack_search(t: np.ndarray, a: int) -> tuple[Any, ...]:
    """The search's arrays (``SearchSpace.args``, their types as ``.layout.no_search``'s)
    from table entries ``a, a + 1, …``."""
    i = 3 * a
    return (
        carray(_pointer(t[i], np.float64), t[i + 1]),
        carray(_pointer(t[i + 3], np.int64), t[i + 4]),
        carray(_pointer(t[i + 6], np.int8), (t[i + 7], t[i + 8])),
        carray(_pointer(t[i + 9], np.int32), t[i + 10]),
        carray(_pointer(t[i + 12], np.int32), t[i + 13]),
        carray(_pointer(t[i + 15], np.int32), t[i + 16]),
        carray(_pointer(t[i + 18], np.int32), t[i + 19]),
        carray(_pointer(t[i + 21], np.int32), (t[i + 22], t[i + 23])),
        carray(_pointer(t[i + 24], np.float64), t[i + 25]),
        carray(_pointer(t[i + 27], np.float64), t[i + 28]),
        carray(_pointer(t[i + 30], np.float64), t[i + 31]),
    )


#: the table's entries: the base arrays (6), the search's (11), a paired step's base arrays (6)
SEARCH_AT, PAIRED_AT = 6, 17
