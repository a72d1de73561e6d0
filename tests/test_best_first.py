"""Proofs of our own branch and bound (``SolverOptions(branch_and_bound="best-first")``,
:func:`backlash_mpc.fast.kernel.search`) against DAQP's own and against the enumerations.

* Random MIQP instances (the generator of ``test_miqp``): the best-first step's objective
  equals the enumeration of the move patterns (``miqp_reference``) within 1e-6 (a pattern
  whose feasibility flips within DAQP's tolerance bracketed as there), and equals DAQP's own
  branch and bound on the same state; the compiled step and the numpy path agree.
* Random hybrid instances (the generator of ``test_hybrid``): the same against the
  enumeration of the valve modes (``hybrid_reference``).
* Closed loops of the bench's cells (24 binaries, ``shell-e1`` and ``wood-berry-cycle``):
  step by step the same objectives and commands as DAQP's own search, in fewer nodes in
  total.
* The option is checked, and where it cannot run the adapter says so and keeps DAQP's.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from backlash_mpc import MIQPMPC, HybridMPC, build_strategy
from backlash_mpc.bench.instances import Recorder, backlash_inputs, cell_scenario, simulate_recorded
from backlash_mpc.control.solvers import QPProblem, SolverOptions, make_solver
from backlash_mpc.errors import ValidationError
from backlash_mpc.plant.plant import Plant
from backlash_mpc.workflow.scenario import load_scenario
from hybrid_reference import enumerate_hybrid, hybrid_data
from miqp_reference import enumerate_miqp, problem_data

REL = 1e-6
RELAX = 1e-6  # DAQP's primal tolerance: the width of the degenerate bracket
ABS_FLOOR = 1e-2  # (as in test_miqp and test_hybrid)
N_MIQP = 200
N_HYBRID = 200
BEST_FIRST = SolverOptions(branch_and_bound="best-first")


def rel_diff(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), ABS_FLOOR)


def within_bracket(obj: float, exact: float, loose: float) -> bool:
    low = loose - REL * max(abs(loose), ABS_FLOOR)
    high = exact + REL * max(abs(exact), ABS_FLOOR)
    return low <= obj <= high


def test_miqp_best_first_equals_the_enumeration_and_daqps_search() -> None:
    from test_miqp import random_case, signal

    rng = np.random.default_rng(20261220)
    bracketed, fewer, nodes = 0, 0, [0, 0]
    for inst in range(N_MIQP):
        case = random_case(rng)
        enc = ("compact", "tight")[inst % 2]
        ctrs = {
            "daqp": MIQPMPC(case.model, case.settings, backlash_estimate=case.d, encoding=enc),
            "ours": MIQPMPC(
                case.model, case.settings, backlash_estimate=case.d, encoding=enc, solver_options=BEST_FIRST
            ),
            "ours_numpy": MIQPMPC(
                case.model, case.settings, backlash_estimate=case.d, encoding=enc, solver_options=BEST_FIRST
            ),
        }
        ctrs["ours_numpy"].compiled = False
        assert ctrs["ours"].solver.branch_and_bound == "best-first"  # type: ignore[attr-defined]
        for c in ctrs.values():
            c.reset(case.u0)
        p = case.model.n_outputs
        for _ in range(case.n_warm):
            y, r = signal(rng, p)
            for c in ctrs.values():
                c.step(y, r)
        y, r = signal(rng, p)
        data = problem_data(ctrs["ours"], y, r)
        ref = enumerate_miqp(data)
        res = {k: c.step(y, r) for k, c in ctrs.items()}
        assert ctrs["ours"].runs_compiled and not ctrs["ours_numpy"].runs_compiled
        ours = res["ours"]
        assert ours.status == "optimal", (inst, ours.status, ours.message)
        assert ref.feasible, inst
        if rel_diff(ours.objective, ref.objective) > REL:
            loose = enumerate_miqp(data, relax=RELAX).objective
            assert within_bracket(ours.objective, ref.objective, loose), (
                inst,
                ours.objective,
                ref.objective,
                loose,
            )
            bracketed += 1
        # the numpy path runs the same search on the same data: the same answer
        assert abs(res["ours_numpy"].objective - ours.objective) <= 1e-9 * max(1.0, abs(ours.objective)), inst
        np.testing.assert_allclose(res["ours_numpy"].command, ours.command, rtol=0, atol=1e-9)
        if res["daqp"].status == "optimal":
            d = rel_diff(ours.objective, res["daqp"].objective)
            assert d <= REL or bracketed, (inst, ours.objective, res["daqp"].objective)
        nodes[0] += ours.nodes
        nodes[1] += res["daqp"].nodes
        fewer += ours.nodes <= res["daqp"].nodes
    assert bracketed <= N_MIQP // 50, bracketed
    print(f"\nbest first vs DAQP's own: nodes {nodes[0]} vs {nodes[1]}, fewer or equal on {fewer}/{N_MIQP}")


def test_hybrid_best_first_equals_the_enumeration() -> None:
    from test_hybrid import random_case, signal

    rng = np.random.default_rng(20261221)
    bracketed = 0
    for inst in range(N_HYBRID):
        case = random_case(rng)
        kw = {"backlash_estimate": case.d, "detect_convex": False, **case.options}
        h = HybridMPC(case.model, case.settings, solver_options=BEST_FIRST, **kw)
        ref_h = HybridMPC(case.model, case.settings, **kw)
        for c in (h, ref_h):
            c.reset(case.u0)
        p = case.model.n_outputs
        for _ in range(case.n_warm):
            y, r = signal(rng, p)
            h.step(y, r)
            ref_h.step(y, r)
        y, r = signal(rng, p)
        data = hybrid_data(h, y, r)
        ref = enumerate_hybrid(data)
        res = h.step(y, r)
        theirs = ref_h.step(y, r)
        assert h.runs_compiled
        assert res.success, (inst, res.status, res.message)
        assert ref.pattern is not None, inst
        if rel_diff(res.objective, ref.objective) > REL:
            loose = enumerate_hybrid(data, relax=RELAX).objective
            assert within_bracket(res.objective, ref.objective, loose), (
                inst,
                res.objective,
                ref.objective,
                loose,
            )
            bracketed += 1
        if theirs.status == "optimal" and rel_diff(res.objective, ref.objective) <= REL:
            assert (
                rel_diff(theirs.objective, res.objective) <= REL
                or rel_diff(theirs.objective, ref.objective) > REL
            )
    assert bracketed <= N_HYBRID // 50, bracketed


def _closed_loop(case: str, kind: str, M: int, v: int, options: SolverOptions, steps: int) -> Recorder:
    base = load_scenario(case)
    valves = backlash_inputs(base, v)
    assert valves is not None
    sc = cell_scenario(base, M, valves)
    sc = dataclasses.replace(sc, settings=sc.settings.replace(solver_options=options))
    model, valve = sc.model(), sc.valve()
    extra: dict[str, Any] = {"encoding": sc.encoding} if kind == "miqp" else {"move_penalty": "command"}
    strategy = build_strategy(kind, Plant(model, valve), sc.settings, **extra)
    rec = Recorder(strategy.controller)
    simulate_recorded(sc, model, valve, rec, steps)
    return rec


@pytest.mark.parametrize(
    ("case", "kind", "M", "v"),
    [("shell-e1", "miqp", 4, 3), ("shell-e1", "hybrid", 4, 3), ("wood-berry-cycle", "hybrid", 4, 2)],
)
def test_closed_loop_is_daqps_step_for_step(case: str, kind: str, M: int, v: int) -> None:
    steps = 25
    ours = _closed_loop(case, kind, M, v, BEST_FIRST, steps)
    theirs = _closed_loop(case, kind, M, v, SolverOptions(), steps)
    assert ours.mpc.solver.branch_and_bound == "best-first"
    assert ours.statuses == theirs.statuses == ["optimal"] * steps
    a, b = np.array(ours.objectives), np.array(theirs.objectives)
    diff = np.abs(a - b) / np.maximum(np.maximum(np.abs(a), np.abs(b)), 1e-6)
    assert diff.max() <= REL, (int(np.argmax(diff)), a[np.argmax(diff)], b[np.argmax(diff)])
    np.testing.assert_allclose(ours.mpc.last_command, theirs.mpc.last_command, rtol=0, atol=1e-6)
    assert sum(ours.nodes) < sum(theirs.nodes), (sum(ours.nodes), sum(theirs.nodes))


def test_the_option_is_checked_and_a_plain_qp_keeps_daqp() -> None:
    with pytest.raises(ValidationError, match="branch_and_bound"):
        SolverOptions(branch_and_bound="breadth-first")
    solver = make_solver("daqp", BEST_FIRST)
    problem = QPProblem(
        np.array([[2.0]]),
        np.array([-2.0]),
        np.zeros((0, 1)),
        np.array([-1.0]),
        np.array([0.5]),
        np.array([0], dtype=np.int8),
    )
    solver.setup(problem)
    assert solver.branch_and_bound == "daqp" and solver.search_space is None  # type: ignore[attr-defined]
    assert solver.solve().x.tolist() == [0.5]


def test_scenario_key_reaches_the_solver() -> None:
    from backlash_mpc.workflow.runner import scenario_strategy
    from backlash_mpc.workflow.scenario import ScenarioError, scenario_from_dict

    sc = load_scenario("wood-berry-cycle")
    data = dict(sc.data)
    data["controller"] = {**data["controller"], "branch_and_bound": "best-first"}
    data["strategies"] = {**data.get("strategies", {}), "run": ["miqp", "hybrid"]}
    sc2 = scenario_from_dict(data)
    for name in ("miqp", "hybrid"):
        ctrl = scenario_strategy(sc2, name).controller
        assert ctrl.solver.branch_and_bound == "best-first", name  # type: ignore[attr-defined]
    data["controller"] = {**data["controller"], "branch_and_bound": "sideways"}
    with pytest.raises(ScenarioError, match=r"controller\.branch_and_bound"):
        scenario_from_dict(data)


def test_the_kernels_file_names_the_digest_of_the_parts_it_compiles_in() -> None:
    """Numba's disk cache keys a kernel on its own file: a change to the parts it compiles in
    (``fast/capi.py``, ``fast/bnb.py``, and the layout constants of ``fast/abi.py``) must change
    ``fast/kernel.py`` too (its digest line), or a stale kernel would run."""
    import hashlib
    from pathlib import Path

    from backlash_mpc.fast import kernel

    here = Path(kernel.__file__).parent
    parts = (here / "capi.py", here / "bnb.py", here / "abi.py")
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in parts)).hexdigest()
    assert kernel.PARTS_DIGEST == digest, "update PARTS_DIGEST in fast/kernel.py to " + digest


@pytest.mark.parametrize("scale", [1.0, 0.1])
def test_infeasible_steps_then_feasible_ones_keep_daqps_working_set_in_bounds(scale: float) -> None:
    """An infeasible relaxation leaves ``n + 1`` constraints in DAQP's working set (its arrays
    hold no more). A search that started its next solve from there, or added a fixed binary to
    it, wrote past DAQP's arrays: the controller's teardown then aborted in ``free()`` (found
    with the relaxation's scaled regularisation; the search now starts such a node cold).
    Steps infeasible then feasible again, our search against DAQP's own, numpy and compiled
    paths, then the controllers freed."""
    from backlash_mpc.fast.search import SearchSpace
    from test_compiled import infeasible_case

    model, s, ys, rs = infeasible_case()
    defaults = SearchSpace.__init__.__kwdefaults__
    before = dict(defaults)
    defaults["scale"] = scale  # (the relaxations' regularisation of ours, both paths)
    runs = {}
    try:
        _infeasible_then_feasible(model, s, ys, rs, runs)
    finally:
        defaults.update(before)
    statuses, u = runs["daqp"]
    assert "infeasible" in statuses and statuses[-1] == "optimal"
    for name in ("ours", "ours compiled"):
        assert runs[name][0] == statuses, name
        np.testing.assert_allclose(runs[name][1], u, atol=1e-6, err_msg=name)


def _infeasible_then_feasible(model: Any, s: Any, ys: list[Any], rs: list[Any], runs: dict[str, Any]) -> None:
    import gc

    for name, options, compiled in (
        ("daqp", SolverOptions(branch_and_bound="daqp"), False),
        ("ours", BEST_FIRST, False),
        ("ours compiled", BEST_FIRST, True),
    ):
        mpc = MIQPMPC(model, s, backlash_estimate=[0.05, 0.0], solver_options=options)
        mpc.compiled = compiled
        out = [mpc.step(y, r) for y, r in zip(ys, rs, strict=True)]
        assert mpc.solver.branch_and_bound == options.branch_and_bound  # type: ignore[attr-defined]
        runs[name] = ([o.status for o in out], np.array([o.command for o in out]))
        del mpc, out
        gc.collect()


def test_the_first_step_of_test_hybrids_instance_320_is_daqps_optimum() -> None:
    """A wrong optimum found by running ``test_hybrid``'s instances through best first: the
    first step of its instance 320 (seed 20261215: one valve, ``move_penalty = "command"``,
    a command rate limit) came out 3.3e-4 above the optimum (the hold against a move of
    equal cost to another), compiled and numpy paths alike, with every setting of the search;
    DAQP's own search and the enumeration agree on the optimum. The cause: a node's solve moved
    a binary fixed at its lower bound in DAQP's working set to its upper one; the search now
    checks every node's fixed binaries and solves a node again with their bounds narrowed
    where one moved (``docs/bench/bnb.md``, "The default"). Before that fix this test failed
    (10.700560 against 10.697025)."""
    from test_hybrid import random_case, signal

    rng = np.random.default_rng(20261215)
    for _ in range(321):
        case = random_case(rng)
        sig = [signal(rng, case.model.n_outputs) for _i in range(case.n_warm + 1)]
    assert case.n_warm == 0
    objective = {}
    for name in ("best-first", "daqp"):
        h = HybridMPC(
            case.model,
            case.settings,
            backlash_estimate=case.d,
            detect_convex=False,
            solver_options=SolverOptions(branch_and_bound=name),
            **case.options,
        )
        h.reset(case.u0)
        objective[name] = h.step(*sig[-1]).objective
    assert rel_diff(objective["best-first"], objective["daqp"]) <= REL, objective


def test_the_noise_hold_fixes_its_moves_through_our_search_too() -> None:
    """The noise hold fixes a held valve's first move through its bounds (``lower = upper`` on a
    continuous variable). Our relaxation keeps such a bound a plain one, and DAQP's update of
    the bounds does not put it into a working set the search restores: the held moves were
    ignored (held hybrid 167 reversals, the hybrid without the hold 176; DAQP's own search 4).
    The search now pins every variable the step fixed into the root's working set."""
    import dataclasses

    from backlash_mpc import MPCSettings
    from test_noise_hold import D_TRUE, closed_loop

    real = MPCSettings.__init__

    def ours(self: Any, *args: Any, **kwargs: Any) -> None:  # every MPCSettings with our search
        real(self, *args, **kwargs)
        object.__setattr__(
            self, "solver_options", dataclasses.replace(self.solver_options, branch_and_bound="best-first")
        )

    d_hat = [D_TRUE, 0.0]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MPCSettings, "__init__", ours)
        held = closed_loop("hybrid", 0.002, backlash_estimate=d_hat, valve_state="estimated")
        free = closed_loop("hybrid", 0.002, backlash_estimate=d_hat, valve_state="estimated", noise_hold=0.0)
    assert held[1] < free[1] / 3, (held, free)
