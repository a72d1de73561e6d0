"""``backlash-mpc identify --refine-model``: the scenario's model as a starting point, its
gains, time constants and dead times refined jointly with the valves' bands
(``docs/identification.md``).

Every element ``(i, j)`` of the plant with a nonzero gain has three parameters: a gain factor
``g``, a time factor ``a`` and a dead time ``θ``; the element becomes
``g·N(a s)/D(a s)·e^{−θ s}`` (in the ``gain/tau`` form: gain ``g·K``, time constant ``a·τ``),
so integrating elements (``D(0) = 0``) are refined like the others. The objective is the sum
of squares of the joint valve fit from the outputs
(:func:`~backlash_mpc.sim.identification.fit_from_outputs`: the valves' bands, the
disturbance model and the output weights fitted inside for every candidate model), so the
model and the bands are fitted jointly, MIMO, on closed-loop data. The search is coordinate
descent: each parameter in turn one step either way (gain and time factors by a ratio,
dead times by one sample; the gain and time factors also together, along the ridge on
which a larger gain and a slower response fit about equally), the better kept; the ratios'
logarithms halve when a sweep finds nothing better.

Intervals include the model's uncertainty: every model the search evaluated whose sum of
squares is within the F-test bound of the best fit (the bound of
:mod:`backlash_mpc.sim.valve_profile`) is a model the data do not reject, and a valve's
interval is the union of its intervals over those models; a parameter's interval is the
range of its values over them, after a scan of each parameter outwards from the optimum
until the bound is crossed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..plant.transfer import TransferMatrix
from ..sim.identification import VALVE_MODELS, fit_from_outputs
from .identify import Identification, PlantData, _check_command_limits, identify
from .scenario import Scenario

#: The first step of the gain and time factors (a ratio), and the smallest before the
#: search stops.
GAIN_STEP = 1.2
TIME_STEP = 1.3
SMALLEST_STEP = 1.02
#: Sweeps over every parameter at most.
MAX_SWEEPS = 12
#: Steps of each parameter's outward scan at most (each way).
MAX_SCAN = 12


@dataclass(frozen=True)
class _Point:
    g: tuple[float, ...]
    a: tuple[float, ...]
    theta: tuple[float, ...]


def _elements(plant: TransferMatrix) -> list[tuple[int, int]]:
    gain = np.asarray(plant.gain, dtype=float)
    return [(i, j) for i in range(gain.shape[0]) for j in range(gain.shape[1]) if gain[i, j] != 0.0]


def _disturbances(plant: TransferMatrix) -> dict[str, Any]:
    if plant.disturbance_form is None:
        return {}
    kw: dict[str, Any] = {
        "disturbance_delay": plant.disturbance_delay,
        "disturbance_names": list(plant.disturbance_names),
    }
    if plant.disturbance_form == "gain/tau":
        kw.update(disturbance_gain=plant.disturbance_gain, disturbance_tau=plant.disturbance_tau)
    else:
        kw.update(disturbance_num=plant.disturbance_num, disturbance_den=plant.disturbance_den)
    return kw


def refined_plant(plant: TransferMatrix, gain_factor: Any, time_factor: Any, delay: Any) -> TransferMatrix:
    """The plant with every element's gain and time scaled and its dead time replaced.

    Parameters
    ----------
    plant : TransferMatrix
        The starting model.
    gain_factor, time_factor : array_like, shape (p, m)
        Per element: the factor on its gain, and on its time (``N(s)/D(s)`` becomes
        ``N(a s)/D(a s)``: every time constant times ``a``).
    delay : array_like, shape (p, m)
        Per element: its dead time, in the plant's time unit.

    Returns
    -------
    TransferMatrix
        In the starting model's form, with its names and disturbance channels.

    Examples
    --------
    >>> g = TransferMatrix([[2.0]], [[10.0]], [[1.0]])
    >>> r = refined_plant(g, [[1.5]], [[2.0]], [[3.0]])
    >>> float(r.gain[0, 0]), float(r.tau[0, 0]), float(r.delay[0, 0])
    (3.0, 20.0, 3.0)
    """
    p, m = plant.n_outputs, plant.n_inputs
    gf = np.broadcast_to(np.asarray(gain_factor, dtype=float), (p, m))
    tf = np.broadcast_to(np.asarray(time_factor, dtype=float), (p, m))
    names = {
        "input_names": list(plant.input_names),
        "output_names": list(plant.output_names),
        "sample_time_unit": plant.sample_time_unit,
        "measured_disturbances": list(plant.measured_disturbances),
        **_disturbances(plant),
    }
    if plant.form == "gain/tau":
        tau = np.asarray(plant.tau, dtype=float) * tf
        return TransferMatrix(np.asarray(plant.gain) * gf, tau, np.asarray(delay, dtype=float), **names)
    num = [
        [
            np.asarray(plant.num[i][j]) * gf[i, j] * tf[i, j] ** np.arange(len(plant.num[i][j]))[::-1]
            for j in range(m)
        ]
        for i in range(p)
    ]
    den = [
        [np.asarray(plant.den[i][j]) * tf[i, j] ** np.arange(len(plant.den[i][j]))[::-1] for j in range(m)]
        for i in range(p)
    ]
    return TransferMatrix(num=num, den=den, delay=np.asarray(delay, dtype=float), **names)


@dataclass(frozen=True)
class ModelRefinement:
    """The refined model and the models the data do not reject (:func:`refine_model`).

    Parameters
    ----------
    plant : TransferMatrix
        The refined plant.
    parameters : dict of str to float
        ``gain[i][j]`` (the refined element's steady-state gain; for an integrating element
        its gain factor on the starting model), ``time_factor[i][j]`` and
        ``delay[i][j]`` per refined element.
    intervals : dict of str to (float, float)
        Each parameter's range over the models within the bound.
    sse, threshold : float
        The best fit's sum of squares and the F-test bound on it.
    evaluations : int
        Models fitted.
    accepted : int
        Models within the bound.

    Examples
    --------
    >>> g = TransferMatrix([[2.0]], [[10.0]], [[1.0]])
    >>> r = ModelRefinement(g, {"gain[0][0]": 2.0}, {"gain[0][0]": (1.9, 2.1)}, 1.0, 1.1, 30, 4)
    >>> r.document()["intervals"], r.document()["models_within_bound"]
    ({'gain[0][0]': [1.9, 2.1]}, 4)
    """

    plant: TransferMatrix
    parameters: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    sse: float
    threshold: float
    evaluations: int
    accepted: int

    def document(self) -> dict[str, Any]:
        """The refinement's part of ``identified.json``.

        Returns
        -------
        dict
            The parameters, their intervals, the fit, the bound and the models counted.
        """
        return {
            "parameters": dict(self.parameters),
            "intervals": {k: list(v) for k, v in self.intervals.items()},
            "sse": self.sse,
            "threshold": self.threshold,
            "evaluations": self.evaluations,
            "models_within_bound": self.accepted,
        }


def _check(scenario: Scenario, valve_model: str) -> list[tuple[int, int]]:
    plant = scenario.plant
    if not isinstance(plant, TransferMatrix):
        raise ValidationError(
            "plant", "a transfer matrix (gain/tau or num/den elements)", type(plant).__name__
        )
    elements = _elements(plant)
    if not elements:
        raise ValidationError("plant.gain", "at least one nonzero element to refine", "all zero")
    return elements


def refine_model(
    scenario: Scenario, data: PlantData, *, valve_model: str = "backlash"
) -> tuple[Identification, ModelRefinement]:
    """Refine the scenario's gains, time constants and dead times jointly with the valves.

    Parameters
    ----------
    scenario : Scenario
        The starting model (its plant), the valves' names and limits.
    data : PlantData
        The record (closed-loop data are fine); positions read back are used where given.
    valve_model : {"backlash", "stiction"}
        The valve model fitted.

    Returns
    -------
    identification : Identification
        The valves' estimates with the refined model, each interval the union over the
        models the data do not reject.
    refinement : ModelRefinement
        The refined model and its parameters' intervals.

    Raises
    ------
    ValidationError
        A plant that is not a transfer matrix, or has no element to refine; and whatever
        :func:`~backlash_mpc.workflow.identify.identify` refuses.

    Examples
    --------
    A first-order loop (gain 2, time constant 8 s, dead time 2 s) behind a valve with a
    backlash of 0.04, its model given 20 % high in gain, 30 % short in lag and a sample
    long in dead time:

    >>> import dataclasses
    >>> import numpy as np
    >>> from backlash_mpc.workflow.identify import PlantData
    >>> from backlash_mpc.workflow.runner import simulate_scenario
    >>> from backlash_mpc.workflow.scenario import loads_scenario
    >>> true = loads_scenario('''
    ... name = "flow-loop"
    ... description = "A first-order loop behind a valve with backlash."
    ... [plant]
    ... sample_time = 1.0
    ... time_unit = "s"
    ... inputs = ["valve"]
    ... outputs = ["flow"]
    ... gain = [[2.0]]
    ... tau = [[8.0]]
    ... delay = [[2.0]]
    ... [valves]
    ... backlash = [0.04]
    ... command_min = [-1.0]
    ... command_max = [1.0]
    ... [controller]
    ... prediction_horizon = 20
    ... control_horizon = 2
    ... output_weight = [1.0]
    ... move_weight = [0.2]
    ... [simulation]
    ... steps = 200
    ... noise_std = 0.002
    ... seed = 3
    ... [[simulation.setpoint_change]]
    ... output = "flow"
    ... time = 20
    ... value = 0.2
    ... [[simulation.setpoint_change]]
    ... output = "flow"
    ... time = 110
    ... value = -0.1
    ... ''')
    >>> run = simulate_scenario(true, "standard")
    >>> data = PlantData(run.time, run.c, run.y_measured, np.full_like(run.c, np.nan), (), "record")
    >>> rough = dataclasses.replace(true, plant=refined_plant(true.plant, [[1.2]], [[0.7]], [[3.0]]))
    >>> result, refinement = refine_model(rough, data)
    >>> p = refinement.parameters
    >>> round(p["gain[0][0]"], 1), round(p["tau[0][0]"]), p["delay[0][0]"]
    (2.0, 8, 2.0)
    >>> lo, hi = result.estimates[0].intervals["backlash"]
    >>> bool(lo <= 0.04 <= hi)
    True
    """
    elements = _check(scenario, valve_model)
    if valve_model not in VALVE_MODELS:
        raise ValidationError("valve_model", f"one of {', '.join(VALVE_MODELS)}", valve_model)
    _check_command_limits(scenario, data)  # before the search: a record outside them is refused
    plant: TransferMatrix = scenario.plant
    dt = float(scenario.sample_time)
    p, m = plant.n_outputs, plant.n_inputs
    start = _Point(
        tuple(1.0 for _ in elements),
        tuple(1.0 for _ in elements),
        tuple(float(plant.delay[i, j]) for i, j in elements),
    )
    cache: dict[_Point, tuple[float, float, list[Any]]] = {}

    def matrices(pt: _Point) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g, a, d = np.ones((p, m)), np.ones((p, m)), np.array(plant.delay, dtype=float)
        for k, (i, j) in enumerate(elements):
            g[i, j], a[i, j], d[i, j] = pt.g[k], pt.a[k], pt.theta[k]
        return g, a, d

    def evaluate(pt: _Point) -> float:
        if pt not in cache:
            try:
                model = refined_plant(plant, *matrices(pt)).discretize(dt)
                est, diag = fit_from_outputs(
                    model,
                    data.command,
                    data.outputs,
                    scenario.input_names,
                    valve_model=valve_model,
                    position_min=scenario.command_min,
                    position_max=scenario.command_max,
                    known_positions=data.position,
                )
            except ValidationError:
                cache[pt] = (np.inf, np.inf, [])
            else:
                cache[pt] = (np.inf, np.inf, est) if diag is None else (diag.sse, diag.threshold, est)
        return cache[pt][0]

    def moved(pt: _Point, k: int, which: str, step: float, sign: int) -> _Point:
        g, a, d = list(pt.g), list(pt.a), list(pt.theta)
        if which in ("g", "ga"):
            g[k] *= step**sign
        if which in ("a", "ga"):
            a[k] *= (steps["a"] if which == "ga" else step) ** sign
        else:
            d[k] = max(d[k] + sign * dt, 0.0)
        return _Point(tuple(g), tuple(a), tuple(d))

    best = start
    steps = {"g": GAIN_STEP, "a": TIME_STEP, "d": 1.0}
    for _ in range(MAX_SWEEPS):
        improved = False
        for k in range(len(elements)):
            for which in ("g", "a", "ga", "d"):  # gain and time together: along their ridge
                for sign in (1, -1):
                    cand = moved(best, k, which, steps["g" if which == "ga" else which], sign)
                    if evaluate(cand) < evaluate(best):
                        best, improved = cand, True
        if not improved:
            if steps["g"] <= SMALLEST_STEP:
                break
            steps["g"], steps["a"] = np.sqrt(steps["g"]), np.sqrt(steps["a"])
    threshold = cache[best][1]
    # each parameter scanned outwards from the optimum until the bound is crossed
    for k in range(len(elements)):
        for which in ("g", "a", "d"):
            step = 1.0 if which == "d" else max(steps[which], SMALLEST_STEP)
            for sign in (1, -1):
                pt = best
                for _ in range(MAX_SCAN):
                    nxt = moved(pt, k, which, step, sign)
                    if nxt == pt or evaluate(nxt) > threshold:
                        break
                    pt = nxt
    within = [pt for pt, (sse, _, _) in cache.items() if sse <= threshold]
    refined = refined_plant(plant, *matrices(best))
    result = identify(dataclasses.replace(scenario, plant=refined), data, valve_model=valve_model)
    result = dataclasses.replace(
        result, estimates=[_union(e, [cache[pt][2] for pt in within]) for e in result.estimates]
    )
    params: dict[str, float] = {}
    intervals: dict[str, tuple[float, float]] = {}
    for k, (i, j) in enumerate(elements):
        tag = f"[{i}][{j}]"
        gain0, tau0 = float(plant.gain[i, j]), plant.tau
        integrating = not np.isfinite(gain0)
        scale = 1.0 if integrating else gain0
        params[f"gain{tag}"] = float(best.g[k] * scale)
        params[f"time_factor{tag}"] = float(best.a[k])
        params[f"delay{tag}"] = float(best.theta[k])
        gs = [pt.g[k] * scale for pt in within]
        intervals[f"gain{tag}"] = (float(min(gs)), float(max(gs)))
        a_s, d_s = [float(pt.a[k]) for pt in within], [float(pt.theta[k]) for pt in within]
        intervals[f"time_factor{tag}"] = (min(a_s), max(a_s))
        intervals[f"delay{tag}"] = (min(d_s), max(d_s))
        if tau0 is not None:
            t0 = float(tau0[i, j])
            params[f"tau{tag}"] = float(best.a[k]) * t0
            intervals[f"tau{tag}"] = (min(a_s) * t0, max(a_s) * t0)
    refinement = ModelRefinement(
        refined, params, intervals, cache[best][0], threshold, len(cache), len(within)
    )
    return dataclasses.replace(result, refinement=refinement), refinement


def _union(est: Any, others: list[list[Any]]) -> Any:
    """``est`` with each interval widened to the union over the accepted models' estimates
    of the same valve (identifiable ones)."""
    if not est.identifiable:
        return est
    intervals = dict(est.intervals)
    for found in others:
        for o in found:
            if o is None or o.name != est.name or not o.identifiable:
                continue
            for q, iv in o.intervals.items():
                if iv is not None and intervals.get(q) is not None:
                    lo, hi = intervals[q]
                    intervals[q] = (min(lo, iv[0]), max(hi, iv[1]))
    return dataclasses.replace(est, intervals=intervals)
