"""Issue 20, item 6: the metrics as one object, one oscillation verdict, one reversal rule, and
a run to and from python-control's ``TimeResponseData``."""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from backlash_mpc import SimulationResult, metrics
from backlash_mpc.errors import MissingExtraError, ValidationError, ValidationTypeError
from backlash_mpc.sim import cycles
from backlash_mpc.sim.identification import command_reversals
from backlash_mpc.workflow.sweep import flatten_metrics
from test_metrics import make_result

SRC = Path(__file__).resolve().parents[1] / "src" / "backlash_mpc"

ROOT = Path(__file__).resolve().parents[1]
#: metrics.json's keys for a strategy, in the order the committed results have them (the
#: runner adds ``move_weight`` after the metrics).
COMMITTED = json.loads((ROOT / "docs/results/wood-berry/e1/metrics.json").read_text(encoding="utf-8"))
JSON_KEYS = [k for k in COMMITTED["strategies"]["ideal"] if k != "move_weight"]


def cycling_run() -> SimulationResult:
    """A period-20 square wave on one output, the valve's command reversing with it."""
    k = np.arange(200)
    square = np.where((k // 10) % 2 == 0, 1.0, -1.0)
    y = np.column_stack([0.01 * square, 0.001 * np.sin(k / 7.0)])
    return make_result(y, c=np.column_stack([0.1 * square]), sample_time=0.5, output_names=("xD", "xB"))


# --- the object ------------------------------------------------------------------------------------


def test_metrics_object_is_what_the_json_files_hold() -> None:
    res = cycling_run()
    m = metrics.compute(res, output_weight=[1.0, 0.0])
    assert isinstance(m, metrics.Metrics)
    d = m.to_dict()
    assert list(d) == JSON_KEYS and len(JSON_KEYS) == 26
    assert d == metrics.summary(res, output_weight=[1.0, 0.0])
    json.loads(json.dumps(d, allow_nan=False))
    # typed access, and the detector's evidence beside the verdict
    assert m.iae["xD"] == pytest.approx(0.5 * 200 * 0.01)
    assert m.limit_cycle_verdict == "cycle" and m.limit_cycle is True
    assert m.cycle is not None and m.cycle.outputs["xD"].verdict == "cycle"
    assert m.cycle_verdict["xD"] == m.cycle.outputs["xD"].verdict
    assert m.limit_cycle_period == pytest.approx(20 * 0.5, rel=0.05)


def test_metrics_round_trip_through_a_dict_and_extra_entries() -> None:
    d = metrics.summary(cycling_run())
    d["move_weight"] = {"u1": 0.5}  # what the runner adds
    m = metrics.Metrics.from_dict(d)
    assert m.extra == {"move_weight": {"u1": 0.5}} and m.cycle is None
    assert m.to_dict() == d and list(m.to_dict()) == list(d)
    with pytest.raises(ValidationError, match=r"^metrics: expected every metric \(iae missing\)"):
        metrics.Metrics.from_dict({k: v for k, v in d.items() if k != "iae"})
    with pytest.raises(ValidationTypeError, match="^metrics:"):
        metrics.Metrics.from_dict([1, 2])  # type: ignore[arg-type]


def test_to_pandas_is_the_row_a_study_writes() -> None:
    m = metrics.compute(cycling_run())
    df = m.to_pandas()
    assert isinstance(df, pd.DataFrame) and df.shape[0] == 1
    assert df.iloc[0].to_dict() == pytest.approx(flatten_metrics(m.to_dict()), nan_ok=True)
    assert list(df.columns) == list(flatten_metrics(m.to_dict()))
    assert df.loc[0, "iae_total"] == pytest.approx(sum(m.iae.values()))
    assert df.loc[0, "iae.xD"] == m.iae["xD"] and df.loc[0, "limit_cycle_verdict"] == "cycle"
    both = pd.concat([df, metrics.compute(make_result(np.zeros((50, 2)))).to_pandas()], ignore_index=True)
    assert both.shape[0] == 2


# --- one verdict, one crossing rule, one reversal rule ---------------------------------------------


def _defs(pattern: str) -> dict[str, list[str]]:
    """The functions defined in src/ whose name contains ``pattern``, by module."""
    out: dict[str, list[str]] = {}
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and pattern in node.name:
                out.setdefault(str(path.relative_to(SRC)), []).append(node.name)
    return out


def _uses_only(patterns: tuple[str, ...], rule: set[str], but: str = "") -> int:
    """Check that every function of src/ whose name contains one of ``patterns`` (``but``
    aside) calls one of the ``rule`` functions; returns how many there are."""
    count = 0
    for path in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.FunctionDef) or node.name == but:
                continue
            if not any(p in node.name for p in patterns):
                continue
            if isinstance(node.body[-1], ast.Return) and isinstance(node.body[-1].value, ast.Compare):
                continue  # a property reading a verdict (CycleReport.limit_cycle)
            used = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
            used |= {n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)}
            assert used & rule, f"{path.relative_to(SRC)}: {node.name} does not use {sorted(rule)}"
            count += 1
    return count


def test_one_oscillation_verdict() -> None:
    """The metrics offer one answer to "does it cycle?": the detector (and its fields in the
    Metrics object); no second detector or wrapper that can disagree with it."""
    for gone in ("oscillating", "hagglund_oscillation", "limit_cycle", "limit_cycle_verdict"):
        assert not callable(getattr(metrics, gone, None)), gone
    assert metrics.detect_cycle is cycles.detect_cycle
    assert _defs("zero_crossing") == {"sim/cycles.py": ["_zero_crossings"]}
    assert _defs("hagglund") == {}
    # any other oscillation check in src/ asks the one detector
    assert _uses_only(("oscillat", "limit_cycle"), {"signal_cycle", "detect_cycle"}) >= 1


def test_one_reversal_rule() -> None:
    # moves: +1, +1e-7 (ignored), 0, -1, +0.25, -0.25 (ignored at deadband 0.25), -1, +2
    c = np.array([0.0, 1.0, 1.0000001, 1.0000001, 0.0000001, 0.25, 0.0, -1.0, 1.0])
    assert cycles.reversal_samples(c).tolist() == [3, 4, 5, 7]
    assert cycles.reversal_samples(c, deadband=0.25).tolist() == [3, 7]
    res = make_result(np.zeros(c.shape[0]), c=c)
    assert metrics.valve_reversals(res).tolist() == [4]
    assert metrics.valve_reversals(res, deadband=0.25).tolist() == [2]
    assert command_reversals(c, 0.25) == 2
    assert cycles.count_reversals(np.column_stack([c, -c, np.zeros_like(c)]), 0.25).tolist() == [2, 2, 0]
    with pytest.raises(ValidationError, match="^deadband:"):
        cycles.reversal_samples(c, deadband=-1.0)
    # every reversal counter in src/ is the one rule or calls it
    assert _uses_only(("reversal",), {"reversal_samples", "count_reversals"}, but="reversal_samples") >= 4


# --- python-control ------------------------------------------------------------------------------

control = pytest.importorskip("control")


def test_to_control_and_back() -> None:
    res = cycling_run()
    tr = res.to_control()
    assert isinstance(tr, control.TimeResponseData)
    np.testing.assert_array_equal(tr.t, res.time)
    np.testing.assert_array_equal(tr.y, res.y.T)
    np.testing.assert_array_equal(tr.u, res.v.T)
    assert tr.output_labels == ["xD", "xB"] and tr.input_labels == ["u1"]
    np.testing.assert_array_equal(res.to_control(inputs="c").u, res.c.T)
    back = SimulationResult.from_control(tr, strategy="test")
    assert back.sample_time == res.sample_time and back.output_names == res.output_names
    np.testing.assert_array_equal(back.y, res.y)
    np.testing.assert_array_equal(back.c, res.v)
    # the metrics that depend on y, r and the inputs only come back the same
    a, b = metrics.compute(res).to_dict(), metrics.compute(back).to_dict()
    for key in ("iae", "ise", "valve_reversals", "cycle_verdict", "limit_cycle_period"):
        assert a[key] == b[key], key
    with pytest.raises(ValidationError, match='^inputs: expected "v"'):
        res.to_control(inputs="y")


def test_a_python_control_simulation_is_judged_by_the_metrics() -> None:
    sys_ = control.ss(control.tf([1.0], [10.0, 1.0]))
    t = np.linspace(0.0, 100.0, 201)
    resp = control.forced_response(sys_, T=t, U=np.ones_like(t))
    run = SimulationResult.from_control(resp, setpoint=1.0)
    assert run.sample_time == pytest.approx(0.5) and run.steps == 201
    np.testing.assert_allclose(run.r, 1.0)
    m = metrics.compute(run)
    # IAE of 1 - (1 - exp(-t/10)) sampled: 0.5 * sum(exp(-t/10))
    assert m.iae[run.output_names[0]] == pytest.approx(0.5 * np.exp(-t / 10.0).sum(), rel=1e-6)
    assert m.limit_cycle_verdict == "no cycle" and m.fallbacks == 0 and m.solve_time_median_s is None


def test_from_control_refuses_what_it_cannot_hold() -> None:
    with pytest.raises(ValidationTypeError, match="^response: expected a control.TimeResponseData"):
        SimulationResult.from_control(np.zeros((3, 2)))
    mimo = control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))
    steps = control.step_response(mimo, T=np.linspace(0, 5, 11))  # one trace per input
    with pytest.raises(ValidationError, match=r"^response.outputs: expected one trace"):
        SimulationResult.from_control(steps)
    uneven = control.TimeResponseData(np.array([0.0, 1.0, 3.0]), np.zeros((1, 3)), inputs=np.zeros((1, 3)))
    with pytest.raises(ValidationError, match=r"^response.time: expected at least 2 uniformly spaced"):
        SimulationResult.from_control(uneven)
    bad = control.TimeResponseData(np.arange(3.0), np.array([[0.0, np.nan, 1.0]]), issiso=True)
    with pytest.raises(ValidationError, match=r"^response.outputs\[0\]\[1\]: expected a number, not NaN"):
        SimulationResult.from_control(bad)


def test_without_python_control_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    res = cycling_run()
    monkeypatch.setitem(sys.modules, "control", None)  # as if it were not installed
    with pytest.raises(MissingExtraError) as info:
        res.to_control()
    msg = str(info.value)
    assert msg == (
        "SimulationResult.to_control needs python-control, which is not installed: "
        "pip install 'backlash-mpc[control]'"
    )
    assert isinstance(info.value, ImportError) and "\n" not in msg
