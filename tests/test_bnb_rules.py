"""Our branch and bound's settings (``fast/search.py: SearchSpace``: the root's rounding, the
branching rule), each proved on random small mixed-integer QPs against the enumeration of
their binaries (every pattern a plain QP solved by DAQP, the binaries fixed as equalities).

The problems have the shape of the controllers': continuous moves, each with an on/off pair
of binaries that carry only the regularisation ``ε (b² − b)`` and gate the move (``x ≤ U b↑``,
``−x ≤ U b↓``, ``b↑ + b↓ ≤ 1``), a dead band the move must skip when on, and general rows.
"""

from __future__ import annotations

import itertools

import daqp
import numpy as np
import pytest

from backlash_mpc.fast import abi as C
from backlash_mpc.fast import daqp_c
from backlash_mpc.fast.search import SearchSpace

EPS = 1e-4
BIG = 10.0


def random_problem(rng: np.random.Generator, moves: int) -> tuple[np.ndarray, ...]:
    """A random problem: H, f, A, upper, lower (DAQP's layout: bounds, then the rows) and the
    senses (16: binary)."""
    n = 3 * moves
    G = rng.normal(size=(moves, moves))
    Hx = G @ G.T + 0.1 * np.eye(moves)
    H = np.zeros((n, n))
    H[:moves, :moves] = Hx
    H[moves:, moves:] = 2 * EPS * np.eye(2 * moves)
    f = np.concatenate([rng.normal(size=moves) * 2, -EPS * np.ones(2 * moves)])
    band = rng.uniform(0.05, 0.5, size=moves)
    rows, up, lo = [], [], []
    for j in range(moves):
        bu, bd = moves + 2 * j, moves + 2 * j + 1
        for sign, b in ((1.0, bu), (-1.0, bd)):
            r = np.zeros(n)
            r[j], r[b] = sign, -BIG  # ±x ≤ U b
            rows.append(r)
            up.append(0.0)
            lo.append(-np.inf)
        r = np.zeros(n)
        r[bu] = r[bd] = 1.0  # at most one on
        rows.append(r)
        up.append(1.0)
        lo.append(-np.inf)
        r = np.zeros(n)  # x ≥ band·b↑ − U b↓ (on upwards: past the band)
        r[j], r[bu], r[bd] = 1.0, -band[j], BIG
        rows.append(r)
        up.append(np.inf)
        lo.append(0.0)
        r = np.zeros(n)
        r[j], r[bd], r[bu] = -1.0, -band[j], BIG
        rows.append(r)
        up.append(np.inf)
        lo.append(0.0)
    for _ in range(2):  # general rows on the moves' sum
        r = np.zeros(n)
        r[:moves] = rng.normal(size=moves)
        rows.append(r)
        up.append(rng.uniform(0.2, 2.0))
        lo.append(-np.inf)
    A = np.array(rows)
    upper = np.concatenate([np.full(moves, 3.0), np.ones(2 * moves), up])
    lower = np.concatenate([np.full(moves, -3.0), np.zeros(2 * moves), lo])
    sense = np.zeros(n + len(rows), dtype=np.intc)
    sense[moves:n] = 16
    return H, f, A, upper, lower, sense


def enumerate_binaries(
    H: np.ndarray, f: np.ndarray, A: np.ndarray, upper: np.ndarray, lower: np.ndarray, sense: np.ndarray
) -> float:
    """The least cost over every pattern of the binaries (``inf``: none feasible)."""
    bins = np.flatnonzero(sense == 16)
    best = np.inf
    for pattern in itertools.product((0.0, 1.0), repeat=len(bins)):
        lo, up, s = lower.copy(), upper.copy(), sense.copy()
        lo[bins] = up[bins] = pattern
        s[bins] = 5
        m = daqp.Model()
        m.settings = {"presolve": 0}
        m.setup(H, f, A, up, lo, s)
        _, fval, flag, _ = m.solve()
        if flag > 0:
            best = min(best, fval)
    return best


@pytest.mark.parametrize(("rounding", "branching"), [(0, 0), (1, 0), (0, 1), (1, 1)])
def test_every_rule_finds_the_enumerations_optimum(rounding: int, branching: int) -> None:
    assert proved_against_the_enumeration(rounding=rounding, branching=branching) >= 60


@pytest.mark.parametrize(("restore", "plunge"), [(0, 0), (1, 30), (1, 100), (0, 100)])
def test_every_jump_and_plunge_finds_the_enumerations_optimum(restore: int, plunge: int) -> None:
    assert proved_against_the_enumeration(restore=restore, plunge=plunge) >= 60


def proved_against_the_enumeration(**settings: int) -> int:
    """30 random problems, 3 linear terms each, with these settings: each optimum against the
    enumeration's; the number of feasible ones compared."""
    rng = np.random.default_rng(20261221)
    lib = daqp_c.library()
    compared = 0
    for inst in range(30):
        H, f, A, upper, lower, sense = random_problem(rng, moves=3 + inst % 2)
        space = SearchSpace(lib, H, f, A, upper, lower, sense, {}, **settings)
        for trial in range(3):  # a few linear terms on one space: the pseudo-costs carry over
            ft = np.ascontiguousarray(f + (rng.normal(size=len(f)) * (np.arange(len(f)) < 4) if trial else f))
            x = np.zeros(len(f))
            flag, fval, nodes, _, _ = space.run(ft, lower.copy(), upper.copy(), x)
            ref = enumerate_binaries(H, ft, A, upper, lower, sense)
            if not np.isfinite(ref):
                assert flag == -1, (inst, trial, flag, fval)
                continue
            assert flag == 1, (inst, trial, flag)
            assert abs(fval - ref) <= 1e-6 * max(abs(ref), 1e-2), (inst, trial, fval, ref)
            b = np.flatnonzero(sense == 16)
            assert np.all(np.minimum(x[b], 1 - x[b]) <= 1e-6), (inst, trial, x[b])
            assert abs(0.5 * x @ H @ x + ft @ x - fval) <= 1e-8 * max(1.0, abs(fval))
            compared += 1
        space.close()
    return compared


def test_a_jump_by_the_difference_keeps_what_daqps_working_set_shares() -> None:
    """A node's working set rebuilt from DAQP's present one: by the difference (the default)
    the constraints the two share stay where they are (not one removed and added again), so a
    target with the same constraints in another order leaves DAQP's working set as it is; the
    old rule (the common start kept in order) empties it and adds them all again. Either way
    the working set is then the target's constraints, each at its side."""
    from backlash_mpc.fast.bnb import _restore

    rng = np.random.default_rng(3)
    lib = daqp_c.library()
    H, f, A, upper, lower, sense = random_problem(rng, moves=4)
    nall = len(upper)
    for restore in (1, 0):
        space = SearchSpace(lib, H, f, A, upper, lower, sense, {}, restore=restore)
        x = np.zeros(len(f))
        assert space.run(np.ascontiguousarray(f), lower.copy(), upper.copy(), x)[0] == 1
        na = int(space.wsi[space.sI[C.S_NACTIVE]])
        assert na >= 3, na
        before = [int(a) for a in space.WS[:na]]
        signed = [-a - 1 if space.sense[a] & 2 else a for a in before]
        nb = int(space.sI[C.S_NB])
        bins = space.sI[C.S_BINS : C.S_BINS + nb]
        free = np.full(nb, -1, dtype=np.int8)
        mark = np.zeros(nall, dtype=np.int8)
        for target in (signed[::-1], signed[1:]):
            ws = np.zeros(len(f) + 2, dtype=np.int32)
            ws[0] = len(target)
            ws[1 : 1 + len(target)] = target
            start = [int(a) for a in space.WS[: space.wsi[space.sI[C.S_NACTIVE]]]]
            assert _restore(space.sI, space.sense, space.wsi, space.WS, bins, free, ws, mark)
            now = int(space.wsi[space.sI[C.S_NACTIVE]])
            after = [int(a) for a in space.WS[:now]]
            assert sorted(-a - 1 if space.sense[a] & 2 else a for a in after) == sorted(target)
            assert all(space.sense[a] & 1 for a in after)
            assert not mark.any()
            kept_in_place = after == [a for a in start if (-a - 1 if space.sense[a] & 2 else a) in target]
            assert kept_in_place == (restore == 1), (restore, start, after)
        space.close()


def test_plunging_starts_more_nodes_from_their_parents_working_set() -> None:
    """With the plunge, a node's nearer child is solved right after it (one bound added to
    DAQP's working set) instead of waiting in the queue: more such starts on the same
    problems than best first throughout, and the same optima (the enumeration test above)."""
    rng = np.random.default_rng(11)
    lib = daqp_c.library()
    warm = {0: 0, 100: 0}
    nodes = {0: 0, 100: 0}
    for _ in range(12):
        H, f, A, upper, lower, sense = random_problem(rng, moves=5)
        for plunge in (0, 100):
            space = SearchSpace(lib, H, f, A, upper, lower, sense, {}, plunge=plunge)
            x = np.zeros(len(f))
            flag, _, n, _, _ = space.run(np.ascontiguousarray(f), lower.copy(), upper.copy(), x)
            assert flag in (1, -1)
            warm[plunge] += space.warm_starts
            nodes[plunge] += n
            space.close()
    assert nodes[0] > 30, nodes  # (problems that branch after their first incumbent)
    assert warm[100] > warm[0], (warm, nodes)


def test_pseudo_costs_are_learnt_and_kept_from_search_to_search() -> None:
    rng = np.random.default_rng(7)
    lib = daqp_c.library()
    H, f, A, upper, lower, sense = random_problem(rng, moves=4)
    nb = int(np.sum(sense == 16))
    counts = []
    for branching in (0, 1):
        space = SearchSpace(lib, H, f, A, upper, lower, sense, {}, branching=branching)
        pc = space.pseudo_costs  # (sums and counts per binary)
        assert pc.shape == (4 * nb,)
        seen = []
        for _ in range(3):
            x = np.zeros(len(f))
            flag, _, nodes, _, _ = space.run(np.ascontiguousarray(f), lower.copy(), upper.copy(), x)
            assert flag == 1
            seen.append(float(pc[1::2].sum()))
        counts.append(seen)
        space.close()
    assert counts[0] == [0.0, 0.0, 0.0]  # the first fractional binary: nothing learnt
    assert 0 < counts[1][0] < counts[1][1] < counts[1][2], counts[1]


def test_the_rounded_root_proves_a_hold_without_branching() -> None:
    """A loop at rest: every move off costs more than holding, and the relaxation leaves every
    binary at ½ (where the regularisation is least). The bound that takes the regularisation
    back equals the hold's cost, so with the rounded root as incumbent nothing is left to
    branch on; the plain dive fixes the binaries one by one."""
    moves = 4
    n = 3 * moves
    H = np.zeros((n, n))
    H[:moves, :moves] = np.eye(moves)
    H[moves:, moves:] = 2 * EPS * np.eye(2 * moves)
    f = np.concatenate([np.zeros(moves), -EPS * np.ones(2 * moves)])
    rng = np.random.default_rng(1)
    _, _, A, upper, lower, sense = random_problem(rng, moves)
    A = A[: 5 * moves]  # (the gates and the dead bands only)
    upper, lower, sense = upper[: n + 5 * moves], lower[: n + 5 * moves], sense[: n + 5 * moves]
    lib = daqp_c.library()
    ref = enumerate_binaries(H, f, A, upper, lower, sense)
    nodes = {}
    for rounding in (0, 1):
        space = SearchSpace(lib, H, f, A, upper, lower, sense, {}, rounding=rounding)
        x = np.zeros(n)
        flag, fval, nodes[rounding], _, _ = space.run(np.ascontiguousarray(f), lower.copy(), upper.copy(), x)
        assert flag == 1 and abs(fval - ref) <= 1e-12, (rounding, fval, ref)
        assert np.allclose(x[moves:], 0.0, atol=1e-9)  # the hold
        space.close()
    assert nodes[1] <= 2, nodes
    assert nodes[0] > 2 * moves, nodes
