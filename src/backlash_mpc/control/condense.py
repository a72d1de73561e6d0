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

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_scalar
from ..errors import ModelError, ValidationError


def reachable_states(A: FloatArray, B: FloatArray) -> np.ndarray:
    """Indices of states structurally reachable from the inputs."""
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
    (P p × (n + m + M m)) and the parameter map (P p × (n + 2p + 2m))."""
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


def prediction(
    A: FloatArray, B: FloatArray, C: FloatArray, P: int, M: int, terminal_step: int, steady_state: bool
) -> Prediction:
    """The condensed prediction; ``steady_state``: compute ``Xss`` (a terminal weight or
    constraint needs it, and refuses a model with an integrator)."""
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
    """Consecutive slices of θ for the named parts, in order."""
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

    Returns ``(Hz, Fz, Lc)``; ``Hz`` carries a little curvature on the moves so that it stays
    positive definite when a move weight is zero; ``Lc`` has at most ``nth`` rows.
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
    (in place) and to the constant's factor; returns the new factor."""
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
    them would only fix the slack and let the rest of the horizon sit above the limit."""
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
    and the tracked outputs (empty unless ``"output"``)."""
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
    ``ŷ₀ = CΦ x + CG_u u + b`` (``free = (CΦ, CG_u)``)."""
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
    C x_ss(u)`` on the tracked outputs (``"output"``), else ``−(A^N x̂ + (S^N − X_ss) u)``."""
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
