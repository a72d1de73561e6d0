"""Our own branch and bound, compiled (:func:`search`): best first on the bound that takes the
binaries' regularisation back, each node a continuous relaxation solved by DAQP through its
C API, warm from its parent's working set. Its data is packed by :mod:`.search`; the kernels of
:mod:`.kernel` call it where ``SolverOptions(branch_and_bound="best-first")`` asks for it.
"""

from __future__ import annotations

import numpy as np

from .abi import (
    S_ADD,
    S_BINS,
    S_BRANCH,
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
    S_PLUNGE,
    S_QP,
    S_REMOVE,
    S_RES,
    S_RESTORE,
    S_ROOT,
    S_SING,
    S_SOLVE,
    S_TIES,
    S_TIME,
    S_UPDATE,
    S_WARM,
    S_WORK,
    SF_EPS,
    SF_INT_TOL,
    SF_REL_TOL,
    UPDATE_FAILED,
)
from .capi import _jit, c_add, c_cleanup, c_remove, c_solve, c_update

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
    c_solve(sI[S_SOLVE], sI[S_RES], sI[S_WORK])  # type: ignore[call-arg]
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
    mark: np.ndarray,
) -> bool:
    """DAQP's working set made ``ws`` (a saved one: its length, then each constraint, ``−i − 1``
    for one active at its lower bound), then the node's fixed binaries (``fixed[k] ≥ 0``: at
    ``lo`` or ``up``) that it lacks, as equalities DAQP may not drop; False when the working
    set became singular. ``sI``'s restore rule says how: 0, the start the two share is kept
    (and its factorisation), the rest emptied and added again; 1, by the difference: what
    DAQP's working set holds and the target does not (or at its other side) removed, from the
    last one back, then what the target lacks added (``mark``: one per bound, zeroed after)."""
    na, count = wsi[sI[S_NACTIVE]], ws[0]
    if count > sI[S_NV]:  # (an infeasible solve's n + 1: no start)
        return False
    nb, p = bins.shape[0], 0
    if sI[S_RESTORE] == 1:
        for j in range(count):
            a = ws[1 + j]
            mark[-a - 1 if a < 0 else a] = 1 if a < 0 else 2
        for k in range(nb):
            if fixed[k] >= 0:
                mark[bins[k]] = 1 if fixed[k] == 0 else 2
        for q in range(na - 1, -1, -1):
            a = WS[q]
            if mark[a] != (1 if sense[a] & 2 else 2):
                c_remove(sI[S_REMOVE], sI[S_WORK], np.int32(q))  # type: ignore[call-arg]
        mark[:] = 0
        if wsi[sI[S_SING]] != -1:
            return False
    else:
        while p < na and p < count:
            a = WS[p]
            if ws[1 + p] != (-a - 1 if sense[a] & 2 else a):
                break
            p += 1
        c_cleanup(sI[S_CLEANUP], np.int32(p), sI[S_WORK])  # type: ignore[call-arg]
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
        if sense[a] & 1:  # (kept by the difference, at its side)
            continue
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
    that made the working set singular or it is full (``n`` active: DAQP's arrays hold no
    more, so the caller then starts the node cold)."""
    if wsi[sI[S_NACTIVE]] >= sI[S_NV]:
        return False
    if low:
        sense[a] |= 2
        c_add(sI[S_ADD], sI[S_WORK], np.int32(a), -1.0)  # type: ignore[call-arg]
    else:
        sense[a] &= ~2
        c_add(sI[S_ADD], sI[S_WORK], np.int32(a), 1.0)  # type: ignore[call-arg]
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
def _pin(
    sI: np.ndarray, sense: np.ndarray, wsi: np.ndarray, lo: np.ndarray, up: np.ndarray, isbin: np.ndarray
) -> bool:
    """Every variable (not a binary) whose bounds the step made equal (a move the caller fixed,
    e.g. the noise hold's) active at its bound in DAQP's working set, marked so that DAQP may
    not drop it; the mark taken off the others. False when the working set became singular."""
    for i in range(sI[S_NV]):
        if isbin[i]:
            continue
        if lo[i] < up[i]:
            sense[i] &= ~4
        elif not sense[i] & 1:
            sense[i] |= 4
            if not _add(sI, sense, wsi, i, True):
                return False
    return True


@_jit
def _cold(
    sI: np.ndarray,
    sense: np.ndarray,
    wsi: np.ndarray,
    bins: np.ndarray,
    fixed: np.ndarray,
    lo: np.ndarray,
    up: np.ndarray,
    isbin: np.ndarray,
) -> bool:
    """DAQP's working set from scratch: its equalities (DAQP's update of the senses), the
    variables the step fixed (:func:`_pin`), then the node's fixed binaries; False when even
    that is singular."""
    uf: int = c_update(sI[S_UPDATE], np.int32(_UPDATE_SENSE), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return False
    if not _pin(sI, sense, wsi, lo, up, isbin):
        return False
    for k in range(bins.shape[0]):
        if fixed[k] >= 0:
            sense[bins[k]] |= 4
            if not _add(sI, sense, wsi, bins[k], fixed[k] == 0):
                return False
    return True


@_jit
def _branch(
    fixed: np.ndarray,
    bins: np.ndarray,
    xr: np.ndarray,
    lo: np.ndarray,
    up: np.ndarray,
    itol: float,
    pc: np.ndarray,
    first: int,
) -> int:
    """The binary to branch on by the pseudo-costs ``pc``: among the free fractional ones, the
    largest product of the two children's expected gains (each direction's mean gain per unit
    moved, times how far the child moves the binary; a binary without its own takes the mean of
    those known), ties to the first; ``first`` (the first fractional one) while a direction has
    none known."""
    nb = bins.shape[0]
    sd, nd, su, nu = 0.0, 0, 0.0, 0
    for k in range(nb):
        if pc[4 * k + 1] > 0:
            sd += pc[4 * k] / pc[4 * k + 1]
            nd += 1
        if pc[4 * k + 3] > 0:
            su += pc[4 * k + 2] / pc[4 * k + 3]
            nu += 1
    if nd == 0 or nu == 0:
        return first
    mean_d, mean_u = sd / nd, su / nu
    best, score = first, -1.0
    for k in range(nb):
        if fixed[k] >= 0:
            continue
        i = bins[k]
        dl, du = xr[i] - lo[i], up[i] - xr[i]
        if min(dl, du) <= itol:
            continue
        gd = pc[4 * k] / pc[4 * k + 1] if pc[4 * k + 1] > 0 else mean_d
        gu = pc[4 * k + 2] / pc[4 * k + 3] if pc[4 * k + 3] > 0 else mean_u
        s = max(gd * dl, 1e-12) * max(gu * du, 1e-12)
        if s > score:
            best, score = k, s
    return best


@_jit
def _flipped(
    sense: np.ndarray,
    bins: np.ndarray,
    fixed: np.ndarray,
    xr: np.ndarray,
    lo: np.ndarray,
    up: np.ndarray,
    itol: float,
    solved: bool,
) -> bool:
    """A fixed binary that DAQP's solve left off its fixed bound: no longer active at that
    side in the working set, or (``solved``: a point came back) its value not the bound's.
    (DAQP may move an immutable bound to the other side of the same variable: the node solved
    is then not the one asked for.)"""
    for k in range(bins.shape[0]):
        if fixed[k] < 0:
            continue
        i = bins[k]
        if lo[i] >= up[i]:
            continue
        at_lower = fixed[k] == 0
        if not sense[i] & 1 or bool(sense[i] & 2) != at_lower:
            return True
        if solved and abs(xr[i] - (lo[i] if at_lower else up[i])) > itol:
            return True
    return False


@_jit
def _narrowed(
    sI: np.ndarray,
    rres: np.ndarray,
    sense: np.ndarray,
    wsi: np.ndarray,
    bins: np.ndarray,
    fixed: np.ndarray,
    lo: np.ndarray,
    up: np.ndarray,
    bl: np.ndarray,
    bu: np.ndarray,
    isbin: np.ndarray,
) -> tuple[int, float, int, float]:
    """The node solved again from a cold start with each fixed binary's bounds narrowed to
    within 1e-10 of its value (DAQP refuses equal bounds on a plain bound), so that no solve
    can move it; the bounds put back (and DAQP told) after. Returns :func:`_relaxation`'s
    four, or ``UPDATE_FAILED``."""
    w = 1e-10
    for k in range(bins.shape[0]):
        i = bins[k]
        if fixed[k] >= 0 and lo[i] < up[i]:
            if fixed[k] == 0:
                bu[i] = lo[i] + w
            else:
                bl[i] = up[i] - w
    out = (UPDATE_FAILED, np.nan, 0, 0.0)
    if _cold(sI, sense, wsi, bins, fixed, lo, up, isbin):
        uf: int = c_update(sI[S_UPDATE], np.int32(_UPDATE_VD), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
        if uf >= 0 or uf == -6:
            out = _relaxation(sI, rres, 0)
    for k in range(bins.shape[0]):
        i = bins[k]
        bl[i] = lo[i]
        bu[i] = up[i]
    uf = c_update(sI[S_UPDATE], np.int32(_UPDATE_VD), sI[S_WORK], sI[S_QP])  # type: ignore[call-arg]
    if uf < 0 and uf != -6:
        return UPDATE_FAILED, np.nan, 0, 0.0
    return out


@_jit
def _rounded(
    sI: np.ndarray,
    rres: np.ndarray,
    sense: np.ndarray,
    wsi: np.ndarray,
    bins: np.ndarray,
    fixed: np.ndarray,
    xr: np.ndarray,
    lo: np.ndarray,
    up: np.ndarray,
    fvb0: float,
    sset: np.ndarray,
    isbin: np.ndarray,
) -> tuple[int, float, int, float]:
    """The root's relaxation rounded: every binary it leaves free fixed at its nearer end
    (at its lower one unless clearly nearer the upper: a binary the regularisation holds at ½
    is a hold), added to DAQP's working set (the root's, held) and solved; ``fixed`` (the
    root's, already copied into its children) is overwritten. Returns :func:`_relaxation`'s
    four (1 or 2: an integral point in DAQP's point)."""
    ok = True
    for k in range(bins.shape[0]):
        if fixed[k] >= 0:
            continue
        i = bins[k]
        fixed[k] = 1 if xr[i] - lo[i] > up[i] - xr[i] + 1e-6 else 0
        sense[i] |= 4
        if ok:
            ok = _add(sI, sense, wsi, i, fixed[k] == 0)
    if not ok and not _cold(sI, sense, wsi, bins, fixed, lo, up, isbin):
        return UPDATE_FAILED, np.nan, 0, 0.0
    sset[sI[S_FVB]] = fvb0
    return _relaxation(sI, rres, 0)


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
    fsrc: np.ndarray,
) -> tuple[int, float, int, int, float]:
    """Our branch and bound over the binaries (``sI``'s indices into the simple bounds, each
    to sit at its ``lo`` or its ``up``) of the QP whose continuous relaxation DAQP solves in
    the workspace of ``sI`` (made by :class:`~.search.SearchSpace`).

    The root's relaxation, then (``sI``'s rounding) that relaxation rounded as a first
    incumbent (every free binary at its nearer end, at its lower one unless clearly nearer
    the upper: where the loop rests that is the hold, which the bound below then proves
    optimal at once). Without an incumbent, a depth-first dive (the first fractional binary in
    index order, its nearer end first) until the first integral point; then best first: the
    open node of the lowest bound (ties: the newest), branching (``sI``'s rule) on the first
    fractional binary or by pseudo-costs: the gains in bound per unit moved that every child
    solved shows, kept in ``sF`` from one search to the next. A node's bound is its
    relaxation's objective plus ``Σ ε_b dist(z_b, {lo_b, up_b})²`` over its free binaries
    (valid when the Hessian less ``2ε_b`` on the binaries' diagonal is positive semidefinite:
    every integral point of the node costs at least that; the relaxations' own ``ε_b`` is the
    problem's times :class:`~.search.SearchSpace`'s ``scale``, their linear term the step's
    ``fsrc`` with the binaries' raised to match, so the cost of an integral point is the
    problem's), and its children inherit it; a
    node whose bound is not below the incumbent's cost (less the relative tolerance) is
    pruned.

    As in DAQP's own branch and bound, a fixed binary is its bound active in DAQP's working
    set, marked so that DAQP may not drop it (the bounds themselves do not change, so DAQP's
    data is updated once per search). A child solved right after its parent starts from the
    parent's working set plus its fixing; any other node from its parent's working set, saved
    when the parent branched and rebuilt through DAQP's own calls (``sI``'s restore rule: by the
    difference, or the start the two share kept, each with its factorisation); the root from
    the last search's root. With ``sI``'s plunge, once there is an incumbent a node's nearer
    child is solved next while the node's bound is within that share of the gap between the
    best open bound and the incumbent. Once there is an
    incumbent, DAQP stops a relaxation as soon as its objective passes the incumbent's
    (DAQP's ``fval_bound``, in its own terms ``J + ½ vᵀv`` with ``v`` of its workspace).

    Returns DAQP's kind of exit flag (1: the optimum is in ``xbest``; −1: infeasible; DAQP's
    failure or ``UPDATE_FAILED`` when a relaxation failed, even from a cold start), the
    optimum's objective, the nodes (relaxations solved), the iterations and DAQP's time.
    """
    nb, nall, nv, cap = sI[S_NB], sI[S_NALL], sI[S_NV], sI[S_CAP]
    lifo = sI[S_TIES] != 1
    rounding = sI[S_ROOT]
    dfs = sI[S_TIES] == 2
    itol, rtol = sF[SF_INT_TOL], sF[SF_REL_TOL]
    eps = sF[SF_EPS : SF_EPS + nb]
    b0 = SF_EPS + nb
    bl, bu = sF[b0 : b0 + nall], sF[b0 + nall : b0 + 2 * nall]
    xr = sF[b0 + 2 * nall : b0 + 2 * nall + nv]
    keys = sF[b0 + 2 * nall + nv : b0 + 2 * nall + nv + cap]
    p0 = b0 + 2 * nall + nv + cap
    pc = sF[p0 : p0 + 4 * nb]  # (down sum, down count, up sum, up count) per binary
    moved = sF[p0 + 4 * nb : p0 + 4 * nb + cap]
    pseudo = sI[S_BRANCH] == 1
    bins = sI[S_BINS : S_BINS + nb]
    f0 = p0 + 4 * nb + cap
    frel, delta = sF[f0 : f0 + nv], sF[f0 + nv : f0 + nv + nb]
    for i in range(nv):  # the step's linear term, the binaries' raised by ε − ε' (see SearchSpace)
        frel[i] = fsrc[i]
    for k in range(nb):
        frel[bins[k]] += delta[k]
    mark = np.zeros(nall, dtype=np.int8)
    isbin = np.zeros(nv, dtype=np.bool_)
    for k in range(nb):
        isbin[bins[k]] = True
    h0 = S_BINS + nb
    heap, seqs, freel = sI[h0 : h0 + cap], sI[h0 + cap : h0 + 2 * cap], sI[h0 + 2 * cap : h0 + 3 * cap]
    rootws = saved[saved.shape[0] - 1]  # the last search's root working set (0: none; −1: start cold)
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
    plunge, nxt = sI[S_PLUNGE] / 100.0, -1
    sI[S_WARM] = 0
    while n_open > 0 or nxt >= 0:
        if nxt >= 0:  # (a near child taken at once: its parent's working set is DAQP's)
            node, nxt = nxt, -1
        elif have:
            node = _heap_pop(heap, n_open, keys, seqs, lifo)
            n_open -= 1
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
            sI[S_WARM] += 1
        elif seqs[node] == 0 and rootws[0] < 0:  # (the last root was infeasible: its working set is no start)
            ok = False
        elif seqs[node] != 0 or rootws[0] > 0:
            ok = _restore(sI, sense, wsi, WS, bins, fixed, saved[node, 2:] if seqs[node] else rootws, mark)
        else:  # (the first search: DAQP's set-up's working set, the step's fixed binaries)
            ok = wsi[sI[S_NACTIVE]] <= nv
            for k in range(nb):
                if fixed[k] >= 0 and ok:
                    sense[bins[k]] |= 4
                    ok = _add(sI, sense, wsi, bins[k], True)
        if ok and seqs[node] == 0:  # (the variables the step fixed, into the root's working set)
            ok = _pin(sI, sense, wsi, lo, up, isbin)
        if not ok and not _cold(sI, sense, wsi, bins, fixed, lo, up, isbin):
            sset[sI[S_FVB]] = fvb0
            return UPDATE_FAILED, np.nan, nodes, iters, t
        sset[sI[S_FVB]] = cut + half_vv if found else fvb0
        flag, fval, it, dt = _relaxation(sI, rres, 0)
        last = -1
        nodes += 1
        iters += it
        t += dt
        if flag != 1 and flag != 2 and flag != -1:  # failed: once more from a cold start
            if not _cold(sI, sense, wsi, bins, fixed, lo, up, isbin):
                sset[sI[S_FVB]] = fvb0
                return UPDATE_FAILED, np.nan, nodes, iters, t
            flag, fval, it, dt = _relaxation(sI, rres, 0)
            iters += it
            t += dt
            if flag != 1 and flag != 2 and flag != -1:
                sset[sI[S_FVB]] = fvb0
                return flag, np.nan, nodes, iters, t
        if _flipped(sense, bins, fixed, xr, lo, up, itol, flag != -1):
            flag, fval, it, dt = _narrowed(sI, rres, sense, wsi, bins, fixed, lo, up, bl, bu, isbin)
            iters += it
            t += dt
            if flag != 1 and flag != 2 and flag != -1:
                sset[sI[S_FVB]] = fvb0
                return flag, np.nan, nodes, iters, t
        if seqs[node] == 0:
            if flag == -1:
                rootws[0] = -1
            else:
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
        if pseudo and seqs[node] != 0 and moved[node] > itol:  # what the branch gained
            k = saved[node, 1]
            j = 4 * k + 2 * fixed[k]
            pc[j] += max(bound - keys[node], 0.0) / moved[node]
            pc[j + 1] += 1.0
        if pseudo and have and br >= 0:
            br = _branch(fixed, bins, xr, lo, up, itol, pc, br)
            near = 1 if up[bins[br]] - xr[bins[br]] < xr[bins[br]] - lo[bins[br]] else 0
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
            moved2 = np.empty(new)
            moved2[:cap] = moved[:cap]
            moved = moved2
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
            moved[c] = xr[bins[br]] - lo[bins[br]] if pool[c, br] == 0 else up[bins[br]] - xr[bins[br]]
            seqs[c] = seq
            seq += 1
            saved[c, 0] = last
            saved[c, 1] = br
            _save(saved[c, 2:], sense, wsi, WS, sI)
            if (
                have
                and child == 1
                and plunge > 0.0
                and (n_open == 0 or bound - keys[heap[0]] <= plunge * (best - keys[heap[0]]))
            ):
                nxt = c
            elif have:
                n_open = _heap_push(heap, n_open, c, keys, seqs, lifo)
            else:
                heap[n_open] = c
                n_open += 1
        if seqs[node] == 0 and rounding and not found:
            flag, fval, it, dt = _rounded(sI, rres, sense, wsi, bins, fixed, xr, lo, up, fvb0, sset, isbin)
            if flag != UPDATE_FAILED and _flipped(sense, bins, fixed, xr, lo, up, itol, flag != -1):
                flag, fval, it2, dt2 = _narrowed(sI, rres, sense, wsi, bins, fixed, lo, up, bl, bu, isbin)
                it += it2
                dt += dt2
            last = -1
            nodes += 1
            iters += it
            t += dt
            if flag == 1 or flag == 2:
                best = fval
                for i in range(nv):
                    xbest[i] = xr[i]
                flag_out = flag
                found = True
                if not dfs:
                    have = True
                    stack = heap[:n_open].copy()
                    size = 0
                    for j in range(n_open):
                        size = _heap_push(heap, size, stack[j], keys, seqs, lifo)
        freel[n_free] = node
        n_free += 1
    sset[sI[S_FVB]] = fvb0
    if not found:
        return -1, np.nan, nodes, iters, t
    return flag_out, best, nodes, iters, t
