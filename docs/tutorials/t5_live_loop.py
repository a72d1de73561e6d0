"""
The live loop over OPC UA
=========================

``backlash-mpc serve-plant`` runs a scenario's plant (its valves with their backlash, the
disturbances, the noise) as an OPC UA server, and ``backlash-mpc control`` runs one
strategy's controller as a client against it or against a real plant's server that exposes
the same signals. This tutorial needs a server, so the site shows it without running it;
every line runs as it stands on one machine (loopback only). The full guide, with the
security model and how to map a real server's nodes, is :doc:`/live-loop`.
"""

# %%
# A plant server and a controller, in lockstep
# --------------------------------------------
# In lockstep the plant advances one sample each time the client has written its commands,
# so the run is deterministic and gives the offline ``simulate`` result bit for bit. The
# client retries its first connection for ``--connect-timeout`` seconds, so it may start
# before the server is ready.
import subprocess
import sys
from pathlib import Path

ENDPOINT = "opc.tcp://127.0.0.1:4840"
server = subprocess.Popen(
    [
        sys.executable,
        "-m",
        "backlash_mpc.cli",
        "serve-plant",
        "wood-berry-cycle",
        "--endpoint",
        ENDPOINT,
        "--lockstep",
        "--allow-anonymous",
    ]
)
try:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "backlash_mpc.cli",
            "control",
            "wood-berry-cycle",
            "--strategy",
            "miqp",
            "--endpoint",
            ENDPOINT,
            "--lockstep",
            "--allow-anonymous",
            "--out",
            "out/live",
            "--force",
        ],
        check=True,
    )
finally:
    server.terminate()
    server.wait()

# %%
# What the client wrote
# ---------------------
# The same files as ``backlash-mpc simulate``: ``metrics.json`` (with the live loop's own
# counts: lost connections, bad measurements, missed deadlines), ``trajectories.csv``, the
# figure and ``report.md``.
import json  # noqa: E402

metrics = json.loads(Path("out/live/metrics.json").read_text())
m = metrics["strategies"]["miqp"]
print("IAE", m["iae_weighted"], "| limit cycle:", m["limit_cycle_verdict"])

# %%
# Real time and security
# ----------------------
# Without ``--lockstep`` the server advances on the wall clock (``--speed`` samples per
# second) and the client must write each command within its deadline; a late step holds the
# last command and is counted. By default both sides insist on Basic256Sha256 sign and
# encrypt with certificates from ``--certs DIR`` and a user name and password (the password
# from the ``BACKLASH_MPC_OPCUA_PASSWORD`` environment variable or ``--password-file``);
# ``--allow-anonymous`` is accepted on a loopback endpoint only::
#
#     export BACKLASH_MPC_OPCUA_PASSWORD='choose-one'
#     backlash-mpc serve-plant wood-berry-cycle --endpoint opc.tcp://127.0.0.1:4840 \
#         --speed 20 --certs ~/opcua-certs &
#     backlash-mpc control wood-berry-cycle --strategy miqp \
#         --endpoint opc.tcp://127.0.0.1:4840 --certs ~/opcua-certs --out out/live
