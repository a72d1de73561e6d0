"""The paper's dead-band moves as a valve model (:class:`DeadbandMoves`, the MIQP MPC's): backlash
folded into the MPC's own constraints (the paper's §4).

For every input ``j`` with a backlash estimate ``d̂_j > 0`` and every move ``i < M`` the
move is either zero or at least ``d̂_j`` in magnitude::

    Δu ∈ {0} ∪ [d̂, Δ_max] ∪ [−Δ_max, −d̂]           (Δ_max: move limit, else the input range)

and the command sent to the valve is the compensated one, ``c = u + d̂ (2σ − 1)``, where the
direction ``σ`` is 1 after an upward move, 0 after a downward one and unchanged by a zero
move. The command limits are imposed on ``c`` — this is what lets the controller see the
saturation that defeats a plain inverse. A zero move holds the last command exactly, also
at start-up when no direction is engaged yet (``σ = ½``, no offset).

Three encodings of the same feasible set:

``"compact"`` (the default where it applies; see ``encoding="auto"``)
    Two binaries per move, ``δ1`` (up) and ``δ2`` (down): ``δ1 + δ2 ≤ 1`` and
    ``d̂ δ1 − Δ_max δ2 ≤ Δu ≤ Δ_max δ1 − d̂ δ2`` (the convex hull of the three intervals). No
    direction variables: a zero move sends the command before it, which is within its limits
    already, so only a move's own command needs limits, and its binaries switch them on:
    ``δ1 = 1 ⇒ c_min ≤ u(i) + d̂ ≤ c_max``, ``δ2 = 1 ⇒ c_min ≤ u(i) − d̂ ≤ c_max`` (rows with
    the smallest constant that leaves them redundant when the binary is 0; those the input
    limits imply are left out). Needs finite input limits where a row is needed. The last
    command it holds on a zero move is the one actually sent; the other two encodings assume
    ``c = u + d̂ s`` of the engaged direction ``s``, which the controller keeps true, so they
    differ only after ``reset(u0, command0)`` with a ``command0`` that breaks it. Half the
    variables and under half the rows of ``"tight"``: 4–6× faster on the larger Shell cells.
``"tight"``
    The same two binaries and hull rows, plus two continuous direction flags ``σ_up, σ_down ∈
    [0, 1]`` with the command ``c = u + d̂ (σ_up − σ_down)`` limited at every move:
    ``σ_up ≥ δ1``, ``σ_up ≤ 1 − δ2``, ``σ_down ≥ δ2``, ``σ_down ≤ 1 − δ1``, and each unchanged
    by a zero move (``|σ(i) − σ(i−1)|`` bounded by the move's binaries). Whenever the ``δ`` are
    integral this forces the flags to 0 or 1: (1, 0) after an up move, (0, 1) after a down
    move, (0, 0) before the first move.
``"paper"``
    The paper's one-hot binaries ``δ1`` (up), ``δ2`` (down), ``δ3`` (hold), inequalities
    (10) applied to the moves, ``δ1 + δ2 + δ3 = 1``, and a binary direction ``σ`` chained
    over the moves: four binaries per backlash input per move.

The binaries carry no cost; DAQP needs a positive definite Hessian, so each extra variable
``x`` gets ``ε (x² − x)``. Every one of them is 0 or 1 at an integral point (the direction
flags included, which is why the tight encoding uses two flags rather than one σ that would
be ½ before the first move), so the term is zero there and the optimum over the integer
points does not move; the reported objective subtracts it.

The extra variables are laid out move by move (move 0's first), since DAQP's branch and
bound branches on the first free binary in index order and so settles the early moves, which
matter most, first. Within a move the backlash inputs come last-first and each input's
``δ2`` (down) before its ``δ1`` (up), then the direction variables: on the Shell cases this
order explores 1.5–2.2× fewer nodes than ``δ1, δ2`` in input order (measured; there is no
structural reason for it, and any order gives the same optimum).

``binary_horizon = K < M`` puts binaries on the first ``K`` moves only: the dead band and the
compensated command limits are then enforced on moves ``0 … K−1`` alone, and the later
moves of a backlash input are ordinary continuous moves (input and move limits only). Only
the first move is ever applied, so this trades the accuracy of the far plan for far fewer
binaries (``K = M``, the default, is the exact problem).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import FloatArray, as_int
from ...errors import ValidationError
from ..problem import RowBuilder
from ..solvers import BINARY, EQUALITY, INEQUALITY
from ..tuning import require_command_limits
from .base import KernelPart, ValveModel

ENCODINGS = ("tight", "paper", "compact")
# position of block (0 δ1, 1 δ2, 2 and 3 the direction variables) within an input's four
_BLOCK_POSITION = (1, 0, 2, 3)


def largest_moves(d_hat: Any, move_max: Any, input_min: Any, input_max: Any) -> FloatArray:
    """``Δ_max`` per input: the move limit, else the input range. A backlash input (``d̂ > 0``)
    moves by 0 or at least ``d̂``, so its ``Δ_max`` must be finite and at least ``d̂``; the
    error names the limit that decides (``move_max[j]``, else ``input_max[j]``).

    Parameters
    ----------
    d_hat : array_like, shape (m,)
        The backlash estimate per input (0: no backlash).
    move_max : array_like, shape (m,) or scalar
        The move limits (``inf``: none).
    input_min, input_max : array_like, shape (m,)
        The input limits.

    Returns
    -------
    ndarray, shape (m,)
        ``Δ_max`` per input.

    Raises
    ------
    ValidationError
        If a backlash input's ``Δ_max`` is infinite or smaller than its ``d̂``.

    Examples
    --------
    >>> largest_moves([0.05, 0.0], [np.inf, 0.2], [-1.0, -1.0], [1.0, 1.0])
    array([2. , 0.2])
    >>> largest_moves([0.05], [0.01], [-1.0], [1.0])
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: move_max[0]: expected a largest move of at least ... got 0.01
    """
    d_hat = np.asarray(d_hat, dtype=float)
    move_max = np.broadcast_to(np.asarray(move_max, dtype=float), d_hat.shape)
    span = np.asarray(input_max, dtype=float) - np.asarray(input_min, dtype=float)
    dmax = np.where(np.isfinite(move_max), move_max, span)
    for jj in np.flatnonzero(d_hat > 0):
        j = int(jj)
        field = f"move_max[{j}]" if np.isfinite(move_max[j]) else f"input_max[{j}]"
        if not np.isfinite(dmax[j]):
            raise ValidationError(
                f"move_max[{j}]",
                "a finite move limit or finite input limits for a backlash input",
                float(dmax[j]),
            )
        if dmax[j] < d_hat[j]:
            raise ValidationError(
                field,
                f"a largest move of at least the backlash estimate {d_hat[j]:g} (the MIQP moves a "
                "backlash valve by 0 or at least that)",
                float(dmax[j]),
            )
    return dmax


class DeadbandMoves(ValveModel):
    """The dead-band moves of the backlash inputs (``d̂_j > 0``), in one of the encodings of
    the module's docstring: the binaries' variable block and rows (``"deadband"``), the
    engaged direction in θ (``engaged_up``, ``engaged_down``; not in the compact encoding),
    the first move's binaries deciding the command, and the standard kernel's backlash part
    (all encodings but the paper's, whose start-up rows are not affine in θ).

    Parameters
    ----------
    backlash_estimate : ndarray, shape (m,)
        ``d̂`` per input (checked by the caller; 0: no backlash).
    encoding : {"auto", "tight", "paper", "compact"}, default "auto"
        The binaries' encoding; ``"auto"`` is decided when the limits are known
        (``"compact"`` where it applies, else ``"tight"``; the attribute ``encoding`` then
        holds the choice).
    regularisation : float, default 1e-7
        The binaries' regularisation ``ε (x² − x)``, relative to the largest diagonal entry
        of the move Hessian.
    binary_horizon : int or None, default None
        The moves that get binaries (None: all ``M``).

    Raises
    ------
    ValidationError
        If ``encoding`` is not one of those.

    Examples
    --------
    The MIQP MPC's valve model on a valve with 5 % backlash: going up, the command leads the
    intended position by ``d̂``.

    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> settings = MPCSettings(prediction_horizon=10, control_horizon=2, input_min=[-1.0],
    ...                        input_max=[1.0], command_min=[-1.0], command_max=[1.0])
    >>> moves = DeadbandMoves(np.array([0.05]))
    >>> mpc = MPC(model, settings, valve_model=moves)
    >>> moves.encoding, moves.binary_horizon
    ('compact', 2)
    >>> mpc.reset()
    >>> step = mpc.step([0.0], [0.5])
    >>> round(float(step.command[0] - step.intended[0]), 6)
    0.05
    """

    name = "deadband"

    def __init__(
        self,
        backlash_estimate: FloatArray,
        encoding: str = "auto",
        regularisation: float = 1e-7,
        binary_horizon: int | None = None,
    ) -> None:
        if encoding not in (*ENCODINGS, "auto"):
            raise ValidationError("encoding", f"one of {(*ENCODINGS, 'auto')}", encoding)
        self.encoding = encoding
        self.backlash_estimate = backlash_estimate
        self.bl = np.flatnonzero(backlash_estimate > 0)
        self.reg_rel = float(regularisation)
        self.binary_horizon_setting = binary_horizon
        self.binary_horizon = 0
        # (the class's, as the instance's own: MPC.step reads it every step with a measured
        # position, and Python 3.11 specialises only the load of an instance's attribute)
        self.uses_position = False

    # --- building -------------------------------------------------------------------------

    def compact_applies(self, mpc: Any) -> bool:
        """The compact encoding needs a finite input limit wherever a compensated command
        limit is tighter than it (its big-M rows are sized by the input limits).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        bool
            Whether the compact encoding applies.
        """
        for j in self.bl:
            d = float(self.backlash_estimate[j])
            for offset in (d, -d):
                if mpc.command_max[j] - offset < mpc.input_max[j] and not np.isfinite(mpc.input_max[j]):
                    return False
                if mpc.command_min[j] - offset > mpc.input_min[j] and not np.isfinite(mpc.input_min[j]):
                    return False
        return True

    def configure(self, mpc: Any) -> None:
        """Check the command limits a backlash input needs and decide an ``"auto"`` encoding.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Raises
        ------
        ValidationError
            If a backlash input lacks finite command limits.
        """
        require_command_limits(self.backlash_estimate, mpc.command_min, mpc.command_max)
        if self.encoding == "auto":  # the limits are known now
            self.encoding = "compact" if self.compact_applies(mpc) else "tight"

    def parameter_blocks(self, mpc: Any) -> list[tuple[str, int]]:
        """The engaged direction's blocks of θ (none in the compact encoding).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        list of (str, int)
            ``[("engaged_up", nb), ("engaged_down", nb)]`` over the ``nb`` backlash inputs, or
            ``[]``.
        """
        if self.encoding == "compact":
            return []  # its rows do not depend on the engaged direction
        nb = len(self.bl)  # s_up and s_down per backlash input
        return [("engaged_up", nb), ("engaged_down", nb)]

    def variables(self, mpc: Any, qp: Any) -> None:
        """Add the binaries' variable block (``"deadband"``), regularised by ``ε (x² − x)``.

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        K = self.binary_horizon_setting
        self.binary_horizon = mpc.M if K is None else as_int("binary_horizon", K, minimum=1, maximum=mpc.M)
        nb, K = len(self.bl), self.binary_horizon
        # paper: δ1, δ2, δ3, σ; tight: δ1, δ2, σ_up, σ_down; compact: δ1, δ2
        self.nblocks = 2 if self.encoding == "compact" else 4
        per = nb * K
        n = self.nblocks * per
        hz = self.moves_hessian_scale(mpc)
        eps = np.full(n, self.reg_rel * hz)
        kind = np.full(n, BINARY, dtype=np.int8)
        if self.encoding == "tight":
            kind[2 :: self.nblocks] = INEQUALITY  # σ_up continuous in [0, 1]
            kind[3 :: self.nblocks] = INEQUALITY  # σ_down continuous in [0, 1]
        self.eps0 = float(self.reg_rel * hz)
        self.x0 = qp.add_variables(self.name, np.zeros(n), np.ones(n), kind, np.diag(2 * eps), -eps).start

    @staticmethod
    def moves_hessian_scale(mpc: Any) -> float:
        """The largest diagonal entry of the move Hessian (computed as the MPC does).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        float
            That entry (at least 1e-12; 1 without moves).
        """
        G = mpc._G
        w = np.tile(mpc.Q, mpc.P)
        diag = 2 * np.einsum("ij,i,ij->j", G, w, G) + 2 * np.tile(mpc.R, mpc.M)
        return float(max(1e-12, np.max(diag))) if diag.size else 1.0

    def var(self, block: int, i: int, b: int) -> int:
        """Index of block (0 δ1, 1 δ2, then paper: 2 δ3, 3 σ; tight: 2 σ_up, 3 σ_down) for
        move i and backlash input b (move-major; within a move, inputs last-first, δ2 before δ1).

        Parameters
        ----------
        block : int
            The block (0 δ1, 1 δ2, 2 and 3 the direction variables).
        i : int
            The move.
        b : int
            The backlash input (its index among them).

        Returns
        -------
        int
            The variable's index in ``z``.
        """
        nb = len(self.bl)
        return self.x0 + (i * nb + nb - 1 - b) * self.nblocks + _BLOCK_POSITION[block]

    def sigma(self, i: int, b: int) -> int:
        """σ of the paper encoding; σ_up of the tight one.

        Parameters
        ----------
        i : int
            The move.
        b : int
            The backlash input (its index among them).

        Returns
        -------
        int
            The variable's index in ``z``.
        """
        return self.var(3 if self.encoding == "paper" else 2, i, b)

    def rows(self, mpc: Any, qp: Any) -> None:
        """Add the dead-band rows (``"deadband"``): each move 0 or at least ``d̂``, the direction
        chain and the command limits of the encoding.

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        nv = qp.n_variables
        m, K = mpc._m, self.binary_horizon
        dmax = largest_moves(self.backlash_estimate, mpc.move_max, mpc.input_min, mpc.input_max)
        inf = np.inf
        self.chain_rows: list[tuple[int, int, int, str]] = []  # (row, i=0 only, b, which)
        self.cmd_rows: list[tuple[int, int, int]] = []  # (row, i, b)
        self.compact_rows: list[tuple[int, int, str, float]] = []  # (row, j, side, constant)

        rb = RowBuilder(nv)
        add = rb.add

        for i in range(K):
            for b, j_np in enumerate(self.bl):
                j = int(j_np)
                du = i * m + j
                d = float(self.backlash_estimate[j])
                Dmax = float(dmax[j])
                Dmin = -Dmax
                d1, d2 = self.var(0, i, b), self.var(1, i, b)
                if self.encoding == "compact":
                    add({du: 1.0, d1: -d, d2: Dmax}, 0.0, inf)  # Δu ≥ d δ1 − Δmax δ2
                    add({du: 1.0, d1: -Dmax, d2: d}, -inf, 0.0)  # Δu ≤ Δmax δ1 − d δ2
                    add({d1: 1.0, d2: 1.0}, -inf, 1.0)
                    self.compact_command_rows(mpc, add, i, b, j, d1, d2)
                    continue
                sg = self.sigma(i, b)
                if self.encoding == "tight":
                    add({du: 1.0, d1: -d, d2: Dmax}, 0.0, inf)  # Δu ≥ d δ1 − Δmax δ2
                    add({du: 1.0, d1: -Dmax, d2: d}, -inf, 0.0)  # Δu ≤ Δmax δ1 − d δ2
                    add({d1: 1.0, d2: 1.0}, -inf, 1.0)
                    sd = self.var(3, i, b)
                    add({sg: 1.0, d1: -1.0}, 0.0, inf)  # σ_up ≥ δ1
                    add({sg: 1.0, d2: 1.0}, -inf, 1.0)  # σ_up ≤ 1 − δ2
                    add({sd: 1.0, d2: -1.0}, 0.0, inf)  # σ_down ≥ δ2
                    add({sd: 1.0, d1: 1.0}, -inf, 1.0)  # σ_down ≤ 1 − δ1
                    if i == 0:  # unchanged on a zero move, from the engaged state (s_up, s_down)
                        rows_0 = [
                            (add({sg: 1.0, d1: -1.0}, -inf, 0.0), "up"),  # σ_up − δ1 ≤ s_up
                            (add({sg: -1.0, d2: -1.0}, -inf, 0.0), "-up"),  # −σ_up − δ2 ≤ −s_up
                            (add({sd: 1.0, d2: -1.0}, -inf, 0.0), "down"),  # σ_down − δ2 ≤ s_down
                            (add({sd: -1.0, d1: -1.0}, -inf, 0.0), "-down"),  # −σ_down − δ1 ≤ −s_down
                        ]
                        self.chain_rows += [(r, 0, b, which) for r, which in rows_0]
                    else:
                        sp, sdp = self.sigma(i - 1, b), self.var(3, i - 1, b)
                        add({sg: 1.0, sp: -1.0, d1: -1.0}, -inf, 0.0)
                        add({sp: 1.0, sg: -1.0, d2: -1.0}, -inf, 0.0)
                        add({sd: 1.0, sdp: -1.0, d2: -1.0}, -inf, 0.0)
                        add({sdp: 1.0, sd: -1.0, d1: -1.0}, -inf, 0.0)
                else:
                    d3 = self.var(2, i, b)
                    # the paper's (10), applied to the move Δu
                    add({du: 1.0, d1: Dmin - d}, Dmin, inf)  # Δu − d ≥ (Δmin − d)(1 − δ1)
                    add({du: 1.0, d1: -(Dmax - d)}, -inf, d)  # Δu − d ≤ (Δmax − d) δ1
                    add({du: 1.0, d2: -(Dmin + d)}, -d, inf)  # Δu + d ≥ (Δmin + d) δ2
                    add({du: 1.0, d2: Dmax + d}, -inf, Dmax)  # Δu + d ≤ (Δmax + d)(1 − δ2)
                    add({du: 1.0, d3: Dmin}, Dmin, inf)  # Δu ≥ Δmin (1 − δ3)
                    add({du: 1.0, d3: Dmax}, -inf, Dmax)  # Δu ≤ Δmax (1 − δ3)
                    add({d1: 1.0, d2: 1.0, d3: 1.0}, 1.0, 1.0, EQUALITY)
                    add({sg: 1.0, d1: -1.0}, 0.0, inf)  # σ ≥ δ1
                    add({sg: 1.0, d2: 1.0}, -inf, 1.0)  # σ ≤ 1 − δ2
                    if i == 0:  # −(1 − δ3) ≤ σ(0) − s ≤ 1 − δ3, bounds set per step
                        r1 = add({sg: 1.0, d3: -1.0}, -inf, inf)
                        r2 = add({sg: 1.0, d3: 1.0}, -inf, inf)
                        self.chain_rows += [(r1, 0, b, "paper_low"), (r2, 0, b, "paper_high")]
                    else:
                        sp = self.sigma(i - 1, b)
                        add({sg: 1.0, sp: -1.0, d3: -1.0}, -1.0, inf)
                        add({sg: 1.0, sp: -1.0, d3: 1.0}, -inf, 1.0)
                # command limits on c = u_prev + T_i z + d (2σ − 1) (paper) or
                # u_prev + T_i z + d (σ_up − σ_down) (tight); bounds set per step
                coefs = {l_ * m + j: 1.0 for l_ in range(i + 1)}
                if self.encoding == "tight":
                    coefs[sg] = d
                    coefs[self.var(3, i, b)] = -d
                else:
                    coefs[sg] = 2 * d
                r = add(coefs, -inf, inf)
                self.cmd_rows.append((r, i, b))
        rb.into(qp, self.name)
        # per step: the first move's binaries decide the command and the direction
        first = self.x0  # the first move's extras come first
        self.first_slice = slice(first, first + self.nblocks * len(self.bl))
        self.first_moves = [
            (
                b,
                int(j),
                self.var(0, 0, b) - first,
                self.var(1, 0, b) - first,
                float(self.backlash_estimate[j]),
            )
            for b, j in enumerate(self.bl)
        ]

    def compact_command_rows(self, mpc: Any, add: Any, i: int, b: int, j: int, d1: int, d2: int) -> None:
        """The command limits of the compact encoding, on ``u(i) = u_prev + Σ_{l≤i} Δu(l)``.

        An up move sends ``u(i) + d̂``, a down move ``u(i) − d̂``, and a zero move the command
        before it (within its limits already, by induction from the one applied last). So each
        move's binaries switch on the limits of its own command:
        ``δ1 = 1 ⇒ c_min − d̂ ≤ u(i) ≤ c_max − d̂`` and ``δ2 = 1 ⇒ c_min + d̂ ≤ u(i) ≤ c_max + d̂``,
        written with the smallest constant that makes a row redundant when its binary is 0
        (the input limits bound ``u(i)``); rows the input limits imply are left out.

        Parameters
        ----------
        mpc : MPC
            The controller.
        add : callable
            Writes a row (:meth:`~..problem.RowBuilder.add`).
        i : int
            The move.
        b : int
            The backlash input (its index among them).
        j : int
            The input.
        d1, d2 : int
            The indices of the move's up and down binaries.

        Raises
        ------
        ValidationError
            If a row is needed on a side whose input limit is infinite.
        """
        m = mpc._m
        d = float(self.backlash_estimate[j])
        umin, umax = float(mpc.input_min[j]), float(mpc.input_max[j])
        cmin, cmax = float(mpc.command_min[j]), float(mpc.command_max[j])
        T = {l_ * m + j: 1.0 for l_ in range(i + 1)}
        for delta, offset in ((d1, d), (d2, -d)):  # command = u(i) + offset when delta = 1
            hi, lo = cmax - offset, cmin - offset  # the limits on u(i) then
            if hi < umax:  # u(i) + big δ ≤ hi + big, with big = umax − hi (redundant at δ = 0)
                if not np.isfinite(umax):
                    raise ValidationError(
                        f"input_max[{j}]",
                        "a finite input limit for the compact encoding (or use encoding 'tight')",
                        umax,
                    )
                big = umax - hi
                r = add({**T, delta: big}, -np.inf, np.inf)
                self.compact_rows.append((r, j, "hi", hi + big))
            if lo > umin:  # u(i) − big δ ≥ lo − big, with big = lo − umin
                if not np.isfinite(umin):
                    raise ValidationError(
                        f"input_min[{j}]",
                        "a finite input limit for the compact encoding (or use encoding 'tight')",
                        umin,
                    )
                big = lo - umin
                r = add({**T, delta: -big}, -np.inf, np.inf)
                self.compact_rows.append((r, j, "lo", lo - big))

    def bound_maps(
        self, mpc: Any, qp: Any, Klo: FloatArray, clo: FloatArray, Khi: FloatArray, chi: FloatArray
    ) -> None:
        """The dead-band rows' bounds as maps of θ (the engaged direction, the last position).

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        Klo, Khi : ndarray, shape (n_bounds, n_parameters)
            The bounds' maps of θ (written in place).
        clo, chi : ndarray, shape (n_bounds,)
            The bounds' constants (written in place).
        """
        base = qp.bound_start(self.name)
        nb = len(self.bl)
        # + b: s_up of backlash input b; + nb + b: s_down (not in θ in the compact encoding)
        s_col = qp.param("engaged_up").start if self.encoding != "compact" else -1
        u_col = qp.param("u").start  # + j: u_prev[j]
        inf = np.inf
        self.paper_start_rows: list[tuple[int, int]] = []
        for row, _i, b, which in self.chain_rows:
            k = base + row
            if which == "up":  # σ_up − δ1 ≤ s_up
                chi[k], Khi[k, s_col + b] = 0.0, 1.0
            elif which == "-up":  # −σ_up − δ2 ≤ −s_up
                chi[k], Khi[k, s_col + b] = 0.0, -1.0
            elif which == "down":  # σ_down − δ2 ≤ s_down
                chi[k], Khi[k, s_col + nb + b] = 0.0, 1.0
            elif which == "-down":  # −σ_down − δ1 ≤ −s_down
                chi[k], Khi[k, s_col + nb + b] = 0.0, -1.0
            elif which == "paper_low":  # σ − δ3 ≥ s − 1 (s = s_up once engaged)
                clo[k], Klo[k, s_col + b] = -1.0, 1.0
                chi[k] = inf
                self.paper_start_rows.append((k, b))
            else:  # σ + δ3 ≤ s + 1
                clo[k] = -inf
                chi[k], Khi[k, s_col + b] = 1.0, 1.0
                self.paper_start_rows.append((k, b))
        for row, j, side, const in self.compact_rows:  # T_i z ± big δ ≤ const − u_prev (or ≥)
            k = base + row
            if side == "hi":
                chi[k], Khi[k, u_col + j] = const, -1.0
            else:
                clo[k], Klo[k, u_col + j] = const, -1.0
        for row, _i, b in self.cmd_rows:  # c_min − u + d ≤ T_i z + 2dσ ≤ c_max − u + d (paper)
            j = int(self.bl[b])
            d = float(self.backlash_estimate[j]) if self.encoding == "paper" else 0.0  # tight: no + d
            k = base + row
            clo[k], Klo[k, u_col + j] = mpc.command_min[j] + d, -1.0
            chi[k], Khi[k, u_col + j] = mpc.command_max[j] + d, -1.0
        self.has_step_bounds = bool(self.paper_start_rows)  # the per-step bounds below

    # --- per step ---------------------------------------------------------------------------

    def reset(self, mpc: Any) -> FloatArray:
        """Start again: no engaged direction (the valve centred in its dead band).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray
            ``[s_up; s_down]`` per backlash input, zeros.
        """
        # engaged direction per backlash input: [s_up; s_down], both 0 before the first move
        # (the valve sits centred in its dead band); the compiled kernel holds it
        return np.zeros(2 * len(self.bl))

    def parameters(self, mpc: Any) -> FloatArray:
        """The engaged direction, this step's part of θ.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray
            ``[s_up; s_down]`` per backlash input.
        """
        return mpc._sud

    def step_bounds(self, mpc: Any, lower: FloatArray, upper: FloatArray) -> None:
        """The paper encoding at start-up: the first direction free on a zero move.

        Parameters
        ----------
        mpc : MPC
            The controller.
        lower, upper : ndarray
            The step's bounds of ``[z; A z]`` (in place).
        """
        # paper encoding at start-up: σ(0) free on a zero move (not affine in s)
        nb, sud = len(self.bl), mpc._sud
        for k, b in self.paper_start_rows:
            if sud[b] == 0.0 and sud[nb + b] == 0.0:
                lower[k], upper[k] = -np.inf, np.inf

    def regularisation(self, mpc: Any, z: FloatArray) -> float:
        """The binaries' regularisation ``Σ ε (x² − x)`` at ``z``.

        Parameters
        ----------
        mpc : MPC
            The controller.
        z : ndarray
            The solution.

        Returns
        -------
        float
            Its value (0 at binary points).
        """
        x = z[self.x0 :]
        return self.eps0 * float(x @ (x - 1.0))  # Σ ε (x² − x) over the extras, one ε for all

    def apply(self, mpc: Any, command: FloatArray, u_new: FloatArray, du: FloatArray, z: FloatArray) -> None:
        """The command from the first move's binaries: ``u + d̂`` up, ``u − d̂`` down, the last
        command (and an exact hold) on a zero move; updates the engaged direction.

        Parameters
        ----------
        mpc : MPC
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
        # (the step applies what follows: the engaged direction is updated in place)
        sud, nb = mpc._sud, len(self.bl)
        zf = z[self.first_slice].tolist()  # the first move's extras, as floats
        for b, j, up, down, d in self.first_moves:
            if zf[up] > 0.5:
                command[j] = u_new[j] + d
                sud[b], sud[nb + b] = 1.0, 0.0
            elif zf[down] > 0.5:
                command[j] = u_new[j] - d
                sud[b], sud[nb + b] = 0.0, 1.0
            else:  # zero move: hold exactly
                u_new[j] = mpc._u[j]
                du[j] = 0.0
                command[j] = mpc._c[j]

    def kernel_part(self, mpc: Any) -> KernelPart | None:
        """The standard kernel's backlash part (:mod:`~...fast.abi`): the inputs, then the
        first move's up and down binaries; each input's ``d̂``.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        KernelPart or None
            The part; None with per-step bounds (the paper encoding).
        """
        if self.has_step_bounds:
            return None
        first = self.first_slice.start
        bl = self.first_moves
        ints = [j for _b, j, _u, _d, _dv in bl] + [first + up for _b, _j, up, _d, _dv in bl]
        ints += [first + dn for _b, _j, _u, dn, _dv in bl]
        floats = tuple(dv for _b, _j, _u, _d, dv in bl)
        return KernelPart("mpc", tuple(ints), floats, self.eps0, self.name, len(bl))


__all__ = ["ENCODINGS", "DeadbandMoves", "largest_moves"]
