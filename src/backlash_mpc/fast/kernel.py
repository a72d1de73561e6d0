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
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .abi import (
    HYB_NBIN,
    HYB_TRACK,
    HYB_VALVES,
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
    I_ROWS,
    I_S0,
    I_SEARCH,
    I_SOLVE,
    I_TIME,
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
from .abi import (
    S_ADD,
    S_BINS,
    S_CAP,
    S_CLEANUP,
    S_FLAG,
    S_FVAL,
    S_FVB,
    S_ITER,
    S_NACTIVE,
    S_NALL,
    S_NB,
    S_NV,
    S_QP,
    S_RES,
    S_SING,
    S_SOLVE,
    S_TIES,
    S_TIME,
    S_UPDATE,
    S_WORK,
    SF_EPS,
    SF_INT_TOL,
    SF_REL_TOL,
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
HOLD_TOLERANCE = 1e-9  # (the hybrid's: a first move at most this large is a hold)


@_jit
def _views(
    theta: np.ndarray, mats: np.ndarray, F: np.ndarray, ints: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The views the kernels work on: of ``F`` the scratch, the floats, DAQP's point and the
    product's rows; of ``mats`` the changing rows of ``K`` and ``[A B]``."""
    m, n, nth, nvr = ints[I_M], ints[I_N], theta.shape[0], ints[I_NVR]
    scratch = F[: ints[I_F_FLTS]]
    flts = F[ints[I_F_FLTS] : ints[I_F_X]]
    xsol = F[ints[I_F_X] : ints[I_F_TMP]]
    tmp = F[ints[I_F_TMP] : ints[I_F_TMP] + nvr]
    K = mats[: nvr * nth].reshape((nvr, nth))
    AB = mats[nvr * nth :].reshape((n, n + m))
    return scratch, flts, xsol, tmp, K, AB


@_jit
def _load(theta: np.ndarray, y: np.ndarray, r: np.ndarray, ints: np.ndarray) -> bool:
    """Measurement and setpoint into θ; False (nothing else done) when one is not finite."""
    y0, r0 = ints[I_Y0], ints[I_R0]
    for i in range(y.shape[0]):
        if not (np.isfinite(y[i]) and np.isfinite(r[i])):
            return False
        theta[y0 + i] = y[i]
        theta[r0 + i] = r[i]
    return True


@_jit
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


@_jit
def _product(
    theta: np.ndarray, v: np.ndarray, K: np.ndarray, tmp: np.ndarray, flts: np.ndarray, ints: np.ndarray
) -> None:
    """``v = K θ`` on the rows that change and the first move's box ∩ [−Δu_max, Δu_max]."""
    np.dot(K, theta, tmp)
    rows = ints[I_ROWS]
    for i in range(tmp.shape[0]):
        v[ints[rows + i]] = tmp[i]
    if ints[I_CLAMP]:
        lo0, hi0 = ints[I_LO0], ints[I_HI0]
        for j in range(ints[I_M]):
            mm = flts[1 + j]
            if v[lo0 + j] < -mm:
                v[lo0 + j] = -mm
            if v[hi0 + j] > mm:
                v[hi0 + j] = mm


@_jit
def _result(res_i: np.ndarray, ints: np.ndarray) -> tuple[int, float, int, int, float]:
    """DAQP's exit flag, solve time, iterations, nodes (an MIQP's) and objective."""
    res_f = res_i.view(np.float64)
    nodes = res_i[ints[I_NODES]] if ints[I_BINARY] else 0
    return res_i[ints[I_FLAG]], res_f[ints[I_TIME]], res_i[ints[I_ITER]], nodes, res_f[ints[I_FVAL]]


@_jit
def _usable(flag: int) -> bool:
    return flag == 1 or flag == 2 or flag == 4 or flag == 5


@_jit
def _point(xsol: np.ndarray, out: np.ndarray) -> bool:
    """DAQP's point into the start of ``out``; False when it is not finite."""
    zz = 0.0
    for i in range(xsol.shape[0]):
        out[i] = xsol[i]
        zz += out[i] * out[i]
    return bool(np.isfinite(zz))


# --- our branch and bound (best first on the corrected bound) ----------------------------

_UPDATE_VD = 12  # the linear term and the bounds
_UPDATE_SENSE = 16  # the senses copied back from the problem: a cold start


@_jit
def _relaxation(sI: np.ndarray, rres: np.ndarray, mask: int) -> tuple[int, float, int, float]:
    """One relaxation by DAQP (its update with ``mask``, then its solve): the exit flag (or
    ``UPDATE_FAILED``), the objective, the iterations and DAQP's solve time."""
    if mask:
        uf: int = c_update(sI[S_UPDATE], np.int32(mask), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
        if uf < 0 and uf != -6:
            return UPDATE_FAILED, np.nan, 0, 0.0
    c_solve(sI[S_SOLVE], sI[S_RES], sI[S_WORK])
    rf = rres.view(np.float64)
    return rres[sI[S_FLAG]], rf[sI[S_FVAL]], rres[sI[S_ITER]], rf[sI[S_TIME]]


@_jit
def _before(a: int, b: int, keys: np.ndarray, seqs: np.ndarray, lifo: bool) -> bool:
    """Node ``a`` is explored before ``b``: the lower key, then the newer (or older) one."""
    if keys[a] != keys[b]:
        return keys[a] < keys[b]
    return seqs[a] > seqs[b] if lifo else seqs[a] < seqs[b]


@_jit
def _heap_push(heap: np.ndarray, size: int, node: int, keys: np.ndarray, seqs: np.ndarray, lifo: bool) -> int:
    i = size
    heap[i] = node
    while i > 0:
        p = (i - 1) // 2
        if not _before(heap[i], heap[p], keys, seqs, lifo):
            break
        heap[i], heap[p] = heap[p], heap[i]
        i = p
    return size + 1


@_jit
def _heap_pop(heap: np.ndarray, size: int, keys: np.ndarray, seqs: np.ndarray, lifo: bool) -> int:
    top = heap[0]
    size -= 1
    heap[0] = heap[size]
    i = 0
    while True:
        a, b, s = 2 * i + 1, 2 * i + 2, i
        if a < size and _before(heap[a], heap[s], keys, seqs, lifo):
            s = a
        if b < size and _before(heap[b], heap[s], keys, seqs, lifo):
            s = b
        if s == i:
            break
        heap[i], heap[s] = heap[s], heap[i]
        i = s
    return top


@_jit
def _restore(
    sI: np.ndarray,
    sense: np.ndarray,
    wsi: np.ndarray,
    WS: np.ndarray,
    bins: np.ndarray,
    fixed: np.ndarray,
    ws: np.ndarray,
) -> bool:
    """DAQP's working set made ``ws`` (a saved one: its length, then each constraint, ``−i − 1``
    for one active at its lower bound), then the node's fixed binaries (``fixed[k] ≥ 0``: at
    ``lo`` or ``up``) that it lacks, as equalities DAQP may not drop: the common start of the
    two is kept (and its factorisation), the rest emptied and added again; False when the
    working set became singular."""
    na, count = wsi[sI[S_NACTIVE]], ws[0]
    p = 0
    while p < na and p < count:
        a = WS[p]
        if ws[1 + p] != (-a - 1 if sense[a] & 2 else a):
            break
        p += 1
    c_cleanup(sI[S_CLEANUP], np.int32(p), sI[S_WORK])
    nb = bins.shape[0]
    for k in range(nb):
        i = bins[k]
        if fixed[k] >= 0:
            sense[i] |= 4
        else:
            sense[i] &= ~4
    for j in range(p, count):
        a = ws[1 + j]
        low = a < 0
        if low:
            a = -a - 1
        if not _add(sI, sense, wsi, a, low):
            return False
    for k in range(nb):
        if fixed[k] >= 0 and not sense[bins[k]] & 1:
            if not _add(sI, sense, wsi, bins[k], fixed[k] == 0):
                return False
    return True


@_jit
def _add(sI: np.ndarray, sense: np.ndarray, wsi: np.ndarray, a: int, low: bool) -> bool:
    """Constraint ``a`` into DAQP's working set at its lower (or upper) bound; False when
    that made the working set singular (the caller then starts the node cold)."""
    if low:
        sense[a] |= 2
        c_add(sI[S_ADD], sI[S_WORK], np.int32(a), -1.0)
    else:
        sense[a] &= ~2
        c_add(sI[S_ADD], sI[S_WORK], np.int32(a), 1.0)
    return bool(wsi[sI[S_SING]] == -1)


@_jit
def _save(ws: np.ndarray, sense: np.ndarray, wsi: np.ndarray, WS: np.ndarray, sI: np.ndarray) -> None:
    """DAQP's working set into ``ws`` (as :func:`_restore` reads it)."""
    na = wsi[sI[S_NACTIVE]]
    ws[0] = na
    for j in range(na):
        a = WS[j]
        ws[1 + j] = -a - 1 if sense[a] & 2 else a


@_jit
def _cold(sI: np.ndarray, sense: np.ndarray, wsi: np.ndarray, bins: np.ndarray, fixed: np.ndarray) -> bool:
    """DAQP's working set from scratch: its equalities (DAQP's update of the senses), then the
    node's fixed binaries; False when even that is singular."""
    uf: int = c_update(sI[S_UPDATE], np.int32(_UPDATE_SENSE), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return False
    for k in range(bins.shape[0]):
        if fixed[k] >= 0:
            sense[bins[k]] |= 4
            if not _add(sI, sense, wsi, bins[k], fixed[k] == 0):
                return False
    return True


@_jit
def search(
    lo: np.ndarray,
    up: np.ndarray,
    xbest: np.ndarray,
    sF: np.ndarray,
    sI: np.ndarray,
    pool: np.ndarray,
    sense: np.ndarray,
    rres: np.ndarray,
    wsi: np.ndarray,
    WS: np.ndarray,
    saved: np.ndarray,
    vv: np.ndarray,
    sset: np.ndarray,
) -> tuple[int, float, int, int, float]:
    """Our branch and bound over the binaries (``sI``'s indices into the simple bounds, each
    to sit at its ``lo`` or its ``up``) of the QP whose continuous relaxation DAQP solves in
    the workspace of ``sI`` (made by :class:`~.search.SearchSpace`).

    A depth-first dive (the first fractional binary in index order, its nearer end first)
    until the first integral point, then best first: the open node of the lowest bound (ties:
    the newest). A node's bound is its relaxation's objective plus ``Σ ε_b dist(z_b, {lo_b,
    up_b})²`` over its free binaries (valid when the Hessian less ``2ε_b`` on the binaries'
    diagonal is positive semidefinite: every integral point of the node costs at least that),
    and its children inherit it; a node whose bound is not below the incumbent's cost (less
    the relative tolerance) is pruned.

    As in DAQP's own branch and bound, a fixed binary is its bound active in DAQP's working
    set, marked so that DAQP may not drop it (the bounds themselves do not change, so DAQP's
    data is updated once per search). A child solved right after its parent starts from the
    parent's working set plus its fixing; any other node from its parent's working set, saved
    when the parent branched and rebuilt through DAQP's own calls (the start the two share is
    kept, with its factorisation); the root from the last search's root. Once there is an
    incumbent, DAQP stops a relaxation as soon as its objective passes the incumbent's
    (DAQP's ``fval_bound``, in its own terms ``J + ½ vᵀv`` with ``v`` of its workspace).

    Returns DAQP's kind of exit flag (1: the optimum is in ``xbest``; −1: infeasible; DAQP's
    failure or ``UPDATE_FAILED`` when a relaxation failed, even from a cold start), the
    optimum's objective, the nodes (relaxations solved), the iterations and DAQP's time.
    """
    nb, nall, nv, cap = sI[S_NB], sI[S_NALL], sI[S_NV], sI[S_CAP]
    lifo = sI[S_TIES] != 1
    dfs = sI[S_TIES] == 2
    itol, rtol = sF[SF_INT_TOL], sF[SF_REL_TOL]
    eps = sF[SF_EPS : SF_EPS + nb]
    b0 = SF_EPS + nb
    bl, bu = sF[b0 : b0 + nall], sF[b0 + nall : b0 + 2 * nall]
    xr = sF[b0 + 2 * nall : b0 + 2 * nall + nv]
    keys = sF[b0 + 2 * nall + nv : b0 + 2 * nall + nv + cap]
    bins = sI[S_BINS : S_BINS + nb]
    h0 = S_BINS + nb
    heap, seqs, freel = sI[h0 : h0 + cap], sI[h0 + cap : h0 + 2 * cap], sI[h0 + 2 * cap : h0 + 3 * cap]
    rootws = saved[saved.shape[0] - 1]  # the last search's root working set (length 0: none)
    saved = saved[: saved.shape[0] - 1]
    for i in range(nall):
        bl[i] = lo[i]
        bu[i] = up[i]
    n_free = cap
    for k in range(cap):
        freel[k] = cap - 1 - k
    n_free -= 1
    root = freel[n_free]
    for k in range(nb):
        i = bins[k]
        pool[root, k] = 0 if lo[i] >= up[i] else -1  # (a binary the step fixes is fixed)
        sense[i] &= ~4  # (DAQP marks one with equal bounds: it is ours to mark)
    keys[root] = -np.inf
    seqs[root] = 0
    heap[0] = root
    n_open, seq = 1, 1
    uf: int = c_update(sI[S_UPDATE], np.int32(_UPDATE_VD), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return UPDATE_FAILED, np.nan, 0, 0, 0.0
    half_vv = 0.5 * np.dot(vv, vv)
    fvb0 = sset[sI[S_FVB]]
    last = -1  # the sequence number of the node whose working set DAQP holds
    best, have, found = np.inf, False, False
    nodes, iters, t = 0, 0, 0.0
    flag_out = -1
    while n_open > 0:
        if have:
            node = _heap_pop(heap, n_open, keys, seqs, lifo)
        else:
            node = heap[n_open - 1]
        n_open -= 1
        cut = best - rtol * max(abs(best), 1e-3) if found else np.inf
        if keys[node] >= cut:
            freel[n_free] = node
            n_free += 1
            continue
        fixed = pool[node]
        if seqs[node] != 0 and saved[node, 0] == last:  # DAQP holds the parent's working set
            k = saved[node, 1]
            sense[bins[k]] |= 4
            ok = _add(sI, sense, wsi, bins[k], fixed[k] == 0)
        elif seqs[node] != 0 or rootws[0] > 0:
            ok = _restore(sI, sense, wsi, WS, bins, fixed, saved[node, 2:] if seqs[node] else rootws)
        else:  # (the first search: DAQP's set-up's working set, the step's fixed binaries)
            ok = True
            for k in range(nb):
                if fixed[k] >= 0 and ok:
                    sense[bins[k]] |= 4
                    ok = _add(sI, sense, wsi, bins[k], True)
        if not ok and not _cold(sI, sense, wsi, bins, fixed):
            sset[sI[S_FVB]] = fvb0
            return UPDATE_FAILED, np.nan, nodes, iters, t
        sset[sI[S_FVB]] = cut + half_vv if found else fvb0
        flag, fval, it, dt = _relaxation(sI, rres, 0)
        last = -1
        nodes += 1
        iters += it
        t += dt
        if flag != 1 and flag != 2 and flag != -1:  # failed: once more from a cold start
            if not _cold(sI, sense, wsi, bins, fixed):
                sset[sI[S_FVB]] = fvb0
                return UPDATE_FAILED, np.nan, nodes, iters, t
            flag, fval, it, dt = _relaxation(sI, rres, 0)
            iters += it
            t += dt
            if flag != 1 and flag != 2 and flag != -1:
                sset[sI[S_FVB]] = fvb0
                return flag, np.nan, nodes, iters, t
        if seqs[node] == 0:
            _save(rootws, sense, wsi, WS, sI)
        if flag == -1:  # infeasible
            freel[n_free] = node
            n_free += 1
            continue
        gap, br, near = 0.0, -1, 0
        for k in range(nb):
            if fixed[k] >= 0:
                continue
            i = bins[k]
            dl, du = xr[i] - lo[i], up[i] - xr[i]
            d = min(dl, du)
            if d > 0.0:
                gap += eps[k] * d * d
            if br < 0 and d > itol:
                br = k
                near = 1 if du < dl else 0
        bound = fval + gap
        if bound >= cut:
            freel[n_free] = node
            n_free += 1
            continue
        if br < 0:  # integral: the new incumbent
            best = fval
            for i in range(nv):
                xbest[i] = xr[i]
            flag_out = flag
            found = True
            if not have and not dfs:  # the dive is over: best first from here
                have = True
                stack = heap[:n_open].copy()
                size = 0
                for j in range(n_open):
                    size = _heap_push(heap, size, stack[j], keys, seqs, lifo)
            freel[n_free] = node
            n_free += 1
            continue
        if n_free < 2:  # more room: the node arrays twice as large
            new = 2 * cap
            pool2 = np.empty((new, nb), dtype=pool.dtype)
            pool2[:cap] = pool[:cap]
            keys2, seqs2, heap2 = np.empty(new), np.empty(new, np.int64), np.empty(new, np.int64)
            keys2[:cap], seqs2[:cap], heap2[:n_open] = keys[:cap], seqs[:cap], heap[:n_open]
            freel2 = np.empty(new, np.int64)
            freel2[:n_free] = freel[:n_free]
            for k in range(new - cap):
                freel2[n_free + k] = new - 1 - k
            n_free += new - cap
            saved2 = np.empty((new, saved.shape[1]), dtype=saved.dtype)
            saved2[:cap] = saved[:cap]
            pool, keys, seqs, heap, freel, saved, cap = pool2, keys2, seqs2, heap2, freel2, saved2, new
            fixed = pool[node]
        last = seqs[node]
        for child in range(2):  # the far end, then the near one (explored first)
            n_free -= 1
            c = freel[n_free]
            for k in range(nb):
                pool[c, k] = fixed[k]
            pool[c, br] = (1 - near) if child == 0 else near
            keys[c] = bound
            seqs[c] = seq
            seq += 1
            saved[c, 0] = last
            saved[c, 1] = br
            _save(saved[c, 2:], sense, wsi, WS, sI)
            if have:
                n_open = _heap_push(heap, n_open, c, keys, seqs, lifo)
            else:
                heap[n_open] = c
                n_open += 1
        freel[n_free] = node
        n_free += 1
    sset[sI[S_FVB]] = fvb0
    if not found:
        return -1, np.nan, nodes, iters, t
    return flag_out, best, nodes, iters, t


@_jit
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


@_jit
def _constant(v: np.ndarray, ints: np.ndarray) -> float:
    """The cost's constant: the squared norm of ``Lc θ``, the last rows of the product."""
    k0 = ints[I_CONST0]
    cres = v[k0 : k0 + ints[I_NCONST]]
    return float(np.dot(cres, cres))


@_jit
def _finish(
    out: np.ndarray,
    theta: np.ndarray,
    scratch: np.ndarray,
    flts: np.ndarray,
    AB: np.ndarray,
    ints: np.ndarray,
) -> None:
    """Clip ``[command; u]`` (after z in ``out``) to their limits, keep them as the last
    command (in scratch) and u (in θ), then the state update ``x̂⁺ = [A B] [x̂; u]`` in θ."""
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
    np.dot(AB, theta[x0 : x0 + n + m], xn)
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

    θ holds x̂ and u. ``mats`` = the rows of ``K`` that change, then ``[A B]``, both flat.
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
    q = (q_theta, q_v, q_K, q_tmp, q_flts, q_ints, q_res_i, q_xsol)
    ok, flag, solve_time, iterations, nodes, fval = _solve(*q, out, sx)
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


kernel = _jit(_kernel)
hybrid_kernel = _jit(_hybrid_kernel)
hybrid_convex_kernel = _jit(_hybrid_convex_kernel)
stiction_kernel = _jit(_stiction_kernel)
