"""Closed-loop simulation: plant, valves and one controller, sample by sample.

Each sample ``k``::

    y(k)   = C x(k) + C_d w(k)                  true output
    y_m(k) = y(k) + noise(k)                    what the controller sees
    c(k)   = controller.step(meas(k), r(k))     command; meas(k) = Measurement(y_m(k),
                                                v(k−1), w_m(k)): PlantSimulator.measurement()
    v(k)   = valve.step(c(k))                   position (limits, backlash, stroke)
    x(k+1) = A x(k) + B (v(k) + d_in(k)) + B_d w(k)

``w`` are the plant's disturbance channels (the measured ones ``w_m`` are also handed to the
controller, in the measurement) and ``d_in`` input disturbances,
added to the valve position. Their levels and the setpoints follow steps, ramps
(:class:`StepChange`) and sampled profiles (:class:`Profile`). All arrays are preallocated.

The plant starts at rest at the valves' initial position ``v(0)``: ``x(0)`` solves
``x = A x + B v(0)`` (see :func:`~backlash_mpc.plant.models.rest_state`). For a plant
with an integrator that ``v(0)`` drives there is no such state, and the simulation is
refused with a :class:`~backlash_mpc.errors.ModelError` (start those valves at 0, or pass
``x0``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_scalar, as_vector, check_steps
from ..control.base import Controller, Measurement
from ..control.solvers import SolveStatus
from ..errors import ModelError, ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.valves import Valve
from .results import SimulationResult


@dataclass(frozen=True, kw_only=True)
class StepChange:
    """A step to ``value`` at sample ``at_sample`` (a sample index, not a time in the model's
    unit) in a disturbance channel, an input (added to that valve's position) or, for
    setpoint changes, an output; held from then on. With ``ramp_samples = R > 0`` the level
    moves linearly from its level before ``at_sample`` to ``value`` at sample
    ``at_sample + R`` instead. Everything but the channel is a keyword:
    ``StepChange("feed", at_sample=10, value=0.1)``.

    Parameters
    ----------
    channel : str
        The disturbance channel's, input's or (for setpoint changes) output's name.
    at_sample : int
        The sample index of the step, ``>= 0`` (below the run's length when simulated).
    value : float
        The level from then on, in the channel's units (deviation from the operating point).
    ramp_samples : int, default 0
        Samples over which the level ramps to ``value``; 0 is a step.

    Raises
    ------
    ValidationTypeError
        ``channel`` is not a string.
    ValidationError
        ``at_sample`` or ``ramp_samples`` is not a non-negative integer, or ``value`` is
        not a finite number.

    Examples
    --------
    >>> StepChange("feed", at_sample=10, value=0.1, ramp_samples=5)
    StepChange(channel='feed', at_sample=10, value=0.1, ramp_samples=5)
    >>> StepChange("feed", at_sample=-1, value=0.1)
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: at_sample: expected ... got -1
    """

    channel: str
    at_sample: int
    value: float
    ramp_samples: int = 0

    def __init__(self, channel: str, *, at_sample: int, value: float, ramp_samples: int = 0) -> None:
        if not isinstance(channel, str):
            raise ValidationTypeError("channel", "a signal name", channel)
        as_int("at_sample", at_sample, minimum=0)
        as_scalar("value", value)
        as_int("ramp_samples", ramp_samples, minimum=0)
        object.__setattr__(self, "channel", channel)
        object.__setattr__(self, "at_sample", at_sample)
        object.__setattr__(self, "value", value)
        object.__setattr__(self, "ramp_samples", ramp_samples)


@dataclass(frozen=True)
class Profile:
    """A sampled trajectory of one channel (a disturbance, an input or, for setpoints, an
    output): ``values`` at ``times`` (in the plant's time unit, increasing), interpolated
    ``"linear"``ly or as a ``"step"`` (each value held until the next time) at the sampling
    instants, the first value before the first time and the last after the last.

    Parameters
    ----------
    channel : str
        The disturbance channel's, input's or (for setpoints) output's name.
    times : tuple of float
        Increasing times, in the plant's time unit.
    values : tuple of float
        The channel's level at each time (deviation from the operating point).
    interpolation : {"linear", "step"}, default "linear"
        How the level is taken between the times.

    Raises
    ------
    ValidationTypeError
        ``channel`` is not a string.
    ValidationError
        An unknown ``interpolation``, times that are empty or do not increase, or values
        that are not one per time.

    Examples
    --------
    >>> import numpy as np
    >>> feed = Profile("feed", (0.0, 10.0, 20.0), (0.0, 1.0, 0.5))
    >>> feed.sample(np.array([0.0, 5.0, 15.0, 30.0])).tolist()
    [0.0, 0.5, 0.75, 0.5]
    >>> Profile("feed", (0.0, 10.0), (0.0, 1.0), "step").sample(np.array([5.0, 10.0])).tolist()
    [0.0, 1.0]
    """

    channel: str
    times: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "linear"

    def __post_init__(self) -> None:
        if not isinstance(self.channel, str):
            raise ValidationTypeError("channel", "a signal name", self.channel)
        if self.interpolation not in ("linear", "step"):
            raise ValidationError("interpolation", "'linear' or 'step'", self.interpolation)
        t = as_vector("times", list(self.times), None)
        as_vector("values", list(self.values), len(t))
        if len(t) == 0 or np.any(np.diff(t) <= 0):
            raise ValidationError("times", "a non-empty increasing sequence", list(self.times))

    def sample(self, instants: np.ndarray) -> np.ndarray:
        """The profile at the given instants.

        Parameters
        ----------
        instants : ndarray
            Times, in the plant's time unit.

        Returns
        -------
        ndarray
            The level at each instant, of the shape of ``instants``.
        """
        t, v = np.asarray(self.times, dtype=float), np.asarray(self.values, dtype=float)
        if self.interpolation == "linear":
            return np.interp(instants, t, v)
        idx = np.searchsorted(t, instants, side="right") - 1
        return v[np.clip(idx, 0, len(v) - 1)]


def _apply_changes(
    changes: Sequence[StepChange], names: dict[str, tuple[str, int]], levels: dict[str, np.ndarray], what: str
) -> None:
    """Write each step change into its signal's level array, in time order."""
    steps = next(iter(levels.values())).shape[0]
    for n_change, ch in sorted(enumerate(changes), key=lambda item: getattr(item[1], "at_sample", 0)):
        if not isinstance(ch, StepChange):
            raise ValidationTypeError(f"{what}[{n_change}]", "a StepChange", type(ch).__name__)
        if ch.channel not in names:
            raise ValidationError(f"{what}[{n_change}].channel", f"one of {sorted(names)}", ch.channel)
        t = as_int(f"{what}[{n_change}].at_sample", ch.at_sample, minimum=0)
        if t >= steps:
            raise ValidationError(
                f"{what}[{n_change}].at_sample", f"a sample index below the run's length ({steps} samples)", t
            )
        value = as_scalar(f"{what}[{n_change}].value", ch.value)
        kind, idx = names[ch.channel]
        ramp = as_int(f"{what}[{n_change}].ramp_samples", ch.ramp_samples, minimum=0)
        level = levels[kind][:, idx]
        if ramp == 0:
            level[t:] = value
            continue
        start = level[t - 1] if t > 0 else level[0]
        k = np.arange(t, min(t + ramp, steps))
        level[k] = start + (value - start) * (k - t) / ramp
        level[t + ramp :] = value


def _apply_profiles(
    profiles: Sequence[Profile],
    names: dict[str, tuple[str, int]],
    levels: dict[str, np.ndarray],
    instants: np.ndarray,
    what: str,
) -> None:
    for n, prof in enumerate(profiles):
        if not isinstance(prof, Profile):
            raise ValidationTypeError(f"{what}[{n}]", "a Profile", type(prof).__name__)
        if prof.channel not in names:
            raise ValidationError(f"{what}[{n}].channel", f"one of {sorted(names)}", prof.channel)
        kind, idx = names[prof.channel]
        levels[kind][:, idx] = prof.sample(instants)


#: The widest rows (nonzeros of ``[A B B_d]``) that the plant's state update sums by their
#: rows' nonzeros; a plant with wider rows takes BLAS's dense product (on both paths)
PLANT_WIDTH = 16


class PlantRows:
    """The plant's state update ``x⁺ = M z``, ``M = [A B B_d]`` on ``z = [x; v + d_in; w]``,
    as the sample-by-sample path (:meth:`product`) and the compiled loop
    (``fast.kernel.closed_loop``, on :attr:`nonzeros`) both take it, bit for bit alike (the
    sign of a sum that is zero aside). (The outputs' ``C x + C_d w`` are BLAS's on both.)

    A model's delays make most of its rows shifts: shell-e1's plant's ``[A B B_d]`` has 123
    nonzeros of 5,250, at most 3 a row. Where no row has more than :data:`PLANT_WIDTH`, row
    ``i`` is summed over its nonzeros in the order of their columns, ``((p₀ + p₁) + p₂) …``
    with ``pₛ`` the ``s``-th nonzero's product, as the MPC's own state update sums its model's
    rows (``control.mpc.update_slots``, whose slots these are): here by ``np.add.reduce`` over
    the slots (a shorter row's tail reads the zero kept after ``z``, which adds an exact zero
    even where the state is not finite), there over the nonzeros alone, from 0. A wider plant
    is multiplied by BLAS on both paths.

    Parameters
    ----------
    M : ndarray, shape (n, q)
        The stacked matrix.

    Examples
    --------
    >>> import numpy as np
    >>> rows = PlantRows(np.array([[0.0, 2.0, 0.0], [1.0, 0.0, 3.0]]))
    >>> z = rows.buffer()
    >>> z[:3] = [1.0, 2.0, 3.0]
    >>> rows.product(z).tolist()
    [4.0, 10.0]
    >>> [a.tolist() for a in rows.nonzeros]
    [[0, 1, 1], [1, 0, 2], [2.0, 1.0, 3.0]]
    """

    __slots__ = ("M", "dense", "nonzeros", "_cols", "_vals", "_p")

    def __init__(self, M: FloatArray) -> None:
        from ..control.mpc import slot_nonzeros, update_slots

        self.M = M = np.ascontiguousarray(M, dtype=float)
        slots = update_slots(M, PLANT_WIDTH, pad=M.shape[1])  # (the pads read z's last entry, 0)
        #: True where BLAS multiplies (a row wider than PLANT_WIDTH)
        self.dense = slots is None
        #: the nonzeros row by row (rows, columns, values): the compiled loop's
        self.nonzeros = (
            (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
            if slots is None
            else slot_nonzeros(slots)
        )
        if slots is not None:  # (slot by slot, (w, n), and the products' buffer)
            self._cols, self._vals = (np.ascontiguousarray(a.T) for a in slots)
            self._p = np.empty(self._vals.shape)

    def buffer(self) -> FloatArray:
        """A ``z`` for :meth:`product`: ``q + 1`` zeros (the last stays 0).

        Returns
        -------
        ndarray, shape (q + 1,)
        """
        return np.zeros(self.M.shape[1] + 1)

    def product(self, z: FloatArray) -> FloatArray:
        """``M z[:q]``, a new array.

        Parameters
        ----------
        z : ndarray, shape (q + 1,)
            The vector, then a zero (:meth:`buffer`).

        Returns
        -------
        ndarray, shape (n,)
        """
        if self.dense:
            return self.M @ z[:-1]
        p = self._p
        np.take(z, self._cols, out=p)
        np.multiply(p, self._vals, out=p)
        return np.add.reduce(p, axis=0)  # ((p₀ + p₁) + p₂) …, row by row


class PlantSimulator:
    """The plant side of the closed loop, one sample at a time: the true plant, its
    valves, the disturbance and setpoint schedules and the measurement noise of a run of
    ``steps`` samples. :func:`simulate` drives it with a controller in process; the live
    loop (``workflow/live``) serves it over OPC UA.

    At sample ``k`` (``0 ≤ k < steps``) it shows ``y`` (true output), ``y_measured``,
    ``setpoint`` and ``position`` (the valves' position ``v(k−1)``), and
    :meth:`measurement`, what a controller is given; :meth:`step` applies the command
    ``c(k)``, returns ``v(k)`` and moves to ``k + 1``.

    Parameters
    ----------
    plant : LinearModel
        The true plant (strictly proper in its inputs).
    valve : Valve
        The plant's valves, one per input.
    steps : int
        Number of samples ``N`` of the run.
    disturbances, setpoint, setpoint_changes, profiles, setpoint_profiles, noise_std, seed, x0
        As for :func:`simulate`.

    Raises
    ------
    ValidationTypeError
        ``plant`` is not a :class:`~backlash_mpc.plant.models.LinearModel` or ``valve``
        not a :class:`~backlash_mpc.plant.valves.Valve`, or a schedule entry of the wrong type.
    ValidationError
        A value out of its range or of the wrong shape, a schedule entry naming an unknown
        channel or a sample past the run, or a run too long for memory.
    ModelError
        The plant has direct feedthrough, or it cannot be at rest at the valves' initial
        position (an integrator driven by it) and no ``x0`` is given.

    Examples
    --------
    A closed loop by hand (what :func:`simulate` does, recording the signals):

    >>> from backlash_mpc import MPC, PlantSimulator, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> sim = PlantSimulator(model, Valve(0.01, -1, 1), 30, setpoint=0.5)
    >>> mpc = MPC(model, valve=sim.valve)
    >>> mpc.reset(sim.position, sim.command0)
    >>> while not sim.finished:
    ...     v = sim.step(mpc.step(sim.measurement(), sim.setpoint).command)
    >>> sim.k, bool(abs(sim.y[0] - 0.5) < 0.01)
    (30, True)
    """

    def __init__(
        self,
        plant: LinearModel,
        valve: Valve,
        steps: int,
        *,
        disturbances: Sequence[StepChange] = (),
        setpoint: Any = 0.0,
        setpoint_changes: Sequence[StepChange] = (),
        profiles: Sequence[Profile] = (),
        setpoint_profiles: Sequence[Profile] = (),
        noise_std: Any = 0.0,
        seed: int = 0,
        x0: Any = None,
    ) -> None:
        if not isinstance(plant, LinearModel):
            raise ValidationTypeError("plant", "a LinearModel", type(plant).__name__)
        if not isinstance(valve, Valve):
            raise ValidationTypeError("valve", "a Valve", type(valve).__name__)
        if np.any(plant.D != 0):
            raise ModelError("simulate: the plant has direct feedthrough from an input; give it a delay")
        m, p, nd = plant.n_inputs, plant.n_outputs, plant.n_disturbances
        # the schedules and the record: about 6 per input, 6 per output, 2 per disturbance, the states
        N = check_steps("steps", steps, 6 * m + 6 * p + 2 * nd + plant.n_states)
        if valve.n_inputs != m:
            raise ValidationError("valve", f"{m} valves (one per plant input)", f"<{valve.n_inputs} valves>")
        noise = as_vector("noise_std", noise_std, p, minimum=0.0)
        seed = as_int("seed", seed, minimum=0)
        r0 = as_vector("setpoint", setpoint, p)
        names: dict[str, tuple[str, int]] = {}
        for i, name in enumerate(plant.disturbance_names):
            names[name] = ("w", i)
        for j, name in enumerate(plant.input_names):
            names[name] = ("din", j)
        W, Din = np.zeros((N, nd)), np.zeros((N, m))
        instants = np.arange(N, dtype=float) * plant.sample_time
        _apply_profiles(profiles, names, {"w": W, "din": Din}, instants, "profiles")
        _apply_changes(disturbances, names, {"w": W, "din": Din}, "disturbances")
        R = np.tile(r0, (N, 1))
        out_names = {name: ("r", i) for i, name in enumerate(plant.output_names)}
        _apply_profiles(setpoint_profiles, out_names, {"r": R}, instants, "setpoint_profiles")
        _apply_changes(setpoint_changes, out_names, {"r": R}, "setpoint_changes")
        rng = np.random.default_rng(seed)
        self.plant, self.valve, self.steps = plant, valve, N
        #: schedules, one row per sample: disturbance channels, input disturbances,
        #: setpoints and measurement noise
        self.w, self.input_disturbance, self.r = W, Din, R
        self.noise = rng.standard_normal((N, p)) * noise if np.any(noise > 0) else np.zeros((N, p))
        Bd = plant.B_d if plant.B_d is not None else np.zeros((plant.n_states, 0))
        Cd = plant.C_d if plant.C_d is not None else np.zeros((p, 0))
        #: the outputs' ``C`` and ``C_d`` (``C_d`` with no column where it is all zeros: both
        #: paths then leave its product out)
        self._C, self._Cd = plant.C, Cd if np.any(Cd) else np.zeros((p, 0))
        #: the state update's ``[A B B_d]`` and its ``z``
        self._rows = PlantRows(np.hstack([plant.A, plant.B, Bd]))
        self._z = self._rows.buffer()
        self._x0 = None if x0 is None else as_vector("x0", x0, plant.n_states)
        measured = plant.measured_index
        # the measured disturbance channels, fed forward: selected once, not per sample
        self._w_measured = self.w[:, measured] if measured.size else None
        self.reset()

    def reset(self) -> FloatArray:
        """Back to sample 0, at rest at the valves' initial position (the plant at its
        steady state there).

        Returns
        -------
        ndarray, shape (m,)
            The valves' initial position ``v(0)``.
        """
        v0 = self.valve.reset()
        #: the valves' initial command
        self.command0: FloatArray = self.valve.command.copy()
        # at rest at v0 (plant.rest_state: refused where v0 drives an integrator), or x0
        self.x: np.ndarray = self.plant.rest_state(v0) if self._x0 is None else self._x0.copy()
        self.k = 0
        self.position: FloatArray = v0
        self._observe()
        return v0.copy()

    def _observe(self) -> None:
        k = self.k
        if k < self.steps:
            y = self._C @ self.x
            if self._Cd.shape[1]:
                y = y + self._Cd @ self.w[k]
            self.y: FloatArray = y
            self.y_measured: FloatArray = y + self.noise[k]
            self.setpoint: FloatArray = self.r[k]

    def measurement(self) -> Measurement:
        """What a controller is given at this sample: the measured outputs, the valves'
        positions ``v(k−1)`` and the measured disturbance channels (None without any).

        Returns
        -------
        Measurement
        """
        wm = self._w_measured
        return Measurement(self.y_measured, self.position, None if wm is None else wm[self.k])

    @property
    def finished(self) -> bool:
        """True once every sample of the run has had its command."""
        return self.k >= self.steps

    def step(self, command: Any) -> FloatArray:
        """Apply ``c(k)`` to the valves and advance the plant one sample.

        Parameters
        ----------
        command : array_like, shape (m,)
            The command ``c(k)``.

        Returns
        -------
        ndarray, shape (m,)
            The valves' position ``v(k)``.

        Raises
        ------
        ValidationError
            The run is finished (every one of its ``steps`` samples has had its command),
            or the command is not ``m`` finite numbers.
        """
        k = self.k
        if k >= self.steps:
            raise ValidationError("PlantSimulator.step", f"at most {self.steps} steps", k + 1)
        v = self.valve.step(command)
        z, n = self._z, self.x.shape[0]
        z[:n], z[n + v.shape[0] : -1] = self.x, self.w[k]
        np.add(v, self.input_disturbance[k], out=z[n : n + v.shape[0]])
        self.x = self._rows.product(z)
        self.position = v
        self.k = k + 1
        self._observe()
        return v


def _compiled_samples(
    sim: PlantSimulator,
    controller: Any,
    fast: Any,
    rule: tuple[bool, FloatArray, FloatArray],
    k0: int,
    record: tuple[FloatArray, ...],
    stats: FloatArray,
    nodes: np.ndarray,
) -> tuple[int, Any]:
    """Samples ``k0, k0 + 1, …`` of ``sim`` in the compiled closed loop
    (``fast.kernel.closed_loop``), until the end or a step that is not optimal.
    Returns the sample where it stopped and that step's result, made from the kernel's answer
    as :meth:`~backlash_mpc.MPC.step` makes it (None at the end, or where the step must be
    taken by the numpy path): :func:`simulate` finishes that sample. ``record`` = (y, y
    measured, u, c, v), ``stats`` = (objective, solve time) per sample."""
    from ..fast.kernel import closed_loop

    controller._hand_over(fast)  # (a hold or a reset may have replaced the kernel's state)
    valve = sim.valve
    sticky, band, band_d = rule
    cv = np.stack([valve.command, valve.position])
    N, x = sim.steps, sim.x.copy()
    outs = np.empty((N, fast.out_size))
    rows = sim._rows
    plant = (rows.M, sim._C, sim._Cd, rows.dense, rows.nonzeros)
    schedules = (sim.w, sim.input_disturbance, sim.r, sim.noise)
    valves = (cv, valve.command_min, valve.command_max, valve.position_min, valve.position_max, band, band_d)
    loop: Any = closed_loop
    k, *answer = loop(k0, outs, *fast.args, plant, schedules, valves, sticky, x, record, stats, nodes)
    controller.loop_ran(outs, k0, k)
    if k > k0:  # the plant and the valves as sample by sample leaves them after sample k - 1
        valve.command, valve.position = cv[0].copy(), cv[1].copy()
        valve._k += k - k0
        sim.x, sim.k, sim.position = x, k, valve.position.copy()
        sim._observe()
    if k >= N:
        return k, None
    return k, controller._kernel_result(outs[k].copy(), *answer)


def simulate(
    plant: LinearModel,
    valve: Valve,
    controller: Controller,
    steps: int,
    *,
    disturbances: Sequence[StepChange] = (),
    setpoint: Any = 0.0,
    setpoint_changes: Sequence[StepChange] = (),
    profiles: Sequence[Profile] = (),
    setpoint_profiles: Sequence[Profile] = (),
    noise_std: Any = 0.0,
    x0: Any = None,
    seed: int = 0,
    strategy: str = "",
    info: dict[str, Any] | None = None,
    compiled_loop: bool = True,
) -> SimulationResult:
    """Run ``steps`` samples of the closed loop from rest at the valves' initial position.

    Parameters
    ----------
    plant : LinearModel
        The true plant (strictly proper in its inputs).
    valve : Valve
        The plant's valves; reset to their initial position first.
    controller
        Anything with ``reset(u0, command0)`` and ``step(measurement, r) -> StepResult``
        (the :class:`~backlash_mpc.control.base.Controller` protocol). One that also has
        ``ensure_prepared()`` (the MPCs: their compiled step's set-up) gets it called after the
        reset, so that the first sample does not pay for the set-up.
    steps : int
        Number of samples ``N``.
    disturbances : sequence of StepChange
        Steps in the plant's disturbance channels or in inputs (by name).
    setpoint : float or array_like, shape (p,)
        Initial setpoint, in output units.
    setpoint_changes : sequence of StepChange
        Later steps (or ramps) of the setpoints, by output name.
    profiles, setpoint_profiles : sequence of Profile
        Trajectories of disturbance channels or inputs, and of setpoints (by output name);
        applied first, the step changes (and ramps) after them.
    x0 : array_like, shape (n,), optional
        The plant's initial state; default: at rest at the valves' initial position.
    noise_std : float or array_like, shape (p,)
        Standard deviation of white measurement noise.
    seed : int
        Seed of the noise generator; the same seed gives the same run.
    strategy : str, default ""
        The name recorded in the result's ``strategy``.
    info : dict, optional
        Recorded in the result's ``info``.
    compiled_loop : bool, default True
        Where the controller's every step is its compiled kernel alone (a standard or MIQP
        MPC with its compiled step, see ``MPC.loop_step``) and the valves' bands do not
        change, run the samples in one compiled loop, plant and valves included (the same
        trajectories as sample by sample, which a test checks); a step that is not optimal
        is finished here as :meth:`~backlash_mpc.MPC.step` would, and the loop goes on after
        it. False: sample by sample, always.

    Returns
    -------
    SimulationResult
        Every signal of the run, one row per sample.

    Raises
    ------
    ValidationError
        The controller's inputs and outputs do not match the plant's, or any of the
        errors of :class:`PlantSimulator`.
    ModelError
        As for :class:`PlantSimulator`.

    Examples
    --------
    A first-order plant with 1 % backlash, the MPC tracking a setpoint step at sample 20:

    >>> from backlash_mpc import MPC, StepChange, TransferMatrix, Valve
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> valve = Valve(0.01, -1, 1)
    >>> result = simulate(
    ...     model, valve, MPC(model, valve=valve), 40, setpoint=0.5,
    ...     setpoint_changes=[StepChange("y1", at_sample=20, value=-0.5)], strategy="mpc",
    ... )
    >>> result.strategy, result.steps, result.y[19].round(3).tolist(), result.r[-1].tolist()
    ('mpc', 40, [0.475], [-0.5])
    """
    sim = PlantSimulator(
        plant,
        valve,
        steps,
        disturbances=disturbances,
        setpoint=setpoint,
        setpoint_changes=setpoint_changes,
        profiles=profiles,
        setpoint_profiles=setpoint_profiles,
        noise_std=noise_std,
        seed=seed,
        x0=x0,
    )
    N = sim.steps
    m, p = plant.n_inputs, plant.n_outputs
    if controller.n_inputs != m or controller.n_outputs != p:
        raise ValidationError(
            "controller",
            f"{m} inputs and {p} outputs",
            f"<{controller.n_inputs} inputs, {controller.n_outputs} outputs>",
        )
    controller.reset(sim.position.copy(), sim.command0.copy())
    prepare = getattr(controller, "ensure_prepared", None)
    if callable(prepare):  # set-up outside the loop: the first sample is then as fast as the rest
        prepare()
    # the bands at the start (a valve with changes ends the run with its last ones)
    bands = (valve.backlash.copy(), valve.stiction_static.copy(), valve.stiction_dynamic.copy())

    Y = np.empty((N, p))
    YM = np.empty((N, p))
    U = np.empty((N, m))
    Cc = np.empty((N, m))
    V = np.empty((N, m))
    status = np.empty(N, dtype=object)
    success = np.empty(N, dtype=bool)
    objective = np.empty(N)
    solve_time = np.empty(N)
    nodes = np.empty(N, dtype=np.int64)
    if os.environ.get("BACKLASH_MPC_COMPILED_LOOP", "1").lower() in ("0", "no", "off", "false"):
        compiled_loop = False
    fast = controller.loop_step() if compiled_loop and hasattr(controller, "loop_step") else None
    rule = valve.per_sample_rule()
    stats = np.empty((N, 2))
    k = 0
    while k < N:
        first = None
        if fast is not None and rule is not None:  # the samples up to a step that is not optimal
            k0 = k
            k, first = _compiled_samples(sim, controller, fast, rule, k, (Y, YM, U, Cc, V), stats, nodes)
            objective[k0:k], solve_time[k0:k] = stats[k0:k, 0], stats[k0:k, 1]
            status[k0:k], success[k0:k] = SolveStatus.OPTIMAL.value, True
            if k >= N:
                break
        Y[k] = sim.y
        YM[k] = sim.y_measured
        res = first if first is not None else controller.step(sim.measurement(), sim.setpoint)
        V[k] = sim.step(res.command)
        U[k] = res.intended
        Cc[k] = res.command
        status[k] = res.status
        success[k] = res.success
        objective[k] = res.objective
        solve_time[k] = res.solve_time
        nodes[k] = res.nodes
        k += 1
    return SimulationResult(
        strategy=strategy,
        sample_time=plant.sample_time,
        time=np.arange(N, dtype=float) * plant.sample_time,
        y=Y,
        y_measured=YM,
        r=sim.r,
        u=U,
        c=Cc,
        v=V,
        w=sim.w,
        input_disturbance=sim.input_disturbance,
        status=status.astype(str),
        success=success,
        objective=objective,
        solve_time=solve_time,
        nodes=nodes,
        command_min=valve.command_min.copy(),
        command_max=valve.command_max.copy(),
        backlash=bands[0],
        stiction_static=bands[1],
        stiction_dynamic=bands[2],
        input_names=plant.input_names,
        output_names=plant.output_names,
        disturbance_names=plant.disturbance_names,
        info=dict(info or {}),
    )
