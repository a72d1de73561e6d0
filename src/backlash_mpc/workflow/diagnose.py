"""``backlash-mpc diagnose``: is a loop's valve sticky, from its historian record alone
(``docs/diagnosis.md``).

Per loop: the oscillation test first (the project's cycle detector), then the joint
valve-and-process fit (:mod:`backlash_mpc.sim.hammerstein`) and the established detectors
(:mod:`backlash_mpc.sim.stiction_detectors`), each with its own verdict, and one combined
verdict from them, each detector's verdict weighed by how often it is right on labelled
records (:func:`combine`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..sim import stiction_detectors as det
from ..sim.hammerstein import HammersteinFit, fit_hammerstein
from ..sim.valve_profile import FLAT_PROFILE, ValveEstimate
from .diagnose_data import LoopData

#: The band (f_s) the joint fit must show, at the lower end of its 95 % interval, as a share
#: of the controller output's span (:func:`op_span`), to say "stiction". From the stiction
#: rule: between two slips in opposite directions the command travels at least
#: ``f_s + f_d``, so in a stick-slip cycle (whose span is that travel) a sticky valve's
#: ``f_s`` is between about a third and the whole of the span (a half for pure backlash);
#: half of the backlash case is the bound. A healthy valve's band is near 0.
#: ``benchmarks/diagnose_accuracy.py`` prints what the fit finds on simulated stiction-free
#: loops. (Setpoint steps widen the span and make the bound stricter.)
BAND_SHARE = 0.25

#: The detectors beside the joint fit, in the order reported.
OTHERS = ("cross_correlation", "curve_fit", "shape")
#: Per detector, per label, the counts of its three verdicts (order of ``det.VERDICTS``).
Evidence = dict[str, dict[str, tuple[int, int, int]]]
#: The two labels, in the order of :data:`EVIDENCE`'s tables.
CLASSES = (det.STICTION, det.NO_STICTION)
#: The evidence the combined verdict weighs (:func:`combine`): for each detector, how many
#: records labelled ``"stiction"`` and ``"no stiction"`` it called "stiction", "no stiction"
#: and "cannot tell". These are the confusion tables of ``benchmarks/diagnose_accuracy.py
#: --real-only`` on the 53 labelled plant records (``docs/diagnose-accuracy.md``; the run at
#: commit 168d6ae); the benchmark's leave-one-valve-out score estimates them again without
#: the held-out valve's records.
EVIDENCE: Evidence = {
    "hammerstein": {det.STICTION: (25, 2, 0), det.NO_STICTION: (1, 24, 1)},
    "cross_correlation": {det.STICTION: (0, 0, 27), det.NO_STICTION: (0, 8, 18)},
    "curve_fit": {det.STICTION: (0, 0, 27), det.NO_STICTION: (1, 0, 25)},
    "shape": {det.STICTION: (26, 1, 0), det.NO_STICTION: (10, 15, 1)},
}


@dataclass(frozen=True)
class LoopDiagnosis:
    """Every detector's verdict on one record, and the combined one (:func:`diagnose_loop`).

    Parameters
    ----------
    data : LoopData
        The record.
    verdict : str
        ``"stiction"``, ``"no stiction"`` or ``"cannot tell"``.
    reason : str
        How the detectors' verdicts combined to it.
    fit : HammersteinFit or None
        The joint valve-and-process fit; ``None`` when it failed.
    valve : ValveEstimate
        The valve's bands ``f_s``, ``f_d`` (OP units) with their intervals, or why not.
    oscillation : Detection
        Whether the loop oscillates regularly.
    detectors : dict of str to Detection
        ``hammerstein`` (the joint fit's own verdict), ``cross_correlation``,
        ``curve_fit`` and ``shape``.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> flat.verdict, flat.fit is None, flat.valve.reason
    ('no stiction', True, 'the controller output never moved')
    """

    data: LoopData
    verdict: str
    reason: str
    fit: HammersteinFit | None
    valve: ValveEstimate
    oscillation: det.Detection
    detectors: dict[str, det.Detection]


def op_span(op: np.ndarray, segments: list[tuple[int, int]] | None = None) -> float:
    """The controller output's span: the largest of its segments' 2–98 % percentile ranges.

    Parameters
    ----------
    op : ndarray, shape (N,)
        The controller output.
    segments : list of (int, int), optional
        Index ranges of contiguous data (default the whole record).

    Returns
    -------
    float
        In OP units.

    Examples
    --------
    >>> import numpy as np
    >>> round(op_span(np.arange(100.0)), 1), round(op_span(np.arange(100.0), [(0, 50)]), 2)
    (95.0, 47.04)
    """
    x = np.asarray(op, dtype=float)
    spans = [
        float(np.percentile(x[a:b], 98) - np.percentile(x[a:b], 2))
        for a, b in segments or [(0, x.size)]
        if b > a
    ]
    return max(spans, default=0.0)


def hammerstein_verdict(fit: HammersteinFit | ValveEstimate, span: float) -> det.Detection:
    """The joint fit's own verdict (see :data:`BAND_SHARE`).

    Parameters
    ----------
    fit : HammersteinFit or ValveEstimate
        The fit, or the estimate saying why there is none.
    span : float
        The OP's span (:func:`op_span`).

    Returns
    -------
    Detection
        ``"stiction"`` when the lower end of ``f_s``'s interval is at least
        ``BAND_SHARE`` of the span, ``"no stiction"`` when ``f_s`` is below it, else
        ``"cannot tell"``.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> hammerstein_verdict(flat.valve, 10.0).reason
    'the controller output never moved'
    """
    if not isinstance(fit, HammersteinFit):
        return det.Detection(det.CANNOT_TELL, None, fit.reason)
    v = fit.valve
    gain = (fit.sse_linear - fit.sse) / max(fit.sse_linear, 1e-300)
    extra = {"fit_gain": gain}
    if v.reason == FLAT_PROFILE:
        return det.Detection(det.CANNOT_TELL, None, FLAT_PROFILE, extra)
    iv = v.intervals.get("stiction_static")
    low = iv[0] if iv is not None else v.lower_bounds.get("stiction_static", 0.0)
    share = low / span if span > 0 else 0.0
    extra["band_share_low"] = share
    if share >= BAND_SHARE:
        return det.Detection(
            det.STICTION,
            share,
            f"band at least {100 * share:.0f} % of the OP span, removes {100 * gain:.0f} % of the SSE",
            extra,
        )
    if iv is None:
        return det.Detection(det.CANNOT_TELL, share, v.reason, extra)
    fs = v.values["stiction_static"] or 0.0
    if fs / span >= BAND_SHARE:
        return det.Detection(
            det.CANNOT_TELL, share, "a wide band, but its interval reaches down to a narrow one", extra
        )
    return det.Detection(
        det.NO_STICTION,
        share,
        f"band {100 * fs / span:.0f} % of the OP span, removes {100 * gain:.1f} % of the SSE",
        extra,
    )


def log_odds(verdicts: dict[str, str], evidence: Evidence | None = None) -> float:
    """The natural log of the odds of stiction that the detectors' verdicts give together.

    Each detector's verdict ``v`` adds ``log P(v | stiction) − log P(v | no stiction)``, the
    probabilities from its confusion table (``evidence``, default :data:`EVIDENCE`) with one
    record added to every cell (Laplace's rule, so that a verdict never seen in one class is
    not proof); the detectors are taken as independent given the valve's state, and the two
    states as equally likely (the Bayesian combination of classifiers through their confusion
    matrices). A detector missing from ``evidence`` adds nothing.

    Parameters
    ----------
    verdicts : dict of str to str
        Each detector's verdict, by name (``hammerstein`` the joint fit's).
    evidence : dict, optional
        Per detector, per label, the counts of its three verdicts (order of
        :data:`~backlash_mpc.sim.stiction_detectors.VERDICTS`).

    Returns
    -------
    float

    Examples
    --------
    >>> round(log_odds({"hammerstein": "stiction"}), 2), round(log_odds({"shape": "stiction"}), 2)
    (2.53, 0.86)
    """
    table = EVIDENCE if evidence is None else evidence
    total = 0.0
    for name, verdict in verdicts.items():
        if name not in table:
            continue
        k = det.VERDICTS.index(verdict)
        p = [(table[name][c][k] + 1) / (sum(table[name][c]) + len(det.VERDICTS)) for c in CLASSES]
        total += float(np.log(p[0] / p[1]))
    return total


def combine(verdicts: dict[str, str], evidence: Evidence | None = None) -> tuple[str, str]:
    """The combined verdict from every detector's: the sign of their :func:`log_odds`.

    "cannot tell" where no detector decided or the evidence is balanced.

    Parameters
    ----------
    verdicts : dict of str to str
        Each detector's verdict, by name (``hammerstein`` the joint fit's).
    evidence : dict, optional
        The confusion tables weighed (default :data:`EVIDENCE`).

    Returns
    -------
    verdict : str
    reason : str

    Examples
    --------
    >>> combine({"hammerstein": "stiction", "curve_fit": "cannot tell", "shape": "no stiction"})[0]
    'stiction'
    >>> combine({"hammerstein": "cannot tell", "cross_correlation": "cannot tell", "shape": "no stiction"})[0]
    'no stiction'
    >>> combine({"hammerstein": "cannot tell", "shape": "cannot tell"})[0]
    'cannot tell'
    """
    said = ", ".join(f"{k}: {v}" for k, v in verdicts.items())
    if all(v == det.CANNOT_TELL for v in verdicts.values()):
        return det.CANNOT_TELL, f"no detector could tell ({said})"
    odds = log_odds(verdicts, evidence)
    if odds == 0.0:
        return det.CANNOT_TELL, f"the detectors' evidence is balanced ({said})"
    verdict = det.STICTION if odds > 0 else det.NO_STICTION
    return verdict, f"odds of stiction {np.exp(odds):.3g} from the detectors' verdicts ({said})"


def diagnose_loop(data: LoopData) -> LoopDiagnosis:
    """Every detector on one record, and the combined verdict.

    Parameters
    ----------
    data : LoopData
        The record (:func:`~backlash_mpc.workflow.diagnose_data.read_loop`).

    Returns
    -------
    LoopDiagnosis

    Examples
    --------
    A simulated PI loop whose valve sticks (``f_s`` = 5, ``f_d`` = 2 % OP), two hours at a
    sample a minute:

    >>> import numpy as np
    >>> from backlash_mpc.sim.pi_loop import simulate_loop
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> rec = simulate_loop(np.random.default_rng(1), samples=120, warmup=100, f_static=5.0, f_dynamic=2.0)
    >>> data = LoopData("fc101.csv", rec.op, rec.pv, rec.sp, 60.0 * np.arange(120), 60.0, [(0, 120)], 120, 0)
    >>> found = diagnose_loop(data)
    >>> found.verdict, found.oscillation.verdict, list(found.detectors)
    ('stiction', 'not oscillating', ['hammerstein', 'cross_correlation', 'curve_fit', 'shape'])
    """
    longest = max(data.segments, key=lambda s: s[1] - s[0]) if data.segments else (0, 0)
    a, b = longest
    op, pv = data.op[a:b], data.pv[a:b]
    sp = None if data.sp is None else data.sp[a:b]
    osc = det.oscillation(op, pv, sp) if b - a >= 8 else det.Detection("not oscillating", None, "too short")
    fit = fit_hammerstein(data.op, data.pv, data.segments, sample_time=data.sample_time)
    integrating = isinstance(fit, HammersteinFit) and fit.process.kind == "integrating"
    period = osc.extra.get("period_samples") if osc.verdict == "oscillating" else None
    detectors = {
        "hammerstein": hammerstein_verdict(fit, op_span(data.op, data.segments)),
        "cross_correlation": det.cross_correlation(op, pv, period, integrating),
        "curve_fit": det.curve_fit(op, pv, period, integrating),
        "shape": det.shape(op, pv, integrating)
        if b - a >= 40
        else det.Detection(det.CANNOT_TELL, None, "too short"),
    }
    verdict, reason = combine({k: d.verdict for k, d in detectors.items()})
    valve = fit.valve if isinstance(fit, HammersteinFit) else fit
    return LoopDiagnosis(
        data, verdict, reason, fit if isinstance(fit, HammersteinFit) else None, valve, osc, detectors
    )


def _num(x: Any) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def _pair(x: Any) -> list[float] | None:
    return None if x is None else [float(x[0]), float(x[1])]


def loop_json(d: LoopDiagnosis) -> dict[str, Any]:
    """The loop's entry in ``diagnosis.json``.

    Parameters
    ----------
    d : LoopDiagnosis
        The diagnosis.

    Returns
    -------
    dict
        ``file``, ``samples``, ``rows_read``, ``rows_dropped``, ``segments``,
        ``sample_time``, ``verdict``, ``reason``, ``valve``, ``model``, ``oscillation`` and
        ``detectors`` (``docs/diagnosis.md``).

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> entry = loop_json(flat)
    >>> entry["verdict"], entry["valve"]["stiction_static"], entry["model"]
    ('no stiction', None, None)
    """
    v = d.valve
    valve: dict[str, Any] = {"units": "OP", "identifiable": v.identifiable, "reason": v.reason}
    for q in ("stiction_static", "stiction_dynamic", "backlash"):
        valve[q] = _num(v.values.get(q))
        valve[f"{q}_interval"] = _pair(v.intervals.get(q))
        if q in v.lower_bounds:
            valve[f"{q}_at_least"] = float(v.lower_bounds[q])
    model: dict[str, Any] | None = None
    if d.fit is not None:
        p = d.fit.process
        model = {
            "kind": p.kind,
            "parameters": {k: _num(x) for k, x in p.parameters.items()},
            "intervals": {k: _pair(x) for k, x in p.intervals.items()},
            "fit": p.fit,
            "noise": p.noise,
            "time_unit": "s",
        }
    return {
        "file": d.data.file,
        "samples": int(d.data.op.shape[0]),
        "rows_read": d.data.rows_read,
        "rows_dropped": d.data.rows_dropped,
        "segments": len(d.data.segments),
        "sample_time": d.data.sample_time,
        "verdict": d.verdict,
        "reason": d.reason,
        "valve": valve,
        "model": model,
        "oscillation": d.oscillation.as_dict(),
        "detectors": {k: x.as_dict() for k, x in d.detectors.items()},
    }


def figure_name(d: LoopDiagnosis, index: int) -> str:
    """The file name of the loop's figure: its index and the record's name, made safe.

    Parameters
    ----------
    d : LoopDiagnosis
        The diagnosis.
    index : int
        The loop's place in the run.

    Returns
    -------
    str

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> figure_name(flat, 3)
    'loop-003-fc102.png'
    """
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in Path(d.data.file).stem)
    return f"loop-{index:03d}-{stem[:60]}.png"


def summary_markdown(diagnoses: list[LoopDiagnosis], figures: list[str]) -> str:
    """``summary.md``: one table row per loop, then each loop's detectors and figure.

    Parameters
    ----------
    diagnoses : list of LoopDiagnosis
        The loops.
    figures : list of str
        Their figures' file names, in the same order.

    Returns
    -------
    str
        Markdown.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> summary_markdown([flat], [figure_name(flat, 0)]).splitlines()[6]
    '| fc102.csv | 60 | **no stiction** | – | – | – | – | not oscillating | ? / ? / ? / N |'
    """

    def f(x: float | None) -> str:
        return "–" if x is None else f"{x:.3g}"

    lines = [
        "# Valve diagnosis",
        "",
        "One row per loop. f_s, f_d in OP units (95 % intervals in diagnosis.json); detectors: "
        "joint fit (Hammerstein) / cross-correlation (Horch) / curve fit (He et al.) / shape (Yamashita).",
        "",
        "| file | samples | verdict | f_s | f_d | process | fit | oscillation | detectors |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    short = {det.STICTION: "S", det.NO_STICTION: "N", det.CANNOT_TELL: "?"}
    for d in diagnoses:
        v = d.valve.values
        kind = d.fit.process.kind if d.fit else "–"
        fit = f"{d.fit.process.fit:.2f}" if d.fit else "–"
        dets = " / ".join(short[x.verdict] for x in d.detectors.values())
        lines.append(
            f"| {Path(d.data.file).name} | {d.data.op.shape[0]} | **{d.verdict}** | "
            f"{f(v.get('stiction_static'))} | "
            f"{f(v.get('stiction_dynamic'))} | {kind} | {fit} | {d.oscillation.verdict} | {dets} |"
        )
    lines += ["", "S stiction, N no stiction, ? cannot tell.", ""]
    for d, fig in zip(diagnoses, figures, strict=True):
        lines += [f"## {Path(d.data.file).name}: {d.verdict}", "", d.reason + ".", ""]
        for name, x in d.detectors.items():
            lines.append(f"- {name}: {x.verdict} ({x.reason})")
        lines += ["", f"![{Path(d.data.file).name}]({fig})", ""]
    return "\n".join(lines)


def plot_loop(d: LoopDiagnosis) -> Any:
    """The loop at a glance: OP, the fitted valve position and PV against time; the model's
    PV over the data; PV against OP; the fitted position against OP with the band drawn.

    Parameters
    ----------
    d : LoopDiagnosis
        The diagnosis.

    Returns
    -------
    matplotlib.figure.Figure
        Four panels (the last says why when there is no fit).

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc.workflow.diagnose_data import LoopData
    >>> op, pv = np.full(60, 50.0), 50 + 0.1 * np.sin(np.arange(60))  # a valve that never moved
    >>> data = LoopData("fc102.csv", op, pv, None, 60.0 * np.arange(60), 60.0, [(0, 60)], 60, 0)
    >>> flat = diagnose_loop(data)
    >>> fig = plot_loop(flat)
    >>> len(fig.axes), fig.axes[3].get_title()
    (4, 'no fit')
    >>> import matplotlib.pyplot as plt
    >>> plt.close(fig)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = d.data
    t = np.arange(data.op.shape[0]) * data.sample_time / 60.0
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), gridspec_kw={"width_ratios": [2.2, 1]})
    title = f"{Path(data.file).name}: {d.verdict}"
    v = d.valve.values
    if v.get("stiction_static") is not None:
        title += f"   (f_s = {v['stiction_static']:.3g}, f_d = {v['stiction_dynamic']:.3g} % OP)"
    fig.suptitle(title, fontsize=12, fontweight="bold")
    ax = axes[0, 0]
    ax.plot(t, data.op, color="C0", lw=1.0, label="OP (controller output)")
    if d.fit is not None:
        ax.plot(t, d.fit.position, color="C3", lw=1.2, label="fitted valve position")
    ax.set_ylabel("OP, %")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("controller output and the valve the fit reconstructs", fontsize=10)
    ax = axes[1, 0]
    ax.plot(t, data.pv, color="0.45", lw=0.8, label="PV (measured)")
    if data.sp is not None:
        ax.plot(t, data.sp, color="k", lw=0.8, ls="--", label="SP")
    if d.fit is not None:
        sim = d.fit.simulated
        ok = np.isfinite(sim)
        r2 = (
            1 - float(np.var(data.pv[ok] - sim[ok])) / max(float(np.var(data.pv[ok])), 1e-300)
            if ok.any()
            else np.nan
        )
        ax.plot(t, sim, color="C2", lw=1.3, label=f"model ({d.fit.process.kind}), free run, R² {r2:.2f}")
    ax.set_xlabel("time, min")
    ax.set_ylabel("PV")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("process value and the fitted model's", fontsize=10)
    ax = axes[0, 1]
    ax.plot(data.op, data.pv, color="C0", lw=0.5, alpha=0.7)
    ax.set_xlabel("OP, %")
    ax.set_ylabel("PV")
    ax.set_title("PV against OP", fontsize=10)
    ax = axes[1, 1]
    if d.fit is not None:
        ax.plot(data.op, d.fit.position, color="C3", lw=0.9)
        lo, hi = float(np.min(data.op)), float(np.max(data.op))
        fs = v.get("stiction_static") or d.valve.lower_bounds.get("stiction_static", 0.0)
        xs = np.array([lo, hi])
        for sign in (-1, 1):
            ax.plot(xs, xs + sign * fs, color="k", lw=0.8, ls=":")
        ax.plot(xs, xs, color="0.6", lw=0.6)
        ax.set_title("fitted position vs OP (band ±f_s dotted)", fontsize=10)
    else:
        ax.text(
            0.5, 0.5, d.valve.reason, ha="center", va="center", wrap=True, fontsize=9, transform=ax.transAxes
        )
        ax.set_title("no fit", fontsize=10)
    ax.set_xlabel("OP, %")
    ax.set_ylabel("valve position, % OP")
    fig.tight_layout()
    return fig
