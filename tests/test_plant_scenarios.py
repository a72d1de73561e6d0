"""Scenario keys for plant models (issue 15): num/den elements, the controller's own
model, measured disturbances fed forward, integrating plants, ramps and profiles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backlash_mpc import MPC, MPCSettings, StepChange, TransferMatrix, Valve, metrics, simulate
from backlash_mpc.control.base import Measurement
from backlash_mpc.errors import ModelError
from backlash_mpc.workflow.runner import scenario_strategy, simulate_scenario
from backlash_mpc.workflow.scenario import ScenarioError, load_scenario, loads_scenario, scenario_from_dict
from backlash_mpc.workflow.study import loads_study

WB_GAIN_TAU = """\
gain  = [[12.8, -18.9], [6.6, -19.4]]
tau   = [[16.7, 21.0], [10.9, 14.4]]
"""
WB_NUM_DEN = """\
num = [[[12.8], [-18.9]], [[6.6], [-19.4]]]
den = [[[16.7, 1.0], [21.0, 1.0]], [[10.9, 1.0], [14.4, 1.0]]]
"""
WB = """\
name = "wb"
[plant]
sample_time = 1.0
inputs  = ["reflux", "steam"]
outputs = ["xd", "xb"]
ELEMENTS
delay = [[1.0, 3.0], [7.0, 3.0]]
[plant.disturbances]
names = ["feed"]
DIST
delay = [[8.0], [3.0]]
MEASURED
[valves]
backlash = [0.05, 0.0]
command_min = [-1.0, -1.0]
command_max = [1.0, 1.0]
[controller]
prediction_horizon = 30
control_horizon = 2
move_weight = [0.5, 0.5]
move_max = [0.2, 0.2]
MODEL
[simulation]
steps = 150
[[simulation.disturbance]]
channel = "feed"
time = 10
value = 0.05
[strategies]
run = ["standard", "miqp"]
"""


def wb(
    elements: str = WB_GAIN_TAU,
    dist: str = "gain = [[3.8], [4.9]]\ntau = [[14.9], [13.2]]",
    measured: str = "",
    model: str = "",
) -> str:
    return (
        WB.replace("ELEMENTS", elements)
        .replace("DIST", dist)
        .replace("MEASURED", measured)
        .replace("MODEL", model)
    )


def test_fopdt_written_as_num_den_gives_the_same_closed_loop() -> None:
    a = loads_scenario(wb())
    b = loads_scenario(wb(WB_NUM_DEN, dist="num = [[[3.8]], [[4.9]]]\nden = [[[14.9, 1.0]], [[13.2, 1.0]]]"))
    assert b.plant.form == "num/den" and b.plant.disturbance_form == "num/den"
    worst = 0.0
    for name in ("standard", "miqp"):
        ra, rb = simulate_scenario(a, name), simulate_scenario(b, name)
        worst = max(worst, float(np.max(np.abs(ra.y - rb.y))), float(np.max(np.abs(ra.c - rb.c))))
    print(f"\nclosed loop, num/den against gain/tau: largest difference {worst:.1e}")
    assert worst < 1e-9


@pytest.mark.parametrize(
    "elements, field",
    [
        (WB_NUM_DEN + "gain = [[1.0, 1.0], [1.0, 1.0]]\n", "plant.gain"),
        ("gain = [[12.8, -18.9], [6.6, -19.4]]\n", "plant.tau"),
        ("num = [[[12.8], [-18.9]], [[6.6], [-19.4]]]\n", "plant.den"),
        (WB_NUM_DEN.replace("[[12.8]", "[[12.8, 1.0, 1.0]"), "plant.num[0][0]"),
        (WB_NUM_DEN.replace("[[16.7, 1.0]", "[[true, 1.0]"), "plant.den[0][0][0]"),
        (WB_NUM_DEN.replace("[[[12.8], [-18.9]],", "[[[12.8]],"), "plant.num"),
    ],
)
def test_element_forms_are_checked_with_their_paths(elements: str, field: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(wb(elements))
    assert str(info.value).startswith(field + ":"), str(info.value)


def test_direct_feedthrough_is_refused_in_the_scenario() -> None:
    text = wb(dist="num = [[[3.8, 1.0]], [[4.9]]]\nden = [[[14.9, 1.0]], [[13.2, 1.0]]]").replace(
        "delay = [[8.0], [3.0]]", "delay = [[0.0], [3.0]]"
    )
    with pytest.raises(ScenarioError, match=r"^plant\.disturbances\.num\[0\]\[0\]:.*measured before"):
        loads_scenario(text)


# --- the controller's model -------------------------------------------------------------------


def test_without_a_controller_model_nothing_changes() -> None:
    sc = loads_scenario(wb())
    assert sc.controller_plant is None
    ctrl = scenario_strategy(sc, "standard").controller
    plant = sc.model()
    assert isinstance(ctrl, MPC)
    for name in ("A", "B", "C"):
        np.testing.assert_array_equal(getattr(ctrl.model, name), getattr(plant, name))


def test_a_controller_model_with_a_gain_error_is_what_the_controllers_predict_with() -> None:
    sc = loads_scenario(wb(model="[controller.model]\ngain = [[15.0, -18.9], [6.6, -19.4]]"))
    assert sc.controller_plant is not None
    np.testing.assert_array_equal(sc.controller_plant.tau, sc.plant.tau)  # (from the plant)
    np.testing.assert_array_equal(sc.controller_plant.gain[0], [15.0, -18.9])
    for name in ("standard", "miqp", "inverse"):
        ctrl = scenario_strategy(sc, name).controller
        mpc = getattr(ctrl, "controller", ctrl)
        np.testing.assert_allclose(mpc.model.steady_state_gain()[0, 0], 15.0)
        # its predictions come from that model: one move's effect on xd after 60 samples
        moves = np.zeros((2, 2))
        moves[0, 0] = 0.1
        y_pred, _ = mpc.predict(moves, np.zeros(2))
        np.testing.assert_allclose(y_pred[-1, 0], 15.0 * 0.1 * (1 - np.exp(-29 / 16.7)), rtol=1e-9)
    # the plant is still the true one, so the closed loop differs
    a = simulate_scenario(loads_scenario(wb()), "standard")
    b = simulate_scenario(sc, "standard")
    assert np.max(np.abs(a.c - b.c)) > 1e-3


def test_a_controller_model_in_the_other_form_and_its_checks() -> None:
    sc = loads_scenario(
        wb(
            model="[controller.model]\n" + WB_NUM_DEN + "delay = [[1.0, 3.0], [7.0, 4.0]]\n"
            "[controller.model.disturbances]\ngain = [[3.0], [4.9]]"
        )
    )
    assert sc.controller_plant is not None and sc.controller_plant.form == "num/den"
    assert sc.controller_plant.delay[1, 1] == 4.0 and sc.controller_plant.disturbance_gain[0, 0] == 3.0
    for bad, field in [
        ("inputs = ['a', 'b']", "controller.model.inputs"),
        ("sample_time = 2.0", "controller.model.sample_time"),
        ("gains = [[1.0]]", "controller.model.gains"),
        ("[controller.model.disturbances]\nmeasured = ['feed']", "controller.model.disturbances.measured"),
    ]:
        with pytest.raises(ScenarioError) as info:
            loads_scenario(wb(model="[controller.model]\n" + bad))
        assert str(info.value).startswith(field), str(info.value)


def test_a_study_sweeps_the_controller_models_gain() -> None:
    grid = "'controller.model.gain[0][0] / plant.gain[0][0]' = [0.8, 1.2]"
    text = "name = 'mismatch'\nbase = '%s'\n[grid]\n" + grid + "\n"
    base = Path(__file__).parent.parent / "src/backlash_mpc/cases/wood-berry-e1.toml"
    study = loads_study(text % base)
    gains = [scenario_from_dict(r.data).controller_plant.gain[0, 0] for r in study.runs]  # type: ignore[union-attr]
    np.testing.assert_allclose(sorted(gains), [0.8 * 12.8, 1.2 * 12.8])


# --- measured disturbances -------------------------------------------------------------------


def test_a_measured_disturbance_is_fed_forward() -> None:
    plain = loads_scenario(wb())
    fed = loads_scenario(wb(measured="measured = ['feed']"))
    assert fed.plant.measured_disturbances == ("feed",)
    # (without backlash: with it, on this case, the valve's limit cycle dominates either way)
    a, b = simulate_scenario(plain, "ideal"), simulate_scenario(fed, "ideal")
    iae_a, iae_b = metrics.iae(a).sum(), metrics.iae(b).sum()
    print(f"\nfeed step 0.05, ideal valves: total IAE unmeasured {iae_a:.3g}, fed forward {iae_b:.3g}")
    assert iae_b < 0.5 * iae_a
    # the controller moves before the disturbance reaches an output (dead time 3 on xb)
    first = int(np.flatnonzero(np.any(np.abs(np.diff(b.c, axis=0)) > 1e-9, axis=1))[0]) + 1
    assert first == 10


def test_feedforward_is_the_same_on_the_compiled_and_the_numpy_path() -> None:
    sc = loads_scenario(wb(measured="measured = ['feed']"))
    model = sc.model()
    runs = []
    for compiled in (True, False):
        ctrl = MPC(model, sc.settings.replace(command_min=sc.command_min, command_max=sc.command_max))
        ctrl.compiled = compiled
        runs.append(simulate(model, sc.valve(), ctrl, 80, disturbances=sc.disturbances))
    np.testing.assert_allclose(runs[0].c, runs[1].c, atol=1e-12)


def test_a_non_finite_measured_disturbance_holds() -> None:
    model = loads_scenario(wb(measured="measured = ['feed']")).model()
    ctrl = MPC(model, prediction_horizon=10)
    res = ctrl.step(Measurement(np.zeros(2), measured_disturbances=[np.nan]))
    assert not res.success and res.status == "bad_measurement"
    assert not ctrl.step(np.zeros(2)).success  # (none given: held too)


# --- integrating plants ----------------------------------------------------------------------

LEVEL = """\
name = "level"
[plant]
sample_time = 1.0
inputs = ["outflow", "inflow"]
outputs = ["level", "temp"]
num = [[[-0.5], [0.4]], [[0.0], [2.0]]]
den = [[[1.0, 0.0], [1.0, 0.0]], [[1.0], [5.0, 1.0]]]
delay = [[1.0, 2.0], [0.0, 1.5]]
[valves]
backlash = [0.0, 0.0]
command_min = [-1.0, -1.0]
command_max = [1.0, 1.0]
INITIAL
[controller]
prediction_horizon = 30
control_horizon = 3
move_weight = 0.5
estimator = "EST"
[simulation]
steps = 300
[[simulation.disturbance]]
channel = "inflow"
time = 20
value = 0.05
[[simulation.setpoint_change]]
output = "level"
time = 150
value = 0.5
[strategies]
run = ["standard"]
"""


def test_an_integrating_level_is_offset_free_with_the_input_disturbance_filter() -> None:
    bias = simulate_scenario(loads_scenario(LEVEL.replace("EST", "bias").replace("INITIAL", "")), "standard")
    kal = simulate_scenario(
        loads_scenario(LEVEL.replace("EST", "kalman_input").replace("INITIAL", "")), "standard"
    )
    assert np.all(kal.success)
    for res, k in ((kal, 149), (kal, 299)):
        np.testing.assert_allclose(res.y[k], res.r[k], atol=1e-3)
    # the output bias leaves the level off its setpoint after the inflow disturbance
    assert abs(bias.y[149, 0]) > 0.02 and abs(bias.y[299, 0] - 0.5) > 0.02
    with pytest.raises(ModelError, match="integrator"):
        simulate_scenario(loads_scenario(LEVEL.replace("EST", "kalman").replace("INITIAL", "")), "standard")


def test_the_initial_state_of_an_integrating_plant_follows_the_rule() -> None:
    ok = loads_scenario(LEVEL.replace("EST", "bias").replace("INITIAL", "initial = [0.0, 0.0]"))
    assert simulate_scenario(ok, "standard").y[0, 0] == 0.0
    drift = loads_scenario(LEVEL.replace("EST", "bias").replace("INITIAL", "initial = [0.2, 0.0]"))
    with pytest.raises(ModelError, match="no state at rest"):
        simulate_scenario(drift, "standard")
    # an initial position that drives no integrator is a state at rest
    g = TransferMatrix(
        num=[[[1.0], [0.0]], [[0.0], [2.0]]], den=[[[1.0, 0.0], [1.0]], [[1.0], [4.0, 1.0]]], delay=1.0
    )
    model = g.discretize(1.0)
    res = simulate(model, Valve([0.0, 0.0], -1, 1, initial=[0.0, 0.5]), MPC(model, prediction_horizon=5), 5)
    np.testing.assert_allclose(res.y[:2, 1], 1.0)  # (before the first move acts)


# --- ramps and profiles -----------------------------------------------------------------------

MINI = """\
name = "mini"
[plant]
sample_time = 0.5
inputs = ["u"]
outputs = ["y"]
gain = [[2.0]]
tau = [[5.0]]
delay = [[1.0]]
[plant.disturbances]
names = ["w"]
gain = [[1.0]]
tau = [[3.0]]
delay = [[0.0]]
[valves]
backlash = [0.0]
command_min = [-1.0]
command_max = [1.0]
[controller]
prediction_horizon = 10
control_horizon = 1
[simulation]
steps = 12
EXTRA
"""


def test_ramps_beside_steps() -> None:
    sc = loads_scenario(
        MINI.replace(
            "EXTRA",
            "[[simulation.setpoint_change]]\noutput = 'y'\ntime = 2\nvalue = 1.0\nramp = 4\n"
            "[[simulation.disturbance]]\nchannel = 'w'\ntime = 8\nvalue = -0.5\n",
        )
    )
    res = simulate_scenario(sc, "ideal")
    np.testing.assert_allclose(res.r[:, 0], [0, 0, 0, 0.25, 0.5, 0.75, 1, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(res.w[:, 0], [0] * 8 + [-0.5] * 4)


def test_profiles_from_csv_relative_to_the_scenario_and_carried_inline(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "prof.csv").write_text("time,y,w\n0,0,0\n2,1,0.5\n4,1,-0.5\n")
    extra = "[[simulation.profile]]\nfile = 'data/prof.csv'\ninterpolation = 'INTERP'\n"
    for interp, r_want, w_want in [
        (
            "linear",
            [0, 0.25, 0.5, 0.75, 1, 1, 1, 1, 1, 1, 1, 1],
            [0, 0.125, 0.25, 0.375, 0.5, 0.25, 0, -0.25, -0.5],
        ),
        ("step", [0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1], [0, 0, 0, 0, 0.5, 0.5, 0.5, 0.5, -0.5]),
    ]:
        (tmp_path / "case.toml").write_text(MINI.replace("EXTRA", extra.replace("INTERP", interp)))
        sc = load_scenario(tmp_path / "case.toml")
        res = simulate_scenario(sc, "ideal")
        np.testing.assert_allclose(res.r[:, 0], r_want)
        np.testing.assert_allclose(res.w[:9, 0], w_want)
        # the data travels with the scenario dict (a remote worker has no such file)
        assert "file" not in sc.data["simulation"]["profile"][0]
        monkeypatch.chdir(tmp_path / "data")
        again = simulate_scenario(scenario_from_dict(sc.data), "ideal")
        np.testing.assert_array_equal(again.r, res.r)
        monkeypatch.chdir(tmp_path)


@pytest.mark.parametrize(
    "csv, field",
    [
        ("t,y\n0,1\n", "simulation.profile[0].file"),
        ("time,y\n0,1\n1,x\n", "simulation.profile[0].file"),
        ("time,z\n0,1\n", "simulation.profile[0].table.z"),
        ("time,y\n1,1\n0,1\n", "simulation.profile[0].table.time"),
    ],
)
def test_bad_profiles_are_named(tmp_path: Path, csv: str, field: str) -> None:
    (tmp_path / "p.csv").write_text(csv)
    (tmp_path / "case.toml").write_text(MINI.replace("EXTRA", "[[simulation.profile]]\nfile = 'p.csv'\n"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "case.toml")
    assert str(info.value).startswith(field), str(info.value)
    (tmp_path / "case.toml").write_text(
        MINI.replace("EXTRA", "[[simulation.profile]]\nfile = 'missing.csv'\n")
    )
    with pytest.raises(ScenarioError, match=r"^simulation\.profile\[0\]\.file"):
        load_scenario(tmp_path / "case.toml")


def test_simulate_takes_profiles_and_ramps_directly() -> None:
    from backlash_mpc.sim.simulation import Profile

    model = TransferMatrix([[1.0]], [[2.0]], [[1.0]]).discretize(1.0)
    res = simulate(
        model,
        Valve([0.0], -1, 1),
        MPC(model, MPCSettings(prediction_horizon=5)),
        6,
        setpoint_profiles=[Profile("y1", (0.0, 5.0), (0.0, 1.0))],
        disturbances=[StepChange("u1", at_sample=1, value=0.3, ramp_samples=2)],
    )
    np.testing.assert_allclose(res.r[:, 0], [0, 0.2, 0.4, 0.6, 0.8, 1.0])
    np.testing.assert_allclose(res.input_disturbance[:, 0], [0, 0, 0.15, 0.3, 0.3, 0.3])


# --- the documentation's fragments -----------------------------------------------------------

DOC_BASE = """\
name = "doc"
[plant]
sample_time = 1.0
inputs = ["reflux", "steam"]
outputs = ["xD", "T"]
gain = [[12.8, -18.9], [6.6, -19.4]]
tau = [[16.7, 21.0], [10.9, 14.4]]
delay = [[1.0, 3.0], [7.0, 3.0]]
[plant.disturbances]
names = ["feed"]
gain = [[3.8], [4.9]]
tau = [[14.9], [13.2]]
delay = [[8.0], [3.0]]
[valves]
backlash = [0.0, 0.0]
command_min = [-1.0, -1.0]
command_max = [1.0, 1.0]
[controller]
prediction_horizon = 30
control_horizon = 3
[simulation]
steps = 150
"""


def _merge(base: dict, frag: dict) -> dict:  # type: ignore[type-arg]
    out = dict(base)
    for key, value in frag.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "plant":
            out[key] = _merge(out[key], value)
        elif key == "plant" and "inputs" not in value:  # (a fragment of the plant table)
            out[key] = _merge(out[key], value)
        elif (
            isinstance(value, list)
            and value
            and isinstance(value[0], dict)
            and isinstance(out.get(key), list)
        ):
            out[key] = out[key] + value
        else:
            out[key] = value
    return out


def test_the_plant_model_fragments_of_the_scenario_docs_load_and_run() -> None:
    import re
    import tomllib

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text(encoding="utf-8")
    section = text[text.index("## Plant models") : text.index("## Strategies")]
    blocks = re.findall(r"```toml\n(.*?)```", section, re.S)
    assert len(blocks) >= 7
    base = tomllib.loads(DOC_BASE)
    ran = 0
    for block in blocks:
        frag = tomllib.loads(block)
        if "grid" in frag or "file =" in block:
            continue  # (a study's grid; a file that does not exist here)
        sc = scenario_from_dict(_merge(base, frag))
        simulate_scenario(sc, "standard")
        ran += 1
    assert ran >= 6


def test_the_olr_case_has_the_published_elements() -> None:
    # Ogunnaike, Lemaitre, Morari and Ray (1983): the lead-lag elements, expanded in the file
    sc = load_scenario("olr-column")
    g = sc.plant
    assert g.form == "num/den" and g.input_names == ("reflux", "sidedraw", "steam")
    np.testing.assert_allclose(
        g.gain, [[0.66, -0.61, -0.0049], [1.11, -2.36, -0.01], [-34.68, 46.2, 0.87]], rtol=1e-12
    )
    np.testing.assert_allclose(g.disturbance_gain, [[0.14, -0.0011], [0.53, -0.0032], [-11.54, 0.32]])
    t = np.arange(60.0) - 1.0  # T19 <- steam: 0.87 (11.61 s + 1) e^{-s} / ((3.89 s + 1)(18.8 s + 1))
    a, b, c = 11.61, 3.89, 18.8
    exact = 0.87 * (1 - (b - a) / (b - c) * np.exp(-t / b) - (c - a) / (c - b) * np.exp(-t / c))
    y = TransferMatrix(num=[[g.num[2][2]]], den=[[g.den[2][2]]], delay=1.0).discretize(1.0).step_response(60)
    np.testing.assert_allclose(y[:, 0, 0], np.where(t >= 0, exact, 0.0), atol=1e-12)
    assert sc.backlash[0] > 0 and np.all(sc.backlash[1:] == 0)  # backlash on the reflux valve


def test_the_live_loop_refuses_measured_disturbances_it_cannot_serve() -> None:
    pytest.importorskip("asyncua")
    from backlash_mpc.errors import ValidationError
    from backlash_mpc.workflow.live.client import LiveOptions, LoopClient
    from backlash_mpc.workflow.live.security import Security

    sc = loads_scenario(wb(measured="measured = ['feed']"))
    with pytest.raises(ValidationError, match=r"^plant\.disturbances\.measured:"):
        LoopClient(
            sc,
            scenario_strategy(sc, "standard"),
            LiveOptions("opc.tcp://127.0.0.1:4840", Security(anonymous=True)),
        )
