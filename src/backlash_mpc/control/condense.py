"""Condensing: the model and the tuning turned into the QP's matrices and the per-step map.

Pure functions of arrays (no controller state), used by :class:`~.mpc.MPC` at construction:

* :func:`reachable_states`: the states the inputs can move (the rest never matter);
* :func:`check_memory`: refuses a problem too large for ``MPCSettings.memory_limit``;
* :func:`prediction`: the stacked responses ``x̂(k+j|k) = Aʲ x̂ + S_j u(k−1) + Σ S_{j−i} Δu(k+i)``
  and their output maps (:class:`Prediction`);
* :func:`parameter_layout`: the slices of the parameter vector θ the step is affine in;
* :func:`condense_cost`: the weighted residual blocks ``r = L z + M θ`` summed into the
  Hessian, the linear map and a factor of the constant;
* :func:`step_map`: the affine bounds and the linear term stacked into one matrix ``K``
  with ``v = K θ`` every step.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .._validation import FloatArray, as_scalar
from ..errors import ModelError, ValidationError


def reachable_states(A: FloatArray, B: FloatArray) -> np.ndarray:
    """Indices of the states structurally reachable from the inputs.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        The state matrix.
    B : ndarray, shape (n, m)
        The input matrix.

    Returns
    -------
    ndarray of int
        The states an input moves, directly or through ``A`` (by the sparsity pattern, not
        the values' rank).

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.9, 0.0, 0.0], [0.1, 0.8, 0.0], [0.0, 0.0, 0.5]])
    >>> reachable_states(A, np.array([[1.0], [0.0], [0.0]]))
    array([0, 1])
    """
    reached = np.any(B != 0, axis=1)
    while True:
        new = reached | np.any(A[:, reached] != 0, axis=1)
        if np.array_equal(new, reached):
            return np.flatnonzero(reached)
        reached = new


@dataclass(frozen=True)
class Prediction:
    """The condensed prediction over ``P`` samples with ``M`` moves of ``m`` inputs.

    ``Phi`` (P n × n), ``Gu`` (P n × m) and ``Gz`` (P n × M m) stack the states' responses
    to x̂, to the last input and to the moves; ``CPhi``, ``CGu`` and ``G`` are the outputs'.
    ``AP``/``SP``/``GzP`` are the rows at ``P``, ``ANt``/``SNt``/``GzNt`` at the terminal step;
    ``T`` maps the moves to the cumulated moves ``Σ_{l ≤ i} Δu(l)``; ``Xss`` is
    ``(I − A)⁻¹ B`` (zeros when not needed).

    Made by :func:`prediction`.

    Parameters
    ----------
    Phi : ndarray, shape (P n, n)
        The states' responses to the state estimate, ``Aʲ`` for ``j = 1 … P``.
    Gu : ndarray, shape (P n, m)
        Their responses to the last input, ``S_j = Σ_{l<j} Aˡ B``.
    Gz : ndarray, shape (P n, M m)
        Their responses to the moves.
    CPhi, CGu, G : ndarray
        The same for the outputs (``C`` applied per sample).
    AP, SP, GzP : ndarray
        The rows of ``Phi``, ``Gu`` and ``Gz`` at sample ``P``.
    ANt, SNt, GzNt : ndarray
        The rows at the terminal step.
    T : ndarray, shape (M m, M m)
        The map from the moves to the cumulated moves.
    Xss : ndarray, shape (n, m)
        ``(I − A)⁻¹ B``, the steady state per unit input (zeros when not computed).

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), 3, 2, 3, True)
    >>> pred.G  # the output over 3 samples, per move
    array([[2. , 0. ],
           [3. , 2. ],
           [3.5, 3. ]])
    >>> pred.Xss
    array([[2.]])
    """

    Phi: np.ndarray
    Gu: np.ndarray
    Gz: np.ndarray
    CPhi: np.ndarray
    CGu: np.ndarray
    G: np.ndarray
    AP: np.ndarray
    SP: np.ndarray
    GzP: np.ndarray
    ANt: np.ndarray
    SNt: np.ndarray
    GzNt: np.ndarray
    T: np.ndarray
    Xss: np.ndarray


def _size(nbytes: float) -> str:
    for unit, size in (("TiB", 2.0**40), ("GiB", 2.0**30), ("MiB", 2.0**20)):
        if nbytes >= size:
            return f"{nbytes / size:.3g} {unit}"
    return f"{nbytes / 1024:.3g} KiB"


def check_memory(P: int, M: int, n: int, m: int, p: int, limit: Any) -> None:
    """Refuse, before allocating, a problem whose condensed matrices (float64) would need
    more than ``limit`` bytes: the state powers and step responses ((2P+1)(n² + n m)), Gz
    (P n × M m), the block-diagonal output map of :func:`prediction` (P p × P n, twice:
    numpy's kron builds it through a temporary of its size), the output predictions
    (P p × (n + m + M m)) and the parameter map (P p × (n + 2p + 2m)).

    Parameters
    ----------
    P, M : int
        The prediction and control horizons (samples).
    n, m, p : int
        The numbers of states, inputs and outputs.
    limit : float
        The memory limit in bytes (positive; ``inf`` for none).

    Raises
    ------
    ValidationError
        If the problem would need more than ``limit`` bytes (naming the sizes and the need),
        or if ``limit`` is not a positive number.

    Examples
    --------
    >>> check_memory(100, 10, 4, 1, 1, 2**30)  # fits in 1 GiB: nothing happens
    >>> check_memory(10_000, 10, 50, 5, 5, 2**30)
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: prediction_horizon: ... would need about 373 GiB, got 10000
    """
    lim = as_scalar("memory_limit", limit, minimum=0.0, strict_minimum=True, finite=False)
    terms = (
        (2 * P + 1) * (n * n + n * m)
        + P * n * M * m
        + 2 * (P * p) * (P * n)
        + P * p * (n + m + M * m)
        + P * p * (n + 2 * p + 2 * m)
    )
    need = 8.0 * float(terms)
    if need > lim:
        raise ValidationError(
            "prediction_horizon",
            f"a problem that fits in the memory limit of {_size(lim)} (settings.memory_limit); "
            f"P = {P}, M = {M} with {n} states, {m} inputs and {p} outputs would need about "
            f"{_size(need)}",
            P,
        )


#: How many predictions :func:`prediction` keeps, and their largest total size (bytes).
PREDICTION_CACHE_SIZE = 8
PREDICTION_CACHE_BYTES = 64 * 2**20

_predictions: OrderedDict[tuple[Any, ...], Prediction] = OrderedDict()
_predictions_lock = threading.Lock()


def _prediction_key(
    A: FloatArray, B: FloatArray, C: FloatArray, P: int, M: int, terminal_step: int, steady_state: bool
) -> tuple[Any, ...]:
    """Everything :func:`prediction`'s result depends on: the three matrices' shapes and
    bytes (as float64, C order) and the four scalars."""
    mats = [np.ascontiguousarray(X, dtype=np.float64) for X in (A, B, C)]
    return (
        *(X.shape for X in mats),
        *(X.tobytes() for X in mats),
        int(P),
        int(M),
        int(terminal_step),
        bool(steady_state),
    )


def _nbytes(pr: Prediction) -> int:
    return sum(getattr(pr, f.name).nbytes for f in fields(pr))


def prediction(
    A: FloatArray, B: FloatArray, C: FloatArray, P: int, M: int, terminal_step: int, steady_state: bool
) -> Prediction:
    """The condensed prediction of ``x(k+1) = A x(k) + B u(k)``, ``y = C x`` over ``P``
    samples with ``M`` moves.

    The last :data:`PREDICTION_CACHE_SIZE` predictions (at most
    :data:`PREDICTION_CACHE_BYTES` in all) are kept, keyed on the matrices' shapes and
    bytes and on the four scalars: a study's controllers on one plant model and horizon
    (whatever their weights and valves) share one, computed once. Its arrays are read-only.

    Parameters
    ----------
    A, B, C : ndarray
        The model's matrices, shapes (n, n), (n, m), (p, n).
    P, M : int
        The prediction and control horizons (samples, ``M ≤ P``).
    terminal_step : int
        The sample of the terminal rows (``1 ≤ terminal_step ≤ P``).
    steady_state : bool
        Whether to compute ``Xss = (I − A)⁻¹ B`` (a terminal weight or constraint needs it).

    Returns
    -------
    Prediction
        The stacked responses and their output maps.

    Raises
    ------
    ModelError
        If ``steady_state`` is asked for a model with an integrator (``I − A`` singular).

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), 2, 1, 2, False)
    >>> pred.Phi, pred.Gz
    (array([[0.5 ],
           [0.25]]), array([[1. ],
           [1.5]]))
    >>> prediction(np.eye(1), np.ones((1, 1)), np.eye(1), 2, 1, 2, True)
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ModelError: ... needs a model without integrators (I − A singular)
    """
    key = _prediction_key(A, B, C, P, M, terminal_step, steady_state)
    with _predictions_lock:
        kept = _predictions.get(key)
        if kept is not None:
            _predictions.move_to_end(key)
            return kept
    pr = _compute_prediction(A, B, C, P, M, terminal_step, steady_state)
    for f in fields(pr):
        getattr(pr, f.name).flags.writeable = False
    size = _nbytes(pr)
    if size <= PREDICTION_CACHE_BYTES:
        with _predictions_lock:
            _predictions[key] = pr
            total = sum(_nbytes(p) for p in _predictions.values())
            while len(_predictions) > PREDICTION_CACHE_SIZE or total > PREDICTION_CACHE_BYTES:
                _, old = _predictions.popitem(last=False)
                total -= _nbytes(old)
    return pr


def _compute_prediction(
    A: FloatArray, B: FloatArray, C: FloatArray, P: int, M: int, terminal_step: int, steady_state: bool
) -> Prediction:
    """:func:`prediction` computed (not looked up)."""
    n, m = B.shape
    powers = [np.eye(n)]
    for _ in range(P):
        powers.append(A @ powers[-1])
    S = [np.zeros((n, m))]  # S_j = Σ_{l<j} A^l B
    for j in range(1, P + 1):
        S.append(S[-1] + powers[j - 1] @ B)
    Phi = np.vstack([powers[j] for j in range(1, P + 1)])  # (P n, n)
    Gu = np.vstack([S[j] for j in range(1, P + 1)])  # (P n, m)
    Gz = np.zeros((P * n, M * m))
    for j in range(1, P + 1):
        for i in range(min(j, M)):
            Gz[(j - 1) * n : j * n, i * m : (i + 1) * m] = S[j - i]
    Cbar = np.kron(np.eye(P), C)
    Nt = terminal_step
    if steady_state:
        try:
            Xss = np.linalg.solve(np.eye(n) - A, B)
        except np.linalg.LinAlgError:
            raise ModelError(
                "a terminal weight or constraint needs a model without integrators (I − A singular)"
            ) from None
    else:
        Xss = np.zeros((n, m))
    return Prediction(
        Phi=Phi,
        Gu=Gu,
        Gz=Gz,
        CPhi=Cbar @ Phi,
        CGu=Cbar @ Gu,
        G=Cbar @ Gz,  # (P p, M m): output response to the moves
        AP=powers[P],
        SP=S[P],
        GzP=Gz[(P - 1) * n :, :],
        ANt=powers[Nt],
        SNt=S[Nt],
        GzNt=Gz[(Nt - 1) * n : Nt * n, :],
        T=np.kron(np.tril(np.ones((M, M))), np.eye(m)),
        Xss=Xss,
    )


def parameter_layout(sizes: list[tuple[str, int]]) -> dict[str, slice]:
    """Consecutive slices of θ for the named parts, in order.

    Parameters
    ----------
    sizes : list of (str, int)
        The parts' names and sizes.

    Returns
    -------
    dict of str to slice
        Each part's span of θ.

    Examples
    --------
    >>> parameter_layout([("x", 2), ("u", 1), ("one", 1)])
    {'x': slice(0, 2, None), 'u': slice(2, 3, None), 'one': slice(3, 4, None)}
    """
    out: dict[str, slice] = {}
    pos = 0
    for name, size in sizes:
        out[name] = slice(pos, pos + size)
        pos += size
    return out


def condense_cost(
    blocks: list[tuple[FloatArray, FloatArray, FloatArray]],
    terminal: tuple[FloatArray, FloatArray] | None,
    Qf: FloatArray,
    nz: int,
    nth: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``Σ rᵀ W r`` over residual blocks ``r = L z + Mθ θ`` with diagonal weights ``w``, plus
    the terminal ``‖Lf z + Mf θ‖²_{Qf}``, as ``½ zᵀ Hz z + θᵀ Fzᵀ z + ‖Lc θ‖²``.

    Parameters
    ----------
    blocks : list of (L, Mth, w)
        Residual blocks: ``L`` (k, nz), ``Mth`` (k, nth), the weights ``w`` (k,).
    terminal : (Lf, Mf) or None
        The terminal residual's factors, or None for no terminal weight.
    Qf : ndarray
        The terminal weight (symmetric positive semidefinite; unused without ``terminal``).
    nz : int
        The number of variables.
    nth : int
        The size of θ.

    Returns
    -------
    tuple of ndarray
        ``(Hz, Fz, Lc)``; ``Hz`` carries a little curvature (1e-10 of its largest diagonal
        entry) so that it stays positive definite when a move weight is zero; ``Lc`` has at
        most ``nth`` rows.

    Examples
    --------
    One variable tracking θ₀ with weight 1: ``(z − θ₀)² = ½ z (2) z − 2 θ₀ z + θ₀²``.

    >>> import numpy as np
    >>> Hz, Fz, Lc = condense_cost([(np.eye(1), -np.eye(1), np.ones(1))], None, np.zeros((0, 0)), 1, 1)
    >>> Hz.round(6), Fz, Lc
    (array([[2.]]), array([[-2.]]), array([[-1.]]))
    """
    Hz = np.zeros((nz, nz))
    Fz = np.zeros((nz, nth))
    const_rows: list[FloatArray] = []  # rows of Lc: the cost's constant is ‖Lc θ‖²
    for L, Mth, w in blocks:
        WL = w[:, None] * L
        Hz += 2 * L.T @ WL
        Fz += 2 * WL.T @ Mth
        const_rows.append(np.sqrt(w)[:, None] * Mth)
    if terminal is not None:
        Lf, Mf = terminal
        Hz += 2 * Lf.T @ Qf @ Lf
        Fz += 2 * Lf.T @ Qf @ Mf
        lam, V = np.linalg.eigh(Qf)
        const_rows.append(np.sqrt(np.maximum(lam, 0.0))[:, None] * (V.T @ Mf))
    Lc = np.vstack(const_rows)
    Hz += 1e-10 * np.eye(nz) * max(1.0, float(np.max(np.abs(np.diag(Hz)))) if nz else 1.0)
    return Hz, Fz, _compact_rows(Lc, nth)


def _compact_rows(Lc: FloatArray, nth: int) -> FloatArray:
    """The same ``Lcᵀ Lc`` without zero rows and with at most ``nth`` rows."""
    Lc = Lc[np.any(Lc != 0, axis=1)]
    return np.linalg.qr(Lc).R if Lc.shape[0] > nth else Lc


def add_residuals(
    H: FloatArray,
    F: FloatArray,
    Lc: FloatArray,
    residuals: tuple[tuple[FloatArray, FloatArray, FloatArray], ...],
) -> FloatArray:
    """Add cost terms ``Σ w (L z + Mθ θ)²`` over the full variable vector to ``H`` and ``F``
    (in place) and to the constant's factor.

    Parameters
    ----------
    H : ndarray, shape (nv, nv)
        The Hessian (changed in place).
    F : ndarray, shape (nv, nth)
        The linear term's map of θ (changed in place).
    Lc : ndarray, shape (k, nth)
        The factor of the cost's constant ``‖Lc θ‖²`` so far.
    residuals : tuple of (L, Mth, w)
        The terms: ``L`` (r, nv), ``Mth`` (r, nth), the weights ``w`` (r,).

    Returns
    -------
    ndarray
        The new factor of the constant (at most ``nth`` rows).

    Examples
    --------
    >>> import numpy as np
    >>> H, F = np.zeros((1, 1)), np.zeros((1, 2))
    >>> add_residuals(H, F, np.zeros((0, 2)), ((np.eye(1), np.array([[-1.0, 0.0]]), np.array([2.0])),))
    array([[-1.41421356,  0.        ]])
    >>> H, F
    (array([[4.]]), array([[-4.,  0.]]))
    """
    rows = [Lc]
    for L, Mth, w in residuals:
        WL = w[:, None] * L
        H += 2 * L.T @ WL
        F += 2 * WL.T @ Mth
        rows.append(np.sqrt(w)[:, None] * Mth)
    return _compact_rows(np.vstack(rows), F.shape[1])


def step_map(
    F: FloatArray,
    bounds: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    Lc: FloatArray,
    one: int,
    x: slice,
    b: slice,
    C: FloatArray,
) -> FloatArray:
    """``K`` such that ``K θ = [f; lower; upper; Lc θ]`` for the affine bounds
    ``lower = clo + Klo θ``, ``upper = chi + Khi θ`` (``bounds = (Klo, clo, Khi, chi)``; the
    ``K`` arrays are changed in place).

    A finite constant goes into the column of θ's constant 1; an infinite one (a side
    without a limit) becomes the row's only entry, so the product is exactly ±inf there
    (inf × 1, every other entry 0 × finite). θ carries the measurement ``y`` where the
    output bias ``b = y − C x̂`` enters: the substitution is folded in.

    Parameters
    ----------
    F : ndarray, shape (nv, nth)
        The linear term's map of θ.
    bounds : tuple of ndarray
        ``(Klo, clo, Khi, chi)``: the bounds' maps (nb, nth) and constants (nb,).
    Lc : ndarray, shape (k, nth)
        The factor of the cost's constant.
    one : int
        The index of θ's constant 1.
    x, b : slice
        The spans of the state estimate and of the output bias in θ.
    C : ndarray, shape (p, n)
        The output matrix.

    Returns
    -------
    ndarray, shape (nv + 2 nb + k, nth)
        ``K`` (C-contiguous).

    Examples
    --------
    θ = (x̂, y, 1): a linear term ``f = b = y − x̂`` and the bounds ``−inf ≤ · ≤ 2 − x̂``:

    >>> import numpy as np
    >>> F = np.array([[0.0, 1.0, 0.0]])
    >>> Klo, Khi = np.zeros((1, 3)), np.array([[-1.0, 0.0, 0.0]])
    >>> K = step_map(F, (Klo, np.array([-np.inf]), Khi, np.array([2.0])), np.zeros((0, 3)),
    ...              2, slice(0, 1), slice(1, 2), np.eye(1))
    >>> K @ np.array([0.5, 3.0, 1.0])
    array([ 2.5, -inf,  1.5])
    """
    Klo, clo, Khi, chi = bounds
    for K, c in ((Klo, clo), (Khi, chi)):
        inf = ~np.isfinite(c)
        K[inf] = 0.0
        K[:, one] += c
    K = np.vstack([F, Klo, Khi, Lc])
    K[:, x] -= K[:, b] @ C
    return np.ascontiguousarray(K)


def soft_limit_rows(
    G: FloatArray,
    soft_outputs: np.ndarray,
    output_min: FloatArray,
    output_max: FloatArray,
    P: int,
    p: int,
    nv: int,
) -> list[tuple[float, int, np.ndarray, FloatArray]]:
    """The rows of the soft output limits over ``nv`` variables (the moves first, then one
    slack per soft-limited output): per limited side ``(side, output, prediction rows, A)``
    with ``A z = G_j z − side·ε``.

    Predictions that no move can change (inside the dead time) are left out: constraining
    them would only fix the slack and let the rest of the horizon sit above the limit.

    Parameters
    ----------
    G : ndarray, shape (P p, nz)
        The outputs' response to the moves.
    soft_outputs : ndarray of int
        The outputs with soft limits, in the slacks' order.
    output_min, output_max : ndarray, shape (p,)
        The output limits (``∓inf``: no limit on that side).
    P : int
        The prediction horizon.
    p : int
        The number of outputs.
    nv : int
        The number of variables the rows span.

    Returns
    -------
    list of (float, int, ndarray, ndarray)
        Per limited side: the side (+1 upper, −1 lower), the output, its prediction rows
        of ``G`` and the rows ``A`` (len(rows), nv).

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), 3, 2, 3, False)
    >>> [(side, out, rows) for side, out, rows, _ in soft_limit_rows(
    ...     pred.G, np.array([0]), np.array([-np.inf]), np.array([1.0]), 3, 1, 3)]
    [(1.0, 0, array([0, 1, 2]))]
    """
    nz = G.shape[1]
    out = []
    for k_s, i in enumerate(soft_outputs):
        for side, finite in ((1.0, np.isfinite(output_max[i])), (-1.0, np.isfinite(output_min[i]))):
            if not finite:
                continue
            idx = np.arange(P) * p + i
            idx = idx[np.any(np.abs(G[idx]) > 1e-12 * max(1.0, float(np.abs(G).max())), axis=1)]
            if len(idx) == 0:
                continue
            Ar = np.zeros((len(idx), nv))
            Ar[:, :nz] = G[idx]
            Ar[:, nz + k_s] = -side
            out.append((side, int(i), idx, Ar))
    return out


def terminal_rows(
    terminal: str, Q: FloatArray, C: FloatArray, Xss: FloatArray, GzNt: Any, m: int, M: int, n: int, nv: int
) -> tuple[FloatArray, np.ndarray]:
    """The terminal equality's rows over ``nv`` variables: the steady state of the final input
    at the setpoint on the tracked outputs (``"output"``), or ``x̂(k+N) = x_ss`` (``"state"``);
    and the tracked outputs (empty unless ``"output"``).

    Parameters
    ----------
    terminal : {"output", "state", "none"}
        The terminal constraint.
    Q : ndarray, shape (p,)
        The output weights (the tracked outputs are those weighted).
    C : ndarray, shape (p, n)
        The output matrix.
    Xss : ndarray, shape (n, m)
        ``(I − A)⁻¹ B``.
    GzNt : ndarray, shape (n, M m)
        The states' response to the moves at the terminal step.
    m, M, n : int
        The numbers of inputs, moves and states.
    nv : int
        The number of variables the rows span.

    Returns
    -------
    At : ndarray
        The rows (k, nv).
    tracked : ndarray of int
        The tracked outputs.

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), 3, 2, 3, True)
    >>> terminal_rows("output", np.ones(1), np.array([[2.0]]), pred.Xss, pred.GzNt, 1, 2, 1, 3)
    (array([[4., 4., 0.]]), array([0]))
    """
    nz = M * m
    last = np.kron(np.ones((1, M)), np.eye(m))
    tracked = np.zeros(0, dtype=int)
    if terminal == "output":
        tracked = np.flatnonzero(Q > 0)
        At = np.zeros((len(tracked), nv))
        At[:, :nz] = (C @ Xss @ last)[tracked]
    elif terminal == "state":
        At = np.zeros((n, nv))
        At[:, :nz] = GzNt - Xss @ last
    else:
        At = np.zeros((0, nv))
    return At, tracked


def soft_limit_bounds(
    bounds: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    soft_rows: list[tuple[slice, float, int, np.ndarray]],
    output_min: FloatArray,
    output_max: FloatArray,
    free: tuple[FloatArray, FloatArray],
    lay: dict[str, slice],
    nv: int,
) -> None:
    """The soft limits' bounds as affine maps of θ, into ``bounds = (Klo, clo, Khi, chi)``:
    ``y_max − ŷ₀`` (upper side) or ``y_min − ŷ₀`` (lower side), with the free response
    ``ŷ₀ = CΦ x + CG_u u + b`` (``free = (CΦ, CG_u)``).

    Parameters
    ----------
    bounds : tuple of ndarray
        ``(Klo, clo, Khi, chi)``, written in place.
    soft_rows : list of (slice, float, int, ndarray)
        Per soft limit: its rows among the constraint rows, the side, the output and its
        prediction rows.
    output_min, output_max : ndarray, shape (p,)
        The output limits.
    free : tuple of ndarray
        ``(CΦ, CG_u)`` of the :class:`Prediction`.
    lay : dict of str to slice
        θ's layout (with ``"x"``, ``"u"`` and ``"b"``).
    nv : int
        The number of variables (the rows' bounds come after the variables').

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), 3, 2, 3, False)
    >>> lay = parameter_layout([("x", 1), ("u", 1), ("b", 1), ("r", 1), ("one", 1)])
    >>> Klo, Khi = np.zeros((6, 5)), np.zeros((6, 5))
    >>> clo, chi = np.full(6, -np.inf), np.full(6, np.inf)
    >>> soft_limit_bounds((Klo, clo, Khi, chi), [(slice(0, 3), 1.0, 0, np.arange(3))],
    ...                   np.array([-np.inf]), np.array([1.0]), (pred.CPhi, pred.CGu), lay, 3)
    >>> Khi[3:], chi[3:]
    (array([[-1.  , -2.  , -1.  ,  0.  ,  0.  ],
           [-0.5 , -3.  , -1.  ,  0.  ,  0.  ],
           [-0.25, -3.5 , -1.  ,  0.  ,  0.  ]]), array([1., 1., 1.]))
    """
    Klo, clo, Khi, chi = bounds
    CPhi, CGu = free
    ux = np.arange(lay["u"].start, lay["u"].stop)
    for rsl, side, out, idx in soft_rows:
        rows = np.arange(nv + rsl.start, nv + rsl.stop)
        K, c = (Khi, chi) if side > 0 else (Klo, clo)
        c[rows] = output_max[out] if side > 0 else output_min[out]
        K[rows, lay["x"]] = -CPhi[idx]
        K[np.ix_(rows, ux)] = -CGu[idx]
        K[rows, lay["b"].start + out] = -1.0


def terminal_bounds(
    terminal: str,
    tracked: np.ndarray,
    C: FloatArray,
    Xss: FloatArray,
    pred: Prediction,
    lay: dict[str, slice],
) -> FloatArray:
    """The terminal equality's right-hand side as a map of θ (both bounds): ``r − b −
    C x_ss(u)`` on the tracked outputs (``"output"``), else ``−(A^N x̂ + (S^N − X_ss) u)``.

    Parameters
    ----------
    terminal : {"output", "state"}
        The terminal constraint.
    tracked : ndarray of int
        The tracked outputs (from :func:`terminal_rows`).
    C : ndarray, shape (p, n)
        The output matrix.
    Xss : ndarray, shape (n, m)
        ``(I − A)⁻¹ B``.
    pred : Prediction
        The condensed prediction.
    lay : dict of str to slice
        θ's layout (with ``"x"``, ``"u"``, ``"b"``, ``"r"`` and ``"one"`` last).

    Returns
    -------
    ndarray
        The map (rows, size of θ).

    Examples
    --------
    >>> import numpy as np
    >>> pred = prediction(np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]]), 3, 2, 3, True)
    >>> lay = parameter_layout([("x", 1), ("u", 1), ("b", 1), ("r", 1), ("one", 1)])
    >>> terminal_bounds("output", np.array([0]), np.array([[2.0]]), pred.Xss, pred, lay)
    array([[ 0., -4., -1.,  1.,  0.]])
    """
    ux = np.arange(lay["u"].start, lay["u"].stop)
    rs, bs = lay["r"], lay["b"]
    if terminal == "output":
        Kt = np.zeros((len(tracked), lay["one"].stop))
        Kt[np.arange(len(tracked)), rs.start + tracked] = 1.0
        Kt[np.arange(len(tracked)), bs.start + tracked] = -1.0
        Kt[:, ux] = -(C @ Xss)[tracked]
        return Kt
    Kt = np.zeros((pred.ANt.shape[0], lay["one"].stop))
    Kt[:, lay["x"]] = -pred.ANt
    Kt[:, ux] = -(pred.SNt - Xss)
    return Kt


__all__ = [
    "Prediction",
    "condense_cost",
    "parameter_layout",
    "prediction",
    "reachable_states",
    "soft_limit_bounds",
    "soft_limit_rows",
    "step_map",
    "terminal_bounds",
    "terminal_rows",
]
