"""Estimating valve backlash or stiction from recorded data (``docs/design.md``, "Identification").

Both methods fit a valve model by a *profile over a grid* of its parameters, with the
nuisance parameters that enter linearly fitted by least squares at every grid point:

- **With the position** (a positioner's readback ``v``): the valve model driven by the
  recorded command ``c`` must reproduce ``v`` up to a constant readback offset. The valve's
  unknown initial position is profiled out over five points of its band.
- **From the outputs only**: the plant's linear model driven by the valve model's position
  must reproduce the measured outputs, through a one-step predictor (a steady-state Kalman
  filter with an integrating disturbance on each output, so that an unmeasured step
  disturbance, at the start or later, is tracked rather than fitted by the valve). The
  predictor's unknown initial state (the plant's state and the output biases) is fitted by
  least squares; the valve's initial position is profiled out as above; the disturbance's
  size relative to the noise (one number) is chosen from a short list by the smallest
  prediction error, the outputs are weighted by their residual spread.

The interval of each parameter is the profile-likelihood interval: every grid point whose
sum of squared (weighted) residuals is within the 95 % F-test bound of the best,
``SSE ≤ SSE_min · (1 + F(0.95; 1, L − k) / (L − k))`` (``L`` residuals, ``k`` fitted
parameters), widened to the next grid value on either side. An interval that reaches the
top of the grid means the data bound the parameter from below only: the valve is then
reported as not identifiable, never with a number.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg
from threadpoolctl import threadpool_limits

from .._validation import FloatArray
from ..errors import ModelError, ValidationError
from ..plant.models import LinearModel
from .valve_profile import (
    INITIAL_GAPS,
    LEVEL,
    MIN_SAMPLES,
    VALVE_MODELS,
    FitDiagnostics,
    ValveEstimate,
    _Bank,
    _bank,
    _coarse_ratios,
    _grid,
    _project,
    _refine,
    _slip_bank,
    _summarise,
    _threshold,
    _top,
    _unidentifiable,
    _walk_bank,
    command_reversals,
    correlation_time,
    valve_positions,
)

__all__ = [
    "LEVEL",
    "VALVE_MODELS",
    "FitDiagnostics",
    "ValveEstimate",
    "command_reversals",
    "correlation_time",
    "fit_from_outputs",
    "fit_from_position",
    "valve_positions",
]

#: Output-disturbance to noise variance ratios tried by the output-based fit.
DISTURBANCE_RATIOS = (0.0, 1e-3, 1e-2, 1e-1, 1.0, 10.0)

#: Rounds of walks along the stiction fit's slip patterns (``valve_profile._walk_bank``),
#: stopped early when a round finds nothing better; and the walked candidates kept per
#: valve and round (the best with the other valves at their best).
WALK_ROUNDS = 3
WALK_KEEP = 100

#: The draws of the bootstrap that tells whether a record shows stiction at all
#: (:func:`_stiction_p_value`), and their seed (the same record gives the same answer).
STICTION_DRAWS = 199
STICTION_SEED = 20260


# --- the profile fit -----------------------------------------------------------------------------


def _stiction_p_value(
    rest: FloatArray, free: FloatArray, candidates: FloatArray, residual: FloatArray, Q: FloatArray, p: int
) -> float:
    """The bootstrap p-value of the free valve (``f_s = f_d = 0``) against the stiction fit:
    whether the record shows that the valve sticks at all.

    The statistic is the fit's relative drop of the sum of squares from the free valve to the
    best candidate, ``(SSE₀ − SSE_min) / SSE_min``. Under the free valve the band and the
    slip's other parameters are not identified, and the search over them finds a drop larger
    than any fixed-parameter law allows (a threshold's likelihood ratio, or χ², would call a
    free valve sticky far more often than 5 %). So its law is drawn instead, with the
    candidates held fixed (Hansen's fixed-regressor bootstrap, "Inference when a nuisance
    parameter is not identified under the null hypothesis", Econometrica 64, 1996): the
    record as the free valve would give it, plus the best fit's residual with a random sign
    per sample (the same for every output, so their cross-correlation is kept), projected as
    the data are; each draw fitted over the candidates of the search's first, fixed grid, as
    the statistic is (the refined candidates follow the record's own optimum, which a draw
    does not have). Whole residuals shifted in time would keep its autocorrelation, but the
    fit's residual lacks just what the best candidates took out, and shifted copies of it
    fit staircase-shaped candidates (the shape slips give) less well than noise does, which
    makes the test refuse free valves too often.

    Parameters
    ----------
    rest : ndarray, shape (n,)
        The projected record less the other valves' best responses.
    free : ndarray, shape (n,)
        The free valve's projected response.
    candidates : ndarray, shape (n, K)
        The projected responses of the candidates of the fixed grid.
    residual : ndarray, shape (n,)
        The best candidate's residual.
    Q : ndarray, shape (n, r)
        The basis projected out.
    p : int
        Outputs per sample (``n = N p``).

    Returns
    -------
    float
        ``(1 + #{draws at least as large}) / (1 + draws)``.
    """
    G = candidates - free[:, None]  # each candidate's response beyond the free valve's
    gg = np.einsum("ij,ij->j", G, G)

    def drops(E: FloatArray) -> FloatArray:
        """The statistic for each column of noise ``E`` around the free valve's response."""
        ee = np.einsum("ij,ij->j", E, E)
        best = np.minimum((ee[None, :] - 2 * (G.T @ E) + gg[:, None]).min(axis=0), ee)
        return (ee - best) / np.maximum(best, 1e-300 * np.maximum(ee, 1.0))

    observed = float(drops((rest - free)[:, None])[0])
    rng = np.random.default_rng(STICTION_SEED)
    r = residual.reshape(-1, p)
    signs = rng.choice([-1.0, 1.0], (r.shape[0], 1, STICTION_DRAWS))
    E = (r[:, :, None] * signs).reshape(-1, STICTION_DRAWS)
    drawn = drops(_project(Q, E))
    return float((1 + np.count_nonzero(drawn >= observed)) / (1 + STICTION_DRAWS))


def _joint_fit(z: FloatArray, responses: list[FloatArray]) -> tuple[float, list[FloatArray], list[int]]:
    """Minimise ``‖z − Σ_j S_j[:, a_j]‖²`` over one candidate ``a_j`` per valve.

    Returns the minimum, per valve the profile (the minimum over the other valves with its
    own candidate fixed, exact for two valves, by coordinate descent beyond) and the joint
    best candidates. Coordinate descent from each valve's best alone can stop at a point
    that a profile beats (a valve's candidates at the grid's top fit together); the best is
    then the profile's point, descended again, and the profiles are made from it, until none
    beats it, so that every profile's minimum is the returned minimum, at the best.
    """
    m = len(responses)
    zs = [z @ S for S in responses]
    ss = [np.einsum("ij,ij->j", S, S) for S in responses]
    cross = {(j, k): responses[j].T @ responses[k] for j in range(m) for k in range(j + 1, m)}
    cross.update({(k, j): cross[(j, k)].T for j in range(m) for k in range(j + 1, m)})
    zz = float(z @ z)

    def sse_of(choice: list[np.ndarray]) -> FloatArray:
        """SSE of vectorised choices (each an index array of the same length)."""
        total = np.full(choice[0].shape, zz)
        for j in range(m):
            total += ss[j][choice[j]] - 2 * zs[j][choice[j]]
            for k in range(j + 1, m):
                total += 2 * cross[(j, k)][choice[j], choice[k]]
        return total

    def best_given(j: int, choice: list[np.ndarray]) -> np.ndarray:
        """Valve j's best candidate for each vectorised choice of the others."""
        lin = -2 * zs[j][None, :] + ss[j][None, :]
        for k in range(m):
            if k != j:
                lin = lin + 2 * cross[(k, j)][choice[k], :]
        return np.asarray(np.argmin(lin, axis=1))

    def descend(choice: list[np.ndarray]) -> list[np.ndarray]:
        for _ in range(30):
            before = [int(c[0]) for c in choice]
            for j in range(m):
                choice[j] = best_given(j, choice)
            if [int(c[0]) for c in choice] == before:
                break
        return choice

    choice = descend([np.array([int(np.argmin(ss[j] - 2 * zs[j]))]) for j in range(m)])
    while True:  # (each round lowers the minimum by more than its rounding: it ends)
        best = [int(c[0]) for c in choice]
        sse_min = float(sse_of(choice)[0])
        lower = sse_min - 1e-12 * max(abs(sse_min), zz)  # (a tie's rounding is no better point)
        profiles, beaten = [], None
        for j in range(m):
            K = responses[j].shape[1]
            vec = [np.full(K, best[k]) for k in range(m)]
            vec[j] = np.arange(K)
            for _ in range(2 if m > 2 else 1):
                for k in range(m):
                    if k != j:
                        vec[k] = best_given(k, vec)
            profile = sse_of(vec)
            profiles.append(profile)
            a = int(np.argmin(profile))
            if profile[a] < lower and (beaten is None or profile[a] < beaten[0]):
                beaten = (float(profile[a]), [v[a : a + 1].copy() for v in vec])
        if beaten is None:
            return sse_min, profiles, best
        choice = descend(beaten[1])


# --- with the position ----------------------------------------------------------------------------


def fit_from_position(
    name: str,
    command: FloatArray,
    position: FloatArray,
    *,
    valve_model: str = "backlash",
    position_min: float = -np.inf,
    position_max: float = np.inf,
) -> tuple[ValveEstimate, FitDiagnostics | None]:
    """Fit one valve's backlash (or stiction) to its command–position record.

    The readback may carry a constant offset (fitted) and white noise.

    Parameters
    ----------
    name : str
        The valve's name, for the estimate.
    command : ndarray, shape (N,)
        The recorded command.
    position : ndarray, shape (N,)
        The positioner's readback over the same samples, in command units.
    valve_model : {"backlash", "stiction"}, default "backlash"
        The valve model fitted.
    position_min, position_max : float, default -inf, inf
        The valve's stroke limits.

    Returns
    -------
    estimate : ValveEstimate
        The band and its 95 % interval, or why the record does not bound it (too short,
        the valve never moved, the command never reversed, a band bounded from below only).
    diagnostics : FitDiagnostics or None
        How the fit went; ``None`` when there was no fit.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.sim.valve_profile import valve_positions
    >>> command = np.sin(2 * np.pi * np.arange(200) / 50)  # two-way moves: the band shows
    >>> position = valve_positions(command, np.array([0.1]), np.array([0.1]), np.array([0.0]))[:, 0]
    >>> readback = position + 0.3 + 0.002 * np.random.default_rng(0).standard_normal(200)  # offset, noise
    >>> estimate, _ = fit_from_position("reflux", command, readback)
    >>> round(estimate.values["backlash"], 3), [round(x, 3) for x in estimate.intervals["backlash"]]
    (0.1, [0.099, 0.101])
    >>> fit_from_position("reflux", command[:20], position[:20])[0].reason
    'too short: 20 samples (at least 30)'
    """
    c = np.asarray(command, dtype=float)
    v = np.asarray(position, dtype=float)
    method = "position: command-position hysteresis, profile over a grid, F-test interval"
    n = c.shape[0]
    tol = 1e-9 * max(float(np.ptp(c)), 1e-300)
    rev = command_reversals(c, tol)
    if n < MIN_SAMPLES:
        return _unidentifiable(
            name, method, valve_model, f"too short: {n} samples (at least {MIN_SAMPLES})", rev
        ), None
    if float(np.ptp(v)) == 0.0:
        return _unidentifiable(name, method, valve_model, "the valve never moved in the record", rev), None
    if rev == 0:
        return _unidentifiable(
            name,
            method,
            valve_model,
            "no reversal of the command: a band is only seen when the valve is driven both ways "
            "(a one-way record cannot tell a dead band from a readback offset)",
            rev,
        ), None
    top = _top(c, position_min, position_max)
    ones = np.full((n, 1), 1 / np.sqrt(n))
    z = _project(ones, v[:, None])[:, 0]  # the readback without its offset: the same for every bank
    scale = float(z @ z)

    def fit(bank: _Bank) -> tuple[FloatArray, FloatArray]:
        V = bank.positions(c, position_min, position_max)
        r = z[:, None] - _project(ones, V)
        return np.einsum("ij,ij->j", r, r), V

    bank = _bank(valve_model, _grid(top, 48), _coarse_ratios(valve_model))
    sse, grid = fit(bank)
    k = 2 + (valve_model == "stiction")
    for _ in range(2):
        bank = bank.concat(_refine(valve_model, bank, sse, top))
        sse, V = fit(bank)
    best = int(np.argmin(sse))
    resid = v - V[:, best]
    tau = correlation_time(resid)
    thr = _threshold(float(sse.min()), n / tau, k, scale)
    est = _summarise(name, method, valve_model, bank, sse, thr, V, rev)
    if valve_model == "stiction" and est.identifiable:  # does the record show it sticks at all?
        free = _project(ones, np.clip(c, position_min, position_max)[:, None])[:, 0]
        fitted = _project(ones, V[:, best : best + 1])[:, 0]
        p_value = _stiction_p_value(z, free, _project(ones, grid), z - fitted, ones, 1)
        est = dataclasses.replace(est, stiction_p_value=p_value)
    return est, FitDiagnostics(float(sse.min()), n, k, thr, correlation_time=tau)


# --- from the outputs ------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Predictor:
    """One-step output predictor of the model with an integrating output disturbance:
    ``e = e_y + Σ_j h_j * v_j + Φ x̂(0)``."""

    e_y: FloatArray  # (N, p) prediction error from y alone
    h: FloatArray  # (N, p, m) impulse responses v_j -> e
    phi: FloatArray  # (N, p, na) initial-state responses


def _augmented(model: LinearModel) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """The model with its random-walk disturbances: ``Aa``, ``Ba``, ``Ca`` and the number of
    plant states. A stable model: its own disturbance channels and one bias per output. A
    model with an integrator: a disturbance on each input, ``x⁺ = A x + B (v + w)`` (an
    output bias cannot be told from the integrator's own state), and an output bias only
    where it can be told from every other state (the detectability test at ``z = 1``)."""
    A, B, C = model.A, model.B, model.C
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Bd = model.B_d if model.B_d is not None else np.zeros((n, 0))
    Cd = model.C_d if model.C_d is not None else np.zeros((p, 0))
    if model.is_stable():
        Bw, Cw = Bd, Cd
        biases = list(range(p))
    else:
        Bw, Cw = np.hstack([Bd, B]), np.hstack([Cd, np.zeros((p, m))])
        biases = []
        for j in range(p):  # keep a bias only if the augmented pair stays detectable at 1
            trial = biases + [j]
            Aa, _, Ca = _stack(A, B, C, Bw, Cw, trial)
            pbh = np.vstack([np.eye(Aa.shape[0]) - Aa, Ca])
            if np.linalg.matrix_rank(pbh, tol=1e-9) == Aa.shape[0]:
                biases = trial
    Aa, Ba, Ca = _stack(A, B, C, Bw, Cw, biases)
    return Aa, Ba, Ca, n


def _stack(
    A: FloatArray, B: FloatArray, C: FloatArray, Bw: FloatArray, Cw: FloatArray, biases: list[int]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    nw, nb = Bw.shape[1], len(biases)
    na = n + nw + nb
    Aa = np.eye(na)
    Aa[:n, :n] = A
    Aa[:n, n : n + nw] = Bw
    Ba = np.vstack([B, np.zeros((nw + nb, m))])
    E = np.zeros((p, nb))
    for k, j in enumerate(biases):
        E[j, k] = 1.0
    return Aa, Ba, np.hstack([C, Cw, E])


def _predictor(model: LinearModel, y: FloatArray, ratio: float) -> _Predictor:
    Aa, Ba, Ca, n = _augmented(model)
    na, p = Aa.shape[0], Ca.shape[0]
    N = y.shape[0]
    if np.max(np.abs(np.linalg.eigvals(model.A)), initial=0.0) > 1 + 1e-9:
        raise ModelError(
            "identify: the plant model is unstable (an eigenvalue outside the unit circle); "
            "the output-only fit needs a stable or integrating model"
        )
    if ratio > 0:
        Q = np.diag(np.concatenate([np.full(n, 1e-9), np.full(na - n, ratio)]))
        try:
            P = linalg.solve_discrete_are(Aa.T, Ca.T, Q, np.eye(p))
        except (np.linalg.LinAlgError, ValueError):
            raise ModelError(
                "identify: no steady-state predictor for this model (a pure integrator in it?)"
            ) from None
        Kf = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + np.eye(p))
        Kp = Aa @ Kf
    else:
        Kp = np.zeros((na, p))
    Abar = Aa - Kp @ Ca
    e_y = np.empty((N, p))
    x = np.zeros(na)
    for k in range(N):
        e_y[k] = y[k] - Ca @ x
        x = Abar @ x + Kp @ y[k]
    h = np.zeros((N, p, Ba.shape[1]))
    phi = np.empty((N, p, na))
    X = Ba.copy()
    Z = np.eye(na)
    for k in range(N):
        phi[k] = -Ca @ Z
        Z = Abar @ Z
        if k >= 1:
            h[k] = -Ca @ X
            X = Abar @ X
    return _Predictor(e_y, h, phi)


def fit_from_outputs(
    model: LinearModel,
    command: FloatArray,
    outputs: FloatArray,
    names: Sequence[str],
    *,
    valve_model: str = "backlash",
    position_min: FloatArray | None = None,
    position_max: FloatArray | None = None,
    known_positions: FloatArray | None = None,
) -> tuple[list[ValveEstimate | None], FitDiagnostics | None]:
    """Fit every valve's backlash (or stiction) jointly from commands and measured outputs.

    ``command`` is ``(N, m)``, ``outputs`` ``(N, p)``; ``model`` the plant's discrete model
    (strictly proper; stable, or with integrators). ``known_positions`` ``(N, m)``: measured positions of the
    valves that have them (NaN columns for the others); those valves are not fitted here
    (their estimate in the result is ``None``) but drive the model with their position.

    Parameters
    ----------
    model : LinearModel
        The plant's discrete model (strictly proper, stable).
    command : ndarray, shape (N, m)
        The recorded commands.
    outputs : ndarray, shape (N, p)
        The measured outputs over the same samples.
    names : sequence of str
        The valves' names, one per command column.
    valve_model : {"backlash", "stiction"}, default "backlash"
        The valve model fitted.
    position_min, position_max : ndarray, shape (m,), optional
        The valves' stroke limits (default: none).
    known_positions : ndarray, shape (N, m), optional
        Measured positions where a valve has them (NaN columns for the others).

    Returns
    -------
    estimates : list of ValveEstimate or None
        One per valve; ``None`` for a valve with a known position.
    diagnostics : FitDiagnostics or None
        How the joint fit went; ``None`` when there was no fit.

    Raises
    ------
    ValidationError
        The data's columns do not match the model's inputs and outputs.
    ModelError
        The model is not stable, or has no steady-state predictor.

    Examples
    --------
    A first-order plant driven through a valve with a band of 0.1, only its output
    measured:

    >>> import numpy as np
    >>> from backlash_mpc import TransferMatrix
    >>> from backlash_mpc.sim.valve_profile import valve_positions
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> command = np.sin(2 * np.pi * np.arange(120) / 40)[:, None]
    >>> _, y = model.simulate(valve_positions(command[:, 0], np.array([0.1]), np.array([0.1]), np.zeros(1)))
    >>> y = y + 0.001 * np.random.default_rng(0).standard_normal(y.shape)
    >>> (estimate,), _ = fit_from_outputs(model, command, y, ["u1"])
    >>> estimate.identifiable, round(estimate.values["backlash"], 2)
    (True, 0.1)
    """
    # Many small matrix products: one BLAS thread is faster than several contending ones.
    with threadpool_limits(1, user_api="blas"):
        return _fit_from_outputs(
            model,
            command,
            outputs,
            names,
            valve_model=valve_model,
            position_min=position_min,
            position_max=position_max,
            known_positions=known_positions,
        )


def _fit_from_outputs(
    model: LinearModel,
    command: FloatArray,
    outputs: FloatArray,
    names: Sequence[str],
    *,
    valve_model: str = "backlash",
    position_min: FloatArray | None = None,
    position_max: FloatArray | None = None,
    known_positions: FloatArray | None = None,
) -> tuple[list[ValveEstimate | None], FitDiagnostics | None]:
    c = np.asarray(command, dtype=float)
    y = np.asarray(outputs, dtype=float)
    N, m = c.shape
    p = y.shape[1]
    if model.n_inputs != m or model.n_outputs != p:
        raise ValidationError(
            "data", f"{model.n_inputs} commands and {model.n_outputs} outputs", f"<{m}, {p}>"
        )
    vmin = np.full(m, -np.inf) if position_min is None else np.asarray(position_min, dtype=float)
    vmax = np.full(m, np.inf) if position_max is None else np.asarray(position_max, dtype=float)
    method = (
        "outputs: model-based, one-step predictor with integrating output disturbances, "
        "profile over a grid, F-test interval"
    )
    revs = [command_reversals(c[:, j], 1e-9 * max(float(np.ptp(c[:, j])), 1e-300)) for j in range(m)]
    estimates: list[ValveEstimate | None] = [None] * m
    if N < max(MIN_SAMPLES, 3 * (model.n_states + p)):
        need = max(MIN_SAMPLES, 3 * (model.n_states + p))
        return [
            _unidentifiable(
                names[j],
                method,
                valve_model,
                f"too short: {N} samples (at least {need} for this model)",
                revs[j],
            )
            for j in range(m)
        ], None
    known = np.full((N, m), np.nan) if known_positions is None else np.asarray(known_positions, dtype=float)
    drive = np.where(np.isfinite(known), known, c)  # what drives the inputs that are not fitted
    active = []
    for j in range(m):
        if np.all(np.isfinite(known[:, j])):
            continue
        if float(np.ptp(c[:, j])) == 0.0:
            estimates[j] = _unidentifiable(names[j], method, valve_model, "the command never moved", revs[j])
        elif revs[j] == 0:
            estimates[j] = _unidentifiable(
                names[j],
                method,
                valve_model,
                "no reversal of the command: a band is only seen when the valve is driven both ways",
                revs[j],
            )
        else:
            active.append(j)
    tops = {j: _top(c[:, j], vmin[j], vmax[j]) for j in active}
    # The disturbance ratio and output weights are chosen on a coarse backlash grid.
    screen = {j: _bank("backlash", _grid(tops[j], 40), (1.0,)) for j in active}
    positions = {j: screen[j].positions(c[:, j], vmin[j], vmax[j]) for j in active}
    # Inputs that are not fitted (no information) enter with their command as the position.
    fixed = [j for j in range(m) if j not in active]

    def basis(pred: _Predictor, weights: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, int]:
        """The initial state's responses' basis ``Q``, the weights, the projected residual
        of the outputs alone and the basis' rank."""
        e0 = pred.e_y.copy()
        for j in fixed:
            e0 += _convolve(pred.h[:, :, j], drive[:, j][:, None])[:, :, 0]
        W = weights[None, :]
        phi = (pred.phi * W[:, :, None]).reshape(N * p, -1)
        Q, R, _ = linalg.qr(phi, mode="economic", pivoting=True)
        rank = int(np.sum(np.abs(np.diag(R)) > 1e-10 * max(abs(R[0, 0]), 1e-300)))
        Q = Q[:, :rank]
        return Q, W, _project(Q, (e0 * W).reshape(-1, 1))[:, 0], rank

    def responses(pred: _Predictor, Q: FloatArray, W: FloatArray, j: int, pos: FloatArray) -> FloatArray:
        """Valve ``j``'s candidates' projected responses, one column per candidate."""
        conv = _convolve(pred.h[:, :, j], pos)  # (N, p, K)
        return -_project(Q, (conv * W[:, :, None]).reshape(N * p, -1))

    def residual_parts(
        pred: _Predictor, weights: FloatArray, pos: dict[int, FloatArray]
    ) -> tuple[FloatArray, list[FloatArray], int]:
        Q, W, z, rank = basis(pred, weights)
        return z, [responses(pred, Q, W, j, pos[j]) for j in active], rank

    if not active:
        return estimates, None
    # Disturbance ratio and output weights: from the coarse grid.
    best_ratio, best_sse, weights = DISTURBANCE_RATIOS[0], np.inf, np.ones(p)
    best_pred: _Predictor | None = None
    for ratio in DISTURBANCE_RATIOS:
        try:
            pred = _predictor(model, y, ratio)
        except ModelError:
            if ratio == 0:
                raise
            continue
        z, S, rank = residual_parts(pred, np.ones(p), positions)
        sse, _, best = _joint_fit(z, S)
        # per-output spread of the residual at the best point
        r = z - sum(S[i][:, best[i]] for i in range(len(active)))
        spread = np.sqrt(np.mean(r.reshape(N, p) ** 2, axis=0))
        w = 1 / np.maximum(spread, 1e-12 * max(float(spread.max()), 1e-300))
        w = w / np.exp(np.mean(np.log(w)))  # geometric mean 1, so SSEs compare across ratios
        zw, Sw, _ = residual_parts(pred, w, positions)
        sse_w, _, _ = _joint_fit(zw, Sw)
        if sse_w < best_sse:
            best_ratio, best_sse, weights, best_pred = ratio, sse_w, w, pred
    # the chosen ratio's predictor, kept from the loop (ratio 0 never fails without raising)
    pred = best_pred if best_pred is not None else _predictor(model, y, best_ratio)
    gaps = INITIAL_GAPS if valve_model == "backlash" else (-1.0, 0.0, 1.0)
    banks = {j: _bank(valve_model, _grid(tops[j], 40), _coarse_ratios(valve_model), gaps) for j in active}
    if valve_model == "stiction":  # and pure stick-slip in every step of its staircase profile
        for j in active:
            top = tops[j]
            steps = _slip_bank(c[:, j], (0.0,), gaps, top * 1e-3, top, vmin[j], vmax[j])
            banks[j] = banks[j].concat(steps)
    n_extra = len(active) * (1 + (valve_model == "stiction"))

    # the predictor and the weights are fixed from here: one basis for every stage
    Q, W, z, rank = basis(pred, weights)
    fitted: dict[str, Any] = {}  # the last stage's responses and best candidates

    def stage() -> tuple[float, list[FloatArray], float, float, int]:
        for j in active:
            positions[j] = banks[j].positions(c[:, j], vmin[j], vmax[j])
        S = [responses(pred, Q, W, j, positions[j]) for j in active]
        sse, profiles, best = _joint_fit(z, S)
        fitted.update(S=S, best=best)
        tau = correlation_time((z - sum(S[i][:, best[i]] for i in range(len(active)))).reshape(N, p))
        thr = _threshold(sse, N * p / tau, rank + n_extra, float(z @ z))
        return sse, profiles, thr, tau, rank

    def rest_of(i: int) -> FloatArray:
        """The outputs less every other valve's response at the last stage's best."""
        S, best = fitted["S"], fitted["best"]
        return z - sum(S[k][:, best[k]] for k in range(len(active)) if k != i)

    def near(i: int, at: tuple[float, list[FloatArray], float, float, int]) -> np.ndarray:
        """Valve ``i``'s candidates near the optimum of the stage ``at`` (and its 300 best):
        kept as the bank grows."""
        best, prof, bound = at[0], at[1][i], at[2]
        return (prof <= best + 20 * (bound - best)) | (np.argsort(np.argsort(prof)) < 300)

    def refine(
        at: tuple[float, list[FloatArray], float, float, int],
    ) -> tuple[float, list[FloatArray], float, float, int]:
        for i, j in enumerate(active):
            refined = _refine(valve_model, banks[j], at[1][i], tops[j])
            banks[j] = banks[j].subset(near(i, at)).concat(refined)
        return stage()

    def walk(
        at: tuple[float, list[FloatArray], float, float, int],
    ) -> tuple[float, list[FloatArray], float, float, int]:
        """The grid in ``(f_s, f_d/f_s)`` can miss the valve's slip pattern: walk the patterns'
        own coordinates through the best candidates (:func:`~.valve_profile._walk_bank`) and
        keep the walked candidates that fit best with the other valves at their best, as
        points (a stretch of a line has one pattern, but the positions move with ``f_d``
        along it); rounds until one finds nothing better, then the usual fine cells around
        the best stretches (``_refine``), for the optimum within its pattern and its interval."""
        found: dict[int, list[tuple[_Bank, FloatArray]]] = {j: [] for j in active}
        lines: dict[int, set[tuple[str, float, float]]] = {j: set() for j in active}
        result = at
        for _ in range(WALK_ROUNDS):
            before = result[0]
            for i, j in enumerate(active):
                walked = _walk_bank(
                    c[:, j], banks[j], result[1][i], tops[j], vmin[j], vmax[j], walked=lines[j]
                )
                if walked.size == 0:
                    continue
                Sw = responses(pred, Q, W, j, walked.positions(c[:, j], vmin[j], vmax[j]))
                r = rest_of(i)[:, None] - Sw
                score = np.einsum("ij,ij->j", r, r)
                pick = np.argsort(score, kind="stable")[:WALK_KEEP]
                kept = walked.subset(pick)
                found[j].append((kept, score[pick]))
                banks[j] = banks[j].subset(near(i, result)).concat(kept.points())
            result = stage()
            if not result[0] < before:
                break
        if result[0] < at[0]:
            for i, j in enumerate(active):
                if found[j]:
                    seeds = found[j][0][0]
                    for part, _score in found[j][1:]:
                        seeds = seeds.concat(part)
                    scores = np.concatenate([score for _part, score in found[j]])
                    banks[j] = (
                        banks[j].subset(near(i, result)).concat(_refine(valve_model, seeds, scores, tops[j]))
                    )
            result = stage()
        return result

    at = stage()
    searched = list(fitted["S"]) if valve_model == "stiction" else []  # (the test's candidates)
    for _ in range(2):
        at = refine(at)
    if valve_model == "stiction":
        at = walk(at)
    sse, profiles, thr, tau, rank = at
    n_par = rank + n_extra
    S, best = fitted["S"], fitted["best"]
    for i, j in enumerate(active):
        est = _summarise(
            names[j], method, valve_model, banks[j], profiles[i], thr, positions[j], revs[j], tops[j]
        )
        estimates[j] = est
        if valve_model == "stiction" and est.identifiable:
            rest = rest_of(i)
            free = responses(pred, Q, W, j, np.clip(c[:, j], vmin[j], vmax[j])[:, None])[:, 0]
            estimates[j] = dataclasses.replace(
                est,
                stiction_p_value=_stiction_p_value(rest, free, searched[i], rest - S[i][:, best[i]], Q, p),
            )
    diag = FitDiagnostics(sse, N * p, n_par, thr, tau, best_ratio, tuple(float(w) for w in weights))
    return estimates, diag


def _convolve(h: FloatArray, v: FloatArray) -> FloatArray:
    """Causal convolution of impulse responses ``h`` (N, p) with signals ``v`` (N, K):
    ``(N, p, K)``, truncated to N samples."""
    from scipy import signal

    N = h.shape[0]
    out = signal.fftconvolve(h[:, :, None], v[:, None, :], axes=0)
    return np.asarray(out[:N])
