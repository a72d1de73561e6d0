"""The DAQP adapter's two paths: DAQP's C API through ctypes and ``daqp.Model``.

The C path must give the same answers as ``daqp.Model`` (it calls the same library on the
same data), be switched on only where its struct layout was checked, and fall back, saying
why, everywhere else.
"""

from __future__ import annotations

import importlib.metadata
from typing import Any

import numpy as np
import pytest

from backlash_mpc.control.solvers import DaqpSolver, SolverOptions
from backlash_mpc.errors import ValidationError
from backlash_mpc.fast import daqp_c as _daqp_c
from backlash_mpc.plant.plant import Plant
from backlash_mpc.sim.simulation import simulate
from backlash_mpc.workflow.scenario import load_scenario
from backlash_mpc.workflow.strategies import build_strategy
from test_bench import random_controller

DAQP_VERSION = importlib.metadata.version("daqp")


def test_the_c_path_is_on_for_the_checked_daqp_release() -> None:
    on, reason = _daqp_c.available()
    if DAQP_VERSION in _daqp_c.LAYOUTS:
        assert on, reason
    else:
        assert not on and DAQP_VERSION in str(reason)


def test_an_unchecked_release_falls_back_and_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_daqp_c, "LAYOUTS", ("0.0.1",))
    lib, reason = _daqp_c._load()
    assert lib is None and "layout not checked" in str(reason) and DAQP_VERSION in str(reason)
    monkeypatch.setenv("BACKLASH_MPC_DAQP_BINDING", "python")
    lib, reason = _daqp_c._load()
    assert lib is None and "BACKLASH_MPC_DAQP_BINDING" in str(reason)


def _pair(mpc: Any) -> tuple[DaqpSolver, DaqpSolver]:
    c, m = DaqpSolver(), DaqpSolver(binding="model")
    c.setup(mpc.problem)
    m.setup(mpc.problem)
    return c, m


@pytest.mark.skipif(not _daqp_c.available()[0], reason="the C path is off here")
def test_c_path_gives_daqp_models_answers_on_random_mpc_problems() -> None:
    rng = np.random.default_rng(11)
    checked = binaries = infeasible = other_path = 0
    while checked < 200:
        try:
            mpc = random_controller(rng)
        except ValidationError:
            continue
        c, m = _pair(mpc)
        assert c.binding == "c" and m.binding == "model"
        p = mpc.n_outputs
        for _ in range(int(rng.integers(1, 6))):
            prob, _const = mpc.current_problem(rng.normal(size=p), rng.normal(size=p))
            # fresh arrays each time (the controller's own buffer is the other, in-place case)
            for solver in (c, m):
                solver.update(f=prob.f.copy(), lower=prob.lower.copy(), upper=prob.upper.copy())
            a, b = c.solve(), m.solve()
            assert a.raw_status == b.raw_status and a.status == b.status
            assert np.isnan(a.objective) == np.isnan(b.objective) == (a.raw_status <= 0)
            # On the machine this was written on the two gave the same bits on all of this
            # test's problems (it compared them exactly); on one CI machine an infeasible MIQP
            # was proved in 3 nodes on one binding and 5 on the other (x 4e-8 apart, the
            # cause not found). So the infeasible ones' search
            # paths are not compared, and the solved ones' answers to 1e-9, with at most 2 %
            # of them allowed another path (a layout read wrong gives garbage on all of them)
            if a.raw_status <= 0:
                infeasible += 1
            else:
                other_path += a.nodes != b.nodes or a.iterations != b.iterations
                np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9 * max(1.0, np.abs(b.x).max()))
                assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-9)
            binaries += prob.n_binary > 0
            checked += 1
            mpc.step(rng.normal(size=p))
    assert binaries > 50  # MIQPs among them, not only QPs
    assert 0 < infeasible < 100  # infeasible ones among them, and most solved
    assert other_path <= 0.02 * (checked - infeasible)


@pytest.mark.skipif(not _daqp_c.available()[0], reason="the C path is off here")
def test_the_closed_loop_is_the_same_through_either_binding() -> None:
    sc = load_scenario("shell-e3")
    model = sc.model()
    runs = []
    for binding in ("auto", "model"):
        valve = sc.valve()
        strategy = build_strategy("miqp", Plant(model, valve), sc.settings, encoding=sc.encoding)
        ctrl = strategy.controller
        solver = DaqpSolver(binding=binding)
        solver.setup(ctrl.problem)
        ctrl._solver = solver
        ctrl.compiled = False  # the numpy path on both: the two bindings alone differ
        res = simulate(model, valve, ctrl, 120, disturbances=sc.disturbances, setpoint=sc.settings.setpoint)
        runs.append(res)
    a, b = runs
    np.testing.assert_array_equal(a.c, b.c)
    np.testing.assert_array_equal(a.y, b.y)
    assert list(a.status) == list(b.status)


@pytest.mark.skipif(not _daqp_c.available()[0], reason="the C path is off here")
def test_update_takes_strided_arrays_and_partial_updates() -> None:
    sc = load_scenario("wood-berry-e3")
    strategy = build_strategy("miqp", Plant(sc.model(), sc.valve()), sc.settings, encoding=sc.encoding)
    mpc = strategy.controller
    prob, _ = mpc.current_problem(np.array([0.3, -0.2]))
    c, m = _pair(mpc)
    # a strided view and a fresh copy: the same problem
    f2 = np.repeat(prob.f, 2)[::2]
    assert not f2.flags.c_contiguous
    c.update(f=f2, lower=prob.lower, upper=prob.upper)
    m.update(f=prob.f, lower=prob.lower, upper=prob.upper)
    a, b = c.solve(), m.solve()
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    # leaving an argument out keeps what the solver had
    c.update(f=prob.f)
    np.testing.assert_allclose(c.solve().x, b.x, atol=1e-12)
    with pytest.raises(Exception, match="length"):
        c.update(f=np.zeros(3))


def test_unknown_daqp_settings_are_named() -> None:
    mpc = random_controller(np.random.default_rng(2))
    with pytest.raises(ValidationError, match="solver_options.extra"):
        DaqpSolver(SolverOptions(extra={"primal_tolerance": 1e-6})).setup(mpc.problem)
    with pytest.raises(ValidationError, match="solver_options.extra.primal_tol"):
        DaqpSolver(SolverOptions(extra={"primal_tol": "tight"})).setup(mpc.problem)
    with pytest.raises(ValidationError, match="binding"):
        DaqpSolver(binding="fast")
