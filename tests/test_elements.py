"""General transfer elements (num/den with dead time): exact ZOH against analytic step
responses, the FOPDT form against the gain/tau form, refusals, python-control import."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backlash_mpc import LinearModel, TransferMatrix
from backlash_mpc.errors import ModelError, ValidationError, ValidationTypeError
from backlash_mpc.plant.signals import Signals
from plants import wood_berry

K = 1.7


def _underdamped(t: np.ndarray, wn: float = 0.8, zeta: float = 0.3) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    env = np.exp(-zeta * wn * t)
    return K * (1 - env * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))


# (name, num, den, analytic unit-step response s(t) for t >= 0, right limit at 0)
KINDS = [
    ("first order", [K], [6.7, 1.0], lambda t: K * (1 - np.exp(-t / 6.7))),
    ("pure gain", [K], [1.0], lambda t: np.full_like(t, K)),
    (
        "lead-lag",
        [K * 11.61, K],
        [3.89, 1.0],
        lambda t: K * (1 - (1 - 11.61 / 3.89) * np.exp(-t / 3.89)),
    ),
    (
        "second order with lead",
        [K * 11.61, K],
        [3.89 * 18.8, 3.89 + 18.8, 1.0],
        lambda t: (
            K
            * (
                1
                - (3.89 - 11.61) / (3.89 - 18.8) * np.exp(-t / 3.89)
                - (18.8 - 11.61) / (18.8 - 3.89) * np.exp(-t / 18.8)
            )
        ),
    ),
    ("under-damped", [K * 0.64], [1.0, 2 * 0.3 * 0.8, 0.64], _underdamped),
    ("integrating", [K], [1.0, 0.0], lambda t: K * t),
    (
        "integrating with lag",
        [K],
        [4.0, 1.0, 0.0],
        lambda t: K * (t - 4.0 * (1 - np.exp(-t / 4.0))),
    ),
]


@pytest.mark.parametrize("ts, theta", [(1.0, 2.6), (0.7, 3.0), (1.0, 0.4), (2.0, 7.9)])
@pytest.mark.parametrize("name, num, den, exact", KINDS, ids=[k[0] for k in KINDS])
def test_step_response_of_each_kind_is_exact(name, num, den, exact, ts: float, theta: float) -> None:  # type: ignore[no-untyped-def]
    model = TransferMatrix(num=[[num]], den=[[den]], delay=theta).discretize(ts)
    steps = 80
    y = model.step_response(steps)[:, 0, 0]
    t = np.arange(steps) * ts - theta
    # the held input reaches the element theta later; the sampled output is the right limit
    want = np.where(t >= -1e-12, exact(np.maximum(t, 0.0)), 0.0)
    err = np.max(np.abs(y - want) / np.maximum(1.0, np.abs(want)))
    assert err < 1e-9, (name, err)


def test_fopdt_as_num_den_gives_the_gain_tau_trajectories() -> None:
    wb = wood_berry()
    tf = TransferMatrix(
        num=[[[k] for k in row] for row in wb.gain],
        den=[[[t, 1.0] for t in row] for row in np.asarray(wb.tau)],
        delay=wb.delay,
        input_names=wb.input_names,
        output_names=wb.output_names,
        disturbance_num=[[[3.8]], [[4.9]]],
        disturbance_den=[[[14.9, 1.0]], [[13.2, 1.0]]],
        disturbance_delay=[[8.0], [3.0]],
        disturbance_names=["feed"],
    )
    rng = np.random.default_rng(4)
    worst = 0.0
    for ts in (1.0, 0.7, 2.3):
        a, b = wb.discretize(ts), tf.discretize(ts)
        assert a.n_states == b.n_states and a.state_names == b.state_names
        u, w = rng.standard_normal((300, 2)), rng.standard_normal((300, 1))
        worst = max(worst, float(np.max(np.abs(a.simulate(u, w)[1] - b.simulate(u, w)[1]))))
    print(f"\nFOPDT num/den vs gain/tau: largest output difference {worst:.2e}")
    assert worst < 1e-12


def test_mixed_orders_share_the_delay_line_of_their_column() -> None:
    g = TransferMatrix(
        num=[[[1.0], [2.0, 1.0]], [[0.5], [1.0]]],
        den=[[[5.0, 1.0], [3.0, 4.0, 1.0]], [[1.0, 0.0], [2.0, 1.0]]],
        delay=[[2.5, 1.0], [4.0, 0.0]],
    )
    model = g.discretize(1.0)
    # u1's line: ceil(4.0) = 4 states, u2's: 1; elements 1 + 2 + 1 + 1 states
    assert model.n_states == 4 + 1 + 5
    assert "x_y1_u2_2" in model.state_names and "x_y2_u1" in model.state_names
    assert not model.has_feedthrough


def test_direct_feedthrough_without_dead_time_is_refused_with_the_reason() -> None:
    with pytest.raises(ValidationError, match=r"^num\[0\]\[1\]:.*measured before the command") as info:
        TransferMatrix(num=[[[1.0], [2.0, 1.0]]], den=[[[5.0, 1.0], [4.0, 1.0]]], delay=[[0.0, 0.0]])
    assert "deg num = deg den" in str(info.value)
    # a dead time below the snapping tolerance is no dead time either
    g = TransferMatrix(num=[[[2.0, 1.0]]], den=[[[4.0, 1.0]]], delay=1e-12)
    with pytest.raises(ValidationError, match=r"^delay\[0\]\[0\]:.*direct feedthrough"):
        g.discretize(1.0)
    # with a dead time it is fine, and in the disturbance channels too
    assert TransferMatrix(num=[[[2.0, 1.0]]], den=[[[4.0, 1.0]]], delay=0.5).discretize(1.0).n_states == 2


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"num": [[[1.0, 2.0, 3.0]]], "den": [[[1.0, 1.0]]], "delay": 1.0}, "num[0][0]"),
        ({"num": [[[1.0]]], "den": [[[0.0, 0.0]]], "delay": 1.0}, "den[0][0]"),
        ({"num": [[[1.0]]], "den": [[[1.0, 1.0]], [[1.0]]], "delay": 1.0}, "den"),
        ({"num": [[[1.0]]], "delay": 1.0}, "den"),
        ({"num": [[[1.0]]], "den": [[[1.0, 1.0]]], "gain": [[1.0]]}, "gain"),
        ({"num": [[[np.nan]]], "den": [[[1.0, 1.0]]]}, "num[0][0][0]"),
        ({"num": [[[1.0], [1.0]]], "den": [[[1.0, 1.0]]]}, "den"),
        ({"num": [[[1.0]]], "den": [[[1.0, 1.0]]], "delay": [[-1.0]]}, "delay[0][0]"),
        ({"num": [[[]]], "den": [[[1.0, 1.0]]]}, "num[0][0]"),
        ({"num": "s+1", "den": [[[1.0, 1.0]]]}, "num"),
        (
            {
                "gain": [[1.0]],
                "tau": 1.0,
                "delay": 1.0,
                "disturbance_num": [[[1.0]]],
                "disturbance_den": [[[1.0]]],
            },
            "disturbance_num[0][0]",
        ),
    ],
)
def test_num_den_validation(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises((ValidationError, ValidationTypeError)) as info:
        TransferMatrix(**kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(field + ":"), str(info.value)


def test_properties_of_the_num_den_form() -> None:
    g = TransferMatrix(num=[[[2.0], [1.0]]], den=[[[3.0, 1.0], [1.0, 0.0]]], delay=1.0)
    assert g.form == "num/den" and g.tau is None
    np.testing.assert_array_equal(g.gain, [[2.0, np.inf]])  # an integrator has no steady gain
    model = g.discretize(1.0)
    with pytest.raises(ModelError):
        model.steady_state_gain()
    fo = TransferMatrix([[2.0, 3.0]], [[4.0, 0.0]], 1.0)
    assert fo.form == "gain/tau"
    assert [list(d) for d in fo.den[0]] == [[4.0, 1.0], [1.0]]


def test_names_and_counts_live_in_one_base() -> None:
    for cls in (TransferMatrix, LinearModel):
        assert issubclass(cls, Signals)
        for prop in ("n_inputs", "n_outputs", "n_disturbances", "input_names", "output_names"):
            assert prop not in cls.__dict__, (cls, prop)


def test_rest_state_with_an_integrator() -> None:
    model = TransferMatrix(num=[[[1.0], [2.0]]], den=[[[1.0, 0.0], [5.0, 1.0]]], delay=1.0).discretize(1.0)
    np.testing.assert_array_equal(model.rest_state([0.0, 0.0]), np.zeros(model.n_states))
    x = model.rest_state([0.0, 0.5])  # the integrator is not driven: a state at rest exists
    np.testing.assert_allclose(model.A @ x + model.B @ [0.0, 0.5], x, atol=1e-12)
    np.testing.assert_allclose(model.C @ x, [1.0])
    with pytest.raises(ModelError, match="integrator"):
        model.rest_state([0.3, 0.0])


# --- python-control --------------------------------------------------------------------------


def test_from_control_continuous_mimo_with_dead_times() -> None:
    control = pytest.importorskip("control")
    num = [[[0.66], [-0.61]], [[1.11], [0.87 * 11.61, 0.87]]]
    den = [[[6.7, 1.0], [8.64, 1.0]], [[3.25, 1.0], [3.89 * 18.8, 3.89 + 18.8, 1.0]]]
    delay = [[2.6, 3.5], [6.5, 1.0]]
    tf = control.tf(num, den, inputs=["L", "F"], outputs=["xd", "T"])
    g = TransferMatrix.from_control(tf, delay=delay, n_disturbances=1)
    assert g.input_names == ("L",) and g.disturbance_names == ("F",) and g.output_names == ("xd", "T")
    direct = TransferMatrix(
        num=[[r[0]] for r in num],
        den=[[r[0]] for r in den],
        delay=[[2.6], [6.5]],
        disturbance_num=[[r[1]] for r in num],
        disturbance_den=[[r[1]] for r in den],
        disturbance_delay=[[3.5], [1.0]],
    )
    a, b = g.discretize(1.0), direct.discretize(1.0)
    np.testing.assert_allclose(a.step_response(60), b.step_response(60), rtol=1e-12, atol=1e-12)
    # against python-control's own ZOH for the delay-free element (delays only shift)
    plain = TransferMatrix.from_control(control.tf([[[1.0, 2.0]]], [[[1.0, 3.0, 2.0]]])).discretize(0.5)
    ref = control.step_response(
        control.c2d(control.tf([1.0, 2.0], [1.0, 3.0, 2.0]), 0.5), T=np.arange(40) * 0.5
    )
    np.testing.assert_allclose(plain.step_response(40)[:, 0, 0], np.ravel(ref.outputs), atol=1e-12)


def test_from_control_refuses_discrete_and_hints_the_other_way() -> None:
    control = pytest.importorskip("control")
    with pytest.raises(ValidationError, match="^tf:.*LinearModel.from_control"):
        TransferMatrix.from_control(control.tf([1.0], [1.0, -0.5], 1.0))
    with pytest.raises(ValidationTypeError, match="^tf:.*control.tf"):
        TransferMatrix.from_control(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(ValidationError, match=r"^sys:.*TransferMatrix.from_control\(tf, delay"):
        LinearModel.from_control(control.tf([1.0], [10.0, 1.0]))
    with pytest.raises(ValidationError, match="^delay:"):
        TransferMatrix.from_control(control.tf([[[1.0], [1.0]]], [[[1.0, 1.0], [2.0, 1.0]]]), delay=[[1.0]])
