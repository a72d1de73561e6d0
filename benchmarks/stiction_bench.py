"""The stiction hybrid's rows of ``backlash-mpc bench`` on their own (the bench runs them after
the hybrid's; this writes only them):

    python benchmarks/stiction_bench.py --out docs/bench/stiction [--quick] [--case CASE]

On ``shell-e1`` (the default) the sticky valve is the stiction-true study's Shell valve: u2
with ``f_s = 0.05`` (twice the case's backlash), ``f_d = 0`` and ``f_d = f_s/2``. Writes
``stiction.json`` and ``stiction.md`` (the section of ``bench.md``) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from backlash_mpc.bench.command import bench_case
from backlash_mpc.bench.report import clean, machine, versions
from backlash_mpc.bench.sections import FULL, QUICK
from backlash_mpc.bench.stiction import stiction_markdown, stiction_section


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--case", default="shell-e1", help="a shipped case or scenario file with a backlash valve"
    )
    args = ap.parse_args()
    base = bench_case(args.case)
    at_start = machine()
    doc = stiction_section(
        base, QUICK if args.quick else FULL, lambda m: print(m, file=sys.stderr, flush=True)
    )
    command = f"python benchmarks/stiction_bench.py --out DIR --case {args.case}" + (
        " --quick" if args.quick else ""
    )
    doc = clean({"command": command, "machine": at_start, "versions": versions(), **doc})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stiction.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    mc = doc["machine"]
    head = f"# Stiction hybrid MPC benchmark\n\n`{command}` on {mc['cpu']} ({mc['cores']} cores"
    head += f", load {mc['load_average_1min_at_start']:.2g} at start).\n"
    (out / "stiction.md").write_text(head + stiction_markdown(doc), encoding="utf-8")
    for t in doc["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        print(f"{verdict:8s} {t['description']}: {t['measured']!r} ({t['detail']})")


if __name__ == "__main__":
    main()
