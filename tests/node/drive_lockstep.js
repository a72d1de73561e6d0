// A node-opcua client driving backlash-mpc's serve-plant in lockstep, for
// tests/test_live_node.py: for k = 0..N-1 it waits for sample k, reads the outputs, writes
// the commands c(k) = (0.1 sin(k/4), -0.05 cos(k/6)) and then k into `step`. Prints the
// outputs it read as JSON. With USER, it uses Basic256Sha256 Sign&Encrypt and logs in.
// Usage: node drive_lockstep.js URL N [PKI_DIR CERT KEY USER PASSWORD]
"use strict";
const opcua = require("node-opcua");

async function main() {
    const [url, n, pki, cert, key, user, password] = process.argv.slice(2);
    const secure = Boolean(user);
    const options = { endpointMustExist: false, connectionStrategy: { maxRetry: 20, initialDelay: 100 } };
    if (secure) {
        options.securityMode = opcua.MessageSecurityMode.SignAndEncrypt;
        options.securityPolicy = opcua.SecurityPolicy.Basic256Sha256;
        options.certificateFile = cert;
        options.privateKeyFile = key;
        options.applicationUri = "urn:backlash-mpc:node-opcua-test-client";
        options.clientCertificateManager = new opcua.OPCUACertificateManager({
            rootFolder: pki,
            automaticallyAcceptUnknownCertificate: false,
        });
    }
    const client = opcua.OPCUAClient.create(options);
    await client.connect(url);
    const session = await client.createSession(
        secure ? { type: opcua.UserTokenType.UserName, userName: user, password } : undefined
    );
    const ns = (await session.readNamespaceArray()).indexOf("urn:backlash-mpc:plant");
    const id = (name) => `ns=${ns};s=${name}`;
    const ys = [];
    for (let k = 0; k < Number(n); k++) {
        for (;;) {
            const dv = await session.read({ nodeId: id("sample"), attributeId: opcua.AttributeIds.Value });
            const v = dv.value.value; // an Int64 comes as [high, low]
            if ((Array.isArray(v) ? v[0] * 4294967296 + v[1] : Number(v)) === k) break;
            await new Promise((r) => setTimeout(r, 1));
        }
        const read = await session.read(
            ["y.xD", "y.xB"].map((name) => ({ nodeId: id(name), attributeId: opcua.AttributeIds.Value }))
        );
        ys.push(read.map((dv) => dv.value.value));
        const c = [0.1 * Math.sin(k / 4), -0.05 * Math.cos(k / 6)];
        const double = (value) => ({ value: { dataType: opcua.DataType.Double, value } });
        const statuses = await session.write([
            { nodeId: id("c.reflux"), attributeId: opcua.AttributeIds.Value, value: double(c[0]) },
            { nodeId: id("c.steam"), attributeId: opcua.AttributeIds.Value, value: double(c[1]) },
            {
                nodeId: id("step"),
                attributeId: opcua.AttributeIds.Value,
                value: {
                    value: new opcua.Variant({
                        dataType: opcua.DataType.Int64,
                        arrayType: opcua.VariantArrayType.Scalar,
                        value: [0, k],
                    }),
                },
            },
        ]);
        const bad = statuses.filter((s) => s.value !== 0);
        if (bad.length) throw new Error(`write refused at sample ${k}: ${statuses.map((s) => s.name)}`);
    }
    // a write that must be refused item by item: NaN for one command, a Float for the other
    const refused = await session.write([
        { nodeId: id("c.reflux"), attributeId: opcua.AttributeIds.Value, value: { value: { dataType: opcua.DataType.Double, value: NaN } } },
        { nodeId: id("c.steam"), attributeId: opcua.AttributeIds.Value, value: { value: { dataType: opcua.DataType.Float, value: 0.1 } } },
    ]);
    console.log(JSON.stringify({ y: ys, refused: refused.map((s) => s.name) }));
    await session.close();
    await client.disconnect();
}

main().catch((err) => {
    console.error(err);
    process.exit(1);
});
