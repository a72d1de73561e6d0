"""The benchmark (``backlash-mpc bench``) and the optimised per-step path it measures.

* ``run_bench(quick=True)`` writes ``bench.json`` and ``bench.md`` with the documented
  structure; every solver entry is either ``ok`` (with timings, and objectives within 1e-6
  of ours) or ``skipped`` with a reason; ``bench.md`` lists every target with its verdict.
  No timing is asserted.
* The per-step data (linear term, bounds, constant) now come from one affine map of θ; they
  equal the straightforward formulation, re-derived here, on random controllers and states.
* ``binary_horizon``: K = M is the default problem, K < M puts binaries on the first K moves
  only, and the applied move still skips the dead band.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backlash_mpc import MIQPMPC, MPC, TransferMatrix
from backlash_mpc.bench.backends import GurobiBackend
from backlash_mpc.bench.command import register, run_bench
from backlash_mpc.bench.instances import CASE, Recorder, cell_scenario, collect, paper_valve, run_loop
from backlash_mpc.bench.measure import REL_TOL, rel_diff, run_backend
from backlash_mpc.errors import ValidationError
from backlash_mpc.workflow.runner import OutputExistsError
from backlash_mpc.workflow.scenario import load_scenario

SOLVERS = ("gurobi", "cplex", "scip", "cvxpy", "enumeration")


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("bench") / "out"
    doc = run_bench(out, quick=True)
    return out, doc


def check_entry(name: str, entry: dict[str, Any]) -> None:
    assert entry["status"] in ("ok", "skipped"), (name, entry)
    if entry["status"] == "skipped":
        assert isinstance(entry["reason"], str) and entry["reason"], (name, entry)
        return
    for key in ("median_s", "p95_s", "max_s", "objective_max_rel_diff", "timing"):
        assert key in entry, (name, key)
    assert entry["failures"] == 0, (name, entry.get("last_failure"))
    assert 0 < entry["median_s"] <= entry["p95_s"] <= entry["max_s"], name
    assert entry["objective_compared"] > 0, name
    assert entry["objective_max_rel_diff"] <= REL_TOL, (name, entry["objective_max_rel_diff"])


def test_bench_writes_both_files_with_the_documented_structure(bench: tuple[Path, dict[str, Any]]) -> None:
    out, doc = bench
    on_disk = json.loads((out / "bench.json").read_text(encoding="utf-8"))
    assert on_disk == doc
    assert {"machine", "versions", "paper_size", "scaling", "closed_loop", "targets"} <= set(doc)
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["cpu"]
    # the load between sections as well as at the start: the largest of them is reported
    most = doc["machine"]["load_average_1min_most"]
    assert most is not None and most >= 0.0
    assert f"at most {most:.2g} between its sections" in (out / "bench.md").read_text(encoding="utf-8")
    for lib in ("python", "numpy", "daqp", "gurobipy", "cplex", "pyscipopt", "cvxpy"):
        assert lib in doc["versions"]
    ps = doc["paper_size"]
    assert ps["steps"] == 40 and ps["M"] == 1 and ps["binaries"] == 2
    assert ps["ours_step_median_s"] > 0 and ps["daqp_solve_median_s"] > 0
    assert set(ps["solvers"]) == set(SOLVERS)
    for name, entry in ps["solvers"].items():
        check_entry(name, entry)
    assert ps["statuses"] == {"optimal": 40}
    assert doc["scaling"], "no scaling cell ran"
    for row in doc["scaling"]:
        for key in (
            "M",
            "valves",
            "binaries",
            "ours_median_s",
            "ours_max_s",
            "nodes_median",
            "gurobi_median_s",
            "objective_max_rel_diff",
        ):
            assert key in row, key
        assert row["binaries"] == 2 * row["valves"] * row["binary_horizon"]  # δ1, δ2 per move
        for name, entry in row["solvers"].items():
            if name == "gurobi_unregularised":  # a different problem: reported, not required to agree
                assert entry["status"] in ("ok", "skipped")
                continue
            check_entry(f"M={row['M']}x{row['valves']}/{name}", entry)
    cl = doc["closed_loop"]
    assert cl["standard_steps_per_s"] > 0 and cl["miqp_steps_per_s"] > 0


def test_bench_md_lists_every_target_with_a_verdict(bench: tuple[Path, dict[str, Any]]) -> None:
    out, doc = bench
    md = (out / "bench.md").read_text(encoding="utf-8")
    assert "## Targets" in md and "## Paper size" in md and "## Scaling" in md and "## Closed loop" in md
    keys = {t["target"] for t in doc["targets"]}
    assert keys == {
        "gurobi_speedup",
        "scip_speedup",
        "daqp_overhead",
        "scaling_vs_gurobi",
        "miqp_steps_per_s",
        "objective_agreement",
    }
    for t in doc["targets"]:
        assert t["description"] in md
        assert t["met"] in (True, False, None)
        if t["met"] is not None:  # the verdict is computed from the measurement
            assert t["met"] == (
                t["measured"] >= t["goal"]
                if t["target"] not in ("daqp_overhead", "objective_agreement")
                else t["measured"] <= t["goal"]
            )
    assert md.count("**met**") + md.count("**not met**") == sum(t["met"] is not None for t in doc["targets"])


def test_bench_has_the_hybrid_rows(bench: tuple[Path, dict[str, Any]]) -> None:
    """The hybrid's mixed-integer case (Δc penalty): paper size against Gurobi, CPLEX and SCIP,
    the scaling cells against Gurobi, every objective within 1e-6, its targets in bench.md."""
    out, doc = bench
    hy = doc["hybrid"]
    ps = hy["paper_size"]
    assert ps["M"] == 1 and ps["binaries"] == 2 and ps["move_penalty"] == "command"
    assert ps["statuses"] == {"optimal": 40}
    assert set(ps["solvers"]) == {"gurobi", "cplex", "scip"}
    for name, entry in ps["solvers"].items():
        check_entry(f"hybrid/{name}", entry)
    assert hy["scaling"]
    for row in hy["scaling"]:
        assert row["binaries"] == 2 * row["valves"] * row["M"]
        for name, entry in row["solvers"].items():
            check_entry(f"hybrid M={row['M']}x{row['valves']}/{name}", entry)
    md = (out / "bench.md").read_text(encoding="utf-8")
    assert "## Hybrid MPC" in md
    assert {t["target"] for t in hy["targets"]} == {
        "hybrid_gurobi_speedup",
        "hybrid_scaling_vs_gurobi",
        "hybrid_objective_agreement",
        "valve_state_estimator_s",
    }
    vs = hy["valve_state"]  # the estimator's row: timed on the paper-size closed loop
    assert vs["steps"] == 40 and vs["hypotheses"] > 10
    assert 0 < vs["update_median_s"] <= vs["update_p99_s"] <= vs["update_max_s"]
    for t in hy["targets"]:
        assert t["description"] in md
        if t["met"] is not None:
            higher = t["target"] not in ("hybrid_objective_agreement", "valve_state_estimator_s")
            assert t["met"] == (t["measured"] >= t["goal"] if higher else t["measured"] <= t["goal"])


def test_bench_has_the_stiction_hybrid_rows(bench: tuple[Path, dict[str, Any]]) -> None:
    """The stiction hybrid (the case's valve sticky, f_s = 2d, pure stick-slip and f_d = f_s/2):
    its own closed loop's problems against Gurobi, CPLEX, SCIP and the enumeration, each ok
    (objectives within 1e-6 of ours) or skipped with a reason; its targets in bench.md."""
    out, doc = bench
    st = doc["stiction"]
    assert [(r["f_s"], r["f_d"]) for r in st["rows"]] == [(0.05, 0.0), (0.05, 0.025)]
    for r in st["rows"]:
        assert r["valve"] == "u2" and r["case_M"] == 1 and r["M"] == 2  # the stick-slip planning
        assert r["binaries"] == 2 * r["M"] and r["P"] > 20
        assert r["statuses"] == {"optimal": 40}
        assert set(r["solvers"]) == {"gurobi", "cplex", "scip", "enumeration"}
        for name, entry in r["solvers"].items():
            check_entry(f"stiction f_d={r['f_d']}/{name}", entry)
        assert r["solvers"]["enumeration"]["status"] == "ok"  # (needs nothing but DAQP)
    md = (out / "bench.md").read_text(encoding="utf-8")
    assert "## Stiction hybrid MPC" in md
    assert [t["target"] for t in st["targets"]] == ["stiction_gurobi_speedup", "stiction_objective_agreement"]
    for t in st["targets"]:
        assert t["description"] in md
        if t["met"] is not None:
            higher = t["target"] == "stiction_gurobi_speedup"
            assert t["met"] == (t["measured"] >= t["goal"] if higher else t["measured"] <= t["goal"])


def test_bench_refuses_a_busy_output_directory(tmp_path: Path) -> None:
    (tmp_path / "old.txt").write_text("x", encoding="utf-8")
    with pytest.raises(OutputExistsError):
        run_bench(tmp_path, quick=True)
    assert [p.name for p in tmp_path.iterdir()] == ["old.txt"]


def test_register_adds_the_bench_subcommand() -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "--out", "x", "--quick"])
    assert args.out == "x" and args.quick and not args.force and callable(args.func)


def test_a_missing_solver_is_skipped_with_its_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    S = collect(load_scenario("shell-e1"), 1, ("u2",), 8, None, 1)
    monkeypatch.setitem(sys.modules, "gurobipy", None)  # makes `import gurobipy` fail
    entry = run_backend(lambda: GurobiBackend(S), S, list(range(S.steps)), 0)
    assert entry["status"] == "skipped" and "gurobipy" in entry["reason"]


def test_relative_difference_is_floored() -> None:
    assert rel_diff(1.0, 1.0 + 1e-9) == pytest.approx(1e-9)
    assert rel_diff(0.0, 1e-15) < 1e-6  # both at zero cost: not a disagreement


# --------------------------------------------------------------------------------------
# The optimised per-step path equals the straightforward formulation
# --------------------------------------------------------------------------------------


def reference_step_data(mpc: MPC, y: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, ...]:
    """Linear term, bounds and constant of this step, computed term by term (the code the
    single affine map replaced)."""
    m, M, P = mpc._m, mpc.M, mpc.P
    x, u = mpc._x, mpc._u
    b = y - mpc._C @ x
    lay = mpc._lay
    theta = np.zeros(lay["one"].stop)
    theta[lay["x"]], theta[lay["u"]], theta[lay["b"]], theta[lay["r"]] = x, u, b, r
    theta[lay["one"]] = 1.0
    if isinstance(mpc, MIQPMPC) and mpc.encoding != "compact":  # (compact: no direction in θ)
        # engaged state [s_up; s_down] from the public direction (1 up, 0 down, 0.5 none)
        dirn = mpc.direction
        theta[lay["engaged_up"]], theta[lay["engaged_down"]] = dirn == 1.0, dirn == 0.0
    f = mpc._F @ theta
    free = mpc._CPhi @ x + mpc._CGu @ u + np.tile(b, P)
    lower, upper = mpc._lower0.copy(), mpc._upper0.copy()
    lower[:m] = np.maximum(-mpc.move_max, mpc.input_min - u)
    upper[:m] = np.minimum(mpc.move_max, mpc.input_max - u)
    off = mpc._nv
    if M > 1:
        lower[off : off + (M - 1) * m] = np.tile(mpc.input_min - u, M - 1)
        upper[off : off + (M - 1) * m] = np.tile(mpc.input_max - u, M - 1)
    for rs, side, i, idx in mpc._soft_rows:
        sl = slice(off + rs.start, off + rs.stop)
        if side > 0:
            upper[sl] = mpc.output_max[i] - free[idx]
        else:
            lower[sl] = mpc.output_min[i] - free[idx]
    if mpc.terminal != "none":
        sl = slice(off + mpc._terminal_rows.start, off + mpc._terminal_rows.stop)
        if mpc.terminal == "output":
            rhs = (r - b - mpc._C @ mpc._Xss @ u)[mpc._terminal_outputs]
        else:
            rhs = -(mpc._pred.ANt @ x + mpc._pred.SNt @ u - mpc._Xss @ u)
        lower[sl] = upper[sl] = rhs
    if isinstance(mpc, MIQPMPC):
        base = mpc._qp.bound_start("deadband")
        db = mpc.deadband
        s = mpc.direction
        s_up, s_down = (s == 1.0).astype(float), (s == 0.0).astype(float)
        for row, _i, bb, which in db.chain_rows:
            k = base + row
            if which == "up":
                upper[k] = s_up[bb]
            elif which == "-up":
                upper[k] = -s_up[bb]
            elif which == "down":
                upper[k] = s_down[bb]
            elif which == "-down":
                upper[k] = -s_down[bb]
            elif s[bb] == 0.5:
                lower[k], upper[k] = -np.inf, np.inf
            elif which == "paper_low":
                lower[k], upper[k] = -1.0 + s[bb], np.inf
            else:
                lower[k], upper[k] = -np.inf, 1.0 + s[bb]
        for row, j, side, const in db.compact_rows:  # u(i) ≤ const (side "hi") or ≥ const
            k = base + row
            if side == "hi":
                upper[k] = const - u[j]
            else:
                lower[k] = const - u[j]
        for row, _i, bb in db.cmd_rows:
            j = db.bl[bb]
            k = base + row
            off_d = (
                mpc.backlash_estimate[j] if mpc.encoding == "paper" else 0.0
            )  # tight: c = u + d(σ_up − σ_down)
            lower[k] = mpc.command_min[j] - u[j] + off_d
            upper[k] = mpc.command_max[j] - u[j] + off_d
    # the constant is the cost of the zero plan, by plain simulation
    return f, lower, upper, np.array([mpc.cost(np.zeros((M, m)), y, r)])


def random_controller(rng: np.random.Generator) -> MPC:
    m, p = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    gain = rng.uniform(0.5, 3.0, (p, m)) * rng.choice([-1.0, 1.0], (p, m))
    tau, delay = rng.uniform(2.0, 15.0, (p, m)), rng.uniform(0.0, 4.0, (p, m))
    model = TransferMatrix(gain, tau, delay).discretize(1.0)
    kw: dict[str, Any] = {
        "prediction_horizon": int(rng.integers(5, 12)),
        "control_horizon": int(rng.integers(1, 4)),
        "move_max": rng.uniform(0.2, 0.5, m),
        "input_min": -1.0,
        "input_max": 1.0,
        "command_min": -1.2,
        "command_max": 1.2,
        "terminal": str(rng.choice(["none", "none", "output", "state"])),
        "terminal_weight": float(rng.choice([0.0, 1.0])),
    }
    if rng.random() < 0.5:
        kw["output_max"] = rng.uniform(0.1, 1.0, p)
    if rng.random() < 0.5:
        kw["output_min"] = -rng.uniform(0.1, 1.0, p)
    if rng.random() < 0.3:
        del kw["input_min"], kw["input_max"]
    if rng.random() < 0.3:
        kw["command_min"], kw["command_max"] = -np.inf, np.inf
    if rng.random() < 0.3:
        return MPC(model, **kw)
    d = np.where(rng.random(m) < 0.6, rng.uniform(0.01, 0.1, m), 0.0)
    return MIQPMPC(model, backlash_estimate=d, encoding=str(rng.choice(["compact", "tight", "paper"])), **kw)


def test_step_data_equals_the_term_by_term_formulation() -> None:
    rng = np.random.default_rng(7)
    checked = 0
    while checked < 120:
        try:
            mpc = random_controller(rng)
        except ValidationError:
            continue  # e.g. a backlash larger than the move limit
        p = mpc.n_outputs
        for _ in range(int(rng.integers(1, 12))):
            y, r = rng.normal(size=p), rng.normal(size=p)
            prob, const = mpc.current_problem(y, r)
            want_f, want_lo, want_hi, want_c = reference_step_data(mpc, y, r)
            for got, want in ((prob.f, want_f), (prob.lower, want_lo), (prob.upper, want_hi)):
                np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
                np.testing.assert_array_equal(got[np.isinf(got)], want[np.isinf(want)])
                fin = np.isfinite(want)
                np.testing.assert_allclose(got[fin], want[fin], rtol=1e-9, atol=1e-9)
            assert const == pytest.approx(want_c[0], rel=1e-10, abs=1e-12)
            mpc.step(y, r)  # move on to the next state
            checked += 1


# --------------------------------------------------------------------------------------
# binary_horizon
# --------------------------------------------------------------------------------------


def shell_miqp(**kw: Any) -> tuple[Any, MIQPMPC]:
    sc = load_scenario("shell-e1")
    s = sc.settings.replace(control_horizon=4, command_min=sc.command_min, command_max=sc.command_max)
    backlash = np.array([0.025, 0.025, 0.0])
    return sc, MIQPMPC(sc.model(), s, backlash_estimate=backlash, **kw)


def test_binary_horizon_equal_to_m_is_the_default_problem() -> None:
    _, a = shell_miqp()
    _, b = shell_miqp(binary_horizon=4)
    assert a.binary_horizon == b.binary_horizon == 4
    np.testing.assert_array_equal(a.problem.A, b.problem.A)
    np.testing.assert_array_equal(a.problem.kind, b.problem.kind)


@pytest.mark.parametrize("encoding", ["compact", "tight", "paper"])
def test_shorter_binary_horizon_keeps_the_applied_move_out_of_the_dead_band(encoding: str) -> None:
    from backlash_mpc.plant.valves import Valve
    from backlash_mpc.sim.simulation import StepChange, simulate

    sc, full = shell_miqp(encoding=encoding)
    _, short = shell_miqp(encoding=encoding, binary_horizon=1)
    per = 4 if encoding == "paper" else 2
    assert full.n_binaries == per * 2 * 4 and short.n_binaries == per * 2 * 1
    valve = Valve([0.025, 0.025, 0.0], sc.command_min, sc.command_max)
    res = simulate(sc.model(), valve, short, 120, disturbances=[StepChange("u2", at_sample=5, value=0.025)])
    assert np.all(res.success)
    du = np.diff(np.vstack([np.zeros(3), res.u]), axis=0)[:, :2]
    moved = np.abs(du) > 1e-9
    assert np.all(np.abs(du[moved]) >= 0.025 - 1e-7)
    assert np.all(res.c >= sc.command_min - 1e-9) and np.all(res.c <= sc.command_max + 1e-9)


@pytest.mark.parametrize("K", [0, 5, 1.5])
def test_binary_horizon_is_validated(K: Any) -> None:
    with pytest.raises((ValidationError, TypeError)) as info:
        shell_miqp(binary_horizon=K)
    assert "binary_horizon" in str(info.value)


# --- `bench --case`: the bench on the closed loop of any scenario with a backlash valve --------


def test_the_cells_put_backlash_on_the_case_s_own_valve_first() -> None:
    from backlash_mpc.bench.instances import backlash_inputs, paper_valve

    shell, wood = load_scenario("shell-strong-irv"), load_scenario("wood-berry-cycle")
    assert [backlash_inputs(shell, n) for n in (1, 2, 3)] == [("u2",), ("u1", "u2"), ("u1", "u2", "u3")]
    assert paper_valve(wood) == ("reflux",) and backlash_inputs(wood, 2) == ("reflux", "steam")
    assert backlash_inputs(wood, 3) is None  # two inputs: no cell with three backlash valves


def test_the_scaling_section_runs_on_another_case_and_skips_the_cells_it_has_no_inputs_for() -> None:
    import dataclasses

    from backlash_mpc.bench.sections import QUICK, scaling

    plan = dataclasses.replace(QUICK, scaling_cells=((1, 1, None), (1, 3, None)), timing_repeats=1)
    said: list[str] = []
    rows = scaling(load_scenario("wood-berry-cycle"), plan, said.append)
    assert [(r["M"], r["valves"], r["backlash_inputs"]) for r in rows] == [(1, 1, ["reflux"])]
    assert any("skipped M=1 valves=3: wood-berry-cycle has 2 inputs" in s for s in said)
    assert rows[0]["binaries"] == 2 and rows[0]["steps"] == 15


def test_bench_case_refuses_a_case_without_backlash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from backlash_mpc.cli import main

    assert main(["bench", "--case", "wood-berry-stiction", "--out", str(tmp_path / "b"), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "--case: expected a scenario with a backlash valve" in err and not (tmp_path / "b").exists()
    assert main(["bench", "--case", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "c")]) == 2
    assert "nope.toml" in capsys.readouterr().err


class _Watched(Recorder):
    """Counts the garbage collector's runs that start inside a timed step."""

    def __init__(self, mpc, record=False):
        super().__init__(mpc, record)
        self.inside, self.collections = False, 0

    def step(self, y, r=None):
        self.inside = True
        try:
            return super().step(y, r)
        finally:
            self.inside = False


def test_the_timed_closed_loop_leaves_nothing_for_the_garbage_collector() -> None:
    """The bench's recorder keeps plain numbers: 1,500 steps (two of CPython's generation-0
    thresholds of 700 tracked objects, had each step left its result behind) run without a
    collection inside a timed step."""
    import gc

    base = load_scenario(CASE)
    sc = cell_scenario(base, 1, paper_valve(base))
    run_loop(sc, 20, Recorder)  # numba's cache loaded first (its loading allocates)
    watched: list[_Watched] = []

    def make(mpc):
        watched.append(_Watched(mpc))
        return watched[-1]

    def seen(phase, info):
        if phase == "start" and watched and watched[-1].inside:
            watched[-1].collections += 1

    gc.callbacks.append(seen)
    try:
        rec = run_loop(sc, 1500, make)
    finally:
        gc.callbacks.remove(seen)
    assert len(rec.times) == 1500 and len(rec.statuses) == 1500
    assert rec.collections == 0
