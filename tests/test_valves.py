"""Tests of backlash_mpc.plant.valves: the play operator, saturation, NaN handling, reset and validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backlash_mpc import Valve
from backlash_mpc.errors import ValidationError, ValidationTypeError
from backlash_mpc.plant.valves import backlash_three_case

SETTINGS = settings(max_examples=60, deadline=None)

C_LIM = 10.0  # command limits [-C_LIM, C_LIM] in the property tests

finite = st.floats(-C_LIM, C_LIM, allow_nan=False, allow_infinity=False, width=64)
commands = st.lists(finite, min_size=1, max_size=40)
backlashes = st.floats(0.0, 4.0, allow_nan=False)


@st.composite
def start_states(draw: st.DrawFn) -> tuple[float, float, float]:
    """(d, c0, v0) with v0 inside the dead band around c0."""
    d = draw(backlashes)
    c0 = draw(finite)
    offset = draw(st.floats(-1.0, 1.0))
    return d, c0, c0 + offset * d


def run(valve: Valve, cmds: list[float] | np.ndarray) -> np.ndarray:
    return np.array([valve.step([c])[0] for c in cmds])


# --------------------------------------------------------------------------------------
# The play operator against the paper's three-case model
# --------------------------------------------------------------------------------------


@SETTINGS
@given(start_states(), commands)
def test_play_operator_equals_three_case_model(start: tuple[float, float, float], cmds: list[float]) -> None:
    d, c0, v0 = start
    valve = Valve(d, -C_LIM, C_LIM, position_min=-1e3, position_max=1e3, initial=c0, initial_position=v0)
    got = run(valve, cmds)
    want = backlash_three_case(np.array(cmds), d, c0, v0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_three_case_model_by_hand() -> None:
    """A hand-worked sequence, so that both implementations can't be wrong together."""
    d = 0.5
    cmds = [0.2, 1.0, 0.8, 0.0, -0.5, -0.2, 0.6, 2.0]
    # from c0 = v0 = 0: inside the band, then drag up, hold, hold, drag down, hold, hold, drag up
    want = [0.0, 0.5, 0.5, 0.5, 0.0, 0.0, 0.1, 1.5]
    valve = Valve(d, -C_LIM, C_LIM)
    np.testing.assert_allclose(run(valve, cmds), want, atol=1e-15)
    np.testing.assert_allclose(backlash_three_case(np.array(cmds), d, 0.0, 0.0), want, atol=1e-15)


# --------------------------------------------------------------------------------------
# Band and limits
# --------------------------------------------------------------------------------------


@SETTINGS
@given(
    start_states(),
    st.lists(st.floats(-2 * C_LIM, 2 * C_LIM, allow_nan=False), min_size=1, max_size=40),
)
def test_position_stays_in_band_of_clipped_command(
    start: tuple[float, float, float], cmds: list[float]
) -> None:
    d, c0, v0 = start
    valve = Valve(d, -C_LIM, C_LIM, position_min=-1e3, position_max=1e3, initial=c0, initial_position=v0)
    for c in cmds:
        v = valve.step([c])[0]
        cc = min(max(c, -C_LIM), C_LIM)
        assert valve.command[0] == cc
        assert cc - d - 1e-12 <= v <= cc + d + 1e-12


@SETTINGS
@given(
    st.floats(0.0, 4.0),
    st.floats(-C_LIM, C_LIM),
    st.floats(0.1, 2 * C_LIM),
    st.lists(st.floats(-3 * C_LIM, 3 * C_LIM, allow_nan=False), min_size=1, max_size=40),
)
def test_position_within_stroke_limits(d: float, pmin: float, width: float, cmds: list[float]) -> None:
    pmax = pmin + width
    valve = Valve(d, -C_LIM, C_LIM, position_min=pmin, position_max=pmax)
    assert pmin <= valve.position[0] <= pmax  # the initial position is clipped too
    for c in cmds:
        v = valve.step([c])[0]
        assert pmin <= v <= pmax
        assert -C_LIM <= valve.command[0] <= C_LIM


@SETTINGS
@given(st.lists(st.floats(-3 * C_LIM, 3 * C_LIM, allow_nan=False), min_size=1, max_size=40), finite)
def test_zero_backlash_passes_clipped_command_exactly(cmds: list[float], c0: float) -> None:
    valve = Valve(0.0, -C_LIM, C_LIM, initial=c0)
    for c in cmds:
        v = valve.step([c])[0]
        assert v == np.clip(c, -C_LIM, C_LIM)


# --------------------------------------------------------------------------------------
# Order and rate independence
# --------------------------------------------------------------------------------------


@SETTINGS
@given(
    start_states(),
    st.lists(st.tuples(finite, st.floats(0.0, 5.0)), min_size=1, max_size=40),
)
def test_monotone_in_the_command(start: tuple[float, float, float], pairs: list[tuple[float, float]]) -> None:
    d, c0, v0 = start
    c1 = np.array([a for a, _ in pairs])
    c2 = np.minimum(c1 + np.array([b for _, b in pairs]), C_LIM)
    assert np.all(c1 <= c2)

    def make() -> Valve:
        return Valve(d, -C_LIM, C_LIM, initial=c0, initial_position=v0)

    v1, v2 = run(make(), c1), run(make(), c2)
    assert np.all(v1 <= v2)


@SETTINGS
@given(
    start_states(),
    commands,
    st.lists(st.integers(0, 4), min_size=40, max_size=40),
    st.lists(st.integers(0, 3), min_size=40, max_size=40),
)
def test_rate_independent(
    start: tuple[float, float, float], cmds: list[float], n_repeat: list[int], n_interp: list[int]
) -> None:
    """Inserting repeats and points on the straight path between samples (which never changes
    direction within a segment) leaves the positions at the original samples unchanged."""
    d, c0, v0 = start

    def make() -> Valve:
        return Valve(d, -C_LIM, C_LIM, initial=c0, initial_position=v0)

    want = run(make(), cmds)
    dense: list[float] = []
    marks: list[int] = []
    prev = c0
    for k, c in enumerate(cmds):
        q = n_interp[k]
        dense.extend(prev + (c - prev) * t for t in np.arange(1, q + 1) / (q + 1))
        dense.extend([c] * (1 + n_repeat[k]))
        marks.append(len(dense) - 1)
        prev = c
    got = run(make(), dense)[marks]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@SETTINGS
@given(st.integers(1, 5), st.integers(0, 2**32 - 1), st.integers(1, 30))
def test_vectorised_equals_each_valve_alone(m: int, seed: int, steps: int) -> None:
    rng = np.random.default_rng(seed)
    cmin = rng.uniform(-5, 0, m) - 0.5
    cmax = rng.uniform(0, 5, m) + 0.5
    d = rng.uniform(0, 0.45, m) * (cmax - cmin)
    pmin = cmin + rng.uniform(-1, 1, m)
    pmax = np.maximum(cmax + rng.uniform(-1, 1, m), pmin + 0.1)
    c0 = rng.uniform(cmin, cmax)
    v0 = c0 + rng.uniform(-1, 1, m) * d
    cmds = rng.uniform(-7, 7, (steps, m))
    cmds[rng.random((steps, m)) < 0.1] = np.nan
    bank = Valve(d, cmin, cmax, position_min=pmin, position_max=pmax, initial=c0, initial_position=v0)
    assert bank.n_inputs == m
    together = np.array([bank.step(c) for c in cmds])
    for j in range(m):
        alone = Valve(
            d[j],
            cmin[j],
            cmax[j],
            position_min=pmin[j],
            position_max=pmax[j],
            initial=c0[j],
            initial_position=v0[j],
        )
        np.testing.assert_array_equal(together[:, j], [alone.step([c])[0] for c in cmds[:, j]])


# --------------------------------------------------------------------------------------
# Examples: clipping, NaN, reset
# --------------------------------------------------------------------------------------


def test_command_clipping_and_stroke_limits() -> None:
    valve = Valve([0.0, 0.1], [0.0, -1.0], [1.0, 1.0], position_min=[0.2, -0.5], position_max=[0.8, 0.5])
    v = valve.step([2.0, -3.0])
    np.testing.assert_array_equal(valve.command, [1.0, -1.0])
    np.testing.assert_allclose(v, [0.8, -0.5])
    v = valve.step([-2.0, 3.0])
    np.testing.assert_array_equal(valve.command, [0.0, 1.0])
    np.testing.assert_allclose(v, [0.2, 0.5])
    v = valve.step([0.5, 0.0])
    np.testing.assert_allclose(v, [0.5, 0.1])  # 1.0 → 0.0 drags the position down to 0.1


def test_default_stroke_limits_are_command_limits() -> None:
    valve = Valve(0.2, -1.0, 1.0)
    np.testing.assert_array_equal(valve.position_min, [-1.0])
    np.testing.assert_array_equal(valve.position_max, [1.0])


def test_default_initial_state_is_zero_clipped() -> None:
    valve = Valve(0.1, 1.0, 3.0)
    np.testing.assert_array_equal(valve.command, [1.0])
    np.testing.assert_array_equal(valve.position, [1.0])


def test_nan_command_holds_previous_command() -> None:
    valve = Valve([0.5, 0.0], -10, 10)
    valve.step([2.0, 3.0])
    v = valve.step([np.nan, 1.0])
    np.testing.assert_array_equal(valve.command, [2.0, 1.0])
    np.testing.assert_array_equal(v, [1.5, 1.0])
    v = valve.step([np.nan, np.nan])
    assert np.all(np.isfinite(v))
    np.testing.assert_array_equal(valve.command, [2.0, 1.0])
    np.testing.assert_array_equal(v, [1.5, 1.0])


def test_nan_before_any_step_holds_initial_command() -> None:
    valve = Valve(0.3, -1, 1, initial=0.4, initial_position=0.2)
    v = valve.step([np.nan])
    np.testing.assert_array_equal(valve.command, [0.4])
    np.testing.assert_array_equal(v, [0.2])


@SETTINGS
@given(st.lists(st.one_of(finite, st.just(float("nan"))), min_size=1, max_size=40), start_states())
def test_position_never_nan(cmds: list[float], start: tuple[float, float, float]) -> None:
    d, c0, v0 = start
    valve = Valve(d, -C_LIM, C_LIM, initial=c0, initial_position=v0)
    held = c0
    for c in cmds:
        v = valve.step([c])
        assert np.all(np.isfinite(v))
        if not np.isnan(c):
            held = c
        assert valve.command[0] == held


def test_step_returns_copy() -> None:
    valve = Valve(0.1, -1, 1)
    v = valve.step([0.5])
    v[0] = 99.0
    assert valve.position[0] == pytest.approx(0.4)


def test_reset_restores_constructor_state() -> None:
    valve = Valve(0.5, -2, 2, initial=1.0, initial_position=0.7)
    np.testing.assert_array_equal(valve.position, [0.7])
    valve.step([-1.5])
    valve.step([1.9])
    v = valve.reset()
    np.testing.assert_array_equal(v, [0.7])
    np.testing.assert_array_equal(valve.command, [1.0])
    np.testing.assert_array_equal(valve.position, [0.7])
    # after reset the valve behaves like a fresh one
    fresh = Valve(0.5, -2, 2, initial=1.0, initial_position=0.7)
    cmds = [0.3, 1.4, -0.2, 0.9]
    np.testing.assert_array_equal(run(valve, cmds), run(fresh, cmds))


def test_reset_with_new_state() -> None:
    valve = Valve([0.5, 0.2], -2, 2)
    v = valve.reset(initial=[1.0, -5.0], initial_position=[1.4, -2.0])
    np.testing.assert_array_equal(valve.command, [1.0, -2.0])  # initial is clipped
    np.testing.assert_array_equal(v, [1.4, -2.0])
    v = valve.reset(initial=[0.3, 0.1])
    np.testing.assert_array_equal(v, [0.3, 0.1])  # position defaults to the command


@pytest.mark.parametrize("v0", [0.51, -0.6, 2.0])
def test_initial_position_outside_dead_band_rejected(v0: float) -> None:
    with pytest.raises(ValidationError) as info:
        Valve(0.25, -1, 1, initial=0.0, initial_position=v0)
    assert info.value.field == "initial_position[0]"
    assert "initial_position" in str(info.value)


def test_reset_initial_position_outside_dead_band_rejected() -> None:
    valve = Valve([0.1, 0.3], -1, 1)
    with pytest.raises(ValidationError) as info:
        valve.reset(initial=[0.0, 0.0], initial_position=[0.0, 0.5])
    assert info.value.field == "initial_position[1]"


def test_initial_position_on_band_edge_accepted() -> None:
    valve = Valve(0.25, -1, 1, initial=0.5, initial_position=0.25)
    np.testing.assert_array_equal(valve.position, [0.25])


def test_without_and_with_backlash() -> None:
    valve = Valve([0.2, 0.3], [-1, 0], [1, 2], initial=[0.1, 0.5])
    ideal = valve.without_backlash()
    np.testing.assert_array_equal(ideal.backlash, [0.0, 0.0])
    np.testing.assert_array_equal(ideal.command_min, valve.command_min)
    np.testing.assert_array_equal(ideal.command_max, valve.command_max)
    np.testing.assert_array_equal(ideal.command, [0.1, 0.5])
    other = valve.with_backlash([0.05, 0.0])
    np.testing.assert_array_equal(other.backlash, [0.05, 0.0])
    np.testing.assert_array_equal(valve.backlash, [0.2, 0.3])  # the original is untouched


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"backlash": 1.0, "command_min": -1, "command_max": 1}, "backlash[0]"),
        ({"backlash": 1.5, "command_min": -1, "command_max": 1}, "backlash[0]"),
        ({"backlash": [0.1, 0.5], "command_min": [0, 0], "command_max": [1, 1]}, "backlash[1]"),
        ({"backlash": -0.1, "command_min": -1, "command_max": 1}, "backlash[0]"),
        ({"backlash": np.nan, "command_min": -1, "command_max": 1}, "backlash[0]"),
        ({"backlash": 0.1, "command_min": 1, "command_max": 1}, "command_max[0]"),
        ({"backlash": 0.1, "command_min": [0, 2], "command_max": [1, 1]}, "command_max[1]"),
        ({"backlash": [0.1, 0.1], "command_min": [-1, -1, -1], "command_max": 1}, "command_min"),
        ({"backlash": [0.1, 0.1], "command_min": -1, "command_max": [1, 1, 1]}, "command_max"),
        (
            {"backlash": 0.1, "command_min": -1, "command_max": 1, "position_min": 1, "position_max": 0},
            "position_max[0]",
        ),
        (
            {"backlash": [0.1, 0.1], "command_min": -1, "command_max": 1, "position_min": [0, 0, 0]},
            "position_min",
        ),
        ({"backlash": [0.1, 0.1], "command_min": -1, "command_max": 1, "initial": [0, 0, 0]}, "initial"),
        ({"backlash": 0.1, "command_min": -1, "command_max": 1, "initial": np.nan}, "initial[0]"),
    ],
)
def test_validation_errors_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValidationError) as info:
        Valve(**kwargs)
    assert info.value.field == field
    assert str(info.value).startswith(field)
    assert isinstance(info.value, ValueError)


def test_backlash_just_below_half_range_accepted() -> None:
    valve = Valve(0.999, -1, 1)
    assert valve.backlash[0] == 0.999


def test_non_numeric_argument_is_type_error() -> None:
    with pytest.raises(ValidationTypeError) as info:
        Valve("big", -1, 1)
    assert info.value.field == "backlash"


def test_wrong_command_length_rejected() -> None:
    valve = Valve([0.1, 0.1], -1, 1)
    with pytest.raises(ValidationError) as info:
        valve.step([0.1, 0.2, 0.3])
    assert info.value.field == "command"
    with pytest.raises(ValidationError) as info:
        valve.reset(initial=[0.0])
    assert info.value.field == "initial"


def test_scalar_command_broadcasts_over_valves() -> None:
    valve = Valve(0.0, -1, 1, n_inputs=3)
    np.testing.assert_array_equal(valve.step(0.5), [0.5, 0.5, 0.5])


# --------------------------------------------------------------------------------------
# Stiction (He et al. two-parameter model)
# --------------------------------------------------------------------------------------


@SETTINGS
@given(start=start_states(), cmds=commands)
def test_stiction_with_equal_bands_is_backlash(start: tuple[float, float, float], cmds: list[float]) -> None:
    d, c0, v0 = start
    if d == 0:
        return
    play = Valve(d, -C_LIM, C_LIM, initial=c0, initial_position=v0)
    sticky = Valve(0.0, -C_LIM, C_LIM, initial=c0, initial_position=v0, stiction_static=d, stiction_dynamic=d)
    np.testing.assert_allclose(run(sticky, cmds), run(play, cmds), rtol=0, atol=1e-12)


@SETTINGS
@given(
    bands=st.tuples(st.floats(0.01, 3.0), st.floats(0.0, 1.0)),
    cmds=commands,
)
def test_stiction_follows_its_definition(bands: tuple[float, float], cmds: list[float]) -> None:
    """Each step: stuck while |c − v(k−1)| ≤ f_s, else v = c − sign(c − v(k−1))·f_d."""
    fs, ratio = bands
    fd = fs * ratio
    valve = Valve(0.0, -C_LIM, C_LIM, stiction_static=fs, stiction_dynamic=fd)
    prev = valve.position[0]
    for c in cmds:
        v = valve.step([c])[0]
        gap = c - prev
        if abs(gap) <= fs:
            assert v == prev
        else:
            assert v == pytest.approx(c - np.sign(gap) * fd, abs=1e-12)
            assert abs(v - prev) > fs - fd - 1e-12  # the slip jumps by more than f_s − f_d
        prev = v


def test_stiction_slip_by_hand() -> None:
    """f_s = 0.3, f_d = 0.1 from rest at 0: stuck up to a gap of 0.3, then a jump to c − 0.1."""
    valve = Valve(0.0, -1, 1, stiction_static=0.3, stiction_dynamic=0.1)
    got = run(valve, [0.2, 0.3, 0.35, 0.4, 0.6, 0.3, 0.15, 0.1])
    np.testing.assert_allclose(got, [0.0, 0.0, 0.25, 0.25, 0.5, 0.5, 0.25, 0.25], atol=1e-12)


def test_stiction_starts_without_gap_and_reports_its_equivalent_backlash() -> None:
    valve = Valve([0.0, 0.1], -1, 1, stiction_static=[0.3, 0.0], stiction_dynamic=[0.1, 0.0], initial=0.2)
    np.testing.assert_array_equal(valve.position, [0.2, 0.2])  # v(0) = c(0)
    np.testing.assert_allclose(valve.equivalent_backlash, [0.2, 0.1])
    np.testing.assert_array_equal(valve.has_stiction, [True, False])
    np.testing.assert_array_equal(valve.without_backlash().equivalent_backlash, [0.0, 0.0])
    with pytest.raises(ValidationError, match=r"^initial_position\[0\]: expected a position within"):
        Valve(0.0, -1, 1, stiction_static=0.3, stiction_dynamic=0.1, initial=0.0, initial_position=0.31)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"stiction_static": 0.1, "stiction_dynamic": 0.2},
            r"^stiction_dynamic\[0\]: expected a value <= stiction_static\[0\]",
        ),
        ({"stiction_static": -0.1}, r"^stiction_static(\[0\])?: expected"),
        ({"stiction_static": 1.0}, r"^stiction_static\[0\]: expected a value < half the command range"),
        (
            {"backlash": 0.1, "stiction_static": 0.2},
            r"^stiction_static\[0\]: .*backlash or stiction, not both",
        ),
        ({"stiction_dynamic": 0.1}, r"^stiction_dynamic\[0\]: expected a value <= stiction_static\[0\] = 0"),
    ],
)
def test_stiction_validation_names_the_field(kwargs: dict, message: str) -> None:
    args = {"backlash": 0.0, **kwargs}
    with pytest.raises(ValidationError, match=message):
        Valve(args.pop("backlash"), -1, 1, **args)
