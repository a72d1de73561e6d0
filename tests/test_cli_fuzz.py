"""A fuzz test of the command line (issue 21): scenario files with one key set to an arbitrary
value and arbitrary ``--out`` targets. Whatever is given, ``simulate`` either succeeds with a
complete output directory or exits with code 2 and one error line, never a traceback, and
leaves nothing in the output's parent."""

from __future__ import annotations

import json
import math
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backlash_mpc.cli import main
from backlash_mpc.workflow.output import MARKER
from plants import WOOD_BERRY_TOML

BASE = (
    'name = "fuzz"\n\n'
    + WOOD_BERRY_TOML
    + """
[controller]
prediction_horizon = 4
control_horizon = 1

[simulation]
steps = 4

[strategies]
run = ["standard"]

[metrics]
"""
)

# Keys whose any value is quick to run (the run length and the horizons stay small).
KEYS = [
    ("", "name"),
    ("", "description"),
    ("plant", "gain"),
    ("plant", "tau"),
    ("plant", "delay"),
    ("plant", "sample_time"),
    ("plant", "inputs"),
    ("valves", "backlash"),
    ("valves", "command_min"),
    ("valves", "initial"),
    ("controller", "move_weight"),
    ("controller", "output_weight"),
    ("controller", "move_max"),
    ("controller", "setpoint"),
    ("controller", "estimator"),
    ("controller", "encoding"),
    ("controller", "unknown_key"),
    ("simulation", "noise_std"),
    ("simulation", "seed"),
    ("strategies", "run"),
    ("metrics", "tail_fraction"),
    ("metrics", "cycle_valves"),
]

scalars = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from(["standard", "miqp", "reflux", "kalman", "tight", ""]),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=3),
    st.lists(st.lists(st.floats(min_value=-1e3, max_value=1e3), max_size=3), max_size=3),
)
outs = st.one_of(
    st.just("out"),
    st.sampled_from(["afile/sub", "/proc/x", "x" * 300, "", ".", "/", "/proc", "..", "sub/../out"]),
    st.text(alphabet="ab./\x00-", min_size=1, max_size=6),
)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)  # (a lone surrogate is invalid TOML: the parser's error)
    return str(v)


def scenario_text(section: str, key: str, value: Any) -> str:
    line = f"{key} = {toml_value(value)}"
    lines = BASE.splitlines()
    start = 0 if not section else lines.index(f"[{section}]") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("[")), len(lines))
    for i in range(start, end):
        if re.match(rf"{re.escape(key)}\s*=", lines[i]):
            lines[i] = line
            break
    else:
        lines.insert(start, line)
    return "\n".join(lines) + "\n"


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(field=st.sampled_from(KEYS), value=values, out=outs)
def test_simulate_exits_cleanly_on_any_input(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    field: tuple[str, str],
    value: Any,
    out: str,
) -> None:
    work = Path(tempfile.mkdtemp(dir=tmp_path))
    (work / "afile").write_text("x", encoding="utf-8")
    scenario = work / "scenario.toml"
    scenario.write_text(scenario_text(*field, value), encoding="utf-8")
    monkeypatch.chdir(work)
    before = {p.name for p in work.iterdir()}
    capsys.readouterr()
    code = main(["simulate", str(scenario), f"--out={out}"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code == 0:
        target = (work / out).resolve()
        assert (target / MARKER).is_file() and (target / "metrics.json").is_file()
        assert {p.name for p in work.iterdir()} <= before | {target.relative_to(work).parts[0]}
        return
    assert code == 2, err
    errors = [line for line in err.splitlines() if line.startswith("backlash-mpc: error: ")]
    assert len(errors) == 1 and err.endswith(errors[0] + "\n"), err
    assert {p.name for p in work.iterdir()} == before  # nothing left in the output's parent
