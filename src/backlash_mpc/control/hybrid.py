"""The exact hybrid MPC: the valve's play operator inside the prediction (``docs/design.md``):
the standard MPC (:class:`~.mpc.MPC`) with the play operator as its valve model
(:class:`~.valve_models.play.PlayOperator`, where the formulation, the valve state, the
convex case and the compiled step are described), or, for sticky valves, the stiction rule
(:class:`~.valve_models.stiction.StictionOperator`), chosen automatically from the valves.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_vector
from ..errors import ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.valves import Valve
from . import hybrid_plan
from .base import MPCSettings
from .hybrid_plan import HOLD_TOLERANCE
from .mpc import MPC
from .tuning import (
    backlash_estimate_from,
    refuse_backlash_keyword,
    stiction_estimates_from,
    stiction_horizons,
    uses_stiction_rule,
)
from .tuning import settled_tail as tail_samples
from .valve_models.play import MOVE_PENALTIES, PlayOperator
from .valve_models.stiction import StictionOperator


class HybridMPC(MPC):
    """MPC that plans the backlash valves' commands with the play operator in the model, or
    the sticky valves' with the stiction rule.

    The stiction rule (:class:`~.valve_models.stiction.StictionOperator`) is the model when
    stiction estimates are given, or when neither they nor ``backlash_estimate`` are and
    ``valve`` has a sticky valve (its backlash valves then enter with ``f_s = f_d = d``);
    otherwise the play operator with ``d̂``.

    Parameters
    ----------
    model : LinearModel
        Internal model, driven by the valve positions ``v``.
    settings : MPCSettings, optional
        Common tuning (keyword arguments override fields). Input limits are position limits
        (default: the command limits); the command limits must be finite on backlash valves.
    valve : Valve, optional
        The valves it drives: their bands (``d̂``, or a sticky valve's ``f_s, f_d``) and
        command limits, unless given here or in the settings.
    backlash_estimate : array_like, shape (m,), optional
        ``d̂ ≥ 0`` per valve (default: from ``valve``), below half its command range; 0: an
        ordinary input. Given for a sticky valve, the play operator with this ``d̂`` plans
        (a backlash-equivalent).
    stiction_static_estimate, stiction_dynamic_estimate : array_like, shape (m,), optional
        ``f̂_s ≥ f̂_d ≥ 0`` per valve (default: the valves' true bands; ``f̂_s = 0``: an ordinary
        input); either given selects the stiction rule.
    move_penalty : {"position", "command"}
        What the move weight ``R`` penalises on backlash valves: ``Δv`` or ``Δc``.
    command_rate_max : array_like, shape (m,), optional
        ``|Δc| ≤ command_rate_max`` per sample (default: none).
    measured_position : bool
        Take ``v(k−1)`` from ``step(..., position=...)`` rather than tracking it.
    detect_convex : bool
        Solve the convex case as a QP (default True; the stiction rule has none).
    regularisation : float
        Relative size of ``ε`` (scaled by the largest diagonal entry of the move Hessian).
    noise_hold : float, default 0
        ``κ ≥ 0``: a backlash or sticky valve is not moved for what ``κ`` standard deviations
        of the measurement noise would ask (a sequential test on the plan's demands,
        :class:`~.valve_models.noise_hold.NoiseHold`); 0 switches it off. With it on, the numpy path runs
        the step (the compiled kernels have no hold). With the stiction rule a held valve stays
        stuck, and one that passes makes the plan's own move.
    noise_hold_std : array_like, shape (p,), optional
        The measurement noise's standard deviation per output for the hold; default
        estimated from the measurements.
    stick_slip_planning : bool, default True
        With the stiction rule and a stick-slip valve (``f̂_s > f̂_d``): plan at least two
        moves, until the outputs settle, with a move limit of at least twice the valve's
        slip (``tuning.stiction_horizons``, :class:`~.valve_models.stiction.StictionOperator`);
        False: the case's horizons and a move limit of one slip.
    settled_tail : bool, default False
        With the stick-slip planning: count the last predicted sample's output error for
        ``tuning.settled_tail`` samples more (five settling times): the offset a held
        stick-slip valve leaves is then weighed against the pulse that would correct it, the
        offset taken from a noise-aware mean of the output bias
        (:class:`~.valve_models.noise_hold.HeldOffset`). Better without measurement noise; not
        on the noisy, identified ``stiction`` study (``docs/design.md``).
    slip_margin : array_like, shape (m,), optional
        With the stiction rule: how far past ``f̂_s`` a planned slip's command goes, per
        valve (the static band's uncertainty: a valve whose ``f_s`` is up to
        ``f̂_s + slip_margin`` then slips where the plan says;
        :class:`~.valve_models.stiction.StictionOperator`). Default the built-in margin
        (``10⁻⁵`` of the command range). Refused with the play operator.
    **overrides
        Single :class:`~backlash_mpc.MPCSettings` fields, replacing the settings'.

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
    >>> from backlash_mpc import TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> valve = Valve(0.05, -1.0, 1.0)  # 5 % backlash
    >>> hybrid = HybridMPC(model, valve=valve, prediction_horizon=10, control_horizon=2)
    >>> hybrid.reset()
    >>> step = hybrid.step([0.0], [0.5])
    >>> positions, commands = hybrid.last_plan()
    >>> step.status, positions.shape, round(float(commands[0, 0] - positions[0, 0]), 6)
    ('optimal', (2, 1), 0.05)
    """

    def __init__(
        self,
        model: LinearModel,
        settings: MPCSettings | None = None,
        *,
        valve: Valve | None = None,
        backlash_estimate: Any = None,
        stiction_static_estimate: Any = None,
        stiction_dynamic_estimate: Any = None,
        move_penalty: str = "position",
        command_rate_max: Any = None,
        measured_position: bool = False,
        detect_convex: bool = True,
        regularisation: float = 1e-7,
        noise_hold: Any = 0.0,
        noise_hold_std: Any = None,
        stick_slip_planning: Any = True,
        settled_tail: Any = False,
        slip_margin: Any = None,
        **overrides: Any,
    ) -> None:
        if not isinstance(model, LinearModel):
            raise ValidationTypeError(
                "model", "a LinearModel (use TransferMatrix.discretize)", type(model).__name__
            )
        refuse_backlash_keyword(overrides)
        m = model.n_inputs
        bands = (stiction_static_estimate, stiction_dynamic_estimate)
        play: PlayOperator
        if uses_stiction_rule(backlash_estimate, *bands, valve):
            f_s, f_d = stiction_estimates_from(*bands, valve, m)
            given = MPCSettings.checked(settings)
            asked = overrides.get("control_horizon", given.control_horizon)
            horizon = overrides.get("prediction_horizon", given.prediction_horizon)
            for key, flag in (("stick_slip_planning", stick_slip_planning), ("settled_tail", settled_tail)):
                if not isinstance(flag, bool):
                    raise ValidationTypeError(key, "true or false", type(flag).__name__)
            if stick_slip_planning:
                # a stick-slip valve plans two moves (the other inputs keep the asked horizon)
                # and its held position is counted until the plant settles
                overrides = {**overrides, **stiction_horizons(model, f_s, f_d, asked, horizon)}
            play = StictionOperator(
                f_s,
                f_d,
                move_penalty,
                command_rate_max,
                measured_position,
                regularisation,
                asked if isinstance(asked, int) else None,
                slips_in_move_limit=2 if stick_slip_planning else 1,
                settled_tail=tail_samples(model, f_s, f_d) if stick_slip_planning and settled_tail else 0,
                slip_margin=slip_margin,
                noise_hold=noise_hold,
                noise_hold_std=noise_hold_std,
            )
        else:
            if slip_margin is not None:
                raise ValidationError(
                    "slip_margin", "none with the play operator (a stiction rule's)", slip_margin
                )
            d_hat = backlash_estimate_from(backlash_estimate, valve, m)
            play = PlayOperator(
                d_hat,
                move_penalty,
                command_rate_max,
                measured_position,
                detect_convex,
                regularisation,
                noise_hold,
                noise_hold_std,
            )
        self.play = play
        super().__init__(model, settings, valve=valve, valve_model=play, **overrides)

    @property
    def move_penalty(self) -> str:
        """What ``R`` penalises on backlash valves: ``"position"`` or ``"command"``."""
        return self.play.move_penalty

    @property
    def backlash_estimate(self) -> FloatArray:
        """``d̂`` per valve (with the stiction rule: the backlash-equivalent ``(f̂_s + f̂_d)/2``)."""
        return self.play.backlash_estimate

    @property
    def stiction(self) -> bool:
        """Whether the stiction rule is the valve model (else the play operator)."""
        return isinstance(self.play, StictionOperator)

    @property
    def stiction_estimates(self) -> tuple[FloatArray, FloatArray] | None:
        """``(f̂_s, f̂_d)`` per valve with the stiction rule; None with the play operator."""
        if isinstance(self.play, StictionOperator):
            return self.play.stiction_static.copy(), self.play.stiction_dynamic.copy()
        return None

    def set_stiction_estimates(self, stiction_static: Any, stiction_dynamic: Any) -> None:
        """Plan with new bands ``f̂_s, f̂_d`` from the next step on (an estimate from the
        outputs, :class:`~.valve_state.EstimatedValveState`), keeping the controller's state: the
        internal model, the positions and commands and the disturbance estimate. The problem is
        built again for the new bands (the move limit raised from the case's for them); the
        horizons stay those chosen at construction. The noise hold starts again with it: it
        holds the valves until it has estimated the noise anew (about five samples; keeping it was
        measured worse on the ``stiction`` study's seeds, ``docs/findings/studies.md``).

        Parameters
        ----------
        stiction_static, stiction_dynamic : array_like, shape (m,)
            The new bands, the same valves sticky as before.

        Raises
        ------
        ValidationError
            With the play operator (no stiction rule), or bands the stiction rule refuses
            (:meth:`~.valve_models.stiction.StictionOperator.set_bands`).
        """
        play = self.play
        if not isinstance(play, StictionOperator):
            raise ValidationError(
                "stiction_static_estimate", "a controller with the stiction rule", "the play operator"
            )
        play.set_bands(stiction_static, stiction_dynamic)
        x, u = self._x.copy(), self._u
        self._set_up_problem()  # (a new θ: the state is put back into it)
        self._state_into_theta(x, u)
        self._fast_for = None  # the compiled step is set up again at the next step

    @property
    def position_response(self) -> tuple[FloatArray, FloatArray] | None:
        """``(A, B)`` of the internal model the valve positions drive (``x̂⁺ = A x̂ + B v``), for
        :meth:`correct_state`; None where the estimator corrects ``x̂`` from the outputs itself
        (a Kalman filter: only the DMC bias runs the model open loop on the positions).

        Returns
        -------
        (ndarray, ndarray) or None
        """
        if self.estimator.corrects:
            return None
        return self._A.copy(), self._B.copy()

    def correct_state(self, correction: Any) -> None:
        """Add ``correction`` to the internal model's state ``x̂``: the response to positions
        that have since been found to be other than it was told
        (:class:`~.valve_state.EstimatedValveState`, with
        :meth:`~.valve_state.ValveStateEstimator.follow_state` on :attr:`position_response`).

        Parameters
        ----------
        correction : array_like, shape (n,)
            The state's correction (``n``: the internal model's states).

        Raises
        ------
        ValidationError
            A correction of the wrong length or not finite.
        """
        dx = as_vector("correction", correction, self._n)
        self._x += dx

    @property
    def blocked_moves(self) -> FloatArray:
        """Which planned moves are held at zero, shape (M, m): with the stiction rule the
        moves beyond the control horizon asked for, of the inputs that are not stick-slip
        valves (none with the play operator)."""
        blocked = getattr(self.play, "blocked", None)
        return np.zeros((self.M, self._m), dtype=bool) if blocked is None else blocked.copy()

    @property
    def command_rate_max(self) -> FloatArray:
        """``|Δc|`` limit per valve and sample (inf: none)."""
        return self.play.command_rate_max

    @property
    def measured_position(self) -> bool:
        """``v(k−1)`` is read from the step's measurement rather than tracked."""
        return self.play.measured_position

    @property
    def noise_hold(self) -> float:
        """``κ`` of the noise hold (0: off)."""
        return self.play.hold.kappa

    @property
    def detect_convex(self) -> bool:
        """The convex case is solved as a QP."""
        return self.play.detect_convex

    @property
    def _last(self) -> tuple[Any, ...] | None:
        """The last applied plan: ``(v(k−1), θ's extras, point, convex case)``."""
        return self.play.last(self)

    @property
    def convex_case(self) -> bool:
        """Whether the next step is the convex case (solved as a QP)."""
        self.play.gaps(self)
        return self.play.convex_now(self)

    def last_plan(self) -> tuple[FloatArray, FloatArray]:
        """The last applied plan: positions and commands, (M, m) each (:func:`.hybrid_plan.last_plan`).

        Returns
        -------
        positions, commands : ndarray, shape (M, m)
        """
        return hybrid_plan.last_plan(self, self.play)

    def plan_cost(
        self, moves: Any, commands: Any, measurement: Any, setpoint: Any = None, slack: Any = None
    ) -> float:
        """The hybrid's cost ``J`` of a plan by plain simulation (:func:`.hybrid_plan.plan_cost`).

        Parameters
        ----------
        moves : array_like, shape (M, m)
            The planned position moves.
        commands : array_like, shape (M, m)
            The planned commands.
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
        return hybrid_plan.plan_cost(self, self.play, moves, commands, measurement, setpoint, slack)

    @property
    def n_binaries(self) -> int:
        """Binary variables in the mixed-integer problem."""
        return self._problem.n_binary


__all__ = ["HOLD_TOLERANCE", "MOVE_PENALTIES", "HybridMPC"]
