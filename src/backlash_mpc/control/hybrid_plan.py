"""The hybrid MPC's parts outside its step: the convex case's QP, and the last plan and the
cost of a plan as the tests and figures read them (:class:`~.hybrid.HybridMPC`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_matrix
from ..errors import ValidationError
from .mpc import MPC

HOLD_TOLERANCE = 1e-9  # position moves at most this large are holds


def convex_qp(self: Any, play: Any) -> MPC | None:
    """The convex case's QP of hybrid MPC ``self`` with valve model ``play``
    (:class:`~.valve_models.play.PlayOperator`): the standard MPC with each backlash valve's
    position limits tightened to ``[c_min + d̂, c_max − d̂]`` (``None`` where the case cannot
    arise); sets the valve model's ``box``.

    ``self`` is the :class:`~.hybrid.HybridMPC` (its methods call these functions).

    Parameters
    ----------
    play : PlayOperator
        Its valve model.

    Returns
    -------
    MPC or None
        The convex case's MPC, or None where the case cannot arise (no backlash valve, no
        convex detection, the ``"command"`` move penalty, a command rate limit, or limits
        that leave no room inside ``d̂``).

    Examples
    --------
    >>> from backlash_mpc import TransferMatrix, Valve
    >>> from backlash_mpc.control.hybrid import HybridMPC
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> hybrid = HybridMPC(model, valve=Valve(0.05, -1.0, 1.0), prediction_horizon=10,
    ...                    control_horizon=2)
    >>> inner = convex_qp(hybrid, hybrid.play)  # (the hybrid has made one already)
    >>> inner.input_min, inner.input_max  # [−1, 1] tightened by the 5 % backlash
    (array([-0.95]), array([0.95]))
    """
    if (
        not play.detect_convex
        or play.move_penalty != "position"
        or np.any(np.isfinite(play.command_rate_max))
        or play.holding
    ):
        return None
    if not len(play.bl):
        return None
    bl, d = play.bl, play.backlash_estimate
    lo, hi = self.input_min.copy(), self.input_max.copy()
    lo[bl] = np.maximum(lo[bl], self.command_min[bl] + d[bl])
    hi[bl] = np.minimum(hi[bl], self.command_max[bl] - d[bl])
    if np.any(lo >= hi):
        return None
    box = (self.command_min[bl] + d[bl], self.command_max[bl] - d[bl])
    play.box = box
    play.box_l = [(int(j), float(a), float(b)) for j, a, b in zip(bl, *box, strict=True)]
    s = self.settings.replace(
        input_min=lo,
        input_max=hi,
        move_max=self.move_max,
        command_min=self.command_min,
        command_max=self.command_max,
    )
    inner = MPC(self.model, s)  # (the same model and estimator: the same θ up to r)
    k = self._sl_r.stop
    if inner._sl_r.stop != k or inner._theta.shape[0] - 1 != k or not np.array_equal(inner._AB, self._AB):
        return None  # (never seen: a model the two would realise differently)
    return inner


def last_plan(self: Any, play: Any) -> tuple[FloatArray, FloatArray]:
    """The last applied step's plan: predicted positions and commands, each (M, m).

    From the mixed-integer solution, the commands are its ``c_i``; from the convex
    case's QP, the inverse ``v ± d̂`` on each planned move's sign (held within 1e-9).

    ``self`` is the :class:`~.hybrid.HybridMPC` (its methods call these functions).

    Parameters
    ----------
    play : PlayOperator
        Its valve model.

    Returns
    -------
    positions, commands : ndarray, shape (M, m)
        The plan's predicted valve positions and the commands that produce them.

    Raises
    ------
    ValidationError
        If no step has applied a plan yet.

    Examples
    --------
    >>> from backlash_mpc import TransferMatrix, Valve
    >>> from backlash_mpc.control.hybrid import HybridMPC
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> hybrid = HybridMPC(model, valve=Valve(0.05, -1.0, 1.0), prediction_horizon=10,
    ...                    control_horizon=2)
    >>> hybrid.reset()
    >>> _ = hybrid.step([0.0], [0.5])
    >>> positions, commands = last_plan(hybrid, hybrid.play)
    >>> (commands - positions).round(6)  # opening: the command leads by d̂, then closing
    array([[ 0.05],
           [-0.05]])
    """
    last = play.last(self)
    if last is None:
        raise ValidationError("last_plan", "a step that applied a plan first", None)
    v0, xt, z, convex = last
    m, M, nb = self._m, self.M, len(play.bl)
    moves = z[: M * m].reshape(M, m)
    pos = v0 + np.cumsum(moves, axis=0)
    cmd = pos.copy()
    for b, j in enumerate(int(x) for x in play.bl):
        if not convex:
            cmd[:, j] = z[play.c_idx[:, b]]
            continue
        c = xt[b]
        for i in range(M):
            if moves[i, j] > HOLD_TOLERANCE:
                c = pos[i, j] + xt[nb + b]
            elif moves[i, j] < -HOLD_TOLERANCE:
                c = pos[i, j] - xt[2 * nb + b]
            cmd[i, j] = c
    return pos, cmd


def plan_cost(
    self: Any, play: Any, moves: Any, commands: Any, measurement: Any, setpoint: Any = None, slack: Any = None
) -> float:
    """The hybrid's cost ``J`` of a plan (position moves and commands, each (M, m)) by
    plain simulation: :meth:`MPC.cost` with ``R`` on the moves it penalises, plus ``R``
    on the backlash valves' command moves with the ``"command"`` penalty.

    ``self`` is the :class:`~.hybrid.HybridMPC` (its methods call these functions).

    Parameters
    ----------
    play : PlayOperator
        Its valve model.
    moves : array_like, shape (M, m)
        The plan's position moves.
    commands : array_like, shape (M, m)
        The plan's commands.
    measurement : array_like, shape (p,)
        The measurement the plan starts from.
    setpoint : array_like, shape (p,), optional
        The setpoint (default: the controller's).
    slack : array_like, optional
        The soft limits' slacks (default: none).

    Returns
    -------
    float
        The cost ``J``.

    Raises
    ------
    ValidationError
        If ``moves`` or ``commands`` is not an (M, m) array of numbers.

    Examples
    --------
    >>> from backlash_mpc import TransferMatrix, Valve
    >>> from backlash_mpc.control.hybrid import HybridMPC
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> hybrid = HybridMPC(model, valve=Valve(0.05, -1.0, 1.0), prediction_horizon=10,
    ...                    control_horizon=2)
    >>> hybrid.reset()
    >>> plan_cost(hybrid, hybrid.play, [[0.0], [0.0]], [[0.0], [0.0]], [0.0], [0.5]) > 0
    True
    """
    mv = as_matrix("moves", moves, (self.M, self._m))
    cm = as_matrix("commands", commands, (self.M, self._m))
    J = self.cost(mv, measurement, setpoint, slack)
    J -= float(np.sum(play.R_command * mv**2))
    dc = np.diff(np.vstack([self._c, cm]), axis=0)
    return J + float(np.sum(play.R_command * dc**2))
