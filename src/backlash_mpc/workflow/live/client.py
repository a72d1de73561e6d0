"""The controller as an OPC UA client: each sample read the outputs (and the positions
where the strategy uses them), step the controller, write the commands.

What it does when things go wrong (each counted in ``LiveRun.stats`` and marked in the
per-sample status):

- **first connection**: retried with back-off until ``connect_timeout``;
- **connection lost** (``comms_lost``): the server holds the last command it got; the
  client reconnects with back-off (up to ``backoff_max`` between attempts) and resumes at
  the server's current sample. In real time the samples it did not see are rows with no
  measurement (a gap in the trajectory); its controller is stepped with no measurement
  for each of them, so it holds and its model stays in time with the plant. In lockstep
  the plant waits, so nothing is lost: the client writes its pending command again. After
  ``comms_timeout`` without the server it stops and keeps what it recorded;
- **a stale or non-finite value** (``bad_measurement``): a value with a bad status, not
  a finite number, or (on the project's plant server) not refreshed for this sample. The
  controller is given no measurement and holds its last command;
- **a missed deadline** (real time; ``deadline_missed``): a step whose command would be
  written later than ``deadline`` × the period after its sample was seen is not written,
  so the plant holds the last command; samples the client never saw because it was late
  count the same way. The controller is not rolled back: its next move starts from the
  command it computed, so that move reaches the valve one sample late;
- **never NaN or out of range**: a command that is not finite holds the last one written
  and one outside the command limits is clipped (``unsafe_commands``), whatever the
  controller returned.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..._extras import require
from ...control.base import Measurement
from ...errors import BacklashMPCError, ValidationError
from ...sim.results import SimulationResult
from ...sim.simulation import PlantSimulator
from ..scenario import Scenario
from ..strategies import Strategy
from .nodes import VALVE_FIELDS, NodeMap, channel_names, default_node_map, resolve
from .security import (
    CLIENT_URI,
    Security,
    ensure_certificate,
    fingerprint,
    parse_endpoint,
    trusted_fingerprints,
)

_log = logging.getLogger(__name__)

#: the statuses the live loop adds to the controller's own
COMMS_LOST, DEADLINE_MISSED, BAD_MEASUREMENT = "comms_lost", "deadline_missed", "bad_measurement"


class LiveError(BacklashMPCError, RuntimeError):
    """The live loop cannot run: no connection, a server that does not fit the scenario or
    the strategy, a refused write."""


class CommsLost(Exception):
    """Internal: the connection failed during a request."""


class PlantRestarted(Exception):
    """Internal: the server's sample counter went back (a fresh plant behind it)."""


@dataclass(frozen=True)
class LiveOptions:
    """How the client runs.

    ``steps``: samples to run (default: the scenario's, at most what the server has
    left). ``deadline``: fraction of the period by which a step's command must be written
    (real time). Times in seconds.
    """

    endpoint: str
    security: Security
    lockstep: bool = False
    steps: int | None = None
    node_map: NodeMap | None = None
    connect_timeout: float = 10.0
    request_timeout: float = 2.0
    comms_timeout: float = 30.0
    backoff_first: float = 0.05
    backoff_max: float = 2.0
    deadline: float = 0.5


@dataclass
class LiveRun:
    """What the client recorded: the trajectory (``NaN`` where nothing was seen) and the
    loop's counts and events."""

    result: SimulationResult
    stats: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Snapshot:
    k: int
    status: str
    y: np.ndarray  # measured, NaN where bad
    truth: np.ndarray | None
    r: np.ndarray | None
    v: np.ndarray | None
    c: np.ndarray | None
    bad: list[str]
    seen: float  # monotonic time the read came back


_PERMANENT = {"BadOutOfRange", "BadInvalidState", "BadTypeMismatch", "BadUserAccessDenied", "BadNotWritable"}


def _is_permanent(exc: BaseException) -> bool:
    return type(exc).__name__ in _PERMANENT


class LoopClient:
    """Run one strategy of a scenario against a plant server. Use :meth:`run`."""

    def __init__(self, scenario: Scenario, strategy: Strategy, options: LiveOptions) -> None:
        require("live", "the OPC UA loop client")
        self.scenario, self.strategy, self.options = scenario, strategy, options
        if scenario.plant.measured_disturbances:  # (no nodes carry them: the controller would hold)
            raise ValidationError(
                "plant.disturbances.measured",
                "no measured disturbances: the live loop does not serve them",
                list(scenario.plant.measured_disturbances),
            )
        self.endpoint = parse_endpoint(options.endpoint)
        options.security.check_endpoint(self.endpoint)
        self.node_map = options.node_map or default_node_map(scenario)
        self.kinds = channel_names(scenario)
        self.valve = strategy.valve
        self.m, self.p = len(scenario.input_names), len(scenario.output_names)
        self._client: Any = None
        #: called with one line once the loop is connected and running
        self.announce: Callable[[str], None] | None = None
        self._nid: dict[str, Any] = {}
        self.period: float | None = self.node_map.period
        self._clock0: float | None = None
        self.stats: dict[str, Any] = {
            "mode": "lockstep" if options.lockstep else "realtime",
            "endpoint": options.endpoint,
            "connect_attempts": 0,
            "reconnects": 0,
            "outages": [],
            COMMS_LOST: 0,
            DEADLINE_MISSED: 0,
            BAD_MEASUREMENT: 0,
            "unsafe_commands": 0,
            "rewritten_commands": 0,
            "interrupted": False,
            "gave_up": False,
            "plant_restarted": None,
        }

    # --- connection -------------------------------------------------------------------

    async def _connect_once(self) -> None:
        from asyncua import Client, ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        opts, sec = self.options, self.options.security
        self.stats["connect_attempts"] += 1
        client = Client(self.endpoint.url, timeout=opts.request_timeout)
        client.name = "backlash-mpc controller"
        if not sec.anonymous:
            assert sec.certs is not None
            files = ensure_certificate(sec.certs, "client", CLIENT_URI)
            client.application_uri = CLIENT_URI
            endpoints = await asyncio.wait_for(
                client.connect_and_get_server_endpoints(), opts.request_timeout
            )
            mode = ua.MessageSecurityMode.SignAndEncrypt
            match = [
                e
                for e in endpoints
                if e.SecurityMode == mode and e.SecurityPolicyUri == SecurityPolicyBasic256Sha256.URI
            ]
            if not match:
                raise LiveError(
                    f"{self.endpoint.url}: the server offers no Basic256Sha256 sign & encrypt endpoint"
                )
            der = match[0].ServerCertificate
            if fingerprint(der) not in trusted_fingerprints(files.trusted):
                raise LiveError(
                    f"{self.endpoint.url}: the server's certificate (SHA-256 {fingerprint(der)}) is not in "
                    f"{files.trusted}; copy the server's certificate there if you trust it"
                )
            await client.set_security(
                SecurityPolicyBasic256Sha256,
                str(files.cert),
                str(files.key),
                server_certificate=der,
                mode=mode,
            )
            if sec.user:  # (without one the client offers no credentials at all)
                client.set_user(sec.user)
                client.set_password(sec.password)
        await asyncio.wait_for(client.connect(), opts.request_timeout + 1.0)
        self._client = client
        try:
            self._nid = await resolve(client, self.node_map)
        except BaseException:
            await self._drop()
            raise

    async def _drop(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            try:
                await asyncio.wait_for(client.disconnect(), 1.0)
            except Exception:  # noqa: BLE001 - the connection is already gone
                pass

    async def _connect(self, timeout: float, first: bool) -> bool:
        """Connect, retrying with back-off for up to ``timeout`` s; False if that failed."""
        delay, start, last = self.options.backoff_first, time.monotonic(), "no attempt"
        while True:
            try:
                await self._connect_once()
                return True
            except LiveError:
                raise
            except Exception as exc:  # noqa: BLE001 - any failure to connect is retried
                last = f"{type(exc).__name__}: {exc}"
                if _is_permanent(exc) or "IdentityToken" in type(exc).__name__:
                    raise LiveError(f"{self.endpoint.url}: the server refused the session ({last})") from None
            if time.monotonic() - start + delay > timeout:
                if first:
                    raise LiveError(f"{self.endpoint.url}: could not connect within {timeout:g} s ({last})")
                return False
            await asyncio.sleep(delay)
            delay = min(2 * delay, self.options.backoff_max)

    # --- requests ---------------------------------------------------------------------

    async def _read(self, names: list[str]) -> list[Any]:
        from asyncua import ua

        if self._client is None:
            raise CommsLost("not connected")
        try:
            return list(
                await self._client.uaclient.read_attributes(
                    [self._nid[n] for n in names], ua.AttributeIds.Value
                )
            )
        except Exception as exc:  # noqa: BLE001 - classified below
            raise CommsLost(f"{type(exc).__name__}: {exc}") from exc

    async def _write(self, names: list[str], values: list[Any]) -> None:
        from asyncua import ua

        if self._client is None:
            raise CommsLost("not connected")
        dvs = [
            ua.DataValue(ua.Variant(v, ua.VariantType.Int64 if isinstance(v, int) else ua.VariantType.Double))
            for v in values
        ]
        try:
            results = await self._client.uaclient.write_attributes(
                [self._nid[n] for n in names], dvs, ua.AttributeIds.Value
            )
        except Exception as exc:  # noqa: BLE001
            if _is_permanent(exc):
                raise LiveError(f"the server refused the write of {', '.join(names)}: {exc}") from None
            raise CommsLost(f"{type(exc).__name__}: {exc}") from exc
        for name, status in zip(names, results, strict=True):
            if not status.is_good():
                raise LiveError(f"the server refused the write of {name}: {status.name}")

    # --- the server's description -----------------------------------------------------

    async def _check_server(self) -> int:
        """Check mode, channels and valves against the scenario and strategy; return the
        number of samples the server has left (or None-like large number)."""
        nm = self.node_map
        if not nm.simulator:
            if self.options.lockstep and not (nm.has("step") and nm.has("sample")):
                raise LiveError("--lockstep needs 'step' and 'sample' nodes in the mapping file")
            self._check_valves(
                self.scenario.valve(), "the scenario's valves (the server does not publish its own)"
            )
            return 10**12
        names = ["info.mode", "info.speed", "info.steps", "info.scenario"]
        valve_names = [f"valve.{i}.{f}" for i in self.scenario.input_names for f in VALVE_FIELDS]
        try:
            dvs = await self._read(names + valve_names)
        except CommsLost as exc:
            raise LiveError(
                f"{self.endpoint.url}: lost while reading the server's description ({exc})"
            ) from None
        values: list[Any] = [dv.Value.Value if dv.Value is not None else None for dv in dvs]
        missing = [n for n, dv in zip(names + valve_names, dvs, strict=True) if not dv.StatusCode.is_good()]
        if missing:
            raise LiveError(
                f"the server has no node {missing[0]}: is it serving this scenario "
                f"({', '.join(self.scenario.input_names)} → {', '.join(self.scenario.output_names)})?"
            )
        mode, speed, steps, name = values[:4]
        if self.options.lockstep and mode != "lockstep":
            raise LiveError(f"--lockstep: the server runs in {mode} ({speed:g} samples/s); drop --lockstep")
        if not self.options.lockstep and mode == "lockstep":
            raise LiveError("the server runs in lockstep: pass --lockstep")
        if mode != "lockstep":
            self.period = 1.0 / float(speed)
        arr = np.asarray(values[4:], dtype=float).reshape(self.m, len(VALVE_FIELDS))
        from ...plant.valves import Valve

        fields = dict(zip(VALVE_FIELDS, arr.T, strict=True))
        served = Valve(
            fields["backlash"],
            fields["command_min"],
            fields["command_max"],
            stiction_static=fields["stiction_static"],
            stiction_dynamic=fields["stiction_dynamic"],
        )
        self._check_valves(served, f"the valves of the server's plant ({name})")
        self.stats["server_scenario"] = name
        return int(steps)

    def _check_valves(self, served: Any, what: str) -> None:
        mine = self.valve
        for f in VALVE_FIELDS:
            a, b = np.asarray(getattr(mine, f), float), np.asarray(getattr(served, f), float)
            if not np.allclose(a, b, rtol=0, atol=1e-12):
                j = int(np.argmax(np.abs(a - b)))
                inp = self.scenario.input_names[j]
                raise LiveError(
                    f"strategy {self.strategy.name!r} needs plant valves with {f} {a.tolist()}, but {what} "
                    f"have {b.tolist()} (input {inp}: {a[j]:g} against {b[j]:g})"
                    + (
                        "; 'ideal' is the loop without backlash or stiction and can only run against "
                        "such a plant"
                        if self.strategy.name == "ideal" and f != "command_min" and f != "command_max"
                        else ""
                    )
                )

    # --- one sample -------------------------------------------------------------------

    def _snapshot_names(self) -> list[str]:
        names = ["sample", "status"] if self.node_map.has("sample") else []
        for kind in ("y", "truth", "r", "v", "c"):
            names += [n for n in self.kinds[kind] if self.node_map.has(n)]
        return names

    async def _snapshot(self) -> _Snapshot:
        names = self._snapshot_names()
        for _attempt in range(4):
            dvs = dict(zip(names, await self._read(names), strict=True))
            snap = self._decode(dvs)
            if snap is not None:
                return snap
        # values newer than the counter four times running: take the last read as it is
        return self._decode(dvs, settle=True)  # type: ignore[return-value]

    def _decode(self, dvs: dict[str, Any], settle: bool = False) -> _Snapshot | None:
        seen = time.monotonic()
        counter = dvs.get("sample")
        stamp = None
        if counter is not None:
            if not counter.StatusCode.is_good() or counter.Value is None:
                raise CommsLost("the sample counter has a bad status")
            k = int(counter.Value.Value)
            stamp = counter.SourceTimestamp if self.node_map.simulator else None
            status = dvs["status"].Value.Value if dvs["status"].Value is not None else ""
        else:
            k, status = -1, "running"

        bad: list[str] = []

        def value(name: str, check: bool) -> float:
            dv = dvs[name]
            x = dv.Value.Value if dv.Value is not None else None
            ok = dv.StatusCode.is_good() and isinstance(x, float) and math.isfinite(x)
            if ok and check and stamp is not None and dv.SourceTimestamp < stamp:
                ok = False  # older than the counter: left from an earlier sample
            if not ok:
                if check:
                    bad.append(name)
                return float("nan")
            return float(x)  # type: ignore[arg-type]

        if stamp is not None and not settle and status != "finished":
            # written values first, the counter last: a value newer than it is mid-publish
            if any(
                dvs[n].SourceTimestamp is not None and dvs[n].SourceTimestamp > stamp
                for n in self.kinds["y"] + self.kinds["v"]
            ):
                return None
        finished = status == "finished"
        y = np.array([value(n, not finished) for n in self.kinds["y"]])

        def optional(kind: str, check: bool) -> np.ndarray | None:
            names = self.kinds[kind]
            if not all(self.node_map.has(n) for n in names):
                return None
            return np.array([value(n, check) for n in names])

        return _Snapshot(
            k,
            status,
            y,
            optional("truth", False) if not finished else None,
            optional("r", False) if not finished else None,
            optional("v", True),
            optional("c", False),
            bad,
            seen,
        )

    async def _wait_for(self, k: int, after: float | None, budget: float) -> _Snapshot:
        """The first snapshot at sample ``k`` or later (real time: sleeping until shortly
        before the sample is due)."""
        period = self.period
        if not self.node_map.has("sample"):  # the client's own clock: sample k due at t0 + k·period
            assert period is not None  # (a mapping without a counter has a period)
            if self._clock0 is None:
                self._clock0 = time.monotonic() - k * period
            await asyncio.sleep(max(0.0, self._clock0 + k * period - time.monotonic()))
            snap = await self._snapshot()
            snap.k = k
            return snap
        if not self.options.lockstep and period is not None and after is not None:
            await asyncio.sleep(max(0.0, after + 0.8 * period - time.monotonic()))
        poll = 2e-4 if period is None else min(max(period / 50, 2e-4), 5e-3)
        start = time.monotonic()
        while True:
            snap = await self._snapshot()
            if snap.k < k - 1 and k > 0:
                raise PlantRestarted(f"the server's sample counter went back from {k - 1} to {snap.k}")
            if snap.k >= k or snap.status == "finished":
                return snap
            if time.monotonic() - start > budget:
                raise CommsLost(f"the server stayed at sample {snap.k} for {budget:g} s")
            await asyncio.sleep(poll)

    # --- the loop ---------------------------------------------------------------------

    async def run(self, stop: asyncio.Event | None = None) -> LiveRun:
        """Connect, run the samples, record; returns what was recorded (also after a stop
        request, an outage the client gave up on, or the server's run ending)."""
        stop = stop or asyncio.Event()
        opts = self.options
        await self._connect(opts.connect_timeout, first=True)
        try:
            left = await self._check_server()
            return await self._loop(stop, left)
        finally:
            await self._drop()

    async def _reconnect(self, rec: _Recorder, k: int, reason: str) -> bool:
        """After a failed request at sample ``k``: reconnect with back-off."""
        t0 = time.monotonic()
        _log.warning("comms lost at sample %d: %s", k, reason)
        await self._drop()
        ok = await self._connect(self.options.comms_timeout, first=False)
        self.stats["outages"].append(
            {
                "sample": rec.k0 + k,
                "seconds": round(time.monotonic() - t0, 3),
                "reason": reason,
                "resumed": ok,
            }
        )
        if ok:
            self.stats["reconnects"] += 1
        else:
            self.stats["gave_up"] = True
        return ok

    async def _deliver(
        self, rec: _Recorder, k: int, reason: str, names: list[str], values: list[Any], command: np.ndarray
    ) -> bool | None:
        """After a write of sample ``k``'s commands failed: reconnect and find out whether
        the server got them. In lockstep a server still at sample k did not, and the write
        is made again (as often as it takes); in real time the command nodes are read back.
        Returns whether the command reached the plant (``None``: gave up)."""
        k_abs = rec.k0 + k
        while True:
            if not await self._reconnect(rec, k, reason):
                return None
            try:
                again = await self._snapshot()
                if not self.options.lockstep:
                    return again.c is not None and bool(np.array_equal(again.c, command))
                if again.k < k_abs:
                    raise PlantRestarted(f"the server's sample counter went back from {k_abs} to {again.k}")
                if again.k > k_abs:  # it advanced: the step signal (and the commands) arrived
                    return True
                self.stats["rewritten_commands"] += 1
                await self._write(names, values)
                return True
            except CommsLost as exc:
                reason = str(exc)

    async def _loop(self, stop: asyncio.Event, left: int) -> LiveRun:
        opts, ctrl, sc = self.options, self.strategy.controller, self.scenario
        lockstep = opts.lockstep
        cmin, cmax = self.valve.command_min, self.valve.command_max
        snap = await self._wait_for(0, None, opts.comms_timeout)

        def start_values(snap: _Snapshot) -> tuple[np.ndarray, np.ndarray]:
            v0 = snap.v if snap.v is not None and np.all(np.isfinite(snap.v)) else self.valve.reset()
            c0 = snap.c if snap.c is not None and np.all(np.isfinite(snap.c)) else v0
            return v0, c0

        v0, c0 = start_values(snap)
        ctrl.reset(v0.copy(), c0.copy())
        for part in (ctrl, getattr(ctrl, "controller", None)):  # the compiled step set up now
            prepare = getattr(part, "prepare", None)
            if callable(prepare):
                prepare()
        if not lockstep:  # a compiled step's first call loads it (about 0.5 s): not in the loop
            r0 = snap.r if snap.r is not None and np.all(np.isfinite(snap.r)) else sc.settings.setpoint
            ctrl.step(snap.y if not snap.bad else np.full(self.p, np.nan), r0)
            snap = await self._snapshot()  # and start from where the plant is now
            v0, c0 = start_values(snap)
            ctrl.reset(v0.copy(), c0.copy())
        k0 = max(snap.k, 0)
        N = min(opts.steps or sc.steps, left - k0 if self.node_map.simulator else 10**12)
        if N < 1:
            raise LiveError(f"the server's run is over (sample {snap.k} of {left}); restart it")
        rec = _Recorder(self, k0, N)
        uses_position = bool(getattr(ctrl, "uses_position", False))
        held = np.clip(c0.copy(), cmin, cmax)  # what the server holds
        nan_y = np.full(self.p, np.nan)
        if self.announce is not None:
            self.announce(
                f"connected to {self.endpoint.url} ({self.stats['mode']}): "
                f"running {N} samples from sample {k0}"
            )
        k, after = 0, None
        while k < N and not stop.is_set():
            try:
                snap = await self._wait_for(
                    k0 + k, after, opts.comms_timeout if lockstep or self.period is None else 5 * self.period
                )
            except CommsLost as exc:
                if not await self._reconnect(rec, k, str(exc)):
                    break
                rec.lost = True
                continue
            except PlantRestarted as exc:
                self.stats["plant_restarted"] = str(exc)
                break
            if snap.status == "finished" and snap.k < k0 + k:
                break
            if snap.c is not None and np.all(np.isfinite(snap.c)):
                held = snap.c.copy()
            # samples that went by unseen (real time): held, the controller kept in time
            while k0 + k < snap.k and k < N:
                reason = COMMS_LOST if rec.lost else DEADLINE_MISSED
                res = ctrl.step(nan_y, rec.setpoint(k, None))
                rec.row(k, None, None, res, held, reason)
                k += 1
            rec.lost = False
            if k >= N or snap.status == "finished":
                if k > 0 and snap.v is not None:
                    rec.position(k - 1, snap.v)
                break
            if k > 0 and snap.v is not None:
                rec.position(k - 1, snap.v)
            r = rec.setpoint(k, snap.r)
            ym = snap.y if not snap.bad else nan_y
            res = ctrl.step(Measurement(ym, snap.v if uses_position else None), r)
            command = np.asarray(res.command, dtype=float)
            if not np.all(np.isfinite(command)) or np.any(command < cmin) or np.any(command > cmax):
                self.stats["unsafe_commands"] += 1
                command = np.clip(np.where(np.isfinite(command), command, held), cmin, cmax)
            status = BAD_MEASUREMENT if snap.bad else None
            after = snap.seen
            late = (
                not lockstep
                and self.period is not None
                and time.monotonic() - snap.seen > opts.deadline * self.period
            )
            if late:
                rec.row(k, snap, r, res, held, DEADLINE_MISSED)
                k += 1
                continue
            names = list(self.kinds["c"]) + (["step"] if lockstep else [])
            values: list[Any] = [float(x) for x in command] + ([k0 + k] if lockstep else [])
            try:
                await self._write(names, values)
            except CommsLost as exc:
                try:
                    delivered = await self._deliver(rec, k, str(exc), names, values, command)
                except PlantRestarted as restarted:
                    self.stats["plant_restarted"] = str(restarted)
                    rec.row(k, snap, r, res, held, COMMS_LOST)
                    k += 1
                    break
                if delivered is None:  # gave up
                    rec.row(k, snap, r, res, held, COMMS_LOST)
                    k += 1
                    break
                if not delivered:
                    rec.row(k, snap, r, res, held, COMMS_LOST)
                    rec.lost = True
                    k += 1
                    continue
            held = command
            rec.row(k, snap, r, res, command, status)
            k += 1
        if stop.is_set():
            self.stats["interrupted"] = True
        elif k >= N and rec.n > 0 and np.any(~np.isfinite(rec.V[rec.n - 1])):
            # the position after the last command, shown at the next sample
            try:
                snap = await self._wait_for(k0 + N, after, opts.request_timeout + (self.period or 0.0) * 2)
                if snap.v is not None:
                    rec.position(N - 1, snap.v)
            except (CommsLost, PlantRestarted):
                pass
        return rec.finish()


class _Recorder:
    """Preallocated per-sample arrays of the client's run."""

    def __init__(self, client: LoopClient, k0: int, N: int) -> None:
        m, p = client.m, client.p
        self.client, self.k0, self.N = client, k0, N
        nan = np.nan
        self.Y, self.YM, self.R = np.full((N, p), nan), np.full((N, p), nan), np.full((N, p), nan)
        self.U, self.C, self.V = np.full((N, m), nan), np.full((N, m), nan), np.full((N, m), nan)
        self.status = np.empty(N, dtype=object)
        self.success = np.zeros(N, dtype=bool)
        self.objective, self.solve_time = np.full(N, nan), np.full(N, nan)
        self.nodes = np.zeros(N, dtype=np.int64)
        self.n = 0
        self.lost = False
        self._schedule: np.ndarray | None = None

    def setpoint(self, k: int, served: np.ndarray | None) -> np.ndarray:
        if served is not None and np.all(np.isfinite(served)):
            return served
        if self._schedule is None:  # the scenario's own schedule (a server without r nodes)
            sc = self.client.scenario
            self._schedule = PlantSimulator(
                sc.model(),
                sc.valve(),
                max(self.k0 + self.N, sc.steps),
                setpoint=sc.settings.setpoint,
                setpoint_changes=sc.setpoint_changes,
                setpoint_profiles=sc.setpoint_profiles,
            ).r
        return self._schedule[self.k0 + k]

    def position(self, k: int, v: np.ndarray) -> None:
        self.V[k] = v

    def row(
        self, k: int, snap: _Snapshot | None, r: np.ndarray | None, res: Any, command: Any, status: str | None
    ) -> None:
        stats = self.client.stats
        if snap is not None:
            self.YM[k] = snap.y
            self.Y[k] = snap.truth if snap.truth is not None else snap.y
        self.R[k] = r if r is not None else self.setpoint(k, None)
        self.U[k] = res.intended
        self.C[k] = command
        own = status is None
        self.status[k] = res.status if own else status
        self.success[k] = bool(res.success) if own else False
        if status is not None:
            stats[status] += 1
        self.objective[k] = res.objective
        self.solve_time[k] = res.solve_time
        self.nodes[k] = res.nodes
        self.n = max(self.n, k + 1)

    def finish(self) -> LiveRun:
        client, n = self.client, self.n
        sc, valve = client.scenario, client.valve
        Ts = sc.sample_time
        status = self.status[:n].astype(str) if n else np.zeros(0, dtype=str)
        measured = all(client.node_map.has(name) for name in client.kinds["v"])
        V = self.V[:n] if measured else self.C[:n].copy()  # no positioner: v taken as c
        result = SimulationResult(
            strategy=client.strategy.name,
            sample_time=Ts,
            time=(self.k0 + np.arange(n, dtype=float)) * Ts,
            y=self.Y[:n],
            y_measured=self.YM[:n],
            r=self.R[:n],
            u=self.U[:n],
            c=self.C[:n],
            v=V,
            w=np.full((n, len(sc.plant.disturbance_names)), np.nan),
            input_disturbance=np.full((n, client.m), np.nan),
            status=status,
            success=self.success[:n].copy(),
            objective=self.objective[:n],
            solve_time=self.solve_time[:n],
            nodes=self.nodes[:n],
            command_min=valve.command_min.copy(),
            command_max=valve.command_max.copy(),
            backlash=valve.backlash.copy(),
            input_names=sc.input_names,
            output_names=sc.output_names,
            disturbance_names=sc.plant.disturbance_names,
            info={**client.strategy.info, "live": True},
        )
        stats = dict(client.stats)
        stats.update({"first_sample": self.k0, "samples": n, "samples_requested": self.N})
        stats["positions"] = "measured" if measured else "not measured: v is the command"
        if client.period is not None:
            stats["period_s"] = client.period
        return LiveRun(result, stats)


_PER_SAMPLE = (
    "time",
    "y",
    "y_measured",
    "r",
    "u",
    "c",
    "v",
    "w",
    "input_disturbance",
    "status",
    "success",
    "objective",
    "solve_time",
    "nodes",
)


def observed(result: SimulationResult) -> SimulationResult:
    """The samples of a live run with an output, a setpoint and a position (what the
    metrics are computed over; the others are gaps)."""
    import dataclasses

    ok = np.all(np.isfinite(result.y), axis=1) & np.all(np.isfinite(result.v), axis=1)
    ok &= np.all(np.isfinite(result.r), axis=1)
    if ok.all():
        return result
    return dataclasses.replace(result, **{name: getattr(result, name)[ok] for name in _PER_SAMPLE})


def validate_timeouts(options: LiveOptions) -> None:
    for name in ("connect_timeout", "request_timeout", "comms_timeout", "backoff_first", "backoff_max"):
        value = getattr(options, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValidationError(f"--{name.replace('_', '-')}", "seconds, > 0", value)
    if not 0 < options.deadline <= 1:
        raise ValidationError("--deadline", "a fraction of the period in (0, 1]", options.deadline)
    if options.steps is not None and (not isinstance(options.steps, int) or options.steps < 1):
        raise ValidationError("--steps", "a whole number >= 1", options.steps)


__all__ = [
    "BAD_MEASUREMENT",
    "COMMS_LOST",
    "DEADLINE_MISSED",
    "LiveError",
    "LiveOptions",
    "LiveRun",
    "LoopClient",
    "observed",
    "validate_timeouts",
]
