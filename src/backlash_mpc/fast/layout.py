"""The compiled step's data: what a controller describes (:class:`KernelSpec`: the offsets of
its QP description's blocks and its valve model's part) packed, with a DAQP workspace's
addresses, into the flat arrays the kernel takes (:func:`pack`).

A controller never sees the kernel's integer layout (the ``I_*`` positions of
:mod:`.loader`) or DAQP's structs; this module never sees a controller: it takes the spec and
a :class:`~.daqp_c.CWorkspace`.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import abi as C
from . import daqp_c
from .loader import step_entry, step_kernel


@dataclass(frozen=True)
class KernelSpec:
    """What the kernel needs to know of one controller (its buffers are shared, not copied).

    The step is ``v = K θ`` (linear term ``f`` in ``v[:nv]``, then the lower and the upper
    bounds, ``nall`` each, then the ``nconst`` rows of the constant's factor), DAQP's
    update and solve, the first move's command (with the backlash inputs' compensation) and
    the state update ``x̂⁺ = [A B] [x̂; u]`` in θ.

    Parameters
    ----------
    theta : ndarray
        θ = [x̂; u; y; r; extra; 1] (the kernel writes x̂, u, y, r and the extras).
    v : ndarray
        The product's buffer.
    f, lower, upper : ndarray
        Its views that DAQP reads (the linear term and the bounds).
    K : ndarray
        The step map (``v = K θ``).
    one : int
        The index of θ's constant 1.
    y0, r0, x0, extra0 : int
        Where the measurement (in the output bias's slot), the setpoint, the state estimate
        and the valve model's extras start in θ.
    has_extra : bool
        Whether θ has extras.
    m, n, nv : int
        The numbers of inputs, states and variables.
    n_moves : int
        The number of move variables (``M m``).
    clamp_moves : bool
        Whether to intersect the first move's box with the move limits.
    move_max : ndarray, shape (m,)
        The move limits.
    cu_min, cu_max : ndarray, shape (2 m,)
        ``[command_min; input_min]`` and ``[command_max; input_max]``.
    AB : ndarray, shape (n, n + m)
        ``[A B]``, contiguous.
    update_slots : tuple of ndarray or None
        ``[A B]`` by its rows' nonzeros (``control.mpc.update_slots``: columns and values,
        ``(n, w)`` each), or None (the product of ``[A B]`` itself).
    backlash_ints : list of int
        The kernel's backlash block (its layout: :mod:`backlash_mpc.fast.abi`).
    backlash_d : list of float
        Its backlash floats.
    eps0 : float
        The binaries' regularisation.
    extras0 : int
        Where the first move's extra variables start.
    n_backlash : int
        The number of backlash valves.
    kind : str, default "mpc"
        The kernel: ``"mpc"`` (standard and MIQP) or ``"hybrid"``.
    out_tail : int, default 0
        What the kernel's ``out`` holds after ``[z; c; u]`` (the hybrid's: 4 nb + 1).

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=10, control_horizon=2))
    >>> spec = mpc._kernel_spec(mpc._vm.kernel_part(mpc))  # (how the controller makes it)
    >>> spec.kind, spec.m, spec.n, spec.nv, spec.n_moves
    ('mpc', 1, 2, 2, 2)
    """

    theta: np.ndarray  # θ = [x̂; u; y; r; extra; 1] (the kernel writes x̂, u, y, r, extra)
    v: np.ndarray  # the product's buffer; its f and bound views are what DAQP reads
    f: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    K: np.ndarray  # the step map
    one: int  # index of θ's constant 1
    y0: int  # θ's slices
    r0: int
    x0: int
    extra0: int
    has_extra: bool
    m: int  # inputs, states, variables, moves (M·m)
    n: int
    nv: int
    n_moves: int
    clamp_moves: bool  # intersect the first move's box with the move limits
    move_max: np.ndarray
    cu_min: np.ndarray  # [command_min; input_min]
    cu_max: np.ndarray
    AB: np.ndarray  # [A B], contiguous
    backlash_ints: list[int]  # the kernel's backlash block (its layout: :mod:`.abi`)
    backlash_d: list[float]  # its backlash floats
    eps0: float  # the binaries' regularisation
    extras0: int  # where the first move's extra variables start
    n_backlash: int
    kind: str = "mpc"  # which kernel: "mpc" (standard and MIQP) or "hybrid"
    out_tail: int = 0  # what the kernel's out holds after [z; c; u] (the hybrid's: 4 nb + 1)
    update_slots: tuple[np.ndarray, np.ndarray] | None = None  # [A B] by its rows' nonzeros


#: The kernel's own arguments before the search's tuple (θ, v, mats, F, ints, res_i)
BASE_ARGS = 6


@dataclass
class CompiledStep:
    """The kernel and its arguments. ``workspace`` (and ``owner``, the solver adapter) are
    held so that the DAQP workspace whose addresses the kernel uses stays alive.

    Made by :func:`pack` (or :func:`pair`).

    Parameters
    ----------
    owner : object
        What holds the workspace (the solver adapter).
    workspace : CWorkspace
        The DAQP workspace the kernel calls.
    kernel : numba dispatcher
        The compiled step (:func:`~backlash_mpc.fast.loader.step_kernel`).
    args : tuple
        Its arguments: θ, v, the matrices, the float scratch, the integers, the result's
        integers and the search's arrays (a tuple).
    scratch : ndarray
        The float scratch ``F``: the last command, the engaged direction, the next state, the
        floats, DAQP's point and a temporary.
    out_size : int
        The length of the ``out`` each step passes: ``[z; c; u]`` and the kind's tail.
    entry : callable
        The kernel's entry (:func:`~backlash_mpc.fast.loader.step_entry`, its compiled
        function): the same step called as ``entry(y, r, table)`` with y and r float64
        vectors, into the row of ``out`` that ``out_state`` names.
    table : ndarray of int64
        The addresses and shapes of ``args``' arrays (:func:`address_table`), then the
        address of ``out_state``: the entry's last argument.
    out_state : ndarray of int64, shape (3,)
        Where the entry writes its ``out``: the address of a block of rows, a row's length
        (``out_size``) and the row (the caller sets them; a paired step shares its outer's).

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=10, control_horizon=2))
    >>> spec = mpc._kernel_spec(mpc._vm.kernel_part(mpc))  # (how the controller makes it)
    >>> step = pack(spec, mpc._solver.c_workspace, False, owner=mpc._solver)
    >>> step.out_size, len(step.args)  # z (2 moves), c and u (1 each)
    (4, 7)
    """

    owner: Any
    workspace: daqp_c.CWorkspace
    kernel: Any
    args: tuple[Any, ...]  # (θ, v, mats, F, ints, result's integers, the search's arrays)
    scratch: np.ndarray  # F: [last command | engaged direction | next state | floats | x | tmp]
    out_size: int  # the length of the fresh ``out`` each step passes: [z; c; u; the kind's tail]
    entry: Any = None  # the kernel's entry: entry(y, r, table)
    table: Any = None  # args' arrays' addresses and shapes (address_table), then out_state's
    out_state: Any = None  # [block address, row length, row]: the entry's out

    def __post_init__(self) -> None:
        if self.out_state is None:
            self.out_state = np.zeros(3, dtype=np.int64)
            self.out_state[1] = self.out_size
        if self.table is None:
            state = [self.out_state.ctypes.data, 3, 0]
            self.table = np.concatenate([address_table(_flat(self.args)), state]).astype(np.int64)


def _flat(args: tuple[Any, ...]) -> list[np.ndarray]:
    """``args``' arrays in order, the search's tuple opened in its place."""
    out: list[np.ndarray] = []
    for a in args:
        out.extend(a if isinstance(a, tuple) else (a,))
    return out


#: What the entries unpack (``fast.capi.unpack``, ``unpack_search``): each array's dtype
#: and number of dimensions, the base arguments, the search's, a paired step's base arguments
_BASE = [("float64", 1)] * 4 + [("int64", 1), ("int32", 1)]
_SEARCH = [("float64", 1), ("int64", 1), ("int8", 2)] + [("int32", 1)] * 4 + [("int32", 2)]
_SEARCH += [("float64", 1)] * 3
_TABLE = _BASE + _SEARCH + _BASE


def address_table(arrays: list[np.ndarray]) -> np.ndarray:
    """The entries' table of ``arrays``: per array its address, rows and columns (0 for a
    vector), as int64.

    Parameters
    ----------
    arrays : list of ndarray
        The kernel's arrays in order (each C-contiguous, of the dtype and dimensions the
        entries unpack there).

    Returns
    -------
    ndarray of int64, shape (3 len(arrays),)
        The table.

    Raises
    ------
    TypeError
        An array not C-contiguous, or not of the dtype or dimensions the entries unpack at
        its place (the search's arrays changed without the entries).

    Examples
    --------
    >>> import numpy as np
    >>> a = [np.zeros(3), np.zeros(2), np.zeros(4), np.zeros(1), np.zeros(5, np.int64), np.zeros(2, np.int32)]
    >>> t = address_table(a + list(no_search()))
    >>> t.shape, int(t[1]), int(t[2])
    ((51,), 3, 0)
    """
    t = np.zeros(3 * len(arrays), dtype=np.int64)
    for i, a in enumerate(arrays):
        want = _TABLE[i] if i < len(_TABLE) else None
        if want != (a.dtype.name, a.ndim) or not a.flags.c_contiguous:
            raise TypeError(
                f"the kernel's array {i} is {a.dtype.name} with {a.ndim} dimensions; the entries take {want}"
            )
        t[3 * i] = a.ctypes.data
        t[3 * i + 1] = a.shape[0]
        t[3 * i + 2] = a.shape[1] if a.ndim == 2 else 0
    return t


def no_search() -> tuple[np.ndarray, ...]:
    """The search's arguments where it does not run (of its types, one element each).

    Returns
    -------
    tuple of ndarray
        As :attr:`~.search.SearchSpace.args`.

    Examples
    --------
    >>> [a.dtype.name for a in no_search()][:3]
    ['float64', 'int64', 'int8']
    """
    i4 = np.zeros(1, dtype=np.int32)
    return (
        np.zeros(1),
        np.zeros(1, dtype=np.int64),
        np.zeros((1, 1), dtype=np.int8),
        i4,
        i4.copy(),
        i4.copy(),
        i4.copy(),
        np.zeros((1, 1), dtype=np.int32),
        np.zeros(1),
        np.zeros(1),
        np.zeros(1),
    )


def pack(
    spec: KernelSpec, ws: daqp_c.CWorkspace, has_binary: bool, owner: Any = None, search: Any = None
) -> CompiledStep:
    """Point DAQP at the spec's buffers and lay out the kernel's arguments.

    Parameters
    ----------
    spec : KernelSpec
        The controller's description.
    ws : CWorkspace
        Its DAQP workspace (re-pointed at the spec's buffers).
    has_binary : bool
        Whether the QP has binaries (the nodes are reported only then).
    owner : object, optional
        What holds the workspace (kept alive with the step).
    search : SearchSpace, optional
        Our branch and bound's data (:class:`~.search.SearchSpace`): the kernel then runs it
        instead of DAQP's own (its relaxation pointed at the spec's linear term).

    Returns
    -------
    CompiledStep
        The kernel and its arguments.

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=10, control_horizon=2))
    >>> spec = mpc._kernel_spec(mpc._vm.kernel_part(mpc))  # (how the controller makes it)
    >>> step = pack(spec, mpc._solver.c_workspace, False, owner=mpc._solver)
    >>> [a.shape for a in step.args[:2]]  # θ, then v = [f; lower; upper; constant's rows]
    [(6,), (14,)]
    """
    kernel = step_kernel(spec.kind)
    ws.point(spec.f, spec.lower, spec.upper)
    m, n, nv, nb = spec.m, spec.n, spec.nv, spec.n_backlash
    nall = len(spec.lower)
    R = daqp_c.Result
    fields = {
        C.I_Y0: spec.y0,
        C.I_R0: spec.r0,
        C.I_LO0: nv,
        C.I_HI0: nv + nall,
        C.I_CLAMP: int(spec.clamp_moves),
        C.I_M: m,
        C.I_N: n,
        C.I_X0: spec.x0,
        C.I_EXT0: spec.extras0,
        C.I_NB: nb,
        C.I_S0: spec.extra0,
        C.I_HAS_S: int(spec.has_extra),
        C.I_UPDATE: ws.update_address,
        C.I_SOLVE: ws.solve_address,
        C.I_WORK: ws.work_address,
        C.I_QP: ws.qp_address,
        C.I_RES: ws.result_address,
        C.I_MASK: daqp_c.UPDATE_V | daqp_c.UPDATE_D,
        C.I_FVAL: R.fval.offset // 8,
        C.I_TIME: R.solve_time.offset // 8,
        C.I_FLAG: R.exitflag.offset // 4,
        C.I_ITER: R.iter.offset // 4,
        C.I_NODES: R.nodes.offset // 4,
        C.I_CONST0: nv + 2 * nall,
        C.I_NCONST: len(spec.v) - nv - 2 * nall,
        C.I_BINARY: int(has_binary),  # (the adapter reports nodes only for an MIQP)
        C.I_MOVES: spec.n_moves,
        C.I_SEARCH: int(search is not None),
    }
    K = spec.K
    changing = np.flatnonzero(np.any(np.delete(K, spec.one, axis=1) != 0, axis=1))
    np.matmul(K, spec.theta, out=spec.v)  # the constant rows, once (θ[one] = 1)
    flts = np.concatenate([[spec.eps0], spec.move_max, spec.cu_min, spec.cu_max, spec.backlash_d]).astype(
        float
    )
    n_scratch = m + 2 * nb + n  # [last command | engaged direction | next state]
    F = np.zeros(n_scratch + len(flts) + nv + len(changing))
    fields[C.I_NVR] = len(changing)
    fields[C.I_F_FLTS] = n_scratch
    fields[C.I_F_X] = n_scratch + len(flts)
    fields[C.I_F_TMP] = n_scratch + len(flts) + nv
    F[n_scratch : n_scratch + len(flts)] = flts
    fields[C.I_ROWS] = C.N_INTS + len(spec.backlash_ints)
    fields[C.I_AB] = fields[C.I_ROWS] + len(changing)
    slots = spec.update_slots
    if slots is None:  # (the dense product)
        ab_ints, ab_vals = np.array([-1]), spec.AB.ravel()
    else:  # the nonzeros of the slots, row by row (control.mpc.slot_nonzeros; fast is below control)
        at, s = np.nonzero(slots[1])
        ab_ints = np.concatenate([[len(at)], at, slots[0][at, s]])
        ab_vals = slots[1][at, s]
    ints = np.zeros(fields[C.I_AB] + len(ab_ints), dtype=np.int64)
    for k, val in fields.items():
        ints[k] = val
    ints[C.N_INTS : C.N_INTS + len(spec.backlash_ints)] = spec.backlash_ints
    ints[fields[C.I_ROWS] : fields[C.I_AB]] = changing
    ints[fields[C.I_AB] :] = ab_ints
    xs = fields[C.I_F_X]
    ws.bind_point(F[xs : xs + nv])  # DAQP writes its point into F (the adapter reads it there too)
    mats = np.concatenate([K[changing].ravel(), ab_vals])
    res_i = np.frombuffer(
        memoryview((ctypes.c_char * ctypes.sizeof(R)).from_buffer(ws.result)), dtype=np.int32
    )
    if search is not None:
        search.point_f(spec.f)
    sx = no_search() if search is None else search.args
    args = (spec.theta, spec.v, mats, F, ints, res_i, sx)
    return CompiledStep(owner, ws, kernel, args, F, nv + 2 * m + spec.out_tail, step_entry(spec.kind))


def pair(outer: CompiledStep, inner: CompiledStep, kind: str) -> CompiledStep:
    """A kernel ``kind`` that takes ``outer``'s arguments and then ``inner``'s (the hybrid's
    convex case: the hybrid's state, the convex QP's data and DAQP workspace).

    Parameters
    ----------
    outer, inner : CompiledStep
        The two steps (the outer's scratch and output size are kept).
    kind : str
        The kernel (:func:`~backlash_mpc.fast.loader.step_kernel`).

    Returns
    -------
    CompiledStep
        The paired step.

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=10, control_horizon=2))
    >>> spec = mpc._kernel_spec(mpc._vm.kernel_part(mpc))  # (how the controller makes it)
    >>> step = pack(spec, mpc._solver.c_workspace, False, owner=mpc._solver)
    >>> both = pair(step, step, "hybrid_convex")  # (only to show the shape)
    >>> len(both.args), both.out_size
    (13, 4)
    """
    return CompiledStep(
        (outer.owner, inner),  # (inner holds its workspace)
        outer.workspace,
        step_kernel(kind),
        outer.args + inner.args[:BASE_ARGS],
        outer.scratch,
        outer.out_size,
        step_entry(kind),
        out_state=outer.out_state,  # (one block of outs for both kernels)
    )


__all__ = ["BASE_ARGS", "CompiledStep", "KernelSpec", "no_search", "pack", "pair"]
