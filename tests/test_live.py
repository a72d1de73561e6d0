"""The live loop over OPC UA (workflow/live): equivalence with ``simulate`` in lockstep,
faults, security and the two commands. Every server is started here on 127.0.0.1 with
a free port and stopped here."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backlash_mpc.cli import main
from backlash_mpc.control.base import StepResult
from backlash_mpc.errors import ValidationError
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim import metrics as mt
from backlash_mpc.workflow.live.client import (
    BAD_MEASUREMENT,
    COMMS_LOST,
    DEADLINE_MISSED,
    LiveError,
    LiveOptions,
    LiveRun,
    LoopClient,
)
from backlash_mpc.workflow.live.command import live_scenario_run, live_strategy
from backlash_mpc.workflow.live.nodes import default_node_map, node_map_from_dict
from backlash_mpc.workflow.live.security import PASSWORD_ENV, Security, parse_endpoint, security_from_args
from backlash_mpc.workflow.live.server import PlantServer
from backlash_mpc.workflow.output import MARKER
from backlash_mpc.workflow.runner import simulate_scenario
from backlash_mpc.workflow.scenario import Scenario, loads_scenario
from backlash_mpc.workflow.strategies import Strategy
from plants import WOOD_BERRY_TOML

# Wood–Berry with backlash on the steam valve, noise, a feed step and a setpoint change.
TEXT = (
    """\
name = "live"
description = "Wood-Berry for the live-loop tests."

"""
    + WOOD_BERRY_TOML
    + """

[controller]
prediction_horizon = 10
control_horizon = 2
move_weight = [0.5, 0.5]
move_max = [0.1, 0.1]

[simulation]
steps = STEPS
noise_std = [NOISE, NOISE]
seed = 11

[[simulation.disturbance]]
channel = "feed"
time = 2
value = 0.05

[[simulation.setpoint_change]]
output = "xD"
time = 4
value = 0.1

[strategies]
run = ["ideal", "standard", "inverse", "miqp"]
"""
)

#: every test here is bounded in time (a live loop that hangs fails instead)
pytestmark = pytest.mark.timeout(120)

ANON = Security(anonymous=True)
TIMING = {"solve_time_median_s", "solve_time_p95_s", "solve_time_max_s"}


def scenario(steps: int = 60, noise: float = 0.002) -> Scenario:
    return loads_scenario(TEXT.replace("STEPS", str(steps)).replace("NOISE", repr(noise)))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def url() -> str:
    return f"opc.tcp://127.0.0.1:{free_port()}"


async def with_server(server: PlantServer, body: Callable[[PlantServer], Any], start: bool = True) -> Any:
    """Start ``server`` (and its run), await ``body(server)``, stop both."""
    if start:
        await server.start()
    task = asyncio.create_task(server.run())
    try:
        return await body(server)
    finally:
        task.cancel()
        await server.stop()


def client(sc: Scenario, endpoint: str, name: str = "standard", **kw: Any) -> LoopClient:
    kw.setdefault("security", ANON)
    kw.setdefault("connect_timeout", 5.0)
    return LoopClient(sc, live_strategy(sc, name), LiveOptions(endpoint, **kw))


def lockstep_run(sc: Scenario, name: str, tamper: Any = None, **kw: Any) -> LiveRun:
    endpoint = url()

    async def body(_: PlantServer) -> LiveRun:
        return await client(sc, endpoint, name, lockstep=True, **kw).run()

    return asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True, tamper=tamper), body))


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in TIMING and k != "live"}


def assert_close(a: Any, b: Any, path: str = "") -> None:
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            assert_close(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, abs=1e-9, rel=0), path
    else:
        assert a == b, path


# --- equivalence ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["standard", "inverse", "miqp"])
def test_lockstep_run_gives_the_offline_result(name: str) -> None:
    sc = scenario()
    live = lockstep_run(sc, name)
    offline = simulate_scenario(sc, name)
    res = live.result
    assert res.steps == sc.steps and live.stats["samples"] == sc.steps
    for sig in ("y", "y_measured", "r", "u", "c", "v"):
        np.testing.assert_array_equal(getattr(res, sig), getattr(offline, sig), err_msg=sig)
    assert list(res.status) == list(offline.status)
    run = live_scenario_run(sc, live)
    mine = run.metrics[name]
    ref = mt.summary(offline)
    ref["move_weight"] = dict(zip(sc.input_names, offline.info["move_weight"], strict=True))
    assert_close(comparable(mine), comparable(ref))
    assert mine["live"]["comms_lost"] == mine["live"]["deadline_missed"] == 0


def test_a_controller_that_reads_the_positions_gets_them_over_opc_ua() -> None:
    """The hybrid MPC with measured positions: v(k−1) read from v.NAME, as simulate passes it."""
    text = TEXT.replace("STEPS", "40").replace("NOISE", "0.002")
    sc = loads_scenario(
        text.replace("move_max = [0.1, 0.1]", "move_max = [0.1, 0.1]\nmeasured_position = true")
    )
    strategy = live_strategy(sc, "hybrid")
    assert strategy.controller.uses_position
    live = lockstep_run(sc, "hybrid")
    offline = simulate_scenario(sc, "hybrid")
    np.testing.assert_array_equal(live.result.c, offline.c)
    np.testing.assert_array_equal(live.result.v, offline.v)


def test_a_hybrid_that_estimates_its_valve_state_runs_on_the_live_outputs_alone() -> None:
    """valve_state = "estimated" with d-hat half the steam valve's band: no positions are read
    over OPC UA (the estimate comes from the live commands and outputs), and the loop is the
    one simulate runs."""
    text = TEXT.replace("STEPS", "60").replace("NOISE", "0.002")
    text = text.replace("move_max = [0.1, 0.1]", 'move_max = [0.1, 0.1]\nvalve_state = "estimated"')
    sc = loads_scenario(text.replace("[strategies]\n", "[strategies]\nbacklash_estimate = [0.0, 0.0125]\n"))
    strategy = live_strategy(sc, "hybrid")
    assert not strategy.controller.uses_position
    live = lockstep_run(sc, "hybrid")
    offline = simulate_scenario(sc, "hybrid")
    np.testing.assert_array_equal(live.result.c, offline.c)
    assert offline.info["valve_state_estimate"]["backlash_initial"] == [0.0, 0.0125]


def test_an_identified_backlash_estimate_is_the_one_simulate_uses() -> None:
    """A scenario with strategies.identify: d-hat from the simulated standard loop, as the
    runner identifies it, and the same MIQP run through OPC UA."""
    from backlash_mpc.workflow.runner import run_scenario
    from backlash_mpc.workflow.scenario import load_scenario

    sc = load_scenario("wood-berry-stiction")
    assert sc.identify != "none"
    sc = dataclasses.replace(sc, steps=250)
    live = lockstep_run(sc, "miqp")
    offline = run_scenario(sc, ["miqp"])
    np.testing.assert_array_equal(live.result.c, offline.results["miqp"].c)
    mine = live_scenario_run(sc, live).metrics["miqp"]
    assert mine["identified"] == offline.metrics["miqp"]["identified"]


def test_the_commands_serve_and_control_give_simulate_s_metrics(tmp_path: Path) -> None:
    sc_file = tmp_path / "live.toml"
    sc_file.write_text(TEXT.replace("STEPS", "40").replace("NOISE", "0.002"), encoding="utf-8")
    endpoint = url()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "backlash_mpc.cli",
            "serve-plant",
            str(sc_file),
            "--endpoint",
            endpoint,
            "--lockstep",
            "--allow-anonymous",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(),
    )
    try:
        out = tmp_path / "live"
        code = main(
            [
                "control",
                str(sc_file),
                "--strategy",
                "miqp",
                "--endpoint",
                endpoint,
                "--lockstep",
                "--allow-anonymous",
                "--out",
                str(out),
                "--connect-timeout",
                "30",
            ]
        )
        assert code == 0
    finally:
        server.send_signal(signal.SIGINT)
        text = server.communicate(timeout=20)[0]
    assert "serving live on" in text
    assert sorted(p.name for p in out.iterdir()) == [
        MARKER,
        "metrics.json",
        "report.md",
        "trajectories-paper.png",  # the scenario has a backlash valve
        "trajectories.csv",
        "trajectories.png",
    ]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    offline = simulate_scenario(loads_scenario(sc_file.read_text(encoding="utf-8")), "miqp")
    ref = json.loads(json.dumps(mt.summary(offline)))
    assert_close(
        {k: v for k, v in comparable(doc["strategies"]["miqp"]).items() if k != "move_weight"},
        comparable(ref),
    )
    assert "## Live loop" in (out / "report.md").read_text(encoding="utf-8")
    rows = (out / "trajectories.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == 41 and rows[0].startswith("strategy,k,time,y.xD")


# --- what the client refuses -------------------------------------------------------------------


def test_ideal_is_refused_against_a_plant_with_backlash() -> None:
    with pytest.raises(LiveError, match=r"'ideal' needs plant valves with backlash \[0.0, 0.0\].*steam"):
        lockstep_run(scenario(10), "ideal")


def test_ideal_is_refused_against_a_plant_with_stiction() -> None:
    text = TEXT.replace("STEPS", "10").replace("NOISE", "0.0")
    sticky = text.replace(
        "backlash = [0.0, 0.025]",
        "backlash = [0.0, 0.0]\nstiction_static = [0.0, 0.03]\nstiction_dynamic = [0.0, 0.01]",
    )
    sc = loads_scenario(sticky)
    with pytest.raises(LiveError, match=r"'ideal' needs plant valves with stiction_static \[0.0, 0.0\]"):
        lockstep_run(sc, "ideal")
    live = lockstep_run(sc, "standard")  # the plant's own valves: it runs, as simulate does
    np.testing.assert_array_equal(live.result.v, simulate_scenario(sc, "standard").v)


def test_the_mode_must_match_the_server_s() -> None:
    sc, endpoint = scenario(10), url()

    async def body(_: PlantServer) -> None:
        await client(sc, endpoint).run()  # real-time client, lockstep server

    with pytest.raises(LiveError, match="lockstep: pass --lockstep"):
        asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))


def test_the_first_connection_is_retried_then_given_up() -> None:
    sc, endpoint = scenario(20), url()

    async def late_server() -> LiveRun:
        c = client(sc, endpoint, lockstep=True)
        run = asyncio.create_task(c.run())
        await asyncio.sleep(0.6)  # the client is already trying
        return await with_server(PlantServer(sc, endpoint, ANON, lockstep=True), lambda _: run)

    live = asyncio.run(late_server())
    assert live.stats["connect_attempts"] > 1 and live.stats["samples"] == 20
    started = time.monotonic()
    with pytest.raises(LiveError, match="could not connect within 0.5 s"):
        asyncio.run(client(sc, url(), lockstep=True, connect_timeout=0.5).run())
    assert time.monotonic() - started < 5


# --- faults ------------------------------------------------------------------------------------


def test_lockstep_outage_resumes_without_losing_a_sample() -> None:
    sc, endpoint = scenario(50), url()

    async def body(server: PlantServer) -> LiveRun:
        c = client(sc, endpoint, lockstep=True, backoff_first=0.02, backoff_max=0.1)
        run = asyncio.create_task(c.run())
        while server.sim.k < 20:
            await asyncio.sleep(0.002)
        await server.stop()
        await asyncio.sleep(0.3)
        await server.start()
        return await run

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))
    assert live.stats["reconnects"] >= 1 and live.stats["outages"][0]["sample"] >= 20
    offline = simulate_scenario(sc, "standard")
    np.testing.assert_array_equal(live.result.c, offline.c)  # the plant waited: nothing lost
    np.testing.assert_array_equal(live.result.y, offline.y)


def test_a_write_whose_answer_is_lost_is_checked_and_made_again() -> None:
    """Lockstep: sample 20's write reaches the server but its answer is lost; sample 30's is
    lost on the way. The client reconnects, sees whether the plant advanced, writes again
    where it did not, and the run stays equal to simulate."""
    from backlash_mpc.workflow.live.client import CommsLost

    sc, endpoint = scenario(40), url()

    async def body(_: PlantServer) -> LiveRun:
        c = client(sc, endpoint, lockstep=True, backoff_first=0.02)
        write, calls = c._write, {"n": 0}

        async def flaky(names: list[str], values: list[Any]) -> None:
            calls["n"] += 1
            if calls["n"] == 21:  # sample 20: written, answer lost
                await write(names, values)
                raise CommsLost("answer lost")
            if calls["n"] == 31:  # sample 30: lost before it arrived
                raise CommsLost("request lost")
            await write(names, values)

        c._write = flaky  # type: ignore[method-assign]
        return await c.run()

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))
    assert [o["sample"] for o in live.stats["outages"]] == [20, 30]
    assert live.stats["rewritten_commands"] == 1 and live.stats[COMMS_LOST] == 0
    offline = simulate_scenario(sc, "standard")
    np.testing.assert_array_equal(live.result.c, offline.c)
    np.testing.assert_array_equal(live.result.v, offline.v)


def test_real_time_outage_holds_reports_comms_lost_and_resumes() -> None:
    sc, endpoint = scenario(90, noise=0.0), url()
    speed = 50.0

    async def body(server: PlantServer) -> tuple[LiveRun, int, int]:
        c = client(sc, endpoint, backoff_first=0.02, backoff_max=0.1)
        run = asyncio.create_task(c.run())
        while server.sim.k < 25:
            await asyncio.sleep(0.005)
        await server.stop()
        down = server.sim.k
        await asyncio.sleep(0.4)  # the plant runs on, ~20 samples
        up = server.sim.k
        await server.start()
        return await run, down, up

    server = PlantServer(sc, endpoint, ANON, speed=speed)
    live, down, up = asyncio.run(with_server(server, body))
    res, st = live.result, live.stats
    status = np.asarray(res.status)
    lost = np.flatnonzero(status == COMMS_LOST) + st["first_sample"]  # (as the server counts)
    assert st["reconnects"] == 1 and st[COMMS_LOST] == len(lost) >= up - down - 2
    assert lost.min() >= down - 2 and lost.max() <= up + 10  # (+ reconnecting, about 0.1 s)
    lost -= st["first_sample"]
    # the gap: no measurement, the last command held throughout
    assert np.all(np.isnan(res.y[lost[1:]]))
    before = lost.min() - 1
    np.testing.assert_array_equal(res.c[lost], np.tile(res.c[before], (len(lost), 1)))
    # and the loop resumed: the samples after the gap were measured and controlled
    after = np.arange(lost.max() + 1, res.steps)
    measured = np.all(np.isfinite(res.y[after]), axis=1)  # (a busy machine may miss a deadline)
    assert len(after) > 20 and measured.mean() > 0.8 and not np.any(status[after] == COMMS_LOST)
    run = live_scenario_run(sc, live)
    assert run.metrics["standard"]["live"]["samples_in_metrics"] < res.steps


def test_a_restarted_plant_ends_the_run_with_what_was_recorded() -> None:
    """The server process goes and a fresh one (sample 0) comes up on the same port: the
    client does not carry on against a plant in another state."""
    sc, endpoint = scenario(40), url()

    async def body(server: PlantServer) -> LiveRun:
        run = asyncio.create_task(client(sc, endpoint, lockstep=True, backoff_first=0.02).run())
        while server.sim.k < 15:
            await asyncio.sleep(0.002)
        await server.stop()
        async with PlantServer(sc, endpoint, ANON, lockstep=True):
            return await run

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))
    assert "another run" in live.stats["plant_restarted"]
    assert 15 <= live.stats["samples"] < 40
    offline = simulate_scenario(sc, "standard")
    n = live.stats["samples"] - 1  # (the last one's command may not have reached the first plant)
    np.testing.assert_array_equal(live.result.c[:n], offline.c[:n])
    run = live_scenario_run(sc, live)
    assert run.metrics["standard"]["live"]["plant_restarted"]


def test_stale_and_non_finite_values_are_held_as_bad_measurement() -> None:
    stale, broken = {10, 11, 12}, 20

    def tamper(k: int, values: dict[str, float]) -> dict[str, float]:
        if k in stale:
            values.pop("y.xD")  # not refreshed: keeps its old value and timestamp
        if k == broken:
            values["y.xB"] = float("nan")
        return values

    live = lockstep_run(scenario(30), "standard", tamper=tamper)
    res = live.result
    bad = np.flatnonzero(np.asarray(res.status) == BAD_MEASUREMENT)
    assert set(bad.tolist()) == stale | {broken} and live.stats[BAD_MEASUREMENT] == 4
    for k in bad:
        np.testing.assert_array_equal(res.c[k], res.c[k - 1])  # held
    assert np.all(np.asarray(res.status)[[9, 13, 19, 21]] != BAD_MEASUREMENT)


class Slow:
    """A controller that takes ``delay`` seconds at one sample."""

    def __init__(self, inner: Any, at: int, delay: float) -> None:
        self.inner, self.at, self.delay, self.k = inner, at, delay, 0
        self.n_inputs, self.n_outputs = inner.n_inputs, inner.n_outputs

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.inner.reset(u0, command0)
        self.k = 0

    def step(self, measurement: Any, setpoint: Any = None) -> StepResult:
        if self.k == self.at:
            time.sleep(self.delay)
        self.k += 1
        return self.inner.step(measurement, setpoint)


def test_a_step_past_its_deadline_is_skipped_and_the_command_held() -> None:
    sc, endpoint = scenario(40, noise=0.0), url()
    strategy = live_strategy(sc, "standard")
    slow = Strategy("standard", Slow(strategy.controller, at=12, delay=0.03), strategy.plant, strategy.info)

    async def body(server: PlantServer) -> LiveRun:
        commands: dict[int, np.ndarray] = {}  # at each sample k, the command of sample k - 1

        def tamper(k: int, values: dict[str, float]) -> dict[str, float]:
            commands[k] = server._command.copy()
            return values

        server.tamper = tamper
        live = await LoopClient(sc, slow, LiveOptions(endpoint, ANON, connect_timeout=5)).run()
        live.stats["server_commands"] = commands
        return live

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, speed=50.0), body))
    res = live.result
    status = np.asarray(res.status)
    assert status[12] == DEADLINE_MISSED and live.stats[DEADLINE_MISSED] >= 1
    initial = sc.valve().command
    for k in np.flatnonzero(status == DEADLINE_MISSED):  # (this busy machine may miss others)
        np.testing.assert_array_equal(res.c[k], res.c[k - 1] if k else initial)
    # the plant held too: what the server had at the next tick is the command before
    served, k0 = live.stats["server_commands"], live.stats["first_sample"]
    np.testing.assert_array_equal(served[k0 + 13], res.c[11])


class Wild:
    """A controller that returns NaN and out-of-range commands at some samples."""

    n_inputs, n_outputs = 2, 2

    def __init__(self) -> None:
        self.k = 0

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        self.k = 0

    def step(self, measurement: Any, setpoint: Any = None) -> StepResult:
        k, self.k = self.k, self.k + 1
        c = np.array([0.1 * np.sin(k / 3), 0.05])
        if k % 5 == 1:
            c[0] = np.nan
        if k % 5 == 3:
            c = np.array([7.0, -9.0])
        return StepResult(c, c.copy(), np.zeros((1, 2)), "optimal", True, 0.0, 0.0)


def test_the_client_never_writes_nan_or_out_of_range() -> None:
    sc, endpoint = scenario(25), url()
    valve = sc.valve()
    seen: list[np.ndarray] = []

    async def body(server: PlantServer) -> LiveRun:
        server.tamper = lambda k, values: (seen.append(server._command.copy()), values)[1]
        strategy = Strategy("wild", Wild(), Plant(sc.model(), valve), {})
        return await LoopClient(
            sc, strategy, LiveOptions(endpoint, ANON, lockstep=True, connect_timeout=5)
        ).run()

    server = PlantServer(sc, endpoint, ANON, lockstep=True)
    live = asyncio.run(with_server(server, body))
    assert server.refused_writes == 0 and live.stats["unsafe_commands"] == 10
    served = np.array(seen)
    assert np.all(np.isfinite(served))
    assert np.all(served >= valve.command_min) and np.all(served <= valve.command_max)
    c = live.result.c
    np.testing.assert_array_equal(c[3], [0.5, -0.5])  # clipped
    assert c[1][0] == c[0][0]  # NaN: the last command held


def test_the_server_refuses_a_nan_or_out_of_range_command() -> None:
    from asyncua import Client, ua

    sc, endpoint = scenario(10), url()

    async def body(server: PlantServer) -> list[str]:
        out = []
        async with Client(endpoint, timeout=2) as c:
            idx = await c.get_namespace_index("urn:backlash-mpc:plant")
            node = c.get_node(ua.NodeId("c.steam", idx))
            for value in (float("nan"), 0.9, -0.2):
                try:
                    await node.write_value(ua.DataValue(ua.Variant(value, ua.VariantType.Double)))
                    out.append("ok")
                except ua.UaStatusCodeError as exc:
                    out.append(type(exc).__name__)
        out.append(repr(float(server._command[1])))
        return out

    assert asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body)) == [
        "BadOutOfRange",
        "BadOutOfRange",
        "ok",
        "-0.2",
    ]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_serve_plant_stops_on_ctrl_c_or_sigterm_even_as_a_background_job(tmp_path: Path, sig: int) -> None:
    """A shell's background job starts with SIGINT ignored, and a service manager stops a
    server with SIGTERM: either way the signal stops serve-plant, which says where."""
    sc_file = tmp_path / "live.toml"
    sc_file.write_text(TEXT.replace("STEPS", "40").replace("NOISE", "0.0"), encoding="utf-8")
    server = subprocess.Popen(
        [sys.executable, "-m", "backlash_mpc.cli", "serve-plant", str(sc_file), "--endpoint", url()]
        + ["--lockstep", "--allow-anonymous"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),  # as `cmd &` starts it
    )
    try:
        _wait_for_line(server, "serving live on")
        server.send_signal(sig)
        text = server.communicate(timeout=20)[0]
    finally:
        if server.poll() is None:
            server.kill()
            server.communicate()
    assert server.returncode == 0, text
    assert "stopped at sample 0" in text


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}


def _wait_for_line(proc: subprocess.Popen[str], text: str) -> list[str]:
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError("".join(lines))


class ThreadedServer:
    """A plant server running in its own thread and event loop."""

    def __init__(self, server: PlantServer) -> None:
        import threading

        self.server, self.loop = server, asyncio.new_event_loop()
        ready = threading.Event()

        async def serve() -> None:
            await server.start()
            ready.set()
            try:
                await server.run()
                await asyncio.Event().wait()
            finally:
                await server.stop()

        def target() -> None:
            self.task = self.loop.create_task(serve())
            try:
                self.loop.run_until_complete(self.task)
            except asyncio.CancelledError:
                pass

        self.thread = threading.Thread(target=target, daemon=True)
        self.thread.start()
        assert ready.wait(30), "the server did not start"

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.task.cancel)
        self.thread.join(20)


def test_ctrl_c_writes_what_was_recorded(tmp_path: Path) -> None:
    sc_file = tmp_path / "live.toml"
    sc_file.write_text(TEXT.replace("STEPS", "2000").replace("NOISE", "0.0"), encoding="utf-8")
    endpoint, out = url(), tmp_path / "out"
    cmd = [sys.executable, "-m", "backlash_mpc.cli"]
    pipes: dict[str, Any] = {
        "stdout": subprocess.PIPE,
        "stderr": subprocess.STDOUT,
        "text": True,
        "env": _env(),
    }
    server = ThreadedServer(PlantServer(scenario(2000, noise=0.0), endpoint, ANON, speed=40.0))
    try:
        ctrl = subprocess.Popen(
            [
                *cmd,
                "control",
                str(sc_file),
                "--strategy",
                "standard",
                "--endpoint",
                endpoint,
                "--allow-anonymous",
                "--out",
                str(out),
                "--connect-timeout",
                "30",
            ],
            **pipes,
        )
        _wait_for_line(ctrl, "connected to")
        time.sleep(0.5)  # about 20 samples
        ctrl.send_signal(signal.SIGINT)
        text = ctrl.communicate(timeout=30)[0]
    finally:
        server.close()
    assert ctrl.returncode == 0, text
    assert sorted(p.name for p in out.iterdir()) == [
        MARKER,
        "metrics.json",
        "report.md",
        "trajectories-paper.png",  # the scenario has a backlash valve
        "trajectories.csv",
        "trajectories.png",
    ]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    st = doc["strategies"]["standard"]["live"]
    assert st["interrupted"] is True and 5 < st["samples"] < 2000
    rows = (out / "trajectories.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == st["samples"] + 1
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


# --- security ----------------------------------------------------------------------------------


def test_without_credentials_a_client_cannot_write_a_command(tmp_path: Path) -> None:
    from asyncua import Client, ua

    sc, endpoint = scenario(8), url()
    certs = tmp_path / "certs"
    secure = Security(anonymous=False, certs=certs, user="operator", password="s3cret-pass")

    async def body(server: PlantServer) -> dict[str, Any]:
        out: dict[str, Any] = {}
        # the right user and password, over Basic256Sha256 sign & encrypt: it runs
        live = await client(sc, endpoint, security=secure, lockstep=True, steps=3).run()
        out["ok"] = live.stats["samples"]
        for label, sec in {
            "no user": dataclasses.replace(secure, user="", password=""),
            "wrong password": dataclasses.replace(secure, password="guess"),
        }.items():
            try:
                await client(sc, endpoint, security=sec, lockstep=True, connect_timeout=1.0).run()
                out[label] = "ran"
            except LiveError as exc:
                out[label] = str(exc)
        # a plain client (no security, anonymous) cannot even open a session to write
        before = server._command.copy()
        try:
            async with Client(endpoint, timeout=2) as c:
                node = c.get_node(ua.NodeId("c.steam", 2))
                await node.write_value(ua.DataValue(ua.Variant(0.3, ua.VariantType.Double)))
            out["anonymous"] = "wrote"
        except Exception as exc:  # noqa: BLE001 - any refusal will do
            out["anonymous"] = type(exc).__name__
        out["command unchanged"] = bool(np.array_equal(server._command, before))
        return out

    server = PlantServer(sc, endpoint, secure, lockstep=True)
    out = asyncio.run(with_server(server, body))
    assert out["ok"] == 3
    assert "refused the session" in out["no user"] and "refused the session" in out["wrong password"]
    assert out["anonymous"] != "wrote" and out["command unchanged"]
    assert {p.name for p in certs.iterdir()} >= {"server-cert.der", "client-cert.der", "trusted"}
    assert (certs / "server-key.pem").stat().st_mode & 0o077 == 0


def test_an_untrusted_server_is_refused(tmp_path: Path) -> None:
    sc, endpoint = scenario(5), url()
    server_side = Security(anonymous=False, certs=tmp_path / "a", password="pw")
    client_side = Security(anonymous=False, certs=tmp_path / "b", password="pw")

    async def body(_: PlantServer) -> None:
        await client(sc, endpoint, security=client_side, lockstep=True).run()

    with pytest.raises(LiveError, match="certificate .* is not in"):
        asyncio.run(with_server(PlantServer(sc, endpoint, server_side, lockstep=True), body))


def test_anonymous_only_on_loopback(capsys: pytest.CaptureFixture[str]) -> None:
    for host in ("0.0.0.0", "10.1.2.3", "plant.example"):
        with pytest.raises(ValidationError, match="--endpoint"):
            ANON.check_endpoint(parse_endpoint(f"opc.tcp://{host}:4840"))
    for host in ("127.0.0.1", "localhost", "[::1]"):
        ANON.check_endpoint(parse_endpoint(f"opc.tcp://{host}:4840"))
    code = main(
        [
            "serve-plant",
            "wood-berry-cycle",
            "--endpoint",
            "opc.tcp://0.0.0.0:4840",
            "--lockstep",
            "--allow-anonymous",
        ]
    )
    assert code == 2 and "--endpoint" in capsys.readouterr().err
    code = main(
        [
            "control",
            "wood-berry-cycle",
            "--strategy",
            "miqp",
            "--endpoint",
            "opc.tcp://10.0.0.9:4840",
            "--allow-anonymous",
            "--out",
            "unused",
        ]
    )
    assert code == 2 and "loopback" in capsys.readouterr().err


def test_secure_mode_needs_certificates_and_a_password(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv(PASSWORD_ENV, raising=False)
    with pytest.raises(ValidationError, match="--certs"):
        security_from_args(False, None, None, None)
    with pytest.raises(ValidationError, match=PASSWORD_ENV):
        security_from_args(False, str(tmp_path), None, None)
    monkeypatch.setenv(PASSWORD_ENV, "pw")
    assert security_from_args(False, str(tmp_path), None, None).password == "pw"
    (tmp_path / "pw.txt").write_text("from-file\n", encoding="utf-8")
    assert security_from_args(False, str(tmp_path), "u", str(tmp_path / "pw.txt")).password == "from-file"
    for bad in ("http://127.0.0.1:4840", "opc.tcp://127.0.0.1", "opc.tcp://:4840"):
        with pytest.raises(ValidationError, match="opc.tcp://HOST:PORT"):
            parse_endpoint(bad)


# --- another server's node names -------------------------------------------------------------


def test_a_mapping_file_drives_the_loop_by_node_id() -> None:
    sc = scenario(30, noise=0.0)
    sim_ids = default_node_map(sc).ids
    nodes = {k: sim_ids[k] for k in ("y.xD", "y.xB", "c.reflux", "c.steam", "sample", "status", "step")}
    node_map = node_map_from_dict({"nodes": nodes}, sc)
    live = lockstep_run(sc, "standard", node_map=node_map)
    offline = simulate_scenario(sc, "standard")
    # no setpoint, truth or position nodes: the scenario's setpoints, the measured outputs
    np.testing.assert_array_equal(live.result.c, offline.c)
    np.testing.assert_array_equal(live.result.y, offline.y)
    np.testing.assert_array_equal(live.result.v, live.result.c)  # no positioner: v is taken as c
    assert live.stats["positions"].startswith("not measured")


def test_without_a_sample_counter_the_client_runs_on_its_own_clock() -> None:
    sc, endpoint = scenario(60, noise=0.0), url()
    sim_ids = default_node_map(sc).ids
    nodes = {k: sim_ids[k] for k in ("y.xD", "y.xB", "c.reflux", "c.steam", "v.reflux", "v.steam")}
    speed = 50.0
    node_map = node_map_from_dict({"nodes": nodes, "period": 1 / speed}, sc)

    async def body(_: PlantServer) -> tuple[LiveRun, float]:
        started = time.monotonic()
        live = await client(sc, endpoint, node_map=node_map, steps=30).run()
        return live, time.monotonic() - started

    # (a server of another make: no heartbeat node in the mapping, so no watchdog)
    server = PlantServer(sc, endpoint, ANON, speed=speed, watchdog=0)
    live, seconds = asyncio.run(with_server(server, body))
    res = live.result
    assert live.stats["samples"] == 30 and seconds > 29 / speed  # clocked, not as fast as it goes
    assert np.mean(np.asarray(res.status) == "optimal") > 0.8
    assert np.all(np.isfinite(res.c)) and np.all(np.abs(res.c) <= 0.5)
    assert np.all(np.isfinite(res.v[:-1]))  # positions read back at the next sample


def test_mapping_files_are_checked() -> None:
    sc = scenario(5)
    with pytest.raises(ValidationError, match=r"nodes.c.steam: expected a node id"):
        node_map_from_dict({"nodes": {"y.xD": "ns=2;s=a", "y.xB": "ns=2;s=b", "c.reflux": "ns=2;s=c"}}, sc)
    with pytest.raises(ValidationError, match=r"nodes.y.xQ"):
        node_map_from_dict({"nodes": {"y.xQ": "ns=2;s=a"}}, sc)
    full = {"y.xD": "ns=2;s=a", "y.xB": "ns=2;s=b", "c.reflux": "ns=2;s=c", "c.steam": "ns=2;s=d"}
    with pytest.raises(ValidationError, match="period"):
        node_map_from_dict({"nodes": full}, sc)
    with pytest.raises(ValidationError, match="node id string"):
        node_map_from_dict({"nodes": {**full, "sample": "ns=x;q=1"}, "period": 1.0}, sc)
    assert node_map_from_dict({"nodes": full, "period": 2.0}, sc).period == 2.0


def test_the_mapping_example_in_the_docs_loads() -> None:
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "live-loop.md").read_text(encoding="utf-8")
    block = re.search(r"```toml\n(# nodes.toml.*?)```", text, re.S)
    assert block is not None
    import tomllib

    node_map = node_map_from_dict(tomllib.loads(block.group(1)), scenario(5))
    assert node_map.period == 60.0 and not node_map.has("r.xD") and node_map.has("v.reflux")
    assert not node_map.simulator and node_map.get("sample") == "ns=2;s=Cycle"
