"""Closed-loop simulation: plant, valves and one controller, sample by sample.

Each sample ``k``::

    y(k)   = C x(k) + C_d w(k)                  true output
    y_m(k) = y(k) + noise(k)                    what the controller sees
    c(k)   = controller.step(y_m(k), r(k))      command (plus v(k−1) for a controller
                                                whose ``uses_position`` is true)
    v(k)   = valve.step(c(k))                   position (limits, backlash, stroke)
    x(k+1) = A x(k) + B (v(k) + d_in(k)) + B_d w(k)

``w`` are the plant's unmeasured disturbance channels and ``d_in`` input disturbances,
added to the valve position. All arrays are preallocated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_scalar, as_vector
from ..control.base import Controller
from ..errors import ModelError, ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.valves import Valve
from .results import SimulationResult


@dataclass(frozen=True)
class StepChange:
    """A step to ``value`` at sample ``time`` in a disturbance channel, an input (added to
    that valve's position) or, for setpoint changes, an output; held from then on."""

    channel: str
    time: int
    value: float

    def __post_init__(self) -> None:
        if not isinstance(self.channel, str):
            raise ValidationTypeError("channel", "a signal name", self.channel)
        as_int("time", self.time, minimum=0)
        as_scalar("value", self.value)


def _apply_changes(
    changes: Sequence[StepChange], names: dict[str, tuple[str, int]], levels: dict[str, np.ndarray], what: str
) -> None:
    """Write each step change into its signal's level array, in time order."""
    steps = next(iter(levels.values())).shape[0]
    for n_change, ch in sorted(enumerate(changes), key=lambda item: getattr(item[1], "time", 0)):
        if not isinstance(ch, StepChange):
            raise ValidationTypeError(f"{what}[{n_change}]", "a StepChange", type(ch).__name__)
        if ch.channel not in names:
            raise ValidationError(f"{what}[{n_change}].channel", f"one of {sorted(names)}", ch.channel)
        t = as_int(f"{what}[{n_change}].time", ch.time, minimum=0)
        if t >= steps:
            raise ValidationError(
                f"{what}[{n_change}].time", f"a sample index below the run's length ({steps} samples)", t
            )
        value = as_scalar(f"{what}[{n_change}].value", ch.value)
        kind, idx = names[ch.channel]
        levels[kind][t:, idx] = value


class PlantSimulator:
    """The plant side of the closed loop, one sample at a time: the true plant, its
    valves, the disturbance and setpoint schedules and the measurement noise of a run of
    ``steps`` samples. :func:`simulate` drives it with a controller in process; the live
    loop (``workflow/live``) serves it over OPC UA.

    At sample ``k`` (``0 ≤ k < steps``) it shows ``y`` (true output), ``y_measured``,
    ``setpoint`` and ``position`` (the valves' position ``v(k−1)``); :meth:`step` applies
    the command ``c(k)``, returns ``v(k)`` and moves to ``k + 1``.

    Parameters are those of :func:`simulate` (without the controller).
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
        noise_std: Any = 0.0,
        seed: int = 0,
    ) -> None:
        if not isinstance(plant, LinearModel):
            raise ValidationTypeError("plant", "a LinearModel", type(plant).__name__)
        if not isinstance(valve, Valve):
            raise ValidationTypeError("valve", "a Valve", type(valve).__name__)
        if np.any(plant.D != 0):
            raise ModelError("simulate: the plant has direct feedthrough from an input; give it a delay")
        N = as_int("steps", steps, minimum=1)
        m, p, nd = plant.n_inputs, plant.n_outputs, plant.n_disturbances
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
        _apply_changes(disturbances, names, {"w": W, "din": Din}, "disturbances")
        R = np.tile(r0, (N, 1))
        out_names = {name: ("r", i) for i, name in enumerate(plant.output_names)}
        _apply_changes(setpoint_changes, out_names, {"r": R}, "setpoint_changes")
        rng = np.random.default_rng(seed)
        self.plant, self.valve, self.steps = plant, valve, N
        #: schedules, one row per sample: disturbance channels, input disturbances,
        #: setpoints and measurement noise
        self.w, self.input_disturbance, self.r = W, Din, R
        self.noise = rng.standard_normal((N, p)) * noise if np.any(noise > 0) else np.zeros((N, p))
        self._A, self._B, self._C = plant.A, plant.B, plant.C
        self._Bd = plant.B_d if plant.B_d is not None else np.zeros((plant.n_states, 0))
        self._Cd = plant.C_d if plant.C_d is not None else np.zeros((p, 0))
        self.reset()

    def reset(self) -> FloatArray:
        """Back to sample 0, at rest at the valves' initial position (the plant at its
        steady state there). Returns the position."""
        valve, A, B = self.valve, self._A, self._B
        v0 = valve.reset()
        #: the valves' initial command
        self.command0: FloatArray = valve.command.copy()
        n = self.plant.n_states
        if np.any(v0 != 0):
            try:
                x = np.linalg.solve(np.eye(n) - A, B @ v0)
            except np.linalg.LinAlgError:
                x = np.zeros(n)
        else:
            x = np.zeros(n)
        self.x: np.ndarray = x
        self.k = 0
        self.position: FloatArray = v0
        self._observe()
        return v0.copy()

    def _observe(self) -> None:
        k = self.k
        if k < self.steps:
            y = self._C @ self.x + self._Cd @ self.w[k]
            self.y: FloatArray = y
            self.y_measured: FloatArray = y + self.noise[k]
            self.setpoint: FloatArray = self.r[k]

    @property
    def finished(self) -> bool:
        """True once every sample of the run has had its command."""
        return self.k >= self.steps

    def step(self, command: Any) -> FloatArray:
        """Apply ``c(k)`` to the valves and advance the plant one sample; returns ``v(k)``."""
        k = self.k
        if k >= self.steps:
            raise ValidationError("PlantSimulator.step", f"at most {self.steps} steps", k + 1)
        v = self.valve.step(command)
        self.x = self._A @ self.x + self._B @ (v + self.input_disturbance[k]) + self._Bd @ self.w[k]
        self.position = v
        self.k = k + 1
        self._observe()
        return v


def simulate(
    plant: LinearModel,
    valve: Valve,
    controller: Controller,
    steps: int,
    *,
    disturbances: Sequence[StepChange] = (),
    setpoint: Any = 0.0,
    setpoint_changes: Sequence[StepChange] = (),
    noise_std: Any = 0.0,
    seed: int = 0,
    strategy: str = "",
    info: dict[str, Any] | None = None,
) -> SimulationResult:
    """Run ``steps`` samples of the closed loop from rest at the valves' initial position.

    Parameters
    ----------
    plant : LinearModel
        The true plant (strictly proper in its inputs).
    valve : Valve
        The plant's valves; reset to their initial position first.
    controller
        Anything with ``reset(u0, command0)`` and ``step(y, r) -> StepResult``.
    steps : int
        Number of samples ``N``.
    disturbances : sequence of StepChange
        Steps in the plant's disturbance channels or in inputs (by name).
    setpoint : float or array_like, shape (p,)
        Initial setpoint; ``setpoint_changes`` (by output name) change it later.
    noise_std : float or array_like, shape (p,)
        Standard deviation of white measurement noise.
    seed : int
        Seed of the noise generator; the same seed gives the same run.
    """
    sim = PlantSimulator(
        plant,
        valve,
        steps,
        disturbances=disturbances,
        setpoint=setpoint,
        setpoint_changes=setpoint_changes,
        noise_std=noise_std,
        seed=seed,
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
    wants_position = bool(getattr(controller, "uses_position", False))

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
    for k in range(N):
        ym = sim.y_measured
        Y[k] = sim.y
        YM[k] = ym
        if wants_position:  # the valves' position v(k−1), read back by a positioner
            res = controller.step(ym, sim.setpoint, position=sim.position.copy())
        else:
            res = controller.step(ym, sim.setpoint)
        V[k] = sim.step(res.command)
        U[k] = res.intended
        Cc[k] = res.command
        status[k] = res.status
        success[k] = res.success
        objective[k] = res.objective
        solve_time[k] = res.solve_time
        nodes[k] = res.nodes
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
        backlash=valve.backlash.copy(),
        input_names=plant.input_names,
        output_names=plant.output_names,
        disturbance_names=plant.disturbance_names,
        info=dict(info or {}),
    )
