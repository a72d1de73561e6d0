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
