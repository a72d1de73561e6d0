"""The MPC's plan evaluated the plain way: the internal model simulated step by step over the
horizon, and the cost summed term by term, with no condensed matrix. The tests check the
condensed QP (:mod:`.condense`) against these."""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_matrix, as_vector
from .base import outputs_of
from .solvers import QPProblem


def predict(mpc: Any, moves: Any, measurement: Any) -> tuple[FloatArray, FloatArray]:
    """Simulate the internal model directly over the horizon for given moves.

    Returns ``(y_pred, u_pred)`` of shapes (P, p) and (P, m): ``ŷ(k+j|k)`` for
    ``j = 1 … P`` (with the output bias) and ``u(k+j−1)``. Used to check the
    condensed QP against the cost computed by plain simulation. The bias is the DMC one,
    ``y − C x̂`` of the state as it stands (with ``estimator = "kalman"``, pass
    ``C x̂ + d̂`` after the filter's update to get the filter's prediction).

    Parameters
    ----------
    mpc : MPC
        The controller (its model, horizons and current state are read, not changed).
    moves : array_like, shape (M, m)
        The planned moves ``Δu(k) … Δu(k+M−1)``, in input units.
    measurement : array_like, shape (p,)
        The measured outputs ``y(k)``.

    Returns
    -------
    y_pred : ndarray, shape (P, p)
        The predicted outputs.
    u_pred : ndarray, shape (P, m)
        The intended positions over the horizon.

    Raises
    ------
    ValidationError
        ``moves`` or ``measurement`` of the wrong shape.

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=5))
    >>> mpc.reset()
    >>> y_pred, u_pred = predict(mpc, [[0.1]], [0.0])  # one move of 0.1, held
    >>> y_pred[:, 0].round(4).tolist(), u_pred[:, 0].tolist()
    ([0.0, 0.019, 0.0363, 0.0518, 0.0659], [0.1, 0.1, 0.1, 0.1, 0.1])
    """
    mv = as_matrix("moves", moves, (mpc.M, mpc._m))
    y = as_vector("measurement", measurement, mpc._p)
    x = mpc._x.copy()
    b = y - mpc._C @ x
    u = mpc._u.copy()
    ys = np.zeros((mpc.P, mpc._p))
    us = np.zeros((mpc.P, mpc._m))
    for j in range(mpc.P):
        if j < mpc.M:
            u = u + mv[j]
        us[j] = u
        x = mpc._A @ x + mpc._B @ u
        ys[j] = mpc._C @ x + b
    return ys, us


def cost(mpc: Any, moves: Any, measurement: Any, setpoint: Any = None, slack: Any = None) -> float:
    """The cost ``J`` of a plan, computed by plain simulation (no condensed matrices).

    Parameters
    ----------
    mpc : MPC
        The controller.
    moves : array_like, shape (M, m)
        The planned moves, in input units.
    measurement : array_like, shape (p,)
        The measured outputs.
    setpoint : array_like, shape (p,), optional
        Default the controller's setpoint.
    slack : array_like, optional
        The soft limits' slacks, one per soft-limited output; default none.

    Returns
    -------
    float
        ``J``: tracking, move, resting-value, terminal and slack terms.

    Raises
    ------
    ValidationError
        An argument of the wrong shape.

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=5))
    >>> mpc.reset()
    >>> round(cost(mpc, [[0.1]], [0.0], [0.5]), 4)
    1.0867
    """
    mv = as_matrix("moves", moves, (mpc.M, mpc._m))
    r = mpc.default_setpoint if setpoint is None else as_vector("setpoint", setpoint, mpc._p)
    ys, us = predict(mpc, mv, measurement)
    J = float(np.sum(mpc.Q_samples * (ys - r) ** 2))
    J += mpc._vm.plan_cost(mpc, ys, r, as_vector("measurement", measurement, mpc._p))
    J += float(np.sum(mpc.R * mv**2))
    J += float(np.sum(mpc.S_moves * (us[: mpc.M] - mpc.irv) ** 2))
    if np.any(mpc.Qf != 0):
        x = mpc._x.copy()
        for j in range(mpc.P):
            x = mpc._A @ x + mpc._B @ us[j]
        e = x - mpc._Xss @ us[-1]
        J += float(e @ mpc.Qf @ e)
    if slack is not None:
        eps = as_vector("slack", slack, len(mpc._soft_outputs))
        J += mpc.rho1 * float(np.sum(eps)) + mpc.rho2 * float(eps @ eps)
    return J


def current_problem(mpc: Any, measurement: Any, setpoint: Any = None) -> tuple[QPProblem, float]:
    """The QP ``mpc``'s next step would solve, and the constant ``c`` such that
    ``½zᵀHz + fᵀz + c`` is the cost ``J`` (before regularisation of binaries); the
    controller's state is left as it was.

    Parameters
    ----------
    mpc : MPC
        The controller.
    measurement : Measurement or array_like, shape (p,)
        What the next step would be given.
    setpoint : array_like, shape (p,), optional
        Default the controller's setpoint.

    Returns
    -------
    problem : QPProblem
        The QP over the decision vector ``z`` (moves, slacks, a controller's extras).
    constant : float
        ``c``.

    Raises
    ------
    ValidationError
        ``measurement`` or ``setpoint`` of the wrong shape.

    Examples
    --------
    The condensed QP's cost of a plan equals the plain one:

    >>> import numpy as np
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(model, MPCSettings(prediction_horizon=5))
    >>> mpc.reset()
    >>> qp, c = current_problem(mpc, [0.0], [0.5])
    >>> z = np.array([0.1])
    >>> round(float(0.5 * z @ qp.H @ z + qp.f @ z + c), 4), round(cost(mpc, [[0.1]], [0.0], [0.5]), 4)
    (1.0867, 1.0867)
    """
    y = as_vector("measurement", outputs_of(measurement), mpc._p)
    r = mpc.default_setpoint if setpoint is None else as_vector("setpoint", setpoint, mpc._p)
    est = mpc.estimator
    x0, snap = mpc._x.copy(), est.snapshot()  # the corrected estimate, without keeping it
    mpc._fill_theta(est.correct(mpc._x, y), r)
    f, lower, upper, cres = mpc._step_data()
    mpc._x[:] = x0
    est.restore(snap)
    A, kind = mpc._problem.A.copy(), mpc._problem.kind.copy()
    return QPProblem(mpc._H.copy(), f.copy(), A, lower.copy(), upper.copy(), kind), float(cres @ cres)
