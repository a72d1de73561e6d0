"""The compiled step (numba) against the numpy path: the same numbers, step by step.

Every test runs two controllers built alike, one with ``compiled = False``, through the same
measurements and compares every field of every ``StepResult`` and the internal state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from backlash_mpc import MIQPMPC, MPC, MPCSettings, TransferMatrix
from backlash_mpc.control.solvers import DaqpSolver
from backlash_mpc.errors import ValidationError
from backlash_mpc.fast import daqp_c as _daqp_c
from backlash_mpc.fast import loader as _compiled
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy
from test_bench import random_controller

pytestmark = pytest.mark.skipif(
    not (_compiled.available()[0] and _daqp_c.available()[0]),
    reason=f"compiled step off here: {_compiled.available()[1] or _daqp_c.available()[1]}",
)


def assert_same(a: Any, b: Any, k: int = -1) -> None:
    """Two StepResults: equal to round-off (BLAS may sum in another order)."""
    assert a.status == b.status and a.success == b.success, (k, a.status, b.status, a.message, b.message)
    assert a.message == b.message and a.nodes == b.nodes and a.iterations == b.iterations, k
    np.testing.assert_allclose(a.command, b.command, rtol=0, atol=1e-12, err_msg=str(k))
    np.testing.assert_allclose(a.intended, b.intended, rtol=0, atol=1e-12, err_msg=str(k))
    np.testing.assert_allclose(a.moves, b.moves, rtol=0, atol=1e-12, err_msg=str(k))
    if np.isnan(b.objective):
        assert np.isnan(a.objective)
    else:
        assert a.objective == pytest.approx(b.objective, rel=1e-11, abs=1e-12), k
    assert a.solve_time >= 0 and b.solve_time >= 0
    if a.success:  # shared with the controller's state: read-only
        assert not a.command.flags.writeable and not a.intended.flags.writeable


def pair(make: Any) -> tuple[Any, Any]:
    fast, slow = make(), make()
    slow.compiled = False
    return fast, slow


def run_pair(fast: Any, slow: Any, ys: list[np.ndarray], rs: list[Any]) -> int:
    for k, (y, r) in enumerate(zip(ys, rs, strict=True)):
        a, b = fast.step(y, r), slow.step(y, r)
        assert_same(a, b, k)
        np.testing.assert_allclose(fast._x, slow._x, rtol=0, atol=1e-10, err_msg=str(k))
        if isinstance(fast, MIQPMPC):
            np.testing.assert_array_equal(fast.direction, slow.direction)
    return len(ys)


@pytest.mark.parametrize(
    ("case", "strategy", "encoding"),
    [
        ("shell-e1", "miqp", "compact"),
        ("shell-e3", "miqp", "tight"),
        ("wood-berry-cycle", "miqp", "compact"),
        ("wood-berry-cycle", "standard", None),
        ("shell-e3", "standard", None),
    ],
)
def test_closed_loop_is_the_numpy_paths(case: str, strategy: str, encoding: str | None) -> None:
    sc = load_scenario(case)
    model = sc.model()
    runs = []
    for compiled in (True, False):
        valve = sc.valve()
        kw = {"encoding": encoding} if encoding else {}
        st = build_strategy(strategy, Plant(model, valve), sc.settings, **kw)
        st.controller.compiled = compiled
        res = simulate(
            model, valve, st.controller, 200, disturbances=sc.disturbances, setpoint=sc.settings.setpoint
        )
        runs.append((res, st.controller))
    (a, ca), (b, cb) = runs
    assert ca._fast is not None and cb._fast is None  # the first ran compiled, the second did not
    np.testing.assert_allclose(a.c, b.c, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-10)
    assert list(a.status) == list(b.status)


def test_random_controllers_step_alike() -> None:
    rng = np.random.default_rng(5)
    done = compiled = 0
    while done < 80:
        seed = int(rng.integers(1 << 30))
        try:
            fast, slow = pair(lambda s=seed: random_controller(np.random.default_rng(s)))
        except ValidationError:
            continue
        p = fast.n_outputs
        n = int(rng.integers(5, 25))
        ys = [rng.normal(size=p) for _ in range(n)]
        rs = [rng.normal(size=p) if rng.random() < 0.5 else None for _ in range(n)]
        run_pair(fast, slow, ys, rs)
        compiled += fast._fast is not None
        done += 1
    assert compiled >= 50  # the paper encoding and the others run the numpy path


def test_the_state_advances_alike_bit_for_bit() -> None:
    """Shell's delays make most rows of ``[A B]`` shifts: both paths sum each row over its
    nonzeros (``update_slots``) in one order, so x̂ is the same to the last bit on both after
    every step (a sum in another order on one side alone moves DAQP's iterations on the
    random controllers above)."""
    from backlash_mpc.control.mpc import update_slots

    sc = load_scenario("shell-e1")
    d = np.array([0.025, 0.025, 0.0])
    s = sc.settings.replace(control_horizon=2, command_min=sc.command_min, command_max=sc.command_max)
    fast, slow = pair(lambda: MIQPMPC(sc.model(), s, backlash_estimate=d))
    assert fast._update_slots is not None and update_slots(np.ones((2, 9))) is None
    rng = np.random.default_rng(3)
    for k in range(60):
        y, r = rng.normal(0, 0.3, 7), rng.normal(0, 0.2, 7)
        assert_same(fast.step(y, r), slow.step(y, r), k)
        assert np.array_equal(fast._x, slow._x), k
    assert fast.runs_compiled and not slow.runs_compiled


def test_holds_resets_and_bad_measurements_keep_both_paths_alike() -> None:
    sc = load_scenario("shell-e1")
    d = np.array([0.025, 0.025, 0.0])
    s = sc.settings.replace(control_horizon=2, command_min=sc.command_min, command_max=sc.command_max)
    fast, slow = pair(lambda: MIQPMPC(sc.model(), s, backlash_estimate=d))
    rng = np.random.default_rng(1)
    ys = [rng.normal(0, 0.3, 7) for _ in range(30)]
    ys[7] = np.full(7, np.nan)  # held: bad measurement (the numpy path reports it)
    ys[12][3] = np.inf
    run_pair(fast, slow, ys, [None] * 30)
    assert fast._fast is not None
    for c in (fast, slow):
        c.reset(u0=[0.1, -0.2, 0.0], command0=[0.125, -0.225, 0.0])
    run_pair(fast, slow, ys[::-1], [None] * 30)
    with pytest.raises(ValidationError, match="setpoint"):
        fast.step(np.zeros(7), setpoint=[np.nan] * 7)


def test_an_infeasible_step_holds_alike() -> None:
    # an output terminal constraint that the input limits cannot reach: infeasible, held
    model = TransferMatrix([[2.0]], [[4.0]], [[0.0]]).discretize(1.0)
    s = MPCSettings(prediction_horizon=8, input_min=-0.1, input_max=0.1, terminal="output", setpoint=[1.0])
    fast, slow = pair(lambda: MPC(model, s))
    run_pair(fast, slow, [np.zeros(1)] * 3, [None] * 3)
    res = fast.step(np.zeros(1))
    assert res.status == "infeasible" and not res.success
    assert fast._fast is not None


def test_where_the_compiled_step_does_not_apply_it_is_not_used() -> None:
    sc = load_scenario("wood-berry-e3")
    s = sc.settings
    paper = MIQPMPC(sc.model(), s, backlash_estimate=sc.backlash, encoding="paper")
    paper.step(np.zeros(2))
    assert paper._fast is None
    off = MIQPMPC(sc.model(), s, backlash_estimate=sc.backlash)
    off.compiled = False
    off.step(np.zeros(2))
    assert off._fast is None
    wrapped = MIQPMPC(sc.model(), s, backlash_estimate=sc.backlash)
    wrapped._solver.raw_solve = wrapped._solver.raw_solve  # type: ignore[method-assign]
    wrapped.step(np.zeros(2))
    assert wrapped._fast is None
    plain = MIQPMPC(sc.model(), s, backlash_estimate=sc.backlash)
    plain.step(np.zeros(2))
    assert plain._fast is not None


def test_the_switch_off_is_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_compiled, "_numba", None)
    monkeypatch.setattr(_compiled, "_reason", None)
    monkeypatch.setenv("BACKLASH_MPC_COMPILED", "0")
    ok, reason = _compiled.available()
    assert not ok and "BACKLASH_MPC_COMPILED" in str(reason)


def test_a_solver_replaced_after_the_first_step_is_used() -> None:
    sc = load_scenario("wood-berry-e3")
    mpc = MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)
    mpc.step(np.zeros(2))
    first = mpc._fast
    assert first is not None
    fresh = DaqpSolver(binding="model")  # not the C path: the compiled step must not run
    fresh.setup(mpc.problem)
    mpc._solver = fresh
    res = mpc.step(np.array([0.1, -0.1]))
    assert res.success and mpc._fast is None
    mpc._solver = DaqpSolver()
    mpc._solver.setup(mpc.problem)
    assert mpc.step(np.array([0.1, -0.1])).success and mpc._fast is not None and mpc._fast is not first


def test_switching_compiled_after_stepping_takes_effect_and_prepare_sets_it_up() -> None:
    sc = load_scenario("wood-berry-e3")
    mpc = MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)
    mpc.prepare()
    assert mpc._fast is not None
    mpc.step(np.zeros(2))
    mpc.compiled = False
    mpc.step(np.zeros(2))
    assert mpc._fast is None
    mpc.compiled = True
    mpc.step(np.zeros(2))
    assert mpc._fast is not None


@pytest.mark.parametrize("flag", [_compiled.NOT_FINITE_POINT, _compiled.UPDATE_FAILED])
def test_kernel_failures_hold_the_last_command(flag: int) -> None:
    sc = load_scenario("wood-berry-e3")
    mpc = MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)
    for _ in range(3):
        mpc.step(np.array([0.2, -0.1]))
    before = mpc.last_command
    kernel = mpc._fast.entry

    def failing(*a: Any) -> Any:
        return flag, np.nan, 1e-6, 3, 1

    mpc._fast.entry = failing
    res = mpc.step(np.array([0.2, -0.1]))
    assert res.status == "failed" and not res.success
    np.testing.assert_array_equal(res.command, before)
    mpc._fast.entry = kernel
    assert mpc.step(np.array([0.2, -0.1])).success


def infeasible_case() -> tuple[Any, MPCSettings, list[np.ndarray], list[Any]]:
    """A two-input plant, its MIQP settings, and measurements and setpoints that make three
    steps infeasible (setpoint 3: out of reach) between feasible ones."""
    model = TransferMatrix([[2.0, 1.0]], [[4.0, 6.0]], [[0.0, 1.0]]).discretize(1.0)
    s = MPCSettings(
        prediction_horizon=8,
        control_horizon=2,
        input_min=-0.3,
        input_max=0.3,
        terminal="output",
        setpoint=[0.2],
    )
    ys = [np.zeros(1)] * 4 + [np.full(1, -5.0)] * 3 + [np.zeros(1)] * 4
    return model, s, ys, [None] * 4 + [[3.0]] * 3 + [None] * 4


def test_an_infeasible_miqp_step_holds_alike_and_keeps_the_direction() -> None:
    model, s, ys, rs = infeasible_case()
    fast, slow = pair(lambda: MIQPMPC(model, s, backlash_estimate=[0.05, 0.0]))
    run_pair(fast, slow, ys, rs)
    assert fast._fast is not None


def test_the_entrys_table_refuses_an_array_it_would_misread() -> None:
    """The entries rebuild the kernel's arrays from their addresses with fixed dtypes: an
    array of another dtype, shape or layout at a place is refused, not reinterpreted."""
    from backlash_mpc.fast.layout import address_table, no_search

    base = [np.zeros(3), np.zeros(2), np.zeros(4), np.zeros(1), np.zeros(5, np.int64), np.zeros(2, np.int32)]
    t = address_table(base + list(no_search()))
    assert t[0] == base[0].ctypes.data and t[1] == 3 and t[2] == 0
    wrong = [*base[:4], np.zeros(5, np.int32), base[5]]  # int32 where the entries read int64
    with pytest.raises(TypeError, match="array 4 is int32"):
        address_table(wrong + list(no_search()))
    strided = [np.zeros(6)[::2], *base[1:]]
    with pytest.raises(TypeError, match="array 0"):
        address_table(strided + list(no_search()))


def test_the_step_calls_the_entry_on_the_kernels_own_arrays() -> None:
    """The table holds the addresses of the step's own arrays (θ, v, …): the entry works on
    the controller's buffers, not on copies."""
    sc = load_scenario("wood-berry-e3")
    mpc = MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)
    mpc.ensure_prepared()
    fast = mpc._fast
    assert fast.table[0] == mpc._theta.ctypes.data and fast.table[3] == mpc._v.ctypes.data
    before = mpc._theta.copy()
    mpc.step(np.array([0.2, -0.1]))
    assert not np.array_equal(before, mpc._theta)  # (y and x̂ written in place)


def test_kept_results_never_change_and_stay_the_numpy_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """The compiled step writes each step's ``out`` into a fresh row of a block of rows
    (``OutRows``, here of its fewest rows) and hands out read-only views of it: results kept
    over more steps than a block holds (two blocks made since) still equal the numpy path's,
    each its own step's, and none of their arrays is writable or shared with another step's."""
    from backlash_mpc.control.compiled import OutRows

    monkeypatch.setattr(OutRows, "BYTES", 0)
    sc = load_scenario("shell-e1")
    d = np.array([0.025, 0.025, 0.0])
    s = sc.settings.replace(control_horizon=2, command_min=sc.command_min, command_max=sc.command_max)
    fast, slow = pair(lambda: MIQPMPC(sc.model(), s, backlash_estimate=d))
    rng = np.random.default_rng(3)
    n = 2 * OutRows.MIN_ROWS + 9
    ys = [rng.normal(0, 0.3, 7) for _ in range(n)]
    ys[70] = np.full(7, np.nan)  # a hold in between (the numpy path's, no row of a block)
    kept = [(fast.step(y), slow.step(y)) for y in ys]
    assert fast.runs_compiled and fast._rows.rows == OutRows.MIN_ROWS
    blocks = {id(a.command.base) for a, _ in kept if a.success}  # (the block owning them)
    assert len(blocks) == 3  # the steps ran in three blocks of rows
    for k, (a, b) in enumerate(kept):
        assert_same(a, b, k)
        if a.success:  # (a hold's are copies)
            assert not (a.command.flags.writeable or a.intended.flags.writeable or a.moves.flags.writeable)
    commands = [a.command for a, _ in kept]
    for k in range(1, n):  # each step's arrays its own
        assert not np.shares_memory(commands[k], commands[k - 1])
        assert not np.shares_memory(kept[k][0].moves, kept[k - 1][0].moves)


def test_a_block_no_result_shares_is_written_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """The rows' blocks take turns: a loop that keeps no result steps through two blocks
    (``OutRows``, here of its fewest rows) over five blocks' worth of steps, each step as the
    numpy path's; a result kept from one step leaves its block to it (a new one is made) and
    never changes."""
    import weakref

    from backlash_mpc.control.compiled import OutRows

    monkeypatch.setattr(OutRows, "BYTES", 0)
    sc = load_scenario("shell-e1")
    d = np.array([0.025, 0.025, 0.0])
    s = sc.settings.replace(control_horizon=2, command_min=sc.command_min, command_max=sc.command_max)
    fast, slow = pair(lambda: MIQPMPC(sc.model(), s, backlash_estimate=d))
    fast.ensure_prepared()
    rng = np.random.default_rng(5)
    blocks: list[Any] = []  # (weak references: a reference would keep a block from a turn)
    n = 5 * OutRows.MIN_ROWS
    for k in range(n):
        y = rng.normal(0, 0.3, 7)
        assert_same(fast.step(y), slow.step(y), k)
        if not any(b() is fast._rows.current.block for b in blocks):
            blocks.append(weakref.ref(fast._rows.current.block))
    assert fast.runs_compiled and fast._rows.rows == OutRows.MIN_ROWS
    assert len(blocks) == 2 and all(b() is not None for b in blocks)
    kept = fast.step(np.zeros(7))
    assert kept.success  # (a row's views, each with the block itself as its base: what the count sees)
    assert kept.command.base is kept.intended.base is kept.moves.base is fast._rows.current.block
    copy = (kept.command.copy(), kept.intended.copy(), kept.moves.copy())
    made = fast._rows.made
    for _ in range(3 * OutRows.MIN_ROWS):
        fast.step(rng.normal(0, 0.3, 7))
    assert fast._rows.made == made + 1  # (the kept result's block left to it, once)
    np.testing.assert_array_equal(kept.command, copy[0])
    np.testing.assert_array_equal(kept.intended, copy[1])
    np.testing.assert_array_equal(kept.moves, copy[2])


def test_inputs_of_other_types_step_as_their_float64_values() -> None:
    """The step takes a native float64 array of the right shape as it is and converts
    anything else (another byte order or dtype, a list, a tuple) as ``floats`` does: the
    same steps as from native arrays, and a wrong shape named."""
    sc = load_scenario("wood-berry-e3")
    make = lambda: MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)  # noqa: E731
    native, other = make(), make()
    rng = np.random.default_rng(4)
    kinds = [
        lambda a: a.astype(">f8"),  # (numba takes no other byte order: it must be converted)
        lambda a: a.astype(np.float32),  # (of values that float32 holds exactly)
        lambda a: a.tolist(),
        lambda a: tuple(a.tolist()),
    ]
    for k in range(12):
        y, r = (rng.normal(0, 0.2, 2).astype(np.float32).astype(np.float64) for _ in range(2))
        conv = kinds[k % len(kinds)]
        assert_same(other.step(conv(y), conv(r)), native.step(y, r), k)
    assert other.runs_compiled and native.runs_compiled
    with pytest.raises(ValidationError, match="measurement"):
        other.step(np.zeros(3))
    with pytest.raises(ValidationError, match="setpoint"):
        other.step(np.zeros(2), np.zeros((2, 1)))


@pytest.mark.parametrize("flag", [1, 5])  # (optimal; DAQP stopped early: feasible, usable)
def test_a_result_from_a_writable_out_is_read_only_too(flag: int) -> None:
    """The simulator's compiled closed loop hands the step where it stopped to
    ``_kernel_result`` as a writable copy of its row: that result, and the controller's state
    it shares (its last command and u), are read-only as every other step's."""
    sc = load_scenario("wood-berry-e3")
    mpc = MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)
    mpc.step(np.array([0.2, -0.1]))
    out = np.array(mpc._kernel_out)  # (a writable copy of the last step's row)
    assert out.flags.writeable
    res = mpc._kernel_result(out, flag, 1.0, 1e-6, 3, 1)
    assert res is not None and res.success
    assert not (res.command.flags.writeable or res.intended.flags.writeable or res.moves.flags.writeable)
    assert not (mpc._c.flags.writeable or mpc._u.flags.writeable)


def test_a_strided_or_read_only_measurement_compiles_nothing_new() -> None:
    """The step calls the entry's one compiled signature (y and r float64 vectors of any
    strides, read-only or not) without numba's dispatcher: a measurement or setpoint that is
    a strided or read-only view steps as its contiguous copy and adds no signature."""
    from backlash_mpc.fast import kernel

    sc = load_scenario("wood-berry-e3")
    make = lambda: MIQPMPC(sc.model(), sc.settings, backlash_estimate=sc.backlash)  # noqa: E731
    views, native = make(), make()
    views.step(np.zeros(2))
    before = list(kernel.kernel_entry.signatures)
    rng = np.random.default_rng(5)
    for k in range(8):
        y, r = rng.normal(0, 0.2, 2), rng.normal(0, 0.2, 2)
        wide = np.zeros((2, 3))
        wide[:, 1] = y
        ro = r.copy()
        ro.setflags(write=False)
        assert_same(views.step(wide[:, 1], ro), native.step(y, r), k)
    assert views.runs_compiled and list(kernel.kernel_entry.signatures) == before


def test_a_default_setpoint_set_as_integers_or_a_list_steps_as_its_floats() -> None:
    """The compiled entry takes float64 vectors unchecked (an int64 one would be read as
    floats' bits): ``default_setpoint`` is made one when set, and a wrong length raises,
    naming it."""
    model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    given, floats = MPC(model), MPC(model)
    floats.default_setpoint = np.array([1.0])
    for value in (np.array([1]), [1]):
        given.default_setpoint = value
        assert given.default_setpoint.dtype == np.float64
        given.reset()
        floats.reset()
        for k in range(3):
            assert_same(given.step([0.0]), floats.step([0.0]), k)
        assert given.runs_compiled
    with pytest.raises(ValidationError, match="default_setpoint"):
        given.default_setpoint = [1.0, 2.0]


def test_the_compiled_steps_optimal_result_has_every_field_of_a_step_result() -> None:
    """``MPC.step`` makes its optimal result without ``StepResult.__init__`` (its slots
    set one by one): a field added to StepResult and not set there would be missing from the
    compiled step's results alone."""
    import dataclasses

    from backlash_mpc.control.base import StepResult

    mpc = MPC(TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0))
    mpc.reset()
    res = mpc.step([0.0], [0.5])
    assert mpc.runs_compiled and res.success and res.message == ""
    missing = [f.name for f in dataclasses.fields(StepResult) if not hasattr(res, f.name)]
    assert missing == []
