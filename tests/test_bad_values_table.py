"""Every public constructor and command with a table of bad values (issue 21): each raises
one of the project's error classes (or exits with code 2 and one line) and names the field."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import backlash_mpc as bm
from backlash_mpc.cli import main
from backlash_mpc.errors import BacklashMPCError


def _model() -> bm.LinearModel:
    return bm.TransferMatrix(gain=1.0, tau=5.0, delay=1.0).discretize(1.0)


def _valve() -> bm.Valve:
    return bm.Valve(0.01, -1.0, 1.0)


S = bm.MPCSettings(prediction_horizon=5)

# (what is called, the field the message must start with)
API: list[tuple[str, Callable[[], Any], str]] = [
    ("Valve backlash text", lambda: bm.Valve(backlash="0.1"), "backlash"),
    ("Valve negative backlash", lambda: bm.Valve(backlash=-0.1), "backlash"),
    ("Valve n_inputs zero", lambda: bm.Valve(n_inputs=0), "n_inputs"),
    ("Valve n_inputs float", lambda: bm.Valve(n_inputs=1.5), "n_inputs"),
    ("Valve limits reversed", lambda: bm.Valve(0.0, 1.0, -1.0), "command_max"),
    ("Valve initial NaN", lambda: bm.Valve(0.0, -1.0, 1.0, initial=np.nan), "initial"),
    ("TransferMatrix gain dict", lambda: bm.TransferMatrix(gain={"a": 1}, tau=1.0), "gain"),
    ("TransferMatrix tau negative", lambda: bm.TransferMatrix(gain=1.0, tau=-1.0), "tau"),
    (
        "TransferMatrix ragged delay",
        lambda: bm.TransferMatrix(gain=[[1, 2]], tau=1.0, delay=[[1], [2, 3]]),
        "delay",
    ),
    (
        "TransferMatrix sample time",
        lambda: bm.TransferMatrix(gain=1.0, tau=1.0).discretize(-1.0),
        "sample_time",
    ),
    ("LinearModel ragged A", lambda: bm.LinearModel([[1, 2], [3]], [[1], [1]], [[1, 0]], 1.0), "A"),
    ("MPC model text", lambda: bm.MPC("model", S), "model"),
    ("MPC settings dict", lambda: bm.MPC(_model(), {"prediction_horizon": 5}), "settings"),
    (
        "MPC horizon zero",
        lambda: bm.MPC(_model(), bm.MPCSettings(prediction_horizon=0)),
        "prediction_horizon",
    ),
    (
        "MPC horizon huge",
        lambda: bm.MPC(_model(), bm.MPCSettings(prediction_horizon=10**7)),
        "prediction_horizon",
    ),
    ("MPC move weight NaN", lambda: bm.MPC(_model(), bm.MPCSettings(move_weight=np.nan)), "move_weight"),
    ("MPC unknown keyword", lambda: bm.MPC(_model(), S, horizon=3), "horizon"),
    (
        "MIQPMPC settings dict",
        lambda: bm.MIQPMPC(_model(), {"prediction_horizon": 5}, valve=_valve()),
        "settings",
    ),
    (
        "HybridMPC settings dict",
        lambda: bm.HybridMPC(_model(), {"prediction_horizon": 5}, valve=_valve()),
        "settings",
    ),
    ("simulate steps 10**15", lambda: bm.simulate(_model(), _valve(), bm.MPC(_model(), S), 10**15), "steps"),
    ("simulate steps text", lambda: bm.simulate(_model(), _valve(), bm.MPC(_model(), S), "10"), "steps"),
    (
        "simulate noise negative",
        lambda: bm.simulate(_model(), _valve(), bm.MPC(_model(), S), 5, noise_std=-1),
        "noise_std",
    ),
    ("simulate valve text", lambda: bm.simulate(_model(), "valve", bm.MPC(_model(), S), 5), "valve"),
    ("build_strategy unknown", lambda: bm.build_strategy("pid", bm.Plant(_model(), _valve()), S), "strategy"),
    (
        "build_strategy option",
        lambda: bm.build_strategy("miqp", bm.Plant(_model(), _valve()), S, horizon=2),
        "horizon",
    ),
    ("Plant valve text", lambda: bm.Plant(_model(), "valve"), "valve"),
    ("BacklashInverse negative", lambda: bm.BacklashInverse(-0.1, -1.0, 1.0), "backlash"),
]


@pytest.mark.parametrize(("label", "call", "field"), API, ids=[a[0] for a in API])
def test_the_api_names_the_field(label: str, call: Callable[[], Any], field: str) -> None:
    with pytest.raises(BacklashMPCError) as info:
        call()
    assert isinstance(info.value, ValueError | TypeError)
    assert str(info.value).startswith(field), str(info.value)
    assert "np.float64" not in str(info.value)


def _control(*args: str) -> list[str]:
    """``control`` against a port nobody listens on (each case is refused before connecting)."""
    given = [*args, *(["--out", "OUT"] if "--out" not in args else [])]
    return ["control", "wood-berry-e1", "--endpoint", "opc.tcp://127.0.0.1:1", "--allow-anonymous", *given]


COMMANDS = [
    (["simulate", "no-such-case", "--out", "OUT"], "no-such-case: expected an existing file"),
    (["simulate", "wood-berry-e1", "--out", "/proc/x"], "--out /proc/x"),
    (["reproduce", "--quick", "--out", "/proc/x"], "--out /proc/x"),
    (["sweep", "stiction", "--metric", "nope", "--out", "OUT"], "--metric: expected one of"),
    (["sweep", "stiction", "--max-runs", "-1", "--out", "OUT"], "--max-runs: expected"),
    (["sweep", "stiction", "--scheduler", "nowhere", "--out", "OUT"], "--scheduler: expected"),
    (["identify", "wood-berry-e1", "no-such.csv", "--out", "OUT"], "no-such.csv: expected a readable"),
    (["bench", "--quick", "--out", "/proc/x"], "--out /proc/x"),
    (
        ["serve-plant", "wood-berry-e1", "--endpoint", "http://x:1", "--lockstep", "--allow-anonymous"],
        "--endpoint: expected",
    ),
    (
        [
            "serve-plant",
            "wood-berry-e1",
            "--endpoint",
            "opc.tcp://127.0.0.1:4840",
            "--speed",
            "-1",
            "--allow-anonymous",
        ],
        "--speed: expected",
    ),
    (_control("--strategy", "pid"), "strategy"),
    (_control("--strategy", "standard", "--steps", "0"), "--steps: expected"),
    (_control("--strategy", "standard", "--out", "/proc/x"), "--out /proc/x"),
]


@pytest.mark.parametrize(
    ("argv", "start"), COMMANDS, ids=[" ".join(c[0][:2]) + f" {i}" for i, c in enumerate(COMMANDS)]
)
def test_every_command_names_the_field(
    tmp_path: Any, capsys: pytest.CaptureFixture[str], argv: list[str], start: str
) -> None:
    out = tmp_path / "out"
    argv = [str(out) if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"backlash-mpc: error: {start}"), err
    assert not out.exists()
