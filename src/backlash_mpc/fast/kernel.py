"""The compiled step itself (imported only when numba is; see :mod:`._compiled`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .abi import (
    I_BINARY,
    I_CLAMP,
    I_CONST0,
    I_EXT0,
    I_F_FLTS,
    I_F_TMP,
    I_F_X,
    I_FLAG,
    I_FVAL,
    I_HAS_S,
    I_HI0,
    I_ITER,
    I_LO0,
    I_M,
    I_MASK,
    I_MOVES,
    I_N,
    I_NB,
    I_NCONST,
    I_NODES,
    I_NVR,
    I_QP,
    I_R0,
    I_RES,
    I_S0,
    I_SOLVE,
    I_TIME,
    I_UPDATE,
    I_WORK,
    I_X0,
    I_Y0,
    N_INTS,
    NOT_FINITE_INPUT,
    NOT_FINITE_POINT,
    UPDATE_FAILED,
)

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


def _kernel(
    theta: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
) -> tuple[int, np.ndarray, np.ndarray, float, float, int, int]:
    """One step; returns DAQP's exit flag (or ours), ``[z; c; u]`` (empty on failure), the
    planned moves (a view of it, shape (M, m)), the objective, DAQP's solve time, its
    iterations and nodes.

    θ holds x̂ and u. ``mats`` = the rows of ``K`` that change, then ``[A B]``, both flat.
    ``F`` = ``[scratch | flts | DAQP's point | the changing rows of v]`` with scratch =
    ``[last command (m) | engaged direction (s_up, s_down per backlash input) | next state
    (n)]`` and flts as laid out in :mod:`._compiled`."""
    m, n, x0, nb = ints[I_M], ints[I_N], ints[I_X0], ints[I_NB]
    nth, nvr = theta.shape[0], ints[I_NVR]
    scratch = F[: ints[I_F_FLTS]]
    flts = F[ints[I_F_FLTS] : ints[I_F_X]]
    xsol = F[ints[I_F_X] : ints[I_F_TMP]]
    tmp = F[ints[I_F_TMP] : ints[I_F_TMP] + nvr]
    K = mats[: nvr * nth].reshape((nvr, nth))
    AB = mats[nvr * nth :].reshape((n, n + m))
    c0, s0 = 0, m  # last command and direction in scratch
    # θ: measurement, setpoint, engaged direction
    y0, r0 = ints[I_Y0], ints[I_R0]
    for i in range(y.shape[0]):
        if not (np.isfinite(y[i]) and np.isfinite(r[i])):
            return NOT_FINITE_INPUT, np.empty(0), np.empty((0, 0)), np.nan, 0.0, 0, 0
        theta[y0 + i] = y[i]
        theta[r0 + i] = r[i]
    if ints[I_HAS_S]:
        t0 = ints[I_S0]
        for b in range(2 * nb):
            theta[t0 + b] = scratch[s0 + b]
    # v = K θ on the rows that change (the others hold their constants)
    np.dot(K, theta, tmp)
    rows = N_INTS + 3 * nb
    for i in range(nvr):
        v[ints[rows + i]] = tmp[i]
    if ints[I_CLAMP]:  # the first move's box ∩ [−Δu_max, Δu_max]
        lo0, hi0 = ints[I_LO0], ints[I_HI0]
        for j in range(m):
            mm = flts[1 + j]
            if v[lo0 + j] < -mm:
                v[lo0 + j] = -mm
            if v[hi0 + j] > mm:
                v[hi0 + j] = mm
    # DAQP
    # a refused update (e.g. crossed bounds) leaves old data: hold. -6 (no initial working set
    # from the new equalities) comes after the data is in: the solve then decides (infeasible)
    uf: int = c_update(ints[I_UPDATE], np.int32(ints[I_MASK]), ints[I_WORK], ints[I_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return UPDATE_FAILED, np.empty(0), np.empty((0, 0)), np.nan, 0.0, 0, 0
    c_solve(ints[I_SOLVE], ints[I_RES], ints[I_WORK])
    res_f = res_i.view(np.float64)
    flag = res_i[ints[I_FLAG]]
    solve_time = res_f[ints[I_TIME]]
    iterations = res_i[ints[I_ITER]]
    nodes = res_i[ints[I_NODES]] if ints[I_BINARY] else 0
    if not (flag == 1 or flag == 2 or flag == 4 or flag == 5):
        return flag, np.empty(0), np.empty((0, 0)), np.nan, solve_time, iterations, nodes
    nz = xsol.shape[0]
    out = np.empty(nz + 2 * m)  # [z; command; u]
    zz = 0.0
    for i in range(nz):
        out[i] = xsol[i]
        zz += out[i] * out[i]
    if not np.isfinite(zz):
        return NOT_FINITE_POINT, np.empty(0), np.empty((0, 0)), np.nan, solve_time, iterations, nodes
    cz, uz = nz, nz + m  # command and intended position in out
    u0 = x0 + n  # u in θ
    for j in range(m):
        out[uz + j] = theta[u0 + j] + out[j]
        out[cz + j] = out[uz + j]
    bl = N_INTS
    fd = 1 + 5 * m
    for b in range(nb):  # (no failure past here: the direction is updated in place)
        j, up, down = ints[bl + b], ints[bl + nb + b], ints[bl + 2 * nb + b]
        if out[up] > 0.5:
            out[cz + j] = out[uz + j] + flts[fd + b]
            scratch[s0 + b], scratch[s0 + nb + b] = 1.0, 0.0
        elif out[down] > 0.5:
            out[cz + j] = out[uz + j] - flts[fd + b]
            scratch[s0 + b], scratch[s0 + nb + b] = 0.0, 1.0
        else:  # zero move: hold exactly
            out[uz + j] = theta[u0 + j]
            out[j] = 0.0
            out[cz + j] = scratch[c0 + j]
    reg = 0.0
    for i in range(ints[I_EXT0], nz):
        reg += out[i] * out[i] - out[i]
    k0 = ints[I_CONST0]
    cres = v[k0 : k0 + ints[I_NCONST]]
    objective = res_f[ints[I_FVAL]] + np.dot(cres, cres) - flts[0] * reg
    for i in range(2 * m):
        k = cz + i
        if out[k] < flts[1 + m + i]:
            out[k] = flts[1 + m + i]
        if out[k] > flts[1 + 3 * m + i]:
            out[k] = flts[1 + 3 * m + i]
    for j in range(m):
        scratch[c0 + j] = out[cz + j]
        theta[u0 + j] = out[uz + j]
    # state update on [x̂; u_new] (θ holds x̂ then u)
    xn = scratch[s0 + 2 * nb : s0 + 2 * nb + n]
    np.dot(AB, theta[x0 : x0 + n + m], xn)
    for i in range(n):
        theta[x0 + i] = xn[i]
    moves = out[: ints[I_MOVES]].reshape((ints[I_MOVES] // m, m))
    return flag, out, moves, objective, solve_time, iterations, nodes


kernel = njit(cache=True, nogil=True)(_kernel)
