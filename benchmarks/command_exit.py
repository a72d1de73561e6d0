"""How long a ``backlash-mpc`` process takes to end after its command is done (issue 25):

    python benchmarks/command_exit.py [--pairs 3]

Runs ``backlash-mpc cases`` in fresh processes with numpy, pandas, matplotlib and Dask
loaded (as a sweep has them), through ``cli.main`` (the interpreter's exit searches every
object for cycles) and through ``cli.run`` (``main``, then ``gc.freeze``), alternately; each
child writes the time at which the command returned, and the time to the process's end is
printed for each run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time


def exit_time(entry: str) -> float:
    """Seconds from ``cli.<entry>()`` returning to the end of its process."""
    code = (
        "import sys, time\n"
        "import backlash_mpc.workflow.sweep, distributed, matplotlib.figure, pandas\n"
        "from backlash_mpc import cli\n"
        "sys.argv = ['backlash-mpc', 'cases']\n"
        f"cli.{entry}()\n"
        "sys.stderr.write(repr(time.time()))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    end = time.time()
    return end - float(done.stderr.strip().splitlines()[-1])


def main() -> None:
    """Alternated pairs of ``main`` and ``run``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=3)
    args = parser.parse_args()
    print(f"load {os.getloadavg()[0]:.2f}")
    for _ in range(args.pairs):
        print(f"main {exit_time('main'):.3f} s   run {exit_time('run'):.3f} s")


if __name__ == "__main__":
    main()
