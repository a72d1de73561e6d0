"""The valve's play operator inside the prediction as a valve model (:class:`PlayOperator`, the
exact hybrid MPC's; ``docs/design.md``).

The MPC's intended position ``u`` is the valve position ``v`` here: the moves are
``Δv(k+i)``, the input limits are position limits and the internal model is driven by ``v``.
For every backlash valve ``j`` (``d̂_j > 0``) and move ``i < M`` three extra variables: the
command ``c_i`` and two binaries, ``δ↑`` (engaged up) and ``δ↓`` (engaged down); neither
means held. With ``V_i = v(k−1) + Σ_{l≤i} Δv_l`` and the gaps ``γ↑ = γ↓ = d̂`` (see
*Valve state* for a measured position)::

    −γ↓ ≤ c_i − V_i ≤ γ↑                                   every mode
    c_i − V_i ≥ γ↑ − B (1 − δ↑)       c_i − V_i ≤ −γ↓ + B (1 − δ↓)     (B = γ↑ + γ↓ = 2d̂)
    Δv_i ≤ D δ↑                       Δv_i ≥ −D δ↓                    (D: largest move)
    c_i − c_{i−1} ≤ C δ↑              c_i − c_{i−1} ≥ −C δ↓             δ↑ + δ↓ ≤ 1

    δ↑_i + δ↓_i ≥ δ↑_{i−1} + δ↓_{i−1}    (≥ 1 at i = 0 when the valve is in contact now)

so that up: ``c_i = V_i + γ↑``, ``Δv_i ≥ 0``; down: ``c_i = V_i − γ↓``, ``Δv_i ≤ 0``; held:
``Δv_i = 0`` and ``c_i = c_{i−1}`` (``c_{−1} = c(k−1)``). Given the commands, ``V_i`` is then exactly the play
operator ``clip(V_{i−1}, c_i − γ↑, c_i + γ↓)`` (an up move raises the command, a down move
lowers it). ``C`` is the largest command move, ``D + B``, or the command rate limit where
that is smaller (so a move keeps ``|Δc| ≤ Δc_max``); ``c_min ≤ c_i ≤ c_max``.
After the control horizon the command, and so the position, is held. Valves without
backlash are ordinary continuous moves (``c = v``; a command rate limit is a move limit
for them).

**A hold is a hold.** A held mode keeps the previous command in the model too (the command
moves only when the valve does). So once the valve is in contact on one side it stays in
contact, and a hold there is that side's mode with a zero move: the held mode (both binaries
0) is left for a valve inside its dead band (at start-up), which the last row enforces. Without
it each hold from contact would be two identical plans, and branch and bound would explore
both (2^(valves × M) times the nodes). A first move below ``1e-9`` in magnitude is applied
as a hold: the command stays ``c(k−1)`` exactly. The modes' closure allows an engaged mode
with a zero move (the command crossing the dead band without moving the valve); the
tolerance applies it as a hold as well.

**Move penalty.** ``move_penalty = "position"`` (default): ``R`` on ``Δv`` (with ``d̂ = d``,
away from limits, the closed loop is the ideal loop). ``"command"``: ``R`` on the backlash
valves' command moves ``c_i − c_{i−1}`` instead (a reversal costs its ``2d̂`` of travel);
the first one's ``c(k−1)`` is a parameter of θ, giving a θ-dependent linear term and
constant (a cost term of the description, :meth:`~..problem.QPDescription.add_cost`). ``move_max``
limits ``Δv``; ``command_rate_max`` limits ``Δc``; the IRV term acts on ``v``.

**Regularisation.** DAQP needs a positive definite Hessian: each binary gets
``ε (x² − x)`` (zero at 0 and 1) and each move's change of the gap ``c − V``,
``ε (Δc_i − Δv_i)²``: zero for a hold and a move that keeps its side,
``ε (γ↑ + γ↓)²`` for a reversal, so it moves no optimum within a mode pattern, and it breaks
the tie between holding and crossing the dead band without moving the valve (a plan the
``Δv`` penalty alone does not tell from the hold) in favour of the hold. The reported
objective subtracts both.

**Valve state.** ``v(k−1)`` is tracked by the play operator with ``d̂`` on the commands sent
(default), or, with ``measured_position=True``, taken from the ``position`` argument of
:meth:`step` (a positioner's readback; the simulator passes it to controllers whose
``uses_position`` is true); the internal model's last state update is then corrected by
``B (v_measured − v_planned)``. With a measured position the controller also tracks on
which side the valve is engaged (it moved up or down in the last sample, and the command
has not reversed since): on that side the gap is the measured ``c(k−1) − v(k−1)`` (the true
half-width), so a move in the same direction is exact whatever ``d̂`` is. The other side uses
the gap measured when the valve was last engaged there, and ``d̂`` until it has been (never
less than the present gap): so ``d̂`` sets only the first move from a centred valve and the
first reversal to each side; after those, reversals are exact too (for a backlash that does
not change). A non-finite position is ignored (the tracked one kept).

**Convex case.** One move reaches every position in
``[min(v(k−1), c_min + γ↓), max(v(k−1), c_max − γ↑)]``, so with the ``Δv`` penalty, no command
rate limit, ``γ↑ = γ↓ = d̂`` and ``v(k−1)`` inside ``[c_min + d̂, c_max − d̂]`` the problem is the
standard MPC's QP with the position limits tightened to that box (an inverse whose QP
knows the tightened bounds). The controller then solves that QP (no binaries) and sends
``c = v ± d̂`` on the move's sign (hold within 1e-9); ``detect_convex=False`` always solves
the mixed-integer problem.

**Compiled step.** The mixed-integer problem's step runs in its own numba kernel
(:func:`~...fast.kernel.hybrid_kernel`: the tracked valve state, the product, DAQP's branch and
bound, the first move's command and hold, the objective without the regularisation, the
state update), with the numpy path as its reference; a measured position's gaps are worked out
here and handed to it in θ. A step in the convex case runs a second kernel
(:func:`~...fast.kernel.hybrid_convex_kernel`), which solves the convex case's QP (its own DAQP
workspace) from the hybrid's θ and applies its first move as the numpy path does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import FloatArray, as_scalar, as_vector
from ...errors import ValidationError, ValidationTypeError
from .. import hybrid_plan
from ..hybrid_plan import HOLD_TOLERANCE
from ..problem import RowBuilder
from ..solvers import BINARY, INEQUALITY, SolveOutcome
from ..tuning import require_command_limits
from .base import KernelPart, ValveModel
from .noise_hold import NoiseHold

MOVE_PENALTIES = ("position", "command")
_C, _DOWN, _UP = 0, 1, 2  # positions within a (move, valve) block of extras


def take_measured_position(mpc: Any, position: Any) -> FloatArray | None:
    """A measured ``v(k−1)`` as the controller's position (clipped into the position limits),
    the internal model's last state update corrected by ``B (v_measured − v_planned)``.

    Parameters
    ----------
    mpc : MPC
        The controller (its ``_u``, ``_x`` and θ are written).
    position : array_like, shape (m,)
        The measured positions.

    Returns
    -------
    ndarray or None
        The position taken (read-only), or None when a reading is not finite (nothing is
        changed then).

    Raises
    ------
    ValidationError
        A position of the wrong shape.

    Examples
    --------
    >>> from backlash_mpc import HybridMPC, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> hybrid = HybridMPC(model, valve=Valve(0.05, -1.0, 1.0), prediction_horizon=10,
    ...                    control_horizon=2)
    >>> hybrid.reset()
    >>> take_measured_position(hybrid, [0.3]).tolist(), take_measured_position(hybrid, [float("nan")])
    ([0.3], None)
    """
    m = mpc._m
    pos = np.asarray(position, dtype=float)
    if pos.shape != (m,):
        pos = as_vector("position", position, m, finite=False, allow_nan=True)
    if not np.all(np.isfinite(pos)):
        return None
    pos = np.clip(pos, mpc.input_min, mpc.input_max)
    mpc._x += mpc._B @ (pos - mpc._u)  # x̂(k) was advanced with the planned v(k−1)
    pos.flags.writeable = False
    mpc._u = pos
    mpc._theta[mpc._sl_u] = pos
    return pos


class PlayOperator(ValveModel):
    """The play operator of the backlash valves (``d̂_j > 0``) in the prediction (see the
    module's docstring): per move and valve the command and two binaries (variable block
    ``"play"``), the mode rows (row block ``"play"``), θ's ``last_command``, ``gap_up``,
    ``gap_down`` and ``contact``, the convex case's QP, and the hybrid kernels' part.

    The arguments are :class:`~backlash_mpc.HybridMPC`'s (``backlash_estimate`` checked by the
    caller).

    Parameters
    ----------
    backlash_estimate : ndarray, shape (m,)
        ``d̂`` per valve (0: no backlash).
    move_penalty : {"position", "command"}, default "position"
        What the move weight ``R`` penalises on a backlash valve: the position's moves or the
        command's.
    command_rate_max : array_like, shape (m,), optional
        The largest command move per sample (default: none).
    measured_position : bool, default False
        Whether the valves' measured positions come in each step (the gaps are then read from
        them rather than tracked from ``d̂``).
    detect_convex : bool, default True
        Whether to solve the convex case (the gaps ``d̂`` and the valves inside the box
        ``[c_min + d̂, c_max − d̂]``) as a QP.
    regularisation : float, default 1e-7
        The binaries' regularisation, relative to the move Hessian's scale (positive).
    noise_hold : float, default 0
        ``κ`` of the noise hold (:class:`~.noise_hold.NoiseHold`; 0: off).
    noise_hold_std : array_like, shape (p,), optional
        The noise per output for the hold (default: estimated from the measurements).

    Raises
    ------
    ValidationError
        If ``move_penalty`` is not one of those, or ``regularisation`` not positive.
    ValidationTypeError
        If ``measured_position`` is not a bool.

    Examples
    --------
    The hybrid MPC's valve model on a valve with 5 % backlash:

    >>> from backlash_mpc import HybridMPC, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> hybrid = HybridMPC(model, valve=Valve(0.05, -1.0, 1.0), prediction_horizon=10,
    ...                    control_horizon=2)
    >>> play = hybrid.play
    >>> type(play).__name__, play.parameter_blocks(hybrid)
    ('PlayOperator', [('last_command', 1), ('gap_up', 1), ('gap_down', 1), ('contact', 1)])
    >>> play.box  # where the convex case's QP applies
    (array([-0.95]), array([0.95]))
    >>> hybrid.reset()
    >>> step = hybrid.step([0.0], [0.5])
    >>> round(float(step.command[0] - step.intended[0]), 6)  # the command leads by d̂ going up
    0.05
    """

    name = "play"
    #: the noise hold fixes the first move of a valve that passes after a hold at the demands' mean
    fixes_mean_move = True

    def __init__(
        self,
        backlash_estimate: FloatArray,
        move_penalty: str = "position",
        command_rate_max: Any = None,
        measured_position: bool = False,
        detect_convex: bool = True,
        regularisation: float = 1e-7,
        noise_hold: Any = 0.0,
        noise_hold_std: Any = None,
    ) -> None:
        if move_penalty not in MOVE_PENALTIES:
            raise ValidationError("move_penalty", "'position' or 'command'", move_penalty)
        if not isinstance(measured_position, bool):
            raise ValidationTypeError("measured_position", "true or false", measured_position)
        self.move_penalty = move_penalty
        self.backlash_estimate = backlash_estimate
        self.bl = np.flatnonzero(backlash_estimate > 0)
        self.rate_setting = command_rate_max
        self.measured_position = measured_position
        self.uses_position = measured_position  # the simulator passes the valves' position
        self.detect_convex = bool(detect_convex)
        self.reg_rel = as_scalar("regularisation", regularisation, minimum=0.0, strict_minimum=True)
        self.convex: Any = None  # the convex case's QP (an MPC), made by ready()
        self.fast_convex: Any = None  # its compiled step, paired with the hybrid's
        self.box: tuple[FloatArray, FloatArray] = (np.zeros(0), np.zeros(0))  # (set with convex)
        self.box_l: list[tuple[int, float, float]] = []
        self.hold_setting = (noise_hold, noise_hold_std)

    def configure(self, mpc: Any) -> None:
        """The command rate, the largest moves and the big-M constants (and their checks);
        the move weight split between ``Δv`` and the command moves.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Raises
        ------
        ValidationError
            If a backlash valve lacks finite command limits or a finite largest move, if
            ``d̂`` is not below half the command range, or if the command rate is not
            positive.
        """
        m, bl = mpc._m, self.bl
        rate = self.rate_setting
        self.command_rate_max = as_vector(
            "command_rate_max",
            np.inf if rate is None else rate,
            m,
            finite=False,
            minimum=0.0,
            strict_minimum=True,
        )
        # a valve without backlash sends its position: its command rate is its move
        mpc.move_max = np.where(
            self.backlash_estimate > 0, mpc.move_max, np.minimum(mpc.move_max, self.command_rate_max)
        )
        cmin, cmax = mpc.command_min, mpc.command_max
        require_command_limits(self.backlash_estimate, cmin, cmax)
        for j in (int(x) for x in bl):
            if not self.backlash_estimate[j] < (cmax[j] - cmin[j]) / 2:
                raise ValidationError(
                    f"backlash_estimate[{j}]",
                    f"a value < half the command range ({(cmax[j] - cmin[j]) / 2:g})",
                    float(self.backlash_estimate[j]),
                )
        dmax = np.minimum(mpc.move_max, mpc.input_max - mpc.input_min)
        for j in (int(x) for x in bl):
            if not np.isfinite(dmax[j]):
                raise ValidationError(
                    f"move_max[{j}]",
                    "a finite move limit or finite position (input) limits",
                    float(mpc.move_max[j]),
                )
        self.dmax = dmax
        crange = cmax - cmin
        # big-M of the engaged rows: the two gaps' sum (2d̂; with a measured position the gaps
        # vary, bounded by the command range)
        self.bigm = np.where(self.measured_position, crange, 2 * self.backlash_estimate)
        # the largest command move: the position's move and the gap's swing (or the rate limit)
        self.bigc = np.minimum(np.minimum(crange, dmax + self.bigm), self.command_rate_max)
        user_R = mpc.R
        self.R_command = (
            np.where(self.backlash_estimate > 0, user_R, 0.0)
            if self.move_penalty == "command"
            else np.zeros(m)
        )
        self.R_position = user_R - self.R_command  # what the MPC puts on Δv
        self.hold = NoiseHold(*self.hold_setting, mpc._p)
        self.holding = self.has_step_bounds = self.hold.on and len(bl) > 0

    def move_weight(self, mpc: Any) -> FloatArray:
        """The weight on the position's moves (``R`` but where the ``"command"`` penalty moves it
        to the commands).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray, shape (m,)
            The weight per input.
        """
        return self.R_position

    def parameter_blocks(self, mpc: Any) -> list[tuple[str, int]]:
        """The blocks of θ per backlash valve: the last command, the two gaps and the contact.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        list of (str, int)
            ``last_command``, ``gap_up``, ``gap_down`` and ``contact``, each of the number
            of backlash valves.
        """
        nb = len(self.bl)  # c(k−1), γ↑, γ↓ and in contact (0/1) per backlash valve
        return [("last_command", nb), ("gap_up", nb), ("gap_down", nb), ("contact", nb)]

    def var(self, i: int, b: int, which: int) -> int:
        """Index in the full variable vector of move ``i``, backlash valve ``b``: its command
        (``_C``), down (``_DOWN``) or up (``_UP``) binary. Move-major; within a move the valves
        last-first and the down binary before the up one (as the MIQP).

        Parameters
        ----------
        i : int
            The move.
        b : int
            The backlash valve (its index among them).
        which : int
            ``_C`` (0), ``_DOWN`` (1) or ``_UP`` (2).

        Returns
        -------
        int
            The variable's index.
        """
        nb = len(self.bl)
        return self.x0 + (i * nb + nb - 1 - b) * 3 + which

    def variables(self, mpc: Any, qp: Any) -> None:
        """Add the variable block ``"play"``: per move and backlash valve its command and two
        binaries.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        nb, M, m = len(self.bl), mpc.M, mpc._m
        self.x0 = qp.n_variables  # (after the moves and the slacks)
        n = 3 * nb * M
        nth = qp.n_parameters
        G, w = mpc._G, np.tile(mpc.Q, mpc.P)
        diag = 2 * np.einsum("ij,i,ij->j", G, w, G) + 2 * np.tile(self.R_position, M)
        scale = float(max(1e-12, np.max(diag))) if diag.size else 1.0
        self.eps = eps = self.reg_rel * scale
        self.eps_gap = eps  # (moves the choice between modes by ε (2γ)² at most)
        H = np.zeros((n, n))
        f = np.zeros(n)
        lower, upper = np.zeros(n), np.ones(n)
        kind = np.full(n, BINARY, dtype=np.int8)
        nv = x0 = self.x0
        nv += n
        self.c_idx = np.zeros((M, nb), dtype=int)
        # cost rows over all variables: the command moves (with the "command" penalty) and
        # the regularisation ε (c_i − V_i)², which is constant within a mode (±γ engaged, the
        # held gap otherwise), so it moves no optimum within a mode
        Lr, Mr, wr = [], [], []
        for b, j in enumerate(int(x) for x in self.bl):
            col = qp.param("last_command").start + b  # c(k−1) of valve b in θ
            for i in range(M):
                c = self.var(i, b, _C)
                self.c_idx[i, b] = c
                kind[c - x0] = INEQUALITY
                lower[c - x0], upper[c - x0] = mpc.command_min[j], mpc.command_max[j]
                # the terms w (c_i − c_{i−1} [− Δv_i])² (c_{−1} = c(k−1) in θ): the command move
                # (the "command" penalty) and the gap's change Δc_i − Δv_i (the regularisation)
                terms = [(float(self.R_command[j]), False)] if self.R_command[j] > 0 else []
                for weight, less_move in [*terms, (self.eps_gap, True)]:
                    L, Mt = np.zeros(nv), np.zeros(nth)
                    L[c] = 1.0
                    if less_move:
                        L[i * m + j] = -1.0
                    if i == 0:
                        Mt[col] = -1.0
                    else:
                        L[self.var(i - 1, b, _C)] = -1.0
                    Lr.append(L)
                    Mr.append(Mt)
                    wr.append(weight)
                for which in (_DOWN, _UP):
                    k = self.var(i, b, which) - x0
                    H[k, k] = 2 * eps  # ε (x² − x)
                    f[k] = -eps
        self.bin_idx = np.array([k for k in range(x0, x0 + n) if kind[k - x0] == BINARY], dtype=int)
        # the same as plain lists, for the per-step hooks
        self.bin_list = self.bin_idx.tolist()
        self.c_list = [self.c_idx[:, b].tolist() for b in range(nb)]
        self.blj = [int(j) for j in self.bl]
        self.dl = [float(self.backlash_estimate[j]) for j in self.blj]
        self.d_bl = self.backlash_estimate[self.bl]  # d̂ of the backlash valves
        self.gap_max = self.bigm[self.bl] - self.d_bl  # measured mode: |c − v| clipped here
        self.cmin_l = [float(mpc.command_min[j]) for j in self.blj]
        self.cmax_l = [float(mpc.command_max[j]) for j in self.blj]
        self.up0 = [self.var(0, b, _UP) for b in range(nb)]
        self.dn0 = [self.var(0, b, _DOWN) for b in range(nb)]
        qp.add_variables(self.name, lower, upper, kind, H, f)
        if Lr:
            qp.add_cost(np.array(Lr), np.array(Mr), np.array(wr))

    def rows(self, mpc: Any, qp: Any) -> None:
        """Add the row block ``"play"``: the play operator's modes (engaged up, engaged down,
        inside the gap) and the command limits.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        nv = qp.n_variables
        m, M, nb = mpc._m, mpc.M, len(self.bl)
        inf = np.inf
        # (row, kind, valve b): the rows whose bounds are affine in θ
        self.affine_rows: list[tuple[int, str, int]] = []
        rb = RowBuilder(nv)

        def add(coefs: dict[int, float], low: float, high: float, affine: str = "", b: int = -1) -> None:
            row = rb.add(coefs, low, high)
            if affine:
                self.affine_rows.append((row, affine, b))

        for i in range(M):
            for b, j in enumerate(int(x) for x in self.bl):
                c, dn, up = self.var(i, b, _C), self.var(i, b, _DOWN), self.var(i, b, _UP)
                S = {l_ * m + j: -1.0 for l_ in range(i + 1)}  # −(V_i − v(k−1))
                Bm, D, Bc = float(self.bigm[j]), float(self.dmax[j]), float(self.bigc[j])
                add({c: 1.0, **S}, -inf, inf, "gap", b)  # v − γ↓ ≤ c − ΣΔv ≤ v + γ↑
                add({c: 1.0, **S, up: -Bm}, -inf, inf, "up", b)  # ≥ v + γ↑ − B
                add({c: 1.0, **S, dn: Bm}, -inf, inf, "down", b)  # ≤ v − γ↓ + B
                add({i * m + j: 1.0, up: -D}, -inf, 0.0)  # Δv ≤ D δ↑
                add({i * m + j: 1.0, dn: D}, 0.0, inf)  # Δv ≥ −D δ↓
                prev = {self.var(i - 1, b, _C): -1.0} if i else {}
                # Δc ≤ C δ↑ and Δc ≥ −C δ↓: an up move raises the command, a down move lowers
                # it, a hold keeps it
                hi_kind, lo_kind = ("hold_hi", "hold_lo") if i == 0 else ("", "")
                add({c: 1.0, **prev, up: -Bc}, -inf, 0.0 if i else inf, hi_kind, b)
                add({c: 1.0, **prev, dn: Bc}, 0.0 if i else -inf, inf, lo_kind, b)
                add({up: 1.0, dn: 1.0}, -inf, 1.0)
                # once in contact the valve stays so (its command moves only with it), so a
                # hold from contact is that side's mode with a zero move, not a mode of its own
                if i == 0:
                    add({up: 1.0, dn: 1.0}, -inf, inf, "contact", b)  # ≥ in contact now
                else:
                    add(
                        {up: 1.0, dn: 1.0, self.var(i - 1, b, _UP): -1.0, self.var(i - 1, b, _DOWN): -1.0},
                        0.0,
                        inf,
                    )
        del nb
        rb.into(qp, self.name)

    def bound_maps(
        self, mpc: Any, qp: Any, Klo: FloatArray, clo: FloatArray, Khi: FloatArray, chi: FloatArray
    ) -> None:
        """The mode rows' bounds as maps of θ (the last command, the gaps, the contact).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        qp : QPDescription
            The controller's description.
        Klo, Khi : ndarray, shape (n_bounds, n_parameters)
            The bounds' maps of θ (written in place).
        clo, chi : ndarray, shape (n_bounds,)
            The bounds' constants (written in place).
        """
        base = qp.bound_start(self.name)
        u0, c0 = qp.param("u").start, qp.param("last_command").start
        gp0, gm0, contact0 = qp.param("gap_up").start, qp.param("gap_down").start, qp.param("contact").start
        for row, kind, b in self.affine_rows:
            k = base + row
            j = int(self.bl[b])
            u, cp, gp, gm = u0 + j, c0 + b, gp0 + b, gm0 + b
            Bm = float(self.bigm[j])
            if kind == "gap":
                clo[k], Klo[k, u], Klo[k, gm] = 0.0, 1.0, -1.0
                chi[k], Khi[k, u], Khi[k, gp] = 0.0, 1.0, 1.0
            elif kind == "up":
                clo[k], Klo[k, u], Klo[k, gp] = -Bm, 1.0, 1.0
            elif kind == "down":
                chi[k], Khi[k, u], Khi[k, gm] = Bm, 1.0, -1.0
            elif kind == "hold_hi":  # c₀ − C δ↑ ≤ c(k−1)
                chi[k], Khi[k, cp] = 0.0, 1.0
            elif kind == "hold_lo":  # c₀ + C δ↓ ≥ c(k−1)
                clo[k], Klo[k, cp] = 0.0, 1.0
            else:  # contact: δ↑ + δ↓ ≥ 1 when in contact now
                clo[k], Klo[k, contact0 + b] = 0.0, 1.0

    def ready(self, mpc: Any) -> None:
        """The convex case's QP (:func:`..hybrid_plan.convex_qp`; ``None``: it cannot arise).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        """
        self.convex = hybrid_plan.convex_qp(mpc, self)
        if self.holding:
            self.hold.calibrate(mpc, self.blj)

    # --- state -----------------------------------------------------------------------------

    def reset(self, mpc: Any) -> FloatArray:
        """Start again: the gaps ``d̂``, nothing engaged, no last plan.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray
            Empty (the kernel tracks the valve from the command and the position).
        """
        nb = len(self.bl)
        self.xtheta = np.zeros(4 * nb)
        self.hold.reset()
        self.engaged = np.zeros(nb)  # measured mode: +1 up, −1 down, 0 not engaged
        self.seen_up = self.backlash_estimate[self.bl].copy()  # measured mode: each side's gap when
        self.seen_down = self.backlash_estimate[self.bl].copy()  # last engaged there (d̂ before)
        self.v_seen = mpc._u.copy()  # measured mode: the last position read
        self.c_before = mpc._c.copy()  # the command before the last one
        self.last_numpy: tuple[Any, ...] | None = None  # (see last)
        mpc._kernel_out = None
        self.gaps(mpc)
        return np.zeros(0)  # (the kernel tracks the valve from the command and position)

    def gaps(self, mpc: Any) -> None:
        """θ's extras for the step: the model's last command, γ↑ and γ↓ per backlash valve.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        """
        bl, nb = self.bl, len(self.bl)
        v, c = mpc._u[bl], mpc._c[bl]
        out = self.xtheta
        if self.measured_position:
            g = np.clip(c - v, -self.gap_max, self.gap_max)
            eng = self.engaged
            gp = np.where(eng > 0, np.maximum(g, 0.0), np.maximum(self.seen_up, g))
            gm = np.where(eng < 0, np.maximum(-g, 0.0), np.maximum(self.seen_down, -g))
            self.seen_up = np.where(eng > 0, gp, self.seen_up)  # the gap last seen engaged
            self.seen_down = np.where(eng < 0, gm, self.seen_down)
        else:  # (the hot path: plain floats for the few valves)
            ul, cl = mpc._u.tolist(), mpc._c.tolist()
            for b, j in enumerate(self.blj):
                dj, vj = self.dl[b], ul[j]
                cm = min(max(cl[j], vj - dj), vj + dj)
                out[b] = cm
                out[nb + b] = out[2 * nb + b] = dj
                tol = 1e-9 * max(1.0, 2 * dj)
                out[3 * nb + b] = 1.0 if (cm - vj >= dj - tol or cm - vj <= tol - dj) else 0.0
            return
        out[nb : 2 * nb], out[2 * nb : 3 * nb] = gp, gm
        out[:nb] = c = np.clip(c, v - gm, v + gp)  # (c(k−1) unless a readback disagrees)
        tol = 1e-9 * np.maximum(1.0, gp + gm)
        out[3 * nb :] = (c - v >= gp - tol) | (c - v <= -gm + tol)  # in contact on a side

    def parameters(self, mpc: Any) -> FloatArray:
        """This step's part of θ (see :meth:`gaps`).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray
            The last command, the gaps and the contact per backlash valve.
        """
        self.gaps(mpc)
        if self.holding:
            self.hold.decide(mpc._theta, mpc._theta[mpc._sl_y] - mpc._C @ mpc._x)
        return self.xtheta

    def step_bounds(self, mpc: Any, lower: FloatArray, upper: FloatArray) -> None:
        """The noise hold: the first move of each held valve is zero, and (where
        ``fixes_mean_move``) that of one passing the test after a hold the demands' mean.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        lower, upper : ndarray
            The step's bounds (in place).
        """
        for j, move in self.hold.fixed_moves(self.blj):
            if move == 0.0 or self.fixes_mean_move:
                lower[j] = upper[j] = min(max(move, lower[j]), upper[j])

    def take_position(self, mpc: Any, position: Any) -> None:
        """A measured ``v(k−1)``: correct the model's last state update and the engagement.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        position : array_like, shape (m,)
            The measured positions (NaN: not measured this step, ignored).
        """
        pos = take_measured_position(mpc, position)
        if pos is None:
            return
        tol = HOLD_TOLERANCE
        for b, j in enumerate(self.blj):
            moved = pos[j] - self.v_seen[j]
            if moved > tol:
                self.engaged[b] = 1.0
            elif moved < -tol:
                self.engaged[b] = -1.0
            elif (self.engaged[b] > 0 and mpc._c[j] < self.c_before[j] - tol) or (
                self.engaged[b] < 0 and mpc._c[j] > self.c_before[j] + tol
            ):
                self.engaged[b] = 0.0  # the command reversed and the valve did not follow
        self.v_seen = pos.copy()

    def advanced(self, mpc: Any) -> None:
        """Keep the command before the step's (for the engagement of a measured position).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        """
        self.c_before = mpc._c

    def convex_now(self, mpc: Any) -> bool:
        """Whether this step is the convex case (the gaps are ``d̂`` and the valves in the box).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        bool
            Whether it is.
        """
        if self.convex is None:
            return False
        nb = len(self.bl)
        x = self.xtheta
        d = self.d_bl
        if np.any(x[nb : 2 * nb] != d) or np.any(x[2 * nb : 3 * nb] != d):
            return False
        v = mpc._u[self.bl]
        return bool(np.all(v >= self.box[0]) and np.all(v <= self.box[1]))

    def solve(self, mpc: Any) -> tuple[SolveOutcome, FloatArray] | None:
        """The convex case's QP, when this step is the convex case.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        tuple or None
            ``(outcome, Lc θ)`` of the convex case's QP, or None (the mixed-integer problem).
        """
        if self.convex_now(mpc):
            inner = self.convex
            assert inner is not None
            k = mpc._sl_r.stop  # x̂, v(k−1), y, r: the same layout in both
            inner._theta[:k] = mpc._theta[:k]
            f, lower, upper, cres = inner._step_data()
            inner._solver.update(f=f, lower=lower, upper=upper)
            return inner._solver.solve(), cres
        return None

    def regularisation(self, mpc: Any, z: FloatArray) -> float:
        """The binaries' regularisation and the small weight tying each command move to its
        position move, at ``z`` (0 for the convex case's point).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        z : ndarray
            The solution.

        Returns
        -------
        float
            Their value.
        """
        if len(z) != mpc._nv:  # the convex case's QP: none
            return 0.0
        zl = z.tolist()
        reg = 0.0
        for k in self.bin_list:
            reg += zl[k] * zl[k] - zl[k]
        gap = 0.0  # Σ (Δc − Δv)²
        m = mpc._m
        for b, j in enumerate(self.blj):
            prev = float(self.xtheta[b])
            for i, c_at in enumerate(self.c_list[b]):
                c = zl[c_at]
                r = c - prev - zl[i * m + j]
                gap += r * r
                prev = c
        return self.eps * reg + self.eps_gap * gap

    def apply(self, mpc: Any, command: FloatArray, u_new: FloatArray, du: FloatArray, z: FloatArray) -> None:
        """The command and the position from the plan's first move: ``v + Δv ± gap`` on a move
        (within the command limits, then the play operator on it), the last command on a hold.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        command : ndarray, shape (m,)
            The command to send (in place).
        u_new : ndarray, shape (m,)
            The new position (in place).
        du : ndarray, shape (m,)
            The first move (in place).
        z : ndarray
            The solution.
        """
        nb = len(self.bl)
        x = self.xtheta.tolist()
        convex = len(z) != mpc._nv
        self.last_numpy = (mpc._u, self.xtheta.copy(), z, convex)
        mpc._kernel_out = None
        tol = HOLD_TOLERANCE
        ul = mpc._u.tolist()
        for b, j in enumerate(self.blj):
            dv = float(du[j])
            if convex:
                up, down = dv > tol, dv < -tol
            else:
                up = z[self.up0[b]] > 0.5 and dv > tol
                down = z[self.dn0[b]] > 0.5 and dv < -tol
            v_prev, gp, gm = ul[j], x[nb + b], x[2 * nb + b]
            if up or down:
                c = v_prev + dv + gp if up else v_prev + dv - gm
                c = min(max(c, self.cmin_l[b]), self.cmax_l[b])
                command[j] = c
                v = min(max(v_prev, c - gp), c + gm)  # the play operator on what is sent
                u_new[j] = v
                du[j] = v - v_prev
                if self.holding:
                    self.hold.moved(b)
            else:  # a hold is a hold
                du[j] = 0.0
                u_new[j] = v_prev
                command[j] = mpc._c[j]

    def kernel_part(self, mpc: Any) -> KernelPart | None:
        """The hybrid kernel's block (:mod:`~...fast.abi`, ``HYB_*``) and floats; its ``out``
        ends with θ's extras and whether the step was the convex case.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        KernelPart
            The ``"hybrid"`` kernel's part.
        """
        if self.holding:  # (the kernels have no noise hold: the numpy path runs)
            return None
        ints = [0 if self.measured_position else 1, len(self.bin_list)]
        ints += self.blj + self.up0 + self.dn0
        for cs in self.c_list:
            ints += cs
        ints += self.bin_list
        floats = (self.eps_gap, *self.dl, *self.cmin_l, *self.cmax_l)
        nb = len(self.bl)
        return KernelPart("hybrid", tuple(ints), floats, self.eps, self.name, nb, out_tail=4 * nb + 1)

    def prepared(self, mpc: Any, fast: Any) -> None:
        """The convex case's compiled step, paired with the hybrid's.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        fast : object or None
            The hybrid's compiled step (None: not compiled).
        """
        self.fast_convex = None
        inner = self.convex
        if fast is not None and inner is not None:
            from ...fast.layout import pair

            q = inner._compiled_step()
            if q is not None:
                self.fast_convex = pair(fast, q, "hybrid_convex")

    def select_kernel(self, mpc: Any, fast: Any, y: FloatArray) -> Any:
        """The convex case's kernel or the mixed-integer one; with a measured position the
        gaps are worked out here and put into θ (the kernel tracks them only from ``d̂``).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        fast : object or None
            The hybrid's compiled step.
        y : ndarray, shape (p,)
            The step's measurement.

        Returns
        -------
        object or None
            The convex case's compiled step or ``fast`` (None: the numpy path).
        """
        convex = False
        if self.measured_position:  # the gaps from the readback: here, into θ
            self.c_before = mpc._c
            self.gaps(mpc)
            e0 = mpc._sl_extra.start  # (its own block first: a stiction tail's follows)
            mpc._theta[e0 : e0 + len(self.xtheta)] = self.xtheta
            convex = self.convex is not None and self.convex_now(mpc)
        elif self.convex is not None:  # tracked: the gaps are d̂, the box decides
            ul = mpc._u.tolist()
            for j, lo, hi in self.box_l:  # (a loop: a third of all()'s time on a generator)
                if not lo <= ul[j] <= hi:
                    return fast
            convex = True
        return self.fast_convex if convex else fast  # (None: the numpy path)

    def last(self, mpc: Any) -> tuple[Any, ...] | None:
        """The last applied plan: ``(v(k−1), θ's extras, point, convex case)``.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        tuple or None
            That, or None before the first step.
        """
        out = mpc._kernel_out
        if out is None:
            return self.last_numpy
        nz, m = mpc._nv, mpc._m
        if out[-1] > 0.5:  # the convex case: the QP's point
            assert self.convex is not None
            return (mpc._kernel_u_prev, out[nz + 2 * m : -1], out[: self.convex._nv], True)
        return (mpc._kernel_u_prev, out[nz + 2 * m : -1], out[:nz], False)


__all__ = ["MOVE_PENALTIES", "PlayOperator", "take_measured_position"]
