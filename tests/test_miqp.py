"""Correctness proofs of the MIQP MPC (``docs/design.md``, "The paper's MIQP"; the paper's §4).

* On 500 random instances the MIQP step's objective equals the best of an exhaustive
  enumeration of the ``3^(backlash inputs × M)`` move patterns (``miqp_reference``, which
  shares nothing with DAQP or ``backlash_mpc.control.miqp``), for both encodings, and the applied
  plan meets every constraint: the dead band, input and move limits, and the compensated
  command limits.
* Both encodings give the same optimum; with ``d̂ = 0`` the MIQP MPC is the standard MPC.
* An independent MIQP solver (SCIP through ``pyscipopt``, formulated here from the problem
  definition) agrees on a subset.
* Closed loops on Wood–Berry and a Shell 3×3 subset keep every backlash move out of the dead
  band, every command within its limits, and hold the command exactly on a zero move.
* An impossible terminal equality reports ``"infeasible"`` and holds; a tiny solver time
  limit gives ``"optimal"``, ``"feasible"`` (applied) or ``"time_limit"`` (held), never a crash.

Tolerances. DAQP accepts points that violate an inactive constraint by up to its
``primal_tol`` (1e-6), so the limits of a returned plan are checked to 1e-6, and so is the
dead band on the planned later moves (a planned hold can come back as ±3e-7); the applied
move is held exactly (0.0) or out of the dead band to 1e-7. Where a move pattern's
feasibility flips within that tolerance (e.g. a second move of exactly ``d̂`` that lands the
command on its limit), the optimal value jumps; there the MIQP's objective must lie between
the optimum of the problem with every limit loosened by 1e-6 and the exact optimum — a
bracket, counted and reported separately. Costs below 1e-2 are compared to an absolute 1e-8.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from scipy.optimize import linprog

import miqp_reference
from backlash_mpc import (
    MIQPMPC,
    MPC,
    MPCSettings,
    SolverOptions,
    StepChange,
    TransferMatrix,
    Valve,
    build_strategy,
)
from backlash_mpc.errors import ValidationError
from backlash_mpc.plant.plant import Plant
from miqp_reference import (
    ProblemData,
    enumerate_miqp,
    input_feasible,
    input_feasible_point,
    plan_violations,
    problem_data,
)
from plants import wood_berry

ENCODINGS = ("compact", "tight", "paper")
N_INSTANCES = 500
REL = 1e-6  # objective agreement with the enumeration
RELAX = 1e-6  # DAQP's primal tolerance: the width of the degenerate bracket
LIMIT_TOL = 1e-6
DEADBAND_TOL = 1e-7


ABS_FLOOR = 1e-2  # costs below this are compared absolutely: REL·ABS_FLOOR = 1e-8


def rel_diff(a: float, b: float) -> float:
    """Relative difference; costs near zero (a loop already at its setpoint) are compared to
    an absolute 1e-8, far below any cost that matters and above the round-off of the
    recovered quadratic and of the solvers' tolerances there."""
    return abs(a - b) / max(abs(b), ABS_FLOOR)


# --------------------------------------------------------------------------------------
# Random instances
# --------------------------------------------------------------------------------------


@dataclass
class Case:
    model: Any
    settings: MPCSettings
    d: np.ndarray
    u0: np.ndarray
    n_warm: int


def random_case(rng: np.random.Generator, max_bin: int = 6, m_max: int = 3) -> Case:
    """A random stable FOPDT plant (1–3 inputs × 1–3 outputs, fractional dead times) with a
    random MIQP tuning; at most ``max_bin`` backlash moves (3^6 = 729 patterns)."""
    m = int(rng.integers(1, m_max + 1))
    p = int(rng.integers(1, 4))
    gain = rng.uniform(0.5, 3.0, (p, m)) * rng.choice([-1.0, 1.0], (p, m))
    model = TransferMatrix(gain, rng.uniform(1.0, 15.0, (p, m)), rng.uniform(0.0, 4.0, (p, m))).discretize(
        1.0
    )
    P = int(rng.integers(3, 13))
    M = int(rng.integers(1, min(3, max_bin) + 1))
    nb = int(rng.integers(1, min(m, max_bin // M, 3) + 1))
    bl = rng.choice(m, nb, replace=False)
    cmin = -rng.uniform(0.3, 1.5, m)
    cmax = rng.uniform(0.3, 1.5, m)
    d = np.zeros(m)
    d[bl] = rng.uniform(0.02, 0.3, nb) * (cmax[bl] - cmin[bl]) / 2  # d̂ < half the command range
    kw: dict[str, Any] = {
        "prediction_horizon": P,
        "control_horizon": M,
        "output_weight": rng.uniform(0.1, 10.0, p) * (rng.random(p) < 0.9),
        "move_weight": rng.uniform(0.01, 1.0, m),
        "command_min": cmin,
        "command_max": cmax,
    }
    if rng.random() < 0.25:  # input limits that differ from the command limits on backlash inputs
        widen = np.where(d > 0, rng.uniform(-0.5, 1.0, m) * d, 0.0)
        kw["input_min"] = cmin - widen
        kw["input_max"] = cmax + widen
    if rng.random() < 0.3:
        kw["irv_weight"] = rng.uniform(0.0, 1.0, m)
        kw["irv"] = rng.uniform(cmin, cmax)
    if rng.random() < 0.5:
        kw["move_max"] = np.maximum(rng.uniform(0.2, 1.5, m), 1.3 * d)
    if rng.random() < 0.3:
        omax = np.where(rng.random(p) < 0.5, rng.uniform(0.1, 2.0, p), np.inf)
        omin = np.where(rng.random(p) < 0.7, -rng.uniform(0.1, 2.0, p), -np.inf)
        kw.update(output_min=omin, output_max=omax)
        kw.update(soft_linear_penalty=rng.uniform(0.0, 100.0), soft_quadratic_penalty=rng.uniform(1.0, 1e3))
    if rng.random() < 0.2:
        kw["terminal_weight"] = rng.uniform(0.0, 1.0)
    lo = np.maximum(cmin, kw.get("input_min", cmin))
    hi = np.minimum(cmax, kw.get("input_max", cmax))
    u0 = rng.uniform(lo, hi)
    near = rng.random(m) < 0.3  # start some valves at a command limit
    u0 = np.where(near, np.where(rng.random(m) < 0.5, lo, hi), u0)
    return Case(model, MPCSettings(**kw), d, u0, int(rng.integers(0, 5)))


def signal(rng: np.random.Generator, p: int) -> tuple[np.ndarray, np.ndarray]:
    """A random measurement and setpoint."""
    return rng.normal(0.0, 1.0, p), rng.normal(0.0, 1.5, p)


def same_state(a: MIQPMPC, b: MIQPMPC) -> bool:
    """Two controllers stepped alike are in the same state (to solver round-off), so one
    enumeration serves both."""
    return (
        np.allclose(a.last_intended, b.last_intended, rtol=0, atol=1e-9)
        and np.allclose(a.last_command, b.last_command, rtol=0, atol=1e-9)
        and np.array_equal(a.direction, b.direction)
    )


# --------------------------------------------------------------------------------------
# The 500-instance run against the enumeration (shared by the tests below)
# --------------------------------------------------------------------------------------


@dataclass
class Record:
    instance: int
    encoding: str
    status: str
    objective: float
    reference: float
    loose: float | None  # optimum with every limit loosened by RELAX (only when needed)
    violations: list[str]
    command_errors: list[str]
    startup: bool
    n_patterns: int
    command_binds: bool
    soft: bool
    M: int
    nb: int
    same_state: bool
    plan_cost: float | None  # J of the returned moves by simulation (no soft limits only)


def _command_errors(
    data: ProblemData,
    res: Any,
    u_before: np.ndarray,
    c_before: np.ndarray,
    direction_before: np.ndarray,
    direction_after: np.ndarray,
) -> list[str]:
    """The step's command against docs/design.md: c = u ± d̂ after a move, the last command held
    exactly on a zero move, the direction updated, always within the command limits."""
    errs: list[str] = []
    c = res.command
    if not np.all(np.isfinite(c)):
        errs.append(f"non-finite command {c}")
        return errs
    if np.any(c < data.command_min - 1e-12) or np.any(c > data.command_max + 1e-12):
        errs.append(f"command {c} outside [{data.command_min}, {data.command_max}]")
    if not res.success:
        if not np.array_equal(c, c_before) or not np.array_equal(res.intended, u_before):
            errs.append("a held step did not hold the last command exactly")
        return errs
    bl = data.backlash_inputs
    for b, j in enumerate(bl):
        du = res.moves[0, j]
        if du == 0.0:
            if c[j] != c_before[j] or res.intended[j] != u_before[j]:
                errs.append(f"zero move on input {j} did not hold the command exactly")
            if direction_after[b] != direction_before[b]:
                errs.append(f"zero move on input {j} changed the direction")
            continue
        s = 1.0 if du > 0 else -1.0
        expected = np.clip(res.intended[j] + s * data.d[j], data.command_min[j], data.command_max[j])
        if abs(c[j] - expected) > 1e-9:
            errs.append(f"input {j}: command {c[j]!r} != u ± d̂ = {expected!r}")
        if abs(res.intended[j] + s * data.d[j] - expected) > LIMIT_TOL:
            errs.append(f"input {j}: compensated command u ± d̂ clipped by more than {LIMIT_TOL}")
        if direction_after[b] != (1.0 if s > 0 else 0.0):
            errs.append(f"input {j}: direction {direction_after[b]} after a move of sign {s}")
    for j in np.flatnonzero(data.d == 0):
        if abs(c[j] - res.intended[j]) > 1e-12:
            errs.append(f"input {j} without backlash: command != intended position")
    return errs


def run_instances(seed: int = 20260514, n: int = N_INSTANCES) -> dict[str, Any]:
    """Random instances, both encodings stepped from the same warmed-up state, each step
    checked against the enumeration."""
    rng = np.random.default_rng(seed)
    records: list[Record] = []
    invariant_errors: list[str] = []
    t0 = time.perf_counter()
    t_ref = 0.0
    for inst in range(n):
        case = random_case(rng)
        ctrs, y, r = warmed_controllers(case, rng)
        first = ENCODINGS[0]
        shared = all(same_state(ctrs[first], ctrs[e]) for e in ENCODINGS[1:])
        refs: dict[str, tuple[ProblemData, Any]] = {}
        for e in ENCODINGS:
            if e != first and shared:
                refs[e] = refs[first]
                continue
            t1 = time.perf_counter()
            data = problem_data(ctrs[e], y, r)
            refs[e] = (data, enumerate_miqp(data))
            t_ref += time.perf_counter() - t1
        for e, c in ctrs.items():
            data, ref = refs[e]
            # the controller's state is consistent: last command = u + d̂ s (u at start-up)
            bl = data.backlash_inputs
            gap = np.abs(data.c_prev[bl] - (data.u_prev[bl] + data.d[bl] * data.s0[bl]))
            if np.any(gap > LIMIT_TOL):
                invariant_errors.append(f"{inst} {e}: last command != u + d̂ s by {gap.max():.3g}")
            before = c.direction
            u_before, c_before = c.last_intended, c.last_command
            res = c.step(y, r)
            after = c.direction
            loose = None
            violations: list[str] = []
            if res.success:
                violations = plan_violations(data, res.moves, tol=LIMIT_TOL, deadband_tol=DEADBAND_TOL)
                if not ref.feasible or rel_diff(res.objective, ref.objective) > REL:
                    loose = enumerate_miqp(data, relax=RELAX).objective
            plan_cost = data.cost(res.moves.ravel(), np.zeros(0)) if (res.success and data.ns == 0) else None
            records.append(
                Record(
                    inst,
                    e,
                    res.status,
                    res.objective,
                    ref.objective,
                    loose,
                    violations,
                    _command_errors(data, res, u_before, c_before, before, after),
                    bool(np.all(data.s0[bl] == 0)) and case.n_warm == 0,
                    ref.n_patterns,
                    ref.command_binds,
                    data.ns > 0,
                    data.M,
                    len(bl),
                    shared,
                    plan_cost,
                )
            )
    return {
        "records": records,
        "invariant_errors": invariant_errors,
        "seconds": time.perf_counter() - t0,
        "reference_seconds": t_ref,
    }


@pytest.fixture(scope="module")
def run() -> dict[str, Any]:
    out = run_instances()
    recs: list[Record] = out["records"]
    exact = [rel_diff(r.objective, r.reference) for r in recs if r.status == "optimal" and r.loose is None]
    print(
        f"\nMIQP vs enumeration: {len(recs) // len(ENCODINGS)} instances x {len(ENCODINGS)} encodings "
        f"in {out['seconds']:.1f} s "
        f"(enumeration {out['reference_seconds']:.1f} s); "
        f"statuses {dict(Counter((r.encoding, r.status) for r in recs))}; "
        f"max rel diff (exact) {max(exact):.2e}; bracketed (degenerate) "
        f"{sum(r.loose is not None for r in recs)}"
    )
    tight = [r for r in recs if r.encoding == "tight"]
    print(
        f"coverage: start-up {sum(r.startup for r in tight)}, compensated command on its limit "
        f"{sum(r.command_binds for r in tight)}, soft limits {sum(r.soft for r in tight)}, "
        f"M {dict(Counter(r.M for r in tight))}, backlash inputs {dict(Counter(r.nb for r in tight))}, "
        f"patterns enumerated {sum(r.n_patterns for r in tight)}"
    )
    return out


def warmed_controllers(
    case: Any, rng: np.random.Generator
) -> tuple[dict[str, MIQPMPC], np.ndarray, np.ndarray]:
    """Both encodings on the case, driven through the same random warm-up steps, and the
    measurement and setpoint of the step to check."""
    p = case.model.n_outputs
    ctrs = {e: MIQPMPC(case.model, case.settings, backlash_estimate=case.d, encoding=e) for e in ENCODINGS}
    for c in ctrs.values():
        c.reset(case.u0)
    for _ in range(case.n_warm):
        y, r = signal(rng, p)
        for c in ctrs.values():
            c.step(y, r)
    y, r = signal(rng, p)
    return ctrs, y, r


def test_objective_equals_enumeration(run: dict[str, Any]) -> None:
    bad = []
    bracketed = 0
    for r in run["records"]:
        if r.status != "optimal":
            continue
        if r.loose is None:
            continue  # agrees with the enumeration to REL
        # degenerate: the pattern set flips within DAQP's tolerance; bracket it
        bracketed += 1
        low = r.loose - REL * max(abs(r.loose), ABS_FLOOR)
        high = r.reference + REL * max(abs(r.reference), ABS_FLOOR)
        if not (low <= r.objective <= high):
            bad.append((r.instance, r.encoding, r.objective, r.reference, r.loose))
    assert not bad, f"MIQP objective outside [loosened optimum, exact optimum]: {bad[:5]}"
    assert bracketed <= 0.02 * len(run["records"]), f"{bracketed} degenerate instances: too many to be flukes"


@pytest.mark.parametrize("encoding", ["compact", "tight"])
def test_two_binary_encodings_are_always_proven_optimal(run: dict[str, Any], encoding: str) -> None:
    # every instance is feasible (holding is), so these encodings must solve each one
    assert all(r.reference < np.inf for r in run["records"])
    statuses = Counter(r.status for r in run["records"] if r.encoding == encoding)
    assert statuses == Counter({"optimal": N_INSTANCES}), statuses


def test_paper_encoding_statuses(run: dict[str, Any]) -> None:
    """The paper's big-M encoding is solved to proven optimality on (nearly) every instance.

    DAQP's active-set iterations occasionally cycle on it (never on the tight encoding):
    then the step applies the best integer-feasible point found ("feasible", DAQP exit flag 5)
    or, with none, holds ("failed"). Both are safe; the first must still be feasible and no
    better than the optimum, the second must hold the command (checked below)."""
    recs = [r for r in run["records"] if r.encoding == "paper"]
    statuses = Counter(r.status for r in recs)
    assert set(statuses) <= {"optimal", "feasible", "failed"}, statuses
    assert statuses["optimal"] >= 0.99 * len(recs), statuses
    for r in recs:
        if r.status == "feasible":
            floor = r.loose if r.loose is not None else r.reference
            assert r.objective >= floor - REL * max(abs(floor), ABS_FLOOR), (
                r.instance,
                r.objective,
                r.reference,
            )


def test_returned_plans_satisfy_every_constraint(run: dict[str, Any]) -> None:
    bad = [(r.instance, r.encoding, r.violations[:3]) for r in run["records"] if r.violations]
    assert not bad, bad[:5]


def test_commands_follow_the_compensation_and_hold_exactly(run: dict[str, Any]) -> None:
    bad = [(r.instance, r.encoding, r.command_errors[:3]) for r in run["records"] if r.command_errors]
    assert not bad, bad[:5]
    assert not run["invariant_errors"], run["invariant_errors"][:5]


def test_reported_objective_is_the_cost_of_the_plan(run: dict[str, Any]) -> None:
    checked = [r for r in run["records"] if r.plan_cost is not None]
    assert len(checked) > 300
    bad = [
        (r.instance, r.encoding, r.objective, r.plan_cost)
        for r in checked
        if rel_diff(r.objective, r.plan_cost) > REL
    ]
    assert not bad, bad[:5]


def test_the_encodings_give_the_same_optimum(run: dict[str, Any]) -> None:
    by_inst: dict[int, dict[str, Record]] = {}
    for r in run["records"]:
        by_inst.setdefault(r.instance, {})[r.encoding] = r
    compared, worst, bad = 0, 0.0, []
    for inst, recs in by_inst.items():
        t = recs["tight"]
        if not (t.same_state and all(recs[e].status == "optimal" for e in ENCODINGS)):
            continue
        compared += 1
        for e in ENCODINGS:
            diff = rel_diff(recs[e].objective, t.objective)
            worst = max(worst, diff)
            if diff > REL:
                bad.append((inst, e, t.objective, recs[e].objective))
    print(f"\nencodings compared on {compared} instances, max rel diff {worst:.2e}")
    assert compared >= 0.97 * N_INSTANCES
    assert not bad, bad[:5]


def test_the_instances_cover_the_interesting_cases(run: dict[str, Any]) -> None:
    recs = [r for r in run["records"] if r.encoding == "tight"]
    assert sum(r.startup for r in recs) >= 50  # direction 0.5, valve centred
    assert sum(r.command_binds for r in recs) >= 50  # the compensated command on its limit
    assert sum(r.soft for r in recs) >= 50
    assert {r.M for r in recs} == {1, 2, 3} and {r.nb for r in recs} == {1, 2, 3}
    assert max(r.n_patterns for r in recs) == 729
    assert sum(r.n_patterns for r in recs) >= 20 * N_INSTANCES


# --------------------------------------------------------------------------------------
# The reference checks itself
# --------------------------------------------------------------------------------------


def test_reference_feasibility_and_cost_recovery_are_exact() -> None:
    """The interval test agrees with linprog; the cost recovered from ``mpc.cost`` equals the
    package's condensed cost (which test_mpc proves against simulation)."""
    import itertools

    rng = np.random.default_rng(7)
    n_lp = 0
    for _ in range(40):
        case = random_case(rng)
        c = MIQPMPC(case.model, case.settings, backlash_estimate=case.d)
        c.reset(case.u0)
        for _ in range(case.n_warm):
            c.step(*signal(rng, case.model.n_outputs))
        y, r = signal(rng, case.model.n_outputs)
        data = problem_data(c, y, r)
        for j in range(data.m):
            pats = itertools.product((0, 1, -1), repeat=data.M) if data.d[j] > 0 else [None]
            for pat in pats:
                for relax in (0.0, RELAX):
                    n_lp += 1
                    assert input_feasible(data, j, pat, relax) == (
                        input_feasible_point(data, j, pat, relax) is not None
                    ), (j, pat, relax)
        prob, const = c.current_problem(y, r)
        nz = data.nz
        scale = max(1.0, float(np.max(np.abs(data.Hz))))
        np.testing.assert_allclose(prob.H[:nz, :nz], data.Hz, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(prob.f[:nz], data.gz, rtol=0, atol=1e-8 * scale)
        assert const == pytest.approx(data.const, rel=1e-10, abs=1e-12)
    assert n_lp > 500


def test_reference_fallback_path_gives_the_same_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    """With quadprog refusing every pattern, the LP + SLSQP fallback finds the same optimum."""
    rng = np.random.default_rng(11)
    checked = 0
    while checked < 8:
        case = random_case(rng, max_bin=2)
        c = MIQPMPC(case.model, case.settings, backlash_estimate=case.d)
        c.reset(case.u0)
        data = problem_data(c, *signal(rng, case.model.n_outputs))
        ref = enumerate_miqp(data)
        with monkeypatch.context() as mp:
            mp.setattr(miqp_reference.quadprog, "solve_qp", _refuse)
            fb = enumerate_miqp(data)
        assert fb.n_fallback > 0
        assert fb.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9)
        checked += 1


def _refuse(*_: Any, **__: Any) -> Any:
    raise ValueError("constraints are inconsistent, no solution")


# --------------------------------------------------------------------------------------
# d̂ = 0: the standard MPC
# --------------------------------------------------------------------------------------


def test_zero_backlash_is_the_standard_mpc() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        case = random_case(rng)
        m, p = case.model.n_inputs, case.model.n_outputs
        for e in ENCODINGS:
            miqp = MIQPMPC(case.model, case.settings, backlash_estimate=np.zeros(m), encoding=e)
            std = MPC(case.model, case.settings)
            assert miqp.n_binaries == 0
            miqp.reset(case.u0)
            std.reset(case.u0)
            sub = np.random.default_rng(int(rng.integers(2**32)))
            for _ in range(6):
                y, r = signal(sub, p)
                a, b = miqp.step(y, r), std.step(y, r)
                assert a.status == b.status == "optimal"
                np.testing.assert_allclose(a.moves, b.moves, rtol=0, atol=1e-7)
                np.testing.assert_allclose(a.command, b.command, rtol=0, atol=1e-7)
                assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-12)


# --------------------------------------------------------------------------------------
# An independent MIQP solver: SCIP
# --------------------------------------------------------------------------------------


def scip_solve(data: ProblemData, feastol: float = 1e-7) -> tuple[str, float, np.ndarray | None]:
    """The MIQP formulated from the problem definition in SCIP.

    Per backlash input and move: one-hot binaries (hold, up, down) with big-M from the move
    limit (else the input range); "last nonzero move was up/down" indicators ``a_i``, ``b_i``
    chained over the moves (``a_i = up_i ∨ (hold_i ∧ a_{i−1})``, none before the first move);
    the command limits on ``u ± d̂`` switched on by ``a_i``/``b_i`` with big-M. The cost is
    ``½‖Lᵀz‖² + gᵀz + ρ₁1ᵀε + ρ₂‖ε‖² + c`` through an epigraph variable.
    """
    pyscipopt = pytest.importorskip("pyscipopt", reason="pyscipopt (SCIP) is not installed")
    M, m, nz, ns = data.M, data.m, data.nz, data.ns
    mdl = pyscipopt.Model()
    mdl.hideOutput()
    mdl.setParam("limits/gap", 1e-10)
    mdl.setParam("limits/absgap", 1e-12)
    mdl.setParam("numerics/feastol", feastol)
    mdl.setParam("limits/time", 60.0)

    def bound(v: float) -> float | None:
        return float(v) if np.isfinite(v) else None

    z = [
        [mdl.addVar(f"z{i}_{j}", lb=bound(-data.move_max[j]), ub=bound(data.move_max[j])) for j in range(m)]
        for i in range(M)
    ]
    eps = [mdl.addVar(f"eps{k}", lb=0.0) for k in range(ns)]
    u = [[None] * m for _ in range(M)]
    for j in range(m):
        for i in range(M):
            u[i][j] = data.u_prev[j] + pyscipopt.quicksum(z[l_][j] for l_ in range(i + 1))
            if np.isfinite(data.input_min[j]):
                mdl.addCons(u[i][j] >= data.input_min[j])
            if np.isfinite(data.input_max[j]):
                mdl.addCons(u[i][j] <= data.input_max[j])
    for j in data.backlash_inputs:
        j = int(j)
        d = float(data.d[j])
        dmax = data.move_max[j] if np.isfinite(data.move_max[j]) else data.input_max[j] - data.input_min[j]
        big_c = (
            (data.input_max[j] - data.input_min[j]) + (data.command_max[j] - data.command_min[j]) + 2 * d + 1
        )
        a_prev = b_prev = 0.0
        for i in range(M):
            hold = mdl.addVar(f"h{i}_{j}", vtype="B")
            up = mdl.addVar(f"up{i}_{j}", vtype="B")
            dn = mdl.addVar(f"dn{i}_{j}", vtype="B")
            mdl.addCons(hold + up + dn == 1)
            x = z[i][j]
            mdl.addCons(x <= dmax * (1 - hold))
            mdl.addCons(x >= -dmax * (1 - hold))
            mdl.addCons(x >= d - (d + dmax) * (1 - up))
            mdl.addCons(x <= -d + (d + dmax) * (1 - dn))
            a = mdl.addVar(f"a{i}_{j}", vtype="B")
            b = mdl.addVar(f"b{i}_{j}", vtype="B")
            for ind, mine, other in ((a, up, dn), (b, dn, up)):
                prev = a_prev if ind is a else b_prev
                mdl.addCons(ind >= mine)
                mdl.addCons(ind <= 1 - other)
                mdl.addCons(ind <= mine + prev)
                mdl.addCons(ind >= prev + hold - 1)
            for ind, sgn in ((a, 1.0), (b, -1.0)):
                c = u[i][j] + sgn * d
                mdl.addCons(c <= data.command_max[j] + big_c * (1 - ind))
                mdl.addCons(c >= data.command_min[j] - big_c * (1 - ind))
            a_prev, b_prev = a, b
    zf = [z[i][j] for i in range(M) for j in range(m)]
    for k, o in enumerate(data.soft):
        for t in data.influenced(o):  # the predictions some move changes
            yhat = data.y0[t, o] + pyscipopt.quicksum(
                data.G[t, o, q] * zf[q] for q in range(nz) if data.G[t, o, q]
            )
            if np.isfinite(data.output_max[o]):
                mdl.addCons(yhat - eps[k] <= data.output_max[o])
            if np.isfinite(data.output_min[o]):
                mdl.addCons(yhat + eps[k] >= data.output_min[o])
    L = np.linalg.cholesky(data.Hz)
    w = [mdl.addVar(f"w{k}", lb=None) for k in range(nz)]
    for k in range(nz):
        mdl.addCons(w[k] == pyscipopt.quicksum(L[q, k] * zf[q] for q in range(k, nz)))
    epi = mdl.addVar("epi", lb=0.0)
    mdl.addCons(
        epi
        >= 0.5 * pyscipopt.quicksum(wk * wk for wk in w) + data.rho2 * pyscipopt.quicksum(e * e for e in eps)
    )
    mdl.setObjective(
        epi
        + pyscipopt.quicksum(float(data.gz[q]) * zf[q] for q in range(nz))
        + data.rho1 * pyscipopt.quicksum(eps)
        + data.const,
        "minimize",
    )
    mdl.optimize()
    status = mdl.getStatus()
    if status != "optimal":
        return status, float("inf"), None
    sol = mdl.getBestSol()
    moves = np.array([[sol[z[i][j]] for j in range(m)] for i in range(M)])
    return status, float(mdl.getObjVal()), moves


def test_scip_agrees_with_the_miqp_and_the_enumeration() -> None:
    pytest.importorskip("pyscipopt", reason="pyscipopt (SCIP) is not installed")
    rng = np.random.default_rng(99)
    n, worst_miqp, worst_enum, bracketed, scip_trouble = 0, 0.0, 0.0, 0, 0
    t0 = time.perf_counter()
    while n < 60:
        case = random_case(rng, max_bin=4)
        ctrs, y, r = warmed_controllers(case, rng)
        if not all(same_state(ctrs["tight"], c) for c in ctrs.values()):
            continue
        data = problem_data(ctrs["tight"], y, r)
        status, j_scip, moves = scip_solve(data)
        if status != "optimal":  # SCIP's own numerical trouble (seen once): not ours to judge
            scip_trouble += 1
            assert scip_trouble <= 3, f"SCIP failed on {scip_trouble} instances (last: {status})"
            continue
        moves = np.where(np.abs(moves) < 1e-9, 0.0, moves)  # SCIP's holds are zero to round-off
        assert not plan_violations(data, moves, tol=1e-6, deadband_tol=1e-6)
        ref = enumerate_miqp(data).objective
        worst_enum = max(worst_enum, rel_diff(j_scip, ref))
        assert j_scip == pytest.approx(ref, rel=1e-5, abs=1e-8)
        for c in ctrs.values():
            res = c.step(y, r)
            if res.status != "optimal":
                continue
            diff = rel_diff(res.objective, j_scip)
            if diff > 1e-5:  # degenerate: bracket as in the enumeration tests
                bracketed += 1
                loose = enumerate_miqp(data, relax=RELAX).objective
                assert loose - 1e-5 * max(abs(loose), ABS_FLOOR) <= res.objective
                assert res.objective <= j_scip + 1e-5 * max(abs(j_scip), ABS_FLOOR)
            else:
                worst_miqp = max(worst_miqp, diff)
        n += 1
    print(
        f"\nSCIP: {n} instances in {time.perf_counter() - t0:.1f} s, max rel diff vs MIQP {worst_miqp:.2e}, "
        f"vs enumeration {worst_enum:.2e}, bracketed {bracketed}, SCIP trouble {scip_trouble}"
    )


# --------------------------------------------------------------------------------------
# Closed loop
# --------------------------------------------------------------------------------------


def shell_3x3() -> TransferMatrix:
    """The Shell fractionator's u1–u3 on y1, y2, y7 with disturbances d1, d2 (Prett & Morari 1987)."""
    rows = [
        ["4.05/50/27", "1.77/60/28", "5.88/50/27", "1.20/45/27", "1.44/40/27"],
        ["5.39/50/18", "5.72/60/14", "6.90/40/15", "1.52/25/15", "1.83/20/15"],
        ["4.38/33/20", "4.42/44/22", "7.20/19/0", "1.14/27/0", "1.26/32/0"],
    ]
    ktt = np.array([[[float(v) for v in cell.split("/")] for cell in row] for row in rows])
    k, tau, theta = ktt[..., 0], ktt[..., 1], ktt[..., 2]
    return TransferMatrix(
        k[:, :3],
        tau[:, :3],
        theta[:, :3],
        input_names=["top_draw", "side_draw", "bottoms_reflux"],
        output_names=["y1", "y2", "y7"],
        disturbance_gain=k[:, 3:],
        disturbance_tau=tau[:, 3:],
        disturbance_delay=theta[:, 3:],
        disturbance_names=["intermediate_reflux", "upper_reflux"],
    )


CLOSED_LOOPS = {
    "wood-berry-one-valve": dict(
        plant=lambda: wood_berry().discretize(1.0),
        valve=dict(backlash=[0.02, 0.0], command_min=[-0.12, -0.12], command_max=[0.12, 0.12]),
        settings=dict(prediction_horizon=20, control_horizon=1, move_weight=[0.5, 0.5], move_max=0.08),
        disturbances=[StepChange("feed", at_sample=5, value=0.3)],
        steps=90,
    ),
    "wood-berry-two-valves-M2": dict(
        plant=lambda: wood_berry().discretize(1.0),
        valve=dict(backlash=[0.02, 0.03], command_min=[-0.12, -0.1], command_max=[0.12, 0.1]),
        settings=dict(prediction_horizon=20, control_horizon=2, move_weight=[0.5, 0.5], move_max=0.08),
        disturbances=[
            StepChange("feed", at_sample=5, value=0.3),
            StepChange("feed", at_sample=50, value=-0.2),
        ],
        steps=100,
        saturates=True,  # the steam valve's compensated command sits on its limit
    ),
    "shell-3x3": dict(
        plant=lambda: shell_3x3().discretize(4.0),
        valve=dict(backlash=[0.025, 0.0, 0.05], command_min=-0.5, command_max=0.5, n_inputs=3),
        settings=dict(
            prediction_horizon=20,
            control_horizon=1,
            output_weight=[1.0, 1.0, 0.0],
            move_weight=[0.2, 0.2, 0.2],
            irv=[0.0, 0.0, -0.5],
            irv_weight=[0.0, 0.0, 0.5],
            output_min=[-np.inf, -np.inf, -0.5],
            move_max=0.2,
        ),
        disturbances=[
            StepChange("intermediate_reflux", at_sample=3, value=0.5),
            StepChange("upper_reflux", at_sample=30, value=-0.5),
        ],
        steps=70,
    ),
}


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("name", sorted(CLOSED_LOOPS))
def test_closed_loop_moves_skip_the_dead_band_and_commands_respect_limits(name: str, encoding: str) -> None:
    spec = CLOSED_LOOPS[name]
    plant = spec["plant"]()
    valve = Valve(**spec["valve"])
    strategy = build_strategy("miqp", Plant(plant, valve), MPCSettings(**spec["settings"]), encoding=encoding)
    res = strategy.run(spec["steps"], disturbances=spec["disturbances"])
    d = valve.backlash
    assert np.all(np.isfinite(res.c)) and np.all(np.isfinite(res.u))
    assert np.all(res.c >= valve.command_min - 1e-12) and np.all(res.c <= valve.command_max + 1e-12)
    assert set(res.status) == {"optimal"}, Counter(res.status)
    u_prev = np.vstack([np.zeros(plant.n_inputs), res.u[:-1]])  # the valves start at rest at 0
    c_prev = np.vstack([np.zeros(plant.n_inputs), res.c[:-1]])
    n_moves = n_holds = 0
    for j in np.flatnonzero(d > 0):
        du = res.u[:, j] - u_prev[:, j]
        zero = du == 0.0
        assert np.all(zero | (np.abs(du) >= d[j] - 1e-7)), du[~zero & (np.abs(du) < d[j] - 1e-7)]
        # on a zero move the command is exactly the previous command
        assert np.array_equal(res.c[zero, j], c_prev[zero, j])
        # on a move it is the compensated command u ± d̂
        sign = np.sign(du[~zero])
        np.testing.assert_allclose(res.c[~zero, j], res.u[~zero, j] + sign * d[j], rtol=0, atol=1e-9)
        n_moves += int(np.sum(~zero))
        n_holds += int(np.sum(zero))
    assert n_moves >= 3 and n_holds >= 10  # the loop both moved and held the backlash valves
    if spec.get("saturates"):
        bl = d > 0
        on_limit = np.isclose(res.c[:, bl], valve.command_min[bl], rtol=0, atol=1e-9) | np.isclose(
            res.c[:, bl], valve.command_max[bl], rtol=0, atol=1e-9
        )
        assert on_limit.sum() >= 10
    # the valves without backlash get the intended position itself
    for j in np.flatnonzero(d == 0):
        np.testing.assert_array_equal(res.c[:, j], res.u[:, j])


# --------------------------------------------------------------------------------------
# Infeasible terminal equality, solver time limit
# --------------------------------------------------------------------------------------


def test_impossible_terminal_equality_reports_infeasible_and_holds() -> None:
    """x⁺ = 0.9 x + 0.1 u, M = 2, terminal x̂(k+N) = x_ss(u(k+1)), d̂ = 0.1, |Δu| ≤ 0.12.

    From rest the plan (0.12, −0.108) meets the terminal equality. A bad measurement then
    holds u instead of taking the planned −0.108, and from there the equality needs
    ``Δu₂ = −0.9 (0.81·0.12 + Δu₁)``: a hold gives |Δu₂| = 0.087 and Δu₂ = 0 gives
    |Δu₁| = 0.097, both inside the dead band; any pair out of it breaks the move limit.
    So the problem is infeasible, and the step must say so and hold."""
    tau = -1.0 / np.log(0.9)
    model = TransferMatrix([[1.0]], [[tau]], [[0.0]]).discretize(1.0)
    for e in ENCODINGS:
        ctrl = MIQPMPC(
            model,
            backlash_estimate=[0.1],
            encoding=e,
            prediction_horizon=6,
            control_horizon=2,
            terminal="state",
            move_max=0.12,
            move_weight=1e-4,
            command_min=-1.0,
            command_max=1.0,
        )
        r = np.array([1.0])
        first = ctrl.step(np.array([0.0]), r)
        assert first.status == "optimal" and first.moves[0, 0] == pytest.approx(0.12)
        held = ctrl.step(np.array([np.nan]), r)
        assert held.status == "bad_measurement" and not held.success
        x = model.A @ (model.A @ np.zeros(1) + model.B @ first.intended) + model.B @ first.intended
        assert _terminal_patterns_feasible(model, x, first.intended, d=0.1, move_max=0.12, N=6) == []
        for _ in range(2):
            res = ctrl.step(np.array([0.0]), r)
            assert res.status == "infeasible" and not res.success
            assert np.isnan(res.objective)
            np.testing.assert_array_equal(res.command, first.command)
            np.testing.assert_array_equal(res.intended, first.intended)
            np.testing.assert_array_equal(res.moves, np.zeros((2, 1)))
            assert "held" in res.message


def _terminal_patterns_feasible(
    model: Any, x: np.ndarray, u: np.ndarray, d: float, move_max: float, N: int
) -> list:
    """Independent check by LP over the 9 move patterns: which meet x(k+N) = x_ss(u(k+1))?"""
    import itertools

    A, B = model.A, model.B
    n = A.shape[0]
    xss = np.linalg.solve(np.eye(n) - A, B)  # per unit input
    feasible = []
    for pat in itertools.product((0, 1, -1), repeat=2):
        # x(k+N) is affine in (Δ1, Δ2): propagate the state with u1 = u + Δ1, then u2 = u1 + Δ2
        def xN(z: np.ndarray) -> np.ndarray:
            s = x.copy()
            u1, u2 = u + z[0], u + z[0] + z[1]
            s = A @ s + B @ u1
            for _ in range(N - 1):
                s = A @ s + B @ u2
            return s - xss @ u2

        c0 = xN(np.zeros(2))
        Aeq = np.column_stack([xN(np.eye(2)[0]) - c0, xN(np.eye(2)[1]) - c0])
        bounds = [(0.0, 0.0) if s == 0 else ((d, move_max) if s > 0 else (-move_max, -d)) for s in pat]
        lp = linprog(np.zeros(2), A_eq=Aeq, b_eq=-c0, bounds=bounds, method="highs")
        if lp.status == 0:
            feasible.append(pat)
    return feasible


def test_solver_time_limit_never_crashes_and_never_applies_an_unfinished_point() -> None:
    rng = np.random.default_rng(42)
    m = p = 3
    gain = rng.uniform(0.5, 3.0, (p, m)) * rng.choice([-1.0, 1.0], (p, m))
    model = TransferMatrix(gain, rng.uniform(2.0, 10.0, (p, m)), rng.uniform(0.0, 3.0, (p, m))).discretize(
        1.0
    )
    settings = MPCSettings(
        prediction_horizon=12,
        control_horizon=4,
        move_weight=0.05,
        command_min=-1.0,
        command_max=1.0,
        solver_options=SolverOptions(time_limit=1e-7),
    )
    seen: Counter = Counter()
    for e in ENCODINGS:
        ctrl = MIQPMPC(model, settings, backlash_estimate=[0.1, 0.15, 0.2], encoding=e)
        assert ctrl.n_binaries == (4 if e == "paper" else 2) * 3 * 4
        for _ in range(40):
            y, r = signal(rng, p)
            data = problem_data(ctrl, y, r)
            res = ctrl.step(y, r)
            seen[(e, res.status)] += 1
            assert res.status in {"optimal", "feasible", "time_limit"}, (res.status, res.message)
            assert np.all(np.isfinite(res.command))
            assert np.all(res.command >= -1.0) and np.all(res.command <= 1.0)
            if res.success:
                # an applied point (proven optimal or the best found) meets every constraint
                assert not plan_violations(data, res.moves, tol=LIMIT_TOL, deadband_tol=DEADBAND_TOL)
                # and its reported objective is the cost of that plan (no soft limits here)
                assert rel_diff(res.objective, data.cost(res.moves.ravel(), np.zeros(0))) <= REL
            else:
                np.testing.assert_array_equal(res.command, data.c_prev)
                np.testing.assert_array_equal(res.intended, data.u_prev)
                assert "held" in res.message
    print(f"\ntime limit 1e-7 s, M = 4, 3 backlash inputs: {dict(seen)}")
    assert sum(n for (_, s), n in seen.items() if s != "optimal") > 0  # the limit did bite


def test_auto_encoding_is_compact_where_it_applies_and_tight_elsewhere() -> None:
    model = TransferMatrix([[1.5]], [[5.0]], [[1.0]]).discretize(1.0)
    limited = MPCSettings(prediction_horizon=8, command_min=-1.0, command_max=1.0)
    assert MIQPMPC(model, limited, backlash_estimate=[0.1]).encoding == "compact"
    free = limited.replace(input_min=-np.inf, input_max=np.inf, move_max=0.5)
    assert MIQPMPC(model, free, backlash_estimate=[0.1]).encoding == "tight"
    with pytest.raises(ValidationError, match="input_max"):
        MIQPMPC(model, free, backlash_estimate=[0.1], encoding="compact")
