"""Issue 21's bad-input campaign, case by case: each gives one line naming the field (exit
code 2 on the command line, the project's error classes in the API), before anything is
allocated or created."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backlash_mpc.cli import main
from backlash_mpc.control.mpc import MPC, MPCSettings
from backlash_mpc.errors import BacklashMPCError, ValidationError, ValidationTypeError
from backlash_mpc.plant.transfer import TransferMatrix
from backlash_mpc.plant.valves import Valve
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import ScenarioError, load_scenario, loads_scenario
from backlash_mpc.workflow.study import loads_study
from plants import TINY_TOML

TINY = TINY_TOML


def _cli_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


# --- files --------------------------------------------------------------------------------------


def test_a_toml_file_nested_100000_deep_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n", encoding="utf-8")
    err = _cli_error(capsys, ["simulate", str(deep), "--out", str(tmp_path / "out")])
    assert "nested at most 32 deep" in err
    table = tmp_path / "tables.toml"
    table.write_text("x = " + "{a = " * 60 + "1" + "}" * 60 + "\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="nested at most 32 deep"):
        load_scenario(table)


def test_a_byte_order_mark_is_read_alike_in_toml_and_csv(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + TINY.encode())
    assert load_scenario(path).name == "tiny"  # was: "expected valid TOML"


def test_special_files_are_not_read(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _cli_error(capsys, ["simulate", "/dev/zero", "--out", str(tmp_path / "out")])
    assert "/dev/zero: expected a readable UTF-8 scenario file (a regular file), got a device" in err
    err = _cli_error(capsys, ["simulate", str(tmp_path), "--out", str(tmp_path / "out")])
    assert "(a regular file), got a directory" in err
    sc = tmp_path / "profiled.toml"
    text = TINY.replace("[strategies]", '[[simulation.profile]]\nfile = "/dev/zero"\n\n[strategies]')
    sc.write_text(text, encoding="utf-8")
    err = _cli_error(capsys, ["simulate", str(sc), "--out", str(tmp_path / "out")])
    assert "simulation.profile[0].file" in err and "(a regular file), got a device" in err
    err = _cli_error(capsys, ["identify", "wood-berry-e1", "/dev/zero", "--out", str(tmp_path / "o")])
    assert "/dev/zero: expected a readable UTF-8 CSV file (a regular file), got a device" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "o").exists()


def test_a_column_named_twice_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data.csv"
    rows = ["time,c.reflux,c.steam,c.steam,y.xD,y.xB"] + [f"{k},0,0.{k},0.9,0,0" for k in range(30)]
    data.write_text("\n".join(rows) + "\n", encoding="utf-8")
    err = _cli_error(capsys, ["identify", "wood-berry-e1", str(data), "--out", str(tmp_path / "o")])
    assert f"{data}: expected a CSV file naming each column once, got column 'c.steam' twice" in err


# --- runaways -----------------------------------------------------------------------------------


def test_the_api_caps_steps_before_allocating() -> None:
    model = TransferMatrix(gain=1.0, tau=5.0, delay=1.0).discretize(1.0)
    ctrl = MPC(model, MPCSettings(prediction_horizon=5))
    for steps in (10**15, 10_000_001):
        with pytest.raises(ValidationError, match=r"^steps: expected a whole number <= 10000000"):
            simulate(model, Valve(0.0, -1.0, 1.0), ctrl, steps)


def test_serve_plant_caps_steps(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["serve-plant", "wood-berry-e1", "--endpoint", "opc.tcp://127.0.0.1:4999", "--lockstep"]
    err = _cli_error(capsys, [*argv, "--allow-anonymous", "--steps", "1000000000"])
    assert "--steps: expected a whole number" in err and "<= 10000000" in err


def test_a_sweep_too_large_is_refused_with_the_count_and_how_to_raise_the_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    study = tmp_path / "huge.toml"
    values = ", ".join(str(0.001 * i) for i in range(1000))
    study.write_text(
        f'name = "huge"\nbase = "wood-berry-e1"\n[grid]\n"valves.backlash[1]" = [{values}]\n'
        f'"controller.move_weight[0]" = [{values}]\n',
        encoding="utf-8",
    )
    err = _cli_error(capsys, ["sweep", str(study), "--out", str(tmp_path / "out")])
    assert "at most 20,000 runs" in err and "--run-limit N" in err and "got 1000000" in err
    assert not (tmp_path / "out").exists()


def test_a_ratio_of_a_zero_reference_is_refused() -> None:
    ratio = '"strategies.backlash_estimate[0] / valves.backlash[0]" = [0.5, 1.0]'
    text = f'name = "r"\nbase = "wood-berry-e1"\n[grid]\n{ratio}\n'
    with pytest.raises(ScenarioError, match=r"a ratio of a non-zero reference \(valves.backlash\[0\] is 0"):
        loads_study(text)


# --- the scheduler, the endpoint, the server's bind ---------------------------------------------


def test_a_scheduler_address_dask_cannot_use_is_refused_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for bad in ("http://127.0.0.1:1", "127.0.0.1", "tcp://host:99999"):
        err = _cli_error(capsys, ["sweep", "stiction", "--scheduler", bad, "--out", str(tmp_path / "out")])
        assert f"--scheduler: expected a Dask scheduler address tcp://HOST:PORT, got {bad!r}" in err
    assert not (tmp_path / "out").exists()


def test_an_unclosed_ipv6_endpoint_is_the_endpoints_error(capsys: pytest.CaptureFixture[str]) -> None:
    err = _cli_error(
        capsys,
        ["serve-plant", "wood-berry-e1", "--endpoint", "opc.tcp://[::1", "--lockstep", "--allow-anonymous"],
    )
    assert "--endpoint: expected an opc.tcp://HOST:PORT URL" in err


def test_a_port_in_use_is_the_endpoints_error() -> None:
    """In a process of its own: asyncua's logging of the failed bind must not reach stderr."""
    pytest.importorskip("asyncua")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        argv = ["serve-plant", "wood-berry-e1", "--endpoint", f"opc.tcp://127.0.0.1:{port}", "--lockstep"]
        cmd = [sys.executable, "-m", "backlash_mpc.cli", *argv, "--allow-anonymous"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, (
        done.stderr
    )
    assert done.stderr.startswith(
        "backlash-mpc: error: --endpoint: expected an address and port to listen on"
    )
    assert str(port) in done.stderr


# --- the Python API ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "cls", "field"),
    [
        (lambda: Valve(n_inputs=-3), ValidationError, "n_inputs"),
        (lambda: Valve(n_inputs="2"), ValidationTypeError, "n_inputs"),
        (lambda: Valve(backlash=[[0.1]]), ValidationError, "backlash"),
        (
            lambda: Valve(backlash=[0.1, None], command_min=-1, command_max=1),
            ValidationTypeError,
            "backlash[1]",
        ),
        (lambda: TransferMatrix(gain=[[1, 2], [3, 4]], tau=[[1, 2], [3]]), ValidationTypeError, "tau"),
        (lambda: TransferMatrix(gain=[[1, 2], [3]], tau=1.0), ValidationTypeError, "gain"),
        (
            lambda: MPC(
                TransferMatrix(gain=1.0, tau=5.0, delay=1.0).discretize(1.0), {"prediction_horizon": 5}
            ),
            ValidationTypeError,
            "settings",
        ),
    ],
    ids=[
        "n-inputs-negative",
        "n-inputs-text",
        "backlash-2d",
        "none-in-list",
        "ragged-tau",
        "ragged-gain",
        "dict-settings",
    ],
)
def test_the_api_raises_the_projects_errors_naming_the_field(make: object, cls: type, field: str) -> None:
    with pytest.raises(cls) as info:
        make()  # type: ignore[operator]
    assert isinstance(info.value, BacklashMPCError)
    assert str(info.value).startswith(f"{field}: expected")


def test_messages_show_plain_numbers() -> None:
    model = TransferMatrix(gain=1.0, tau=5.0, delay=1.0).discretize(1.0)
    ctrl = MPC(model, MPCSettings(prediction_horizon=5))
    with pytest.raises(ValidationError) as info:
        simulate(model, Valve(0.0, -1.0, 1.0), ctrl, np.float64(math.nan))
    assert str(info.value) == "steps: expected a whole number, got nan"  # not np.float64(nan)
    with pytest.raises(ValidationTypeError, match=r"backlash\[0\]: expected a number, got None"):
        Valve(backlash=[None, 0.1], command_min=-1, command_max=1)


def test_loads_scenario_refuses_what_it_cannot_parse() -> None:
    with pytest.raises(ScenarioError):
        loads_scenario("x = [" * 5000)


# --- nonsense -------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", ["a\x00b", "two\nlines", "abc\u202edcba", "bell\x07", "esc\x1b[31m"])
def test_control_characters_in_a_name_are_refused_and_shown_escaped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str
) -> None:
    path = tmp_path / "named.toml"
    path.write_text(TINY.replace('name = "tiny"', "name = " + json.dumps(bad)), encoding="utf-8")
    err = _cli_error(capsys, ["simulate", str(path), "--out", str(tmp_path / "out")])
    assert err.startswith("backlash-mpc: error: name: expected text without control or formatting characters")
    assert err.isprintable() is False and err[:-1].isprintable()  # only the final newline
    assert not (tmp_path / "out").exists()


def test_a_description_keeps_its_line_breaks() -> None:
    sc = loads_scenario(TINY.replace('name = "tiny"', 'name = "tiny"\ndescription = "one\\ntwo\\tthree"'))
    assert sc.description == "one\ntwo\tthree"


def test_a_run_in_which_every_step_falls_back_is_not_reported_as_normal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "huge.toml"
    path.write_text(
        TINY.replace("gain = [[12.8, -18.9], [6.6, -19.4]]", "gain = [[1e308, -18.9], [6.6, -19.4]]")
    )
    assert main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err  # (after the progress lines: stderr is no terminal here)
    assert "Traceback" not in err
    assert err.splitlines()[-1].startswith(
        "backlash-mpc: error: strategy standard: every one of the 6 steps fell back"
    )
    assert not (tmp_path / "out").exists()
