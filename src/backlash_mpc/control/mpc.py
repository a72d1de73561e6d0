"""Standard MPC in velocity form, condensed into one QP per step.

Decision ``z = [Δu(k); …; Δu(k+M−1)]`` (plus one slack per soft-limited output).
``u(k+i) = u(k−1) + Σ_{l ≤ min(i, M−1)} Δu(k+l)``, held after the control horizon. The cost
is::

    J = Σ_{j=1..P} ‖ŷ(k+j|k) − r‖²_Q + Σ_{i<M} ( ‖Δu(k+i)‖²_R + ‖u(k+i) − u_irv‖²_S )
        + ‖x̂(k+P|k) − x_ss(u(k+M−1))‖²_{Q_f} + ρ₁ 1ᵀε + ρ₂ ‖ε‖²

with hard input and move limits and soft output limits
``y_min − ε ≤ ŷ(k+j|k) ≤ y_max + ε`` (one slack per output, on the predictions the moves
can influence: those inside the dead time are left out). ``x_ss(u) = (I − A)⁻¹ B u`` is the equilibrium of the
final input. The Hessian is constant: it is built, and the solver workspace set up, once;
each step rewrites only the linear term and the bounds.

The estimator (:mod:`.estimators`) is by default the DMC output bias: the internal model runs
open loop on the controller's own intended positions ``u`` and ``b = y − C x̂`` is held over
the horizon, which gives offset-free control of asymptotically constant disturbances.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._validation import FloatArray, as_vector
from ..errors import ModelError, ValidationError, ValidationTypeError
from ..plant.models import LinearModel, rest_state
from ..plant.valves import Valve
from . import reference
from .base import Measurement, MPCSettings, StepResult, all_finite, floats
from .compiled import _OPTIMAL, CompiledStep
from .condense import (
    check_memory,
    condense_cost,
    prediction,
    reachable_states,
    soft_limit_bounds,
    soft_limit_rows,
    step_map,
    terminal_bounds,
    terminal_rows,
)
from .estimators import feed_measured, internal_model, make_estimator
from .problem import QPDescription
from .solvers import (
    BINARY,
    EQUALITY,
    INEQUALITY,
    USABLE,
    QPProblem,
    QPSolver,
    SolveOutcome,
    SolveStatus,
    make_solver,
)
from .tuning import refuse_backlash_keyword, resolve_tuning, with_valve_limits
from .valve_models.base import IdealValve, ValveModel

STATUS_HELD_BAD_MEASUREMENT = "bad_measurement"
_FLOAT = np.dtype(float)  # (the float64 of arrays made as usual, compared by identity)
_NDARRAY = np.ndarray  # (a global: Python 3.11 looks np.ndarray up in numpy's module generically)
_new = object.__new__


#: The widest rows (nonzeros of ``[A B]``) the state update sums by its rows' nonzeros; wider
#: ones take the dense product (the numpy path then adds a ufunc call per column)
UPDATE_WIDTH = 4


def update_slots(AB: FloatArray, width: int = UPDATE_WIDTH, pad: int = 0) -> tuple[Any, FloatArray] | None:
    """``[A B]`` by its rows' nonzeros, for the state update ``x̂⁺ = [A B] [x̂; u]``: each row's
    columns and values (``(n, w)`` each, ``w`` the most nonzeros of a row; a shorter row's
    tail is column ``pad`` with value 0, which adds an exact zero), or None where ``w``
    exceeds ``width`` (the dense product then). An internal model's delays make most of its
    rows shifts: ``[A B]`` at the paper's size has 77 nonzeros of 1,890, at most 3 a row, and
    the sum over them costs the compiled step a tenth of BLAS's product. (The plant's own
    update, ``sim.simulation.PlantRows``, takes its slots from here too.)

    Both steps sum row ``i`` as ``((p₀ + p₁) + p₂) …`` with ``pₛ = values[i, s] ·
    [x̂; u][columns[i, s]]`` (the numpy path by ``np.add.reduce`` over the slots, which adds
    them one after the other; the compiled step over the nonzero values alone
    (:func:`slot_nonzeros`), from 0, which a ±0 leaves as it is), so the numpy path and the
    compiled step advance x̂ alike, bit for bit (the sign of a sum that is zero aside).

    Parameters
    ----------
    AB : ndarray, shape (n, n + m)
        ``[A B]``.
    width : int, default UPDATE_WIDTH
        The widest rows taken.
    pad : int, default 0
        The column a shorter row's tail reads.

    Returns
    -------
    (columns, values) or None
        ``columns`` int64 and ``values`` float64, shape ``(n, w)``.

    Examples
    --------
    >>> import numpy as np
    >>> cols, vals = update_slots(np.array([[0.0, 1.0, 0.0], [0.5, 0.0, 2.0]]))
    >>> cols.tolist(), vals.tolist()
    ([[1, 0], [0, 2]], [[1.0, 0.0], [0.5, 2.0]])
    >>> update_slots(np.ones((2, 6))) is None
    True
    """
    at, col = np.nonzero(AB)  # (row by row, each row's in the order of its columns)
    count = np.bincount(at, minlength=AB.shape[0])
    w = max(1, int(count.max(initial=0)))
    if w > width:
        return None
    slot = np.arange(len(at)) - (np.cumsum(count) - count)[at]  # (each one's place in its row)
    cols = np.full((AB.shape[0], w), pad, dtype=np.int64)
    vals = np.zeros((AB.shape[0], w))
    cols[at, slot], vals[at, slot] = col, AB[at, col]
    return cols, vals


def slot_nonzeros(slots: tuple[Any, FloatArray]) -> tuple[Any, Any, FloatArray]:
    """The nonzeros of :func:`update_slots`' slots, row by row and in each row in the order of
    its columns: what the compiled steps sum (the slots' padding left out).

    Parameters
    ----------
    slots : (columns, values)
        :func:`update_slots`' result.

    Returns
    -------
    (rows, columns, values)
        int64, int64 and float64, one entry per nonzero.

    Examples
    --------
    >>> import numpy as np
    >>> rows, cols, vals = slot_nonzeros(update_slots(np.array([[0.0, 1.0, 0.0], [0.5, 0.0, 2.0]])))
    >>> rows.tolist(), cols.tolist(), vals.tolist()
    ([0, 1, 1], [1, 0, 2], [1.0, 0.5, 2.0])
    """
    at, s = np.nonzero(slots[1])
    return at, slots[0][at, s], slots[1][at, s]


class MPC(CompiledStep):
    """Standard MPC with move suppression, IRVs, input/move limits and soft output limits.

    Parameters
    ----------
    model : LinearModel
        Internal model (discrete time). Disturbance channels are ignored (unmeasured);
        only the states reachable from the inputs are kept.
    settings : MPCSettings, optional
        Tuning; keyword arguments override single fields.
    valve : Valve, optional
        The valves the controller drives: their command limits are used where the settings
        give none.
    valve_model : ValveModel, optional
        The controller's model of its valves, which adds its blocks of variables, rows and
        parameters to the QP and its per-step update (``backlash_mpc.control.valve_models``;
        default: the ideal valve, the standard MPC). ``MIQPMPC`` and ``HybridMPC`` pass
        theirs.
    **overrides
        Single :class:`~backlash_mpc.MPCSettings` fields, replacing the settings' (e.g.
        ``prediction_horizon=10``).

    Raises
    ------
    ValidationTypeError
        ``model`` is not a :class:`~backlash_mpc.plant.models.LinearModel` (or
        ``settings`` not an :class:`~backlash_mpc.MPCSettings`, ``valve`` not a
        :class:`~backlash_mpc.Valve`).
    ValidationError
        A keyword that is not a settings field (``backlash=`` is refused: the controller's
        ``d̂`` is ``backlash_estimate=``), or a setting out of its range (the error names
        the field and index).
    ModelError
        The model has direct feedthrough, or the estimator cannot be built for it.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import TransferMatrix, MPC
    >>> plant = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> mpc = MPC(plant, prediction_horizon=10, move_weight=0.1, input_min=-1, input_max=1)
    >>> res = mpc.step(np.array([0.0]), setpoint=np.array([0.5]))
    >>> bool(res.success), res.command.shape
    (True, (1,))
    """

    def __init__(
        self,
        model: LinearModel,
        settings: MPCSettings | None = None,
        *,
        valve: Valve | None = None,
        valve_model: ValveModel | None = None,
        **overrides: Any,
    ) -> None:
        if not isinstance(model, LinearModel):
            raise ValidationTypeError(
                "model", "a LinearModel (use TransferMatrix.discretize)", type(model).__name__
            )
        if valve_model is not None and not isinstance(valve_model, ValveModel):
            raise ValidationTypeError("valve_model", "a ValveModel", type(valve_model).__name__)
        self.valve_model = self._vm = IdealValve() if valve_model is None else valve_model
        settings = MPCSettings.checked(settings)
        if overrides:
            refuse_backlash_keyword(overrides)
            unknown = sorted(set(overrides) - set(MPCSettings.__dataclass_fields__))
            if unknown:
                raise ValidationError(unknown[0], "one of the MPCSettings fields", unknown[0])
            settings = settings.replace(**overrides)
        settings = with_valve_limits(settings, valve, model.n_inputs)
        self.settings = settings
        if np.any(model.D != 0):
            raise ModelError(
                "the controller needs a strictly proper model, but some element has direct "
                "feedthrough (a pure gain with zero delay); give it a delay or a time constant"
            )
        # the plant model, with held states for measured disturbances and input disturbances
        im = internal_model(model, settings.estimator, settings.terminal_weight)
        keep = reachable_states(im.A, im.drive)
        self.model = model
        self._A, self._B, self._C = im.A[np.ix_(keep, keep)], im.B[keep], im.C[:, keep]
        self._states_kept = keep
        self._measured_states, self._disturbance_states, self._plant_states = im.kept(keep)
        self._n_measured = len(self._measured_states)  # (read each step: a numpy attribute costs more)
        self.n_inputs = m = model.n_inputs
        self.n_outputs = p = model.n_outputs
        self._p_shape = (p,)
        n = self._A.shape[0]
        t = resolve_tuning(settings, m, p, model.n_states, keep)
        check_memory(t.P, t.M, n, m, p, settings.memory_limit)  # before allocating anything P-sized
        self.P = t.P
        self.M = t.M
        self.Q = t.Q
        self.R = t.R
        self.S = t.S
        self.irv = t.irv
        self.input_min = t.input_min
        self.input_max = t.input_max
        self.command_min = t.command_min
        self.command_max = t.command_max
        self.move_max = t.move_max
        self.output_min = t.output_min
        self.output_max = t.output_max
        self.rho1 = t.rho1
        self.rho2 = t.rho2
        self.Qf = t.Qf
        self._default_setpoint = t.default_setpoint  # (as_vector's already: see the property)
        self.terminal = t.terminal
        self.terminal_step = t.terminal_step
        self._n, self._m, self._p = n, m, p
        s = settings
        self.estimator = make_estimator(
            s.estimator, self._A, self._C, s, self._measured_states, self._disturbance_states
        )
        self._build_prediction()
        self._solver: QPSolver = make_solver(s.solver, s.solver_options)
        self._set_up_problem()
        self._compiled = True
        self._fast: Any = None  # the compiled step's set-up (None: the numpy path) ...
        self._fast_for: Any = None  # ... made for this solver adapter
        self.reset()

    # --- construction ------------------------------------------------------------------

    def _build_prediction(self) -> None:
        pr = prediction(
            self._A,
            self._B,
            self._C,
            self.P,
            self.M,
            self.terminal_step,
            bool(np.any(self.Qf != 0)) or self.terminal != "none",
        )
        self._pred = pr
        self._CPhi, self._CGu, self._G, self._T, self._Xss = pr.CPhi, pr.CGu, pr.G, pr.T, pr.Xss

    def _set_up_problem(self) -> None:
        """Build the QP, hand it to the solver and let the valve model finish its set-up (at
        construction, and when a controller plans with new valve estimates)."""
        self._build_problem()
        self._solver.setup(self._problem)
        self._vm.ready(self)

    def _build_problem(self) -> None:
        """Describe the QP (:class:`.problem.QPDescription`): θ = [x̂; u_prev; b; r; the valve
        model's; 1], the moves and slacks, the input, soft output and terminal rows, then the
        valve model's blocks; the cost is built on the output bias b, and the step map then
        carries the measurement y in that slot (``b = y − C x̂`` folded into K)."""
        vm = self._vm
        vm.configure(self)
        n, m, p, P, M = self._n, self._m, self._p, self.P, self.M
        nz = M * m
        soft = np.isfinite(self.output_min) | np.isfinite(self.output_max)
        self._soft_outputs = np.flatnonzero(soft)
        ns = len(self._soft_outputs)
        own = [("x", n), ("u", m), ("b", p), ("r", p)]
        qp = QPDescription([*own, *vm.parameter_blocks(self), ("one", 1)])
        self._qp = qp
        self._lay = lay = qp.parameters
        nth = qp.n_parameters
        # residual blocks r = L z + Mθ θ with weights W; cost = Σ rᵀ W r
        blocks: list[tuple[Any, Any, Any]] = []
        # tracking
        Mt = np.zeros((P * p, nth))
        Mt[:, lay["x"]] = self._CPhi
        Mt[:, lay["u"]] = self._CGu
        Mt[:, lay["b"]] = np.tile(np.eye(p), (P, 1))
        Mt[:, lay["r"]] = -np.tile(np.eye(p), (P, 1))
        self.Q_samples = vm.output_weight(self)  # (P, p): the valve model may weight the tail
        blocks.append((self._G, Mt, self.Q_samples.ravel()))
        blocks.extend(vm.cost_blocks(self, lay, nth))  # (the valve model's: the settled tail)
        # move suppression
        blocks.append((np.eye(nz), np.zeros((nz, nth)), np.tile(vm.move_weight(self), M)))
        # IRVs
        Mi = np.zeros((nz, nth))
        Mi[:, lay["u"]] = np.tile(np.eye(m), (M, 1))
        Mi[:, lay["one"]] = -np.tile(self.irv, M)[:, None]
        self.S_moves = vm.irv_weight(self)  # (M, m): the valve model may spread S over the moves
        blocks.append((self._T, Mi, self.S_moves.ravel()))
        # terminal
        if np.any(self.Qf != 0):
            last = np.kron(np.ones((1, M)), np.eye(m))
            pr = self._pred
            Lf = pr.GzP - self._Xss @ last
            Mf = np.zeros((n, nth))
            Mf[:, lay["x"]] = pr.AP
            Mf[:, lay["u"]] = pr.SP - self._Xss
            self._terminal_blocks: tuple[Any, Any] | None = (Lf, Mf)
        else:
            self._terminal_blocks = None
        Hz, Fz, Lc = condense_cost(blocks, self._terminal_blocks, self.Qf, nz, nth)
        dmax = np.tile(self.move_max, M)
        qp.add_variables("moves", np.tile(-self.move_max, M), dmax, hessian=Hz, linear=Fz)
        H_slack, f_slack = 2 * self.rho2 * np.eye(ns), np.full(ns, self.rho1)
        qp.add_variables("slacks", np.zeros(ns), np.full(ns, np.inf), None, H_slack, f_slack)
        self._nz, self._ns = nz, ns
        vm.variables(self, qp)  # the valve model's (binaries etc.)
        self._nv = nv = qp.n_variables
        self._ne = nv - nz - ns
        # input limits for moves i ≥ 1 (i = 0 is folded into the simple bounds); both sides
        # set per step in the step map
        Ain = np.zeros((max(M - 1, 0) * m, nv))
        Ain[:, :nz] = self._T[m:]
        self._row_input = qp.add_rows("input", Ain, np.full(len(Ain), -np.inf), np.full(len(Ain), np.inf))
        # soft output limits: G_j z − ε ≤ y_max − F_j and G_j z + ε ≥ y_min − F_j (one-sided:
        # the step map sets only the limited side)
        limited = soft_limit_rows(self._G, self._soft_outputs, self.output_min, self.output_max, P, p, nv)
        self._soft_rows = []
        for side, i, idx, Ar in limited:
            inf = np.full(len(idx), np.inf)
            span = qp.add_rows(f"output_{'max' if side > 0 else 'min'}[{i}]", Ar, -inf, inf)
            self._soft_rows.append((span, side, i, idx))
        # terminal equality: steady state of the final input at the setpoint, or x̂(k+N) = x_ss
        At, self._terminal_outputs = terminal_rows(
            self.terminal, self.Q, self._C, self._Xss, self._pred.GzNt, m, M, n, nv
        )
        zt = np.zeros(At.shape[0])
        self._terminal_rows = qp.add_rows("terminal", At, zt, zt, np.full(len(zt), EQUALITY))
        vm.rows(self, qp)  # the valve model's
        H, F, Lc, A, self._lower0, self._upper0, kind = qp.assemble(Lc)
        self._Lc = Lc
        self._H, self._F = H, F
        self._problem = QPProblem(
            self._H, self._F[:, lay["one"]].ravel().copy(), A, self._lower0.copy(), self._upper0.copy(), kind
        )
        self._theta = np.zeros(nth)
        self._theta[lay["one"]] = 1.0
        self._build_step_map()

    def _build_step_map(self) -> None:
        """Write the per-step data as one affine map of θ, so a step is one matrix-vector
        product: ``v = K θ`` holds the linear term ``f``, every bound that changes and a factor
        of the constant (``‖Lc θ‖²``).

        The bounds are affine in θ except the first move's box, which is intersected with the
        move limits per step (``max``/``min``). A side without a limit comes out of the
        product as exactly ±inf.
        """
        m, M, nv = self._m, self.M, self._nv
        lay = self._lay
        nth = lay["one"].stop
        one = lay["one"].start
        ux = np.arange(lay["u"].start, lay["u"].stop)
        xs, bs, rs = lay["x"], lay["b"], lay["r"]
        nall = len(self._lower0)
        Klo, Khi = np.zeros((nall, nth)), np.zeros((nall, nth))
        clo, chi = self._lower0.copy(), self._upper0.copy()
        # first move: u_min − u ≤ Δu(k) ≤ u_max − u (then ∩ [−Δu_max, Δu_max], per step)
        for j in range(m):
            clo[j], chi[j] = self.input_min[j], self.input_max[j]
            Klo[j, ux[j]] = Khi[j, ux[j]] = -1.0
        # input limits of the later moves: rows T_i z with u_min − u ≤ · ≤ u_max − u
        for i in range(1, M):
            for j in range(m):
                k = nv + (i - 1) * m + j
                clo[k], chi[k] = self.input_min[j], self.input_max[j]
                Klo[k, ux[j]] = Khi[k, ux[j]] = -1.0
        bounds = (Klo, clo, Khi, chi)
        free = (self._CPhi, self._CGu)
        soft_limit_bounds(bounds, self._soft_rows, self.output_min, self.output_max, free, lay, nv)
        if self.terminal != "none":
            rows = np.arange(nv + self._terminal_rows.start, nv + self._terminal_rows.stop)
            Kt = terminal_bounds(self.terminal, self._terminal_outputs, self._C, self._Xss, self._pred, lay)
            Klo[rows], Khi[rows] = Kt, Kt
            clo[rows], chi[rows] = 0.0, 0.0
        self._vm.bound_maps(self, self._qp, Klo, clo, Khi, chi)  # the valve model's rows
        self._step_bounds = self._vm.has_step_bounds
        K = step_map(self._F, (Klo, clo, Khi, chi), self._Lc, one, xs, bs, self._C)
        self._K_step = K
        self._v = np.zeros(K.shape[0])
        v = self._v
        self._v_f = v[:nv]
        self._v_lower = v[nv : nv + nall]
        self._v_upper = v[nv + nall : nv + 2 * nall]
        self._v_const = v[nv + 2 * nall :]
        self._v_lo_m, self._v_hi_m = v[nv : nv + m], v[nv + nall : nv + nall + m]
        self._clamp_moves = bool(np.any(np.isfinite(self.move_max)))
        self._neg_move_max = -self.move_max
        self._sl_x, self._sl_u, self._sl_y, self._sl_r = xs, lay["u"], bs, rs
        self._xu = self._theta[xs.start : lay["u"].stop]  # x̂ and u are next to each other in θ
        self._cu_min = np.concatenate([self.command_min, self.input_min])
        self._cu_max = np.concatenate([self.command_max, self.input_max])
        self._AB = np.ascontiguousarray(np.hstack([self._A, self._B]))
        self._update_slots = update_slots(self._AB)
        if self._update_slots is not None:  # (slot by slot, (w, n): the products' buffer)
            self._update_t = tuple(np.ascontiguousarray(a.T) for a in self._update_slots)
            self._update_p = np.empty(self._update_t[1].shape)
        self._sl_extra = slice(rs.stop, lay["one"].start)  # the valve model's blocks of θ
        self._has_extra_theta = lay["one"].start > rs.stop

    # --- running -----------------------------------------------------------------------

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        """Start again with the plant at rest: intended positions ``u0`` (default: clipped
        0), last command ``command0`` (default ``u0``), internal model at the steady state
        of ``u0``.

        Parameters
        ----------
        u0 : array_like, shape (m,), optional
            The intended positions (valve positions) at the start, in input units.
        command0 : array_like, shape (m,), optional
            The last command, in input units.

        Raises
        ------
        ValidationError
            A vector of the wrong length or not finite.
        """
        m = self._m
        u = np.zeros(m) if u0 is None else as_vector("u0", u0, m)
        self._u = np.clip(u, self.input_min, self.input_max)
        c = self._u.copy() if command0 is None else as_vector("command0", command0, m)
        self._c = np.clip(c, self.command_min, self.command_max)
        self._c.flags.writeable = False  # the state is read-only (results share it)
        n = self._n
        x = np.zeros(n)
        if np.any(self._u != 0):  # the plant states at rest under u0 (held states at 0)
            ps = self._plant_states
            x[ps] = rest_state(self._A[np.ix_(ps, ps)], self._B[ps], self._u)
        self._state_into_theta(x, self._u)
        self.estimator.reset()
        self._u.flags.writeable = False
        self._k = 0
        self._sud = self._vm.reset(self)  # the valve state the compiled kernel holds

    def _state_into_theta(self, x: FloatArray, u: FloatArray) -> None:
        """The state ``x̂`` and ``u`` put into θ, where each step's product reads them (``x̂``
        then a view of θ, which the steps update in place)."""
        self._x = self._theta[self._sl_x]
        self._x[:] = x
        self._theta[self._sl_u] = u

    @property
    def default_setpoint(self) -> FloatArray:
        """The setpoint a step without one tracks, shape (p,): made a float vector when set,
        as the compiled step reads it as one (its entry takes float64 vectors unchecked).

        Raises
        ------
        ValidationError
            A value that is not ``p`` finite numbers.
        """
        return self._default_setpoint

    @default_setpoint.setter
    def default_setpoint(self, value: Any) -> None:
        self._default_setpoint = as_vector("default_setpoint", value, self._p)

    @property
    def last_command(self) -> FloatArray:
        return self._c.copy()

    @property
    def last_intended(self) -> FloatArray:
        return self._u.copy()

    @property
    def uses_position(self) -> bool:
        """Whether :meth:`step` takes the valves' measured position (its valve model's)."""
        return self._vm.uses_position

    def step(self, measurement: Measurement | Any, setpoint: Any = None) -> StepResult:
        """One control step: a :class:`~.base.Measurement` (or the outputs ``y(k)`` alone,
        shape (p,)) → command ``c(k)``.

        Its ``positions`` (the valves' measured ``v(k−1)``) are read by controllers whose
        ``uses_position`` is true (the hybrid MPC with a measured position). Its
        ``measured_disturbances`` (shape (nm,), the model's measured disturbance channels in
        the order of ``model.measured_disturbances``) are required when the model has any:
        they are fed forward, held over the horizon.

        ``setpoint`` (shape (p,)) defaults to the settings' setpoint. A non-finite
        measurement holds the last command and reports ``"bad_measurement"``.

        Parameters
        ----------
        measurement : Measurement or array_like, shape (p,)
            What was measured at this sample.
        setpoint : array_like, shape (p,), optional
            The setpoints, in output units.

        Returns
        -------
        StepResult
            The command (always finite and within the command limits), the plan, the
            solver's status and statistics; on a failed solve the last command, held.

        Raises
        ------
        ValidationError
            A measurement or setpoint of the wrong shape (a NaN in it holds instead).

        Examples
        --------
        >>> import numpy as np
        >>> from backlash_mpc import TransferMatrix
        >>> mpc = MPC(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0))
        >>> mpc.reset()
        >>> mpc.step([0.0], [0.5]).status, mpc.step([np.nan], [0.5]).status
        ('optimal', 'bad_measurement')
        """
        measured_disturbance = None
        if type(measurement) is Measurement:
            if measurement.positions is not None and self._vm.uses_position:
                self._vm.take_position(self, measurement.positions)
            measured_disturbance = measurement.measured_disturbances
            measurement = measurement.outputs
        p = self._p
        y = measurement  # (a float64 array of the shape as it is, as floats would give it;
        # ndim and len cost less than the shape's tuple and its comparison)
        if type(y) is not _NDARRAY or y.dtype is not _FLOAT or y.ndim != 1 or len(y) != p:
            y = floats(measurement)
            if y.shape != self._p_shape:  # (as_vector names the field, for a string too)
                y = as_vector("measurement", measurement, p, finite=False, allow_nan=True)
        if setpoint is None:
            r = self._default_setpoint
        else:
            r = setpoint
            if type(r) is not _NDARRAY or r.dtype is not _FLOAT or r.ndim != 1 or len(r) != p:
                r = floats(setpoint)
                if r.shape != self._p_shape:
                    r = as_vector("setpoint", setpoint, p)
        if self._n_measured and not feed_measured(self._x, self._measured_states, measured_disturbance):
            msg = "measured disturbance is not finite; held the last command"
            return self._hold(STATUS_HELD_BAD_MEASUREMENT, msg, 0.0)
        if self.estimator.corrects and all_finite(y):  # (a bad measurement corrects nothing)
            y = self.estimator.correct(self._x, y)
        if self._fast_for is not self._solver:  # first step, or a new solver adapter
            self.prepare()
        fast = self._fast
        if fast is not None and not self._fast_plain:
            fast = self._vm.select_kernel(self, fast, y)  # (the valve model's choice this step)
        if fast is not None:  # the compiled step (written out here: a call less a step)
            seen = self._fast_seen
            if self._c is not seen[0] or self._sud is not seen[1]:
                self._hand_over(fast)
            rows = self._rows
            i = rows.i  # a fresh row (OutRows): the command and u are handed out as its views
            if i == rows.rows:
                rows.refill()
                i = 0
            rows.i = i + 1
            rows.cell[2] = i
            # (row i's views: the next of each of the block's iterators, which follow i)
            command, u_new, moves = next(rows.next_views)
            entry, table = fast.entry, fast.table  # (fast.entry(...) would look entry up generically)
            flag, objective, solve_time, iterations, nodes = entry(y, r, table)
            if flag == 1:  # optimal, the usual case: _kernel_result's, written out
                self._kernel_at, self._kernel_row = rows.outs, i
                self._kernel_u_prev = self._u
                self._u = u_new
                self._c = seen[0] = command
                self._k += 1
                # the result made and its slots set here: StepResult(...) costs about a third
                # more (Python 3.11 calls a class's __init__ through its generic path)
                res = _new(StepResult)
                res.command = command
                res.intended = u_new
                res.moves = moves
                res.status = _OPTIMAL
                res.success = True
                res.objective = objective
                res.solve_time = solve_time
                res.message = ""
                res.nodes = nodes
                res.iterations = iterations
                return res
            held = self._kernel_result(rows.outs[i], flag, objective, solve_time, iterations, nodes)
            if held is not None:
                return held  # (None: a measurement or setpoint not finite, reported below)
        self._fill_theta(y, r)
        # the rest of θ (state, u, direction) is finite: one test covers y and r
        if not all_finite(self._theta):
            if not all_finite(r):
                as_vector("setpoint", setpoint, self._p)  # raises, naming the field
            return self._hold(
                STATUS_HELD_BAD_MEASUREMENT, "measurement is not finite; held the last command", 0.0
            )
        try:
            out, cres = self._solve_step()
        except Exception as exc:  # noqa: BLE001 - an adapter must not take the controller down
            why = f"solver raised {type(exc).__name__}: {exc}; held the last command"
            return self._hold(SolveStatus.FAILED.value, why, 0.0)
        status = out.status
        if status not in USABLE:
            why = f"solver: {out.message}; held the last command"
            return self._hold(status._value_, why, out.solve_time, out.nodes, out.iterations)
        z = out.x
        if not all_finite(z):
            why = "solver returned a non-finite point; held"
            return self._hold(SolveStatus.FAILED.value, why, out.solve_time, out.nodes, out.iterations)
        m = self._m
        moves = z[: self._nz].reshape(self.M, m)  # z is the step's own (SolveOutcome.x)
        du = moves[0]
        # command and intended position side by side in one fresh buffer: clipped together,
        # handed out as read-only views (the controller keeps them as its state)
        cu = np.empty(2 * m)
        command, u_new = cu[:m], cu[m:]
        np.add(self._u, du, out=u_new)
        command[:] = u_new
        self._vm.apply(self, command, u_new, du, z)  # the valve model's command and position
        objective = out.objective + float(cres @ cres) - self._vm.regularisation(self, z)
        # (np.clip's own dispatch costs more than the two ufuncs)
        np.maximum(cu, self._cu_min, out=cu)
        np.minimum(cu, self._cu_max, out=cu)
        cu.setflags(write=False)
        self._advance(u_new, command, z)
        message = out.message if status is not SolveStatus.OPTIMAL else ""
        # (status._value_: what .value returns, without the descriptor's cost)
        t, nodes, iters = out.solve_time, out.nodes, out.iterations
        return StepResult(command, u_new, moves, status._value_, True, objective, t, message, nodes, iters)

    def loop_step(self) -> Any:
        """The compiled step when every step of this controller is the kernel's alone (a
        standard or MIQP MPC as built, its set-up made, no measured disturbances or
        positions, an estimator without a correction): what a closed loop compiled end to
        end may call in its place (``fast.kernel.closed_loop``); else None.

        Returns
        -------
        CompiledStep or None
            The kernel and its arguments (``fast.layout.CompiledStep``), or None.

        Examples
        --------
        >>> from backlash_mpc import TransferMatrix
        >>> mpc = MPC(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0))
        >>> mpc.loop_step() is None  # (no set-up made yet)
        True
        >>> mpc.ensure_prepared()
        >>> mpc.loop_step() is mpc._fast
        True
        """
        from ..fast.loader import step_kernel

        fast = self._fast
        if fast is None or self._fast_for is not self._solver or fast.kernel is not step_kernel("mpc"):
            return None
        kind = type(self)  # (a subclass's own step or kernel call: not the kernel's alone)
        if getattr(kind, "step", None) is not MPC.step:
            return None
        if not self._fast_plain or self.uses_position:  # (prepare's: no select_kernel of its own)
            return None
        if self._measured_states.size or self.estimator.corrects:
            return None
        return fast

    def _fill_theta(self, y: FloatArray, r: FloatArray) -> None:
        """Put measurement ``y`` and setpoint ``r`` into θ (which holds x̂ and u already)."""
        theta = self._theta
        theta[self._sl_y] = y
        theta[self._sl_r] = r
        if self._has_extra_theta:
            theta[self._sl_extra] = self._vm.parameters(self)

    def _step_data(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The linear term, the bounds and ``Lc θ`` (the constant of the cost is its squared
        norm) for θ as :meth:`_fill_theta` left it.

        They are views of one buffer that the next call overwrites (copy to keep them).
        """
        theta = self._theta
        np.matmul(self._K_step, theta, out=self._v)
        lower, upper = self._v_lower, self._v_upper
        if self._clamp_moves:  # the first move's box ∩ [−Δu_max, Δu_max]
            lo_m, hi_m = self._v_lo_m, self._v_hi_m
            np.maximum(lo_m, self._neg_move_max, out=lo_m)
            np.minimum(hi_m, self.move_max, out=hi_m)
        # (u stays within its limits, so that box always holds Δu = 0)
        if self._step_bounds:
            self._vm.step_bounds(self, lower, upper)
        return self._v_f, lower, upper, self._v_const

    def _solve_step(self) -> tuple[SolveOutcome, FloatArray]:
        """The step's solve for θ as :meth:`_fill_theta` left it; returns the outcome and
        ``Lc θ`` (the cost's constant is its squared norm). The valve model may solve another
        problem whose point starts with the same moves (the hybrid's convex case)."""
        other = self._vm.solve(self)
        if other is not None:
            return other
        f, lower, upper, cres = self._step_data()
        solver = self._solver
        solver.update(f=f, lower=lower, upper=upper)
        return solver.solve(), cres

    def _advance(self, u_new: FloatArray, command: FloatArray, z: FloatArray | None) -> None:
        self._vm.advanced(self)
        xu = self._xu
        xu[self._n :] = u_new
        slots = self._update_slots
        if slots is None:
            np.matmul(self._AB, xu, out=self._x)  # (numpy buffers the overlap of out and xu)
        else:  # each row's nonzeros, summed in order (the compiled step's sums, bit for bit)
            cols, vals = self._update_t
            p = self._update_p
            np.take(xu, cols, out=p)
            np.multiply(p, vals, out=p)
            np.add.reduce(p, axis=0, out=self._x)  # ((p₀ + p₁) + p₂) …, row by row
        u_new.setflags(write=False)  # results share them
        command.setflags(write=False)
        self._u = u_new
        self._c = command
        self._k += 1

    def _hold(
        self, status: str, message: str, solve_time: float, nodes: int = 0, iterations: int = 0
    ) -> StepResult:
        """Keep the last command and intended position; advance the internal model."""
        u = self._u.copy()
        self._advance(u, self._c.copy(), None)
        no_moves = np.zeros((self.M, self._m))
        t, iters = solve_time, iterations
        return StepResult(self._c.copy(), u, no_moves, status, False, math.nan, t, message, nodes, iters)

    # --- introspection used by tests and benchmarks (and the solver they read) --------------

    @property
    def problem(self) -> QPProblem:
        """The QP as set up (H, constant part of f, A, bounds at rest, kinds)."""
        return self._problem

    def current_problem(self, measurement: Any, setpoint: Any = None) -> tuple[QPProblem, float]:
        """The QP this step would solve and its cost constant (:func:`.reference.current_problem`).

        Parameters
        ----------
        measurement : Measurement or array_like, shape (p,)
            What the step would be given.
        setpoint : array_like, shape (p,), optional
            The setpoints.

        Returns
        -------
        problem : QPProblem
        constant : float
        """
        return reference.current_problem(self, measurement, setpoint)

    def predict(self, moves: Any, measurement: Any) -> tuple[FloatArray, FloatArray]:
        """``(ŷ, u)`` over the horizon for given moves by plain simulation (:func:`.reference.predict`).

        Parameters
        ----------
        moves : array_like, shape (M, m)
            The planned moves.
        measurement : array_like, shape (p,)
            The measured outputs.

        Returns
        -------
        y_pred : ndarray, shape (P, p)
        u_pred : ndarray, shape (P, m)
        """
        return reference.predict(self, moves, measurement)

    def cost(self, moves: Any, measurement: Any, setpoint: Any = None, slack: Any = None) -> float:
        """The cost ``J`` of a plan by plain simulation (:func:`.reference.cost`).

        Parameters
        ----------
        moves : array_like, shape (M, m)
            The planned moves.
        measurement : array_like, shape (p,)
            The measured outputs.
        setpoint : array_like, shape (p,), optional
            The setpoints.
        slack : array_like, optional
            The soft limits' slacks.

        Returns
        -------
        float
        """
        return reference.cost(self, moves, measurement, setpoint, slack)

    @property
    def solver(self) -> QPSolver:
        """The solver adapter."""
        return self._solver

    @property
    def extra_start(self) -> int:  # (after the moves and the slacks)
        return self._nz + self._ns


__all__ = ["MPC", "MPCSettings", "StepResult", "BINARY", "EQUALITY", "INEQUALITY"]
