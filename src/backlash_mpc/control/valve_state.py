"""The valves' state and band estimated from the outputs, for a controller without positioners.

A controller that plans with the play operator needs the valve's position ``v(k−1)`` each
sample. A positioner reads it back; without one, the hybrid MPC tracks it with the play
operator and its ``d̂``, which is right only while ``d̂`` is. :class:`ValveStateEstimator`
estimates both the band and the position from the commands and the measured outputs, and
:class:`EstimatedValveState` hands the estimate to a controller that reads positions (the
hybrid MPC with ``measured_position=True``), as a positioner would.

The method is a *multiple-model estimator* (a bank of hypotheses, each tested on the
outputs):

- for each valve with a band (``d̂ > 0``), a grid of candidate half-widths ``d_h`` (0 and 60
  values from ``0.1 d̂`` to ``6 d̂``, geometric, below half the command range); each
  hypothesis runs the play operator with its own ``d_h`` on the commands sent, the other
  valves at their current best estimate;
- each hypothesis drives its own copy of a steady-state Kalman predictor of the controller's
  model, augmented with an integrating disturbance on each of the model's disturbance
  channels, at each band valve's input and on each output (so that a load change is not
  read as a valve moving); its
  one-step prediction error is accumulated with a forgetting factor (memory about
  ``1/(1 − λ)`` samples, so a band that changes with wear is followed);
- the estimate switches to the hypothesis with the smallest accumulated error only when the
  current one's is larger by a margin (10 %): while the data cannot tell the hypotheses
  apart (no reversal, no excitation), the last band is kept.

What it needs: the valve must move (a command that crosses the dead band) and reverse for the
band to show in the outputs; until then the initial ``d̂`` stands. The cost is one small
matrix product per hypothesis and sample (about 0.1–0.5 ms per step at paper size).

**Sticky valves.** Given stiction estimates ``f̂_s, f̂_d`` (the hybrid MPC's stiction rule), each
valve with ``f̂_s > 0`` is tested the same way on pairs of bands: the static band on a grid
from ``0.5 f̂_s`` to ``2 f̂_s`` (25 values, geometric, and ``f̂_s``), the dynamic band at 0,
0.1, …, 1 times it (and ``f̂_d``), each pair running the stiction rule (stuck while
``|c − v| ≤ f_s``, else a slip to ``f_d`` behind the command) on the commands sent. A fit
that put ``f̂_d`` on a pure stick-slip valve then no longer moves the position it hands on by
``f̂_d`` at every slip: the pair that explains the outputs does, and the next break-away is
reckoned from where the valve is. One thing differs from the backlash bank: the estimate
switches only when the current pair's accumulated error is twice the best's (the bank is about
five times larger, so noise alone makes some pair look 10 % better far more often, and each
switch changes the controller's plan).
:class:`EstimatedValveState` hands a new pair to the controller
(``HybridMPC.set_stiction_estimates``), which then plans with it, and corrects the controller's
internal model for the positions the new pair says the valve had in the past
(:meth:`ValveStateEstimator.follow_state`): the hybrid's model runs open loop on the positions
it is handed, so a break-away it was told of and that did not happen stays in its state as a
response the plant never gave, which the output bias then reads as a disturbance that stays.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_scalar, as_vector
from ..errors import ModelError, ValidationError
from ..plant.models import LinearModel
from .base import Measurement, StepResult, outputs_of
from .valve_models.stiction import backlash_equivalent, checked_bands, stiction_rule

__all__ = ["EstimatedValveState", "ValveStateEstimator", "VALVE_STATES"]

#: What the hybrid MPC takes ``v(k−1)`` from: the play operator with its ``d̂`` ("tracked"), a
#: positioner ("measured"), or this module's estimate from the outputs ("estimated").
VALVE_STATES = ("tracked", "measured", "estimated")

_GRID_POINTS = 60
_GRID_SPAN = (0.1, 6.0)  # the candidate bands, as multiples of the initial d̂
_STATIC_POINTS = 25
_STATIC_SPAN = (0.5, 2.0)  # a sticky valve's candidate static bands, as multiples of f̂_s
_DYNAMIC_RATIOS = np.linspace(0.0, 1.0, 11)  # its candidate f_d / f_s
#: One step of the static bands' grid, relative (about 5.9 %): the least a failed break-away
#: moves the estimate of ``f_s`` up by, and the least margin a planned slip of a stick-slip
#: valve with identified bands clears ``f̂_s`` by (``workflow.runner``).
BREAKAWAY_MARGIN = float((_STATIC_SPAN[1] / _STATIC_SPAN[0]) ** (1 / (_STATIC_POINTS - 1)) - 1)
_STICKY_MARGIN = 1.0  # a sticky valve's: its bank is five times the size, so noise alone finds more
_SWITCH_MARGIN = 0.1  # switch only when the current hypothesis' error is 10 % above the best
_DISTURBANCE_Q = 1.0  # random-walk variance of the model's disturbance channels (per noise variance)
_INPUT_Q = 1e-2  # of the disturbances at the band valves' inputs
_OUTPUT_Q = 1e-2  # of the output disturbances
_STATE_Q = 1e-6  # a little on the plant's states keeps the Riccati equation well posed


def _predictor_gain(
    model: LinearModel, band_valves: list[int]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, int]:
    """The augmented model ``[x; w]`` with ``p`` integrating disturbances ``w⁺ = w`` (as many as
    there are outputs, so that they can be told apart) and its steady-state Kalman gain.

    The disturbances are taken in this order while the augmented model stays detectable: one
    at each band valve's input (a load that enters there, or an offset of the valve, is then
    not read as the valve moving), the model's own disturbance channels (``B_d``, ``C_d``),
    then one on each output."""
    A, B, C = model.A, model.B, model.C
    n, m = B.shape
    p = C.shape[0]
    Bd = model.B_d if model.B_d is not None else np.zeros((n, 0))
    Cd = model.C_d if model.C_d is not None else np.zeros((p, 0))
    candidates = [(B[:, j], np.zeros(p), _INPUT_Q) for j in band_valves]
    candidates += [(Bd[:, i], Cd[:, i], _DISTURBANCE_Q) for i in range(Bd.shape[1])]
    candidates += [(np.zeros(n), np.eye(p)[i], _OUTPUT_Q) for i in range(p)]
    cols_b: list[FloatArray] = []
    cols_c: list[FloatArray] = []
    q: list[float] = []
    for b, c, var in candidates:
        if len(q) == p:
            break
        trial_b, trial_c = np.column_stack([*cols_b, b]), np.column_stack([*cols_c, c])
        # detectable at z = 1: [I − A, −B_w; C, C_w] of full column rank
        M = np.block([[np.eye(n) - A, -trial_b], [C, trial_c]])
        if np.linalg.matrix_rank(M) == n + trial_b.shape[1]:
            cols_b.append(b)
            cols_c.append(c)
            q.append(var)
    nd = len(q)
    Bw = np.column_stack(cols_b) if nd else np.zeros((n, 0))
    Cw = np.column_stack(cols_c) if nd else np.zeros((p, 0))
    na = n + nd
    Aa = np.eye(na)
    Aa[:n, :n] = A
    Aa[:n, n:] = Bw
    Ba = np.vstack([B, np.zeros((nd, m))])
    Ca = np.hstack([C, Cw])
    Q = np.diag(np.concatenate([np.full(n, _STATE_Q), q]))
    K = _riccati_gain(Aa, Ca, Q, np.eye(p))
    if K is None:
        raise ModelError(
            "valve_state = 'estimated': no steady-state predictor for this model (its "
            "disturbances cannot be told from its states); use 'tracked' or 'measured'"
        )
    return Aa, Ba, Ca, K, nd


def _riccati_gain(A: FloatArray, C: FloatArray, Q: FloatArray, R: FloatArray) -> FloatArray | None:
    """The steady-state Kalman filter gain ``P Cᵀ (C P Cᵀ + R)⁻¹``, with ``P`` from the filter's
    Riccati equation solved by the structure-preserving doubling algorithm (quadratic
    convergence; on these models milliseconds where the QZ-based solver takes seconds)."""
    n = A.shape[0]
    Ak, Gk, Hk = A.T.copy(), C.T @ np.linalg.solve(R, C), Q.copy()
    eye = np.eye(n)
    for _ in range(100):
        W = eye + Gk @ Hk
        try:
            WA = np.linalg.solve(W, Ak)  # W⁻¹ A_k
            WG = np.linalg.solve(W, Gk)
        except np.linalg.LinAlgError:
            return None
        H_next = Hk + Ak.T @ Hk @ WA
        Gk = Gk + Ak @ WG @ Ak.T
        Ak = Ak @ WA
        H_next = (H_next + H_next.T) / 2
        if not np.all(np.isfinite(H_next)):
            return None
        done = np.max(np.abs(H_next - Hk)) <= 1e-12 * max(1.0, float(np.max(np.abs(H_next))))
        Hk = H_next
        if done:
            S = C @ Hk @ C.T + R
            return np.asarray(np.linalg.solve(S, C @ Hk).T)
    return None


class ValveStateEstimator:
    """The band and position of each backlash valve, estimated from commands and outputs.

    Parameters
    ----------
    model : LinearModel
        The controller's model (strictly proper).
    backlash_estimate : array_like, shape (m,)
        The initial ``d̂`` per valve, in input units; the valves with ``d̂ = 0`` are taken as
        free of backlash (their position is their command).
    command_min, command_max : array_like, shape (m,)
        The command limits (a band stays below half the range).
    forgetting : float, default 0.98
        The forgetting factor ``λ`` of the accumulated prediction errors, ``0 < λ < 1``.
    stiction_static_estimate, stiction_dynamic_estimate : array_like, shape (m,), optional
        ``f̂_s ≥ f̂_d ≥ 0`` per valve, given together: the valves with ``f̂_s > 0`` follow the
        stiction rule, tested on pairs of bands around these (see the module's docstring;
        their ``backlash_estimate`` is then not used). Default: none (every valve a backlash
        valve).

    Attributes
    ----------
    backlash : ndarray, shape (m,)
        The current band estimate (a sticky valve's: the backlash-equivalent
        ``(f_s + f_d)/2`` of its pair).
    stiction_static, stiction_dynamic : ndarray, shape (m,), or None
        The current pair of bands per valve (0 on the valves without stiction); None without
        stiction estimates.
    position : ndarray, shape (m,)
        The current position estimate ``v(k−1)``.
    switches : int
        How often the band estimate has changed since :meth:`reset`.
    state_correction : ndarray or None
        After :meth:`follow_state`: what the last :meth:`update` adds to the state of that
        model driven by the positions handed on, so that it is the state driven by the
        current estimate's own past positions (nonzero only when the estimate changed).

    Raises
    ------
    ValidationError
        Vectors of the wrong length, a negative ``d̂``, ``forgetting`` outside ``(0, 1)``, one
        stiction estimate without the other, or ``f̂_d > f̂_s``.
    ModelError
        No steady-state predictor exists for the model.

    Examples
    --------
    A valve with a band of 0.1 that the estimator is told is 0.05; after a few reversals the
    estimate is the true band (within the grid's 7 % spacing):

    >>> import numpy as np
    >>> from backlash_mpc import TransferMatrix, Valve
    >>> model = TransferMatrix([[1.0]], [[5.0]], [[1.0]]).discretize(1.0)
    >>> valve, est = Valve(0.1, -2, 2), ValveStateEstimator(model, [0.05], [-2], [2])
    >>> x, y = np.zeros(model.n_states), np.zeros(1)
    >>> est.reset(valve.reset(), y)
    >>> for k in range(200):
    ...     c = np.array([0.5 * np.sign(np.sin(k / 8))])
    ...     v = valve.step(c)
    ...     x = model.A @ x + model.B @ v
    ...     _ = est.update(c, model.C @ x)
    >>> bool(abs(est.backlash[0] - 0.1) < 0.01), bool(abs(est.position[0] - valve.position[0]) < 0.01)
    (True, True)

    A pure stick-slip valve (``f_s = 0.1``, ``f_d = 0``) that the estimator is told slips to
    ``f̂_d = 0.04`` behind the command: the position it hands on is the valve's, and so is the
    dynamic band:

    >>> valve = Valve(0.0, -2, 2, stiction_static=0.1, stiction_dynamic=0.0)
    >>> est = ValveStateEstimator(model, [0.07], [-2], [2], stiction_static_estimate=[0.1],
    ...                           stiction_dynamic_estimate=[0.04])
    >>> x = np.zeros(model.n_states)
    >>> est.reset(valve.reset(), y)
    >>> for k in range(200):
    ...     c = np.array([0.5 * np.sign(np.sin(k / 8))])
    ...     v = valve.step(c)
    ...     x = model.A @ x + model.B @ v
    ...     _ = est.update(c, model.C @ x)
    >>> float(est.stiction_dynamic[0]), bool(abs(est.position[0] - valve.position[0]) < 1e-9)
    (0.0, True)
    """

    def __init__(
        self,
        model: LinearModel,
        backlash_estimate: Any,
        command_min: Any,
        command_max: Any,
        *,
        forgetting: float = 0.98,
        stiction_static_estimate: Any = None,
        stiction_dynamic_estimate: Any = None,
    ) -> None:
        m = model.n_inputs
        self.model = model
        d0 = as_vector("backlash_estimate", backlash_estimate, m, minimum=0.0)
        cmin = as_vector("command_min", command_min, m, finite=False)
        cmax = as_vector("command_max", command_max, m, finite=False)
        self.forgetting = as_scalar("forgetting", forgetting, minimum=0.0, strict_minimum=True)
        if not self.forgetting < 1.0:
            raise ValidationError("forgetting", "a value in (0, 1)", self.forgetting)
        fs0, fd0 = _stiction_pair(stiction_static_estimate, stiction_dynamic_estimate, m)
        half = (cmax - cmin) / 2
        self.stiction_initial = None if fs0 is None or fd0 is None else (fs0, fd0)
        sticky = np.zeros(m, dtype=bool) if fs0 is None else fs0 > 0
        if fs0 is not None and fd0 is not None:  # a sticky valve's d̂: its backlash-equivalent
            d0 = np.where(sticky, backlash_equivalent(fs0, fd0), d0)
        self.backlash_initial = d0
        self.valves = [j for j in range(m) if d0[j] > 0 or sticky[j]]
        self._Aa, self._Ba, self._Ca, self._K, self._nd = _predictor_gain(model, self.valves)
        owner, statics, dynamics = [], [], []
        for j in self.valves:
            top = 0.999 * half[j] if np.isfinite(half[j]) else np.inf
            if sticky[j] and fs0 is not None and fd0 is not None:
                fs_grid, fd_grid = _stiction_grid(float(fs0[j]), float(fd0[j]), top)
            else:  # a backlash valve: f_s = f_d = d
                fs_grid = np.minimum(d0[j] * np.geomspace(*_GRID_SPAN, _GRID_POINTS), top)
                fs_grid = fd_grid = np.unique(np.concatenate([[0.0, d0[j]], fs_grid]))
            owner += [j] * fs_grid.size
            statics.append(fs_grid)
            dynamics.append(fd_grid)
        self._owner = np.array(owner, dtype=int)
        self._rows_of = {j: np.flatnonzero(self._owner == j) for j in self.valves}  # each valve's hypotheses
        self._band = np.concatenate(statics) if statics else np.zeros(0)  # f_s (a backlash valve's d)
        self._dynamic = np.concatenate(dynamics) if dynamics else np.zeros(0)  # f_d (= d)
        self._sticky = sticky
        self._sticky_rows = (
            np.flatnonzero(sticky[self._owner]) if self._owner.size else np.zeros(0, dtype=int)
        )
        self._rows = np.arange(self._owner.size)
        self.backlash: FloatArray = d0.copy()
        self.stiction_static: FloatArray | None = None
        self.stiction_dynamic: FloatArray | None = None
        self.position: FloatArray = np.zeros(m)
        self.switches = 0
        self._state_map: tuple[FloatArray, FloatArray] | None = None
        self.state_correction: FloatArray | None = None

    def follow_state(self, A: Any, B: Any) -> None:
        """Keep, per hypothesis, how the state of the model ``x⁺ = A x + B v`` driven by its own
        past positions differs from the one driven by the positions handed on; :meth:`update`
        then gives the difference of the estimate it hands on as :attr:`state_correction`.

        A controller whose internal model runs on the positions it is handed (the hybrid MPC
        with the DMC bias) has that model's state wrong by the response to the positions it
        was told while the estimate was another: a failed break-away it believed, say. The
        output bias then takes the wrong response's opposite as a disturbance that stays,
        and the plan waits for a transient that is not there. Added to its state when the
        estimate changes, the correction makes the state the one the new estimate's history
        gives (exactly, the model being linear).

        Parameters
        ----------
        A : array_like, shape (n, n)
            The model's state matrix.
        B : array_like, shape (n, m)
            Its input matrix (the valves' positions).

        Raises
        ------
        ValidationError
            Matrices of the wrong shape.
        """
        a = np.asarray(A, dtype=float)
        b = np.asarray(B, dtype=float)
        n = a.shape[0] if a.ndim == 2 else -1
        if a.shape != (n, n):
            raise ValidationError("A", "a square matrix", f"<shape {a.shape}>")
        if b.shape != (n, self.model.n_inputs):
            raise ValidationError("B", f"shape ({n}, {self.model.n_inputs})", f"<shape {b.shape}>")
        self._state_map = (a, b[:, self._owner].T.copy())  # (B's column of each hypothesis' valve)
        self._D = np.zeros((self._owner.size, n))
        self.state_correction = np.zeros(n)

    @property
    def hypotheses(self) -> int:
        """How many candidate bands the bank tests (over all valves)."""
        return int(self._owner.size)

    def reset(self, position: Any, outputs: Any) -> None:
        """Start at rest: the valves at ``position``, the outputs measured there.

        Parameters
        ----------
        position : array_like, shape (m,)
            The valves' initial position (also their command).
        outputs : array_like, shape (p,)
            The outputs measured at the first sample.
        """
        model = self.model
        v0 = as_vector("position", position, model.n_inputs)
        y0 = as_vector("outputs", outputs, model.n_outputs)
        # at rest at v0, with the disturbances that explain the first outputs (least squares)
        n, nd = model.n_states, self._nd
        lhs = np.eye(n) - model.A
        x = np.linalg.lstsq(lhs, model.B @ v0, rcond=None)[0]
        Bw, Cw = self._Aa[:n, n:], self._Ca[:, n:]
        xw = np.linalg.lstsq(lhs, Bw, rcond=None)[0] if nd else np.zeros((n, 0))
        w = np.linalg.lstsq(model.C @ xw + Cw, y0 - model.C @ x, rcond=None)[0] if nd else np.zeros(0)
        xa = np.concatenate([x + xw @ w, w])
        H = self._owner.size
        self._V = np.tile(v0, (H, 1))  # each hypothesis' valve positions
        self._X = np.tile(xa, (H, 1))  # and its predictor's state
        self._S = np.zeros(H)  # its accumulated prediction error
        self._current = {j: self._initial_row(j, rows) for j, rows in self._rows_of.items()}
        self.backlash = self.backlash_initial.copy()
        if self.stiction_initial is not None:
            self.stiction_static, self.stiction_dynamic = (b.copy() for b in self.stiction_initial)
        self.position = v0.copy()
        self.switches = 0
        if self._state_map is not None:
            self._D = np.zeros((H, self._state_map[0].shape[0]))
            self.state_correction = np.zeros(self._D.shape[1])

    def _initial_row(self, j: int, rows: Any) -> int:
        """Valve ``j``'s hypothesis with the initial band (or pair of bands)."""
        if self._sticky[j] and self.stiction_initial is not None:
            fs0, fd0 = self.stiction_initial
            hit = (self._band[rows] == fs0[j]) & (self._dynamic[rows] == fd0[j])
        else:
            hit = self._band[rows] == self.backlash_initial[j]
        return int(rows[np.flatnonzero(hit)[0]])

    def update(self, command: Any, outputs: Any) -> FloatArray:
        """One sample: the command ``c(k−1)`` that was applied and the outputs ``y(k)`` it led to.

        Parameters
        ----------
        command : array_like, shape (m,)
            The last command sent to the valves.
        outputs : array_like, shape (p,)
            The outputs measured now.

        Returns
        -------
        ndarray, shape (m,)
            The estimated positions ``v(k−1)`` (a copy); :attr:`backlash` is updated too.
        """
        c = np.asarray(command, dtype=float)
        y = np.asarray(outputs, dtype=float)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(y))):
            if self._state_map is not None:  # (the model runs on, every position held)
                self._D = self._offsets_on(self._V[self._rows, self._owner], self._state_map)
                self.state_correction = np.zeros(self._D.shape[1])
            return self.position.copy()  # a lost sample: keep the estimate, learn nothing
        own, rows = self._owner, self._rows
        V = np.tile(c, (own.size, 1))  # valves without a band follow their command
        best = self.position.copy()
        for j in self.valves:  # the others at their best estimate, moved by its own band
            if self._sticky[j]:
                cur = self._current[j]
                best[j] = stiction_rule(best[j], c[j], self._band[cur], self._dynamic[cur])
            else:
                d = self.backlash[j]
                best[j] = max(c[j] - d, min(c[j] + d, best[j]))
            V[:, j] = best[j]
        mine = self._V[rows, own]
        moved = np.maximum(c[own] - self._band, np.minimum(c[own] + self._band, mine))
        if self._sticky_rows.size:  # the stiction rule on the sticky valves' pairs
            k = self._sticky_rows
            gap = c[own[k]] - mine[k]
            slip = np.abs(gap) > self._band[k]
            moved[k] = np.where(slip, c[own[k]] - np.sign(gap) * self._dynamic[k], mine[k])
        V[rows, own] = moved
        Xp = self._X @ self._Aa.T + V @ self._Ba.T
        E = y[None, :] - Xp @ self._Ca.T
        self._X = Xp + E @ self._K.T
        self._V = V
        self._S = self.forgetting * self._S + np.einsum("ij,ij->i", E, E)
        position = c.copy()
        for j, idx in self._rows_of.items():
            i = int(idx[np.argmin(self._S[idx])])
            cur = self._current[j]
            margin = _STICKY_MARGIN if self._sticky[j] else _SWITCH_MARGIN
            if self._S[cur] > (1.0 + margin) * self._S[i] + 1e-14:
                changed = self._band[i] != self._band[cur] or self._dynamic[i] != self._dynamic[cur]
                self._current[j], cur = i, i
                self.switches += int(changed)
            if self._sticky[j] and self.stiction_static is not None and self.stiction_dynamic is not None:
                self.stiction_static[j], self.stiction_dynamic[j] = self._band[cur], self._dynamic[cur]
            self.backlash[j] = (self._band[cur] + self._dynamic[cur]) / 2  # (f_s = f_d = d: a backlash valve)
            position[j] = V[cur, j]
        self.position = position
        if self._state_map is not None:  # each hypothesis' past positions against those handed on
            D = self._offsets_on(moved, self._state_map)
            correction = np.zeros(D.shape[1])
            for j, idx in self._rows_of.items():
                here = D[self._current[j]].copy()  # (0 but where the estimate changed)
                correction += here
                D[idx] -= here
            self._D, self.state_correction = D, correction
        return position.copy()

    def _offsets_on(self, mine: FloatArray, state_map: tuple[FloatArray, FloatArray]) -> FloatArray:
        """:meth:`follow_state`'s offsets one sample on: each hypothesis' state offset moved by
        the model and driven by its own valve's position ``mine`` (one per hypothesis) against
        the one handed on (:attr:`position`)."""
        A, B_own = state_map
        return self._D @ A.T + (mine - self.position[self._owner])[:, None] * B_own


def _stiction_pair(static: Any, dynamic: Any, m: int) -> tuple[FloatArray | None, FloatArray | None]:
    """The stiction estimates, checked: both or neither, ``0 ≤ f̂_d ≤ f̂_s``."""
    if static is None and dynamic is None:
        return None, None
    if static is None or dynamic is None:
        missing = "stiction_static_estimate" if static is None else "stiction_dynamic_estimate"
        raise ValidationError(missing, "given with the other stiction estimate", None)
    return checked_bands(static, dynamic, m)


def _stiction_grid(f_s: float, f_d: float, top: float) -> tuple[FloatArray, FloatArray]:
    """A sticky valve's hypotheses ``(f_s, f_d)``: the static bands around ``f̂_s`` (below
    ``top``), each with the dynamic bands at :data:`_DYNAMIC_RATIOS` of it, and the initial pair."""
    statics = np.unique(
        np.minimum(np.concatenate([[f_s], f_s * np.geomspace(*_STATIC_SPAN, _STATIC_POINTS)]), top)
    )
    fs_grid = np.repeat(statics, _DYNAMIC_RATIOS.size)
    fd_grid = fs_grid * np.tile(_DYNAMIC_RATIOS, statics.size)
    keep = ~((fs_grid == f_s) & (fd_grid == f_d))  # (the initial pair once, first)
    return np.concatenate([[f_s], fs_grid[keep]]), np.concatenate([[f_d], fd_grid[keep]])


class EstimatedValveState:
    """A controller that reads valve positions, given positions estimated from the outputs.

    Each step, :class:`ValveStateEstimator` turns the last command and the measured outputs
    into ``v̂(k−1)`` and a band estimate, and the wrapped controller (one that reads
    positions, e.g. ``HybridMPC(..., measured_position=True)``) is stepped with them as if a
    positioner had measured them. Positions in the measurement are ignored: this is for
    valves without a positioner. With stiction estimates the controller plans with the
    estimate's bands, and a controller with ``position_response`` (the hybrid MPC with the
    DMC bias) has its internal model's state corrected whenever the estimate changes its
    mind about past positions (:meth:`ValveStateEstimator.follow_state`); on backlash valves
    the state is left as the controller keeps it.

    Parameters
    ----------
    controller : Controller
        The controller to drive; it must read positions (``uses_position``).
    estimator : ValveStateEstimator
        The estimator, on the controller's model.

    Attributes
    ----------
    band_history : list of ndarray
        The band estimate after each step.

    Raises
    ------
    ValidationError
        A controller that does not read positions, or of another size than the estimator.

    Examples
    --------
    >>> from backlash_mpc import HybridMPC, MPCSettings, PlantSimulator, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> valve = Valve(0.02, -1, 1)
    >>> hybrid = HybridMPC(model, MPCSettings(), valve=valve, backlash_estimate=[0.01],
    ...                    measured_position=True)
    >>> ctrl = EstimatedValveState(hybrid, ValveStateEstimator(model, [0.01], [-1], [1]))
    >>> sim = PlantSimulator(model, valve, 40, setpoint=0.3)
    >>> ctrl.reset(sim.position, sim.command0)
    >>> while not sim.finished:
    ...     _ = sim.step(ctrl.step(sim.measurement(), sim.setpoint).command)
    >>> bool(abs(sim.y[0] - 0.3) < 0.01)
    True
    """

    uses_position = False  # it estimates them

    def __init__(self, controller: Any, estimator: ValveStateEstimator) -> None:
        if not getattr(controller, "uses_position", False):
            raise ValidationError(
                "controller", "a controller that reads valve positions (measured_position=True)", controller
            )
        model = estimator.model
        if controller.n_inputs != model.n_inputs or controller.n_outputs != model.n_outputs:
            raise ValidationError(
                "estimator",
                f"a model of {controller.n_inputs} inputs and {controller.n_outputs} outputs",
                f"<{model.n_inputs} inputs, {model.n_outputs} outputs>",
            )
        self.controller = controller
        self.estimator = estimator
        # with the stiction rule, the pair of bands the controller plans with follows the estimate
        own = getattr(controller, "stiction_estimates", None)
        if estimator.stiction_initial is not None and own is None:
            raise ValidationError(
                "controller",
                "a controller with the stiction rule (the estimator has stiction estimates)",
                controller,
            )
        self._bands_initial: tuple[FloatArray, FloatArray] | None = (
            own if estimator.stiction_initial is not None else None
        )
        self._bands = self._bands_initial
        # with the stiction rule, a controller whose model runs open loop on the positions: its
        # state follows the estimate (the backlash path is left as its study measured it)
        response = getattr(controller, "position_response", None)
        self._corrects_state = self._bands is not None and response is not None
        if self._bands is not None and response is not None:
            estimator.follow_state(response[0], response[1])
        self.n_inputs = controller.n_inputs
        self.n_outputs = controller.n_outputs
        self.band_history: list[FloatArray] = []
        self._u0: FloatArray = np.zeros(self.n_inputs)
        self._last: FloatArray | None = None

    def __getattr__(self, name: str) -> Any:  # the wrapped controller's settings and state
        if name in ("controller", "estimator"):
            raise AttributeError(name)
        return getattr(self.controller, name)

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        """Start a run (see :meth:`Controller.reset <backlash_mpc.control.base.Controller.reset>`).

        Parameters
        ----------
        u0 : array_like, shape (m,), optional
            The valves' position at the start.
        command0 : array_like, shape (m,), optional
            Their command at the start.
        """
        self.controller.reset(u0, command0)
        self._u0 = np.zeros(self.n_inputs) if u0 is None else np.asarray(u0, dtype=float).copy()
        self._last = None
        self.band_history = []
        if self._bands_initial is not None:  # the controller's own bands again
            self._plan_with(*self._bands_initial)

    def step(self, measurement: Any, setpoint: Any = None) -> StepResult:
        """One sample: estimate ``v(k−1)``, then step the wrapped controller with it.

        Parameters
        ----------
        measurement : Measurement or array_like, shape (p,)
            The measured outputs (positions in it are ignored).
        setpoint : array_like, shape (p,), optional
            The setpoints.

        Returns
        -------
        StepResult
            The wrapped controller's.
        """
        y = outputs_of(measurement)
        if self._last is None:
            self.estimator.reset(self._u0, y)
            position = self._u0.copy()
        else:
            position = self.estimator.update(self._last, y)
        self.band_history.append(self.estimator.backlash.copy())
        static, dynamic = self.estimator.stiction_static, self.estimator.stiction_dynamic
        if static is not None and dynamic is not None:  # the plan's bands follow the estimate
            self._plan_with(static, dynamic)
        correction = self.estimator.state_correction
        if self._corrects_state and correction is not None and np.any(correction):
            self.controller.correct_state(correction)  # (the past positions the estimate now gives)
        disturbances = getattr(measurement, "measured_disturbances", None)
        result = self.controller.step(Measurement(y, position, disturbances), setpoint)
        self._last = np.asarray(result.command, dtype=float).copy()
        return result

    def _plan_with(self, static: FloatArray, dynamic: FloatArray) -> None:
        """Have the controller plan with the bands ``static, dynamic`` (rebuilt only when they
        differ from those it plans with; nothing without stiction estimates)."""
        if self._bands is None:
            return
        if not (np.array_equal(static, self._bands[0]) and np.array_equal(dynamic, self._bands[1])):
            self._bands = (static.copy(), dynamic.copy())
            self.controller.set_stiction_estimates(*self._bands)

    def summary(self) -> dict[str, Any]:
        """What the estimate did over the run: the initial and final band, how often it changed,
        and whether the data ever told the hypotheses apart.

        Returns
        -------
        dict
            ``backlash_initial``, ``backlash_final`` (lists), ``switches`` (int) and
            ``informative`` (False: the initial band was kept throughout); with stiction
            estimates also ``stiction_initial`` and ``stiction_final`` (``[f_s, f_d]``, each a
            list per valve).
        """
        est = self.estimator
        out: dict[str, Any] = {
            "backlash_initial": est.backlash_initial.tolist(),
            "backlash_final": est.backlash.tolist(),
            "switches": est.switches,
            "informative": est.switches > 0,
        }
        static, dynamic = est.stiction_static, est.stiction_dynamic
        if est.stiction_initial is not None and static is not None and dynamic is not None:
            out["stiction_initial"] = [band.tolist() for band in est.stiction_initial]
            out["stiction_final"] = [static.tolist(), dynamic.tolist()]
        return out
