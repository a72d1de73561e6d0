"""The bench's instances: consecutive closed-loop MIQPs of the Shell case, recorded from the
MIQP controller just before each step solves them (:meth:`MPC.current_problem`), with our
step's own timings and results."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar

import numpy as np

from .._validation import FloatArray
from ..control.solvers import BINARY, EQUALITY
from ..plant.plant import Plant
from ..workflow.scenario import Scenario
from ..workflow.strategies import build_strategy

CASE = "shell-strong-irv"  # the former shell-e1 (IRV weight 5); docs/bench was measured on it


def backlash_inputs(base: Scenario, count: int) -> tuple[str, ...] | None:
    """The ``count`` inputs a bench cell puts backlash on: the case's own backlash valves
    first (largest band first), then the others in the plant's order, listed in the plant's
    order; ``None`` when the plant has fewer inputs (the cell does not exist for this case).
    On ``shell-strong-irv``: ``("u2",)``, ``("u1", "u2")``, ``("u1", "u2", "u3")``.

    Parameters
    ----------
    base : Scenario
        The bench's case.
    count : int
        The number of backlash inputs of the cell.

    Returns
    -------
    tuple of str or None
        The inputs' names, or None.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> backlash_inputs(base, 2), backlash_inputs(base, 4)
    (('u1', 'u2'), None)
    """
    names = base.input_names
    if count > len(names):
        return None
    band = base.equivalent_backlash
    own = sorted((j for j in range(len(names)) if band[j] > 0), key=lambda j: -band[j])
    order = own + [j for j in range(len(names)) if j not in own]
    return tuple(names[j] for j in sorted(order[:count]))  # in the plant's order


def paper_valve(base: Scenario) -> tuple[str, ...]:
    """The paper-size cell's one backlash input: the case's largest band.

    Parameters
    ----------
    base : Scenario
        The bench's case.

    Returns
    -------
    tuple of str
        The input's name.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> paper_valve(base)
    ('u2',)
    """
    valves = backlash_inputs(base, 1)
    return valves if valves is not None else base.input_names[:1]


@dataclass
class Instances:
    """Consecutive closed-loop MIQPs of one configuration, with our step's results.

    Each instance ``k`` is ``min ½ zᵀ H z + f[k]ᵀ z + const[k]`` s.t.
    ``lower[k] ≤ [z; A z] ≤ upper[k]`` with the variables' and rows' ``kind``.

    Parameters
    ----------
    M : int
        The control horizon.
    valves : tuple of str
        The backlash inputs.
    binary_horizon : int or None
        The moves with binaries (None: all).
    encoding : str
        The dead-band encoding as resolved.
    H : ndarray, shape (n, n)
        The Hessian (the same for every instance).
    A : ndarray
        The general rows.
    kind : ndarray of int8
        The kinds of the variables and the rows.
    extra_start : int
        The first regularised (binary or direction) variable.
    f : ndarray, shape (N, n)
        The linear terms.
    lower, upper : ndarray, shape (N, n + rows)
        The bounds.
    const : ndarray, shape (N,)
        The constants.
    ours_s : ndarray, shape (N,)
        The wall time of our full ``MPC.step`` (the fastest of the timing runs), seconds.
    daqp_s : ndarray, shape (N,)
        DAQP's own reported solve time, seconds.
    objective : ndarray, shape (N,)
        The objective the step reported.
    nodes : ndarray, shape (N,)
        The branch-and-bound nodes.
    status : list of str
        The steps' statuses.
    retimings_skipped : int, default 0
        Re-timing runs that did not repeat the recorded one.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> S.steps, S.n, len(S.binaries), S.encoding
    (10, 6, 2, 'compact')
    """

    M: int
    valves: tuple[str, ...]
    binary_horizon: int | None
    encoding: str
    H: FloatArray
    A: FloatArray
    kind: np.ndarray
    extra_start: int  # first regularised (binary / direction) variable
    f: FloatArray  # (N, n)
    lower: FloatArray  # (N, n + rows)
    upper: FloatArray
    const: FloatArray  # (N,)
    ours_s: FloatArray  # wall time of our full MPC.step, the fastest of the timing runs
    daqp_s: FloatArray  # DAQP's own reported solve time
    objective: FloatArray  # StepResult.objective
    nodes: np.ndarray
    status: list[str]
    retimings_skipped: int = 0  # re-timing runs that did not repeat the recorded one

    @property
    def n(self) -> int:
        return int(self.H.shape[0])

    @property
    def steps(self) -> int:
        return len(self.const)

    @property
    def binaries(self) -> np.ndarray:
        return np.flatnonzero(self.kind[: self.n] == BINARY)

    def objective_of(self, k: int, z: FloatArray) -> float:
        """``J`` of point ``z`` on instance ``k`` (regularisation removed).

        Parameters
        ----------
        k : int
            The instance.
        z : array_like, shape (n,)
            The point.

        Returns
        -------
        float
            The objective.
        """
        z = np.asarray(z, dtype=float)
        f = self.f[k]
        e = slice(self.extra_start, self.n)
        reg = 0.5 * float(np.diag(self.H)[e] @ (z[e] * z[e])) + float(f[e] @ z[e])
        return float(0.5 * z @ self.H @ z + f @ z + self.const[k] - reg)

    def clip(self, k: int, z: FloatArray) -> FloatArray:
        """``z`` clipped to instance ``k``'s simple bounds: solvers meet bounds only to their
        tolerance, and a slack 1e-9 below zero, at ρ₁ = 1000, would be 1e-6 of cost.

        Parameters
        ----------
        k : int
            The instance.
        z : ndarray, shape (n,)
            The point.

        Returns
        -------
        ndarray
            The clipped point.
        """
        n = self.n
        return np.clip(z, self.lower[k, :n], self.upper[k, :n])

    def unregularised(self) -> tuple[FloatArray, FloatArray]:
        """H and the f rows without the regularisation (the MIQP as first written).

        Returns
        -------
        H : ndarray
            The Hessian.
        f : ndarray, shape (N, n)
            The linear terms.
        """
        H = self.H.copy()
        e = np.arange(self.extra_start, self.n)
        H[e, e] = 0.0
        f = self.f.copy()
        f[:, self.extra_start :] = 0.0
        return H, f

    def row_sides(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """General rows (indices into the rows) with a lower side, an upper side (finite in
        some instance), and the equality rows.

        Returns
        -------
        lower, upper, equality : ndarray of int
            The rows of each.
        """
        n = self.n
        kr = self.kind[n:]
        lo_any = np.any(np.isfinite(self.lower[:, n:]), axis=0)
        hi_any = np.any(np.isfinite(self.upper[:, n:]), axis=0)
        eq = kr == EQUALITY
        return np.flatnonzero(lo_any & ~eq), np.flatnonzero(hi_any & ~eq), np.flatnonzero(eq)


def cell_scenario(base: Scenario, M: int, valves: tuple[str, ...]) -> Scenario:
    """``base`` with control horizon ``M`` and its backlash on the inputs ``valves`` (each
    the largest backlash of ``base``), none on the others.

    Parameters
    ----------
    base : Scenario
        The bench's case.
    M : int
        The control horizon.
    valves : tuple of str
        The inputs with backlash.

    Returns
    -------
    Scenario
        The cell's scenario.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> sc = cell_scenario(base, 2, ("u1", "u2"))
    >>> sc.settings.control_horizon, sc.backlash.tolist()
    (2, [0.025, 0.025, 0.0])
    """
    d = float(np.max(base.backlash))
    backlash = np.array([d if name in valves else 0.0 for name in base.input_names])
    settings = base.settings.replace(control_horizon=M)
    return dataclasses.replace(base, settings=settings, backlash=backlash)


class Recorder:
    """Sits between the simulator and the controller: times each step and keeps what the
    bench reads of its result (:meth:`keep`); with ``record``, takes the MIQP before each step.

    The result's fields are kept as plain numbers, not the result itself: a kept result is a
    tracked object left behind by every step, and every 700 of them CPython's garbage
    collector runs inside a timed step (120–330 µs at paper size; its older generations
    every 7,000 steps, 3 ms and more). The closed loop itself leaves none.

    Parameters
    ----------
    mpc : MPC
        The controller.
    record : bool, default False
        Whether to record each step's problem (``mpc.current_problem``).

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> len(rec.times), len(rec.solve_times), rec.statuses[-1], rec.problems
    (10, 10, 'optimal', [])
    """

    def __init__(self, mpc: Any, record: bool = False) -> None:
        self.mpc = mpc
        self.record = record
        self.n_inputs, self.n_outputs = mpc.n_inputs, mpc.n_outputs
        self.problems: list[tuple[Any, float]] = []
        self.times: list[float] = []
        self.solve_times: list[float] = []  # the results' fields (see the class docstring)
        self.objectives: list[float] = []
        self.nodes: list[int] = []
        self.statuses: list[str] = []

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        """Reset the controller.

        Parameters
        ----------
        u0 : array_like, optional
            The initial position.
        command0 : array_like, optional
            The initial command.
        """
        self.mpc.reset(u0, command0)

    def ensure_prepared(self) -> None:
        """Set up the controller's compiled step unless it is (the simulator calls it after
        the reset, so that the first timed step does not include it)."""
        self.mpc.ensure_prepared()

    def step(self, y: Any, r: Any = None) -> Any:
        """One step of the controller, timed (its problem first, with ``record``).

        Parameters
        ----------
        y : array_like
            The measurement.
        r : array_like, optional
            The setpoint.

        Returns
        -------
        StepResult
            The controller's result.
        """
        if self.record:
            self.problems.append(self.mpc.current_problem(y, r))
        t0 = time.perf_counter()
        res = self.mpc.step(y, r)
        self.times.append(time.perf_counter() - t0)
        self.keep(res)
        return res

    def keep(self, res: Any) -> None:
        """Keep a step's solve time, objective, nodes and status.

        Parameters
        ----------
        res : StepResult
            The controller's result.
        """
        self.solve_times.append(res.solve_time)
        self.objectives.append(res.objective)
        self.nodes.append(res.nodes)
        self.statuses.append(res.status)


RecorderT = TypeVar("RecorderT", bound=Recorder)


def run_loop(
    sc: Scenario,
    steps: int,
    recorder: Callable[[Any], RecorderT],
    binary_horizon: int | None = None,
    compiled: bool = True,
) -> RecorderT:
    """``steps`` samples of the MIQP closed loop of ``sc``, the controller behind
    ``recorder(controller)``.

    Parameters
    ----------
    sc : Scenario
        The cell's scenario.
    steps : int
        The samples.
    recorder : callable
        Makes the recorder from the controller (:class:`Recorder` or a subclass).
    binary_horizon : int or None, default None
        The MIQP's binary horizon.
    compiled : bool, default True
        Whether the controller may use its compiled step.

    Returns
    -------
    Recorder
        The recorder (its ``mpc`` is the controller).

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> len(rec.times), rec.statuses[-1]
    (10, 'optimal')
    """
    model = sc.model()
    valve = sc.valve()
    strategy = build_strategy(
        "miqp", Plant(model, valve), sc.settings, encoding=sc.encoding, binary_horizon=binary_horizon
    )
    if not compiled:
        strategy.controller.compiled = False  # type: ignore[attr-defined]
    rec = recorder(strategy.controller)
    simulate_recorded(sc, model, valve, rec, steps)
    return rec


def simulate_recorded(sc: Scenario, model: Any, valve: Any, controller: Any, steps: int) -> None:
    """``steps`` samples of ``controller`` on ``model`` and ``valve`` with the disturbances,
    setpoints, noise and seed of ``sc``.

    Parameters
    ----------
    sc : Scenario
        The scenario.
    model : LinearModel
        The plant's model.
    valve : Valve
        The valves.
    controller : object
        The controller (or a :class:`Recorder`).
    steps : int
        The samples.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> sc = cell_scenario(base, 1, ("u2",))
    >>> rec = Recorder(run_loop(sc, 10, Recorder).mpc)
    >>> simulate_recorded(sc, sc.model(), sc.valve(), rec, 10)
    >>> len(rec.times)
    10
    """
    from ..sim.simulation import simulate

    simulate(
        model,
        valve,
        controller,
        steps,
        disturbances=sc.disturbances,
        setpoint=sc.settings.setpoint,
        setpoint_changes=sc.setpoint_changes,
        noise_std=sc.noise_std,
        seed=sc.seed,
    )


# --- what the bench reads of a controller (its public introspection) ----------------------


def extra_start(mpc: Any) -> int:
    """Index of the controller's first extra (binary / direction) variable, after the moves
    and the slacks: the variables whose regularisation :meth:`Instances.objective_of` removes.

    Parameters
    ----------
    mpc : MIQPMPC
        The controller.

    Returns
    -------
    int
        The index.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> extra_start(rec.mpc)
    4
    """
    return int(mpc.extra_start)


def solver_of(mpc: Any) -> Any:
    """The controller's solver adapter (a ``DaqpSolver``).

    Parameters
    ----------
    mpc : MPC
        The controller.

    Returns
    -------
    object
        The adapter.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> type(solver_of(rec.mpc)).__name__
    'DaqpSolver'
    """
    return mpc.solver


def runs_compiled(mpc: Any) -> bool:
    """Whether the controller's steps went through the compiled step (after a first step).

    Parameters
    ----------
    mpc : MPC
        The controller.

    Returns
    -------
    bool
        Whether they did.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> runs_compiled(rec.mpc)  # (numba is installed)
    True
    """
    return bool(mpc.runs_compiled)


# -------------------------------------------------------------------------------------------


def collect(
    base: Scenario, M: int, valves: tuple[str, ...], steps: int, binary_horizon: int | None, repeats: int
) -> Instances:
    """Run the MIQP closed loop ``repeats`` times (deterministic: the same states each time);
    the first run records the MIQPs, every run times the steps (the fastest is kept, as by
    :func:`retime`).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    M : int
        The control horizon.
    valves : tuple of str
        The backlash inputs.
    steps : int
        The samples.
    binary_horizon : int or None
        The binary horizon.
    repeats : int
        The timing runs.

    Returns
    -------
    Instances
        The recorded problems and our step's results.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> S.steps, S.status[0]
    (10, 'optimal')
    """
    sc = cell_scenario(base, M, valves)
    rec = run_loop(sc, steps, partial(Recorder, record=True), binary_horizon)
    mpc = rec.mpc
    probs = [p for p, _ in rec.problems]
    p0 = probs[0]
    S = Instances(
        M=M,
        valves=valves,
        binary_horizon=binary_horizon,
        encoding=mpc.encoding,  # as resolved ("auto" → compact or tight)
        H=p0.H,
        A=p0.A,
        kind=p0.kind,
        extra_start=extra_start(mpc),
        f=np.array([p.f for p in probs]),
        lower=np.array([p.lower for p in probs]),
        upper=np.array([p.upper for p in probs]),
        const=np.array([c for _, c in rec.problems]),
        ours_s=np.array(rec.times),
        daqp_s=np.array(rec.solve_times),
        objective=np.array(rec.objectives),
        nodes=np.array(rec.nodes),
        status=list(rec.statuses),
    )
    for _ in range(repeats - 1):
        retime(base, S)
    return S


def retime(base: Scenario, S: Instances) -> None:
    """Run the closed loop of ``S`` once more and keep each step's fastest time (ours and
    DAQP's own); the run must repeat the recorded one (same objectives).

    Parameters
    ----------
    base : Scenario
        The bench's case.
    S : Instances
        The instances (their times updated in place).

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> retime(base, S)
    >>> S.retimings_skipped  # (the second run repeated the first)
    0
    """
    sc = cell_scenario(base, S.M, S.valves)
    keep_fastest(S, run_loop(sc, S.steps, Recorder, S.binary_horizon), S.objective)


def keep_fastest(S: Instances, again: Recorder, reference: Any) -> None:
    """Keep each step's fastest time of ``S`` and of the re-timing run ``again`` (ours and
    DAQP's own) if ``again`` repeats the recorded run (its objectives are ``reference``).

    Parameters
    ----------
    S : Instances
        The instances (their times updated in place).
    again : Recorder
        The re-timing run.
    reference : array_like
        The recorded run's objectives.

    Examples
    --------
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = load_scenario(CASE)
    >>> S = collect(base, 1, ("u2",), 10, None, 1)
    >>> rec = run_loop(cell_scenario(base, 1, ("u2",)), 10, Recorder)
    >>> keep_fastest(S, rec, S.objective)
    >>> keep_fastest(S, rec, S.objective + 1.0)  # not the same run: its times are not kept
    >>> S.retimings_skipped
    1
    """
    obj = np.array(again.objectives)
    if np.allclose(obj, reference, rtol=1e-12, atol=0.0, equal_nan=True):
        np.minimum(S.ours_s, np.array(again.times), out=S.ours_s)
        np.minimum(S.daqp_s, np.array(again.solve_times), out=S.daqp_s)
    else:  # not the same run: its times are not the instances' (reported with the cell)
        S.retimings_skipped += 1


__all__ = [
    "CASE",
    "backlash_inputs",
    "paper_valve",
    "Instances",
    "Recorder",
    "cell_scenario",
    "collect",
    "keep_fastest",
    "retime",
    "run_loop",
    "simulate_recorded",
]
