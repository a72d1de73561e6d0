"""Known-answer tests of the loop-performance metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backlash_mpc import metrics
from backlash_mpc.errors import BacklashMPCError, ValidationError, ValidationTypeError
from backlash_mpc.sim.results import SimulationResult


def make_result(
    y,
    *,
    r=None,
    c=None,
    v=None,
    u=None,
    y_measured=None,
    sample_time=1.0,
    solve_time=None,
    nodes=None,
    success=None,
    command_min=None,
    command_max=None,
    output_names=None,
    input_names=None,
) -> SimulationResult:
    """A SimulationResult with every field filled; unspecified signals are zeros."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    n, p = y.shape

    def mat(x, cols):
        if x is None:
            return np.zeros((n, cols))
        x = np.asarray(x, dtype=float)
        return x[:, None] if x.ndim == 1 else x

    c = mat(c, 1)
    m = c.shape[1]
    v = c.copy() if v is None else mat(v, m)
    u = c.copy() if u is None else mat(u, m)
    r = mat(r, p)
    return SimulationResult(
        strategy="test",
        sample_time=float(sample_time),
        time=np.arange(n) * float(sample_time),
        y=y,
        y_measured=y.copy() if y_measured is None else mat(y_measured, p),
        r=r,
        u=u,
        c=c,
        v=v,
        w=np.zeros((n, 1)),
        input_disturbance=np.zeros((n, m)),
        status=np.array(["optimal"] * n),
        success=np.ones(n, dtype=bool) if success is None else np.asarray(success, dtype=bool),
        objective=np.zeros(n),
        solve_time=np.full(n, 1e-3) if solve_time is None else np.asarray(solve_time, dtype=float),
        nodes=np.zeros(n, dtype=int) if nodes is None else np.asarray(nodes, dtype=int),
        command_min=np.full(m, -np.inf) if command_min is None else np.asarray(command_min, dtype=float),
        command_max=np.full(m, np.inf) if command_max is None else np.asarray(command_max, dtype=float),
        backlash=np.zeros(m),
        input_names=tuple(input_names or (f"u{j + 1}" for j in range(m))),
        output_names=tuple(output_names or (f"y{i + 1}" for i in range(p))),
        disturbance_names=("d1",),
    )


# ----------------------------------------------------------------------------- IAE / ISE


@pytest.fixture
def square_wave_result() -> SimulationResult:
    # Output 1: error a square wave +2, +2, -2, -2, ... around a setpoint of 3.
    # Output 2: constant error -0.5 around a setpoint of -1.
    e1 = np.array([2, 2, -2, -2, 2, 2, -2, -2], dtype=float)
    e2 = np.full(8, -0.5)
    r = np.column_stack([np.full(8, 3.0), np.full(8, -1.0)])
    y = r + np.column_stack([e1, e2])
    noisy = y + 100.0 * np.arange(8)[:, None]  # must not be used
    return make_result(y, r=r, y_measured=noisy, sample_time=0.5)


def test_iae_square_wave(square_wave_result):
    # Ts * N * |e| = 0.5 * 8 * 2 and 0.5 * 8 * 0.5
    np.testing.assert_allclose(metrics.iae(square_wave_result), [8.0, 2.0])
    assert metrics.iae(square_wave_result).shape == (2,)


def test_ise_square_wave(square_wave_result):
    # 0.5 * 8 * 4 and 0.5 * 8 * 0.25
    np.testing.assert_allclose(metrics.ise(square_wave_result), [16.0, 1.0])


def test_iae_ise_start(square_wave_result):
    # samples 3..7: five samples
    np.testing.assert_allclose(metrics.iae(square_wave_result, start=3), [5.0, 1.25])
    np.testing.assert_allclose(metrics.ise(square_wave_result, start=3), [10.0, 0.625])
    np.testing.assert_allclose(metrics.iae(square_wave_result, start=7), [1.0, 0.25])


# ----------------------------------------------------------------------------- tail peak-to-peak


def ramp_sine_signal() -> np.ndarray:
    # ramp k for k < 75, then 75 + 0.5 sin(2 pi (k - 75) / 8) on the last 25 samples
    k = np.arange(100, dtype=float)
    x = k.copy()
    x[75:] = 75.0 + 0.5 * np.sin(2 * np.pi * (k[75:] - 75.0) / 8.0)
    return x


def test_tail_peak_to_peak_ramp_plus_sine():
    x = ramp_sine_signal()
    # last 25 samples: the sine only, peaks +-0.5 hit exactly at k-75 = 2 and 6
    pp = metrics.tail_peak_to_peak(x)
    assert pp.shape == ()
    assert float(pp) == pytest.approx(1.0, abs=1e-12)
    # 26 samples (ceil(0.251 * 100) = 26) reach back to the ramp sample 74
    assert float(metrics.tail_peak_to_peak(x, fraction=0.251)) == pytest.approx(75.5 - 74.0)
    assert float(metrics.tail_peak_to_peak(x, fraction=1.0)) == pytest.approx(75.5 - 0.0)


def test_tail_peak_to_peak_2d_and_rounding():
    x = np.column_stack([ramp_sine_signal(), np.full(100, 7.0)])
    np.testing.assert_allclose(metrics.tail_peak_to_peak(x), [1.0, 0.0], atol=1e-12)
    # 0.07 * 100 is 7.000000000000001 in floating point: the tail is still 7 samples
    assert 0.07 * 100 > 7
    assert float(metrics.tail_peak_to_peak(np.arange(100.0), fraction=0.07)) == 6.0
    assert float(metrics.tail_peak_to_peak(np.arange(10.0), fraction=0.3)) == 2.0
    # a tiny fraction still keeps one sample
    assert float(metrics.tail_peak_to_peak(np.arange(10.0), fraction=1e-6)) == 0.0


def test_tail_peak_to_peak_output_and_valve():
    x = ramp_sine_signal()
    res = make_result(
        np.column_stack([x, 2 * x]),
        r=np.full((100, 2), 5.0),
        c=np.zeros(100),
        v=np.column_stack([3 * x]),
    )
    np.testing.assert_allclose(metrics.tail_peak_to_peak_output(res), [1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(metrics.tail_peak_to_peak_valve(res), [3.0], atol=1e-12)
    np.testing.assert_allclose(metrics.tail_peak_to_peak_valve(res, fraction=0.26), [4.5])


# ----------------------------------------------------------------------------- oscillation


TS = 0.1
N_OSC = 2000
PERIOD = 5.0
AMP = 1e-2


def sine_error(decay: float | None = None, amp: float = AMP) -> np.ndarray:
    # phase offset 0.03 keeps zero crossings off the sample instants:
    # crossings at t = 2.5 j - 0.03
    t = np.arange(N_OSC) * TS
    e = amp * np.sin(2 * np.pi * (t + 0.03) / PERIOD)
    if decay is not None:
        e = e * np.exp(-t / decay)
    return e


def osc_result(*errors: np.ndarray) -> SimulationResult:
    e = np.column_stack(errors)
    r = np.full_like(e, 5.0)  # a non-zero setpoint: the detectors must use y - r
    return make_result(r + e, r=r, sample_time=TS)


def still_moving(res: SimulationResult, threshold=1e-3, fraction=0.25) -> bool:
    """The ``oscillating`` metric: some output's tail peak-to-peak is above its threshold."""
    return metrics.compute(res, oscillation_threshold=threshold, tail_fraction=fraction).oscillating


def test_oscillating_clean_vs_decaying():
    assert still_moving(osc_result(sine_error())) is True
    # amplitude at t = 150: 1e-2 * exp(-7.5), far below 1e-3 / 2
    assert still_moving(osc_result(sine_error(decay=20.0))) is False
    assert still_moving(osc_result(sine_error(decay=20.0), sine_error())) is True


def test_oscillating_threshold():
    # peak-to-peak 2 * 4e-4 = 8e-4 < 1e-3; 2 * 6e-4 = 1.2e-3 > 1e-3
    assert still_moving(osc_result(sine_error(amp=4e-4))) is False
    assert still_moving(osc_result(sine_error(amp=6e-4))) is True
    assert still_moving(osc_result(sine_error(amp=6e-4)), threshold=1.3e-3) is False


def test_oscillating_is_strictly_above_threshold():
    # tail of +-0.25: peak-to-peak exactly 0.5
    y = np.r_[np.zeros(6), 0.25, -0.25]
    res = make_result(y)
    assert still_moving(res, threshold=0.5) is False
    assert still_moving(res, threshold=0.4999) is True
    assert still_moving(res, threshold=0.5, fraction=1.0) is False


# ----------------------------------------------------------------------------- valves


def reversal_result() -> SimulationResult:
    # input 1 moves: +1, +1, 0, -1, +0.25, -0.25, -0.5, +2.5, +0.125, -1.125, 0
    c1 = [0, 1, 2, 2, 1, 1.25, 1.0, 0.5, 3, 3.125, 2, 2]
    # input 2 moves: +1, -0.1, +1, +0.05, +1, then zeros
    c2 = [0, 1, 0.9, 1.9, 1.95, 2.95, 2.95, 2.95, 2.95, 2.95, 2.95, 2.95]
    c = np.column_stack([c1, c2])
    wiggle = np.column_stack([(-1.0) ** np.arange(12), (-1.0) ** np.arange(12)])
    return make_result(np.zeros(12), c=c, u=wiggle, v=wiggle)


def test_valve_reversals_with_deadband():
    # deadband 0.25 drops |move| <= 0.25 (0.25 itself included):
    # input 1 keeps + + - - + -  -> 3 reversals; input 2 keeps + + + -> 0
    out = metrics.valve_reversals(reversal_result(), deadband=0.25)
    assert out.dtype.kind == "i"
    assert out.tolist() == [3, 0]


def test_valve_reversals_without_deadband():
    # only zero moves dropped: + + - + - - + + -  -> 5 ; + - + + + -> 2
    assert metrics.valve_reversals(reversal_result(), deadband=0.0).tolist() == [5, 2]
    # the default 1e-6 deadband behaves the same on these moves
    assert metrics.valve_reversals(reversal_result()).tolist() == [5, 2]


def test_valve_travel():
    v = np.column_stack([[0, 1, 3, 2, 2, -1], [5, 5, 5, 5, 5, 5]])
    res = make_result(np.zeros(6), c=np.column_stack([np.arange(6.0), -np.arange(6.0)]), v=v)
    # 1 + 2 + 1 + 0 + 3 = 7 ; 0 (the commands, travelling 5 each, are not used)
    np.testing.assert_allclose(metrics.valve_travel(res), [7.0, 0.0])


# ----------------------------------------------------------------------------- settling time


def decay_result() -> SimulationResult:
    # Ts = 0.1, 100 samples. Output 1: e = exp(-t). Output 2: zero error except the last sample.
    # Output 3: zero error throughout.
    t = np.arange(100) * 0.1
    e = np.column_stack([np.exp(-t), np.r_[np.zeros(99), 1.0], np.zeros(100)])
    r = np.full_like(e, 2.0)
    return make_result(r + e, r=r, sample_time=0.1)


def test_settling_time_default_band():
    # band = 0.05 * 1: exp(-0.1 k) <= 0.05  <=>  k >= 10 ln 20 = 29.957  ->  k = 30, t = 3.0
    st = metrics.settling_time(decay_result())
    assert st[0] == pytest.approx(3.0)
    assert st[1] is None  # last sample outside its band
    assert st[2] == 0.0  # always within the 1e-9 floor
    assert isinstance(st, list)


def test_settling_time_start():
    # from k = 10: max |e| = exp(-1), band = 0.05 exp(-1);
    # exp(-0.1 k) <= band  <=>  k >= 10 (1 + ln 20) = 39.957 -> k = 40, time (40 - 10) * 0.1 = 3.0
    st = metrics.settling_time(decay_result(), start=10)
    assert st[0] == pytest.approx(3.0)


def test_settling_time_tolerance():
    # exp(-0.1 k) <= 0.1  <=>  k >= 10 ln 10 = 23.03  ->  k = 24, t = 2.4
    st = metrics.settling_time(decay_result(), tolerance=0.1)
    assert st[0] == pytest.approx(2.4)
    assert st[1] is None
    assert st[2] == 0.0
    st = metrics.settling_time(decay_result(), tolerance=[0.1, 1.0, 0.0])
    assert st == [pytest.approx(2.4), 0.0, 0.0]


def test_settling_time_counts_final_entry_only():
    # enters the band at k = 1, leaves at k = 3, settles for good at k = 4
    res = make_result([1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], sample_time=2.0)
    assert metrics.settling_time(res, tolerance=0.5) == [8.0]
    assert metrics.settling_time(res, tolerance=0.5, start=2) == [4.0]
    # outside at the start and again on the last sample: not settled
    res = make_result([1.0, 0.0, 0.0, 0.0, 0.0, 1.0], sample_time=2.0)
    assert metrics.settling_time(res, tolerance=0.5) == [None]


def test_settling_time_band_floor():
    # a constant error of 1e-12: 5 % of it would leave every sample outside, the 1e-9 floor does not
    res = make_result(np.full(10, 1e-12))
    assert metrics.settling_time(res) == [0.0]
    res = make_result(np.full(10, 2e-9))
    assert metrics.settling_time(res) == [None]


# ----------------------------------------------------------------------------- constraints, solver


def test_max_command_violation():
    c = np.array([[0.5, 0.0], [1.25, 0.0], [0.5, -1.5], [-0.125, 1.0]])
    res = make_result(np.zeros(4), c=c, command_min=[0.0, -1.0], command_max=[1.0, 1.0])
    # violations 0.25 (above), 0.5 (below), 0.125 (below): the largest is 0.5
    assert metrics.max_command_violation(res) == 0.5
    ok = make_result(
        np.zeros(4), c=np.clip(c, [0.0, -1.0], [1.0, 1.0]), command_min=[0, -1], command_max=[1, 1]
    )
    assert metrics.max_command_violation(ok) == 0.0
    assert type(metrics.max_command_violation(ok)) is float


def test_solver_statistics():
    rng = np.random.default_rng(0)
    solve_time = rng.permutation(np.arange(1, 21) * 1e-3)  # 1 .. 20 ms, shuffled
    nodes = [0, 0, 3, 5, 7, 9, 11, 2, 4, 100, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]
    success = np.ones(20, dtype=bool)
    success[[2, 7, 19]] = False
    res = make_result(np.zeros(20), solve_time=solve_time, nodes=nodes, success=success)
    stats = metrics.solver_statistics(res)
    assert set(stats) == {
        "solve_time_median_s",
        "solve_time_p95_s",
        "solve_time_max_s",
        "nodes_median",
        "fallbacks",
    }
    assert stats["solve_time_median_s"] == pytest.approx(10.5e-3)  # mean of 10 and 11 ms
    # linear interpolation at position 0.95 * 19 = 18.05 between 19 and 20 ms
    assert stats["solve_time_p95_s"] == pytest.approx(19.05e-3)
    assert stats["solve_time_max_s"] == pytest.approx(20e-3)
    # sorted nodes: 0 0 1 1 1 1 1 1 1 1 | 1 1 2 3 ... -> median 1
    assert stats["nodes_median"] == 1.0
    assert stats["fallbacks"] == 3
    assert type(stats["fallbacks"]) is int


# ----------------------------------------------------------------------------- summary


SUMMARY_KEYS = {
    "iae",
    "ise",
    "tail_peak_to_peak_output",
    "settling_time",
    "tail_peak_to_peak_valve",
    "valve_reversals",
    "valve_travel",
    "tail_valve_reversals",
    "oscillating",
    "limit_cycle",
    "limit_cycle_verdict",
    "limit_cycle_period",
    "cycle_verdict",
    "cycle_period",
    "cycle_regularity",
    "iae_weighted",
    "steady_state_offset",
    "valve_stuck_moves",
    "valve_stuck_fraction",
    "max_command_violation",
    "solve_time_median_s",
    "solve_time_p95_s",
    "solve_time_max_s",
    "nodes_median",
    "fallbacks",
    "fallback_statuses",
}


def _all_plain(obj) -> bool:
    if isinstance(obj, dict):
        return all(isinstance(k, str) and _all_plain(v) for k, v in obj.items())
    return obj is None or type(obj) in (float, int, bool, str)


def test_summary_keys_values_and_json():
    res = make_result(
        decay_result().y,
        r=decay_result().r,
        sample_time=0.1,
        c=np.column_stack([np.zeros(100), np.r_[0.0, 1.0, 0.0, 1.0, np.ones(96)]]),
        output_names=("level", "temp", "flow"),
        input_names=("FV1", "FV2"),
        success=np.r_[False, np.ones(99, dtype=bool)],
    )
    s = metrics.summary(res)
    assert set(s) == SUMMARY_KEYS
    assert _all_plain(s)
    json.loads(json.dumps(s, allow_nan=False))
    assert set(s["iae"]) == {"level", "temp", "flow"}
    assert set(s["valve_travel"]) == {"FV1", "FV2"}
    assert s["iae"]["level"] == pytest.approx(float(metrics.iae(res)[0]))
    assert s["ise"]["temp"] == pytest.approx(0.1)
    assert s["settling_time"] == {"level": pytest.approx(3.0), "temp": None, "flow": 0.0}
    assert s["valve_reversals"] == {"FV1": 0, "FV2": 2}
    assert s["valve_travel"] == {"FV1": 0.0, "FV2": 3.0}
    # the jump of "temp" on the last sample is in the tail: peak-to-peak 1 > 1e-3
    assert s["oscillating"] is True
    # ... but no valve reverses in the tail (FV2 settles at 1 after sample 3): no limit cycle
    assert s["tail_valve_reversals"] == {"FV1": 0, "FV2": 0}
    assert s["limit_cycle"] is False
    assert s["fallbacks"] == 1
    assert s["fallback_statuses"] == {"optimal": 1}  # the helper marks the held step "optimal"
    assert s["max_command_violation"] == 0.0
    # options are passed through
    s2 = metrics.summary(res, reversal_deadband=2.0, tail_fraction=1.0, oscillation_threshold=1.5)
    assert s2["valve_reversals"]["FV2"] == 0
    assert s2["tail_peak_to_peak_output"]["level"] == pytest.approx(1.0 - math.exp(-9.9))
    assert s2["oscillating"] is False


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5, float("nan")])
def test_bad_fraction(fraction):
    res = decay_result()
    with pytest.raises(ValidationError, match="fraction"):
        metrics.tail_peak_to_peak_output(res, fraction=fraction)
    with pytest.raises(ValidationError, match="fraction"):
        metrics.compute(res, tail_fraction=fraction)


@pytest.mark.parametrize("start", [-1, 100, 1.5])
def test_bad_start(start):
    res = decay_result()
    for fn in (metrics.iae, metrics.ise, metrics.settling_time):
        with pytest.raises(ValidationError, match="start"):
            fn(res, start=start)


def test_bad_scalars():
    res = decay_result()
    with pytest.raises(ValidationError, match="threshold"):
        metrics.compute(res, oscillation_threshold=-1e-3)
    with pytest.raises(ValidationError, match="deadband"):
        metrics.valve_reversals(res, deadband=-1.0)
    with pytest.raises(ValidationError, match="tolerance"):
        metrics.settling_time(res, tolerance=-0.1)
    with pytest.raises(ValidationError, match="tolerance"):
        metrics.settling_time(res, tolerance=[0.1, 0.1])
    with pytest.raises(ValidationError, match="reversal|deadband"):
        metrics.summary(res, reversal_deadband=-1.0)


def test_bad_signal_and_result():
    with pytest.raises(ValidationError, match="signal"):
        metrics.tail_peak_to_peak(np.zeros((3, 2, 2)))
    with pytest.raises(ValidationError, match="signal"):
        metrics.tail_peak_to_peak(np.zeros(0))
    with pytest.raises(ValidationTypeError, match="signal"):
        metrics.tail_peak_to_peak("abc")
    with pytest.raises(ValidationTypeError, match="result"):
        metrics.iae(np.zeros((3, 1)))
    with pytest.raises(ValidationTypeError, match="result"):
        metrics.summary({"y": [1.0]})


def test_errors_are_project_and_builtin_exceptions():
    with pytest.raises(ValueError) as info:
        metrics.valve_reversals(decay_result(), deadband=-1.0)
    assert isinstance(info.value, BacklashMPCError)
    assert "deadband" in str(info.value) and ">= 0" in str(info.value) and "-1" in str(info.value)


def test_limit_cycle_needs_the_valve_to_reverse_with_the_output():
    n = 200
    k = np.arange(n)
    # period 20 square wave; the window (the last 150 samples) holds 7.5 periods
    square = np.where((k // 10) % 2 == 0, 1.0, -1.0)
    y = np.column_stack([0.01 * square])
    cycling = make_result(y, c=np.column_stack([0.1 * square]))
    assert metrics.tail_valve_reversals(cycling).tolist() == [3]
    assert metrics.detect_cycle(cycling).limit_cycle is True
    assert metrics.detect_cycle(cycling).verdict == "cycle"
    held = make_result(y, c=np.zeros((n, 1)))  # the output swings, the valve never moves
    assert metrics.detect_cycle(held).verdict == "no cycle"
    # above the threshold the swing is not seen
    assert metrics.detect_cycle(cycling, threshold=0.03).limit_cycle is False
    drifting = make_result(
        np.column_stack([np.linspace(0.0, 0.05, n)]), c=np.column_stack([np.linspace(0, 1, n)])
    )
    m = metrics.compute(drifting)
    assert m.oscillating is True  # still moving: tail peak-to-peak 0.0126
    assert m.limit_cycle is False and m.limit_cycle_verdict == "no cycle"


def test_iae_weighted_offset_and_stuck_valve():
    # two outputs: constant errors 1 and -2 over 10 samples of Ts = 0.5
    r = np.zeros((10, 2))
    y = np.column_stack([np.ones(10), -2.0 * np.ones(10)])
    # the command ramps by 0.1 per sample; the position follows only from sample 5 on
    c = 0.1 * np.arange(10.0)
    v = np.r_[np.zeros(5), c[5:] - 0.5]
    res = make_result(y, r=r, c=c, v=v, sample_time=0.5)
    assert metrics.iae_weighted(res) == pytest.approx(5.0 + 10.0)
    assert metrics.iae_weighted(res, [1.0, 0.0]) == pytest.approx(5.0)
    np.testing.assert_allclose(metrics.steady_state_offset(res), [1.0, -2.0])
    moves, share = metrics.valve_stuck(res)
    # 9 command moves; the position stays at 0 through sample 5 (v(5) = 0.5 - 0.5): 5 stuck moves
    assert moves.tolist() == [5] and share.tolist() == [pytest.approx(5 / 9)]
    # a command that never moves is never stuck
    assert metrics.valve_stuck(make_result(y, r=r))[1].tolist() == [0.0]
    s = metrics.summary(res, output_weight=[1.0, 0.0])
    assert s["iae_weighted"] == pytest.approx(5.0) and sum(s["iae"].values()) == pytest.approx(15.0)
    assert s["valve_stuck_moves"] == {"u1": 5}
    assert s["steady_state_offset"] == {"y1": pytest.approx(1.0), "y2": pytest.approx(-2.0)}
    with pytest.raises(ValidationError, match="weights"):
        metrics.iae_weighted(res, [1.0])
