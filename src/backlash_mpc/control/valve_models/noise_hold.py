"""The noise hold of the hybrid MPC: a backlash valve is not moved for what measurement noise
alone asks (``noise_hold``; ``docs/design.md``, "Measurement noise and the hold").

With the DMC bias estimator every noise sample is read as a new output disturbance, and the
plan answers it with a small move. An ideal valve wiggles; a backlash valve planned exactly by
the hybrid wiggles too, each reversal costing its command a crossing of the dead band
(``2 d̂``) and the valve a reversal of its stem.

The hold is a sequential test on what the plan asks of each backlash valve. Its *demand*
``a_j(k)`` is the valve's net move over the unconstrained plan's control horizon, the sum of
its ``M`` planned moves (a linear map of θ; the ideal loop's plan, which the hybrid reproduces
in positions): where the plan means the valve to settle, not its first move. With a short
control horizon the first move is often a kick that the second takes partly back (on the
Wood–Berry column, ``M = 2``: the reflux's first move answers an output error with −0.73 of
it, the second with +0.52); an ideal valve makes that kick for free, a backlash valve pays a
reversal, and a valve moved by the first move alone and then held overshoots (its next demand
reverses). Moved by the net demand, it does not. White output noise alone gives the demand a
standard deviation ``s_j = sqrt(Σ_i K_ji² σ_i²)`` (``K`` its gain on the output bias, ``σ_i``
the noise per output). Since the valve last moved, the demands' sum ``S_j`` over ``n_j``
samples is tested: the valve may move when ``|S_j| > κ s_j √n_j`` (the mean demand is ``κ``
of its own standard deviations from zero), and is held (its first move bounded to zero, the
plan re-made around it) otherwise. A real need passes in a few samples (a large one at once),
a small persistent offset after ``n ≈ (κ s / a)²`` samples, noise rarely. When it passes
after a hold, the first move is fixed at the demands' mean (its noise ``s/√n``), unless the
latest demand is more than ``κ s`` from that mean (the need has changed): then, as when it
passes at once, the move is the hybrid's own plan's. Until the noise level is estimated (its
first samples, see :class:`NoiseLevel`) the test cannot tell noise from need, and the valves
are held; their demands' sums start then.

On the stiction rule (:class:`~.stiction.StictionOperator`) the same test holds a sticky valve
stuck; one that passes makes the plan's own move, since a sticky valve cannot make an arbitrary
one (nothing below its slip), and a sticky valve whose smallest move (its slip) is at most
``κ s`` is not held at all: it can make the small moves a free valve makes for noise, so
holding it only delays a real need (``least_move``). ``κ`` is the ``noise_hold`` setting (the
``hybrid`` strategy's default 3 for ``valve_state = "estimated"`` and for the stiction rule,
else 0: off).
``σ`` is given (``noise_hold_std``) or estimated from the output bias (:class:`NoiseLevel`), so
a plant without noise has ``s = 0``, every test passes and the hybrid keeps its exact plan
(after the first six samples, while the estimate is made).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._validation import FloatArray, as_scalar, as_vector

_WINDOW = 64  # samples of the noise estimate
#: ``−median(Δ²n(k) Δ²n(k−1)) / σ²`` for white normal noise ``n`` (the product of two normal
#: variables of variance ``6 σ²`` and correlation ``−2/3``; checked by simulation in the tests)
_MEDIAN_PRODUCT = 1.477
_MIN_SAMPLES = 4  # until then the estimate is 0 (no hold)


class NoiseLevel:
    """The measurement noise's standard deviation per output, estimated from the output bias
    ``b(k) = y(k) − C x̂(k)`` over the last 64 samples.

    White noise ``n`` makes successive second differences anti-correlated (correlation
    ``−2/3``): the median of the products ``Δ²n(k) Δ²n(k−1)`` is ``−1.477 σ²``. What the bias
    does besides (the unmeasured disturbances, a model's error) is smooth: its second
    differences are small and alike, their products ``≥ 0``, and a ramp gives none at all;
    the kink where a delayed response sets in is one or two products, which the median
    ignores. The estimate is ``σ̂² = max(0, −median(Δ²b(k) Δ²b(k−1)) / 1.477)`` over the
    window: 0 for a smooth bias, the noise's for white noise. 0 until 4 samples have come.

    Parameters
    ----------
    p : int
        The number of outputs.

    Examples
    --------
    >>> import numpy as np
    >>> level = NoiseLevel(1)
    >>> rng = np.random.default_rng(0)
    >>> for k in range(200):
    ...     sigma = level.update(np.array([0.01 * k + 0.002 * rng.standard_normal()]))
    >>> round(float(sigma[0]), 3)  # the ramp is not noise: about 0.002
    0.002
    """

    def __init__(self, p: int) -> None:
        self.p = p
        self.reset()

    def reset(self) -> None:
        """Forget the samples seen."""
        self._last = np.full((2, self.p), np.nan)
        self._d = np.zeros((_WINDOW, self.p))
        self._n = 0
        self.sigma = np.zeros(self.p)

    @property
    def ready(self) -> bool:
        """Whether enough samples have come for an estimate (before that it is 0)."""
        return self._n >= _MIN_SAMPLES

    def update(self, bias: FloatArray) -> FloatArray:
        """Take this sample's bias; return the estimate ``σ̂`` (shape (p,)).

        Parameters
        ----------
        bias : ndarray, shape (p,)
            ``y(k) − C x̂(k)``.

        Returns
        -------
        ndarray, shape (p,)
            The noise's standard deviation per output (0 until 4 samples have come).
        """
        if not np.all(np.isfinite(bias)):
            return self.sigma
        if np.all(np.isfinite(self._last)):
            d = self._d
            d[:-1] = d[1:]
            d[-1] = bias - 2.0 * self._last[1] + self._last[0]
            self._n += 1
            if self._n >= _MIN_SAMPLES:
                seen = d[-min(self._n, _WINDOW) :]
                products = np.median(seen[1:] * seen[:-1], axis=0)
                self.sigma = np.sqrt(np.maximum(-products / _MEDIAN_PRODUCT, 0.0))
        self._last[0] = self._last[1]
        self._last[1] = bias
        return self.sigma


class NoiseHold:
    """The hold decision per backlash valve, each step (see the module's docstring).

    Parameters
    ----------
    kappa : float
        ``κ ≥ 0``: the test's threshold in standard deviations (0: off).
    noise_std : array_like, shape (p,), optional
        The noise's standard deviation per output; default estimated (:class:`NoiseLevel`).
    p : int
        The number of outputs.

    Raises
    ------
    ValidationError
        ``kappa`` negative or not finite, ``noise_std`` of the wrong shape or negative.

    Examples
    --------
    A valve whose demand is 0.5 × the bias, with noise 0.002 (s = 0.001): a demand of
    0.002 is held (2 s at one sample; its first move fixed at 0), a persistent one of 0.002
    passes at the third sample (3 × 0.002 > 3 · 0.001 · √3) with the demands' mean as its
    move, and after a move the count starts again.

    >>> import numpy as np
    >>> hold = NoiseHold(3.0, [0.002], 1)
    >>> hold.gains(np.array([[0.5, 0.0]]), np.array([[0.5]]))  # a = 0.5 θ[0], K = 0.5
    >>> for k in range(3):
    ...     hold.decide(np.array([0.004, 1.0]), np.zeros(1))
    ...     print(k, [(j, round(move, 6)) for j, move in hold.fixed_moves([0])])
    0 [(0, 0.0)]
    1 [(0, 0.0)]
    2 [(0, 0.002)]
    >>> hold.moved(0)
    >>> hold.decide(np.array([0.004, 1.0]), np.zeros(1)); hold.fixed_moves([0])
    [(0, 0.0)]
    """

    def __init__(self, kappa: Any, noise_std: Any, p: int) -> None:
        self.kappa = as_scalar("noise_hold", kappa, minimum=0.0)
        self.fixed = None if noise_std is None else as_vector("noise_hold_std", noise_std, p, minimum=0.0)
        self.level = NoiseLevel(p)
        #: per backlash valve, the smallest move it can make (a sticky valve's slip), or None
        #: (any move: the play operator's); a valve whose smallest move is within ``κ s`` is
        #: not held (:meth:`decide`)
        self.least_move: FloatArray | None = None
        self.gains(np.zeros((0, 1)), np.zeros((0, p)))

    @property
    def on(self) -> bool:
        """Whether the hold is switched on (``κ > 0``)."""
        return self.kappa > 0

    def gains(self, demand: FloatArray, bias_gain: FloatArray) -> None:
        """Set the demands' map of θ and their gains on the output bias (and reset).

        Parameters
        ----------
        demand : ndarray, shape (valves, n_parameters)
            ``a = demand @ θ`` per backlash valve (θ with the measurement in the bias's slot).
        bias_gain : ndarray, shape (valves, p)
            ``K``: the demands' gains on the output bias.
        """
        self.demand = demand
        self.gain_sq = bias_gain * bias_gain
        self.reset()

    def calibrate(self, mpc: Any, valves: list[int]) -> None:
        """The demands of a controller's backlash valves: their net moves over its unconstrained
        plan, ``−Σ_i (H_zz⁻¹ F_z θ)_{i m + j}`` over the control horizon's moves ``i``, with the
        bias ``y − C x̂`` folded in.

        Parameters
        ----------
        mpc : MPC
            The controller (its moves' Hessian block and linear term's map).
        valves : list of int
            The backlash valves (their moves are these indices, each ``m`` on).
        """
        nz, lay, m = mpc._nz, mpc._lay, mpc._m
        plan = -np.linalg.solve(mpc._H[:nz, :nz], mpc._F[:nz])  # the unconstrained plan's moves
        G = plan.reshape(nz // m, m, -1).sum(axis=0)[valves]  # each valve's net move over them
        K = G[:, lay["b"]].copy()
        G[:, lay["x"]] -= K @ mpc._C  # θ carries y where the cost has b = y − C x̂
        self.gains(G, K)

    def reset(self) -> None:
        """Forget the noise estimate and the sums."""
        self.level.reset()
        nb = self.demand.shape[0]
        self.total = np.zeros(nb)
        self.count = np.zeros(nb)
        self.hold = np.zeros(nb, dtype=bool)
        self.was_held = np.zeros(nb, dtype=bool)  # held by the test since the last move
        self.changed = np.zeros(nb, dtype=bool)

    def decide(self, theta: FloatArray, bias: FloatArray) -> None:
        """This step's test per backlash valve (read by :meth:`fixed_moves`).

        Parameters
        ----------
        theta : ndarray, shape (n_parameters,)
            The step's θ.
        bias : ndarray, shape (p,)
            ``y(k) − C x̂(k)`` (taken by the noise estimate unless the noise is given).
        """
        sigma = self.fixed if self.fixed is not None else self.level.update(bias)
        s = np.sqrt(self.gain_sq @ (sigma * sigma))
        self.was_held |= self.hold
        a = self.demand @ theta
        self.total += a
        self.count += 1.0
        self.hold = np.abs(self.total) <= self.kappa * s * np.sqrt(self.count)
        if self.fixed is None and not self.level.ready:  # noise or need: cannot tell yet
            self.hold[:] = True
        else:
            self.hold &= s > 0
            if self.least_move is not None:  # a valve that can follow what noise asks: not held
                self.hold &= self.least_move > self.kappa * s
        # the need has changed since the hold began: this sample's demand is off their mean
        self.changed = np.abs(a - self.total / self.count) > self.kappa * s

    def fixed_moves(self, valves: list[int]) -> list[tuple[int, float]]:
        """The first moves fixed this step: 0 for a held valve; the mean demand since the last
        move for one that passes the test after being held (its noise ``s/√n``, not the
        latest sample's ``s``).

        Parameters
        ----------
        valves : list of int
            The backlash valves' indices.

        Returns
        -------
        list of (int, float)
            ``(valve, first move)`` for each valve whose move is fixed.
        """
        out = []
        for b, j in enumerate(valves):
            if self.hold[b]:
                out.append((j, 0.0))
            elif self.was_held[b] and not self.changed[b]:
                out.append((j, float(self.total[b] / self.count[b])))
        return out

    def moved(self, b: int) -> None:
        """Backlash valve ``b`` moved this step: its sums start again.

        Parameters
        ----------
        b : int
            The backlash valve (its index among them).
        """
        self.total[b] = 0.0
        self.count[b] = 0.0
        self.was_held[b] = False


class HeldOffset:
    """The output offset a held valve keeps, as far as the measurement noise lets it be known
    (the stiction hybrid's settled tail weighs it; ``docs/design.md``, "The settled tail").

    With the DMC bias ``b(k) = y(k) − C x̂(k)`` every noise sample reads as a new offset, and
    a tail that counts the offset for many samples pays for pulses that chase it. Per output
    this is the running mean of the bias since it last changed, over at most ``window``
    samples (its noise ``σ/√n``). The bias has changed when two successive samples lie more
    than ``κ σ̂`` from the mean on the same side (``σ̂``: :class:`NoiseLevel`, from the bias's
    own second differences): then the mean starts again at the bias. A step disturbance or a
    slip's error passes in two samples, a slow drift once it is ``κ σ̂`` away, noise rarely
    (two successive 3σ samples on one side). Where no noise is seen (``σ̂ = 0``: a plant
    without noise, or the first samples) it is the bias itself.

    :meth:`at` gives step ``k``'s value and may be called more than once per step (a plan's
    cost, the step): each call at the same ``k`` starts from the state after step ``k − 1``.

    Parameters
    ----------
    p : int
        The number of outputs.
    window : int
        The longest mean, in samples (at least 1).
    kappa : float, default 3
        The change's threshold, in noise standard deviations.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> held = HeldOffset(1, window=50)
    >>> noise = 0.002 * rng.standard_normal(200)
    >>> b = [float(held.at(k, np.array([0.1 + noise[k]]))[0]) for k in range(100)]
    >>> round(b[-1], 3), round(float(np.std(b[60:])), 4) < 0.0005  # the mean, not the noise
    (0.1, True)
    >>> b = [float(held.at(k, np.array([0.2 + noise[k]]))[0]) for k in range(100, 110)]
    >>> round(b[-1], 2)  # a step of 0.1: followed
    0.2
    >>> quiet = HeldOffset(1, window=50)
    >>> [float(quiet.at(k, np.array([0.01 * k]))[0]) for k in range(3)]  # no noise: the bias
    [0.0, 0.01, 0.02]
    """

    def __init__(self, p: int, window: int, kappa: float = 3.0) -> None:
        self.p, self.window, self.kappa = p, max(int(window), 1), float(kappa)
        self.level = NoiseLevel(p)
        self.reset()

    def reset(self) -> None:
        """Forget the samples seen."""
        self.level.reset()
        self.mean = np.zeros(self.p)
        self.count = np.zeros(self.p)
        self.side = np.zeros(self.p)
        self._k: int | None = None
        self._before: tuple[Any, ...] = self._state()

    def _state(self) -> tuple[Any, ...]:
        lv = self.level
        return (
            lv._last.copy(),
            lv._d.copy(),
            lv._n,
            lv.sigma.copy(),
            self.mean.copy(),
            self.count.copy(),
            self.side.copy(),
        )

    def _restore(self, state: tuple[Any, ...]) -> None:
        lv = self.level
        last, d, n, sigma, mean, count, side = state
        lv._last[:], lv._d[:], lv._n, lv.sigma = last, d, n, sigma.copy()
        self.mean[:], self.count[:], self.side[:] = mean, count, side

    def at(self, k: int, bias: FloatArray) -> FloatArray:
        """Step ``k``'s offset, given its bias.

        Parameters
        ----------
        k : int
            The step (the controller's sample count).
        bias : ndarray, shape (p,)
            ``y(k) − C x̂(k)`` (not finite: the estimate is kept).

        Returns
        -------
        ndarray, shape (p,)
            The offset per output (a copy).
        """
        if k == self._k:
            self._restore(self._before)
        else:
            self._k, self._before = k, self._state()
        if not np.all(np.isfinite(bias)):
            return self.mean.copy()
        sigma = self.level.update(bias)
        for i in range(self.p):
            b, n = float(bias[i]), self.count[i]
            e = b - self.mean[i]
            thr = self.kappa * float(sigma[i])
            s = 0.0 if abs(e) <= thr else (1.0 if e > 0 else -1.0)
            if n == 0 or thr == 0.0 or (s != 0.0 and s == self.side[i]):
                self.mean[i], self.count[i], self.side[i] = b, 1.0, 0.0
            else:
                n = min(n + 1.0, self.window)
                self.mean[i] += e / n
                self.count[i], self.side[i] = n, s
        return self.mean.copy()


__all__ = ["HeldOffset", "NoiseHold", "NoiseLevel"]
