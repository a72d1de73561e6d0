"""Tests of backlash_mpc.plant.models: exact ZOH discretisation of FOPDT matrices and LinearModel."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backlash_mpc.errors import ModelError, ValidationError, ValidationTypeError
from backlash_mpc.plant.models import LinearModel
from backlash_mpc.plant.transfer import TransferMatrix

# --------------------------------------------------------------------------------------
# The shipped plants (Wood–Berry; Shell, after Prett & Morari 1987)
# --------------------------------------------------------------------------------------

# Shell heavy-oil fractionator (Prett & Morari 1987): K / tau / theta in minutes,
# columns u1 u2 u3 | d1 d2, rows y1 .. y7.
_SHELL = [
    ["4.05/50/27", "1.77/60/28", "5.88/50/27", "1.20/45/27", "1.44/40/27"],
    ["5.39/50/18", "5.72/60/14", "6.90/40/15", "1.52/25/15", "1.83/20/15"],
    ["3.66/9/2", "1.65/30/20", "5.53/40/2", "1.16/11/0", "1.27/6/0"],
    ["5.92/12/11", "2.54/27/12", "8.10/20/2", "1.73/5/0", "1.79/19/0"],
    ["4.13/8/5", "2.38/19/7", "6.23/10/2", "1.31/2/0", "1.26/22/0"],
    ["4.06/13/8", "4.18/33/4", "6.53/9/1", "1.19/19/0", "1.17/24/0"],
    ["4.38/33/20", "4.42/44/22", "7.20/19/0", "1.14/27/0", "1.26/32/0"],
]
_SHELL_KTT = np.array([[[float(v) for v in cell.split("/")] for cell in row] for row in _SHELL])


def shell() -> TransferMatrix:
    k, tau, theta = _SHELL_KTT[..., 0], _SHELL_KTT[..., 1], _SHELL_KTT[..., 2]
    return TransferMatrix(
        k[:, :3],
        tau[:, :3],
        theta[:, :3],
        input_names=["top_draw", "side_draw", "bottoms_reflux"],
        output_names=[f"y{i + 1}" for i in range(7)],
        disturbance_gain=k[:, 3:],
        disturbance_tau=tau[:, 3:],
        disturbance_delay=theta[:, 3:],
        disturbance_names=["intermediate_reflux", "upper_reflux"],
    )


def wood_berry_extended() -> TransferMatrix:
    """Wood-Berry plus two outputs with pure gains (tau = 0) and absent couplings (K = 0),
    and a second disturbance with a feedthrough and a pure-gain tap."""
    gain = [[12.8, -18.9], [6.6, -19.4], [2.0, 0.0], [0.0, -1.5]]
    tau = [[16.7, 21.0], [10.9, 14.4], [0.0, 5.0], [3.0, 0.0]]
    delay = [[1.0, 3.0], [7.0, 3.0], [0.0, 4.0], [2.0, 1.3]]
    d_gain = [[3.8, 0.0], [4.9, 0.5], [0.0, 0.0], [0.7, 1.1]]
    d_tau = [[14.9, 0.0], [13.2, 0.0], [0.0, 0.0], [0.0, 0.0]]
    d_delay = [[8.0, 0.0], [3.0, 0.0], [0.0, 0.0], [0.4, 2.0]]
    return TransferMatrix(
        gain,
        tau,
        delay,
        output_names=["xD", "xB", "y3", "y4"],
        disturbance_gain=d_gain,
        disturbance_tau=d_tau,
        disturbance_delay=d_delay,
        disturbance_names=["feed", "d2"],
    )


# --------------------------------------------------------------------------------------
# Analytic answers
# --------------------------------------------------------------------------------------


def fopdt_step(k: float, tau: float, theta: float, t: np.ndarray, ts: float) -> np.ndarray:
    """Continuous unit-step response of K e^{-theta s}/(tau s + 1) at times t."""
    started = t >= theta - 1e-9 * ts
    if k == 0.0:
        return np.zeros_like(t)
    if tau == 0.0:
        return np.where(started, k, 0.0)
    return np.where(started, k * -np.expm1(-np.clip(t - theta, 0.0, None) / tau), 0.0)


def horizon(g: TransferMatrix, ts: float) -> int:
    taus = [g.tau]
    delays = [g.delay]
    if g.disturbance_tau is not None and g.disturbance_delay is not None:
        taus.append(g.disturbance_tau)
        delays.append(g.disturbance_delay)
    t_end = max(float(d.max()) for d in delays) + 8 * max(float(t.max()) for t in taus)
    return math.ceil(t_end / ts) + 3


def check_every_step(g: TransferMatrix, ts: float) -> int:
    """Step each input and disturbance of g in turn; compare every output with the analytic
    FOPDT response at every sample. Returns the number of element responses checked."""
    model = g.discretize(ts)
    n = horizon(g, ts)
    t = np.arange(n) * ts
    checked = 0
    channels = [("u", g.gain, g.tau, g.delay, g.n_inputs)]
    if g.disturbance_gain is not None and g.disturbance_tau is not None and g.disturbance_delay is not None:
        channels.append(("w", g.disturbance_gain, g.disturbance_tau, g.disturbance_delay, g.n_disturbances))
    for kind, gain, tau, delay, count in channels:
        for j in range(count):
            u = np.zeros((n, g.n_inputs))
            w = np.zeros((n, g.n_disturbances)) if g.n_disturbances else None
            if kind == "u":
                u[:, j] = 1.0
            else:
                assert w is not None
                w[:, j] = 1.0
            _, y = model.simulate(u, w)
            for i in range(g.n_outputs):
                expected = fopdt_step(gain[i, j], tau[i, j], delay[i, j], t, ts)
                np.testing.assert_allclose(
                    y[:, i], expected, rtol=0, atol=1e-9, err_msg=f"Ts={ts} {kind}{j + 1} -> y{i + 1}"
                )
                checked += 1
    return checked


# --------------------------------------------------------------------------------------
# Exact discretisation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("ts", [1.0, 3.0, 4.0])
def test_shell_every_element_matches_analytic_step(ts: float) -> None:
    assert check_every_step(shell(), ts) == 7 * 5


@pytest.mark.parametrize("ts", [0.7, 2.5, 1.0, 0.3])
def test_wood_berry_fractional_delays_pure_gains_and_zeros(ts: float) -> None:
    assert check_every_step(wood_berry_extended(), ts) == 4 * 4


def test_pure_gain_without_delay_is_feedthrough_and_with_delay_is_a_tap() -> None:
    model = wood_berry_extended().discretize(0.7)
    # y3 <- u1: 2.0, tau 0, delay 0  => D;  y4 <- u2: -1.5, tau 0, delay 1.3 => u2(k-2)
    assert model.D[2, 0] == 2.0
    assert model.has_feedthrough
    assert model.D[3, 1] == 0.0
    lag2 = model.state_names.index("u2_lag2")
    assert model.C[3, lag2] == -1.5
    assert model.C_d is not None and model.C_d[1, 1] == 0.5  # d2 -> xB feedthrough
    assert not TransferMatrix([[1.0]], [[2.0]], [[0.0]]).discretize(1.0).has_feedthrough


def test_zero_gain_elements_get_no_state_and_no_delay() -> None:
    g = TransferMatrix([[1.0, 0.0]], [[5.0, 7.0]], [[0.0, 40.0]])
    model = g.discretize(1.0)
    assert model.n_states == 1  # only the first element; K = 0 with a long delay costs nothing
    assert model.state_names == ("x_y1_u1",)


def test_whole_delay_is_not_split_by_rounding() -> None:
    # 27 / 3 = 9 exactly; 2.1 / 0.7 = 3.0000000000000004 in floating point
    for theta, ts, lags in [(27.0, 3.0, 9), (2.1, 0.7, 3), (0.3, 0.1, 3)]:
        model = TransferMatrix([[1.0]], [[10.0]], [[theta]]).discretize(ts)
        assert model.n_states == lags + 1, (theta, ts)


def test_arbitrary_input_by_superposition() -> None:
    """A ZOH input is a sum of delayed steps, so the exact response is known for any input."""
    g = wood_berry_extended()
    ts = 0.7
    model = g.discretize(ts)
    rng = np.random.default_rng(0)
    n = 120
    u = rng.normal(size=(n, 2))
    w = rng.normal(size=(n, 2))
    x0 = np.zeros(model.n_states)
    _, y = model.simulate(u, w, x0)
    t = np.arange(n) * ts
    expected = np.zeros((n, 4))
    for sig, gain, tau, delay in [
        (u, g.gain, g.tau, g.delay),
        (w, g.disturbance_gain, g.disturbance_tau, g.disturbance_delay),
    ]:
        assert gain is not None and tau is not None and delay is not None
        du = np.diff(sig, axis=0, prepend=0.0)
        for j in range(sig.shape[1]):
            for i in range(4):
                for step in range(n):
                    shifted = t - step * ts
                    resp = fopdt_step(gain[i, j], tau[i, j], delay[i, j], shifted, ts)
                    expected[:, i] += du[step, j] * np.where(shifted >= 0, resp, 0.0)
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    k=st.floats(-10, 10).filter(lambda v: abs(v) > 1e-3),
    tau=st.one_of(st.just(0.0), st.floats(0.05, 50)),
    theta=st.floats(0, 30),
    ts=st.floats(0.1, 5),
)
def test_siso_fopdt_exact_at_samples(k: float, tau: float, theta: float, ts: float) -> None:
    g = TransferMatrix([[k]], [[tau]], [[theta]])
    model = g.discretize(ts)
    n = min(math.ceil((theta + 6 * tau) / ts) + 3, 2000)
    _, y = model.simulate(np.ones((n, 1)))
    t = np.arange(n) * ts
    # exclude the sample that sits within the snapping tolerance of the dead time
    near = np.abs(t - theta) <= 1e-8 * ts
    expected = fopdt_step(k, tau, theta, t, ts)
    np.testing.assert_allclose(y[~near, 0], expected[~near], rtol=0, atol=1e-9 * max(1.0, abs(k)))


# --------------------------------------------------------------------------------------
# Compact realisation
# --------------------------------------------------------------------------------------


def compact_count(g: TransferMatrix, ts: float) -> int:
    """The delay-line rule: per column ceil(max delay / Ts) lags, plus one state per
    element with tau > 0 and K != 0."""
    total = 0
    for gain, tau, delay in [
        (g.gain, g.tau, g.delay),
        (g.disturbance_gain, g.disturbance_tau, g.disturbance_delay),
    ]:
        assert gain is not None and tau is not None and delay is not None
        nonzero = gain != 0
        for j in range(gain.shape[1]):
            if nonzero[:, j].any():
                total += math.ceil(delay[nonzero[:, j], j].max() / ts - 1e-9)
        total += int(np.sum(nonzero & (tau > 0)))
    return total


def one_chain_per_element(g: TransferMatrix, ts: float) -> int:
    """The naive realisation: each nonzero element its own delay chain plus a state."""
    total = 0
    for gain, delay in [(g.gain, g.delay), (g.disturbance_gain, g.disturbance_delay)]:
        assert gain is not None and delay is not None
        for k, theta in zip(gain.ravel(), delay.ravel(), strict=True):
            if k != 0:
                total += math.ceil(theta / ts) + 1
    return total


@pytest.mark.parametrize("ts, expected", [(1.0, 171), (3.0, 81), (4.0, 70)])
def test_shell_state_dimension(ts: float, expected: int) -> None:
    g = shell()
    model = g.discretize(ts)
    naive = one_chain_per_element(g, ts)
    print(f"Shell fractionator, Ts = {ts:g} min: n_states = {model.n_states} (one chain each: {naive})")
    assert model.n_states == compact_count(g, ts) == expected
    assert model.n_states < 0.6 * naive
    assert len(model.state_names) == model.n_states
    assert model.state_names[0] == "top_draw_lag1"
    assert model.state_names[-1] == "x_y7_upper_reflux"


def test_state_order_and_names() -> None:
    model = TransferMatrix(
        [[1.0, 2.0]],
        [[3.0, 0.0]],
        [[1.5, 1.0]],
        disturbance_gain=[[4.0]],
        disturbance_tau=[[2.0]],
        disturbance_delay=[[1.0]],
    ).discretize(1.0)
    assert model.state_names == ("u1_lag1", "u1_lag2", "u2_lag1", "x_y1_u1", "d1_lag1", "x_y1_d1")


# --------------------------------------------------------------------------------------
# LinearModel
# --------------------------------------------------------------------------------------


def test_steady_state_gain_equals_gain_matrix() -> None:
    g = shell()
    for ts in (1.0, 4.0):
        model = g.discretize(ts)
        assert model.is_stable()
        np.testing.assert_allclose(model.steady_state_gain(), g.gain, rtol=1e-12, atol=1e-12)
        assert g.disturbance_gain is not None
        np.testing.assert_allclose(
            model.disturbance_steady_state_gain(), g.disturbance_gain, rtol=1e-12, atol=1e-12
        )
    wb = wood_berry_extended()
    np.testing.assert_allclose(wb.discretize(0.7).steady_state_gain(), wb.gain, atol=1e-12)


def test_steady_state_gain_of_unstable_model_raises() -> None:
    model = LinearModel([[1.0]], [[1.0]], [[1.0]], 1.0)
    assert not model.is_stable()
    with pytest.raises(ModelError, match="steady_state_gain"):
        model.steady_state_gain()
    with pytest.raises(ModelError, match="no disturbance"):
        model.disturbance_steady_state_gain()


def test_simulate_shapes_initial_state_and_step_response() -> None:
    model = LinearModel([[0.5, 0.0], [0.0, 0.2]], [[1.0], [0.0]], [[1.0, 1.0]], 2.0, D=[[0.1]])
    x, y = model.simulate(np.ones(5), x0=[0.0, 1.0])  # 1-D input allowed for m = 1
    assert x.shape == (5, 2) and y.shape == (5, 1)
    np.testing.assert_allclose(x[:, 1], 0.2 ** np.arange(5))
    np.testing.assert_allclose(y[0, 0], 1.0 + 0.1)
    resp = model.step_response(4)
    assert resp.shape == (4, 1, 1)
    np.testing.assert_allclose(resp[:, 0, 0], [0.1, 1.1, 1.6, 1.85])
    assert model.B_d is None and model.C_d is None and model.n_disturbances == 0


def test_arrays_are_read_only_copies() -> None:
    a = np.array([[0.5]])
    model = LinearModel(a, [[1.0]], [[1.0]], 1.0)
    a[0, 0] = 0.9
    assert model.A[0, 0] == 0.5
    with pytest.raises(ValueError):
        model.A[0, 0] = 0.1
    g = TransferMatrix([[1.0]], [[2.0]], [[0.0]])
    with pytest.raises(ValueError):
        g.gain[0, 0] = 3.0
    assert g.disturbance_gain is None and g.n_disturbances == 0 and g.disturbance_names == ()


def test_only_one_disturbance_matrix_means_the_other_is_zero() -> None:
    model = LinearModel([[0.5]], [[1.0]], [[1.0]], 1.0, C_d=[[2.0, 3.0]])
    assert model.n_disturbances == 2
    assert model.B_d is not None and np.all(model.B_d == 0)
    assert model.disturbance_names == ("d1", "d2")


def test_scalar_tau_and_delay_broadcast() -> None:
    g = TransferMatrix([[1.0, 2.0], [3.0, 4.0]], 5.0, 0.0)
    assert g.tau.shape == (2, 2) and np.all(g.tau == 5.0)


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------

_OK = {"gain": [[1.0, 2.0]], "tau": [[1.0, 1.0]], "delay": [[0.0, 1.0]]}


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"gain": [1.0, 2.0]}, "gain"),
        ({"gain": np.zeros((0, 2)), "tau": np.zeros((0, 2)), "delay": np.zeros((0, 2))}, "gain"),
        ({"tau": [[1.0, 1.0, 1.0]]}, "tau"),
        ({"delay": [[1.0], [1.0]]}, "delay"),
        ({"tau": [[1.0, -1.0]]}, "tau[0][1]"),
        ({"delay": [[-0.5, 1.0]]}, "delay[0][0]"),
        ({"gain": [[np.nan, 1.0]]}, "gain[0][0]"),
        ({"tau": [[np.inf, 1.0]]}, "tau[0][0]"),
        ({"delay": [[0.0, np.nan]]}, "delay[0][1]"),
        ({"input_names": ["a", "a"]}, "input_names[1]"),
        ({"input_names": ["a"]}, "input_names"),
        ({"output_names": ["bad name"]}, "output_names[0]"),
        ({"disturbance_gain": [[1.0]]}, "disturbance_tau"),
        (
            {"disturbance_gain": [[1.0]], "disturbance_tau": [[1.0]], "disturbance_delay": [[1.0, 2.0]]},
            "disturbance_delay",
        ),
        (
            {"disturbance_gain": [[1.0], [2.0]], "disturbance_tau": 1.0, "disturbance_delay": 0.0},
            "disturbance_gain",
        ),
        (
            {"disturbance_gain": [[1.0]], "disturbance_tau": [[-1.0]], "disturbance_delay": [[0.0]]},
            "disturbance_tau[0][0]",
        ),
        ({"disturbance_names": ["d1"]}, "disturbance_names"),
        (
            {
                "disturbance_gain": [[1.0]],
                "disturbance_tau": 1.0,
                "disturbance_delay": 0.0,
                "disturbance_names": ["u1"],
            },
            "disturbance_names[0]",
        ),
        ({"gain": "big"}, "gain"),
        ({"tau": None}, "tau"),
    ],
)
def test_transfer_matrix_validation(changes: dict[str, object], field: str) -> None:
    kwargs = {**_OK, **changes}
    with pytest.raises((ValidationError, ValidationTypeError)) as info:
        TransferMatrix(**kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(field + ":"), str(info.value)


@pytest.mark.parametrize("ts", [0.0, -1.0, np.nan, np.inf])
def test_discretize_rejects_bad_sample_time(ts: float) -> None:
    with pytest.raises(ValidationError, match="sample_time"):
        TransferMatrix(**_OK).discretize(ts)  # type: ignore[arg-type]


_LM = {"A": [[0.5, 0.0], [0.1, 0.4]], "B": [[1.0], [0.0]], "C": [[0.0, 1.0]], "sample_time": 1.0}


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"A": [[0.5, 0.0]]}, "A"),
        ({"B": [[1.0, 0.0, 2.0]]}, "B"),
        ({"C": [[1.0, 2.0, 3.0]]}, "C"),
        ({"D": [[1.0, 2.0]]}, "D"),
        ({"B_d": [[1.0], [2.0], [3.0]]}, "B_d"),
        ({"B_d": [[1.0], [2.0]], "C_d": [[1.0, 2.0]]}, "C_d"),
        ({"A": [[np.nan, 0.0], [0.0, 0.0]]}, "A[0][0]"),
        ({"sample_time": 0.0}, "sample_time"),
        ({"sample_time": -2.0}, "sample_time"),
        ({"sample_time": [1.0, 2.0]}, "sample_time"),
        ({"state_names": ["x", "x"]}, "state_names[1]"),
        ({"state_names": ["x"]}, "state_names"),
        ({"disturbance_names": ["w"]}, "disturbance_names"),
        ({"B_d": [[1.0], [2.0]], "disturbance_names": ["u1"]}, "disturbance_names[0]"),
        ({"input_names": "u1"}, "input_names"),
    ],
)
def test_linear_model_validation(changes: dict[str, object], field: str) -> None:
    kwargs = {**_LM, **changes}
    with pytest.raises((ValidationError, ValidationTypeError)) as info:
        LinearModel(**kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(field + ":"), str(info.value)


def test_simulate_validation() -> None:
    model = LinearModel(**_LM)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="^u:"):
        model.simulate(np.ones((3, 2)))
    with pytest.raises(ValidationError, match="^x0:"):
        model.simulate(np.ones((3, 1)), x0=[1.0, 2.0, 3.0])
    with pytest.raises(ValidationError, match="^w:"):
        model.simulate(np.ones((3, 1)), w=np.ones((3, 1)))
    with pytest.raises(ValidationError, match="^n_steps:"):
        model.step_response(0)


# --------------------------------------------------------------------------------------
# python-control interop
# --------------------------------------------------------------------------------------


def _assert_same(a: LinearModel, b: LinearModel) -> None:
    for name in ("A", "B", "C", "D", "B_d", "C_d"):
        ma, mb = getattr(a, name), getattr(b, name)
        if ma is None:
            assert mb is None, name
        else:
            np.testing.assert_array_equal(ma, mb, err_msg=name)
    assert a.sample_time == b.sample_time
    assert a.input_names == b.input_names
    assert a.output_names == b.output_names
    assert a.disturbance_names == b.disturbance_names
    assert a.state_names == b.state_names


def test_control_round_trip_with_disturbances() -> None:
    control = pytest.importorskip("control")
    model = shell().discretize(4.0)
    sys_ = model.to_control()
    assert isinstance(sys_, control.StateSpace)
    assert sys_.dt == 4.0
    assert sys_.ninputs == 5 and sys_.noutputs == 7 and sys_.nstates == 70
    assert list(sys_.input_labels) == list(model.input_names + model.disturbance_names)
    back = LinearModel.from_control(sys_, n_disturbances=2)
    _assert_same(model, back)


def test_control_round_trip_without_disturbances_and_transfer_matrix_shortcut() -> None:
    pytest.importorskip("control")
    g = TransferMatrix([[12.8, -18.9], [6.6, -19.4]], [[16.7, 21.0], [10.9, 14.4]], [[1.0, 3.0], [7.0, 3.0]])
    model = g.discretize(2.5)
    back = LinearModel.from_control(g.to_control(2.5))
    _assert_same(model, back)


def test_control_static_gain_model() -> None:
    pytest.importorskip("control")
    model = TransferMatrix([[2.0, 3.0]], [[0.0, 0.0]], [[0.0, 0.0]]).discretize(1.0)
    assert model.n_states == 0
    _assert_same(model, LinearModel.from_control(model.to_control()))
    np.testing.assert_array_equal(model.steady_state_gain(), [[2.0, 3.0]])


def test_from_control_rejects_continuous_and_non_systems() -> None:
    control = pytest.importorskip("control")
    with pytest.raises(ValidationError, match="^sys:.*discrete"):
        LinearModel.from_control(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(ValidationError, match="^sys:"):
        LinearModel.from_control(control.tf([1.0], [10.0, 1.0]))
    with pytest.raises(ValidationTypeError, match="^sys:"):
        LinearModel.from_control(np.eye(2))


def test_from_control_sample_time_rules() -> None:
    control = pytest.importorskip("control")
    untimed = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], True)
    with pytest.raises(ValidationError, match="^sample_time:"):
        LinearModel.from_control(untimed)
    assert LinearModel.from_control(untimed, sample_time=3.0).sample_time == 3.0
    timed = control.ss([[0.5]], [[1.0]], [[1.0]], [[0.0]], 2.0)
    with pytest.raises(ValidationError, match="^sample_time:"):
        LinearModel.from_control(timed, sample_time=3.0)
    with pytest.raises(ValidationError, match="^n_disturbances:"):
        LinearModel.from_control(timed, n_disturbances=1)
    # python-control's default labels (u[0], x[0]) are not valid names: defaults are used
    model = LinearModel.from_control(timed)
    assert model.input_names == ("u1",) and model.state_names == ("x1",)


def test_from_control_mimo_transfer_function() -> None:
    control = pytest.importorskip("control")
    num = [[[0.4], [0.0, 0.3]], [[1.0], [0.2]]]
    den = [[[1.0, -0.6], [1.0, -0.7]], [[1.0, -0.5], [1.0, -0.8]]]
    tf = control.tf(num, den, 1.0)
    model = LinearModel.from_control(tf, n_disturbances=1)
    assert model.n_inputs == 1 and model.n_disturbances == 1 and model.n_outputs == 2
    np.testing.assert_allclose(model.steady_state_gain()[:, 0], [1.0, 2.0])
    np.testing.assert_allclose(model.disturbance_steady_state_gain()[:, 0], [1.0, 1.0])


def test_missing_control_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "control", None)
    model = LinearModel(**_LM)  # type: ignore[arg-type]
    with pytest.raises(ImportError, match=r"pip install 'backlash-mpc\[control\]'"):
        model.to_control()


def test_a_transfer_matrix_discretises_once_per_sample_time() -> None:
    """The model is made once per sample time and handed out again (it is immutable: its
    arrays are read-only), so a study's runs and strategies do not discretise the same plant
    again and again; another sample time is another model."""
    plant = TransferMatrix([[2.0, 1.0]], [[10.0, 5.0]], [[1.5, 0.0]])
    a, b, c = plant.discretize(1.0), plant.discretize(1), plant.discretize(0.5)
    assert a is b and c is not a
    assert not a.A.flags.writeable and not a.B.flags.writeable
    fresh = TransferMatrix([[2.0, 1.0]], [[10.0, 5.0]], [[1.5, 0.0]]).discretize(1.0)
    np.testing.assert_array_equal(a.A, fresh.A)
    np.testing.assert_array_equal(a.B, fresh.B)
    assert c.A.shape != a.A.shape or not np.array_equal(c.A, a.A)
