"""The valve's stiction rule inside the prediction as a valve model (:class:`StictionOperator`,
the stiction hybrid MPC's; ``docs/design.md``, "The exact hybrid MPC").

The valve (He et al., 2007, with the bands ``f_s ≥ f_d ≥ 0``) sticks while the command is
within ``f_s`` of the last position and otherwise slips to ``f_d`` behind the command::

    v_i = v_{i−1}                          if |c_i − v_{i−1}| ≤ f_s     (stuck)
          c_i − sign(c_i − v_{i−1}) f_d      otherwise                   (slip)

As in :class:`~.play.PlayOperator` the MPC's intended position ``u`` is the valve position
``v``: the moves are ``Δv``, and per sticky valve ``j`` (``f̂_s > 0``) and move ``i < M`` there
are three extra variables, the command ``c_i`` and two binaries ``δ↑`` (slip up) and ``δ↓``
(slip down), neither meaning stuck. With ``V_i = v(k−1) + Σ_{l≤i} Δv_l``, the gaps before
and after the move ``g⁻_i = c_i − V_{i−1}`` and ``g⁺_i = c_i − V_i``, the margin ``μ`` and
``B`` a bound on ``|g⁻|`` (twice the command range plus ``2 f_s``)::

    −f_s + (2 f_s + μ) δ↑ − B δ↓  ≤  g⁻_i  ≤  f_s + B δ↑ − (2 f_s + μ) δ↓
    −f_s + (f_s + f_d) δ↑ + (f_s − f_d) δ↓  ≤  g⁺_i  ≤  f_s − (f_s − f_d) δ↑ − (f_s + f_d) δ↓
    Δv_i ≤ D δ↑          Δv_i ≥ −D δ↓          δ↑ + δ↓ ≤ 1        (D: the largest move)

so that stuck: ``Δv_i = 0`` and ``|g⁻_i| ≤ f_s``; slip up: ``g⁻_i ≥ f_s + μ`` and
``v_i = c_i − f_d``; slip down: ``g⁻_i ≤ −f_s − μ`` and ``v_i = c_i + f_d``. Command limits
bound every ``c_i``, a command rate limit every ``c_i − c_{i−1}`` (``c_{−1} = c(k−1)``, taken
within ``f̂_s`` of ``v(k−1)``). Where the command has no reason to move while the valve is stuck
(the ``Δv`` penalty and no command rate limit), a stuck move keeps it:
``|c_i − c_{i−1}| ≤ B (δ↑ + δ↓)`` (a hold is a hold, as the play operator's; it restricts no
position plan, since a slip needs nothing of the command before it). A
valve with ``f̂_s = f̂_d = d`` is a backlash valve of half-width ``d`` (the rule is then the
play operator), so a bank that mixes backlash and stiction is given with both bands equal on
its backlash valves; valves with ``f̂_s = 0`` are ordinary inputs.

**Move limit.** ``move_max`` bounds ``Δv`` as for the play operator, except that a sticky
valve cannot move less than its smallest slip ``s = f̂_s − f̂_d + μ``, and a position nearer
than ``s`` is reached only by two slips, out and back, the first up to ``2s`` long: a limit
below ``2s`` is raised to it (below ``s`` the valve could not move at all; below ``2s``, with
``f_d = 0``, its positions would be a lattice of the limit's size).

**Horizons** (``tuning.stiction_horizons``, applied by the hybrid MPC). With a
stick-slip valve (``f̂_s > f̂_d``) the controller plans at least two moves, the out-and-back
pair: when the case asks for one, the stick-slip valves get a second and the other inputs'
second moves are held at zero (their cost is then the case's; the IRV weight of the held
position is carried by the last planned move). And since a sticky valve holds its last
position, the prediction horizon is raised to the time the outputs take to settle (within
2 %) after a step of a stick-slip valve: past the case's horizon the cost counts where the
plant settles with the planned positions held. With the settled tail (``settled_tail``, off by
default) the last sample's error, the offset the held positions leave, is counted five
settling times more, in a residual block of its own whose output bias is the noise-aware held
offset (:meth:`StictionOperator.cost_blocks`, :class:`~.noise_hold.HeldOffset`; θ's block
``held_offset``, put there before the kernel runs).

**The break-away boundary.** The rule is discontinuous at ``|c − v| = f_s``: the valve sticks
*at* the band and slips only beyond it. A mixed-integer problem can only write closed sets,
so the slip rows ask for ``|g⁻| ≥ f_s + μ`` with the margin ``μ = min(10⁻⁵ (c_max − c_min),
f_s − f_d)``: every planned slip clears the band by ``μ``, well above DAQP's primal tolerance
(10⁻⁶), and commands in the open sliver ``(f_s, f_s + μ)`` are not planned. With ``f_s = f_d``
the margin is 0: at the boundary both modes give the same position. With estimated bands
``slip_margin`` widens it on the stick-slip valves (at most ``f̂_s``): a valve whose ``f_s`` is up
to ``f̂_s + slip_margin`` then breaks away where the plan says. A stuck step sends the
last command (or, with a command rate limit or the ``"command"`` penalty, where the valve may
pre-load its command within the band, the planned one clipped into ``v ± (f_s − μ)``); the
position the controller takes as its state is always the rule applied to the command sent.

**Move penalty, regularisation** as the play operator's: ``R`` on ``Δv`` (``"position"``,
the default) or on the sticky valves' command moves (``"command"``); each binary gets
``ε (x² − x)`` and each move ``ε (Δc_i − Δv_i)²`` (the gap's change: in a stuck stretch the
gap is free within the band, so this term moves no position optimum within a mode pattern;
it keeps the command where it was while the valve sticks). The reported objective subtracts
both.

**Noise hold.** With ``noise_hold = κ > 0`` (the ``hybrid`` strategy's default on a sticky
valve: 3) the play operator's sequential test (:class:`~.noise_hold.NoiseHold`) holds each
sticky valve stuck while what the plans ask of it since it last slipped is within ``κ``
standard deviations of what measurement noise alone would ask: under noise every sample's
noise reads as a new disturbance, and a valve whose slips are cheap (a small band) otherwise
makes out-and-back pairs for it. One that passes makes the plan's own move (a fixed move of
the mean demand, as the play operator's, may be below the slip). A valve whose smallest
planned move (``f̂_s − f̂_d`` and the margin ``μ``) is at most ``κ s`` can follow what noise
asks as a free valve does and is not held (``NoiseHold.least_move``). Without noise the estimate is
0 and nothing is held (after the estimate's first samples). With it on the numpy path runs.

**Valve state.** The model is memoryless beyond ``v(k−1)`` and ``c(k−1)``: the position is
tracked by the rule with ``f̂_s, f̂_d`` on the commands sent (default) or, with
``measured_position=True``, read from a positioner (``step(..., position=...)``), the internal
model's last state update then corrected by ``B (v_measured − v_planned)``; a non-finite
reading is ignored. :meth:`StictionOperator.stuck` says whether each valve stuck at the last
step. There is no convex case (every move may stick).

**Compiled step.** The step runs in its own numba kernel (:func:`~...fast.kernel.stiction_kernel`:
θ's block from the tracked state, the product, DAQP's branch and bound, the first move's command
and position by the rule, the objective without the regularisation, the state update), with the
numpy path as its reference; with a measured position θ's block is worked out here and handed
to it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import FloatArray, as_vector
from ...errors import ValidationError
from ..hybrid_plan import HOLD_TOLERANCE
from ..problem import RowBuilder
from ..tuning import SETTLED_TAIL
from .base import KernelPart
from .noise_hold import HeldOffset
from .play import _C, _DOWN, _UP, PlayOperator, take_measured_position

MARGIN = 1e-5  # the slip's margin beyond f_s, relative to the command range


def stiction_rule(v_prev: float, c: float, f_s: float, f_d: float) -> float:
    """The He et al. stiction rule for one valve and sample (``plant.valves``).

    Parameters
    ----------
    v_prev : float
        The last position ``v(k−1)``.
    c : float
        The command.
    f_s, f_d : float
        The static and dynamic bands.

    Returns
    -------
    float
        The new position.

    Examples
    --------
    >>> stiction_rule(0.0, 0.05, 0.05, 0.02), stiction_rule(0.0, 0.25, 0.125, 0.0625)
    (0.0, 0.1875)
    """
    gap = c - v_prev
    if abs(gap) <= f_s:
        return v_prev
    return c - f_d if gap > 0 else c + f_d


def checked_bands(static: Any, dynamic: Any, m: int | None) -> tuple[FloatArray, FloatArray]:
    """The bands ``f̂_s, f̂_d`` per valve as vectors of length ``m`` (None: the first's),
    ``0 ≤ f̂_d ≤ f̂_s``.

    Parameters
    ----------
    static, dynamic : array_like
        ``stiction_static_estimate`` and ``stiction_dynamic_estimate``.
    m : int or None
        Their length.

    Returns
    -------
    f_s, f_d : ndarray

    Raises
    ------
    ValidationError
        A band of the wrong length or negative, or ``f̂_d > f̂_s`` (naming the index).

    Examples
    --------
    >>> checked_bands([0.05, 0.0], [0.02, 0.0], 2)[1].tolist()
    [0.02, 0.0]
    """
    f_s = as_vector("stiction_static_estimate", static, m, minimum=0.0)
    f_d = as_vector("stiction_dynamic_estimate", dynamic, len(f_s), minimum=0.0)
    for j in range(len(f_s)):
        if not f_d[j] <= f_s[j]:
            raise ValidationError(
                f"stiction_dynamic_estimate[{j}]",
                f"a value <= stiction_static_estimate[{j}] = {f_s[j]:g}",
                float(f_d[j]),
            )
    return f_s, f_d


def backlash_equivalent(static: FloatArray, dynamic: FloatArray) -> FloatArray:
    """The band ``(f̂_s + f̂_d)/2`` of the backlash that a sticky valve's bands stand for (0 on
    the valves without stiction, ``f̂_s = 0``).

    Parameters
    ----------
    static, dynamic : ndarray, shape (m,)
        ``f̂_s`` and ``f̂_d`` (checked: :func:`checked_bands`).

    Returns
    -------
    ndarray, shape (m,)

    Examples
    --------
    >>> backlash_equivalent(np.array([0.5, 0.0]), np.array([0.25, 0.0])).tolist()
    [0.375, 0.0]
    """
    return np.where(static > 0, (static + dynamic) / 2, 0.0)


class StictionOperator(PlayOperator):
    """The stiction rule of the sticky valves (``f̂_s > 0``) in the prediction (see the
    module's docstring): per move and valve the command and two binaries (variable block
    ``"stiction"``, laid out as the play operator's), the mode rows (row block
    ``"stiction"``) and θ's ``last_command``.

    Parameters
    ----------
    stiction_static : array_like, shape (m,)
        ``f̂_s ≥ 0`` per valve (0: an ordinary input), below half its command range.
    stiction_dynamic : array_like, shape (m,)
        ``f̂_d`` per valve, ``0 ≤ f̂_d ≤ f̂_s`` (``f̂_d = f̂_s = d``: a backlash valve).
    move_penalty : {"position", "command"}, default "position"
        What the move weight ``R`` penalises on a sticky valve.
    command_rate_max : array_like, shape (m,), optional
        The largest command move per sample (default: none).
    measured_position : bool, default False
        Whether the valves' measured positions come in each step.
    regularisation : float, default 1e-7
        The binaries' regularisation, relative to the move Hessian's scale (positive).
    case_moves : int, optional
        The control horizon the case asked for, where the controller plans more (the moves
        beyond it are the stick-slip valves' only); default the controller's own.
    slips_in_move_limit : {2, 1}, default 2
        The move limit is raised to at least this many smallest slips (2: an out-and-back
        pair reaches every position; 1: the valve can move at all).
    settled_tail : int, default 0
        Samples past the prediction horizon that the last predicted sample's output error
        is counted for (:meth:`cost_blocks`; ``tuning.settled_tail``).
    slip_margin : array_like, shape (m,), optional
        How far past ``f̂_s`` a planned slip's command goes, per valve (``≥ 0``): the static
        band's uncertainty, so that a valve whose ``f_s`` is up to ``f̂_s + slip_margin``
        slips where the plan says; at least the built-in margin ``μ``, at most ``f̂_s``
        (default: ``μ``). Used on stick-slip valves (``f̂_s > f̂_d``) only.
    noise_hold : float, default 0
        ``κ`` of the noise hold (:class:`~.noise_hold.NoiseHold`; 0: off; see the module's
        docstring).
    noise_hold_std : array_like, shape (p,), optional
        The noise per output for the hold (default: estimated from the measurements).

    Raises
    ------
    ValidationError
        If a band is negative or of the wrong length, ``f̂_d > f̂_s``, or an option is out of
        its range (as :class:`~.play.PlayOperator`'s).

    Examples
    --------
    The hybrid MPC on a sticky valve (``f_s = 0.05``, ``f_d = 0.02``) plans with this model:

    >>> from backlash_mpc import HybridMPC, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> valve = Valve(stiction_static=0.05, stiction_dynamic=0.02, command_min=-1.0, command_max=1.0)
    >>> hybrid = HybridMPC(model, valve=valve, prediction_horizon=10, control_horizon=2)
    >>> type(hybrid.valve_model).__name__, hybrid.valve_model.parameter_blocks(hybrid)
    ('StictionOperator', [('last_command', 1)])
    >>> hybrid.reset()
    >>> step = hybrid.step([0.0], [0.5])
    >>> round(float(step.command[0] - step.intended[0]), 6)  # slipped up: f_d behind the command
    0.02
    >>> bool(step.command[0] > 0.05), hybrid.valve_model.stuck(hybrid).tolist()  # it broke away
    (True, [False])
    """

    name = "stiction"
    #: the noise hold fixes a held valve's first move at 0 (stuck) only: one that passes makes
    #: the plan's own move, since a sticky valve cannot make the demands' mean below its slip
    fixes_mean_move = False

    def __init__(
        self,
        stiction_static: Any,
        stiction_dynamic: Any,
        move_penalty: str = "position",
        command_rate_max: Any = None,
        measured_position: bool = False,
        regularisation: float = 1e-7,
        case_moves: int | None = None,
        slips_in_move_limit: int = 2,
        settled_tail: int = 0,
        slip_margin: Any = None,
        noise_hold: Any = 0.0,
        noise_hold_std: Any = None,
    ) -> None:
        f_s, f_d = checked_bands(stiction_static, stiction_dynamic, None)
        self.stiction_static, self.stiction_dynamic = f_s, f_d
        # the play operator's layout and checks on the valves with f̂_s > 0 (its d̂: the
        # backlash-equivalent, which is only their marker and the half-range check)
        super().__init__(
            backlash_equivalent(f_s, f_d),
            move_penalty,
            command_rate_max,
            measured_position,
            detect_convex=False,
            regularisation=regularisation,
            noise_hold=noise_hold,
            noise_hold_std=noise_hold_std,
        )
        self.fs_bl = f_s[self.bl]  # f̂_s of the sticky valves, for the per-step hooks
        self.case_moves = case_moves  # the control horizon asked for (None: the MPC's own)
        if slips_in_move_limit not in (1, 2):
            raise ValidationError("slips_in_move_limit", "1 or 2", slips_in_move_limit)
        self.slips_in_move_limit = slips_in_move_limit
        if not isinstance(settled_tail, (int, np.integer)) or settled_tail < 0:
            raise ValidationError("settled_tail", "a whole number of samples >= 0", settled_tail)
        self.settled_tail = int(settled_tail)
        self.offset: HeldOffset | None = None  # the tail's held offset (made at the first step)
        self.slip_margin = (
            None if slip_margin is None else as_vector("slip_margin", slip_margin, len(f_s), minimum=0.0)
        )
        self.move_max_asked: FloatArray | None = None  # (set by the first configure)

    def set_bands(self, stiction_static: Any, stiction_dynamic: Any) -> None:
        """New bands ``f̂_s, f̂_d`` for the next :meth:`configure` (the controller's rebuild,
        ``HybridMPC.set_stiction_estimates``): checked as the constructor's, and the same valves
        sticky (``f̂_s > 0`` where it was and only there).

        Parameters
        ----------
        stiction_static, stiction_dynamic : array_like, shape (m,)
            The new bands.

        Raises
        ------
        ValidationError
            A band of the wrong length or negative, ``f̂_d > f̂_s``, or a valve whose ``f̂_s``
            changes between zero and nonzero.
        """
        f_s, f_d = checked_bands(stiction_static, stiction_dynamic, len(self.stiction_static))
        for j in range(len(f_s)):
            if (f_s[j] > 0) != (self.stiction_static[j] > 0):
                what = "> 0" if self.stiction_static[j] > 0 else "0"
                raise ValidationError(
                    f"stiction_static_estimate[{j}]", f"{what} (as the controller's)", float(f_s[j])
                )
        self.stiction_static, self.stiction_dynamic = f_s, f_d
        self.backlash_estimate = backlash_equivalent(f_s, f_d)
        self.fs_bl = f_s[self.bl]

    def configure(self, mpc: Any) -> None:
        """The bands' checks (``f̂_s`` below half the command range), the margin ``μ``, a move
        limit that allows a slip (one below the smallest slip ``f̂_s − f̂_d + μ`` is raised to it:
        the valve cannot move less), the play operator's checks and constants, big-M ``B``.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Raises
        ------
        ValidationError
            If the bands do not match the inputs, ``f̂_s`` is not below half the command range,
            or a sticky valve lacks finite command limits or a finite largest move.
        """
        m = mpc._m
        if len(self.stiction_static) != m:
            raise ValidationError(
                "stiction_static_estimate", f"length {m}", f"<length {len(self.stiction_static)}>"
            )
        cmin, cmax = mpc.command_min, mpc.command_max
        for j in (int(x) for x in self.bl):
            half = (cmax[j] - cmin[j]) / 2
            if np.isfinite(half) and not self.stiction_static[j] < half:
                raise ValidationError(
                    f"stiction_static_estimate[{j}]",
                    f"a value < half the command range ({half:g})",
                    float(self.stiction_static[j]),
                )
        fs, fd, crange = self.stiction_static, self.stiction_dynamic, cmax - cmin
        if self.move_max_asked is None:  # (the limit before it is raised: new bands start from it)
            self.move_max_asked = np.array(mpc.move_max, dtype=float)
        mpc.move_max = self.move_max_asked.copy()
        with np.errstate(invalid="ignore"):  # (infinite limits: refused by the checks below)
            self.margin = np.where(fs > 0, np.minimum(MARGIN * crange, fs - fd), 0.0)
        if self.slip_margin is not None:  # the band's uncertainty, on the stick-slip valves
            wider = np.minimum(np.maximum(self.margin, self.slip_margin), fs)
            self.margin = np.where(fs > fd, wider, self.margin)
        # the valve cannot move less than its smallest slip: a move limit below it is raised to it
        least = self.slips_in_move_limit * (fs - fd) + self.margin
        mpc.move_max = np.where(fs > 0, np.maximum(mpc.move_max, least), mpc.move_max)
        super().configure(mpc)
        self.hold.least_move = (fs - fd + self.margin)[self.bl]  # (the smallest planned slip)
        self.bigm = np.where(fs > 0, 2 * crange + 2 * fs, 0.0)  # ≥ |g⁻| + f_s
        # the moves beyond the control horizon asked for are the stick-slip valves' only
        # (two-move planning): the other inputs' are held at zero
        self.asked = asked = mpc.M if self.case_moves is None else min(int(self.case_moves), mpc.M)
        self.blocked = np.zeros((mpc.M, m), dtype=bool)
        self.blocked[asked:, :] = True
        self.blocked[asked:, fs > fd] = False
        self.preload = self.move_penalty == "command" or bool(np.any(np.isfinite(self.command_rate_max)))

    def cost_blocks(self, mpc: Any, lay: Any, nth: int) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """The settled tail: the last predicted sample's output error counted ``settled_tail``
        samples more, with the held offset (θ's ``held_offset``, :class:`~.noise_hold.HeldOffset`)
        in the place of the bias: past a horizon that lasts until the plant settles, the last
        sample is where the held positions leave the outputs, and a held valve keeps them
        there. None without the tail.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        lay : dict
            θ's blocks.
        nth : int
            The size of θ.

        Returns
        -------
        list of (L, Mθ, w)
            The tail's block, or none.
        """
        if not self.settled_tail:
            return []
        p = mpc._p
        Mt = np.zeros((p, nth))
        Mt[:, lay["x"]] = mpc._CPhi[-p:]
        Mt[:, lay["u"]] = mpc._CGu[-p:]
        Mt[:, lay["held_offset"]] = np.eye(p)
        Mt[:, lay["r"]] = -np.eye(p)
        return [(mpc._G[-p:], Mt, self.settled_tail * np.asarray(mpc.Q, dtype=float))]

    def plan_cost(self, mpc: Any, y_pred: FloatArray, setpoint: FloatArray, measurement: FloatArray) -> float:
        """The settled tail of a plan (:meth:`cost_blocks`): its last predicted outputs with the
        held offset this step would take in the place of the measurement's bias.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        y_pred : ndarray, shape (P, p)
            The plan's predicted outputs (with the measurement's bias).
        setpoint : ndarray, shape (p,)
            The setpoints.
        measurement : ndarray, shape (p,)
            The measured outputs.

        Returns
        -------
        float
        """
        if not self.settled_tail:
            return 0.0
        bias = measurement - mpc._C @ mpc._x
        e = y_pred[-1] - bias + self.held_offset(mpc, bias) - setpoint
        return float(np.sum(self.settled_tail * np.asarray(mpc.Q, dtype=float) * e * e))

    def held_offset(self, mpc: Any, bias: FloatArray) -> FloatArray:
        """This step's held offset (:class:`~.noise_hold.HeldOffset`) for the output bias ``bias``.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        bias : ndarray, shape (p,)
            ``y(k) − C x̂(k)``.

        Returns
        -------
        ndarray, shape (p,)
        """
        if self.offset is None:
            self.offset = HeldOffset(mpc._p, max(self.settled_tail // SETTLED_TAIL, 1))
        return self.offset.at(mpc._k, bias)

    def irv_weight(self, mpc: Any) -> FloatArray:
        """``S`` on the moves asked for, the last of them moved to the last planned move: the
        position that is held carries the case's weight (an input whose later moves are
        blocked has the same cost as with the control horizon asked for).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray, shape (M, m)
            The weight per move and input.
        """
        w = np.tile(mpc.S, (mpc.M, 1))
        w[self.asked - 1 : mpc.M - 1] = 0.0
        return w

    def variables(self, mpc: Any, qp: Any) -> None:
        """The play operator's variable block (per move and sticky valve the command and two
        binaries), and the blocked moves (beyond the control horizon asked for, of the inputs
        that are not stick-slip valves) held at zero.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        moves = qp.variables["moves"]
        held = self.blocked.ravel()
        moves.lower[held] = 0.0
        moves.upper[held] = 0.0
        super().variables(mpc, qp)

    def parameter_blocks(self, mpc: Any) -> list[tuple[str, int]]:
        """θ's block per sticky valve: the last command.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        list of (str, int)
            ``last_command``, of the number of sticky valves.
        """
        blocks = [("last_command", len(self.bl))]
        if self.settled_tail:
            blocks.append(("held_offset", mpc._p))
        return blocks

    def parameters(self, mpc: Any) -> FloatArray:
        """This step's part of θ: the last commands (:meth:`gaps`), and with the settled tail the
        held offset.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray
        """
        self.gaps(mpc)
        if not (self.holding or self.settled_tail):
            return self.xtheta  # (no bias needed: the default step computes none)
        bias = mpc._theta[mpc._sl_y] - mpc._C @ mpc._x
        if self.holding:
            self.hold.decide(mpc._theta, bias)
        if not self.settled_tail:
            return self.xtheta
        return np.concatenate([self.xtheta, self.held_offset(mpc, bias)])

    def select_kernel(self, mpc: Any, fast: Any, y: FloatArray) -> Any:
        """The play operator's choice (the kernel tracks the last command, or θ's block is
        worked out here from a measured position); with the settled tail the held offset is
        put into θ here.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        fast : object or None
            The compiled step.
        y : ndarray, shape (p,)
            The step's measurement.

        Returns
        -------
        object or None
        """
        fast = super().select_kernel(mpc, fast, y)
        if fast is not None and self.settled_tail:
            mpc._theta[mpc._lay["held_offset"]] = self.held_offset(mpc, y - mpc._C @ mpc._x)
        return fast

    def rows(self, mpc: Any, qp: Any) -> None:
        """Add the row block ``"stiction"``: the modes (stuck, slip up, slip down) and the
        command rate limit.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        qp : QPDescription
            The controller's description.
        """
        m, M = mpc._m, mpc.M
        inf = np.inf
        self.affine_rows: list[tuple[int, str, int]] = []
        rb = RowBuilder(qp.n_variables)

        def add(coefs: dict[int, float], low: float, high: float, affine: str = "", b: int = -1) -> None:
            row = rb.add(coefs, low, high)
            if affine:
                self.affine_rows.append((row, affine, b))

        for i in range(M):
            for b, j in enumerate(self.blj):
                c, dn, up = self.var(i, b, _C), self.var(i, b, _DOWN), self.var(i, b, _UP)
                fs, fd = float(self.stiction_static[j]), float(self.stiction_dynamic[j])
                mu, Bm, D = float(self.margin[j]), float(self.bigm[j]), float(self.dmax[j])
                before = {l_ * m + j: -1.0 for l_ in range(i)}  # −(V_{i−1} − v(k−1))
                after = {**before, i * m + j: -1.0}  # −(V_i − v(k−1))
                # g⁻ (the break-away): ≥ −f_s, ≥ f_s + μ slipping up; ≤ f_s, ≤ −f_s − μ down
                add({c: 1.0, **before, up: -(2 * fs + mu), dn: Bm}, -inf, inf, "lo", b)
                add({c: 1.0, **before, up: -Bm, dn: 2 * fs + mu}, -inf, inf, "hi", b)
                # g⁺ (where it lands): within ±f_s, = f_d slipping up, = −f_d slipping down
                add({c: 1.0, **after, up: -(fs + fd), dn: -(fs - fd)}, -inf, inf, "lo", b)
                add({c: 1.0, **after, up: fs - fd, dn: fs + fd}, -inf, inf, "hi", b)
                add({i * m + j: 1.0, up: -D}, -inf, 0.0)  # Δv ≤ D δ↑
                add({i * m + j: 1.0, dn: D}, 0.0, inf)  # Δv ≥ −D δ↓
                add({up: 1.0, dn: 1.0}, -inf, 1.0)
                if not self.preload:  # a stuck valve's command stays: |Δc| ≤ C (δ↑ + δ↓)
                    prev = {self.var(i - 1, b, _C): -1.0} if i else {}
                    Cm = float(self.bigm[j])
                    add(
                        {c: 1.0, **prev, up: -Cm, dn: -Cm}, -inf, 0.0 if i else inf, "" if i else "hold_hi", b
                    )
                    add({c: 1.0, **prev, up: Cm, dn: Cm}, 0.0 if i else -inf, inf, "" if i else "hold_lo", b)
                rate = float(self.command_rate_max[j])
                if np.isfinite(rate):  # |c_i − c_{i−1}| ≤ rate (c_{−1} = c(k−1) in θ)
                    prev = {self.var(i - 1, b, _C): -1.0} if i else {}
                    add({c: 1.0, **prev}, -rate, rate, "" if i else "rate", b)
        rb.into(qp, self.name)

    def bound_maps(
        self, mpc: Any, qp: Any, Klo: FloatArray, clo: FloatArray, Khi: FloatArray, chi: FloatArray
    ) -> None:
        """The mode rows' bounds as maps of θ (the position ``v(k−1)``, the last command).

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
        for row, kind, b in self.affine_rows:
            k, j = base + row, self.blj[b]
            fs = float(self.stiction_static[j])
            if kind == "lo":  # ≥ −f_s + v(k−1)
                clo[k], Klo[k, u0 + j] = -fs, 1.0
            elif kind == "hi":  # ≤ f_s + v(k−1)
                chi[k], Khi[k, u0 + j] = fs, 1.0
            elif kind == "hold_hi":  # c₀ − C (δ↑ + δ↓) ≤ c(k−1)
                chi[k], Khi[k, c0 + b] = 0.0, 1.0
            elif kind == "hold_lo":  # c₀ + C (δ↑ + δ↓) ≥ c(k−1)
                clo[k], Klo[k, c0 + b] = 0.0, 1.0
            else:  # the first command move: c(k−1) ± rate
                rate = float(self.command_rate_max[j])
                clo[k], Klo[k, c0 + b] = -rate, 1.0
                chi[k], Khi[k, c0 + b] = rate, 1.0

    # --- state -----------------------------------------------------------------------------

    def reset(self, mpc: Any) -> FloatArray:
        """Start again: no last plan; every valve counted as stuck.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray
            Empty (the kernel tracks the valve from the command and the position).
        """
        self.xtheta = np.zeros(len(self.bl))
        self.hold.reset()
        if self.offset is not None:
            self.offset.reset()
        self.last_numpy: tuple[Any, ...] | None = None
        mpc._kernel_out = None
        return np.zeros(0)

    def gaps(self, mpc: Any) -> None:
        """θ's block for the step: the last command of each sticky valve.

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        """
        v = mpc._u[self.bl]
        f_s = self.fs_bl
        # c(k−1), within the band around v(k−1) (so that staying stuck is always a plan; it
        # is unless a measured position disagrees with the bands)
        np.clip(mpc._c[self.bl], v - f_s, v + f_s, out=self.xtheta)

    def convex_now(self, mpc: Any) -> bool:
        """Never: every move of a sticky valve may stick (no convex case).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        bool
            False.
        """
        return False

    def take_position(self, mpc: Any, position: Any) -> None:
        """A measured ``v(k−1)``: it replaces the tracked one, and the model's last state
        update is corrected (a non-finite reading is ignored).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        position : array_like, shape (m,)
            The measured positions.
        """
        take_measured_position(mpc, position)

    def advanced(self, mpc: Any) -> None:
        """Nothing to keep (the model needs only ``v(k−1)`` and ``c(k−1)``).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.
        """

    def apply(self, mpc: Any, command: FloatArray, u_new: FloatArray, du: FloatArray, z: FloatArray) -> None:
        """The command and the position from the plan's first move: on a slip ``v + Δv ± f̂_d``
        (within the command limits), on a stuck move the last command (or the planned one
        within the band, where the command may pre-load); the position is the rule applied to
        the command sent.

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
        self.last_numpy = (mpc._u, self.xtheta.copy(), z, False)
        mpc._kernel_out = None
        tol = HOLD_TOLERANCE
        ul = mpc._u.tolist()
        for b, j in enumerate(self.blj):
            dv = float(du[j])
            up = z[self.up0[b]] > 0.5 and dv > tol
            down = z[self.dn0[b]] > 0.5 and dv < -tol
            v_prev = ul[j]
            fs, fd = float(self.stiction_static[j]), float(self.stiction_dynamic[j])
            if up or down:
                c = v_prev + dv + fd if up else v_prev + dv - fd
            elif self.preload:  # the planned command, kept within the band
                room = fs - float(self.margin[j])
                c = min(max(float(z[self.c_list[b][0]]), v_prev - room), v_prev + room)
            else:  # stuck: the command stays
                c = float(mpc._c[j])
            c = min(max(c, self.cmin_l[b]), self.cmax_l[b])
            command[j] = c
            v = stiction_rule(v_prev, c, fs, fd)
            u_new[j] = v
            du[j] = v - v_prev
            if self.holding and v != v_prev:
                self.hold.moved(b)

    def kernel_part(self, mpc: Any) -> KernelPart | None:
        """The stiction kernel's block (:mod:`~...fast.abi`, ``STI_*``) and floats; its ``out``
        ends with θ's block and a 0 (no convex case).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        KernelPart
            The ``"stiction"`` kernel's part, or ``None`` with the noise hold (the kernels
            have none: the numpy path runs).
        """
        if self.holding:
            return None
        ints = [0 if self.measured_position else 1, len(self.bin_list), 1 if self.preload else 0]
        ints += self.blj + self.up0 + self.dn0
        for cs in self.c_list:
            ints += cs
        ints += self.bin_list
        bl = self.bl
        f_s, f_d, mu = self.stiction_static[bl], self.stiction_dynamic[bl], self.margin[bl]
        bands = (f_s, self.cmin_l, self.cmax_l, f_d, mu)
        floats = (self.eps_gap, *(float(x) for band in bands for x in band))
        nb = len(bl)
        return KernelPart("stiction", tuple(ints), floats, self.eps, self.name, nb, out_tail=nb + 1)

    def stuck(self, mpc: Any) -> FloatArray:
        """Whether each sticky valve stuck at the last step (all True before the first).

        Parameters
        ----------
        mpc : HybridMPC
            The controller.

        Returns
        -------
        ndarray of bool, shape (number of sticky valves,)
        """
        last = self.last(mpc)
        if last is None:
            return np.ones(len(self.bl), dtype=bool)
        return np.asarray(last[0])[self.bl] == mpc._u[self.bl]


__all__ = ["MARGIN", "StictionOperator", "backlash_equivalent", "checked_bands", "stiction_rule"]
