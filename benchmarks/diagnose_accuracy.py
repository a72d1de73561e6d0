"""How well ``backlash-mpc diagnose`` tells sticky valves from healthy ones (docs/diagnosis.md).

    python benchmarks/diagnose_accuracy.py [--quick] [--data DIR] [--out FILE]

1. Real records: the labelled plant records in ``../shared/data/plant-loops/`` (read from
   there, never copied; skipped with a message where absent): the confusion table and
   balanced accuracy of the combined verdict and of each detector, overall and per loop
   type; and leave-one-valve-out, where the joint fit's one threshold (BAND_SHARE) is chosen
   on the other valves' records only and the held-out valve is scored with it.
2. Simulated PI loops with known f_s, f_d (first order, second order, integrating; noise,
   setpoint steps, load steps and drift): median and largest errors, interval coverage, and
   the "stiction" rate on stiction-free loops, including loops that oscillate from an
   aggressive controller or an oscillating disturbance.
3. The run time per loop.

``--quick``: 8 real records and one simulated record per case (a smoke run). ``--seed N``:
other simulated records; ``--per N``: N sticky records per process (N/2 per stiction-free
case); ``--simulated-only``: skip the real records; ``--real-only``: skip the simulated ones;
``--records 18,24``: only those simulated records (by index; all are simulated, so they are the
full run's); ``--files A,B``: only the real records whose name contains ``A`` or ``B`` (a subset
while iterating; the tables then describe that subset only).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from backlash_mpc.sim import stiction_detectors as det
from backlash_mpc.sim.pi_loop import PROCESSES, simulate_loop
from backlash_mpc.workflow import diagnose as dg
from backlash_mpc.workflow.diagnose_data import LoopData, read_loop

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "plant-loops"
CLASSES = (det.STICTION, det.NO_STICTION)
NAMES = ("combined", "hammerstein", "cross_correlation", "curve_fit", "shape")
SHARES = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
#: The simulated records' seed (``--seed``: others, to see that a change is not tuned to these).
SEED = 20261220


def verdicts(
    d: dg.LoopDiagnosis, share: float | None = None, evidence: dg.Evidence | None = None
) -> dict[str, str]:
    """Every detector's verdict and the combined one; ``share`` re-decides the joint fit's,
    ``evidence`` replaces the combination's confusion tables."""
    out = {k: x.verdict for k, x in d.detectors.items()}
    if share is not None:
        saved = dg.BAND_SHARE
        dg.BAND_SHARE = share
        try:
            fit = d.fit if d.fit is not None else d.valve
            out["hammerstein"] = dg.hammerstein_verdict(fit, dg.op_span(d.data.op, d.data.segments)).verdict
        finally:
            dg.BAND_SHARE = saved
    out["combined"] = dg.combine({k: out[k] for k in ("hammerstein", *dg.OTHERS)}, evidence)[0]
    return out


def evidence(truth: list[str], said: list[dict[str, str]]) -> dg.Evidence:
    """The detectors' confusion tables on these records (the combination's evidence)."""

    def row(n: str, c: str) -> tuple[int, int, int]:
        k = [sum(1 for t, v in zip(truth, said, strict=True) if t == c and v[n] == w) for w in det.VERDICTS]
        return k[0], k[1], k[2]

    return {n: {c: row(n, c) for c in CLASSES} for n in ("hammerstein", *dg.OTHERS)}


def balanced(truth: list[str], pred: list[str]) -> float:
    recalls = []
    for c in CLASSES:
        idx = [i for i, t in enumerate(truth) if t == c]
        if idx:
            recalls.append(sum(pred[i] == c for i in idx) / len(idx))
    return float(np.mean(recalls)) if recalls else float("nan")


def confusion(truth: list[str], pred: list[str]) -> list[str]:
    lines = ["| label \\ verdict | stiction | no stiction | cannot tell |", "|---|---|---|---|"]
    for c in CLASSES:
        row = [sum(1 for t, p in zip(truth, pred, strict=True) if t == c and p == v) for v in det.VERDICTS]
        lines.append(f"| {c} | " + " | ".join(map(str, row)) + " |")
    return lines


def loop_type(valve: str) -> str:
    for tag, kind in (("FIC", "flow"), ("LIC", "level"), ("PIC", "pressure"), ("AIC", "analyser")):
        if tag in valve:
            return kind
    return "other"


def real_section(folder: Path, quick: bool, files: list[str] | None = None) -> list[str]:
    import pandas as pd

    labels = pd.read_csv(folder / "labels.csv")
    if files is not None:
        labels = labels[[any(f in name for f in files) for name in labels.file]]
    if quick:
        labels = pd.concat([labels[labels.label == c].head(4) for c in CLASSES])
    rows, times = [], []
    for _, r in labels.iterrows():
        t0 = time.process_time()
        d = dg.diagnose_loop(read_loop(folder / r.file))
        times.append(time.process_time() - t0)
        rows.append((r.file, r.valve, r.label, d))
        print(f"  {r.file:42s} {r.label:12s} -> {d.verdict}", file=sys.stderr)
    truth = [r[2] for r in rows]
    out = [f"## Real records ({len(rows)} from `{folder.name}/`, {len(set(r[1] for r in rows))} valves)", ""]
    table = [
        "| detector | balanced accuracy | stiction recall | no-stiction recall | cannot tell |",
        "|---|---|---|---|---|",
    ]
    preds = {n: [verdicts(r[3])[n] for r in rows] for n in NAMES}
    for n in NAMES:
        p = preds[n]
        rec = [
            sum(1 for t, q in zip(truth, p, strict=True) if t == c and q == c) / max(truth.count(c), 1)
            for c in CLASSES
        ]
        ct = sum(q == det.CANNOT_TELL for q in p) / len(p)
        table.append(f"| {n} | {balanced(truth, p):.2f} | {rec[0]:.2f} | {rec[1]:.2f} | {100 * ct:.0f} % |")
    out += table + ["", "Combined verdict:", ""] + confusion(truth, preds["combined"]) + [""]
    for n in NAMES[1:]:
        out += [f"{n}:", ""] + confusion(truth, preds[n]) + [""]
    out += ["Per loop type (balanced accuracy; recall of the one class where only one is present):", ""]
    out += ["| type | records | " + " | ".join(NAMES) + " |", "|---|---|" + "---|" * len(NAMES)]
    for kind in sorted({loop_type(r[1]) for r in rows}):
        idx = [i for i, r in enumerate(rows) if loop_type(r[1]) == kind]
        cells = [f"{balanced([truth[i] for i in idx], [preds[n][i] for i in idx]):.2f}" for n in NAMES]
        out.append(f"| {kind} | {len(idx)} | " + " | ".join(cells) + " |")
    # leave one valve out: BAND_SHARE, then the combination's confusion tables, from the other
    # valves' records only
    lovo: list[str] = [""] * len(rows)
    chosen = {}
    for valve in sorted({r[1] for r in rows}):
        train = [i for i, r in enumerate(rows) if r[1] != valve]
        score, tables = {}, {}
        for s in SHARES:
            said = [verdicts(rows[i][3], s) for i in train]
            tables[s] = evidence([truth[i] for i in train], said)
            combined = [verdicts(rows[i][3], s, tables[s])["combined"] for i in train]
            score[s] = balanced([truth[i] for i in train], combined)
        best = max(SHARES, key=lambda s: (score[s], -abs(s - dg.BAND_SHARE)))
        chosen[valve] = best
        for i, r in enumerate(rows):
            if r[1] == valve:
                lovo[i] = verdicts(r[3], best, tables[best])["combined"]
    ct = sum(q == det.CANNOT_TELL for q in lovo) / len(lovo)
    lovo_joint = [""] * len(rows)
    for valve in sorted({r[1] for r in rows}):
        train = [i for i, r in enumerate(rows) if r[1] != valve]
        score = {
            s: balanced([truth[i] for i in train], [verdicts(rows[i][3], s)["hammerstein"] for i in train])
            for s in SHARES
        }
        best = max(SHARES, key=lambda s: (score[s], -abs(s - dg.BAND_SHARE)))
        for i, r in enumerate(rows):
            if r[1] == valve:
                lovo_joint[i] = verdicts(r[3], best)["hammerstein"]
    out += [
        "",
        f"Leave one valve out (BAND_SHARE from {list(SHARES)}, then the combination's confusion "
        "tables, both from the other valves' records): combined verdict's balanced accuracy "
        f"**{balanced(truth, lovo):.2f}**, cannot tell {100 * ct:.0f} %; the joint fit's alone "
        f"{balanced(truth, lovo_joint):.2f}. BAND_SHARE chosen per held-out valve: "
        + ", ".join(f"{v} {s:g}" for v, s in chosen.items()),
        "",
        "The combined verdict above weighs the detectors by `diagnose.EVIDENCE`; the confusion "
        "tables this run gives are the ones printed per detector above.",
        "",
        f"Run time per record (CPU, one process): mean {np.mean(times):.1f} s, "
        f"largest {np.max(times):.1f} s.",
        "",
        "| file | label | verdict | f_s | f_d | process | " + " | ".join(NAMES[1:]) + " |",
        "|---|---|---|---|---|---|" + "---|" * (len(NAMES) - 1),
    ]
    for f, _, label, d in rows:
        v = d.valve.values
        fs = "–" if v.get("stiction_static") is None else f"{v['stiction_static']:.3g}"
        fd = "–" if v.get("stiction_dynamic") is None else f"{v['stiction_dynamic']:.3g}"
        kind = d.fit.process.kind if d.fit else "–"
        out.append(
            f"| {f} | {label} | {d.verdict} | {fs} | {fd} | {kind} | "
            + " | ".join(d.detectors[n].verdict for n in NAMES[1:])
            + " |"
        )
    return out + [""]


def sim_section(
    quick: bool, seed: int = SEED, per: int | None = None, records: set[int] | None = None
) -> list[str]:
    rng = np.random.default_rng(seed)
    per = per if per is not None else 1 if quick else 4
    cases: list[dict[str, object]] = []
    for proc in PROCESSES:
        for _ in range(per):
            fs = float(rng.uniform(0.5, 3.0))
            cases.append(dict(process=proc, f_static=fs, f_dynamic=fs * float(rng.choice([0.0, 0.5, 1.0]))))
        for kw in ({}, {"aggressive": True}, {"oscillating_disturbance": True}):
            cases += [dict(process=proc, **kw) for _ in range(max(1, per // 2))]
    errs: dict[str, list[float]] = {"stiction_static": [], "stiction_dynamic": []}
    cover = {"stiction_static": [0, 0], "stiction_dynamic": [0, 0]}
    free: dict[str, list[dict[str, str]]] = {}
    sticky: list[dict[str, str]] = []
    shares, times = [], []
    for index, case in enumerate(cases):
        rec = simulate_loop(rng, **case)  # type: ignore[arg-type]
        if records is not None and index not in records:
            continue  # simulated all the same, so that the chosen records are the full run's
        n = rec.op.shape[0]
        data = LoopData("sim", rec.op, rec.pv, rec.sp, np.arange(n, dtype=float), 1.0, [(0, n)], n, 0)
        t0 = time.process_time()
        d = dg.diagnose_loop(data)
        times.append(time.process_time() - t0)
        v = verdicts(d)
        if rec.stiction_static > 0:
            sticky.append(v)
            for q, true in (
                ("stiction_static", rec.stiction_static),
                ("stiction_dynamic", rec.stiction_dynamic),
            ):
                est, iv = d.valve.values.get(q), d.valve.intervals.get(q)
                cover[q][1] += 1
                if est is not None:
                    errs[q].append(abs(est - true) / max(rec.stiction_static, 1e-12))
                if iv is not None and iv[0] <= true <= iv[1]:
                    cover[q][0] += 1
        else:
            free.setdefault(rec.cause, []).append(v)
            shares.append(d.detectors["hammerstein"].extra.get("band_share_low", 0.0))
        iv = d.valve.intervals.get("stiction_static")
        held = (
            ""
            if rec.stiction_static == 0 or iv is None
            else f" f_s {rec.stiction_static:.3g} in [{iv[0]:.3g}, {iv[1]:.3g}]"
        )
        print(f"  sim #{index:<3d} {rec.process:12s} {rec.cause:24s} -> {d.verdict}{held}", file=sys.stderr)
    run = len(cases) if records is None else len(times)
    subset = "" if records is None else f", records {sorted(records)} only"
    out = [f"## Simulated PI loops ({run} records of 750 samples, seed {seed}{subset})", ""]
    for q in errs:
        e = errs[q]
        text = f"median {100 * np.median(e):.1f} %, largest {100 * np.max(e):.1f} %" if e else "no estimate"
        out.append(
            f"- {q}: error relative to the true f_s over {len(e)} of {cover[q][1]} sticky records "
            "with an estimate: "
            f"{text}; interval holds the truth in {cover[q][0]} of {cover[q][1]}"
        )
    hits = sum(v["combined"] == det.STICTION for v in sticky)
    out.append(f"- sticky records called stiction (combined): {hits} of {len(sticky)}")
    out += ["", 'Stiction-free records called "stiction", per detector:', ""]
    out += ["| cause | records | " + " | ".join(NAMES) + " |", "|---|---|" + "---|" * len(NAMES)]
    allfree = [v for vs in free.values() for v in vs]
    for cause, vs in [*free.items(), ("all", allfree)]:
        cells = [f"{sum(v[n] == det.STICTION for v in vs)}" for n in NAMES]
        out.append(f"| {cause} | {len(vs)} | " + " | ".join(cells) + " |")
    qs = np.quantile(shares, [0.5, 0.9, 1.0]) if shares else [np.nan] * 3
    out += [
        "",
        f"Joint fit on stiction-free records, lower end of f_s's interval / OP span: median {qs[0]:.2f}, "
        f"90 % {qs[1]:.2f}, largest {qs[2]:.2f} (BAND_SHARE = {dg.BAND_SHARE}).",
        "",
        f"Run time per record (CPU): mean {np.mean(times):.1f} s, largest {np.max(times):.1f} s.",
        "",
    ]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=None, help="also write the report here")
    ap.add_argument("--seed", type=int, default=SEED, help="seed of the simulated records")
    ap.add_argument("--per", type=int, default=None, help="sticky records per process (default 4)")
    ap.add_argument("--simulated-only", action="store_true", help="skip the real records")
    ap.add_argument("--real-only", action="store_true", help="skip the simulated records")
    ap.add_argument("--records", default=None, help="only these simulated records, by index (e.g. 18,24,25)")
    ap.add_argument("--files", default=None, help="only the real records whose name holds one of these (A,B)")
    args = ap.parse_args(argv)
    shown = argv if argv is not None else sys.argv[1:]
    lines = [
        "# Diagnosis accuracy",
        "",
        f"`python benchmarks/diagnose_accuracy.py{''.join(' ' + a for a in shown)}`",
        "",
    ]
    if args.simulated_only:
        pass
    elif (args.data / "labels.csv").is_file():
        files = None if args.files is None else [f for f in args.files.split(",") if f]
        lines += real_section(args.data, args.quick, files)
    else:
        msg = f"real records skipped: {args.data} (with labels.csv) is not there"
        print(msg, file=sys.stderr)
        lines += [msg, ""]
    if not args.real_only:
        chosen = None if args.records is None else {int(x) for x in args.records.split(",") if x.strip()}
        lines += sim_section(args.quick, args.seed, args.per, chosen)
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
