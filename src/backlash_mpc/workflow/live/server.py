"""The plant as an OPC UA server: a scenario's plant, valves, disturbances and noise
(:class:`~backlash_mpc.sim.simulation.PlantSimulator`) behind the nodes of
:mod:`.nodes`.

Two ways to advance:

- **lockstep** (deterministic, for tests and for checking a controller against
  ``simulate``): the plant advances one sample each time the client, having written its
  commands, writes the sample number ``k`` into ``step``;
- **real time** (``speed`` samples per second on the wall clock): the plant advances on
  its own with whatever commands were written last (a missing write holds the command).

Who may write, and how a write request is checked, is :mod:`.gate`'s: a whole request is
checked before any of it is applied, with a status code per item (``BadTypeMismatch`` for a
command that is not a ``Double``, ``BadOutOfRange`` for one that is not finite or outside
the valve's command limits, ``BadLocked`` while another session holds the control lease,
``BadUserAccessDenied`` for a viewer, ``BadNotWritable`` for a node that is read only).

In real time a watchdog sheds the plant to its safe state (the held command, or a safe
command per valve) when the lease holder has not written a new ``heartbeat`` for
``watchdog`` periods; ``status`` then reads ``shed`` for the rest of the run. The run lasts
the scenario's ``steps`` samples (or ``steps``); then ``status`` reads ``finished``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import shutil
import signal
import tempfile
import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..._extras import require
from ..._validation import MAX_STEPS
from ...errors import BacklashMPCError, ValidationError
from ...sim.simulation import PlantSimulator
from ..scenario import Scenario
from .gate import Gate, Limits, users_manager
from .nodes import INFO_NODES, NAMESPACE, VALVE_FIELDS, channel_names
from .security import SERVER_URI, Endpoint, Security, ensure_certificate, parse_endpoint, trust_validator

_log = logging.getLogger(__name__)

#: the watchdog waits at least this long (seconds), however fast the plant runs
WATCHDOG_MIN_S = 1.0

#: ``tamper(k, values) -> values``: a test hook that may change the values about to be
#: published for sample ``k`` (name → float); a name it leaves out is not refreshed.
Tamper = Callable[[int, dict[str, float]], dict[str, float]]


class PlantServer:
    """Serve one run of a scenario's plant over OPC UA.

    Parameters
    ----------
    scenario : Scenario
        Plant, valves (with their backlash), disturbances, setpoints, noise and seed.
    endpoint : str
        ``opc.tcp://HOST:PORT[/path]`` to listen on.
    security : Security
        Sign-and-encrypt with users (default) or anonymous (loopback only).
    lockstep : bool
        Advance when the client signals; else ``speed`` must be given.
    speed : float, optional
        Samples per second in real-time mode.
    steps : int, optional
        Length of the run (default: the scenario's).
    tamper : callable, optional
        Test hook (:data:`Tamper`).
    watchdog : int
        Real time: periods without a new heartbeat from the lease holder before the plant
        is shed to its safe state (0: no watchdog).
    safe_command : dict, optional
        Valve command per input name when shed (default: hold the last command).
    limits : Limits, optional
        Resource limits and login throttling (:class:`~.gate.Limits`).

    Raises
    ------
    ValidationError
        A bad endpoint, anonymous access on an endpoint that is not a loopback address,
        both or neither of ``lockstep`` and ``speed``, a bad ``speed``, ``steps``,
        ``watchdog`` or ``safe_command``.

    Examples
    --------
    Made, not started (nothing listens until :meth:`start`):

    >>> from backlash_mpc.workflow.live.security import Security
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> scenario = load_scenario("wood-berry-cycle")
    >>> server = PlantServer(scenario, "opc.tcp://127.0.0.1:4840", Security(anonymous=True),
    ...                      lockstep=True, steps=50)
    >>> server.status, server.sim.steps, server.refused_writes
    ('waiting', 50, 0)
    >>> PlantServer(scenario, "opc.tcp://0.0.0.0:4840", Security(anonymous=True), lockstep=True)
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: --endpoint: expected a loopback endpoint ... got 'opc.tcp://0.0.0.0:4840'
    """

    def __init__(
        self,
        scenario: Scenario,
        endpoint: str,
        security: Security,
        *,
        lockstep: bool = False,
        speed: float | None = None,
        steps: int | None = None,
        tamper: Tamper | None = None,
        watchdog: int = 5,
        safe_command: dict[str, float] | None = None,
        limits: Limits | None = None,
    ) -> None:
        require("live", "the OPC UA plant server")
        self.endpoint: Endpoint = parse_endpoint(endpoint)
        security.check_endpoint(self.endpoint)
        if lockstep == (speed is not None):
            raise ValidationError(
                "--lockstep/--speed", "exactly one of them", "both" if lockstep else "neither"
            )
        if speed is not None and not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ValidationError("--speed", "samples per second, > 0", speed)
        self.scenario, self.security = scenario, security
        self.lockstep = lockstep
        self.speed = None if speed is None else float(speed)
        last = max((ch.at_sample for ch in (*scenario.disturbances, *scenario.setpoint_changes)), default=-1)
        if steps is not None and not (isinstance(steps, int) and last < steps <= MAX_STEPS and steps >= 1):
            raise ValidationError(
                "--steps",
                f"a whole number above the scenario's last event (sample {last}), >= 1 and <= {MAX_STEPS}",
                steps,
            )
        self.sim = PlantSimulator(
            scenario.model(),
            scenario.valve(),
            scenario.steps if steps is None else steps,
            disturbances=scenario.disturbances,
            setpoint=scenario.settings.setpoint,
            setpoint_changes=scenario.setpoint_changes,
            profiles=scenario.profiles,
            setpoint_profiles=scenario.setpoint_profiles,
            noise_std=scenario.noise_std,
            seed=scenario.seed,
        )
        self.valve = self.sim.valve
        self.tamper = tamper
        if isinstance(watchdog, bool) or not isinstance(watchdog, int) or watchdog < 0:
            raise ValidationError("--watchdog", "a whole number of periods >= 0 (0: off)", watchdog)
        self.watchdog = watchdog
        self.safe_command = self._safe(safe_command)
        #: the run's identity: a client that sees another after reconnecting knows the plant restarted
        self.run_id = uuid.uuid4().hex
        self.gate = Gate(security, limits or Limits())
        self.gate.on_accept = self._accepted
        self.gate.refuse_all = lambda: "shed" if self.shed_at is not None else None
        self.gate.lease.on_change = self._lease_changed
        self._beat: tuple[Any, float] | None = None  # (last heartbeat value, when)
        self.shed_at: int | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._command = self.sim.command0.copy()
        self._server: Any = None  # listening
        self._built: Any = None
        self._nid: dict[str, Any] = {}
        self._wake = asyncio.Event()
        self._pending = False
        #: real-time ticks that started late
        self.late_ticks = 0

    @property
    def refused_writes(self) -> int:
        """Write requests refused (in whole: none of their items was applied)."""
        return self.gate.refused_writes

    def _safe(self, safe: dict[str, float] | None) -> Any:
        if safe is None:
            return None
        names, out = self.scenario.input_names, self.sim.command0.copy()
        for name, value in safe.items():
            if name not in names:
                raise ValidationError(f"--safe-command {name}", f"one of the inputs {', '.join(names)}", name)
            j = names.index(name)
            lo, hi = float(self.valve.command_min[j]), float(self.valve.command_max[j])
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                raise ValidationError(f"--safe-command {name}", f"a command in [{lo:g}, {hi:g}]", value)
            out[j] = float(value)
        return out

    # --- address space ----------------------------------------------------------------

    async def _build(self) -> Any:
        from asyncua import Server, ua

        security = self.security
        files = None if security.anonymous else ensure_certificate(security.certs, "server", SERVER_URI)  # type: ignore[arg-type]
        server = Server(user_manager=users_manager(security, None if files is None else files.trusted))
        await _init_with_cache(server)
        self.gate.install(server)
        server.set_endpoint(self.endpoint.url)
        server.set_server_name(f"backlash-mpc plant: {self.scenario.name}")
        if security.anonymous:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
            server.set_identity_tokens([ua.AnonymousIdentityToken])
        else:
            assert files is not None  # security_from_args makes sure there is a directory
            await server.set_application_uri(SERVER_URI)
            await server.load_certificate(str(files.cert))
            await server.load_private_key(str(files.key))
            server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
            server.set_identity_tokens([ua.UserNameIdentityToken])
            server.set_certificate_validator(trust_validator(files.trusted))
        idx = await server.register_namespace(NAMESPACE)
        node_id: Any = ua.NodeId  # (asyncua's stubs want its own integer and string types)
        plant = await server.nodes.objects.add_object(node_id("plant", idx), ua.QualifiedName("plant", idx))
        sim, kinds = self.sim, channel_names(self.scenario)
        nid: dict[str, Any] = {}

        async def variable(name: str, value: Any, vtype: Any, writable: bool = False) -> Any:
            node = await plant.add_variable(
                node_id(name, idx), ua.QualifiedName(name, idx), ua.Variant(value, vtype)
            )
            if writable:
                await node.set_writable()
            nid[name] = node.nodeid
            return node

        D, S, I64 = ua.VariantType.Double, ua.VariantType.String, ua.VariantType.Int64
        for j, name in enumerate(kinds["c"]):
            await variable(name, float(self._command[j]), D, writable=True)
            server.set_attribute_value_setter(nid[name], self._command_setter(j), ua.AttributeIds.Value)
            self.gate.writable[nid[name]] = (name, self._command_check(j))
        for name in kinds["y"] + kinds["v"] + kinds["r"] + kinds["truth"]:
            await variable(name, 0.0, D)
        valve = self.valve
        for j, inp in enumerate(self.scenario.input_names):
            for f in VALVE_FIELDS:
                await variable(f"valve.{inp}.{f}", float(getattr(valve, f)[j]), D)
        await variable("sample", 0, I64)
        await variable("status", "starting", S)
        await variable("step", -1, I64, writable=self.lockstep)
        server.set_attribute_value_setter(nid["step"], self._step_setter, ua.AttributeIds.Value)
        if self.lockstep:
            self.gate.writable[nid["step"]] = ("step", self._step_check)
        await variable("heartbeat", 0, I64, writable=True)
        self.gate.writable[nid["heartbeat"]] = ("heartbeat", _typed(I64))
        await variable("lease", "", S)
        await variable("watchdog", self._watchdog_text(), S)
        info = {
            "info.scenario": (self.scenario.name, S),
            "info.mode": ("lockstep" if self.lockstep else "realtime", S),
            "info.speed": (0.0 if self.speed is None else self.speed, D),
            "info.sample_time": (float(self.scenario.sample_time), D),
            "info.steps": (int(sim.steps), I64),
            "info.run_id": (self.run_id, S),
        }
        assert set(info) == set(INFO_NODES)
        for name, (value, vtype) in info.items():
            await variable(name, value, vtype)
        self._nid = nid
        return server

    def _command_check(self, j: int) -> Callable[[str, Any], str | None]:
        lo, hi = float(self.valve.command_min[j]), float(self.valve.command_max[j])
        typed = _typed(_variant_type("Double"))

        def check(name: str, variant: Any) -> str | None:
            wrong = typed(name, variant)
            if wrong is not None:
                return wrong
            return None if math.isfinite(variant.Value) and lo <= variant.Value <= hi else "BadOutOfRange"

        return check

    def _step_check(self, name: str, variant: Any) -> str | None:
        wrong = _typed(_variant_type("Int64"))(name, variant)
        if wrong is not None:
            return wrong
        if self.sim.finished or self._pending:
            return "BadInvalidState"
        return None if variant.Value == self.sim.k else "BadOutOfRange"  # commands for the sample shown

    def _command_setter(self, j: int) -> Callable[..., None]:
        def setter(node: Any, attr: Any, dv: Any) -> None:  # (the gate checked the value)
            self._command[j] = float(dv.Value.Value)
            node.attributes[attr].value = dv

        return setter

    def _step_setter(self, node: Any, attr: Any, dv: Any) -> None:
        node.attributes[attr].value = dv
        self._pending = True
        self._wake.set()

    def _accepted(self, session: Any, values: dict[str, Any]) -> None:
        beat = values.get("heartbeat")
        now = time.monotonic()
        if self._beat is None or (beat is not None and beat != self._beat[0]):
            self._beat = (beat, now)

    def _lease_changed(self, who: str) -> None:
        self._beat = None if not who else (None, time.monotonic())  # armed when taken
        self._set_text("lease", who)
        self._set_text("watchdog", self._watchdog_text())

    def _watchdog_text(self) -> str:
        if self.shed_at is not None:
            return f"shed at sample {self.shed_at}"
        if self.lockstep or not self.watchdog:
            return "off" if not self.lockstep else "off (lockstep: the plant waits for the controller)"
        state = "armed" if self.gate.lease.holder is not None else "waiting for a lease"
        return f"{state}: {self.watchdog} periods"

    def _set_text(self, name: str, text: str) -> None:
        from asyncua import ua

        if self._server is not None and name in self._nid:  # (asyncua's write is a coroutine)
            dv = ua.DataValue(ua.Variant(text, ua.VariantType.String))
            write = self._server.write_attribute_value(self._nid[name], dv)
            task = asyncio.get_running_loop().create_task(write)
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    def _check_watchdog(self, period: float) -> None:
        """Real time: shed to the safe state when the lease holder's heartbeat stopped."""
        if not self.watchdog or self.shed_at is not None or self._beat is None:
            return
        silent = time.monotonic() - self._beat[1]
        if silent <= max(self.watchdog * period, WATCHDOG_MIN_S):
            return
        self.shed_at = self.sim.k
        if self.safe_command is not None:
            self._command = self.safe_command.copy()
        who = self.gate.lease.who
        _log.warning(
            "watchdog: no heartbeat from %s for %.2f s (%d periods); shed to safe state at sample %d (%s)",
            who,
            silent,
            self.watchdog,
            self.shed_at,
            "hold" if self.safe_command is None else f"commands {self.safe_command.tolist()}",
        )
        self.gate.lease.release()

    # --- running ----------------------------------------------------------------------

    async def start(self) -> None:
        """Listen on the endpoint and publish the current sample.

        Raises
        ------
        ValidationError
            The server cannot listen there (the port is taken, the address is not this
            machine's, ...).
        """
        if self._built is None:
            self._built = await self._build()
        log = logging.getLogger("asyncua.server.server")  # logs a failed bind with a traceback
        level = log.level
        log.setLevel(logging.CRITICAL)
        try:
            await self._built.start()
        except OSError as exc:  # the port is taken, the address is not this machine's, ...
            why = f"<{self.endpoint.url}: {exc.strerror or exc}>"
            raise ValidationError("--endpoint", "an address and port to listen on", why) from None
        finally:
            log.setLevel(level)
        self._server = self._built
        await self._publish()

    async def stop(self) -> None:
        """Stop listening and drop every connection (the plant keeps its state, and
        :meth:`start` serves it again)."""
        server, self._server = self._server, None
        if server is not None:
            task = server.iserver.time_task  # (its loop sleeps a second between updates)
            if task is not None:
                task.cancel()
                try:
                    await task
                except asyncio.CancelledError:
                    pass
                server.iserver.time_task = None
            await server.stop()

    async def __aenter__(self) -> PlantServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.stop()

    @property
    def status(self) -> str:
        if self.sim.finished:
            return "finished"
        if self.shed_at is not None:
            return "shed"
        return "waiting" if self.lockstep else "running"

    async def _publish(self) -> None:
        """Write the current sample's values, all with one timestamp, the counter last."""
        from asyncua import ua

        server = self._server
        if server is None:
            return
        sim, kinds = self.sim, channel_names(self.scenario)
        values: dict[str, float] = dict(zip(kinds["v"], map(float, sim.position), strict=True))
        if not sim.finished:
            values.update(zip(kinds["y"], map(float, sim.y_measured), strict=True))
            values.update(zip(kinds["truth"], map(float, sim.y), strict=True))
            values.update(zip(kinds["r"], map(float, sim.setpoint), strict=True))
        if self.tamper is not None:
            values = self.tamper(sim.k, dict(values))
        ts: Any = datetime.now(UTC)

        def dv(value: Any, vtype: Any) -> Any:
            return ua.DataValue(ua.Variant(value, vtype), SourceTimestamp=ts, ServerTimestamp=ts)

        for name, value in values.items():
            await server.write_attribute_value(self._nid[name], dv(float(value), ua.VariantType.Double))
        await server.write_attribute_value(self._nid["status"], dv(self.status, ua.VariantType.String))
        await server.write_attribute_value(self._nid["sample"], dv(int(sim.k), ua.VariantType.Int64))

    def _advance(self) -> None:
        self.sim.step(self._command.copy())

    async def run(self) -> None:
        """Advance the plant until the run is finished (lockstep: on each step signal; real
        time: on the clock), publishing every sample. Cancel to stop early."""
        if self.lockstep:
            while not self.sim.finished:
                await self._wake.wait()
                self._wake.clear()
                if self._pending:
                    self._advance()
                    await self._publish()
                    self._pending = False
            return
        assert self.speed is not None
        period = 1.0 / self.speed
        due = time.monotonic() + period
        while not self.sim.finished:
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            self._check_watchdog(period)
            self._advance()
            await self._publish()
            due += period
            now = time.monotonic()
            if now > due:  # this machine could not keep up: count it, keep the schedule
                self.late_ticks += 1
                due = now + period


def _variant_type(name: str) -> Any:
    from asyncua import ua

    return getattr(ua.VariantType, name)


def _typed(vtype: Any) -> Callable[[str, Any], str | None]:
    """A check that a written value is a ``vtype`` scalar (``BadTypeMismatch`` otherwise)."""

    def check(name: str, variant: Any) -> str | None:
        if variant is None or variant.VariantType != vtype or variant.is_array or variant.Value is None:
            return "BadTypeMismatch"
        return None

    return check


def _cache_dir() -> Path:
    import asyncua

    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "backlash-mpc" / f"asyncua-{getattr(asyncua, '__version__', 'unknown')}-address-space"


async def _init_with_cache(server: Any) -> None:
    """``server.init()`` from a cached copy of OPC UA's standard address space where one
    exists (loading it takes seconds otherwise); the first server makes the cache (in a
    fresh directory renamed into place, so concurrent servers never see half of it)."""
    final = _cache_dir()
    shelf = final / "aspace"
    if shelf.is_file() or shelf.with_suffix(".db").is_file():
        try:
            await server.init(shelf)
            return
        except Exception as exc:  # noqa: BLE001 - an unreadable cache: remove it
            shutil.rmtree(final, ignore_errors=True)
            raise BacklashMPCError(
                f"the cached OPC UA address space in {final} could not be read ({type(exc).__name__}) "
                "and was removed; start again"
            ) from None
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".aspace-", dir=final.parent))
    except OSError:
        await server.init()
        return
    try:
        await server.init(tmp / "aspace")
        if not (tmp / "aspace").is_file() and not (tmp / "aspace.db").is_file():
            (tmp / "aspace").touch()  # (dbm.dumb writes aspace.dat/.dir; asyncua looks for aspace)
        os.replace(tmp, final)
    except OSError:
        pass  # another server made it first
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def parse_safe_command(text: str | None) -> dict[str, float] | None:
    """``--safe-command NAME=VALUE,...``

    Parameters
    ----------
    text : str or None
        The option's value.

    Returns
    -------
    dict of str to float or None
        The command per valve name; None when the option is not given.

    Raises
    ------
    ValidationError
        A part that is not ``NAME=NUMBER``.

    Examples
    --------
    >>> parse_safe_command("reflux=0.5, steam=-0.1"), parse_safe_command(None)
    ({'reflux': 0.5, 'steam': -0.1}, None)
    >>> parse_safe_command("reflux")
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: --safe-command: expected NAME=VALUE pairs ... got 'reflux'
    """
    if text is None:
        return None
    out: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ValidationError("--safe-command", "NAME=VALUE pairs separated by commas", text)
    return out


def server_command(scenario: Scenario, args: Any, security: Security) -> int:
    """``backlash-mpc serve-plant``: serve until Ctrl-C (the run's end leaves it serving
    the final sample).

    Parameters
    ----------
    scenario : Scenario
        The scenario whose plant is served.
    args : argparse.Namespace
        The parsed command line (``endpoint``, ``lockstep``, ``speed``, ``steps``,
        ``watchdog``, ``safe_command``).
    security : Security
        The server's security.

    Returns
    -------
    int
        0 (after Ctrl-C).

    Raises
    ------
    ValidationError
        Bad options (checked before anything listens), or an endpoint it cannot listen on.

    Examples
    --------
    The options are checked before a server is made:

    >>> from types import SimpleNamespace
    >>> from backlash_mpc.workflow.live.security import Security
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> args = SimpleNamespace(endpoint="opc.tcp://127.0.0.1:4840", lockstep=False, speed=None,
    ...                        steps=None, watchdog=5, safe_command=None)
    >>> server_command(load_scenario("wood-berry-cycle"), args, Security(anonymous=True))
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ValidationError: --lockstep/--speed: expected exactly one of them, got 'neither'
    """
    server = PlantServer(
        scenario,
        args.endpoint,
        security,
        lockstep=args.lockstep,
        speed=args.speed,
        steps=args.steps,
        watchdog=args.watchdog,
        safe_command=parse_safe_command(args.safe_command),
    )

    async def main() -> None:
        # Ctrl-C and a service manager's SIGTERM stop it, also where it was started with SIGINT
        # ignored (a shell's background job: Python then raises no KeyboardInterrupt)
        task, loop = asyncio.current_task(), asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                if task is not None:
                    loop.add_signal_handler(sig, task.cancel)
            except (NotImplementedError, RuntimeError):  # not the main thread, or no signals here
                pass
        async with server:
            mode = "lockstep" if server.lockstep else f"{server.speed:g} samples/s"
            how = (
                "anonymous" if security.anonymous else f"Basic256Sha256 sign & encrypt, user {security.user}"
            )
            print(
                f"serving {scenario.name} on {server.endpoint.url} "
                f"({mode}, {server.sim.steps} samples, {how})",
                flush=True,
            )
            await server.run()
            print(f"run finished after {server.sim.steps} samples; serving the final state (Ctrl-C to stop)")
            await asyncio.Event().wait()

    try:
        asyncio.run(main())
    except (KeyboardInterrupt, asyncio.CancelledError):
        print(f"stopped at sample {server.sim.k}", flush=True)
    return 0


__all__ = ["PlantServer", "Tamper", "server_command"]
