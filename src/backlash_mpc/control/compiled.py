"""The compiled step's side of the controllers (:class:`CompiledStep`, a base of
:class:`~.mpc.MPC`): whether it applies, the controller described for it
(:class:`~..fast.layout.KernelSpec`), its rows of results (:class:`OutRows`) and the status
handling and holds of the numpy path for a step through it that is not optimal
(:meth:`~.mpc.MPC.step` runs the step itself, and its optimal case, on its hot path; the numpy
path is the reference the tests compare it with).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .._validation import FloatArray
from ..fast.abi import NOT_FINITE_INPUT, NOT_FINITE_POINT, UPDATE_FAILED
from .base import StepResult
from .solvers import DAQP_STATUS, USABLE, SolveStatus

_OPTIMAL = SolveStatus.OPTIMAL.value


class _Block(NamedTuple):
    """A block of rows and what is made of it once: its read-only views and its address."""

    block: FloatArray  # (the kernel writes its rows)
    outs: FloatArray  # (read-only)
    commands: FloatArray
    intended: FloatArray
    moves: FloatArray  # (rows, M, m)
    address: int


class OutRows:
    """The compiled step's ``out`` arrays, fresh rows of blocks of about :attr:`BYTES` (at
    least :attr:`MIN_ROWS` rows; :attr:`rows` of them): each step takes row :attr:`i` (then
    counts it), names it in the out state (``fast.layout.CompiledStep.out_state``, through
    :attr:`cell`), the kernel writes it and the step hands out read-only views of it (its
    command, u and moves). No row is written twice while a result may share it, so a
    result's arrays never change; a block lives as long as a result that shares it. (A fresh
    array a step, made read-only and cut into views, cost about 1.2 µs at the paper's size,
    more than half of DAQP's solve.)

    Two blocks take turns: at a refill the block retired at the refill before is written
    again when nothing but this object refers to it (its reference count shows no result's
    view, nor the controller's), else it is left to the results that share it and a new block
    is made. Both blocks are made, and each of their pages written once, here (off the step;
    512 kB at the default size). With a new block made in the step, the step that began it
    took about 70–160 µs in a long closed loop at the paper's size (a median step 10–23 µs;
    the allocation, address and views with the caches cold), and a page fault followed each
    4 kB the kernel reached (one step in about 43); beginning a block written again, 25–70 µs
    (what a refill still does, its code cold after thousands of steps). A block is not
    zeroed between uses: the kernel writes every row it hands out.

    Parameters
    ----------
    state : ndarray of int64, shape (3,)
        The step's out state (block address, row length, row), written here.
    size : int
        A row's length (``out_size``).
    nv, m, nz, M : int
        The QP's variables (the command and u follow them), the inputs, the moves (``M m``)
        and the control horizon.

    Examples
    --------
    >>> import numpy as np
    >>> rows = OutRows(np.zeros(3, dtype=np.int64), 4, 2, 1, 2, 2)
    >>> rows.current.block[0] = [0.1, 0.2, 0.3, 0.4]  # (what the kernel writes into row 0: z, c, u)
    >>> rows.current.moves[0].tolist(), rows.current.commands[0].tolist(), rows.outs.flags.writeable
    ([[0.1], [0.2]], [0.3], False)
    >>> rows.rows  # (256 kB of rows of four)
    8192
    >>> first = id(rows.current.block)
    >>> rows.refill(); rows.refill()  # (no result shares the first block: it is written again)
    >>> id(rows.current.block) == first, rows.made
    (True, 2)
    >>> kept = rows.current.commands[0]  # (a result's view of one of its rows)
    >>> rows.refill(); rows.refill()  # (now the first block is left to it: a new one)
    >>> id(rows.current.block) == first, rows.made
    (False, 3)
    """

    BYTES = 1 << 18
    MIN_ROWS = 64

    def __init__(self, state: Any, size: int, nv: int, m: int, nz: int, M: int) -> None:
        self.state, self.size, self._at = state, size, (nv, m, nz, M)
        self.rows = max(self.MIN_ROWS, self.BYTES // (8 * size))
        self.state[1] = size
        self.cell = memoryview(state)  # (its items set in a third of numpy's time)
        self.made = 0  # (blocks made)
        self._spare = self._block(touch=True)  # (the next refill's block)
        self._use(self._block(touch=True))

    def _block(self, touch: bool) -> _Block:
        """A new block (``touch``: each of its pages written now), its views and address."""
        nv, m, nz, M = self._at
        n = self.rows
        block = np.empty((n, self.size))
        if touch:  # (each page faulted in now, not when the kernel first reaches it)
            block.fill(0.0)
        ro = block.view()  # (read-only views of the block the kernel writes)
        ro.setflags(write=False)
        commands, intended = ro[:, nv : nv + m], ro[:, nv + m : nv + 2 * m]
        moves = ro[:, :nz].reshape(n, M, m)  # (a view: each row's moves are contiguous)
        made = _Block(block, ro, commands, intended, moves, block.ctypes.data)
        del block
        self.made += 1
        # the block's references while only this object refers to it: the tuple, the bases of
        # the four views (a view's base is the block itself) and getrefcount's argument
        self._refs = sys.getrefcount(made.block)
        return made

    def _use(self, made: _Block) -> None:
        """Take this block's rows from its first (all a refill does besides the reference
        count; it runs once in thousands of steps, with the caches cold)."""
        self.current, self.outs = made, made.outs
        self.cell[0] = made.address
        # row i's views, in the order of the rows: each step takes the next of each (numpy's
        # item of an iterator skips the index parsing of commands[i], about a fifth of its cost)
        self.next_views = zip(made.commands, made.intended, made.moves, strict=True)
        self.i = 0

    def refill(self) -> None:
        """The next block: the spare when nothing else refers to it (no result's view, nor
        the controller's), else a new one (the spare is left to the results that share it);
        the block in use becomes the spare."""
        spare = self._spare
        if sys.getrefcount(spare.block) != self._refs:
            spare = self._block(touch=False)  # (faulted page by page as the kernel writes it)
        self._spare = self.current
        self._use(spare)


class CompiledStep:
    """The compiled step of a controller (mixed into :class:`~.mpc.MPC`, whose state it reads).

    Examples
    --------
    >>> from backlash_mpc import MPC, TransferMatrix
    >>> mpc = MPC(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0))
    >>> mpc.compiled  # the compiled step where it applies; False: the numpy path
    True
    """

    if TYPE_CHECKING:  # the controller's state (MPC's attributes): declared where this part
        # assigns them, read through __getattr__ otherwise
        _compiled: bool
        _fast: Any
        _fast_for: Any
        _c: FloatArray
        _u: FloatArray
        _sud: FloatArray
        _k: int

        def __getattr__(self, name: str) -> Any: ...

    @property
    def compiled(self) -> bool:
        """Use the compiled step where it applies (default True); False: the numpy path."""
        return self._compiled

    @compiled.setter
    def compiled(self, value: bool) -> None:
        self._compiled = bool(value)
        self._fast_for = None  # decided again at the next step

    @property
    def runs_compiled(self) -> bool:
        """The last step went through the compiled kernel's set-up (``prepare`` made one)."""
        return self._fast is not None

    def prepare(self) -> None:
        """Set up the compiled step now rather than at the first step (which then takes the
        time of loading numba's cached kernel, or compiling it on a new machine). Call it
        again after wrapping or replacing the solver adapter."""
        from .valve_models.base import ValveModel

        self._fast = self._compiled_step()
        self._fast_for = self._solver
        self._fast_seen: list[Any] = [None, None]  # the command and direction the kernel holds
        # the valve model's kernel is the packed one every step (no select_kernel to ask)
        self._fast_plain = type(self._vm).select_kernel is ValveModel.select_kernel
        fast = self._fast
        if fast is not None:  # (the command and u follow the QP's variables in out)
            self._rows = OutRows(fast.out_state, fast.out_size, self._nv, self._m, self._nz, self.M)
        self._vm.prepared(self, fast)

    def ensure_prepared(self) -> None:
        """:meth:`prepare` if the next step would (nothing set up yet, or a new solver
        adapter); a set-up already made is kept. The simulator calls it after the reset, so
        that the first sample of a loop does not pay for the set-up."""
        if self._fast_for is not self._solver:
            self.prepare()

    def _compiled_step(self) -> Any:
        """The compiled step and its fixed arguments, where it applies: numba installed, DAQP
        through its C API with an adapter nobody has wrapped, a compiled estimator and a valve
        model that gives its part of the kernel (:meth:`~.valve_models.base.ValveModel.kernel_part`).
        ``None`` elsewhere (the numpy path)."""
        from ..fast import layout
        from ..fast import loader as C
        from .solvers import DaqpSolver

        s = self._solver
        if not self.compiled or not C.available()[0] or type(s) is not DaqpSolver:
            return None
        ws = s.c_workspace
        if ws is None:
            return None  # the adapter runs DAQP through daqp.Model, or it has been wrapped
        part = self._vm.kernel_part(self)
        if part is None or self._step_bounds or not self.estimator.compiled:
            return None  # a valve model without a kernel part, or bounds the kernel does not set
        return layout.pack(self._kernel_spec(part), ws, s.has_binary, owner=s, search=s.search_space)

    def _kernel_spec(self, part: Any) -> Any:
        """This controller described for the compiled step (:class:`~..fast.layout.KernelSpec`):
        the offsets from the QP's description, the valve model's part as it gives it."""
        from ..fast.layout import KernelSpec

        qp = self._qp
        valve = self._sl_extra  # the valve model's blocks of θ
        return KernelSpec(
            theta=self._theta,
            v=self._v,
            f=self._v_f,
            lower=self._v_lower,
            upper=self._v_upper,
            K=self._K_step,
            one=qp.param("one").start,
            y0=qp.param("b").start,  # (the step map carries y in b's slot)
            r0=qp.param("r").start,
            x0=qp.param("x").start,
            extra0=valve.start,
            has_extra=valve.stop > valve.start,
            m=self._m,
            n=self._n,
            nv=qp.n_variables,
            n_moves=qp.var("moves").stop,
            clamp_moves=self._clamp_moves,
            move_max=self.move_max,
            cu_min=self._cu_min,
            cu_max=self._cu_max,
            AB=self._AB,
            update_slots=self._update_slots,
            backlash_ints=list(part.ints),
            backlash_d=list(part.floats),
            eps0=part.eps,
            extras0=qp.n_variables if part.variables is None else qp.var(part.variables).start,
            n_backlash=part.n_valves,
            kind=part.kind,
            out_tail=part.out_tail,
        )

    def _hand_over(self, fast: Any) -> None:
        """The kernel keeps the last command and the engaged direction in its scratch; the
        direction is a view of it, the command a copy: take them over when something else (a
        hold, a reset) has replaced them since the kernel's last step."""
        scratch, seen, m = fast.scratch, self._fast_seen, self._m
        if self._c is not seen[0]:
            scratch[:m] = self._c
        if self._sud is not seen[1]:
            nd = len(self._sud)
            scratch[m : m + nd] = self._sud
            self._sud = seen[1] = scratch[m : m + nd]

    def _kernel_result(
        self, out: FloatArray, flag: int, objective: float, solve_time: float, iterations: int, nodes: int
    ) -> StepResult | None:
        """The step's result from the kernel's answer (``out`` and what it returned), with the
        holds of the numpy path; ``None`` (nothing changed) for a measurement or setpoint
        that is not finite."""
        if flag == 1:  # optimal (MPC.step handles it itself; the closed loop stops on others)
            value, message = _OPTIMAL, ""
        else:
            if flag == NOT_FINITE_INPUT:
                return None
            if flag == UPDATE_FAILED:
                return self._hold(SolveStatus.FAILED.value, "DAQP refused the step's data; held", 0.0)
            if flag == NOT_FINITE_POINT:
                why = "solver returned a non-finite point; held"
                return self._hold(SolveStatus.FAILED.value, why, solve_time, nodes, iterations)
            entry = DAQP_STATUS.get(flag)
            status, message = (SolveStatus.FAILED, f"DAQP exit flag {flag}") if entry is None else entry
            if status not in USABLE:
                why = f"solver: {message}; held the last command"
                return self._hold(status._value_, why, solve_time, nodes, iterations)
            value = status._value_
        nz, m = self._nv, self._m
        out.setflags(write=False)  # (a block's row is already; the simulator's copy is not)
        command, u_new = out[nz : nz + m], out[nz + m : nz + 2 * m]
        moves = out[: self._nz].reshape(self.M, m)
        self._kernel_out = out
        self._kernel_u_prev = self._u
        self._u, self._c = u_new, command
        self._fast_seen[0] = command
        self._k += 1
        t, iters = solve_time, iterations
        return StepResult(command, u_new, moves, value, True, objective, t, message, nodes, iters)

    def loop_ran(self, outs: FloatArray, k0: int, k: int) -> None:
        """Take over the state after samples ``k0 … k − 1`` ran in a compiled closed loop
        (each an optimal step whose ``out`` is the row of ``outs``), as ``step`` would have
        left it after them.

        Parameters
        ----------
        outs : ndarray, shape (N, out_size)
            Each sample's ``out`` of the kernel.
        k0, k : int
            The first sample of the stretch and the one it stopped at (not included).
        """
        if k <= k0:
            return
        nz, m = self._nv, self._m
        last = outs[k - 1].copy()
        last.setflags(write=False)
        if k - k0 > 1:
            self._u = outs[k - 2, nz + m : nz + 2 * m].copy()
            self._u.setflags(write=False)
        self._kernel_u_prev = self._u
        self._kernel_out = last
        self._u, self._c = last[nz + m : nz + 2 * m], last[nz : nz + m]
        self._fast_seen[0] = self._c
        self._k += k - k0

    @property
    def _kernel_out(self) -> FloatArray | None:
        """The kernel's ``[z; c; u; …]`` of the last step it applied (None: the numpy path's
        was the last applied step), read-only."""
        at = self._kernel_at
        return None if at is None else at[self._kernel_row]

    @_kernel_out.setter
    def _kernel_out(self, out: FloatArray | None) -> None:
        self._kernel_at, self._kernel_row = (None, 0) if out is None else (out[None], 0)

    _kernel_at: FloatArray | None = None  # (its block of rows, or None)
    _kernel_row = 0  # (its row in that block)
    _kernel_u_prev: FloatArray | None = None  # u before that step
    _fast_plain = False  # (prepare decides)


__all__ = ["CompiledStep"]
