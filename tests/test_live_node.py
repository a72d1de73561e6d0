"""The live loop against an OPC UA stack we did not write: node-opcua (npm).

The tests install node-opcua themselves, once per machine, into
``~/.cache/backlash-mpc/node-opcua-VERSION`` (or under ``$XDG_CACHE_HOME``) with npm; they
need Node.js and npm and fail (not skip) without them. Every server listens on 127.0.0.1
and is stopped here."""

from __future__ import annotations

import asyncio
import fcntl
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from backlash_mpc.cli import main
from backlash_mpc.workflow.live.security import CLIENT_URI, SERVER_URI, Security, ensure_certificate
from backlash_mpc.workflow.live.server import PlantServer
from test_live import TEXT, scenario, url, with_server

pytestmark = pytest.mark.timeout(300)

NODE_OPCUA = "2.186.4"
HERE = Path(__file__).resolve().parent / "node"
PASSWORD = "node-pass-7"


def node_opcua() -> Path:
    """The directory whose node_modules holds node-opcua (installed by npm on first use)."""
    for tool in ("node", "npm"):
        if shutil.which(tool) is None:
            pytest.fail(f"the node-opcua tests need {tool} (Node.js) on the PATH")
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "backlash-mpc"
    final = base / f"node-opcua-{NODE_OPCUA}"
    if (final / "node_modules" / "node-opcua" / "package.json").is_file():
        return final
    base.mkdir(parents=True, exist_ok=True)
    with open(base / ".node-opcua.lock", "w") as lock:  # (one install for all test workers)
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (final / "node_modules" / "node-opcua" / "package.json").is_file():
            return final
        tmp = Path(tempfile.mkdtemp(prefix=".node-opcua-", dir=base))
        try:
            done = subprocess.run(
                ["npm", "install", "--prefix", str(tmp), f"node-opcua@{NODE_OPCUA}"]
                + ["--no-audit", "--no-fund", "--loglevel=error"],
                capture_output=True,
                text=True,
                timeout=600,
            )
            if done.returncode != 0:
                pytest.fail(f"npm install node-opcua@{NODE_OPCUA} failed:\n{done.stdout}\n{done.stderr}")
            os.replace(tmp, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def node(script: str, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "NODE_PATH": str(node_opcua() / "node_modules")}
    return subprocess.Popen(
        ["node", str(HERE / script), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


def offline_outputs(sc: Any, n: int) -> np.ndarray:
    """The outputs the plant gives for the node client's commands."""
    from backlash_mpc.sim.simulation import PlantSimulator

    sim = PlantSimulator(
        sc.model(),
        sc.valve(),
        sc.steps,
        disturbances=sc.disturbances,
        setpoint=sc.settings.setpoint,
        setpoint_changes=sc.setpoint_changes,
        noise_std=sc.noise_std,
        seed=sc.seed,
    )
    ys = []
    for k in range(n):
        ys.append(sim.y_measured.copy())
        sim.step(np.array([0.1 * np.sin(k / 4), -0.05 * np.cos(k / 6)]))
    return np.array(ys)


@pytest.mark.parametrize("secure", [False, True], ids=["anonymous", "sign-and-encrypt"])
def test_a_node_opcua_client_drives_serve_plant_in_lockstep(tmp_path: Path, secure: bool) -> None:
    sc, endpoint, n = scenario(30), url(), 30
    certs = tmp_path / "certs"
    security = Security(anonymous=not secure, certs=certs if secure else None, password=PASSWORD)
    args: list[str] = []
    if secure:
        ensure_certificate(certs, "server", SERVER_URI)
        mine = ensure_certificate(tmp_path / "node-client", "client", CLIENT_URI)
        shutil.copyfile(mine.cert, certs / "trusted" / "node-client.der")  # the server trusts it
        pki = tmp_path / "node-pki"
        (pki / "trusted" / "certs").mkdir(parents=True)
        shutil.copyfile(
            certs / "server-cert.der", pki / "trusted" / "certs" / "plant.der"
        )  # and it the server
        args = [str(pki), str(mine.cert), str(mine.key), "operator", PASSWORD]

    async def body(_: PlantServer) -> tuple[int, str]:
        proc = await asyncio.to_thread(node, "drive_lockstep.js", endpoint, str(n), *args)
        out, _err = await asyncio.to_thread(proc.communicate, None, 240)
        return proc.returncode, out

    code, out = asyncio.run(with_server(PlantServer(sc, endpoint, security, lockstep=True), body))
    assert code == 0, out
    doc = json.loads(next(line for line in out.splitlines() if line.startswith('{"y"')))
    np.testing.assert_array_equal(np.array(doc["y"]), offline_outputs(sc, n))  # Doubles: exact
    assert doc["refused"] == ["BadOutOfRange", "BadTypeMismatch"]  # per item, nothing applied


MAPPING = """\
[nodes]
"y.xD" = "ns=1;s=AI101.PV"
"y.xB" = "ns=1;s=AI102.PV"
"c.reflux" = "ns=1;s=FIC101.OP"
"c.steam" = "ns=1;s=FIC102.OP"
sample = "ns=1;s=Cycle"
"""


class NodePlant:
    """tests/node/plant_server.js in its own process (started trusting ``trusted``)."""

    def __init__(self, tmp_path: Path, trusted: Path | None) -> None:
        self.port = url().rsplit(":", 1)[1]
        self.pki, self.cert = tmp_path / "plant-pki", tmp_path / "plant-cert.der"
        own = node_opcua() / "plant-own"  # (its key made once: RSA key generation takes seconds)
        if own.is_dir():
            shutil.copytree(own, self.pki / "own")
        if trusted is not None:
            (self.pki / "trusted" / "certs").mkdir(parents=True)
            shutil.copyfile(trusted, self.pki / "trusted" / "certs" / "controller.der")
        self.proc = node(
            "plant_server.js", self.port, str(self.pki), "50", "operator", PASSWORD, str(self.cert)
        )
        assert self.proc.stdout is not None
        lines = []
        for line in self.proc.stdout:
            lines.append(line)
            if line.startswith("listening"):
                break
        else:
            raise AssertionError("".join(lines))
        if not own.is_dir():
            tmp = Path(tempfile.mkdtemp(prefix=".plant-own-", dir=own.parent))
            shutil.copytree(self.pki / "own", tmp / "own")
            try:
                os.replace(tmp / "own", own)
            except OSError:
                pass  # another worker made it first
            shutil.rmtree(tmp, ignore_errors=True)

    def close(self) -> str:
        self.proc.terminate()
        return self.proc.communicate(timeout=20)[0]


def control_against(tmp_path: Path, plant: NodePlant, certs: Path, out: Path) -> int:
    (tmp_path / "nodes.toml").write_text(MAPPING, encoding="utf-8")
    (certs / "trusted").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(plant.cert, certs / "trusted" / "plant.der")
    sc_file = tmp_path / "live.toml"
    sc_file.write_text(TEXT.replace("STEPS", "40").replace("NOISE", "0.0"), encoding="utf-8")
    pw = tmp_path / "pw.txt"
    pw.write_text(PASSWORD + "\n", encoding="utf-8")
    pw.chmod(0o600)
    return main(
        ["control", str(sc_file), "--strategy", "standard", "--endpoint", f"opc.tcp://127.0.0.1:{plant.port}"]
        + ["--certs", str(certs), "--password-file", str(pw), "--nodes", str(tmp_path / "nodes.toml")]
        + ["--steps", "25", "--out", str(out), "--connect-timeout", "20"]
    )


def test_control_runs_a_node_opcua_plant_with_float_nodes_and_no_status(tmp_path: Path) -> None:
    """ns=1 string ids, Float OP nodes, a UInt32 counter, no status node, no period: the
    client reads the data types, writes Floats, polls at a bounded rate and records."""
    certs = tmp_path / "certs"
    mine = ensure_certificate(certs, "client", CLIENT_URI)
    plant = NodePlant(tmp_path, trusted=mine.cert)
    try:
        code = control_against(tmp_path, plant, certs, tmp_path / "out")
    finally:
        log = plant.close()
    assert code == 0, log
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text(encoding="utf-8"))
    live = doc["strategies"]["standard"]["live"]
    assert live["samples"] == 25 and live["stopped"] is None
    rows = (tmp_path / "out" / "trajectories.csv").read_text(encoding="utf-8").splitlines()
    assert len(rows) == 26 and "BadTypeMismatch" not in log


def test_a_refused_client_certificate_is_reported_as_such(tmp_path: Path, capsys: Any) -> None:
    certs = tmp_path / "certs"
    ensure_certificate(certs, "client", CLIENT_URI)
    plant = NodePlant(tmp_path, trusted=None)  # it does not trust this client
    try:
        code = control_against(tmp_path, plant, certs, tmp_path / "out")
    finally:
        plant.close()
    err = capsys.readouterr().err
    assert code == 2 and "refused this client's certificate" in err and "client-cert.der" in err
    assert "trust list" in err and not (tmp_path / "out").exists()


if __name__ == "__main__":  # (pre-install node-opcua: python tests/test_live_node.py)
    print(node_opcua())
    sys.exit(0)
