"""The compiled steps themselves (imported only when numba is; see :mod:`.loader`).

The kernels share their parts (loading θ, the product, DAQP, the point, the clip and the state
update): :func:`kernel` for the standard and the MIQP MPC, :func:`hybrid_kernel` for the
hybrid MPC's mixed-integer problem, :func:`hybrid_convex_kernel` for its convex case and
:func:`stiction_kernel` for the stiction hybrid MPC's problem. All
live in this one file, so that numba's disk cache, keyed on the file, never keeps a kernel
compiled against an older version of a part.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import carray, njit

from .abi import (
    HYB_NBIN,
    HYB_TRACK,
    HYB_VALVES,
    I_AB,
    I_CLAMP,
    I_CONST0,
    I_EXT0,
    I_F_FLTS,
    I_F_TMP,
    I_F_X,
    I_HAS_S,
    I_HI0,
    I_LO0,
    I_M,
    I_MASK,
    I_MOVES,
    I_N,
    I_NB,
    I_NCONST,
    I_NVR,
    I_QP,
    I_R0,
    I_RES,
    I_ROWS,
    I_S0,
    I_SEARCH,
    I_SOLVE,
    I_UPDATE,
    I_WORK,
    I_X0,
    I_Y0,
    N_INTS,
    NOT_FINITE_INPUT,
    NOT_FINITE_POINT,
    STI_NBIN,
    STI_PRELOAD,
    STI_TRACK,
    STI_VALVES,
    UPDATE_FAILED,
)
from .bnb import search
from .capi import PAIRED_AT, SEARCH_AT, _jit, _pointer, _result, c_solve, c_update, unpack, unpack_search

#: sha256 of :mod:`.capi`, :mod:`.bnb` and :mod:`.abi` (in that order): numba's disk cache keys
#: these kernels on this file alone, so a change there must change this line (a test checks it)
PARTS_DIGEST = "420e72737e92ec354cb627d0d25fbc9dca8804aa2a979b22f3b7304393f6d7d5"

_inline = njit(cache=True, nogil=True, inline="always")  # (a small part: compiled into its caller)
HOLD_TOLERANCE = 1e-9  # (the hybrid's: a first move at most this large is a hold)


@_inline
def _views(
    theta: np.ndarray, mats: np.ndarray, F: np.ndarray, ints: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The views the kernels work on: of ``F`` the scratch, the floats, DAQP's point and the
    product's rows; of ``mats`` the changing rows of ``K`` and ``[A B]`` (or the nonzeros
    that the state update sums, where their number is not −1)."""
    m, n, nth, nvr = ints[I_M], ints[I_N], theta.shape[0], ints[I_NVR]
    nnz = ints[ints[I_AB]]
    scratch = F[: ints[I_F_FLTS]]
    flts = F[ints[I_F_FLTS] : ints[I_F_X]]
    xsol = F[ints[I_F_X] : ints[I_F_TMP]]
    tmp = F[ints[I_F_TMP] : ints[I_F_TMP] + nvr]
    # (carrays over mats' memory: a reshape calls numba's helper each step, about 600
    # instructions for the two; mats is contiguous)
    at = mats.ctypes.data
    K = carray(_pointer(at, np.float64), (nvr, nth))
    AB = carray(_pointer(at + 8 * nvr * nth, np.float64), (n, n + m) if nnz < 0 else (1, nnz))
    return scratch, flts, xsol, tmp, K, AB


@_inline
def _load(theta: np.ndarray, y: np.ndarray, r: np.ndarray, ints: np.ndarray) -> bool:
    """Measurement and setpoint into θ; False (nothing else done) when one is not finite."""
    y0, r0 = ints[I_Y0], ints[I_R0]
    for i in range(y.shape[0]):
        if not (np.isfinite(y[i]) and np.isfinite(r[i])):
            return False
        theta[y0 + i] = y[i]
        theta[r0 + i] = r[i]
    return True


@_inline
def _product_and_solve(
    theta: np.ndarray, v: np.ndarray, K: np.ndarray, tmp: np.ndarray, flts: np.ndarray, ints: np.ndarray
) -> int:
    """``v = K θ`` on the rows that change (the others hold their constants), the first move's
    box ∩ [−Δu_max, Δu_max], DAQP's update and solve; ``UPDATE_FAILED`` or 0."""
    _product(theta, v, K, tmp, flts, ints)
    # a refused update (e.g. crossed bounds) leaves old data: hold. -6 (no initial working set
    # from the new equalities) comes after the data is in: the solve then decides (infeasible)
    uf: int = c_update(ints[I_UPDATE], np.int32(ints[I_MASK]), ints[I_WORK], ints[I_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return UPDATE_FAILED
    c_solve(ints[I_SOLVE], ints[I_RES], ints[I_WORK])
    return 0


@_inline
def _product(
    theta: np.ndarray, v: np.ndarray, K: np.ndarray, tmp: np.ndarray, flts: np.ndarray, ints: np.ndarray
) -> None:
    """``v = K θ`` on the rows that change and the first move's box ∩ [−Δu_max, Δu_max]."""
    np.dot(K, theta, tmp)
    rows = ints[ints[I_ROWS] : ints[I_ROWS] + tmp.shape[0]]
    for i in range(tmp.shape[0]):  # (an unsigned index: numba checks none for a negative one)
        v[np.uint64(rows[i])] = tmp[i]
    if ints[I_CLAMP]:
        lo0, hi0 = ints[I_LO0], ints[I_HI0]
        for j in range(ints[I_M]):
            mm = flts[1 + j]
            if v[lo0 + j] < -mm:
                v[lo0 + j] = -mm
            if v[hi0 + j] > mm:
                v[hi0 + j] = mm


@_inline
def _usable(flag: int) -> bool:
    return flag == 1 or flag == 2 or flag == 4 or flag == 5


@_inline
def _point(xsol: np.ndarray, out: np.ndarray) -> bool:
    """DAQP's point into the start of ``out``; False when it is not finite."""
    zz = 0.0
    for i in range(xsol.shape[0]):
        out[i] = xsol[i]
        zz += out[i] * out[i]
    return bool(np.isfinite(zz))


@_inline
def _solve(
    theta: np.ndarray,
    v: np.ndarray,
    K: np.ndarray,
    tmp: np.ndarray,
    flts: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    xsol: np.ndarray,
    out: np.ndarray,
    sx: Any,
) -> tuple[bool, int, float, int, int, float]:
    """Product, DAQP (or our search, with its arrays ``sx``, where ``ints`` says so) and the
    point into ``out``: whether there is a solution to apply, the flag to return (DAQP's, or
    ours when DAQP refused the update or its point is not finite), DAQP's solve time,
    iterations, nodes and objective."""
    if ints[I_SEARCH]:
        _product(theta, v, K, tmp, flts, ints)
        lo0, hi0 = ints[I_LO0], ints[I_HI0]
        lo, up = v[lo0:hi0], v[hi0 : 2 * hi0 - lo0]
        flag, fval, nodes, iterations, solve_time = search(lo, up, xsol, *sx)
        if flag == UPDATE_FAILED:
            return False, UPDATE_FAILED, solve_time, iterations, nodes, np.nan
    else:
        if _product_and_solve(theta, v, K, tmp, flts, ints) == UPDATE_FAILED:
            return False, UPDATE_FAILED, 0.0, 0, 0, np.nan
        flag, solve_time, iterations, nodes, fval = _result(res_i, ints)
    if not _usable(flag):
        return False, flag, solve_time, iterations, nodes, fval
    if not _point(xsol, out):
        return False, NOT_FINITE_POINT, solve_time, iterations, nodes, fval
    return True, flag, solve_time, iterations, nodes, fval


@_inline
def _constant(v: np.ndarray, ints: np.ndarray) -> float:
    """The cost's constant: the squared norm of ``Lc θ``, the last rows of the product."""
    k0 = ints[I_CONST0]
    cres = v[k0 : k0 + ints[I_NCONST]]
    return float(np.dot(cres, cres))


@_inline
def _nonzeros_product(at: Arr, col: Arr, val: Arr, x: Arr, out: Arr) -> None:
    """``out = M x`` over the nonzeros of ``M`` (rows ``at``, columns ``col``, values ``val``, row
    by row), each row's summed from 0 in the order of its columns."""
    out[:] = 0.0
    for k in range(at.shape[0]):  # (unsigned indices: numba checks none for a negative one)
        out[np.uint64(at[k])] += val[k] * x[np.uint64(col[k])]


@_inline
def _finish(
    out: np.ndarray,
    theta: np.ndarray,
    scratch: np.ndarray,
    flts: np.ndarray,
    AB: np.ndarray,
    ints: np.ndarray,
) -> None:
    """Clip ``[command; u]`` (after z in ``out``) to their limits, keep them as the last
    command (in scratch) and u (in θ), then the state update ``x̂⁺ = [A B] [x̂; u]`` in θ:
    by BLAS, or (the usual case, ``control.mpc.update_slots``) on the nonzeros alone, each
    row's summed from 0 in the order of its columns, the numpy path's sums (``MPC._advance``)
    bit for bit, at a fifth of BLAS's instructions."""
    m, n, x0, nb = ints[I_M], ints[I_N], ints[I_X0], ints[I_NB]
    nz = ints[I_F_TMP] - ints[I_F_X]
    cz, uz, u0 = nz, nz + m, x0 + n
    for i in range(2 * m):
        k = cz + i
        if out[k] < flts[1 + m + i]:
            out[k] = flts[1 + m + i]
        if out[k] > flts[1 + 3 * m + i]:
            out[k] = flts[1 + 3 * m + i]
    for j in range(m):
        scratch[j] = out[cz + j]
        theta[u0 + j] = out[uz + j]
    xn = scratch[m + 2 * nb : m + 2 * nb + n]
    xu = theta[x0 : x0 + n + m]
    ab, nnz = ints[I_AB], ints[ints[I_AB]]
    if nnz < 0:
        np.dot(AB, xu, xn)
    else:  # (the nonzeros alone: see the docstring)
        _nonzeros_product(ints[ab + 1 : ab + 1 + nnz], ints[ab + 1 + nnz : ab + 1 + 2 * nnz], AB[0], xu, xn)
    for i in range(n):
        theta[x0 + i] = xn[i]


def _kernel(
    y: np.ndarray,
    r: np.ndarray,
    out: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    sx: Any,
) -> tuple[int, float, float, int, int]:
    """One step of the standard or the MIQP MPC into ``out`` = ``[z; c; u]`` (a fresh buffer
    of the caller's: the command and u are handed out as views of it); returns DAQP's exit
    flag (or ours), the objective, DAQP's solve time, its iterations and nodes. Nothing of
    ``out`` is to be used after a flag that is not a solution.

    θ holds x̂ and u. ``mats`` = the rows of ``K`` that change, then ``[A B]`` (or its rows'
    nonzeros: the integers' state update block, :mod:`.abi`), both flat.
    ``F`` = ``[scratch | flts | DAQP's point | the changing rows of v]`` with scratch =
    ``[last command (m) | engaged direction (s_up, s_down per backlash input) | next state
    (n)]`` and flts as laid out in :mod:`.abi`."""
    m, n, x0, nb = ints[I_M], ints[I_N], ints[I_X0], ints[I_NB]
    scratch, flts, xsol, tmp, K, AB = _views(theta, mats, F, ints)
    c0, s0 = 0, m  # last command and direction in scratch
    if not _load(theta, y, r, ints):
        return NOT_FINITE_INPUT, np.nan, 0.0, 0, 0
    if ints[I_HAS_S]:  # the engaged direction into θ
        t0 = ints[I_S0]
        for b in range(2 * nb):
            theta[t0 + b] = scratch[s0 + b]
    ok, flag, solve_time, iterations, nodes, fval = _solve(theta, v, K, tmp, flts, ints, res_i, xsol, out, sx)
    if not ok:
        return flag, np.nan, solve_time, iterations, nodes
    nz = xsol.shape[0]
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
    objective = fval + _constant(v, ints) - flts[0] * reg
    _finish(out, theta, scratch, flts, AB, ints)
    return flag, objective, solve_time, iterations, nodes


@_jit
def _hybrid_extras(theta: np.ndarray, scratch: np.ndarray, flts: np.ndarray, ints: np.ndarray) -> None:
    """θ's extras (c(k−1), γ↑, γ↓, in contact; nb each) by the play operator with d̂ on the last
    command sent, when the kernel tracks the valve state (else they arrive filled)."""
    m, nb, hb = ints[I_M], ints[I_NB], N_INTS
    if not ints[hb + HYB_TRACK]:
        return
    e0, u0, fb = ints[I_S0], ints[I_X0] + ints[I_N], 1 + 5 * m
    for b in range(nb):
        j, d = ints[hb + HYB_VALVES + b], flts[fb + 1 + b]
        vj = theta[u0 + j]
        cm = min(max(scratch[j], vj - d), vj + d)
        theta[e0 + b] = cm
        theta[e0 + nb + b] = d
        theta[e0 + 2 * nb + b] = d
        tol = 1e-9 * max(1.0, 2 * d)
        contact = cm - vj >= d - tol or cm - vj <= tol - d
        theta[e0 + 3 * nb + b] = 1.0 if contact else 0.0


@_jit
def _hybrid_command(
    out: np.ndarray, theta: np.ndarray, scratch: np.ndarray, flts: np.ndarray, ints: np.ndarray, convex: bool
) -> None:
    """The first move's command and position into ``out`` = ``[z (nv); c; u; θ's extras; convex]``:
    an engaged move (the mixed-integer plan's binary and the move's sign; the convex case's
    sign alone) of more than 1e-9 sends ``v ± γ`` clipped to the command limits, the position
    then the play operator's on it; anything else holds ``c(k−1)``."""
    m, nb, hb = ints[I_M], ints[I_NB], N_INTS
    nz = ints[I_F_TMP] - ints[I_F_X]
    cz, uz = nz, nz + m
    e0, u0, fb = ints[I_S0], ints[I_X0] + ints[I_N], 1 + 5 * m
    jv, upv, dnv = hb + HYB_VALVES, hb + HYB_VALVES + nb, hb + HYB_VALVES + 2 * nb
    for i in range(4 * nb):
        out[uz + m + i] = theta[e0 + i]
    out[uz + m + 4 * nb] = 1.0 if convex else 0.0
    for j in range(m):
        out[uz + j] = theta[u0 + j] + out[j]
        out[cz + j] = out[uz + j]
    for b in range(nb):
        j = ints[jv + b]
        dv = out[j]
        up = (convex or out[ints[upv + b]] > 0.5) and dv > HOLD_TOLERANCE
        down = (convex or out[ints[dnv + b]] > 0.5) and dv < -HOLD_TOLERANCE
        v_prev, gp, gm = theta[u0 + j], theta[e0 + nb + b], theta[e0 + 2 * nb + b]
        if up or down:
            c = v_prev + dv + gp if up else v_prev + dv - gm
            c = min(max(c, flts[fb + 1 + nb + b]), flts[fb + 1 + 2 * nb + b])
            out[cz + j] = c
            vv = min(max(v_prev, c - gp), c + gm)  # the play operator on what is sent
            out[uz + j] = vv
            out[j] = vv - v_prev
        else:  # a hold is a hold
            out[j] = 0.0
            out[uz + j] = v_prev
            out[cz + j] = scratch[j]


@_jit
def _binaries_and_gaps(
    out: np.ndarray,
    theta: np.ndarray,
    ints: np.ndarray,
    nbin: int,
    bins: int,
    jv: int,
    cv: int,
    M: int,
    m: int,
    nb: int,
    e0: int,
) -> tuple[float, float]:
    """The regularisation the hybrid kernels leave out of the objective: ``Σ (x² − x)`` over
    the binaries (their indices from ``ints[bins]``) and ``Σ (Δc − Δv)²`` over each valve's
    commands (``ints[cv]``, M per valve, ``c_{−1}`` at ``θ[e0 + b]``)."""
    reg = 0.0
    for k in range(nbin):
        zk = out[ints[bins + k]]
        reg += zk * zk - zk
    gap = 0.0
    for b in range(nb):
        j = ints[jv + b]
        prev = theta[e0 + b]
        for i in range(M):
            c = out[ints[cv + b * M + i]]
            res = c - prev - out[i * m + j]
            gap += res * res
            prev = c
    return reg, gap


def _hybrid_kernel(
    y: np.ndarray,
    r: np.ndarray,
    out: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    sx: Any,
) -> tuple[int, float, float, int, int]:
    """One step of the hybrid MPC's mixed-integer problem (``control/hybrid.py``), the
    arguments and the answer as :func:`kernel`'s, with ``out`` =
    ``[z; c; u; θ's extras; 0 (not the convex case)]`` (:func:`_hybrid_command`). The objective
    leaves out the binaries' ``ε (x² − x)`` and the gaps' ``ε (Δc − Δv)²``."""
    m, nb = ints[I_M], ints[I_NB]
    scratch, flts, xsol, tmp, K, AB = _views(theta, mats, F, ints)
    hb = N_INTS  # the hybrid block
    jv = hb + HYB_VALVES
    cv = hb + HYB_VALVES + 3 * nb  # the commands' indices, M per valve
    M = ints[I_MOVES] // m
    bins = cv + M * nb
    fb = 1 + 5 * m  # ε of the gap, then d̂, c_min, c_max (nb each)
    e0 = ints[I_S0]  # θ's extras
    if not _load(theta, y, r, ints):
        return NOT_FINITE_INPUT, np.nan, 0.0, 0, 0
    _hybrid_extras(theta, scratch, flts, ints)
    ok, flag, solve_time, iterations, nodes, fval = _solve(theta, v, K, tmp, flts, ints, res_i, xsol, out, sx)
    if not ok:
        return flag, np.nan, solve_time, iterations, nodes
    _hybrid_command(out, theta, scratch, flts, ints, False)
    reg, gap = _binaries_and_gaps(out, theta, ints, ints[hb + HYB_NBIN], bins, jv, cv, M, m, nb, e0)
    objective = fval + _constant(v, ints) - (flts[0] * reg + flts[fb] * gap)
    _finish(out, theta, scratch, flts, AB, ints)
    return flag, objective, solve_time, iterations, nodes


def _hybrid_convex_kernel(
    y: np.ndarray,
    r: np.ndarray,
    out: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    sx: Any,
    q_theta: np.ndarray,
    q_v: np.ndarray,
    q_mats: np.ndarray,
    q_F: np.ndarray,
    q_ints: np.ndarray,
    q_res_i: np.ndarray,
) -> tuple[int, float, float, int, int]:
    """One step of the hybrid MPC in its convex case: the hybrid's arguments (as
    :func:`_hybrid_kernel`'s), then those of the convex case's QP (a standard MPC's, ``q_*``),
    which solves the step from the hybrid's θ (the two share its first entries: x̂, u, y, r).
    The point is the QP's (zeros after it in ``z``), the command the inverse's on each move's
    sign (:func:`_hybrid_command`), the objective the QP's; the state update the hybrid's."""
    scratch, flts, _, _, _, AB = _views(theta, mats, F, ints)
    _, q_flts, q_xsol, q_tmp, q_K, _ = _views(q_theta, q_mats, q_F, q_ints)
    if not _load(theta, y, r, ints):
        return NOT_FINITE_INPUT, np.nan, 0.0, 0, 0
    _hybrid_extras(theta, scratch, flts, ints)
    for i in range(ints[I_R0] + y.shape[0]):  # x̂, u, y, r
        q_theta[i] = theta[i]
    got = _solve(q_theta, q_v, q_K, q_tmp, q_flts, q_ints, q_res_i, q_xsol, out, sx)  # (no *args: inlined)
    ok, flag, solve_time, iterations, nodes, fval = got
    if not ok:
        return flag, np.nan, solve_time, iterations, nodes
    for i in range(q_xsol.shape[0], ints[I_F_TMP] - ints[I_F_X]):
        out[i] = 0.0
    _hybrid_command(out, theta, scratch, flts, ints, True)
    objective = fval + _constant(q_v, q_ints)
    _finish(out, theta, scratch, flts, AB, ints)
    return flag, objective, solve_time, iterations, nodes


def _stiction_kernel(
    y: np.ndarray,
    r: np.ndarray,
    out: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    sx: Any,
) -> tuple[int, float, float, int, int]:
    """One step of the stiction hybrid MPC (``control/valve_models/stiction.py``), the
    arguments and the answer as :func:`kernel`'s, with ``out`` = ``[z; c; u; θ's block (nb); 0]``.
    θ's block is the last command within ``f̂_s`` of ``v(k−1)`` (tracked here, or filled by the
    caller with a measured position); the first move's command is ``v + Δv ± f̂_d`` on a planned
    slip, on a stuck move the last command (or the planned one within ``v ± (f̂_s − μ)`` where
    the command pre-loads), clipped to the command limits, and the position the stiction rule
    applied to it. The objective leaves out ``ε (x² − x)`` and ``ε (Δc − Δv)²``."""
    m, n, nb = ints[I_M], ints[I_N], ints[I_NB]
    scratch, flts, xsol, tmp, K, AB = _views(theta, mats, F, ints)
    hb = N_INTS
    jv = hb + STI_VALVES
    upv, dnv, cv = jv + nb, jv + 2 * nb, jv + 3 * nb
    M = ints[I_MOVES] // m
    bins = cv + M * nb
    fb = 1 + 5 * m  # ε of the gap, then f̂_s, c_min, c_max, f̂_d, μ (nb each)
    e0, u0 = ints[I_S0], ints[I_X0] + n
    if not _load(theta, y, r, ints):
        return NOT_FINITE_INPUT, np.nan, 0.0, 0, 0
    if ints[hb + STI_TRACK]:
        for b in range(nb):
            j, fs = ints[jv + b], flts[fb + 1 + b]
            vj = theta[u0 + j]
            theta[e0 + b] = min(max(scratch[j], vj - fs), vj + fs)
    ok, flag, solve_time, iterations, nodes, fval = _solve(theta, v, K, tmp, flts, ints, res_i, xsol, out, sx)
    if not ok:
        return flag, np.nan, solve_time, iterations, nodes
    nz = xsol.shape[0]
    cz, uz = nz, nz + m
    for b in range(nb):
        out[uz + m + b] = theta[e0 + b]
    out[uz + m + nb] = 0.0
    for j in range(m):
        out[uz + j] = theta[u0 + j] + out[j]
        out[cz + j] = out[uz + j]
    for b in range(nb):
        j = ints[jv + b]
        dv = out[j]
        up = out[ints[upv + b]] > 0.5 and dv > HOLD_TOLERANCE
        down = out[ints[dnv + b]] > 0.5 and dv < -HOLD_TOLERANCE
        v_prev = theta[u0 + j]
        fs, fd = flts[fb + 1 + b], flts[fb + 1 + 3 * nb + b]
        if up:
            c = v_prev + dv + fd
        elif down:
            c = v_prev + dv - fd
        elif ints[hb + STI_PRELOAD]:
            room = fs - flts[fb + 1 + 4 * nb + b]
            c = min(max(out[ints[cv + b * M]], v_prev - room), v_prev + room)
        else:
            c = scratch[j]
        c = min(max(c, flts[fb + 1 + nb + b]), flts[fb + 1 + 2 * nb + b])
        out[cz + j] = c
        gap = c - v_prev
        if abs(gap) <= fs:
            vv = v_prev
        elif gap > 0:
            vv = c - fd
        else:
            vv = c + fd
        out[uz + j] = vv
        out[j] = vv - v_prev
    reg, gsum = _binaries_and_gaps(out, theta, ints, ints[hb + STI_NBIN], bins, jv, cv, M, m, nb, e0)
    objective = fval + _constant(v, ints) - (flts[0] * reg + flts[fb] * gsum)
    _finish(out, theta, scratch, flts, AB, ints)
    return flag, objective, solve_time, iterations, nodes


@_inline
def _plant_product(M: np.ndarray, dense: bool, nonzeros: Any, z: np.ndarray, out: np.ndarray) -> None:
    """``out = M z[:q]`` as ``sim.simulation.PlantRows.product`` takes it: by BLAS where
    ``dense``, else over the nonzeros (rows, columns, values), each row's summed from 0 in
    the order of its columns."""
    if dense:
        np.dot(M, z[: M.shape[1]], out)
    else:
        _nonzeros_product(nonzeros[0], nonzeros[1], nonzeros[2], z, out)


def _closed_loop(
    k0: int,
    outs: np.ndarray,
    theta: np.ndarray,
    v: np.ndarray,
    mats: np.ndarray,
    F: np.ndarray,
    ints: np.ndarray,
    res_i: np.ndarray,
    sx: Any,
    plant: tuple[np.ndarray, np.ndarray, np.ndarray, bool, Any],
    schedules: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    valve: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    sticky: bool,
    x: np.ndarray,
    record: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    stats: np.ndarray,
    nodes: np.ndarray,
) -> tuple[int, int, float, float, int, int]:
    """Samples ``k0, k0 + 1, …`` of the closed loop of :func:`kernel`'s controller on a plant
    and its valves, as ``sim.simulation.simulate`` runs them (the reference), until the end
    or a step whose flag is not 1 (optimal). Sample ``k``: ``y = C x + C_d w[k]``, the
    measurement ``y + noise[k]``, the step into ``outs[k]``, the valves (clip to the command
    limits, the play operator, or the stiction rule where ``sticky``, clip to the stroke), then
    ``x ← A x + B (v + d_in[k]) + B_d w[k]``.

    ``plant`` = (``[A B B_d]``, C, C_d (no column where all zeros), dense, and the nonzeros
    of ``[A B B_d]``: its ``PlantRows`` of ``sim.simulation``, whose sums these are);
    ``schedules`` = (w, d_in, r, noise), one row per sample; ``valve`` = (command and
    position, in place; c_min, c_max, v_min, v_max; the backlash, or ``f_s`` and ``f_d`` as
    rows 0 and 1 where sticky), the first two rows of one array ``valve[0]``; ``record`` =
    (y, y measured, u, c, v) and ``stats`` = (objective, solve time) per sample. Returns the
    sample it stopped at (the run's length at the end), then the stopping step's flag,
    objective, solve time, iterations and nodes (nothing recorded of it but y; the caller
    finishes that sample)."""
    (M, C, Cd, dense, nonzeros), (w, din, r, noise), (Y, YM, U, Cc, V) = plant, schedules, record
    cv, cmin, cmax, vmin, vmax, band, band_d = valve
    N, m, nw, n, p = r.shape[0], din.shape[1], w.shape[1], M.shape[0], C.shape[0]
    nz = ints[I_F_TMP] - ints[I_F_X]
    yb, wb, xb, z = np.empty(p), np.empty(p), np.empty(n), np.zeros(n + m + nw + 1)  # (z = [x; v + d_in; w])
    for k in range(k0, N):  # (the products into buffers: the sample-by-sample path's sums)
        np.dot(C, x, yb)
        if Cd.shape[1]:  # (else C_d is all zeros, its product left out on both paths)
            np.dot(Cd, w[k], wb)
            for i in range(p):
                yb[i] += wb[i]
        for i in range(p):
            Y[k, i], YM[k, i] = yb[i], yb[i] + noise[k, i]
        out = outs[k]
        answer = kernel(YM[k], r[k], out, theta, v, mats, F, ints, res_i, sx)
        flag, objective, solve_time, iterations, nd = answer
        if flag != 1:
            return k, flag, objective, solve_time, iterations, nd
        pos = cv[1]
        for j in range(m):
            c = min(max(out[nz + j], cmin[j]), cmax[j])
            if sticky:
                gap = c - pos[j]
                vj = c - np.sign(gap) * band_d[j] if abs(gap) > band[j] else pos[j]
            else:
                vj = max(c - band[j], min(c + band[j], pos[j]))
            cv[0, j], pos[j] = c, min(max(vj, vmin[j]), vmax[j])
            z[n + j] = pos[j] + din[k, j]
            V[k, j], U[k, j], Cc[k, j] = pos[j], out[nz + m + j], out[nz + j]
        for i in range(n):
            z[i] = x[i]
        for i in range(nw):
            z[n + m + i] = w[k, i]
        _plant_product(M, dense, nonzeros, z, xb)
        x[:] = xb
        stats[k, 0], stats[k, 1], nodes[k] = objective, solve_time, nd
    return N, 1, 0.0, 0.0, 0, 0


kernel = _jit(_kernel)
closed_loop = _jit(_closed_loop)
hybrid_kernel = _jit(_hybrid_kernel)
hybrid_convex_kernel = _jit(_hybrid_convex_kernel)
stiction_kernel = _jit(_stiction_kernel)


# --- the entries (:func:`.capi.unpack`: one table of addresses for the kernels' arrays) -------
#
# An entry is called as ``entry(y, r, t)``: the step's ``out`` is a row of a block the caller
# owns (``control.compiled.OutRows``), named by the out state whose address is the table's
# last entry: [block's address, row length, row]. Each row is written by one step only, and
# the caller hands out read-only views of it (no array is made or unboxed for ``out``).

Arr = np.ndarray
Answer = tuple[int, float, float, int, int]


@_inline
def _out_row(t: Arr) -> Arr:
    """The step's ``out``: the row of the block that the out state (table entry ``-1``) names."""
    state = carray(_pointer(t[t.shape[0] - 3], np.int64), 3)
    return carray(_pointer(state[0] + 8 * state[1] * state[2], np.float64), state[1])


@_jit
def kernel_entry(y: Arr, r: Arr, t: Arr) -> Answer:
    """:func:`kernel` on the arrays of the address table ``t``."""
    return kernel(y, r, _out_row(t), *unpack(t, 0), unpack_search(t, SEARCH_AT))  # type: ignore[call-arg]


@_jit
def hybrid_entry(y: Arr, r: Arr, t: Arr) -> Answer:
    """:func:`hybrid_kernel` on the arrays of the address table ``t``."""
    out = _out_row(t)
    return hybrid_kernel(y, r, out, *unpack(t, 0), unpack_search(t, SEARCH_AT))  # type: ignore[call-arg]


@_jit
def stiction_entry(y: Arr, r: Arr, t: Arr) -> Answer:
    """:func:`stiction_kernel` on the arrays of the address table ``t``."""
    out = _out_row(t)
    return stiction_kernel(y, r, out, *unpack(t, 0), unpack_search(t, SEARCH_AT))  # type: ignore[call-arg]


@_jit
def hybrid_convex_entry(y: Arr, r: Arr, t: Arr) -> Answer:
    """:func:`hybrid_convex_kernel` on the arrays of the address table ``t`` (the hybrid's,
    then the convex QP's)."""
    sx, out = unpack_search(t, SEARCH_AT), _out_row(t)
    return hybrid_convex_kernel(y, r, out, *unpack(t, 0), sx, *unpack(t, PAIRED_AT))  # type: ignore[call-arg]
