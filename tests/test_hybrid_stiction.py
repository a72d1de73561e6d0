"""Correctness proofs of the stiction hybrid MPC (``docs/design.md``, "The exact hybrid MPC";
``backlash_mpc.control.valve_models.stiction``), mirroring ``test_hybrid``'s for the play operator.

* On random instances (both move penalties, command rate limits, position limits apart from
  the command limits, soft output limits, pure stick-slip ``f_d = 0`` to ``f_d = f_s``, banks
  mixing sticky, backlash and free valves) the step's objective equals the best of an
  exhaustive enumeration of the ``3^(sticky valves × M)`` modes, each a convex QP solved by
  quadprog (``stiction_reference``, which shares nothing with DAQP or the controller's rows);
  the planned positions are the plant's stiction rule applied to the planned commands.
* SCIP, on a formulation written from the rule (one-hot modes, big-M), agrees.
* ``f_s = f_d = d`` plans the same positions and commands with the same objective as the
  backlash hybrid with ``d̂ = d`` (position penalty, no command rate limit).
* In closed loop against the simulated valve the tracked position is the valve's, exactly;
  the command is always finite and within its limits, and a failed solve holds and says so.

Tolerances as ``test_hybrid``'s: a pattern whose feasibility flips within DAQP's primal
tolerance is bracketed between the optimum with every limit loosened by 1e-6 and the exact one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backlash_mpc import HybridMPC, MPCSettings, Valve
from backlash_mpc.control.base import Measurement
from backlash_mpc.control.valve_models.stiction import StictionOperator, stiction_rule
from backlash_mpc.errors import ValidationError, ValidationTypeError
from hybrid_reference import hybrid_data
from stiction_reference import enumerate_stiction, scip_stiction, stiction_data
from test_hybrid import Case, random_case, rel_diff, signal

N_INSTANCES = 250
REL = 1e-6
RELAX = 1e-6


def bands(rng: np.random.Generator, case: Case) -> tuple[np.ndarray, np.ndarray]:
    """Stiction bands on the case's valves with ``d > 0``: f_s from its d, f_d/f_s one of 0,
    ½, a random ratio or 1 (a backlash valve)."""
    f_s = case.d.copy()
    ratio = rng.choice([0.0, 0.5, float(rng.uniform()), 1.0], len(f_s))
    return f_s, f_s * ratio


def stiction_case(rng: np.random.Generator, max_bin: int = 4) -> tuple[Case, np.ndarray, np.ndarray]:
    case = random_case(rng, max_bin)
    f_s, f_d = bands(rng, case)
    # the move limit must allow the smallest slip f_s − f_d (plus the margin)
    mm = case.settings.move_max
    if mm is not None:
        mm = np.maximum(np.asarray(mm, dtype=float), 1.01 * (f_s - f_d) + 1e-4)
        case.settings = case.settings.replace(move_max=mm)
    return case, f_s, f_d


def controller(case: Case, f_s: np.ndarray, f_d: np.ndarray, **kw: Any) -> HybridMPC:
    return HybridMPC(
        case.model,
        case.settings,
        stiction_static_estimate=f_s,
        stiction_dynamic_estimate=f_d,
        **{**case.options, **kw},
    )


def _instances(seed: int, n: int, **kw: Any) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        case, f_s, f_d = stiction_case(rng)
        h = controller(case, f_s, f_d, **kw)
        h.reset(case.u0)
        p = case.model.n_outputs
        for _ in range(case.n_warm):
            h.step(*signal(rng, p))
        y, r = signal(rng, p)
        data = stiction_data(h, hybrid_data(h, y, r))
        ref = enumerate_stiction(data)
        v_prev = h.last_intended
        res = h.step(y, r)
        rec: dict[str, Any] = {"res": res, "ref": ref, "f_s": f_s, "f_d": f_d, "options": case.options}
        if res.success and ref.pattern is not None:
            rec["diff"] = rel_diff(res.objective, ref.objective)
            if rec["diff"] > REL:
                rec["ref_relaxed"] = enumerate_stiction(data, relax=RELAX)
            pos, cmd = h.last_plan()
            errors = []
            for j in np.flatnonzero(f_s > 0):
                for i in range(h.M):
                    before = pos[i - 1, j] if i else v_prev[j]
                    # (a command on the band's edge, within DAQP's tolerance, may be either)
                    errors.append(
                        min(
                            abs(pos[i, j] - stiction_rule(before, cmd[i, j], f_s[j] + t, f_d[j]))
                            for t in (-1e-6, 1e-6)
                        )
                    )
            rec["rule_error"] = max(errors, default=0.0)
            rec["limit_error"] = float(
                max(
                    np.max(cmd - h.command_max),
                    np.max(h.command_min - cmd),
                    np.max(pos - h.input_max),
                    np.max(h.input_min - pos),
                )
            )
        out.append(rec)
    return out


@pytest.fixture(scope="module")
def run() -> list[dict[str, Any]]:
    return _instances(20261220, N_INSTANCES)


def test_objective_equals_enumeration(run: list[dict[str, Any]]) -> None:
    n_bracket = n_early = 0
    for k, rec in enumerate(run):
        res, ref = rec["res"], rec["ref"]
        assert ref.pattern is not None, f"instance {k}: no feasible pattern (staying stuck always is)"
        assert res.success, (k, res.status, res.message)
        if rec["diff"] <= REL:
            continue
        if res.status == "feasible":  # DAQP stopped early and says so: a point, not the optimum
            assert res.objective >= rec["ref_relaxed"].objective - REL * max(abs(ref.objective), 1e-2)
            n_early += 1
            continue
        lo = rec["ref_relaxed"].objective
        assert (
            lo - REL * max(abs(lo), 1e-2)
            <= res.objective
            <= ref.objective + REL * max(abs(ref.objective), 1e-2)
        ), (k, res.objective, ref.objective, lo, rec["options"])
        n_bracket += 1
    assert n_bracket <= N_INSTANCES // 50, n_bracket
    assert n_early <= N_INSTANCES // 50, n_early  # (4 of 250 today, all with the "command" penalty)


def test_planned_positions_are_the_stiction_rule_of_the_planned_commands(run: list[dict[str, Any]]) -> None:
    errors = [rec["rule_error"] for rec in run if "rule_error" in rec]
    assert len(errors) == N_INSTANCES
    assert max(errors) <= 1e-6  # DAQP's primal tolerance (a slip clears the band by the margin)
    assert max(rec["limit_error"] for rec in run) <= 1e-6


def test_the_instances_cover_the_interesting_cases(run: list[dict[str, Any]]) -> None:
    """Pure stick-slip, partial slip and backlash valves, both penalties and rate limits
    occur, and the optimum has every mode often (the integers matter)."""
    ratios = {
        float(np.round(r, 3)) for rec in run for r in rec["f_d"][rec["f_s"] > 0] / rec["f_s"][rec["f_s"] > 0]
    }
    assert {0.0, 0.5, 1.0} <= ratios
    assert {rec["options"]["move_penalty"] for rec in run} == {"position", "command"}
    assert sum("command_rate_max" in rec["options"] for rec in run) > 30
    modes = [m for rec in run for pat in rec["ref"].pattern.values() for m in pat]
    assert modes.count(0) > 50 and modes.count(1) > 50 and modes.count(-1) > 50
    assert sum(rec["res"].nodes > 1 for rec in run) > 50


def test_scip_agrees_with_the_stiction_hybrid_and_the_enumeration() -> None:
    pytest.importorskip("pyscipopt")
    rng = np.random.default_rng(7)
    for _ in range(10):
        case, f_s, f_d = stiction_case(rng, max_bin=3)
        h = controller(case, f_s, f_d)
        h.reset(case.u0)
        for _ in range(case.n_warm):
            h.step(*signal(rng, case.model.n_outputs))
        y, r = signal(rng, case.model.n_outputs)
        data = stiction_data(h, hybrid_data(h, y, r))
        status, obj = scip_stiction(data)
        res = h.step(y, r)
        ref = enumerate_stiction(data)
        assert status == "optimal"
        assert rel_diff(obj, ref.objective) <= 1e-5, (obj, ref.objective)
        assert rel_diff(res.objective, obj) <= 1e-5, (res.objective, obj, case.options)


def test_equal_bands_are_the_backlash_hybrid() -> None:
    """``f_s = f_d = d``: the same plan (positions, and commands where the valve moves),
    objective and sent command as the play operator with ``d̂ = d``, step after step
    (position penalty, no rate limit; the play operator's mixed-integer problem, not its
    convex case)."""
    rng = np.random.default_rng(11)
    n_moves = 0
    for _ in range(25):
        case = random_case(rng)
        opts = {"move_penalty": "position"}
        # (both mixed-integer: the convex case's QP is exact where branch and bound stops
        # within its tolerance, so the loops would part by 1e-5 and then go their own ways)
        play = HybridMPC(case.model, case.settings, backlash_estimate=case.d, detect_convex=False, **opts)
        sticky = HybridMPC(
            case.model,
            case.settings,
            stiction_static_estimate=case.d,
            stiction_dynamic_estimate=case.d,
            **opts,
        )
        assert sticky.stiction and not play.stiction
        play.reset(case.u0)
        sticky.reset(case.u0)
        for _ in range(6):
            y, r = signal(rng, case.model.n_outputs)
            v0 = play.last_intended
            a, b = play.step(y, r), sticky.step(y, r)
            assert a.success and b.success
            assert rel_diff(b.objective, a.objective) <= 1e-6, (a.objective, b.objective)
            pa, ca = play.last_plan()
            pb, cb = sticky.last_plan()
            np.testing.assert_allclose(pb, pa, atol=1e-6)
            # a moving valve's command is V ± d in both; at a zero move the command may sit
            # anywhere in the band (ties both models leave open), and the step sends c(k−1)
            moving = np.abs(np.diff(np.vstack([v0, pa]), axis=0)) > 1e-6
            np.testing.assert_allclose(cb[moving], ca[moving], atol=1e-6)
            np.testing.assert_allclose(b.command, a.command, atol=1e-6)
            np.testing.assert_allclose(b.intended, a.intended, atol=1e-6)
            n_moves += bool(np.any(a.intended != v0))
    assert n_moves > 30


def _loop(
    valve: Valve, h: HybridMPC, steps: int, rng: np.random.Generator, measured: bool = False
) -> list[Any]:
    """Closed loop against ``valve``: per step the result, the valve's position after it, the
    position the controller planned from, the valve's reading it was given and whether each
    sticky valve stuck."""
    model = h.model
    x = np.zeros(model.n_states)
    pos = valve.reset()
    h.reset()
    out = []
    for k in range(steps):
        if k % 15 == 0:  # setpoint steps of random size
            r = np.full(model.n_outputs, rng.uniform(-0.4, 0.4))
        y = model.C @ x
        res = h.step(Measurement(y, positions=pos) if measured else y, r)
        assert np.all(np.isfinite(res.command))
        assert np.all(res.command >= h.command_min) and np.all(res.command <= h.command_max)
        last = h.valve_model.last(h)
        planned_from = None if last is None else np.asarray(last[0]).copy()
        seen = pos.copy()
        pos = valve.step(res.command)
        out.append((res, pos.copy(), planned_from, seen, h.valve_model.stuck(h).copy()))
        x = model.A @ x + model.B @ pos
    return out


def _two_by_two() -> Any:
    from backlash_mpc import TransferMatrix

    return TransferMatrix(
        [[2.0, -1.0], [1.0, 3.0]], [[8.0, 5.0], [6.0, 12.0]], [[1.0, 2.0], [2.0, 1.0]]
    ).discretize(1.0)


@pytest.mark.parametrize("ratio", [0.0, 0.5, 1.0])
def test_tracked_position_is_the_valves_in_closed_loop(ratio: float) -> None:
    """A sticky valve beside a free one: the position the controller tracks is the valve's,
    exactly, through stuck and slipping steps."""
    rng = np.random.default_rng(int(ratio * 10))
    f_s = np.array([0.04, 0.0])
    valve = Valve(stiction_static=f_s, stiction_dynamic=ratio * f_s, command_min=-1.0, command_max=1.0)
    h = HybridMPC(_two_by_two(), MPCSettings(prediction_horizon=15, control_horizon=2), valve=valve)
    assert h.stiction
    n_stuck = n_slip = 0
    for res, pos, _, _, stuck_now in _loop(valve, h, 80, rng):
        np.testing.assert_allclose(res.intended, pos, atol=1e-12)
        assert res.success
        stuck = bool(stuck_now[0])
        n_stuck += stuck
        n_slip += not stuck
    assert n_stuck >= 3 and n_slip > 5


def test_measured_position_corrects_wrong_bands() -> None:
    """With a positioner the controller plans from the valve's position, whatever its bands."""
    rng = np.random.default_rng(4)
    valve = Valve(stiction_static=[0.05, 0.0], stiction_dynamic=[0.0, 0.0], command_min=-1.0, command_max=1.0)
    h = HybridMPC(
        _two_by_two(),
        MPCSettings(prediction_horizon=15, control_horizon=2, command_min=-1.0, command_max=1.0),
        stiction_static_estimate=[0.03, 0.0],
        stiction_dynamic_estimate=[0.01, 0.0],
        measured_position=True,
    )
    assert h.uses_position
    n = 0
    for res, _, planned_from, seen, _ in _loop(valve, h, 40, rng, measured=True)[1:]:
        if res.success:
            np.testing.assert_array_equal(planned_from, np.clip(seen, h.input_min, h.input_max))
            n += 1
    assert n > 30


def test_a_failed_solve_holds_the_command_and_says_so() -> None:
    from test_reliability import FlakySolve

    rng = np.random.default_rng(2)
    case, f_s, f_d = stiction_case(rng)
    h = controller(case, f_s, f_d)
    h.compiled = False  # (the numpy path's solver adapter; the kernel's failures: test_compiled_stiction)
    h.reset(case.u0)
    h.step(*signal(rng, case.model.n_outputs))
    FlakySolve(h.solver, {0: "raise", 1: "infeasible", 2: "nan_optimal"})
    for want in ("failed", "infeasible", "failed"):
        c0, v0 = h.last_command, h.last_intended
        res = h.step(*signal(rng, case.model.n_outputs))
        assert not res.success and res.status == want and "held" in res.message
        assert np.array_equal(res.command, c0) and np.array_equal(res.intended, v0)
    assert h.step(*signal(rng, case.model.n_outputs)).success


def test_bad_bands_name_the_field() -> None:
    from backlash_mpc import TransferMatrix

    model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    kw: dict[str, Any] = {"command_min": -1.0, "command_max": 1.0}
    with pytest.raises(ValidationError, match=r"stiction_dynamic_estimate\[0\]"):
        HybridMPC(model, stiction_static_estimate=0.02, stiction_dynamic_estimate=0.05, **kw)
    with pytest.raises(ValidationError, match=r"stiction_static_estimate\[0\]"):
        HybridMPC(model, stiction_static_estimate=1.5, stiction_dynamic_estimate=0.0, **kw)
    with pytest.raises(ValidationError, match="stiction_static_estimate"):
        HybridMPC(model, stiction_static_estimate=[0.1, 0.1], stiction_dynamic_estimate=0.0, **kw)
    with pytest.raises(ValidationError, match="stiction_dynamic_estimate"):
        HybridMPC(model, stiction_static_estimate=0.1, **kw)  # no valve to take f_d from
    # a move limit below twice the smallest slip is raised to it (the valve cannot move less
    # than one slip, and an out-and-back pair reaches every position within twice that)
    kw["move_max"] = 0.05
    raised = HybridMPC(model, stiction_static_estimate=0.1, stiction_dynamic_estimate=0.04, **kw)
    assert raised.move_max[0] == pytest.approx(2 * 0.06 + 2e-5)
    kw["move_max"] = 0.5  # a larger limit stays
    kept = HybridMPC(model, stiction_static_estimate=0.1, stiction_dynamic_estimate=0.04, **kw)
    assert kept.move_max[0] == 0.5
    with pytest.raises(ValidationError, match="stiction_static_estimate"):
        StictionOperator([-0.1], [0.0])
    assert HybridMPC(model, MPCSettings(), valve=Valve(0.05, -1.0, 1.0)).stiction is False


# --------------------------------------------------------------------------------------
# Scenario files
# --------------------------------------------------------------------------------------


def _stiction_scenario(**strategies: Any) -> Any:
    import copy

    from backlash_mpc.workflow.scenario import load_scenario, scenario_from_dict

    data = copy.deepcopy(load_scenario("wood-berry-stiction").data)
    data["strategies"] = {"run": ["hybrid"], "identify": "none", **strategies}
    return scenario_from_dict(data)


def test_scenario_keys_select_and_check_the_stiction_bands() -> None:
    from backlash_mpc.workflow.runner import scenario_strategy
    from backlash_mpc.workflow.scenario import ScenarioError

    default = scenario_strategy(_stiction_scenario(), "hybrid")  # the true bands
    assert default.controller.stiction
    assert default.info["stiction_estimate"] == {"static": [0.025, 0.0], "dynamic": [0.0125, 0.0]}
    given = scenario_strategy(_stiction_scenario(stiction_static_estimate=[0.02, 0.0]), "hybrid")
    assert given.info["stiction_estimate"] == {"static": [0.02, 0.0], "dynamic": [0.0125, 0.0]}
    estimated = scenario_strategy(_stiction_scenario(hybrid={"valve_state": "estimated"}), "hybrid")
    assert estimated.controller.controller.stiction and estimated.info["valve_state"] == "estimated"
    own = _stiction_scenario(hybrid={"backlash_estimate": [0.02, 0.0]})  # d̂ alone: the play operator
    assert not scenario_strategy(own, "hybrid").controller.stiction
    cases = [
        ({"stiction_dynamic_estimate": [0.05, 0.0]}, r"strategies\.stiction_dynamic_estimate\[0\]"),
        ({"stiction_static_estimate": [0.7, 0.0]}, r"strategies\.stiction_static_estimate\[0\]"),
        ({"stiction_static_estimate": [-0.1, 0.0]}, r"strategies\.stiction_static_estimate"),
        (
            {"hybrid": {"stiction_dynamic_estimate": [0.03, 0.0]}},
            r"strategies\.hybrid\.stiction_dynamic_estimate\[0\]",
        ),
        ({"stiction_static_estimate": [0.02, 0.0], "identify": "outputs"}, r"strategies\.identify"),
    ]
    for keys, field in cases:
        with pytest.raises((ScenarioError, ValidationError), match=field):
            scenario_strategy(_stiction_scenario(**keys), "hybrid")


def test_identify_fits_the_stiction_rule_for_the_hybrid() -> None:
    """``identify = "outputs"`` on a sticky plant: the hybrid gets the bands of a stiction fit
    of the standard loop's record (near the true 0.025 / 0.0125), the others the backlash fit's
    d̂."""
    import copy
    import dataclasses

    from backlash_mpc.workflow.runner import (
        _hybrid_bands_identified,
        _identified,
        _valve_state_given,
        identify_from_run,
        simulate_scenario,
    )

    scenario = dataclasses.replace(_stiction_scenario(), identify="outputs", steps=250)
    recorded = simulate_scenario(scenario, "standard")
    d_hat, _ = identify_from_run(scenario, recorded, "outputs")
    with_bands, record = _hybrid_bands_identified(scenario, recorded)
    f_s = with_bands.strategy_options["hybrid"]["stiction_static_estimate"]
    f_d = with_bands.strategy_options["hybrid"]["stiction_dynamic_estimate"]
    assert record["reflux.stiction_static"] == f_s[0]
    # planned slips clear the static band's whole interval, and at least a step of the
    # valve-state estimate's grid
    from backlash_mpc.control.valve_state import BREAKAWAY_MARGIN

    fit = _identified_estimates(scenario, recorded)
    hi = fit.intervals["stiction_static"][1]
    margin = with_bands.strategy_options["hybrid"]["slip_margin"]
    assert margin[0] == pytest.approx(max(hi - f_s[0], BREAKAWAY_MARGIN * f_s[0], 0.0)) and margin[0] > 0.0
    # the steam valve has no stiction: its fit's interval of f_s reaches 0, so it is an
    # ordinary input for the hybrid (it would be a stick-slip valve of f̂_s > 0 otherwise)
    steam = _identified(scenario, recorded, "outputs", "stiction").estimates[1]
    assert steam.intervals["stiction_static"][0] <= 0.0 < steam.values["stiction_static"]
    assert f_s[1] == 0.0 and f_d[1] == 0.0 and record["steam.stiction_static"] == 0.0
    assert abs(f_s[0] - 0.025) < 0.005 and abs(f_d[0] - 0.0125) < 0.005, (f_s, f_d)
    assert 0.0125 <= d_hat[0] + 1e-3 and d_hat[0] <= 0.025 + 1e-3  # (a backlash-equivalent)
    # the fit can miss the valve: by default the hybrid corrects its bands and position from the
    # outputs (issue 22), unless the scenario says where its valve state comes from
    assert with_bands.strategy_options["hybrid"]["valve_state"] == "estimated"
    assert not _valve_state_given(scenario, {})
    for key, value in (("valve_state", "tracked"), ("measured_position", False)):
        data = copy.deepcopy(scenario.data)
        data["controller"][key] = value
        assert _valve_state_given(dataclasses.replace(scenario, data=data), {})
        assert _valve_state_given(scenario, {key: value})


def test_a_valve_whose_record_does_not_show_sticking_is_an_ordinary_input(monkeypatch: Any) -> None:
    """A free valve's stiction fit can put ``f̂_s > 0`` with an interval that leaves out 0 (on
    the ``stiction`` study's steam valve, 5 of 18 records): the search over the bands finds a
    drop of the sum of squares that a profile interval reads as sticking. The hybrid plans a
    valve as sticky only where the fit's bootstrap refuses the free valve at 5 %; the p-value
    is in the record. (Planned sticky, that steam valve was held by the noise hold: 1.61 →
    2.05 on one of those runs.)"""
    import dataclasses
    from types import SimpleNamespace

    from backlash_mpc.sim.valve_profile import ValveEstimate
    from backlash_mpc.workflow import runner

    def fit(p_steam: float) -> SimpleNamespace:
        def valve(name: str, f_s: float, f_d: float, p: float) -> ValveEstimate:
            values = {"backlash": (f_s + f_d) / 2, "stiction_static": f_s, "stiction_dynamic": f_d}
            intervals = {k: (0.8 * v, 1.2 * v) for k, v in values.items()}
            return ValveEstimate(name, "outputs", "stiction", True, values, intervals, stiction_p_value=p)

        return SimpleNamespace(
            estimates=[valve("reflux", 0.025, 0.0125, 0.005), valve("steam", 4e-4, 1.5e-4, p_steam)]
        )

    scenario = dataclasses.replace(_stiction_scenario(), identify="outputs")
    for p_steam, sticky in ((0.3, False), (0.055, False), (0.01, True)):
        monkeypatch.setattr(runner, "_identified", lambda *_a, p=p_steam: fit(p))
        with_bands, record = runner._hybrid_bands_identified(scenario, None)  # type: ignore[arg-type]
        f_s = with_bands.strategy_options["hybrid"]["stiction_static_estimate"]
        assert f_s[0] == 0.025 and (f_s[1] == 4e-4) == sticky, (p_steam, f_s)
        assert record["steam.stiction_p_value"] == p_steam and record["reflux.stiction_p_value"] == 0.005


def test_planned_slips_clear_more_than_a_narrow_interval_of_the_static_band() -> None:
    """A stick-slip fit's slip margin is its static band's interval, but at least a step of the
    estimate's grid of static bands: a fit 1.5 % low whose interval is ±0.06 % (the
    ``stiction`` study's seed 8, ``f_s = 0.05``) would otherwise plan break-aways the valve does
    not take. A wide interval still gives its upper end; intervals that overlap (the record
    cannot tell the valve from backlash) and no interval give 0."""
    from backlash_mpc.control.valve_state import BREAKAWAY_MARGIN
    from backlash_mpc.workflow.runner import _slip_margin

    assert 0.03 < BREAKAWAY_MARGIN < 0.1
    narrow = _slip_margin(0.0492, (0.0490, 0.0495), (0.0248, 0.0257))
    assert narrow == pytest.approx(BREAKAWAY_MARGIN * 0.0492)
    assert 0.0492 + narrow > 0.05  # (the valve's f_s: the planned slip clears it)
    assert _slip_margin(0.0492, (0.045, 0.06), (0.0, 0.001)) == pytest.approx(0.06 - 0.0492)
    assert _slip_margin(0.0492, (0.0490, 0.0495), (0.047, 0.0492)) == 0.0
    assert _slip_margin(0.0492, None, None) == 0.0


def _identified_estimates(scenario: Any, recorded: Any) -> Any:
    from backlash_mpc.workflow.runner import _identified

    return _identified(scenario, recorded, scenario.identify, "stiction").estimates[0]


def test_planned_slips_clear_a_static_band_the_estimate_puts_too_low() -> None:
    """``f̂_s = 0.0498`` for a valve whose ``f_s`` is 0.05 (f_d = 0), and a setpoint step that
    needs the valve 0.005 from where it rests: the out-and-back pair's second slip is planned
    as short as the model allows, ``f̂_s + μ``, which the real valve does not take, and the
    tracked position parts from the valve's. With ``slip_margin = 3e-4`` (the band's
    uncertainty) every planned slip clears 0.0501, the tracked position is the valve's at
    every sample and the IAE is a third of the other's. (Without the margin the first
    assertion fails: that loop is the second one.)"""
    from backlash_mpc import Plant, StepChange, TransferMatrix, build_strategy

    siso = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    sticky = Valve(stiction_static=0.05, stiction_dynamic=0.0, command_min=-1.0, command_max=1.0)
    loop = MPCSettings(prediction_horizon=10, control_horizon=1, move_weight=0.5, move_max=0.2)
    bands = {"stiction_static_estimate": 0.0498, "stiction_dynamic_estimate": 0.0}
    steps = [StepChange("y1", at_sample=5, value=0.06), StepChange("y1", at_sample=100, value=0.07)]
    parted, iae = [], []
    for margin in ([3e-4], None):
        run = build_strategy("hybrid", Plant(siso, sticky), loop, **bands, slip_margin=margin).run(
            200, setpoint_changes=steps
        )
        parted.append(int(np.sum(np.abs(run.u[:, 0] - run.v[:, 0]) > 1e-9)))
        iae.append(float(np.abs(run.y[:, 0] - run.r[:, 0]).sum()))
    assert parted[0] == 0
    assert parted[1] > 10 and iae[0] < iae[1] / 3
    h = HybridMPC(siso, loop, valve=sticky, **bands, slip_margin=[3e-4])
    assert h.valve_model.margin[0] == pytest.approx(3e-4)
    assert HybridMPC(siso, loop, valve=sticky, **bands).valve_model.margin[0] == pytest.approx(2e-5)
    with pytest.raises(ValidationError, match="slip_margin"):
        HybridMPC(siso, loop, valve=sticky, **bands, slip_margin=[-1e-3])
    with pytest.raises(ValidationError, match="slip_margin"):
        HybridMPC(siso, loop, valve=Valve(0.02, -1.0, 1.0), slip_margin=[1e-3])


def test_a_stick_slip_valve_plans_two_moves_and_counts_until_the_plant_settles() -> None:
    """Asked for one move, a stick-slip valve gets two (out and back) while the other inputs'
    second moves are held; the prediction horizon lasts until the outputs settle after a
    step of that valve; equal bands (backlash) keep the asked horizons."""
    from backlash_mpc.control.tuning import settling_samples

    model = _two_by_two()
    settings = MPCSettings(prediction_horizon=10, control_horizon=1, irv_weight=[0.3, 0.2])
    valve = Valve(stiction_static=[0.05, 0.0], stiction_dynamic=[0.0, 0.0], command_min=-1.0, command_max=1.0)
    h = HybridMPC(model, settings, valve=valve)
    settle = settling_samples(model, [0])
    assert settle is not None and settle > 10
    assert (h.M, h.P) == (2, settle)
    assert h.blocked_moves.tolist() == [[False, False], [False, True]]
    # the held input's IRV weight is the case's once, on the held position
    assert h.S_moves.tolist() == [[0.0, 0.0], [0.3, 0.2]]
    bands = {"stiction_static": [0.05, 0.0], "stiction_dynamic": [0.05, 0.0]}
    backlash = Valve(**bands, command_min=-1.0, command_max=1.0)
    same = HybridMPC(model, settings, valve=backlash)
    assert (same.M, same.P) == (1, 10) and not same.blocked_moves.any()
    # without the planning: the case's horizons, a move limit of one slip
    off = HybridMPC(model, settings.replace(move_max=0.01), valve=valve, stick_slip_planning=False)
    assert (off.M, off.P) == (1, 10) and off.move_max[0] == pytest.approx(0.05 + 2e-5)
    with pytest.raises(ValidationTypeError, match="stick_slip_planning"):
        HybridMPC(model, settings, valve=valve, stick_slip_planning="yes")


def test_a_stick_slip_valve_reaches_a_position_nearer_than_its_band() -> None:
    """A setpoint that needs the valve 0.02 from where it rests, under f_s = 0.05 and f_d = 0:
    one slip cannot land there (every slip is longer than 0.05), two can; the loop, asked for
    one move, ends at the setpoint with the valve at rest. (Planned with the case's single
    move and horizon, it stays off: the assertion fails on that.)"""
    from backlash_mpc import Plant, StepChange, TransferMatrix, build_strategy

    model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    valve = Valve(stiction_static=0.05, stiction_dynamic=0.0, command_min=-1.0, command_max=1.0)
    settings = MPCSettings(prediction_horizon=10, control_horizon=1, move_weight=0.5, move_max=0.05)
    run = build_strategy("hybrid", Plant(model, valve), settings).run(
        150, setpoint_changes=[StepChange("y1", at_sample=5, value=0.04)]
    )
    assert abs(run.y[-1, 0] - 0.04) < 1e-3
    assert abs(run.v[-1, 0] - 0.02) < 5e-4
    assert np.all(run.v[-40:, 0] == run.v[-1, 0])  # at rest


def test_the_settled_tail_weighs_the_offset_a_held_stick_slip_valve_leaves() -> None:
    """``settled_tail = true``: the last predicted sample's output error is counted five
    settling times more (the offset a held valve keeps), nothing else changes; a backlash
    valve, or the planning switched off, has no tail. A setpoint that needs the valve 0.003
    from where it rests, under f_s = 0.05 and f_d = 0: without the tail the pulse that would
    get it there (two slips of 0.05) costs more than the offset over the horizon, and the
    loop keeps the offset for ever; with it the valve goes there and the output ends within
    5 % of its setpoint. (The last assertion fails without the tail.)"""
    from backlash_mpc import Plant, StepChange, TransferMatrix, build_strategy
    from backlash_mpc.control.tuning import SETTLED_TAIL, settling_samples

    model = _two_by_two()
    settings = MPCSettings(prediction_horizon=10, control_horizon=1, output_weight=[1.0, 2.0])
    valve = Valve(stiction_static=[0.05, 0.0], stiction_dynamic=[0.0, 0.0], command_min=-1.0, command_max=1.0)
    tail = SETTLED_TAIL * settling_samples(model, [0])
    h = HybridMPC(model, settings, valve=valve, settled_tail=True)
    assert np.all(h.Q_samples == [1.0, 2.0]) and h.valve_model.settled_tail == tail
    # the tail's term of a plan that holds everything: the last predicted error, Q·tail
    h.reset()
    y, r = np.array([0.01, -0.02]), np.array([0.0, 0.0])
    zero = np.zeros((h.M, 2))
    ys, _ = h.predict(zero, y)
    plain_cost = float(np.sum(h.Q_samples * (ys - r) ** 2))
    assert h.cost(zero, y, r) == pytest.approx(plain_cost + tail * (0.01**2 + 2.0 * 0.02**2), rel=1e-12)
    for plain in (
        HybridMPC(model, settings, valve=valve),
        HybridMPC(model, settings, valve=valve, settled_tail=True, stick_slip_planning=False),
        HybridMPC(
            model,
            settings,
            valve=Valve(
                stiction_static=[0.05, 0.0], stiction_dynamic=[0.05, 0.0], command_min=-1.0, command_max=1.0
            ),
            settled_tail=True,
        ),
    ):
        assert np.all(plain.Q_samples == [1.0, 2.0]) and plain.valve_model.settled_tail == 0
    with pytest.raises(ValidationTypeError, match="settled_tail"):
        HybridMPC(model, settings, valve=valve, settled_tail=1)
    siso = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    sticky = Valve(stiction_static=0.05, stiction_dynamic=0.0, command_min=-1.0, command_max=1.0)
    loop = MPCSettings(prediction_horizon=10, control_horizon=1, move_weight=0.5, move_max=0.05)
    ends = {}
    for on in (False, True):
        run = build_strategy("hybrid", Plant(siso, sticky), loop, settled_tail=on).run(
            150, setpoint_changes=[StepChange("y1", at_sample=5, value=0.006)]
        )
        ends[on] = (run.y[-1, 0], run.v[-1, 0])
    assert ends[False] == (0.0, 0.0)  # never moved: the offset stays
    assert abs(ends[True][0] - 0.006) < 0.05 * 0.006 and ends[True][1] > 0.0


def test_the_enumeration_agrees_with_the_settled_tail() -> None:
    """The proofs' enumeration (its quadratic read off ``MPC.cost``, which carries the tail)
    on random instances of a controller with the settled tail."""
    n = 0
    for rec in _instances(20261221, 24, settled_tail=True):
        res, ref = rec["res"], rec["ref"]
        assert ref.pattern is not None and res.success, (res.status, res.message)
        if res.status == "optimal":
            assert rec["diff"] <= REL or rec["ref_relaxed"].objective - REL <= res.objective, rec["diff"]
            assert rec["rule_error"] < 1e-6 and rec["limit_error"] < 1e-6
            n += 1
    assert n >= 20


def test_the_enumeration_agrees_with_a_slip_margin() -> None:
    """The proofs' enumeration (its slip rows from the controller's margin) on random
    instances whose planned slips must clear ``f̂_s`` by ``slip_margin = 0.002``; the planned
    positions are the rule's with that wider band."""
    n = 0
    for rec in _instances(20261222, 24, slip_margin=0.002):
        res, ref = rec["res"], rec["ref"]
        assert ref.pattern is not None and res.success, (res.status, res.message)
        if res.status == "optimal":
            tol = REL * max(abs(ref.objective), 1e-2)
            assert res.objective <= ref.objective + tol, (res.objective, ref.objective)
            assert rec["diff"] <= REL or rec["ref_relaxed"].objective - tol <= res.objective, rec["diff"]
            assert rec["limit_error"] < 1e-6
            n += 1
    assert n >= 20
