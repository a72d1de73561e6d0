"""The hybrid MPC's rows of ``backlash-mpc bench`` on their own (the bench runs them after the
MIQP's sections; this writes only them):

    python benchmarks/hybrid_bench.py --out docs/bench/hybrid [--quick]

Writes ``hybrid.json`` and ``hybrid.md`` (the section of ``bench.md``) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from backlash_mpc.bench.hybrid import hybrid_markdown, hybrid_section
from backlash_mpc.bench.report import clean, machine, versions
from backlash_mpc.bench.sections import FULL, QUICK
from backlash_mpc.workflow.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    base = load_scenario("shell-e1")
    doc = hybrid_section(
        base, QUICK if args.quick else FULL, args.quick, lambda m: print(m, file=sys.stderr, flush=True)
    )
    doc = clean({"machine": machine(), "versions": versions(), **doc})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "hybrid.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    mc = doc["machine"]
    head = "# Hybrid MPC benchmark\n\n`python benchmarks/hybrid_bench.py --out DIR`"
    head += f" on {mc['cpu']} ({mc['cores']} cores).\n"
    (out / "hybrid.md").write_text(head + hybrid_markdown(doc), encoding="utf-8")
    for t in doc["targets"]:
        verdict = "–" if t["met"] is None else ("met" if t["met"] else "NOT met")
        print(f"{verdict:8s} {t['description']}: {t['measured']!r} ({t['detail']})")


if __name__ == "__main__":
    main()
