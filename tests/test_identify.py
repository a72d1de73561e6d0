"""Tests of valve identification (sim/identification.py, workflow/identify.py): known
answers from simulated closed loops, intervals that cover the truth, valves without
backlash near zero, unidentifiable records, the data file's checks and the command line."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from backlash_mpc.cli import main
from backlash_mpc.sim.identification import fit_from_outputs, fit_from_position
from backlash_mpc.workflow.identify import DataError, data_from_frame
from backlash_mpc.workflow.identify_accuracy import AccuracyCase, accuracy_markdown, accuracy_rows
from backlash_mpc.workflow.runner import run_scenario, simulate_scenario
from backlash_mpc.workflow.scenario import load_scenario


@pytest.fixture(scope="module")
def base():  # type: ignore[no-untyped-def]
    return load_scenario("wood-berry-stiction")


def test_accuracy_over_a_grid_of_true_valves(base) -> None:  # type: ignore[no-untyped-def]
    """Backlash valves, with noise and two unmeasured feed steps: every estimate within 10 %,
    the intervals cover the truth in most records, the steam valve (no backlash) near zero.
    A stiction valve fitted as backlash lands between f_d and f_s (a backlash fit does not
    return the backlash-equivalent (f_s + f_d)/2: after a slip the gap is f_d)."""
    cases = [
        AccuracyCase(backlash=0.0125, noise=0.002, readback_noise=0.001, seed=1),
        AccuracyCase(backlash=0.05, noise=0.005, readback_noise=0.002, seed=2),
        AccuracyCase(
            stiction_static=0.025, stiction_dynamic=0.0125, noise=0.002, readback_noise=0.001, seed=3
        ),
        AccuracyCase(stiction_static=0.04, stiction_dynamic=0.04, noise=0.005, seed=4),
    ]
    rows = accuracy_rows(base, cases)
    assert len(rows) == 2 * len(cases)
    backlash_like = [r for r in rows if r["stiction_static"] == r["stiction_dynamic"]]
    for r in rows:
        assert r["valve.identifiable"], r
        if r in backlash_like:
            assert abs(r["valve.estimate"] - r["true"]) <= 0.1 * r["true"], r
        else:
            assert r["stiction_dynamic"] <= r["valve.estimate"] <= r["stiction_static"], r
        assert r["valve.lo"] <= r["valve.estimate"] <= r["valve.hi"]
        assert r["other1.identifiable"] and r["other1.estimate"] < 0.002, r  # 2 % of the smallest band
    assert np.mean([r["valve.covered"] for r in backlash_like]) >= 0.75
    assert np.mean([r["other1.covered"] for r in rows]) >= 0.75
    text = accuracy_markdown(rows)
    assert "holds the truth" in text and "| backlash d=0.0125 |" in text


def test_no_backlash_comes_out_near_zero(base) -> None:  # type: ignore[no-untyped-def]
    rows = accuracy_rows(base, [AccuracyCase(noise=0.002, readback_noise=0.001, seed=5)])
    for r in rows:
        assert r["valve.identifiable"] and r["valve.estimate"] < 0.002, r
        assert r["valve.lo"] == 0.0 and r["valve.hi"] < 0.004


def test_stiction_bands_from_the_position(base) -> None:  # type: ignore[no-untyped-def]
    sc = dataclasses.replace(base, noise_std=np.array([0.002, 0.002]), seed=7)
    res = simulate_scenario(sc, "standard")
    est, _ = fit_from_position("reflux", res.c[:, 0], res.v[:, 0], valve_model="stiction", position_min=-0.5)
    assert est.identifiable
    for key, truth in (("stiction_static", 0.025), ("stiction_dynamic", 0.0125), ("backlash", 0.01875)):
        lo, hi = est.intervals[key]
        assert lo <= truth <= hi, (key, est.values, est.intervals)
        assert est.values[key] == pytest.approx(truth, rel=0.05)


def test_unidentifiable_records_say_why_and_give_no_number() -> None:
    k = np.arange(200, dtype=float)
    ramp = 0.001 * k  # one way only
    est, diag = fit_from_position("a", ramp, np.maximum(ramp - 0.02, 0.0))
    assert not est.identifiable and est.values["backlash"] is None and est.intervals["backlash"] is None
    assert "no reversal" in est.reason and diag is None
    short, _ = fit_from_position("a", np.sin(k[:10]), np.sin(k[:10]))
    assert not short.identifiable and "too short" in short.reason
    still, _ = fit_from_position("a", np.sin(k / 5), np.zeros(200))
    assert not still.identifiable and "never moved" in still.reason
    # reversals far smaller than the band: the valve never moves, bounded from below only
    sc = load_scenario("wood-berry-stiction")
    model = sc.model()
    c = np.column_stack([1e-3 * np.sign(np.sin(k / 7)), np.zeros(200)])
    y = 1e-3 * np.random.default_rng(0).standard_normal((200, 2))  # the valves never move: noise only
    ests, _ = fit_from_outputs(
        model, c, y, sc.input_names, position_min=sc.command_min, position_max=sc.command_max
    )
    assert ests[0] is not None and not ests[0].identifiable, ests[0]
    assert ests[0].values["backlash"] is None and "below only" in ests[0].reason
    assert ests[1] is not None and "never moved" in ests[1].reason


def test_data_checks_name_the_column(base) -> None:  # type: ignore[no-untyped-def]
    df = pd.DataFrame({"time": [0.0, 1.0, 2.0], "c.reflux": 0.0, "c.steam": 0.0, "y.xD": 0.0, "ym.xB": 0.0})
    data = data_from_frame(df, base)
    assert data.output_columns == ("y.xD", "ym.xB") and np.isnan(data.position).all()
    with pytest.raises(DataError, match=r"^data: c\.steam: expected this column"):
        data_from_frame(df.drop(columns="c.steam"), base)
    with pytest.raises(DataError, match=r"^data: y\.xB \(or ym\.xB\): expected this column"):
        data_from_frame(df.drop(columns="ym.xB"), base)
    with pytest.raises(DataError, match=r"^data: time\[2\]: expected samples every 1 min"):
        data_from_frame(df.assign(time=[0.0, 1.0, 2.5]), base)
    with pytest.raises(DataError, match=r"^data: c\.reflux\[1\]: expected a finite number"):
        data_from_frame(df.assign(**{"c.reflux": [0.0, np.nan, 0.0]}), base)
    with pytest.raises(DataError, match=r"^data: strategy: expected the rows of one strategy"):
        data_from_frame(df.assign(strategy=["a", "b", "a"]), base)


def test_a_flat_profile_is_said_to_carry_no_information() -> None:
    k = np.arange(300, dtype=float)
    # reversals a thousandth of the readback's noise: every band from 0 to the top fits alike
    est, _ = fit_from_position("a", 1e-3 * np.sin(k / 7), np.random.default_rng(0).standard_normal(300))
    assert not est.identifiable and est.values["backlash"] is None
    assert est.reason == "the data carry no information about this valve's band"


def test_commands_outside_the_command_limits_are_an_error_naming_them(base) -> None:  # type: ignore[no-untyped-def]
    from backlash_mpc.workflow.identify import identify

    k = np.arange(60, dtype=float)
    df = pd.DataFrame(
        {"time": k, "c.reflux": 72.0 + np.sin(k / 5), "c.steam": 0.0, "y.xD": 0.0, "y.xB": 0.0}
    )  # OP in %, the scenario's limits are deviation units of the order of 1
    data = data_from_frame(df, base)
    with pytest.raises(DataError, match=r"c\.reflux: expected commands within the scenario's command limits"):
        identify(base, data)
    inside = data_from_frame(df.assign(**{"c.reflux": 0.01 * np.sin(k / 5)}), base)
    identify(base, inside)  # within the limits: no error


def test_simulate_then_identify_on_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sim = tmp_path / "sim"
    scenario = tmp_path / "case.toml"
    from importlib import resources

    text = (resources.files("backlash_mpc") / "cases" / "wood-berry-stiction.toml").read_text(
        encoding="utf-8"
    )
    scenario.write_text(
        text.replace(
            'run = ["ideal", "standard", "inverse", "miqp", "hybrid"]', 'run = ["standard"]'
        ).replace('identify = "outputs"', ""),
        encoding="utf-8",
    )
    assert main(["simulate", str(scenario), "--out", str(sim)]) == 0
    traj = pd.read_csv(sim / "trajectories.csv")
    assert {"ym.xD", "ym.xB", "v.reflux"} <= set(traj.columns)
    for flag, model in (([], "backlash"), (["--ignore-position"], "stiction")):
        out = tmp_path / f"id-{model}"
        args = [
            "identify",
            str(scenario),
            str(sim / "trajectories.csv"),
            "--out",
            str(out),
            "--valve-model",
            model,
        ]
        assert main(args + flag) == 0
        doc = json.loads((out / "identified.json").read_text(encoding="utf-8"))
        reflux = doc["valves"]["reflux"]
        assert reflux["identifiable"] and reflux["method"].startswith("outputs" if flag else "position")
        lo, hi = reflux["interval"]
        assert lo <= reflux["backlash"] <= hi and 0.0125 <= reflux["backlash"] <= 0.025  # f_d ... f_s
        if model == "stiction":
            assert {"stiction_static", "stiction_dynamic", "stiction_static_interval"} <= set(reflux)
        assert (out / "identified.png").stat().st_size > 0 and "| reflux |" in (out / "report.md").read_text()
    bad = tmp_path / "bad.csv"
    traj.drop(columns="c.steam").to_csv(bad, index=False)
    assert main(["identify", str(scenario), str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "c.steam: expected this column" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing written


def test_record_identify_control_in_one_run(base) -> None:  # type: ignore[no-untyped-def]
    sc = dataclasses.replace(base, strategies=("standard", "inverse"))
    run = run_scenario(sc)
    assert list(run.results) == ["standard", "inverse"]
    rec = run.metrics["inverse"]["identified"]
    assert rec["reflux.identifiable"] and 0.0125 <= rec["reflux.backlash"] <= 0.025  # f_d ... f_s
    assert run.results["inverse"].info["backlash_estimate"][0] == pytest.approx(rec["reflux.backlash"])
    assert "identified" not in run.metrics["standard"]


LEVEL_LOOP = """
name = "level-loop"
description = "A level (an integrator with a lag) behind one sticky valve."
[plant]
sample_time = 1.0
time_unit = "s"
inputs = ["inflow"]
outputs = ["level"]
num = [[[0.05]]]
den = [[[4.0, 1.0, 0.0]]]
delay = [[2.0]]
[valves]
backlash = [0.0]
stiction_static = [0.04]
stiction_dynamic = [0.04]
command_min = [-1.0]
command_max = [1.0]
[controller]
prediction_horizon = 30
control_horizon = 3
output_weight = [1.0]
move_weight = [0.2]
estimator = "kalman_input"
[simulation]
steps = 600
noise_std = 0.002
seed = 3
[[simulation.setpoint_change]]
output = "level"
time = 20
value = 0.2
[[simulation.setpoint_change]]
output = "level"
time = 300
value = -0.1
"""


def test_an_integrating_plant_is_identified_from_its_outputs(tmp_path: Path) -> None:
    """A level loop (the model has an integrator): identified from commands and the level
    alone, the true band inside the interval (it was refused: "the plant model is not
    stable"); the predictor with a load disturbance exists (a disturbance on the input, no
    output bias the integrator's state cannot be told from)."""
    from backlash_mpc.sim.identification import _predictor
    from backlash_mpc.workflow.identify import PlantData, identify

    path = tmp_path / "level.toml"
    path.write_text(LEVEL_LOOP, encoding="utf-8")
    scenario = load_scenario(str(path))
    run = simulate_scenario(scenario, "standard")
    data = PlantData(run.time, run.c, run.y_measured, np.full_like(run.c, np.nan), (), "record")
    est = identify(scenario, data, valve_model="backlash").estimates[0]
    assert est.identifiable, est.reason
    lo, hi = est.intervals["backlash"] or (np.nan, np.nan)
    assert lo <= 0.04 <= hi and abs(float(est.values["backlash"] or 0.0) - 0.04) < 0.004
    pred = _predictor(scenario.model(), run.y_measured, 0.1)
    assert np.all(np.isfinite(pred.e_y))


def _stick_slip_loop(f_s: float, seed: int, f_d: float = 0.0) -> tuple[object, np.ndarray, np.ndarray]:
    """A record of this test's own: an integrating controller on a first-order plant through a
    stick-slip valve (default pure stick-slip, f_d = 0), load steps every 80 samples,
    measurement noise."""
    from backlash_mpc import TransferMatrix

    model = TransferMatrix([[1.5]], [[8.0]], [[2.0]]).discretize(1.0)
    rng = np.random.default_rng(seed)
    x, v, c, load = np.zeros(model.A.shape[0]), 0.0, 0.0, 0.0
    cs, ys = [], []
    for k in range(400):
        if k % 80 == 10:
            load = rng.uniform(-0.05, 0.05)
        y = float((model.C @ x)[0]) + load + 0.001 * rng.standard_normal()
        c -= 0.08 * y
        if abs(c - v) > f_s:  # the valve slips, to f_d short of the command
            v = c - np.sign(c - v) * f_d
        x = model.A @ x + model.B[:, 0] * v
        cs.append(c)
        ys.append(y)
    return model, np.array(cs)[:, None], np.array(ys)[:, None]


@pytest.mark.parametrize("f_s", [0.03, 0.045])
def test_pure_stick_slip_is_fitted_from_the_outputs(f_s: float) -> None:
    """With f_d = 0 the fit's profile over f_s is a staircase whose right step is a few per
    cent wide: the candidates where the record's slips change find it. (The fixed grid alone
    fitted these records as 0.0225/0.0083 and 0.0385/0.0125.)"""
    model, c, y = _stick_slip_loop(f_s, 2)
    (est,), _ = fit_from_outputs(model, c, y, ["u1"], valve_model="stiction")
    assert est.identifiable
    assert abs(est.values["stiction_static"] - f_s) < 0.05 * f_s
    assert est.values["stiction_dynamic"] < 0.1 * f_s


@pytest.mark.parametrize(("f_s", "f_d", "seed"), [(0.03, 0.0075, 0), (0.03, 0.0075, 5), (0.045, 0.01125, 4)])
def test_a_slip_pattern_off_the_grid_is_found_from_the_outputs(f_s: float, f_d: float, seed: int) -> None:
    """A slip pattern's region is a thin rectangle in (f_s + f_d, f_s − f_d), crossed
    diagonally by the grid in (f_s, f_d/f_s): the walks along those coordinates find it. (The
    grid and its refinement alone fitted these records as 0.0184/0.0111, 0.0180/0.0127 and
    0.0282/0.0219, near-backlash pairs.)"""
    model, c, y = _stick_slip_loop(f_s, seed, f_d)
    (est,), _ = fit_from_outputs(model, c, y, ["u1"], valve_model="stiction")
    assert est.identifiable
    assert abs(est.values["stiction_static"] - f_s) < 0.05 * f_s
    assert abs(est.values["stiction_dynamic"] - f_d) < 0.1 * f_s


def _noise_and_patterns(seed: int, signal: float) -> tuple[np.ndarray, ...]:
    """A bootstrap test's inputs of this test's own: 3,000 candidate responses beyond the free
    valve's (300 random directions, each at ten sizes about the noise's), data that are noise
    around the free valve's response, plus ``signal`` times candidate 7's departure."""
    rng = np.random.default_rng(seed)
    n = 400
    directions = rng.standard_normal((n, 300))
    directions /= np.linalg.norm(directions, axis=0)
    sizes = np.geomspace(0.0005, 0.005, 10)
    free = np.sin(np.arange(n) / 30.0)
    candidates = free[:, None] + (directions[:, :, None] * sizes).reshape(n, -1)
    data = free + 0.001 * rng.standard_normal(n) + signal * (candidates[:, 7] - free)
    best = int(np.argmin(((data[:, None] - candidates) ** 2).sum(axis=0)))
    return data, free, candidates, data - candidates[:, best]


def test_the_stiction_test_allows_for_the_search_over_the_bands() -> None:
    """A free valve's record fitted over 3,000 candidate responses: the best one always
    lowers the sum of squares, by more than a threshold parameter's 95 % law allows in most
    records (the profile interval would leave out 0 and call the valve sticky); the bootstrap
    over the same candidates refuses the free valve in few of them. A record with a pattern in
    it is refused at the test's smallest p-value."""
    from backlash_mpc.sim.identification import STICTION_DRAWS, _stiction_p_value
    from backlash_mpc.sim.valve_profile import threshold_critical

    no_basis = np.zeros((400, 0))
    naive = refused = 0
    for seed in range(20):
        data, free, cand, resid = _noise_and_patterns(seed, 0.0)
        sse0 = float(((data - free) ** 2).sum())
        sse = float((resid**2).sum())
        naive += (sse0 - sse) / sse * 400 > threshold_critical()
        refused += _stiction_p_value(data, free, cand, resid, no_basis, 1) < 0.05
    assert naive >= 10 and refused <= 3, (naive, refused)
    data, free, cand, resid = _noise_and_patterns(0, 10.0)
    assert _stiction_p_value(data, free, cand, resid, no_basis, 1) == 1 / (1 + STICTION_DRAWS)


def test_the_fit_from_the_outputs_tests_the_free_valve() -> None:
    """The stiction fit from the outputs carries the bootstrap's p-value: the smallest one for
    a valve that sticks clearly, and well above 5 % for a free valve."""
    from backlash_mpc.sim.identification import STICTION_DRAWS

    model, c, y = _stick_slip_loop(0.03, 2)
    (sticky,), _ = fit_from_outputs(model, c, y, ["u1"], valve_model="stiction")
    assert sticky.stiction_p_value == 1 / (1 + STICTION_DRAWS)
    model, c, y = _stick_slip_loop(0.0, 2)
    (free,), _ = fit_from_outputs(model, c, y, ["u1"], valve_model="stiction")
    assert free.stiction_p_value is not None and free.stiction_p_value > 0.2
    (backlash,), _ = fit_from_outputs(model, c, y, ["u1"], valve_model="backlash")
    assert backlash.stiction_p_value is None


def test_the_fit_from_the_position_tests_the_free_valve() -> None:
    """The same test on a positioner's record: a free valve's readback (a random-walk
    command, readback noise) is not refused, a valve with a band a few times the readback's
    noise is, at the smallest p-value."""
    from backlash_mpc.sim.identification import STICTION_DRAWS
    from backlash_mpc.sim.valve_profile import valve_positions

    rng = np.random.default_rng(3)
    c = np.cumsum(0.01 * rng.standard_normal(400))
    noise = 0.002 * rng.standard_normal(400)
    free, _ = fit_from_position("u", c, c + noise, valve_model="stiction")
    assert free.stiction_p_value is not None and free.stiction_p_value > 0.1
    v = valve_positions(c, np.array([0.005]), np.array([0.0]), np.array([0.0]))[:, 0]
    sticky, _ = fit_from_position("u", c, v + noise, valve_model="stiction")
    assert sticky.stiction_p_value == 1 / (1 + STICTION_DRAWS)


@pytest.mark.parametrize("m", [2, 3])
def test_the_joint_fit_s_best_is_where_every_profile_has_its_minimum(m: int) -> None:
    """Coordinate descent from each valve's best alone can stop where a profile finds better
    (the profiles then went below the best, and an interval could accept no candidate at all:
    a three-valve record failed so). The returned best attains the returned minimum and is
    the minimum of every profile, on small instances of integer responses."""
    from backlash_mpc.sim.identification import _joint_fit

    rng = np.random.default_rng(m)
    for _ in range(300):
        responses = [rng.integers(-3, 4, (4, 3)).astype(float) for _ in range(m)]
        z = rng.integers(-3, 4, 4).astype(float)
        sse, profiles, best = _joint_fit(z, responses)
        r = z - sum(S[:, b] for S, b in zip(responses, best, strict=True))
        assert float(r @ r) == pytest.approx(sse, abs=1e-9)
        for j, profile in enumerate(profiles):
            assert float(profile.min()) == pytest.approx(sse, abs=1e-9)
            assert float(profile[best[j]]) == pytest.approx(sse, abs=1e-9)


def test_the_accuracy_summary_of_stiction_fits_reports_the_free_valves_test() -> None:
    """The stiction section of the accuracy campaign (``benchmarks/identification_accuracy.py``):
    its summary line names the valve without backlash's largest d̂ and the bootstrap test's
    verdicts (a name of the free valves once took the place of their estimates there)."""
    base = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    case = AccuracyCase(stiction_static=0.03, stiction_dynamic=0.015, noise=1e-4, seed=1)
    text = accuracy_markdown(accuracy_rows(base, [case], valve_model="stiction"))
    assert "the valve without backlash: d̂ at most 0.0" in text
    assert "valves without it" in text and "sticky valves" in text
