"""One schema for scenario files (issue 20, item 5): defaults declared once, the strategy
registry as the only strategy list, every strategy option settable from a file."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backlash_mpc.control.mpc import MPCSettings
from backlash_mpc.workflow import strategies as strategies_module
from backlash_mpc.workflow.runner import run_scenario, scenario_strategy
from backlash_mpc.workflow.scenario import KNOWN_STRATEGIES, Scenario, ScenarioError, loads_scenario
from backlash_mpc.workflow.scenario_schema import TABLES, file_default
from backlash_mpc.workflow.strategies import STRATEGIES, Strategy, build_standard
from plants import WOOD_BERRY_TOML

BASE = (
    'name = "schema"\n\n'
    + WOOD_BERRY_TOML
    + """
[controller]
prediction_horizon = 8
control_horizon = 3
move_max = [0.1, 0.1]

[simulation]
steps = 5

[strategies]
run = RUN
"""
)


def _scenario(run: str = '["standard", "miqp"]', extra: str = "") -> Scenario:
    return loads_scenario(BASE.replace("RUN", run) + extra)


def test_a_strategy_option_is_set_from_the_file() -> None:
    sc = _scenario(extra="\n[strategies.miqp]\nbinary_horizon = 2\n")
    assert sc.strategy_options == {"miqp": {"binary_horizon": 2}}
    ctrl = scenario_strategy(sc, "miqp").controller
    assert ctrl.binary_horizon == 2 and ctrl.M == 3
    assert scenario_strategy(_scenario(), "miqp").controller.binary_horizon == 3  # default: M


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("binary_horizon = 0", r"^strategies\.miqp\.binary_horizon: expected a whole number >= 1, got 0"),
        ("binary_horizon = 4", r"^strategies\.miqp\.binary_horizon: expected a whole number <= 3, got 4"),
        ("binary_horizon = 1.5", r"^strategies\.miqp\.binary_horizon: expected a whole number, got 1\.5"),
        ('encoding = "fast"', r"^strategies\.miqp\.encoding: expected one of 'tight', 'paper'"),
        (
            "backlash_estimate = [0.0, -1.0]",
            r"^strategies\.miqp\.backlash_estimate\[1\]: expected a value >= 0",
        ),
        (
            "move_penalty = 'command'",
            r"^strategies\.miqp\.move_penalty: expected a known key; known: backlash_estimate, binary_h",
        ),
    ],
)
def test_a_strategy_option_is_checked_with_its_path(table: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        _scenario(extra=f"\n[strategies.miqp]\n{table}\n")


def test_a_strategys_own_option_replaces_the_shared_one() -> None:
    text = BASE.replace("RUN", '["miqp"]').replace(
        "move_max = [0.1, 0.1]", 'move_max = [0.1, 0.1]\nencoding = "tight"'
    )
    shared = loads_scenario(text)
    own = loads_scenario(text + '\n[strategies.miqp]\nencoding = "paper"\n')
    assert scenario_strategy(shared, "miqp").controller.encoding == "tight"
    assert scenario_strategy(own, "miqp").controller.encoding == "paper"


def test_a_registered_strategy_is_accepted_in_a_file_with_its_options(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: dict[str, Any] = {}

    def build_scaled(plant: Any, model: Any, settings: MPCSettings, *, weight_scale: float = 1.0) -> Strategy:
        seen["weight_scale"] = weight_scale
        s = settings.replace(move_weight=np.asarray(settings.move_weight) * weight_scale)
        base = build_standard(plant, model, s)
        return Strategy("scaled", base.controller, base.plant, base.info)

    monkeypatch.setitem(STRATEGIES, "scaled", build_scaled)
    sc = _scenario('["standard", "scaled"]', "\n[strategies.scaled]\nweight_scale = 3.0\n")
    run = run_scenario(sc)
    assert set(run.results) == {"standard", "scaled"} and seen == {"weight_scale": 3.0}
    assert run.metrics["scaled"]["move_weight"]["reflux"] == pytest.approx(0.3)
    with pytest.raises(ScenarioError, match=r"^strategies\.scaled\.gain: expected a known key"):
        _scenario('["scaled"]', "\n[strategies.scaled]\ngain = 3.0\n")
    monkeypatch.delitem(STRATEGIES, "scaled")
    with pytest.raises(ScenarioError, match=r"^strategies\.run\[1\]: expected one of ideal, standard"):
        _scenario('["standard", "scaled"]')


def test_the_registry_is_the_strategy_list() -> None:
    assert KNOWN_STRATEGIES == tuple(strategies_module.STRATEGIES)[: len(KNOWN_STRATEGIES)]
    assert set(KNOWN_STRATEGIES) == {"ideal", "standard", "retuned", "inverse", "miqp", "hybrid"}


def test_defaults_are_declared_once() -> None:
    """A controller key's default is MPCSettings' own, a strategy option's its builder's;
    the Scenario's metrics fields take the schema's: none is repeated."""
    params = inspect.signature(MPCSettings).parameters
    sc = _scenario()
    for key in ("move_weight", "output_weight", "irv_weight", "irv", "setpoint"):
        assert file_default(f"controller.{key}") == params[key].default
        assert np.all(np.asarray(getattr(sc.settings, key)) == params[key].default)
    assert (
        sc.settings.estimator == params["estimator"].default
        and sc.settings.terminal == params["terminal"].default
    )
    assert sc.encoding == inspect.signature(STRATEGIES["miqp"]).parameters["encoding"].default
    assert sc.move_penalty == inspect.signature(STRATEGIES["hybrid"]).parameters["move_penalty"].default
    for key in ("tail_fraction", "cycle_window", "reversal_deadband"):
        assert (
            getattr(sc, key) == Scenario.__dataclass_fields__[key].default == file_default(f"metrics.{key}")
        )
    assert set(TABLES) == {"valves", "controller", "simulation", "strategies", "metrics"}


def test_the_shipped_cases_load_unchanged(tmp_path: Path) -> None:
    from backlash_mpc.workflow.scenario import case_names, load_scenario

    for name in case_names():
        sc = load_scenario(name)
        assert sc.strategy_options == {}
        assert sc.name and sc.steps >= 1


def test_a_registered_builders_own_check_names_the_files_path(monkeypatch: pytest.MonkeyPatch) -> None:
    from backlash_mpc._validation import as_scalar

    def build_checked(
        plant: Any, model: Any, settings: MPCSettings, *, weight_scale: float = 1.0
    ) -> Strategy:
        as_scalar("weight_scale", weight_scale, minimum=0.0, strict_minimum=True)
        return build_standard(plant, model, settings)

    monkeypatch.setitem(STRATEGIES, "checked", build_checked)
    sc = _scenario('["checked"]', "\n[strategies.checked]\nweight_scale = -1.0\n")
    with pytest.raises(
        ScenarioError, match=r"^strategies\.checked\.weight_scale: expected a value > 0, got -1"
    ):
        scenario_strategy(sc, "checked")
