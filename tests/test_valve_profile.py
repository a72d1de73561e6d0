"""Tests of the stiction fit's slip patterns (sim/valve_profile.py): a pattern's region in
(s, j) = (f_s + f_d, f_s − f_d) is the rectangle _pattern_box gives, and the walks along s
and j find every pattern on their lines."""

from __future__ import annotations

import numpy as np
import pytest

from backlash_mpc.sim.valve_profile import _pattern_box, _pattern_walk, valve_positions


def _command(seed: int) -> np.ndarray:
    """Slow ramps that reverse now and then: a controller's command against a sticky valve."""
    rng = np.random.default_rng(seed)
    steps = np.where(rng.random(300) < 0.05, -1.0, 1.0).cumprod() * rng.uniform(0.001, 0.006, 300)
    return np.cumsum(steps)


def _positions(c: np.ndarray, fs: float, fd: float, gap: float) -> np.ndarray:
    return valve_positions(c, np.array([fs]), np.array([fd]), np.array([c[0] + gap * fs]))[:, 0]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("gap", [-0.5, 0.0, 0.5])  # (±1 puts sample 0 at the band: a float tie)
def test_a_patterns_region_is_the_rectangle_of_its_box(seed: int, gap: float) -> None:
    """Inside the box every (s, j) slips at the same samples; just past each finite bound of s
    or j, some sample slips or sticks the other way."""
    c = _command(seed)
    fs, fd = 0.03, 0.012
    s_lo, s_hi, j_lo, j_hi, f_lo, f_hi = _pattern_box(c.tolist(), fs, fd, gap, -np.inf, np.inf)
    assert s_lo <= fs + fd < s_hi and j_lo <= fs - fd < j_hi and f_lo <= fs < f_hi

    def slips(s: float, j: float) -> np.ndarray:
        """The samples at which the valve of (s, j) moves (its initial gap a fraction of its f_s)."""
        v0 = c[0] + gap * (s + j) / 2
        v = valve_positions(c, np.array([(s + j) / 2]), np.array([(s - j) / 2]), np.array([v0]))
        return np.abs(np.diff(np.concatenate([[v0], v[:, 0]]))) > 0

    here = slips(fs + fd, fs - fd)
    rng = np.random.default_rng(seed)
    inside = 0
    for _ in range(20):
        s = rng.uniform(max(s_lo, fs + fd - 0.01), min(s_hi, fs + fd + 0.01))
        j = rng.uniform(max(j_lo, fs - fd - 0.01, 0.0), min(j_hi, fs - fd + 0.01, s))
        if f_lo <= (s + j) / 2 < f_hi:
            assert np.array_equal(slips(s, j), here)
            inside += 1
    assert inside > 0  # (the draws are not all outside the box's f_s range, which checks nothing)
    bounds = [(s_hi, "s"), (j_hi, "j")] + [(x, a) for x, a in ((s_lo, "s"), (j_lo, "j")) if x > 0]
    checked = 0
    for x, axis in bounds:
        if not np.isfinite(x):
            continue
        outside = x * (1 + 1e-6) if x in (s_hi, j_hi) else x * (1 - 1e-6)
        s, j = (outside, fs - fd) if axis == "s" else (fs + fd, outside)
        if f_lo <= (s + j) / 2 < f_hi and 0 <= j <= s:
            assert not np.array_equal(slips(s, j), here)
            checked += 1
    assert checked >= 2


def test_a_walk_meets_every_pattern_on_its_line() -> None:
    """Along j with s fixed: the walk's stretches tile the line, and a dense scan of the line
    finds no pattern that is not one of the walk's."""
    c = _command(3)
    s, gap, top = 0.05, 0.0, 0.2
    stretches = _pattern_walk(c.tolist(), s, 0.02, gap, "j", top, -np.inf, np.inf, 500)
    ends = sorted((j - h, j + h) for _, j, h in stretches)
    assert ends[0][0] == 0.0 and ends[-1][1] == s  # (the line is 0 <= j <= s)
    assert all(abs(b[0] - a[1]) < 1e-9 for a, b in zip(ends, ends[1:], strict=False))  # no gaps
    mids = [(a + b) / 2 for a, b in ends]

    def pattern(j: float) -> bytes:
        fs, fd = (s + j) / 2, (s - j) / 2
        v = valve_positions(c, np.array([fs]), np.array([fd]), np.array([c[0]]))[:, 0]
        return (np.abs(np.diff(np.concatenate([[c[0]], v]))) > 0).tobytes()

    walked = {pattern(j) for j in mids}
    scanned = {pattern(j) for j in np.linspace(1e-6, s - 1e-6, 4001)}
    assert scanned <= walked
