"""How well ``identify`` recovers known valves: closed-loop data of the standard MPC
simulated with a known backlash or stiction, measurement noise and unmeasured feed steps,
then identified with and without the position readback (``docs/identification.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..sim.valve_profile import shows_stiction
from .identify import PlantData, identify
from .runner import simulate_scenario
from .scenario import Scenario


@dataclass(frozen=True)
class AccuracyCase:
    """One simulated record: valve 0's true backlash or stiction, the measurement noise (and
    the readback noise of the position, in the same units) and the seed.

    Parameters
    ----------
    backlash : float, optional
        Valve 0's backlash band, in the valve's command units (default 0).
    stiction_static, stiction_dynamic : float, optional
        Valve 0's stiction bands ``f_s`` and ``f_d`` (default 0: no stiction; a positive
        ``stiction_static`` makes the valve sticky and ``backlash`` is then not used).
    noise : float, optional
        The standard deviation of the measurement noise on every output (default 0).
    readback_noise : float, optional
        The standard deviation of the noise on the read-back position (default 0).
    seed : int, optional
        The seed of the simulation's noise (default 0).

    Examples
    --------
    >>> AccuracyCase(backlash=0.02).true_backlash
    0.02
    >>> AccuracyCase(stiction_static=0.03, stiction_dynamic=0.01).true_backlash
    0.02
    """

    backlash: float = 0.0
    stiction_static: float = 0.0
    stiction_dynamic: float = 0.0
    noise: float = 0.0
    readback_noise: float = 0.0
    seed: int = 0

    @property
    def true_backlash(self) -> float:
        """The backlash, or the stiction's backlash-equivalent ``(f_s + f_d)/2``."""
        if self.stiction_static > 0:
            return (self.stiction_static + self.stiction_dynamic) / 2
        return self.backlash


def accuracy_rows(
    base: Scenario, cases: Iterable[AccuracyCase], valve_model: str = "backlash"
) -> list[dict[str, Any]]:
    """Simulate each case on ``base`` (its valve 0 set as the case says, the others without
    backlash), identify from the position and from the outputs only; one row per case and
    source with the estimate, the interval and whether it holds the truth, for valve 0 and
    for the valves without backlash (true 0).

    Parameters
    ----------
    base : Scenario
        The plant, controller and valves' limits (its valves' bands, noise and seed are
        replaced by each case's).
    cases : iterable of AccuracyCase
        The records to simulate.
    valve_model : {"backlash", "stiction"}, optional
        The valve model ``identify`` fits (default ``"backlash"``).

    Returns
    -------
    list of dict
        Two rows per case (``source`` ``"position"``, then ``"outputs"``): the case's fields,
        ``true`` (its backlash-equivalent), and for ``valve`` (valve 0) and ``other1``, …
        (the others) ``.identifiable``, ``.estimate``, ``.lo``, ``.hi`` and ``.covered``; with
        ``valve_model="stiction"`` also valve 0's ``f_s`` and ``f_d`` and their coverage.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> rows = accuracy_rows(base, [AccuracyCase(backlash=0.02, noise=1e-4, seed=1)])
    >>> [(r["source"], round(r["valve.estimate"], 3), r["valve.covered"]) for r in rows]
    [('position', 0.02, True), ('outputs', 0.02, True)]
    """
    rows = []
    m = len(base.input_names)
    p = len(base.output_names)
    for case in cases:
        zeros = np.zeros(m)
        sc = dataclasses.replace(
            base,
            backlash=np.where(np.arange(m) == 0, case.backlash, zeros),
            stiction_static=np.where(np.arange(m) == 0, case.stiction_static, zeros),
            stiction_dynamic=np.where(np.arange(m) == 0, case.stiction_dynamic, zeros),
            noise_std=np.full(p, case.noise),
            seed=case.seed,
            identify="none",
        )
        res = simulate_scenario(sc, "standard")
        rng = np.random.default_rng(10_000 + case.seed)
        readback = res.v + case.readback_noise * rng.standard_normal(res.v.shape)
        for source in ("position", "outputs"):
            position = readback if source == "position" else np.full(res.v.shape, np.nan)
            data = PlantData(res.time, res.c, res.y_measured, position, (), "simulated")
            found = identify(sc, data, valve_model=valve_model)
            row: dict[str, Any] = {**dataclasses.asdict(case), "source": source, "true": case.true_backlash}
            for j, est in enumerate(found.estimates):
                key = "valve" if j == 0 else f"other{j}"
                truth = case.true_backlash if j == 0 else 0.0
                iv = est.intervals.get("backlash")
                row[f"{key}.identifiable"] = est.identifiable
                row[f"{key}.estimate"] = est.values.get("backlash")
                row[f"{key}.lo"] = None if iv is None else iv[0]
                row[f"{key}.hi"] = None if iv is None else iv[1]
                row[f"{key}.covered"] = iv is not None and iv[0] <= truth <= iv[1]
                if valve_model == "stiction":
                    row[f"{key}.stiction_p_value"] = est.stiction_p_value
                    row[f"{key}.shows_stiction"] = shows_stiction(est)
                    row[f"{key}.interval_sticks"] = shows_stiction(est, test=False)
                if valve_model == "stiction" and j == 0:
                    for q in ("stiction_static", "stiction_dynamic"):
                        iq = est.intervals.get(q)
                        row[f"valve.{q}"] = est.values.get(q)
                        row[f"valve.{q}.covered"] = iq is not None and iq[0] <= getattr(case, q) <= iq[1]
            rows.append(row)
    return rows


def accuracy_markdown(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table, then coverage and error per source.

    Parameters
    ----------
    rows : list of dict
        What :func:`accuracy_rows` returned.

    Returns
    -------
    str
        The table (one line per row), then one summary line per source: how often the
        interval holds the truth, the relative error of d̂, and what was found for the
        valves without backlash.

    Examples
    --------
    >>> import dataclasses
    >>> from backlash_mpc.workflow.scenario import load_scenario
    >>> base = dataclasses.replace(load_scenario("wood-berry-cycle"), steps=200)
    >>> rows = accuracy_rows(base, [AccuracyCase(backlash=0.02, noise=1e-4, seed=1)])
    >>> print(accuracy_markdown(rows))
    | true valve | noise | seed | source | d̂ [interval] | in | other valve d̂ [interval] |
    |---|---|---|---|---|---|---|
    | backlash d=0.02 | 0.0001 | 1 | position | 0.0200 [0.0200, 0.0200] | yes | 0.0000 [0.0000, 0.0000] |
    | backlash d=0.02 | 0.0001 | 1 | outputs | 0.0200 [0.0194, 0.0205] | yes | 0.0001 [0.0000, 0.0002] |
    <BLANKLINE>
    - position: the interval holds the truth in 100% of 1 records; relative error of d̂ median 0.0%, ...
    - outputs: the interval holds the truth in 100% of 1 records; relative error of d̂ median 0...%, ...
    <BLANKLINE>
    """
    stiction = any("valve.stiction_static" in r for r in rows)
    head = ["true valve", "noise", "seed", "source", "d̂ [interval]", "in", "other valve d̂ [interval]"]
    if stiction:
        head[5:5] = ["f_s, f_d"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["stiction_static"] > 0:
            valve = (
                f"stiction f_s={r['stiction_static']:g}, f_d={r['stiction_dynamic']:g} (≡ d={r['true']:g})"
            )
        else:
            valve = f"backlash d={r['backlash']:g}"

        def cell(key: str, r: dict[str, Any] = r) -> str:
            if not r[f"{key}.identifiable"]:
                return "not identifiable"
            return f"{r[f'{key}.estimate']:.4f} [{r[f'{key}.lo']:.4f}, {r[f'{key}.hi']:.4f}]"

        cells = [valve, f"{r['noise']:g}", str(r["seed"]), r["source"], cell("valve")]
        if stiction:
            cells.append(f"{r['valve.stiction_static']:.4f}, {r['valve.stiction_dynamic']:.4f}")
        cells += ["yes" if r["valve.covered"] else "**no**", cell("other1") if "other1.estimate" in r else ""]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for source in ("position", "outputs"):
        sel = [r for r in rows if r["source"] == source]
        if not sel:
            continue
        cov = np.mean([r["valve.covered"] for r in sel])
        errs = [
            abs(r["valve.estimate"] - r["true"]) / r["true"]
            for r in sel
            if r["valve.identifiable"] and r["true"] > 0
        ]
        others = [r["other1.estimate"] for r in sel if r.get("other1.identifiable")]
        other_cov = np.mean([bool(r.get("other1.covered")) for r in sel])
        bands = ""
        if stiction:
            fs = np.mean([r["valve.stiction_static.covered"] for r in sel])
            fd = np.mean([r["valve.stiction_dynamic.covered"] for r in sel])
            bands = f"; the f_s interval holds the true f_s in {fs:.0%}, the f_d interval f_d in {fd:.0%}"
            sticky = [r for r in sel if r["stiction_static"] > 0]
            other_keys = sorted({k.split(".")[0] for r in sel for k in r if k.startswith("other")})
            free = [(r, k) for r in sel for k in other_keys if f"{k}.shows_stiction" in r]  # (no band)
            if sticky and free:
                bands += (
                    f"; the fit shows stiction (its bootstrap test at 5 %) for "
                    f"{sum(r['valve.shows_stiction'] for r in sticky)} of {len(sticky)} sticky valves and "
                    f"{sum(r[k + '.shows_stiction'] for r, k in free)} of {len(free)} valves without it "
                    f"(the f_s interval alone: {sum(r[k + '.interval_sticks'] for r, k in free)})"
                )
        lines.append(
            f"- {source}: the interval holds the truth in {cov:.0%} of {len(sel)} records; "
            f"relative error of d̂ median {np.median(errs):.1%}, max {np.max(errs):.1%}"
            + (
                f"; the valve without backlash: d̂ at most {max(others):.4f}, its interval holds 0 in "
                f"{other_cov:.0%}"
                if others
                else ""
            )
            + bands
        )
    return "\n".join(lines) + "\n"
