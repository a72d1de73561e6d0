"""The live loop's security and faults, tried as an attacker and as a failing plant would:
each test performs the attack (or the fault) exactly and checks that it is refused (or
handled). Every server is started here on 127.0.0.1 with a free port and stopped here."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backlash_mpc.cli import main
from backlash_mpc.workflow.live.client import LiveRun
from backlash_mpc.workflow.live.nodes import NAMESPACE
from backlash_mpc.workflow.live.security import CLIENT_URI, Security, ensure_certificate, security_from_args
from backlash_mpc.workflow.live.server import PlantServer
from backlash_mpc.workflow.runner import simulate_scenario
from test_live import ANON, ThreadedServer, client, scenario, url, with_server

pytestmark = pytest.mark.timeout(120)

PASSWORD = "s3cret-pass-9"


def secure(tmp_path: Path) -> Security:
    return Security(anonymous=False, certs=tmp_path / "certs", user="operator", password=PASSWORD)


async def attacker(
    endpoint: str, certs: Path | None, server_cert: Path | None, user: str, password: str, forge: Any = None
) -> Any:
    """An asyncua client: Sign&Encrypt with the key and certificate in ``certs`` (made
    if missing) or no security at all; ``forge`` replaces CreateSession's ClientCertificate."""
    from asyncua import Client, ua
    from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

    c = Client(endpoint, timeout=2)
    if certs is not None and server_cert is not None:
        files = ensure_certificate(certs, "client", CLIENT_URI)
        c.application_uri = CLIENT_URI
        await c.set_security(
            SecurityPolicyBasic256Sha256,
            str(files.cert),
            str(files.key),
            server_certificate=server_cert.read_bytes(),
            mode=ua.MessageSecurityMode.SignAndEncrypt,
        )
    c.set_user(user)
    c.set_password(password)
    if forge is not None:
        create = c.uaclient.create_session

        async def forged(params: Any) -> Any:
            params.ClientCertificate = forge
            return await create(params)

        c.uaclient.create_session = forged  # type: ignore[method-assign]
    await c.connect()
    return c


async def try_to_write(c: Any, name: str = "c.reflux", value: float = 0.3) -> str:
    from asyncua import ua

    idx = await c.get_namespace_index(NAMESPACE)
    try:
        await c.get_node(ua.NodeId(name, idx)).write_value(
            ua.DataValue(ua.Variant(value, ua.VariantType.Double))
        )
        return "wrote"
    except ua.UaStatusCodeError as exc:
        return type(exc).__name__


async def outcome(connect: Any, server: PlantServer) -> tuple[str, bool]:
    """What the attack got: "wrote", or the name of the refusal; and whether the plant's
    command is unchanged."""
    before = server._command.copy()
    try:
        c = await connect
    except Exception as exc:  # noqa: BLE001 - the refusal is the point
        return type(exc).__name__, bool(np.array_equal(server._command, before))
    try:
        got = await try_to_write(c)
    finally:
        try:
            await asyncio.wait_for(c.disconnect(), 2)
        except Exception:  # noqa: BLE001
            pass
    return got, bool(np.array_equal(server._command, before))


# --- channels and certificates -----------------------------------------------------------------


def test_a_session_on_a_none_channel_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The secure server offers only Basic256Sha256 Sign&Encrypt; a client that opens a
    SecurityPolicy#None channel anyway, with the right user and password, gets no session."""
    from asyncua import Client

    monkeypatch.setattr(Client, "find_endpoint", staticmethod(lambda eps, mode, uri: eps[0]))
    sc, endpoint = scenario(10), url()

    async def body(server: PlantServer) -> tuple[str, bool]:
        return await outcome(attacker(endpoint, None, None, "operator", PASSWORD), server)

    got, unchanged = asyncio.run(
        with_server(PlantServer(sc, endpoint, secure(tmp_path), lockstep=True), body)
    )
    assert got == "BadSecurityModeInsufficient" and unchanged


@pytest.mark.parametrize("forge", ["empty", "trusted copy"])
def test_an_untrusted_channel_certificate_is_refused_whatever_create_session_carries(
    tmp_path: Path, forge: str
) -> None:
    """A fresh self-signed certificate, not in the server's trust list, opens a real
    Sign&Encrypt channel and sends an empty ClientCertificate (or a copy of the trusted
    client's) in CreateSession, with the right password: no session."""
    sc, endpoint = scenario(10), url()
    sec = secure(tmp_path)
    trusted_client = ensure_certificate(sec.certs, "client", CLIENT_URI)  # type: ignore[arg-type]
    payload = b"" if forge == "empty" else trusted_client.cert.read_bytes()

    async def body(server: PlantServer) -> tuple[str, bool]:
        server_cert = tmp_path / "certs" / "server-cert.der"
        connect = attacker(endpoint, tmp_path / "intruder", server_cert, "operator", PASSWORD, forge=payload)
        return await outcome(connect, server)

    got, unchanged = asyncio.run(with_server(PlantServer(sc, endpoint, sec, lockstep=True), body))
    assert got == "BadCertificateUntrusted" and unchanged


# --- passwords ---------------------------------------------------------------------------------


def test_a_password_in_the_endpoint_url_is_refused_and_never_echoed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    secret = "hunter2-in-url"
    endpoint = f"opc.tcp://operator:{secret}@127.0.0.1:{url().rsplit(':', 1)[1]}"
    out = tmp_path / "out"
    code = main(
        ["control", "wood-berry-cycle", "--strategy", "standard", "--endpoint", endpoint]
        + ["--allow-anonymous", "--out", str(out), "--connect-timeout", "1"]
    )
    text = capsys.readouterr()
    assert code == 2 and "without a user or password" in text.err
    assert secret not in text.out + text.err and not out.exists()
    code = main(
        ["serve-plant", "wood-berry-cycle", "--endpoint", endpoint, "--lockstep", "--allow-anonymous"]
    )
    text = capsys.readouterr()
    assert code == 2 and secret not in text.out + text.err


def test_the_security_settings_never_show_a_password(tmp_path: Path) -> None:
    sec = Security(anonymous=False, certs=tmp_path, password=PASSWORD, viewers=(("view", "other-secret"),))
    assert PASSWORD not in repr(sec) and "other-secret" not in repr(sec) and "operator" in repr(sec)


def test_a_password_file_readable_by_others_gets_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "pw.txt"
    f.write_text(PASSWORD + "\n", encoding="utf-8")
    f.chmod(0o644)
    assert security_from_args(False, str(tmp_path), None, str(f)).password == PASSWORD
    err = capsys.readouterr().err
    assert "can be read by other users" in err and "chmod 600" in err and PASSWORD not in err
    f.chmod(0o600)
    security_from_args(False, str(tmp_path), None, str(f))
    assert "can be read" not in capsys.readouterr().err


def test_password_guessing_is_throttled_then_locked_out(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """20 wrong passwords over Sign&Encrypt (with a trusted certificate: an insider), then
    the right one: only the first few are looked at, and the right one is refused during
    the lock-out. Each failure is logged with the peer and user, never the password."""
    from backlash_mpc.workflow.live.gate import Limits

    sc, endpoint = scenario(10), url()
    sec = secure(tmp_path)
    # A back-off far shorter than one Sign&Encrypt attempt, so that every guess up to the
    # lock-out is checked however fast the machine is (with a longer one, fast guesses fall
    # inside the back-off, are refused unchecked, and the lock-out may never be reached);
    # the back-off itself is checked on a fake clock in test_the_throttle_backs_off_then_locks_out.
    limits = Limits(backoff_after=3, backoff_first=0.001, lockout_after=6, lockout=60.0)
    guesses = [f"guess-{i:03d}" for i in range(20)]

    async def body(server: PlantServer) -> tuple[list[str], str, float]:
        cert = tmp_path / "certs" / "server-cert.der"
        got = []
        started = time.monotonic()
        for guess in guesses + [PASSWORD]:
            try:
                c = await attacker(endpoint, tmp_path / "certs", cert, "operator", guess)
                await c.disconnect()
                got.append("in")
            except Exception as exc:  # noqa: BLE001
                got.append(type(exc).__name__)
        return got[:-1], got[-1], time.monotonic() - started

    caplog.set_level(logging.DEBUG)
    server = PlantServer(sc, endpoint, sec, lockstep=True, limits=limits)
    wrong, right, _seconds = asyncio.run(with_server(server, body))
    assert "in" not in wrong and right == "BadUserAccessDenied"  # locked out: even the right one
    assert server.gate.throttle.checked <= limits.lockout_after  # the others were not looked at
    failures = [r.getMessage() for r in caplog.records if "failed login" in r.getMessage()]
    assert failures and all("'operator'" in m and "127.0.0.1" in m for m in failures)
    assert not any(g in r.getMessage() for r in caplog.records for g in guesses + [PASSWORD])


def test_the_throttle_backs_off_then_locks_out() -> None:
    """On a fake clock: free tries, then a doubling wait, then a lock-out; a success forgets."""
    from backlash_mpc.workflow.live.gate import Limits, Throttle

    now = [0.0]
    t = Throttle(Limits(backoff_after=2, backoff_first=1.0, lockout_after=4, lockout=60.0), lambda: now[0])
    t.failed("h")
    assert t.refusal("h") is None  # one failure: no wait yet
    t.failed("h")
    assert "must wait for 1.0 s" in (t.refusal("h") or "")
    now[0] = 1.01
    assert t.refusal("h") is None
    t.failed("h")
    assert "must wait for 2.0 s" in (t.refusal("h") or "")  # doubled
    now[0] = 3.1
    t.failed("h")
    assert "locked out for 60.0 s" in (t.refusal("h") or "")
    assert t.refusal("other") is None  # per peer
    now[0] = 63.2
    assert t.refusal("h") is None
    t.succeeded("h")
    t.failed("h")
    assert t.refusal("h") is None  # the count started again


def test_a_control_link_has_tight_resource_limits() -> None:
    """Connections beyond the limit are closed at once; one that never activates a
    session is closed after the activation time (asyncua's defaults: 1000 and 30 s)."""
    from backlash_mpc.workflow.live.gate import Limits

    sc, endpoint = scenario(10), url()
    port = int(endpoint.rsplit(":", 1)[1])
    limits = Limits(connections=3, activation=0.5)

    def closed_within(sock: socket.socket, seconds: float) -> bool:
        sock.settimeout(seconds)
        try:
            return sock.recv(1) == b""
        except TimeoutError:
            return False
        except OSError:
            return True

    async def body(_: PlantServer) -> tuple[bool, bool]:
        socks = [socket.create_connection(("127.0.0.1", port), timeout=2) for _ in range(4)]
        try:
            await asyncio.sleep(0.1)
            extra = await asyncio.to_thread(closed_within, socks[3], 0.3)
            idle = await asyncio.to_thread(closed_within, socks[0], 2.0)
            return extra, idle
        finally:
            for s in socks:
                s.close()

    extra, idle = asyncio.run(
        with_server(PlantServer(sc, endpoint, ANON, lockstep=True, limits=limits), body)
    )
    assert extra and idle


# --- roles, lease and write semantics ----------------------------------------------------------


def test_a_rogue_writer_changes_nothing_and_the_run_completes() -> None:
    """A second session keeps writing ``step`` (the right sample number) and commands
    during a lockstep run: its writes are refused and the run equals simulate."""
    from asyncua import Client, ua

    sc, endpoint = scenario(60), url()

    async def body(server: PlantServer) -> tuple[LiveRun, dict[str, int]]:
        run = asyncio.create_task(client(sc, endpoint, lockstep=True).run())
        while server.sim.k < 2:
            await asyncio.sleep(0.002)
        refused: dict[str, int] = {}
        async with Client(endpoint, timeout=2) as rogue:
            idx = await rogue.get_namespace_index(NAMESPACE)
            nodes = [rogue.get_node(ua.NodeId(n, idx)) for n in ("c.reflux", "c.steam", "step")]
            sample = rogue.get_node(ua.NodeId("sample", idx))
            while not run.done():
                k = await sample.read_value()
                values = [ua.Variant(0.4, ua.VariantType.Double)] * 2 + [ua.Variant(k, ua.VariantType.Int64)]
                try:
                    res = await rogue.uaclient.write_attributes(
                        [n.nodeid for n in nodes], [ua.DataValue(v) for v in values], ua.AttributeIds.Value
                    )
                    names = [status.name for status in res]
                except ua.UaStatusCodeError as exc:  # (a fault for the whole request)
                    names = [f"fault {type(exc).__name__}"]
                for name in names:
                    refused[name] = refused.get(name, 0) + 1
                await asyncio.sleep(0.001)
        return await run, refused

    live, refused = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))
    offline = simulate_scenario(sc, "standard")
    assert live.stats["samples"] == 60 and live.stats["stopped"] is None
    np.testing.assert_array_equal(live.result.c, offline.c)
    np.testing.assert_array_equal(live.result.y, offline.y)
    # (once the run is over and its session closed, the rogue may take the lease: the
    # plant then takes no step, BadInvalidState)
    assert "Good" not in refused and refused.get("BadLocked", 0) > 10


def test_a_viewer_reads_but_may_not_write(tmp_path: Path) -> None:
    sc, endpoint = scenario(10), url()
    sec = Security(
        anonymous=False, certs=tmp_path / "certs", password=PASSWORD, viewers=(("watcher", "viewer-pass"),)
    )
    ensure_certificate(sec.certs, "client", CLIENT_URI)  # type: ignore[arg-type]

    async def body(server: PlantServer) -> tuple[str, Any, str, bool]:
        from asyncua import ua

        cert = tmp_path / "certs" / "server-cert.der"
        c = await attacker(endpoint, tmp_path / "certs", cert, "watcher", "viewer-pass")
        try:
            idx = await c.get_namespace_index(NAMESPACE)
            mode = await c.get_node(ua.NodeId("info.mode", idx)).read_value()
            before = server._command.copy()
            got = await try_to_write(c)
            return (
                mode,
                await c.get_node(ua.NodeId("lease", idx)).read_value(),
                got,
                bool(np.array_equal(server._command, before)),
            )
        finally:
            await c.disconnect()

    mode, lease, got, unchanged = asyncio.run(
        with_server(PlantServer(sc, endpoint, sec, lockstep=True), body)
    )
    assert mode == "lockstep" and lease == "" and got == "BadUserAccessDenied" and unchanged


def test_a_write_request_is_checked_whole_with_a_status_per_item() -> None:
    """[c.reflux = 0.1, c.steam = NaN] applies nothing and answers per item; a Float, a
    read-only node and a wrong sample number get their own codes."""
    from asyncua import Client, ua

    sc, endpoint = scenario(10), url()
    D, F, I64 = ua.VariantType.Double, ua.VariantType.Float, ua.VariantType.Int64

    async def body(server: PlantServer) -> tuple[list[list[str]], Any, str]:
        out = []
        async with Client(endpoint, timeout=2) as c:
            idx = await c.get_namespace_index(NAMESPACE)

            async def write(*items: tuple[str, Any, Any]) -> list[str]:
                try:
                    res = await c.uaclient.write_attributes(
                        [ua.NodeId(n, idx) for n, _, _ in items],
                        [ua.DataValue(ua.Variant(v, t)) for _, v, t in items],
                        ua.AttributeIds.Value,
                    )
                except ua.UaStatusCodeError as exc:  # the whole request failed
                    return [f"fault {type(exc).__name__}"]
                return [s.name for s in res]

            before = server._command.copy()
            out.append(await write(("c.reflux", 0.1, D), ("c.steam", math.nan, D)))
            after_bad = server._command.copy()
            out.append(await write(("c.steam", 0.1, F)))
            out.append(await write(("y.xD", 0.1, D)))
            out.append(await write(("c.reflux", 0.1, D), ("step", 5, I64)))
            out.append(await write(("c.reflux", 0.1, D), ("step", 0, I64)))
            return out, (before, after_bad, server._command.copy()), ""

    out, (before, after_bad, final), _ = asyncio.run(
        with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body)
    )
    assert out[0] == ["BadRequestNotAllowed", "BadOutOfRange"]
    np.testing.assert_array_equal(after_bad, before)  # nothing of the refused request applied
    assert out[1] == ["BadTypeMismatch"] and out[2] == ["BadNotWritable"]
    assert out[3] == ["BadRequestNotAllowed", "BadOutOfRange"]  # commands for another sample
    assert out[4] == ["Good", "Good"] and final[0] == 0.1


# --- a restarted plant ---------------------------------------------------------------------------


def test_lockstep_restart_between_step_and_publish_is_flagged() -> None:
    """The server accepts step 0 and goes before publishing sample 1; a fresh one (at
    sample 0) comes up on the same port. The client ends the run, flagged, with sample 0."""
    sc, endpoint = scenario(30), url()

    async def body(server: PlantServer) -> LiveRun:
        gone = asyncio.Event()
        publish = server._publish

        async def publish_unless_one() -> None:
            if server.sim.k == 1:
                gone.set()
                return
            await publish()

        server._publish = publish_unless_one  # type: ignore[method-assign]
        run = asyncio.create_task(
            client(sc, endpoint, lockstep=True, comms_timeout=2, backoff_first=0.02).run()
        )
        await gone.wait()
        await server.stop()
        async with PlantServer(sc, endpoint, ANON, lockstep=True):
            return await asyncio.wait_for(run, 30)

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, lockstep=True), body))
    assert live.stats["plant_restarted"] and live.stats["samples"] == 1


def test_real_time_restart_whose_counter_passed_the_old_one_is_flagged() -> None:
    sc, endpoint = scenario(200, noise=0.0), url()

    async def body(server: PlantServer) -> LiveRun:
        run = asyncio.create_task(client(sc, endpoint, backoff_first=0.02, backoff_max=0.1).run())
        while server.sim.k < 10:
            await asyncio.sleep(0.005)
        await server.stop()
        fresh = PlantServer(sc, endpoint, ANON, speed=50.0)
        for _ in range(60):  # its counter well past the old one's
            fresh.sim.step(fresh._command.copy())
        return await with_server(fresh, lambda _: asyncio.wait_for(run, 30))

    live = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, speed=50.0), body))
    assert live.stats["plant_restarted"] and 8 <= live.stats["samples"] < 60


def test_a_restart_during_the_real_time_warm_up_starts_on_the_new_plant() -> None:
    from backlash_mpc.workflow.live.client import LiveOptions, LoopClient
    from backlash_mpc.workflow.live.command import live_strategy
    from backlash_mpc.workflow.strategies import Strategy
    from test_live import Slow

    sc, endpoint = scenario(40, noise=0.0), url()
    strategy = live_strategy(sc, "standard")
    slow = Strategy("standard", Slow(strategy.controller, at=0, delay=0.6), strategy.plant, strategy.info)

    async def body(server: PlantServer) -> tuple[LiveRun, str]:
        c = LoopClient(sc, slow, LiveOptions(endpoint, ANON, connect_timeout=5, backoff_first=0.02))
        run = asyncio.create_task(c.run())
        await asyncio.sleep(0.3)  # in the warm-up step
        await server.stop()
        fresh = PlantServer(sc, endpoint, ANON, speed=50.0)
        live = await with_server(fresh, lambda _: asyncio.wait_for(run, 30))
        return live, fresh.run_id

    live, fresh_id = asyncio.run(with_server(PlantServer(sc, endpoint, ANON, speed=50.0), body))
    assert live.stats["server_run_id"] == fresh_id and live.stats["samples"] > 10
    assert live.stats["plant_restarted"] is None and live.stats["stopped"] is None


# --- the watchdog, and a complete output whatever stops the run ----------------------------------


def test_the_watchdog_sheds_to_the_safe_state_when_the_controller_stops() -> None:
    from backlash_mpc.workflow.live.client import LiveOptions, LoopClient
    from backlash_mpc.workflow.live.command import live_strategy
    from backlash_mpc.workflow.strategies import Strategy
    from test_live import Slow

    sc, endpoint = scenario(200, noise=0.0), url()
    strategy = live_strategy(sc, "standard")
    hung = Strategy("standard", Slow(strategy.controller, at=15, delay=1.6), strategy.plant, strategy.info)
    safe = {"reflux": 0.0, "steam": -0.1}

    async def body(server: PlantServer) -> LiveRun:
        return await LoopClient(sc, hung, LiveOptions(endpoint, ANON, connect_timeout=5)).run()

    server = PlantServer(sc, endpoint, ANON, speed=50.0, watchdog=4, safe_command=safe)
    live = asyncio.run(with_server(server, body))
    assert server.shed_at is not None and server.status == "shed"
    np.testing.assert_array_equal(server._command, [0.0, -0.1])
    assert server.gate.lease.holder is None
    assert "shed" in live.stats["stopped"] and live.stats["samples"] >= 15


def test_control_writes_a_marked_output_when_the_plant_is_shed(tmp_path: Path) -> None:
    """Whatever stops the run once samples are recorded, ``control`` writes them, with the
    reason in metrics.json, and exits 1."""
    sc_file = tmp_path / "live.toml"
    from test_live import TEXT

    sc_file.write_text(TEXT.replace("STEPS", "2000").replace("NOISE", "0.0"), encoding="utf-8")
    endpoint, out = url(), tmp_path / "out"
    plant = PlantServer(scenario(2000, noise=0.0), endpoint, ANON, speed=40.0)

    since: list[int] = []

    def shed_at_20(k: int, values: dict[str, float]) -> dict[str, float]:
        if plant.gate.lease.holder is not None and not since:
            since.append(k)  # the controller's first accepted write
        if since and k >= since[0] + 20 and plant.shed_at is None:
            plant.shed_at = k  # (as the watchdog does)
        return values

    plant.tamper = shed_at_20
    server = ThreadedServer(plant)
    try:
        code = main(
            ["control", str(sc_file), "--strategy", "standard", "--endpoint", endpoint]
            + ["--allow-anonymous", "--out", str(out), "--connect-timeout", "30"]
        )
    finally:
        server.close()
    assert code == 1
    st = json.loads((out / "metrics.json").read_text(encoding="utf-8"))["strategies"]["standard"]["live"]
    assert "shed" in st["stopped"] and 5 < st["samples"] < 2000
    assert "shed" in (out / "report.md").read_text(encoding="utf-8")
