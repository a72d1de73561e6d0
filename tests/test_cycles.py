"""The limit-cycle detector on synthetic signals with known answers, and on runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from backlash_mpc import metrics
from backlash_mpc.errors import ValidationError
from backlash_mpc.sim.cycles import CYCLE, NO_CYCLE, TOO_SHORT, default_thresholds, detect_cycle, signal_cycle
from test_metrics import make_result

THR = 1e-3


def window(x: np.ndarray) -> np.ndarray:
    """Everything after the first quarter, as the detector judges by default."""
    return x[len(x) // 4 :]


def triangle(k: np.ndarray, period: float) -> np.ndarray:
    return 2 / np.pi * np.arcsin(np.sin(2 * np.pi * k / period))


def judge(e: np.ndarray, c: np.ndarray) -> str:
    return signal_cycle(window(e), THR, window(c)).verdict


K = np.arange(3000)
RNG_SEED = 1


def test_sine_plus_noise_is_a_cycle():
    rng = np.random.default_rng(RNG_SEED)
    # noise std 0.003, three times the threshold, over a sine of amplitude 0.01, period 50
    e = 0.01 * np.sin(2 * np.pi * K / 50) + 0.003 * rng.standard_normal(K.size)
    c = 0.02 * np.sign(np.sin(2 * np.pi * (K - 5) / 50))  # the valve reverses twice a period
    out = signal_cycle(window(e), THR, window(c))
    assert out.verdict == CYCLE
    assert out.period == pytest.approx(50.0, rel=0.02)
    assert out.regularity is not None and out.regularity > 10
    # a chattering command (noise on it) still reverses with the cycle
    chatter = 0.02 * np.sin(2 * np.pi * (K - 5) / 50) + 0.001 * rng.standard_normal(K.size)
    assert judge(e, chatter) == CYCLE
    # ... but a valve that does not move is not caught in a cycle
    assert judge(e, np.zeros(K.size)) == NO_CYCLE


def test_decaying_oscillation_is_not_a_cycle():
    # amplitude ratio exp(-50/140) = 0.70 per period of 50, still above the threshold at the end
    k = K[:600]
    e = 0.05 * np.exp(-k / 140) * np.sin(2 * np.pi * k / 50)
    c = 0.05 * np.exp(-k / 140) * np.sin(2 * np.pi * (k - 5) / 50)
    out = signal_cycle(window(e), THR, window(c))
    assert np.ptp(e[-50:]) > THR  # still visible
    assert out.verdict == NO_CYCLE
    assert out.amplitude_ratio == pytest.approx(np.exp(-50 / 140), abs=0.05)
    # the same oscillation without decay is a cycle
    assert judge(0.05 * np.sin(2 * np.pi * k / 50), c) == CYCLE


def test_slow_cycle_is_a_cycle_with_two_periods_and_too_short_with_fewer():
    # period 270 samples: the Shell case
    e = 0.02 * np.sin(2 * np.pi * K / 270)
    c = 0.03 * triangle(K - 20, 270)
    out = signal_cycle(window(e), THR, window(c))
    assert out.verdict == CYCLE and out.period == pytest.approx(270, rel=0.01)
    # 1000 samples: the window holds 750 / 270 = 2.8 periods
    assert judge(e[:1000], c[:1000]) == CYCLE
    # 600 and 400 samples: 1.7 and 1.1 periods
    assert judge(e[:600], c[:600]) == TOO_SHORT
    assert judge(e[:400], c[:400]) == TOO_SHORT


def test_white_and_coloured_noise_are_not_cycles():
    rng = np.random.default_rng(RNG_SEED)
    white = 0.01 * rng.standard_normal(K.size)
    chatter = 0.01 * rng.standard_normal(K.size)
    out = signal_cycle(window(white), THR, window(chatter))
    assert out.verdict == NO_CYCLE and out.regularity is not None and out.regularity < 1
    coloured = 0.05 * lfilter([0.05], [1, -0.95], rng.standard_normal(K.size))  # time constant ~20
    assert np.ptp(window(coloured)) > 10 * THR
    assert judge(coloured, chatter) == NO_CYCLE
    # no false alarm over many records, with a valve chattering all the time
    for seed in range(30):
        r = np.random.default_rng(100 + seed)
        for e in (
            0.01 * r.standard_normal(K.size),
            0.01 * lfilter([1], [1, -0.95], r.standard_normal(K.size)),
        ):
            assert judge(e, r.standard_normal(K.size)) == NO_CYCLE, seed


def test_drift_is_not_a_cycle():
    ramp_valve = 1e-3 * K
    assert judge(1e-4 * K, ramp_valve) == NO_CYCLE  # a straight drift is detrended away
    settling = 0.2 * np.exp(-K / 1500)  # still settling at the end, valve moving one way
    assert np.ptp(window(settling)) > 50 * THR
    assert judge(settling, 0.1 * (1 - np.exp(-K / 1500))) == NO_CYCLE
    # below the threshold nothing is judged
    assert judge(1e-4 * np.sin(2 * np.pi * K / 50), np.sign(np.sin(2 * np.pi * K / 50))) == NO_CYCLE


def outputs_result(e1: np.ndarray, e2: np.ndarray, c: np.ndarray) -> object:
    return make_result(np.column_stack([e1, e2]), c=np.column_stack([c, np.zeros(c.size)]))


def test_zero_weight_outputs_are_reported_not_judged():
    k = K[:1200]
    cyc = 0.01 * np.sin(2 * np.pi * k / 50)
    c = 0.02 * np.sign(np.sin(2 * np.pi * (k - 5) / 50))
    res = outputs_result(np.zeros(k.size), cyc, c)
    rep = detect_cycle(res, weights=[1.0, 0.0], valves=["u1"])
    assert rep.verdict == NO_CYCLE
    assert rep.outputs["y2"].verdict == CYCLE and not rep.outputs["y2"].judged
    rep = detect_cycle(res, weights=[1.0, 1.0], valves=["u1"])
    assert rep.verdict == CYCLE and rep.period(1.0) == pytest.approx(50, rel=0.02)
    # the valve that must reverse is the named one: u2 never moves
    assert detect_cycle(res, valves=["u2"]).verdict == NO_CYCLE
    s = metrics.summary(res, output_weight=[1.0, 0.0], cycle_valves=["u1"])
    assert s["limit_cycle"] is False and s["limit_cycle_verdict"] == NO_CYCLE
    assert s["cycle_verdict"] == {"y1": NO_CYCLE, "y2": CYCLE}
    assert s["cycle_period"]["y2"] == pytest.approx(50, rel=0.02) and s["cycle_period"]["y1"] is None


def test_per_output_thresholds():
    k = K[:1200]
    e = 0.01 * np.sin(2 * np.pi * k / 50)  # peak-to-peak 0.02
    c = 0.02 * np.sign(np.sin(2 * np.pi * (k - 5) / 50))
    res = outputs_result(e, 10 * e, c)
    rep = detect_cycle(res, threshold=[0.03, 0.1], valves=["u1"])
    assert rep.outputs["y1"].verdict == NO_CYCLE and rep.outputs["y2"].verdict == CYCLE
    assert detect_cycle(res, threshold=[0.03, 0.3], valves=["u1"]).verdict == NO_CYCLE
    np.testing.assert_allclose(
        default_thresholds(3, [-1.0, -np.inf, 0.0], [1.0, 1.0, 5.0]), [2e-3, 1e-3, 5e-3]
    )
    with pytest.raises(ValidationError, match="threshold"):
        detect_cycle(res, threshold=[0.1])
    with pytest.raises(ValidationError, match=r"valves\[0\]"):
        detect_cycle(res, valves=["nope"])
    with pytest.raises(ValidationError, match="window"):
        detect_cycle(res, window=0.0)


def test_the_detrending_is_polyfit_s_straight_line_bit_for_bit() -> None:
    """The kept basis of each length gives what ``np.polyfit(t, x, 1)`` gives, to the last
    bit, on lengths met once and again and on signals of any size."""
    from backlash_mpc.sim.cycles import _detrend

    rng = np.random.default_rng(11)
    for n in (2, 3, 17, 400, 3000, 17, 3000, 3001):
        for _ in range(40):
            x = rng.standard_normal(n) * rng.choice([1e-6, 1.0, 1e3]) + rng.standard_normal() * np.arange(n)
            t = np.arange(n, dtype=float)
            slope, intercept = np.polyfit(t, x, 1)
            assert np.array_equal(_detrend(x), x - (slope * t + intercept))
