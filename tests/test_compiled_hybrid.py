"""The hybrid MPC's compiled step (``fast.kernel.hybrid_kernel`` and, in the convex case,
``hybrid_convex_kernel``) against its numpy path.

As in ``test_compiled``: two controllers built alike, one with ``compiled = False``, through
the same measurements (and valve readbacks); every field of every ``StepResult``, the internal
state and the applied plan (``last_plan``) must agree. Each test also checks that the kernel
really ran, counting its calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backlash_mpc import MPCSettings, TransferMatrix
from backlash_mpc.control.base import Measurement
from backlash_mpc.control.hybrid import HybridMPC
from backlash_mpc.errors import ValidationError
from backlash_mpc.fast import daqp_c as _daqp_c
from backlash_mpc.fast import loader as _compiled
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy
from test_compiled import assert_same
from test_hybrid import random_case

pytestmark = pytest.mark.skipif(
    not (_compiled.available()[0] and _daqp_c.available()[0]),
    reason=f"compiled step off here: {_compiled.available()[1] or _daqp_c.available()[1]}",
)


class Counting:
    """Wraps a controller's kernels and counts the steps each ran: ``calls`` the
    mixed-integer problem's, ``convex_calls`` the convex case's."""

    def __init__(self, ctrl: HybridMPC) -> None:
        ctrl.prepare()
        assert ctrl._fast is not None, "the hybrid's compiled step did not set up"
        self.calls = self.convex_calls = 0
        mixed, convex = ctrl._fast.entry, None

        def count_mixed(*args: Any) -> Any:
            self.calls += 1
            return mixed(*args)

        ctrl._fast.entry = count_mixed
        if ctrl.play.fast_convex is not None:
            convex = ctrl.play.fast_convex.entry

            def count_convex(*args: Any) -> Any:
                self.convex_calls += 1
                return convex(*args)

            ctrl.play.fast_convex.entry = count_convex


def pair(make: Any) -> tuple[HybridMPC, HybridMPC, Counting]:
    fast, slow = make(), make()
    slow.compiled = False
    return fast, slow, Counting(fast)


def same_state(fast: HybridMPC, slow: HybridMPC, k: int) -> None:
    np.testing.assert_allclose(fast._x, slow._x, rtol=0, atol=1e-10, err_msg=str(k))
    np.testing.assert_allclose(fast.last_command, slow.last_command, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.last_intended, slow.last_intended, rtol=0, atol=1e-12)
    if slow._last is None:
        assert fast._last is None, k
        return
    assert fast._last is not None, k
    for a, b in zip(fast.last_plan(), slow.last_plan(), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=str(k))
    np.testing.assert_allclose(fast._last[2], slow._last[2], rtol=0, atol=1e-12, err_msg=str(k))


def run_pair(
    fast: HybridMPC, slow: HybridMPC, ys: list[Any], rs: list[Any], pos: list[Any] | None = None
) -> None:
    for k, (y, r) in enumerate(zip(ys, rs, strict=True)):
        p = None if pos is None else pos[k]
        a, b = fast.step(Measurement(y, p), r), slow.step(Measurement(y, p), r)
        assert_same(a, b, k)
        same_state(fast, slow, k)


CASES = [
    ("shell-e1", {"move_penalty": "command"}),
    # Δv: the convex case's steps run the convex kernel, the others the mixed-integer one
    ("shell-e2", {"measured_position": True, "backlash_estimate": [0.0, 1.5, 0.0]}),
    ("wood-berry-cycle", {"move_penalty": "command", "command_rate_max": [0.05, 1.0]}),
    ("wood-berry-cycle", {"measured_position": True, "backlash_estimate": [0.3, 0.0]}),
    ("wood-berry-e2", {"measured_position": True, "move_penalty": "command"}),
]


@pytest.mark.parametrize(("case", "options"), CASES)
def test_closed_loop_is_the_numpy_paths(case: str, options: dict[str, Any]) -> None:
    sc = load_scenario(case)
    model = sc.model()
    runs = []
    counter = None
    for compiled in (True, False):
        valve = sc.valve()
        opts = dict(options)
        if "backlash_estimate" in opts:  # given as a ratio of the true backlash
            opts["backlash_estimate"] = [
                q * d for q, d in zip(opts["backlash_estimate"], sc.backlash, strict=True)
            ]
        ctrl = build_strategy("hybrid", Plant(model, valve), sc.settings, **opts).controller
        ctrl.compiled = compiled
        if compiled:
            counter = Counting(ctrl)
        res = simulate(model, valve, ctrl, 300, disturbances=sc.disturbances, setpoint=sc.settings.setpoint)
        runs.append(res)
    a, b = runs
    assert not ctrl.runs_compiled  # (the last one built: the numpy path's)
    assert counter is not None and counter.calls + counter.convex_calls == 300  # every step compiled
    if "move_penalty" not in options:  # Δv: both kernels ran
        assert counter.calls > 0 and counter.convex_calls > 0
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-10)
    assert list(a.status) == list(b.status)


def test_random_hybrids_step_alike() -> None:
    rng = np.random.default_rng(12)
    done = kernel_steps = convex_steps = measured = 0
    while done < 60:
        case = random_case(rng)
        opts = dict(case.options)
        opts["measured_position"] = bool(rng.random() < 0.4)
        opts["detect_convex"] = bool(rng.random() < 0.7)
        try:
            fast, slow, counter = pair(
                lambda c=case, o=opts: HybridMPC(c.model, c.settings, backlash_estimate=c.d, **o)
            )
        except ValidationError:
            continue
        for c in (fast, slow):
            c.reset(case.u0)
        p, m = case.model.n_outputs, case.model.n_inputs
        n = int(rng.integers(5, 20))
        ys = [rng.normal(0.0, 0.5, p) for _ in range(n)]
        rs = [rng.normal(0.0, 0.5, p) if rng.random() < 0.6 else None for _ in range(n)]
        pos = None
        if opts["measured_position"]:  # readbacks up to 2d̂ off the start, now and then bad or none
            pos = []
            for _ in range(n):
                v = case.u0 + rng.uniform(-2, 2, m) * case.d
                if rng.random() < 0.1:
                    v[0] = np.nan
                pos.append(v if rng.random() < 0.8 else None)
            measured += 1
        run_pair(fast, slow, ys, rs, pos)
        kernel_steps += counter.calls
        convex_steps += counter.convex_calls
        done += 1
    assert kernel_steps > 200 and convex_steps > 50 and measured > 10


def test_holds_resets_and_bad_measurements_keep_both_paths_alike() -> None:
    sc = load_scenario("shell-e1")
    d = np.array([0.025, 0.025, 0.0])
    s = sc.settings.replace(control_horizon=2, command_min=sc.command_min, command_max=sc.command_max)
    fast, slow, counter = pair(lambda: HybridMPC(sc.model(), s, backlash_estimate=d, move_penalty="command"))
    rng = np.random.default_rng(3)
    ys = [rng.normal(0, 0.3, 7) for _ in range(30)]
    ys[7] = np.full(7, np.nan)  # held: bad measurement (the numpy path reports it)
    ys[12][3] = np.inf
    run_pair(fast, slow, ys, [None] * 30)
    for c in (fast, slow):
        c.reset(u0=[0.1, -0.2, 0.0], command0=[0.125, -0.19, 0.0])  # u2 inside its dead band
    run_pair(fast, slow, ys[::-1], [None] * 30)
    assert counter.calls >= 56  # all but the two bad measurements of each run
    with pytest.raises(ValidationError, match="setpoint"):
        fast.step(np.zeros(7), setpoint=[np.nan] * 7)


def test_an_infeasible_step_holds_alike() -> None:
    model = TransferMatrix([[2.0, 1.0]], [[4.0, 6.0]], [[0.0, 1.0]]).discretize(1.0)
    s = MPCSettings(
        prediction_horizon=8,
        control_horizon=2,
        command_min=-0.3,
        command_max=0.3,
        terminal="output",
        setpoint=[0.2],
    )
    fast, slow, counter = pair(
        lambda: HybridMPC(model, s, backlash_estimate=[0.05, 0.0], move_penalty="command")
    )
    ys = [np.zeros(1)] * 4 + [np.full(1, -5.0)] * 3 + [np.zeros(1)] * 4
    rs = [None] * 4 + [[3.0]] * 3 + [None] * 4  # setpoint 3: out of reach
    for k, (y, r) in enumerate(zip(ys, rs, strict=True)):
        a, b = fast.step(y, r), slow.step(y, r)
        assert_same(a, b, k)
        same_state(fast, slow, k)
        if r is not None:
            assert a.status == "infeasible" and not a.success
            assert np.all(np.isfinite(a.command))
    assert counter.calls == len(ys)


@pytest.mark.parametrize("flag", [_compiled.NOT_FINITE_POINT, _compiled.UPDATE_FAILED])
def test_kernel_failures_hold_the_last_command(flag: int) -> None:
    sc = load_scenario("shell-e1")
    ctrl = build_strategy(
        "hybrid", Plant(sc.model(), sc.valve()), sc.settings, move_penalty="command"
    ).controller
    y = np.full(sc.model().n_outputs, 0.05)
    for _ in range(3):
        ctrl.step(y)
    assert ctrl.runs_compiled
    before, plan = ctrl.last_command, ctrl.last_plan()
    kernel = ctrl._fast.entry

    def failing(*a: Any) -> Any:
        return flag, np.nan, 1e-6, 3, 1

    ctrl._fast.entry = failing
    res = ctrl.step(y)
    assert res.status == "failed" and not res.success
    np.testing.assert_array_equal(res.command, before)
    np.testing.assert_array_equal(ctrl.last_plan()[1], plan[1])  # the plan of the last applied step
    ctrl._fast.entry = kernel
    assert ctrl.step(y).success


def cycle_pair_at_the_limit() -> tuple[HybridMPC, HybridMPC, Counting]:
    """Two hybrids of the Wood–Berry cycle case (the first compiled, its kernels counted), both
    started inside the band at the command limit: their steps go through both kernels."""
    sc = load_scenario("wood-berry-cycle")
    model = sc.model()
    fast, slow, counter = pair(
        lambda: build_strategy("hybrid", Plant(model, sc.valve()), sc.settings).controller
    )
    for c in (fast, slow):
        c.reset(u0=c.command_max - 0.5 * c.backlash_estimate)
    return fast, slow, counter


def test_each_step_runs_the_kernel_of_its_case() -> None:
    fast, slow, counter = cycle_pair_at_the_limit()
    convex = 0
    y = np.zeros(fast.n_outputs)
    for k in range(40):
        case = fast.convex_case
        assert case == slow.convex_case
        convex += case
        a, b = fast.step(y + 0.01 * k), slow.step(y + 0.01 * k)
        assert_same(a, b, k)
        same_state(fast, slow, k)
        assert fast._last is not None and fast._last[3] == case
    assert 0 < convex < 40
    assert counter.calls == 40 - convex and counter.convex_calls == convex


def test_kept_results_of_both_kernels_never_change(monkeypatch: pytest.MonkeyPatch) -> None:
    """The mixed-integer and the convex case's kernels write into the same blocks of fresh
    rows (``OutRows``, here of its fewest rows): results of both, kept over more steps than a
    block holds, still equal the numpy path's and are read-only."""
    from backlash_mpc.control.compiled import OutRows

    monkeypatch.setattr(OutRows, "BYTES", 0)
    fast, slow, counter = cycle_pair_at_the_limit()
    y = np.zeros(fast.n_outputs)
    n = OutRows.MIN_ROWS + 30
    ys = [y + 0.3 * np.sin(0.2 * k) for k in range(n)]
    kept = [(fast.step(yk), slow.step(yk)) for yk in ys]
    assert counter.calls > 0 and counter.convex_calls > 0
    assert counter.calls + counter.convex_calls == n
    for k, (a, b) in enumerate(kept):
        assert_same(a, b, k)
        assert not (a.command.flags.writeable or a.moves.flags.writeable), k
