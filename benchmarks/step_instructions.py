"""The paper-size step's instructions, load-independent (issue 25): callgrind's counts of
replayed ``MPC.step`` calls, split by shared object.

    valgrind --tool=callgrind --instr-atstart=no --collect-atstart=no \\
        --callgrind-out-file=/tmp/step.cg python benchmarks/step_instructions.py \\
        [--kind miqp|hybrid] [--steps 300] [--blocks 4]
    python benchmarks/step_instructions.py --summarize /tmp/step.cg.1 --per 1200

The first records the bench's paper-size closed loop (shell-strong-irv, M = 1, the case's
largest backlash valve; ``--kind hybrid``: the hybrid MPC's mixed-integer case, as
``paper_step.py`` times them), then replays its measurements and setpoints ``--blocks`` times
on the same controller, reset between blocks, and has callgrind collect only the replayed
steps (with the loop around them, about 950 instructions a step): its client requests come
from a small C helper built here with the system's C compiler and ``valgrind/callgrind.h``.
It prints the sum of the replayed objectives (the same to the last bit for trees that step
alike). Outside valgrind the requests do nothing. The second prints the collected
instructions per step (``--per``: steps × blocks) by shared object, and the inclusive counts
of DAQP's solve and update. To compare two trees, run it with ``PYTHONPATH=DIR/src`` for the
other (after one run outside valgrind, so that numba's cache holds its kernels).
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import re
import subprocess
import tempfile
from pathlib import Path
from typing import Any

HELPER = """#include <valgrind/callgrind.h>
void cg_instr(void) { CALLGRIND_START_INSTRUMENTATION; }
void cg_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void cg_dump(void) { CALLGRIND_DUMP_STATS_AT("replay"); }
"""


def client_requests() -> Any:
    """The helper's functions (start instrumenting, toggle collecting, dump), or None when it
    cannot be built here."""
    tmp = Path(tempfile.mkdtemp())
    (tmp / "cg.c").write_text(HELPER, encoding="utf-8")
    lib = tmp / "libcg.so"
    built = subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(tmp / "cg.c")], check=False)
    return ctypes.CDLL(str(lib)) if built.returncode == 0 else None


def record(kind: str, steps: int) -> tuple[Any, tuple[Any, Any], list[tuple[Any, Any]]]:
    """The closed loop's controller, its reset arguments and each step's inputs (copies)."""
    import numpy as np

    from backlash_mpc.bench.hybrid import COMMAND_PENALTY
    from backlash_mpc.bench.instances import Recorder, cell_scenario, paper_valve, simulate_recorded
    from backlash_mpc.control.base import Measurement
    from backlash_mpc.plant.plant import Plant
    from backlash_mpc.workflow.scenario import load_scenario
    from backlash_mpc.workflow.strategies import build_strategy

    class Keep(Recorder):
        def reset(self, u0: Any = None, command0: Any = None) -> None:
            self.init = (np.array(u0), np.array(command0))
            self.inputs: list[tuple[Any, Any]] = []
            super().reset(u0, command0)

        def step(self, y: Any, r: Any = None) -> Any:
            pos = None if y.positions is None else np.array(y.positions)
            self.inputs.append((Measurement(np.array(y.outputs), pos, y.measured_disturbances), np.array(r)))
            return super().step(y, r)

    base = load_scenario("shell-strong-irv")
    sc = cell_scenario(base, 1, paper_valve(base))
    model, valve = sc.model(), sc.valve()
    options = {"encoding": sc.encoding, "binary_horizon": None} if kind == "miqp" else COMMAND_PENALTY
    strategy = build_strategy(kind, Plant(model, valve), sc.settings, **options)
    rec = Keep(strategy.controller)
    simulate_recorded(sc, model, valve, rec, steps)
    return rec.mpc, rec.init, rec.inputs


def replay(kind: str, steps: int, blocks: int) -> None:
    """Record, then replay ``blocks`` times with callgrind collecting the steps alone."""
    import numpy as np

    cg = client_requests()
    mpc, init, inputs = record(kind, steps)
    step = mpc.step
    mpc.reset(*init)
    mpc.ensure_prepared()
    for y, r in inputs:  # (warm: the same code paths before collecting)
        step(y, r)
    if cg is not None:
        cg.cg_instr()
    sums = []
    for _ in range(blocks):
        mpc.reset(*init)
        objectives = []
        if cg is not None:
            cg.cg_toggle()
        for y, r in inputs:
            objectives.append(step(y, r).objective)
        if cg is not None:
            cg.cg_toggle()
        sums.append(float(np.nansum(objectives)))
    if cg is not None:
        cg.cg_dump()
    same = all(s == sums[0] for s in sums)
    note = "" if cg is not None else " (no client requests: the helper could not be built)"
    print(
        f"{kind}: {blocks} x {steps} steps replayed, objectives' sum {sums[0]:.15e},"
        f" blocks alike {same}{note}"
    )


def summarize(path: Path, per: int) -> None:
    """Self instructions by shared object and DAQP's inclusive counts, per step."""
    names: dict[str, dict[str, str]] = {"ob": {}, "fn": {}, "fl": {}}
    kinds = {"ob": "ob", "cob": "ob", "fn": "fn", "cfn": "fn", "fl": "fl", "fi": "fl", "fe": "fl"}
    kinds.update(cfi="fl", cfl="fl")
    own: collections.Counter[str] = collections.Counter()
    calls: collections.Counter[str] = collections.Counter()
    ob = fn = callee = ""
    in_call = False
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        key, eq, rest = line.partition("=")
        if eq and key in kinds:
            m = re.match(r"\((\d+)\)(?: (.*))?", rest)
            table = names[kinds[key]]
            name = rest if m is None else table.setdefault(m.group(1), m.group(2) or "")
            if key == "ob":
                ob = name
            elif key == "fn":
                fn = name
            elif key == "cfn":
                callee = name
        elif key == "calls":
            in_call = True
        elif line[:1].isdigit() or line[:1] in "+-*":
            parts = line.split()
            if len(parts) < 2:
                continue
            if in_call:
                in_call = False
                if callee != fn:
                    calls[callee] += int(parts[1])
            else:
                own[ob.rsplit("/", 1)[-1]] += int(parts[1])
    total = sum(own.values())
    print(f"{total / per:,.0f} instructions a step ({per} steps)")
    for name, count in own.most_common(12):
        label = name if name not in ("", "???") else "(compiled code: numba)"
        print(f"  {count / per:10,.0f}  {100 * count / total:5.1f} %  {label}")
    for fname in ("daqp_solve", "daqp_update_ldp"):
        print(f"  inclusive {fname}: {calls[fname] / per:,.0f}")


def main() -> None:
    """Replay (under valgrind) or summarize a callgrind file."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", choices=("miqp", "hybrid"), default="miqp")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--summarize", type=Path, default=None)
    ap.add_argument("--per", type=int, default=1200)
    args = ap.parse_args()
    if args.summarize is not None:
        summarize(args.summarize, args.per)
    else:
        replay(args.kind, args.steps, args.blocks)


if __name__ == "__main__":
    main()
