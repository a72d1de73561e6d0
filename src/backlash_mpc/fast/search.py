"""The data of our own branch and bound (:func:`.bnb.search`): a second DAQP workspace on
the same QP with the binaries relaxed to their bounds, the node's bounds it reads, its point,
and the node arrays, packed into the flat arrays the search takes.

The search is the option ``SolverOptions(branch_and_bound="best-first")``; DAQP's own branch
and bound (``"daqp"``) is the default and the reference the tests compare it with.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from . import abi as C
from . import daqp_c

#: nodes the arrays hold at first (the search doubles them when it needs more)
CAPACITY = 256
#: the relaxations' regularisation of the binaries, relative to the problem's (``ε' = SCALE·ε``):
#: the problem's own by default; 0.1 explores fewer nodes on most cells but fails a proof test
#: (an optimum missed where DAQP's relaxations become inexact; ``docs/bench/bnb.md``)
SCALE = 1.0
#: the relaxation's DAQP sense per kind of bound (a binary is a plain bound in the relaxation)
_RELAXED = {0: 0, 5: 5, 16: 0}


def binary_regularisation(H: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """Per binary, an ``ε_b`` for the search's bound: ``H_bb / 2`` where the binary's row of
    ``H`` is zero off the diagonal (its only cost is the regularisation ``ε (x² − x)``: ``H``
    less ``2ε_b`` there is then positive semidefinite because ``H`` is), else 0 (the plain
    relaxation's bound).

    Parameters
    ----------
    H : ndarray, shape (n, n)
        The Hessian (positive definite).
    bins : ndarray of int
        The binaries' indices.

    Returns
    -------
    ndarray, shape (len(bins),)
        ``ε_b``.

    Examples
    --------
    >>> import numpy as np
    >>> H = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 0.2]])
    >>> binary_regularisation(H, np.array([1, 2])).tolist()
    [0.0, 0.1]
    """
    H = np.asarray(H, dtype=float)
    out = np.zeros(len(bins))
    for k, b in enumerate(bins):
        row = H[b].copy()
        row[b] = 0.0
        if not np.any(row) and not np.any(H[:, b][np.arange(len(H)) != b]):
            out[k] = 0.5 * H[b, b]
    return out


def _address(lib: Any, name: str) -> int:
    return int(ctypes.cast(getattr(lib, name), ctypes.c_void_p).value or 0)


class SearchSpace:
    """The relaxation's DAQP workspace and the search's arrays for one QP.

    Parameters
    ----------
    lib : ctypes.CDLL
        DAQP's library (:func:`~.daqp_c.library`).
    H, f, A, upper, lower : ndarray
        The QP (as :class:`~.daqp_c.CWorkspace` takes it).
    sense : ndarray of int
        DAQP's senses (16 marks the binaries; they must be simple bounds).
    settings : dict
        DAQP's settings (the node relaxations' own).
    eps : float, optional
        ``ε``: the Hessian less ``2ε`` on the binaries' diagonal is positive semidefinite (0:
        the plain relaxation's bound); default :func:`binary_regularisation`'s.
    int_tol : float, default 1e-6
        How far from its bound a binary counts as fractional.
    rel_tol : float, default 1e-9
        The pruning's tolerance, relative to the incumbent's cost (at least 1e-3 of it).
    ties : int, default 0
        Among nodes of equal bounds: 0 the newest first, 1 the oldest first; 2: depth first
        throughout (no best first).
    rounding : int, default 1
        The root's relaxation rounded (each free binary at its nearer end, the lower one
        unless clearly nearer the upper) and solved as one more node, for a first incumbent
        (best first then starts at the root's children); 0 not done.
    branching : int, default 1
        The binary a node branches on: 0 the first fractional one (DAQP's rule); 1 the same
        in the dive, then by pseudo-costs (the largest product of the two children's expected
        gains in bound, learnt from every child solved and kept from one search to the next,
        so that a controller's closed loop keeps learning them).
    scale : float, default :data:`SCALE`
        The relaxation's regularisation of the binaries, relative to the problem's: each
        binary's ``ε (b² − b)`` is ``scale·ε (b² − b)`` in the relaxations (the same cost at
        every integral point, so the optimum and its objective are the problem's), which
        lifts the relaxations' bounds towards the unregularised ones; in ``(0, 1]``.
    restore : int, default 1
        How a node that is not its predecessor's child gets its parent's working set back in
        DAQP: 1 by the difference (what DAQP's working set holds and the parent's does not
        removed, then what it lacks added: the constraints the two share keep their
        factorisation wherever they sit); 0 the start the two share in order kept and the rest
        emptied and added again.
    plunge : int, default 0
        After the first incumbent, a node's nearer child is solved next (from the node's
        working set, as DAQP holds it) when the node's bound is within this percentage of the
        gap between the best open bound and the incumbent; 0 never (best first throughout),
        100 always (down to a leaf or a pruned node).

    Raises
    ------
    ValueError
        A binary on a general row, ``scale`` out of range, or DAQP refused the relaxation.

    Examples
    --------
    >>> import numpy as np
    >>> H = np.diag([2.0, 2e-3])  # min (z − 0.4)² + ε (b² − b) s.t. z ≤ b, b binary
    >>> f = np.array([-0.8, -1e-3])
    >>> A = np.array([[1.0, -1.0]])
    >>> lower, upper = np.array([0.0, 0.0, -np.inf]), np.array([1.0, 1.0, 0.0])
    >>> sense = np.array([0, 16, 0], dtype=np.intc)
    >>> space = SearchSpace(daqp_c.library(), H, f, A, upper, lower, sense, {})
    >>> x = np.zeros(2)
    >>> flag, fval, nodes, iterations, seconds = space.run(f, lower, upper, x)
    >>> flag, x.round(6).tolist()
    (1, [0.4, 1.0])
    """

    def __init__(
        self,
        lib: Any,
        H: np.ndarray,
        f: np.ndarray,
        A: np.ndarray,
        upper: np.ndarray,
        lower: np.ndarray,
        sense: np.ndarray,
        settings: dict[str, Any],
        eps: float | None = None,
        int_tol: float = 1e-6,
        rel_tol: float = 1e-9,
        ties: int = 0,
        *,
        rounding: int = 1,
        branching: int = 1,
        scale: float = SCALE,
        restore: int = 1,
        plunge: int = 0,
    ) -> None:
        n = len(f)
        nall = len(upper)
        bins = np.flatnonzero(np.asarray(sense) == 16)
        if np.any(bins >= n):
            raise ValueError("our branch and bound takes binaries on simple bounds only")
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale must be in (0, 1], got {scale}")
        if restore not in (0, 1):
            raise ValueError(f"restore must be 0 or 1, got {restore}")
        if not 0 <= plunge <= 100:
            raise ValueError(f"plunge must be a percentage in [0, 100], got {plunge}")
        relaxed = np.array([_RELAXED.get(int(s), int(s)) for s in sense], dtype=np.intc)
        nb, cap = len(bins), CAPACITY
        eps_b = np.zeros(nb) + (binary_regularisation(H, bins) if eps is None else eps)
        # the relaxation's own regularisation of the binaries, ε' = scale·ε: H's diagonal 2ε'
        # there and the linear term raised by δ = ε − ε' (the same cost at every integral point)
        delta = eps_b * (1.0 - scale)
        Hr = np.array(H, dtype=float)
        Hr[bins, bins] -= 2.0 * delta
        b0 = C.SF_EPS + nb
        f0 = b0 + 2 * nall + n + cap + 4 * nb + cap
        self.sF = np.zeros(f0 + n + nb)
        self.sF[[C.SF_INT_TOL, C.SF_REL_TOL]] = int_tol, rel_tol
        self.sF[C.SF_EPS : b0] = eps_b - delta
        self.pseudo_costs = self.sF[b0 + 2 * nall + n + cap : b0 + 2 * nall + n + cap + 4 * nb]
        self.frel = self.sF[f0 : f0 + n]  # (the search writes it from the step's f)
        self.sF[f0 + n :] = delta
        self.frel[:] = f
        self.frel[bins] += delta
        self.ws = daqp_c.CWorkspace(lib, Hr, self.frel.copy(), A, upper, lower, relaxed, settings)
        if self.ws.setup_flag < 0:
            raise ValueError(f"DAQP refused the relaxation (exit flag {self.ws.setup_flag})")
        self.fsrc = np.ascontiguousarray(f, dtype=float)
        self.bl = self.sF[b0 : b0 + nall]
        self.bu = self.sF[b0 + nall : b0 + 2 * nall]
        self.bl[:], self.bu[:] = lower, upper
        self.ws.point(self.frel, self.bl, self.bu)
        self.ws.bind_point(self.sF[b0 + 2 * nall : b0 + 2 * nall + n])
        self.ws.result.lam = None  # (no multipliers: DAQP then does not write m of them per node)
        R = daqp_c.Result
        ints = {
            C.S_UPDATE: self.ws.update_address,
            C.S_SOLVE: self.ws.solve_address,
            C.S_WORK: self.ws.work_address,
            C.S_QP: self.ws.qp_address,
            C.S_RES: self.ws.result_address,
            C.S_FLAG: R.exitflag.offset // 4,
            C.S_FVAL: R.fval.offset // 8,
            C.S_ITER: R.iter.offset // 4,
            C.S_TIME: R.solve_time.offset // 8,
            C.S_NB: nb,
            C.S_NALL: nall,
            C.S_NV: n,
            C.S_CAP: cap,
            C.S_TIES: int(ties),
            C.S_ROOT: int(rounding),
            C.S_BRANCH: int(branching),
            C.S_CLEANUP: _address(lib, "daqp_node_cleanup_workspace"),
            C.S_ADD: _address(lib, "daqp_add_constraint"),
            C.S_REMOVE: _address(lib, "daqp_remove_constraint"),
            C.S_RESTORE: int(restore),
            C.S_PLUNGE: int(plunge),
            C.S_NACTIVE: daqp_c.Workspace.n_active.offset // 4,
            C.S_SING: daqp_c.Workspace.sing_ind.offset // 4,
            C.S_FVB: daqp_c.Settings.fval_bound.offset // 8,
        }
        self.sI = np.zeros(C.S_BINS + nb + 3 * cap, dtype=np.int64)
        for k, v in ints.items():
            self.sI[k] = v
        self.sI[C.S_BINS : C.S_BINS + nb] = bins
        self.pool = np.zeros((cap, nb), dtype=np.int8)
        work = daqp_c.Workspace.from_buffer(self.ws._buf)
        sense_addr = ctypes.cast(
            ctypes.c_void_p.from_buffer(work, daqp_c.Workspace.sense.offset), ctypes.c_void_p
        )
        if not sense_addr.value:
            raise ValueError("DAQP's workspace has no senses")
        self.sense = np.ctypeslib.as_array((ctypes.c_int * nall).from_address(sense_addr.value))
        self.rres = np.frombuffer(
            memoryview((ctypes.c_char * ctypes.sizeof(R)).from_buffer(self.ws.result)), dtype=np.int32
        )
        self.wsi = np.frombuffer(memoryview(self.ws._buf), dtype=np.int32)  # the workspace's own fields
        ws_addr = ctypes.c_void_p.from_buffer(work, daqp_c.Workspace.WS.offset).value
        if not ws_addr:
            raise ValueError("DAQP's workspace has no working set")
        self.WS = np.ctypeslib.as_array((ctypes.c_int * (n + 1)).from_address(ws_addr))
        v_addr = ctypes.c_void_p.from_buffer(work, daqp_c.Workspace.v.offset).value
        if not v_addr:
            raise ValueError("DAQP's workspace has no linear term")
        self.vv = np.ctypeslib.as_array((ctypes.c_double * n).from_address(v_addr))
        self.sset = np.frombuffer(
            memoryview(self.ws.settings), dtype=np.float64, count=ctypes.sizeof(daqp_c.Settings) // 8
        )
        self.saved = np.zeros((cap + 1, n + 4), dtype=np.int32)  # (the last row: the root's)

    @property
    def warm_starts(self) -> int:
        """The last search's nodes solved from their parent's working set as DAQP held it (the
        cheapest start: one bound added)."""
        return int(self.sI[C.S_WARM])

    @property
    def args(self) -> tuple[np.ndarray, ...]:
        """The search's arrays after the root bounds and the point (:func:`.bnb.search`)."""
        return (
            self.sF,
            self.sI,
            self.pool,
            self.sense,
            self.rres,
            self.wsi,
            self.WS,
            self.saved,
            self.vv,
            self.sset,
            self.fsrc,
        )

    def point_f(self, f: np.ndarray) -> None:
        """Let the relaxation read its linear term from ``f`` (contiguous float64, kept alive
        by the caller).

        Parameters
        ----------
        f : ndarray, shape (n,)
            The linear term.
        """
        self.fsrc = f

    def run(
        self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray, x: np.ndarray
    ) -> tuple[int, float, int, int, float]:
        """The search on the QP with this linear term and these bounds; the optimum into ``x``.

        Parameters
        ----------
        f : ndarray, shape (n,)
            The linear term (contiguous float64).
        lower, upper : ndarray, shape (n + k,)
            The bounds.
        x : ndarray, shape (n,)
            Where the optimum goes.

        Returns
        -------
        tuple
            ``(exit flag, objective, nodes, iterations, DAQP's time in seconds)`` (DAQP's
            exit flags: 1 optimal, −1 infeasible, others a failed relaxation).
        """
        from .bnb import search

        if self.fsrc is not f:
            self.point_f(f)
        return search(lower, upper, x, *self.args)  # type: ignore[no-any-return,unused-ignore]

    def close(self) -> None:
        """Free the relaxation's DAQP workspace."""
        self.ws.close()


__all__ = ["CAPACITY", "SCALE", "SearchSpace", "binary_regularisation"]
