"""The model-free stiction detectors (sim/stiction_detectors.py) and the joint valve-and-process
fit (sim/hammerstein.py) on small synthetic records with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from backlash_mpc.sim import stiction_detectors as det
from backlash_mpc.sim.hammerstein import HammersteinFit, fit_hammerstein
from backlash_mpc.sim.pi_loop import simulate_loop

N = 400
PERIOD = 40.0
T = np.arange(N, dtype=float)


def triangle(t: np.ndarray, period: float) -> np.ndarray:
    phase = (t / period) % 1.0
    return 4 * np.abs(phase - 0.5) - 1


def test_oscillation_finds_a_regular_cycle_and_not_noise() -> None:
    rng = np.random.default_rng(0)
    pv = np.sin(2 * np.pi * T / PERIOD) + 0.1 * rng.normal(size=N)
    op = -np.sin(2 * np.pi * T / PERIOD)
    osc = det.oscillation(op, pv)
    assert osc.verdict == "oscillating"
    assert osc.extra["period_samples"] == pytest.approx(PERIOD, rel=0.05)
    noise = det.oscillation(rng.normal(size=N), rng.normal(size=N))
    assert noise.verdict == "not oscillating"


def test_cross_correlation_odd_is_stiction_even_is_not() -> None:
    op = triangle(T, PERIOD)
    pv_stuck = np.sign(np.sin(2 * np.pi * T / PERIOD))  # square PV a quarter period from the OP's peaks
    assert det.cross_correlation(op, pv_stuck, PERIOD, False).verdict == det.STICTION
    pv_tuning = -np.sin(2 * np.pi * T / PERIOD + 0.2)  # nearly in antiphase: an even cross-correlation
    op_tuning = np.sin(2 * np.pi * T / PERIOD)
    assert det.cross_correlation(op_tuning, pv_tuning, PERIOD, False).verdict == det.NO_STICTION
    assert det.cross_correlation(op, pv_stuck, None, False).verdict == det.CANNOT_TELL
    assert det.cross_correlation(op, pv_stuck, PERIOD, True).verdict == det.CANNOT_TELL


def test_curve_fit_tells_a_triangle_from_a_sine() -> None:
    tri = det.curve_fit(triangle(T, PERIOD), np.zeros(N), PERIOD, False)
    assert tri.verdict == det.STICTION and tri.score is not None and tri.score > det.SI_STICTION
    sine = det.curve_fit(np.sin(2 * np.pi * T / PERIOD), np.zeros(N), PERIOD, False)
    assert sine.verdict == det.NO_STICTION
    # an integrating process: the PV is the signal fitted
    assert det.curve_fit(np.zeros(N), triangle(T, PERIOD), PERIOD, True).verdict == det.STICTION


def test_shape_sees_op_moving_while_pv_holds() -> None:
    rng = np.random.default_rng(1)
    op = np.concatenate([np.linspace(0, 3, 150), np.linspace(3, 0, 150)])
    stuck = np.concatenate([np.zeros(140), np.full(150, 2.0), np.zeros(10)]) + 0.01 * rng.normal(size=300)
    assert det.shape(op, stuck, False).verdict == det.STICTION
    follows = op + 0.01 * rng.normal(size=300)
    assert det.shape(op, follows, False).verdict == det.NO_STICTION


@pytest.mark.parametrize("process", ["first order", "integrating"])
def test_joint_fit_recovers_a_large_band(process: str) -> None:
    rng = np.random.default_rng(7)
    rec = simulate_loop(rng, process, f_static=2.0, f_dynamic=1.0, samples=400, warmup=200, noise=0.05)
    fit = fit_hammerstein(rec.op, rec.pv)
    assert isinstance(fit, HammersteinFit)
    fs = fit.valve.values["stiction_static"]
    assert fs is not None and fs == pytest.approx(2.0, rel=0.25)
    lo, hi = fit.valve.intervals["stiction_static"] or (0.0, 0.0)
    assert lo > 0.5  # the band is significant
    assert fit.process.kind in ("first order", "second order", "integrating")


def test_joint_fit_refuses_a_record_that_never_reverses() -> None:
    op = np.linspace(0, 10, 200)
    out = fit_hammerstein(op, op + 1.0)
    assert not isinstance(out, HammersteinFit)
    assert "no reversal" in out.reason


def _short_sticky_record(seed: int) -> object:
    return simulate_loop(
        np.random.default_rng(seed), "first order", f_static=2.0, f_dynamic=1.0, samples=300, warmup=200
    )


def test_joint_fit_follows_the_profile_past_the_search_candidates(monkeypatch: pytest.MonkeyPatch) -> None:
    # The search's candidates cluster at its optimum; an interval that stopped where they stop
    # held neither band here (f_d: 0.88-1.04, f_s: 1.96-2.10 around the true 2.0, 1.0 when the
    # rings are left out); the rings beyond the ends find where the profile crosses the bound.
    from backlash_mpc.sim import hammerstein as hm

    rec = _short_sticky_record(2)
    fit = hm.fit_hammerstein(rec.op, rec.pv, kinds=("first order",))
    monkeypatch.setattr(hm, "_edges", lambda *args: None)
    clustered = hm.fit_hammerstein(rec.op, rec.pv, kinds=("first order",))
    assert isinstance(fit, HammersteinFit) and isinstance(clustered, HammersteinFit)
    for q, true in (("stiction_static", 2.0), ("stiction_dynamic", 1.0)):
        lo, hi = fit.valve.intervals[q] or (np.nan, np.nan)
        lo0, hi0 = clustered.valve.intervals[q] or (np.nan, np.nan)
        assert lo <= lo0 and hi >= hi0  # the rings only add candidates within the bound
        assert lo < lo0 - 0.02 or hi > hi0 + 0.02
        assert lo <= true <= hi
    # followed to where the profile crosses the bound, not opened up (no linear model is
    # within it); on these 300 samples f_s trades against f_d along a ridge (a backlash of
    # about 1.1-1.5 fits nearly as well), so f_s's interval, at the threshold's bound,
    # reaches down to about 1
    lo, hi = fit.valve.intervals["stiction_static"] or (0.0, 0.0)
    assert 0.8 < lo and hi < 3.0


def test_a_linear_model_within_the_bound_opens_the_band_interval_to_zero(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from backlash_mpc.sim import hammerstein as hm
    from backlash_mpc.workflow.diagnose import hammerstein_verdict, op_span

    rec = _short_sticky_record(1)
    fit = hm.fit_hammerstein(rec.op, rec.pv, kinds=("first order",))
    assert isinstance(fit, HammersteinFit)
    lo, _ = fit.valve.intervals["stiction_static"] or (0.0, 0.0)
    assert lo > 0.5  # a real band: no linear model of any kind or load fits within the bound
    assert hammerstein_verdict(fit, op_span(rec.op)).extra["band_share_low"] > 0.05
    # a linear model (no band) that fits as well as any: the data no longer exclude f_s = 0
    monkeypatch.setattr(hm, "_linear_models", lambda pb, kinds, period: [(0.0, 0)])
    opened = hm.fit_hammerstein(rec.op, rec.pv, kinds=("first order",))
    assert isinstance(opened, HammersteinFit)
    assert (opened.valve.intervals["stiction_static"] or (1.0, 1.0))[0] == 0.0
    verdict = hammerstein_verdict(opened, op_span(rec.op))
    assert verdict.extra["band_share_low"] == 0.0 and verdict.verdict != det.STICTION


def test_two_memories_predict_measurement_noise_on_an_integrated_load() -> None:
    # Load steps at an integrating process's input and white measurement noise on its output:
    # the PV's noise is a ramp with kinks plus white noise, and the noise model at the input
    # differences it twice. One memory λ leaves one difference acting on the measurement noise;
    # a second memory cancels it, and the prediction error falls towards the noise floor.
    from scipy import signal

    from backlash_mpc.sim.hammerstein_filters import Noise, inverse_noise, noise_filter, process_filter

    rng = np.random.default_rng(3)
    n = 1500
    load = np.zeros(n)
    for k in rng.integers(0, n, 4):
        load[k:] += rng.normal(0, 2.0)
    y = 0.05 * signal.lfilter(*process_filter("integrating", 8.0, 0.0), load) + 0.2 * rng.normal(size=n)

    def sse(noise: Noise) -> float:
        e = noise_filter(y, [(0, n)], inverse_noise("integrating", 8.0, 0.0, noise))[50:]
        return float(e @ e)

    floor = 0.2**2 * (n - 50)
    one = min(sse(Noise(lam, at_input=True)) for lam in (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 1.0))
    two = min(
        sse(Noise(lam, at_input=True, lam2=lam2))
        for lam in (0.8, 0.9, 0.95, 0.98, 1.0)
        for lam2 in (0.5, 0.8, 0.9, 0.95)
        if lam2 <= lam
    )
    assert one > 4 * floor and two < 0.5 * one


@pytest.mark.parametrize("at_input", [False, True])
@pytest.mark.parametrize("kind", ["first order", "second order", "integrating"])
def test_a_periodic_load_is_projected_out_of_the_pv(kind: str, at_input: bool) -> None:
    # A sinusoidal load passes every process as a sinusoid of the same period: the noise model
    # with that period takes it out of the PV (as it takes out the level), whatever its phase,
    # leaving what the same filter leaves of the noise alone.
    from backlash_mpc.sim.hammerstein_filters import Noise, segment_rows, setup

    rng = np.random.default_rng(5)
    n, period = 600, 47.0
    t = np.arange(n, dtype=float)
    noise = 50 + 0.05 * rng.normal(size=n)
    y = noise + 3 * np.sin(2 * np.pi * t / period + 0.7)
    segs = [(0, 350), (360, n)]
    rows = segment_rows(segs, 30)

    def rest(x: np.ndarray, period: float) -> float:
        z = setup(kind, 10.0, 0.5, Noise(0.9, at_input=at_input, period=period), x, rows, segs).z
        return float(z @ z)

    assert rest(y, period) <= 1.05 * rest(noise, period)
    assert rest(y, 0.0) > 1.05 * rest(y, period)


def test_the_static_band_has_the_threshold_parameters_bound_the_others_chi_square() -> None:
    # f_s is a threshold (the position jumps as f_s crosses a gap of the record), whose
    # likelihood ratio is not chi-square: its interval takes the candidates within the wider
    # bound, f_d's and the backlash-equivalent's only those within the chi-square one.
    from backlash_mpc.sim.valve_profile import (
        _band_threshold,
        _bank,
        _summarise,
        _threshold,
        threshold_critical,
    )

    assert threshold_critical(0.95) > 7.3 and threshold_critical(0.99) > threshold_critical(0.95)
    thr, wide = _threshold(1.0, 500, 5, 1.0), _band_threshold(1.0, 500, 5, 1.0)
    assert wide > thr
    bank = _bank("stiction", np.array([2.0, 2.5]), (0.5,), (0.0,))
    bank.dfs[:] = 0.01
    profile = np.array([1.0, (thr + wide) / 2])  # the second candidate: within the wide bound only
    positions = np.zeros((10, 2))
    est = _summarise("v", "m", "stiction", bank, profile, thr, positions, 4, top=10.0, band_threshold=wide)
    assert est.identifiable
    fs_lo, fs_hi = est.intervals["stiction_static"] or (0.0, 0.0)
    fd_lo, fd_hi = est.intervals["stiction_dynamic"] or (0.0, 0.0)
    assert fs_lo < 2.0 and fs_hi > 2.5  # both candidates
    assert fd_lo < 1.0 < fd_hi < 1.25  # the first only
    plain = _summarise("v", "m", "stiction", bank, profile, thr, positions, 4, top=10.0)
    assert (plain.intervals["stiction_static"] or (0.0, 9.0))[1] < 2.5
