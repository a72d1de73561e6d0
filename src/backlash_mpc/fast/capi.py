"""DAQP's C functions called from the compiled code (numba intrinsics on the addresses the
packing finds at run time, so that the compiled code can be cached on disk), and the jit
settings every compiled part shares.

Numba's disk cache keys a function on its own file only: :mod:`.kernel`, which compiles this
module's and :mod:`.bnb`'s functions into its kernels, carries a digest of both files
(``PARTS_DIGEST``), which a test checks, so that a change here changes the kernel's file too.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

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
