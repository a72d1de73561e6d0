// A plant's OPC UA server of another make (node-opcua), for tests/test_live_node.py:
// string ids in ns=1 as a DCS has them, Float OP nodes, a cycle counter and no status.
// The "plant" is two first-order lags of the OP values, advanced every PERIOD ms.
// Usage: node plant_server.js PORT PKI_DIR PERIOD_MS USER PASSWORD SERVER_CERT_OUT
"use strict";
const fs = require("fs");
const path = require("path");
const opcua = require("node-opcua");

async function main() {
    const [port, pki, periodMs, user, password, certOut] = process.argv.slice(2);
    const manager = new opcua.OPCUACertificateManager({
        rootFolder: pki,
        automaticallyAcceptUnknownCertificate: false,
    });
    await manager.initialize();
    const server = new opcua.OPCUAServer({
        port: Number(port),
        hostname: "127.0.0.1",
        alternateHostname: ["127.0.0.1"],
        serverCertificateManager: manager,
        securityModes: [opcua.MessageSecurityMode.SignAndEncrypt],
        securityPolicies: [opcua.SecurityPolicy.Basic256Sha256],
        allowAnonymous: false,
        userManager: { isValidUser: (u, p) => u === user && p === password },
        maxConnectionsPerEndpoint: 4,
    });
    await server.initialize();
    const ns = server.engine.addressSpace.getOwnNamespace(); // ns=1
    const device = ns.addObject({ organizedBy: server.engine.addressSpace.rootFolder.objects, browseName: "Plant" });
    const state = { op: [0, 0], pv: [0, 0], cycle: 0, written: 0 };
    const float = (id, get, set) =>
        ns.addVariable({
            componentOf: device,
            nodeId: `s=${id}`,
            browseName: id,
            dataType: "Float",
            minimumSamplingInterval: 10,
            accessLevel: set ? "CurrentRead | CurrentWrite" : "CurrentRead",
            userAccessLevel: set ? "CurrentRead | CurrentWrite" : "CurrentRead",
            value: {
                get: () => new opcua.Variant({ dataType: opcua.DataType.Float, value: get() }),
                set: set
                    ? (v) => {
                          if (v.dataType !== opcua.DataType.Float) return opcua.StatusCodes.BadTypeMismatch;
                          set(v.value);
                          state.written += 1;
                          return opcua.StatusCodes.Good;
                      }
                    : undefined,
            },
        });
    float("FIC101.OP", () => state.op[0], (x) => (state.op[0] = x));
    float("FIC102.OP", () => state.op[1], (x) => (state.op[1] = x));
    float("AI101.PV", () => state.pv[0]);
    float("AI102.PV", () => state.pv[1]);
    ns.addVariable({
        componentOf: device,
        nodeId: "s=Cycle",
        browseName: "Cycle",
        dataType: "UInt32",
        minimumSamplingInterval: 10,
        value: { get: () => new opcua.Variant({ dataType: opcua.DataType.UInt32, value: state.cycle }) },
    });
    ns.addVariable({
        componentOf: device,
        nodeId: "s=Writes",
        browseName: "Writes",
        dataType: "UInt32",
        value: { get: () => new opcua.Variant({ dataType: opcua.DataType.UInt32, value: state.written }) },
    });
    setInterval(() => {
        state.pv[0] += 0.2 * (0.8 * state.op[0] - 0.3 * state.op[1] - state.pv[0]);
        state.pv[1] += 0.2 * (0.5 * state.op[0] - 0.6 * state.op[1] - state.pv[1]);
        state.cycle += 1;
    }, Number(periodMs));
    await server.start();
    fs.mkdirSync(path.dirname(certOut), { recursive: true });
    fs.writeFileSync(certOut, server.getCertificate());
    console.log(`listening ${server.getEndpointUrl()}`);
}

main().catch((err) => {
    console.error(err);
    process.exit(1);
});
