"""Control valves: command limits, backlash (the play operator) or stiction, and stroke limits.

Per input ``j`` and sample, in this order::

    c ← clip(c, c_min, c_max)                                  command limits
    v(k) = max(c(k) − d, min(c(k) + d, v(k−1)))                backlash, half-width d
      or, for a stiction valve (He et al., 2007, f_s ≥ f_d ≥ 0):
    v(k) = v(k−1)                        if |c(k) − v(k−1)| ≤ f_s   (stuck)
           c(k) − sign(c(k) − v(k−1))·f_d  otherwise                (slip)
    v ← clip(v, v_min, v_max)                                  stroke (position) limits

The play operator is the paper's three-case backlash model written in one line: the
position follows the command at a distance ``d`` once the command has crossed the dead
band, and holds otherwise. The stiction model with ``f_s = f_d = d`` is the play operator
exactly; with ``f_s > f_d`` the valve sticks until the gap between command and position
exceeds the static band ``f_s`` and then jumps by ``f_s − f_d`` past the position a backlash
of half-width ``f_d`` would have.

Choudhury's data-driven stiction parameters map onto these as ``S = f_s + f_d`` (dead band
plus stick band: the command travel after a reversal before the valve moves) and
``J = f_s − f_d`` (the slip jump), i.e. ``f_s = (S + J)/2``, ``f_d = (S − J)/2``.

A stiction valve's *backlash-equivalent* half-width, what the backlash-aware strategies
use as ``d̂`` by default, is ``(f_s + f_d)/2 = S/2``: after a slip the gap is ``f_d``, so a
reversal needs ``f_d + f_s`` of command travel before the valve moves, as a backlash of
half-width ``(f_s + f_d)/2`` needs ``2d``; it equals ``d`` when ``f_s = f_d = d``. (A
backlash *fitted* to a stiction valve's data comes out between ``f_d`` and ``(f_s + f_d)/2``:
most moves of an MPC slip at once and leave the gap ``f_d``.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_int, as_vector, check_ordered, ndim
from ..errors import ValidationError, ValidationTypeError


@dataclass(frozen=True)
class ValveChange:
    """New bands for the valves from one sample on: wear, or a fault, during a run.

    Parameters
    ----------
    at_sample : int
        The first sample ``k ≥ 0`` whose command meets the new bands (a sample index, as for
        :class:`~backlash_mpc.sim.simulation.StepChange`).
    backlash : float or array_like, shape (m,), optional
        New half-widths ``d``; a valve given a backlash ``> 0`` (and no stiction in the same
        change) loses its stiction.
    stiction_static, stiction_dynamic : float or array_like, shape (m,), optional
        New stiction bands ``f_s ≥ f_d``; a valve given ``f_s > 0`` (and no backlash in the
        same change) loses its backlash. A band not given keeps its value.

    Raises
    ------
    ValidationError
        ``at_sample`` is not an integer ``≥ 0``, or no band is given.

    Examples
    --------
    The dead band of the first valve doubles at sample 3, and the last reversal is lost in it:

    >>> valve = Valve([0.1, 0.0], -1, 1, changes=[ValveChange(3, backlash=[0.2, 0.0])])
    >>> [round(float(valve.step([c, 0.0])[0]), 3) for c in (0.5, 0.25, 0.5, 0.25)]
    [0.4, 0.35, 0.4, 0.4]
    >>> valve.reset().tolist(), valve.backlash.tolist()
    ([0.0, 0.0], [0.1, 0.0])
    """

    at_sample: int
    backlash: Any = None
    stiction_static: Any = None
    stiction_dynamic: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "at_sample", as_int("at_sample", self.at_sample, minimum=0))
        if self.backlash is None and self.stiction_static is None and self.stiction_dynamic is None:
            raise ValidationError(
                "ValveChange", "at least one of backlash, stiction_static, stiction_dynamic", None
            )


Bands = tuple[FloatArray, FloatArray, FloatArray]  # backlash, stiction_static, stiction_dynamic
_BAND_NAMES = ("backlash", "stiction_static", "stiction_dynamic")


def _change_sample(change: Any, n: int) -> int:
    if not isinstance(change, ValveChange):
        raise ValidationTypeError(f"changes[{n}]", "a ValveChange", type(change).__name__)
    return change.at_sample


class Valve:
    """A bank of ``m`` valves with backlash or stiction and saturation, stepped together.

    Parameters
    ----------
    backlash : float or array_like, shape (m,)
        Half-width ``d ≥ 0`` of each valve's dead band (the band is ``2d`` wide), in
        input units. Must satisfy ``d < (command_max − command_min) / 2``.
    stiction_static, stiction_dynamic : float or array_like, shape (m,), optional
        The He et al. stiction bands ``f_s ≥ f_d ≥ 0`` (default 0: no stiction), with
        ``f_s < (command_max − command_min) / 2``. A valve has backlash or stiction, not both.
    command_min, command_max : float or array_like, shape (m,)
        Limits of the command signal; ``command_min < command_max``.
    position_min, position_max : float or array_like, shape (m,), optional
        Stroke limits on the position; by default the command limits.
    initial : float or array_like, shape (m,), optional
        Initial command, and position unless ``initial_position`` is given. Default 0
        (clipped into the command limits).
    initial_position : float or array_like, shape (m,), optional
        Initial position, within ``[initial − d, initial + d]``.
    changes : sequence of ValveChange, optional
        Bands that change during a run (wear, faults), counted in the valves' own steps since
        :meth:`reset`; ``reset`` restores the initial bands. The attributes ``backlash``,
        ``stiction_static`` and ``stiction_dynamic`` are the bands in force.
    n_inputs : int, optional
        Number of valves, when every other argument is a scalar.

    Attributes
    ----------
    command, position : ndarray, shape (m,)
        The last command applied (after the command limits) and the valves' positions.

    Raises
    ------
    ValidationError
        A negative band, ``command_min ≥ command_max``, a band not below half the command
        range, ``f_d > f_s``, backlash and stiction on the same valve, or an initial
        position outside the dead band around the initial command.

    See Also
    --------
    backlash_three_case : the paper's three-case model, which ``step`` equals for backlash.

    Examples
    --------
    One valve with a backlash of 0.1: a reversal is lost in the dead band until the
    command has travelled ``2d``.

    >>> valve = Valve(backlash=0.1, command_min=-1.0, command_max=1.0)
    >>> [round(float(valve.step([c])[0]), 3) for c in (0.5, 0.45, 0.35, 0.2)]
    [0.4, 0.4, 0.4, 0.3]

    Two valves given as lists; the second has stiction instead (``f_s = 0.05``,
    ``f_d = 0.02``):

    >>> bank = Valve(backlash=[0.02, 0.0], stiction_static=[0.0, 0.05],
    ...              stiction_dynamic=[0.0, 0.02], command_min=-1.0, command_max=1.0)
    >>> bank.step([0.03, 0.03]).round(3).tolist(), bank.step([0.1, 0.1]).round(3).tolist()
    ([0.01, 0.0], [0.08, 0.08])
    >>> bank.equivalent_backlash.tolist()
    [0.02, 0.035]
    """

    def __init__(
        self,
        backlash: Any = 0.0,
        command_min: Any = -np.inf,
        command_max: Any = np.inf,
        *,
        position_min: Any = None,
        position_max: Any = None,
        initial: Any = None,
        initial_position: Any = None,
        n_inputs: int | None = None,
        stiction_static: Any = 0.0,
        stiction_dynamic: Any = 0.0,
        changes: Sequence[ValveChange] = (),
    ) -> None:
        m = None if n_inputs is None else as_int("n_inputs", n_inputs, minimum=1, maximum=100_000)
        for value in (
            backlash,
            command_min,
            command_max,
            position_min,
            position_max,
            initial,
            stiction_static,
            stiction_dynamic,
        ):
            if value is not None and m is None and ndim(value) == 1:
                m = len(value)
                break
        if m is None:
            m = 1
        self.command_min: FloatArray = as_vector("command_min", command_min, m, finite=False)
        self.command_max: FloatArray = as_vector("command_max", command_max, m, finite=False)
        check_ordered("command_min", self.command_min, "command_max", self.command_max)
        self.n_inputs = m
        self._set_bands(*self._checked_bands(backlash, stiction_static, stiction_dynamic))
        self._bands0 = (self.backlash, self.stiction_static, self.stiction_dynamic)
        self._changes = self._checked_changes(changes)
        self._k = 0  # samples stepped since reset (the changes' clock)
        self._next = 0  # index of the next change to apply
        self._next_at = self._changes[0][0] if self._changes else np.inf  # its sample
        self.position_min: FloatArray = (
            self.command_min.copy()
            if position_min is None
            else as_vector("position_min", position_min, m, finite=False)
        )
        self.position_max: FloatArray = (
            self.command_max.copy()
            if position_max is None
            else as_vector("position_max", position_max, m, finite=False)
        )
        check_ordered("position_min", self.position_min, "position_max", self.position_max)
        self._initial = initial
        self._initial_position = initial_position
        self.command: FloatArray = np.zeros(m)
        self.position: FloatArray = np.zeros(m)
        self.reset(initial, initial_position)

    def _checked_bands(
        self, backlash: Any, stiction_static: Any, stiction_dynamic: Any, where: str = ""
    ) -> Bands:
        """The bands as vectors, checked against each other and the command range (errors
        named ``WHERE + field``)."""
        m = self.n_inputs
        d = as_vector(f"{where}backlash", backlash, m, minimum=0.0)
        f_s = as_vector(f"{where}stiction_static", stiction_static, m, minimum=0.0)
        f_d = as_vector(f"{where}stiction_dynamic", stiction_dynamic, m, minimum=0.0)
        for j in range(m):
            half_range = (self.command_max[j] - self.command_min[j]) / 2
            if not d[j] < half_range:
                raise ValidationError(
                    f"{where}backlash[{j}]", f"a value < half the command range ({half_range:g})", float(d[j])
                )
            if not f_d[j] <= f_s[j]:
                raise ValidationError(
                    f"{where}stiction_dynamic[{j}]",
                    f"a value <= stiction_static[{j}] = {f_s[j]:g}",
                    float(f_d[j]),
                )
            if not f_s[j] < half_range:
                raise ValidationError(
                    f"{where}stiction_static[{j}]",
                    f"a value < half the command range ({half_range:g})",
                    float(f_s[j]),
                )
            if f_s[j] > 0 and d[j] > 0:
                raise ValidationError(
                    f"{where}stiction_static[{j}]",
                    f"0 since backlash[{j}] = {d[j]:g} (a valve has backlash or stiction, not both)",
                    float(f_s[j]),
                )
        return d, f_s, f_d

    def _set_bands(
        self, backlash: FloatArray, stiction_static: FloatArray, stiction_dynamic: FloatArray
    ) -> None:
        self.backlash: FloatArray = backlash
        self.stiction_static: FloatArray = stiction_static
        self.stiction_dynamic: FloatArray = stiction_dynamic
        self._sticky = self.stiction_static > 0
        self._any_sticky = bool(self._sticky.any())  # which rule the per-sample step runs
        # Per valve: the gap beyond which it moves, and the gap it keeps once moved (both d
        # for a backlash valve, where the rule below is the play operator).
        self._band_static = np.where(self._sticky, self.stiction_static, self.backlash)
        self._band_dynamic = np.where(self._sticky, self.stiction_dynamic, self.backlash)

    def _checked_changes(self, changes: Any) -> tuple[tuple[int, Bands], ...]:
        """Each change as ``(at_sample, bands after it)``, in time order, every one checked
        with the bands it leaves (a later change starts from the earlier one's)."""
        if isinstance(changes, ValveChange) or not isinstance(changes, Sequence):
            raise ValidationTypeError("changes", "a sequence of ValveChange", type(changes).__name__)
        order = sorted(range(len(changes)), key=lambda n: _change_sample(changes[n], n))
        bands = self._bands0
        out = []
        for n in order:
            ch = changes[n]
            given = (ch.backlash, ch.stiction_static, ch.stiction_dynamic)
            m, where = self.n_inputs, f"changes[{n}]."
            merged = [
                b if g is None else as_vector(f"{where}{name}", g, m, minimum=0.0)
                for g, b, name in zip(given, bands, _BAND_NAMES, strict=True)
            ]
            if ch.backlash is not None and ch.stiction_static is None:  # given a backlash: no stiction
                gets = merged[0] > 0
                merged[1] = np.where(gets, 0.0, merged[1])
                merged[2] = np.where(gets, 0.0, merged[2])
            elif ch.stiction_static is not None and ch.backlash is None:  # given stiction: no backlash
                merged[0] = np.where(merged[1] > 0, 0.0, merged[0])
            bands = self._checked_bands(merged[0], merged[1], merged[2], where=where)
            out.append((ch.at_sample, bands))
        return tuple(out)

    @property
    def changes(self) -> tuple[tuple[int, FloatArray, FloatArray, FloatArray], ...]:
        """The band changes in time order: ``(at_sample, backlash, stiction_static,
        stiction_dynamic)`` in force from that sample on (empty for valves that do not change)."""
        return tuple((k, bands[0].copy(), bands[1].copy(), bands[2].copy()) for k, bands in self._changes)

    def reset(self, initial: Any = None, initial_position: Any = None) -> FloatArray:
        """Put the valves back at rest.

        Parameters
        ----------
        initial : float or array_like, shape (m,), optional
            The command (clipped into the command limits); default the constructor's,
            else 0.
        initial_position : float or array_like, shape (m,), optional
            The position, within the dead band around the command; default the
            constructor's, else equal to the command.

        Returns
        -------
        ndarray, shape (m,)
            The positions (a copy).

        Raises
        ------
        ValidationError
            A position outside the dead band around the command, or a wrong shape.
        """
        m = self.n_inputs
        if initial is None:
            initial = self._initial
        if initial_position is None:
            initial_position = self._initial_position
        c0 = np.zeros(m) if initial is None else as_vector("initial", initial, m)
        c0 = np.clip(c0, self.command_min, self.command_max)
        if initial_position is None:
            v0 = c0.copy()
        else:
            v0 = as_vector("initial_position", initial_position, m)
            band = self._band_static
            gap = np.abs(v0 - c0) - band
            if np.any(gap > 1e-12):
                j = int(np.argmax(gap))
                raise ValidationError(
                    f"initial_position[{j}]",
                    f"a position within the dead band, [{c0[j] - band[j]:g}, {c0[j] + band[j]:g}]",
                    float(v0[j]),
                )
        self.command = c0
        self.position = np.clip(v0, self.position_min, self.position_max)
        if self._changes:
            self._set_bands(*self._bands0)
        self._k = self._next = 0
        self._next_at = self._changes[0][0] if self._changes else np.inf
        return self.position.copy()

    def step(self, command: Any) -> FloatArray:
        """Apply one command per valve and move the valves.

        The command is clipped into the command limits; a NaN command holds the previous
        one; the position follows the play operator (or the stiction rule) and is clipped
        into the stroke limits.

        Parameters
        ----------
        command : array_like, shape (m,)
            One command per valve.

        Returns
        -------
        ndarray, shape (m,)
            The new positions (a copy).

        Raises
        ------
        ValidationError
            A command of the wrong shape.
        """
        c = np.asarray(command, dtype=float)
        if c.shape != (self.n_inputs,):
            c = as_vector("command", command, self.n_inputs, finite=False, allow_nan=True)
        c = np.clip(c, self.command_min, self.command_max)
        if self._k >= self._next_at:  # wear or a fault: new bands from now
            self._apply_due_changes()
        self._k += 1
        # A NaN command never reaches the valve: hold the previous command instead.
        bad = np.isnan(c)
        if bad.any():
            c = np.where(bad, self.command, c)
        if self._any_sticky:
            gap = c - self.position
            v = np.where(
                np.abs(gap) > self._band_static, c - np.sign(gap) * self._band_dynamic, self.position
            )
        else:
            v = np.maximum(c - self.backlash, np.minimum(c + self.backlash, self.position))
        np.clip(v, self.position_min, self.position_max, out=v)
        self.command = c
        self.position = v
        return v.copy()

    def per_sample_rule(self) -> tuple[bool, FloatArray, FloatArray] | None:
        """What :meth:`step` applies each sample, for a loop that runs it elsewhere (the closed
        loop compiled end to end): whether the stiction rule (else the play operator), the
        gap beyond which each valve moves and the gap it keeps once moved (both ``d`` for a
        backlash valve). ``None`` for valves whose bands change during a run.

        Returns
        -------
        tuple of (bool, ndarray, ndarray) or None
            The rule and the two bands, shape (m,) each.

        Examples
        --------
        >>> Valve([0.01, 0.0], -1, 1).per_sample_rule()
        (False, array([0.01, 0.  ]), array([0.01, 0.  ]))
        """
        if self._changes:
            return None
        return self._any_sticky, self._band_static, self._band_dynamic

    def _apply_due_changes(self) -> None:
        changes = self._changes
        while self._next < len(changes) and changes[self._next][0] <= self._k:
            self._set_bands(*changes[self._next][1])
            self._next += 1
        self._next_at = changes[self._next][0] if self._next < len(changes) else np.inf

    @property
    def has_stiction(self) -> np.ndarray:
        """Per valve: True for a stiction valve (``f_s > 0``)."""
        return self._sticky.copy()

    @property
    def equivalent_backlash(self) -> FloatArray:
        """Per valve: the backlash, or for a stiction valve ``(f_s + f_d)/2`` (the half-width
        of the command travel a reversal needs after a slip; see the module docstring)."""
        return np.where(self._sticky, (self.stiction_static + self.stiction_dynamic) / 2, self.backlash)

    def without_backlash(self) -> Valve:
        """The same valves with zero backlash and stiction (for the ``ideal`` strategy).

        Returns
        -------
        Valve
            New valves with the same limits and initial command (and no band changes).
        """
        return self._like(np.zeros(self.n_inputs))

    def with_backlash(self, backlash: Any) -> Valve:
        """The same valves with another backlash (and no stiction).

        Parameters
        ----------
        backlash : float or array_like, shape (m,)
            The new half-widths ``d``.

        Returns
        -------
        Valve
            New valves with the same limits and initial command.
        """
        return self._like(backlash)

    def with_stiction(self, stiction_static: Any, stiction_dynamic: Any) -> Valve:
        """The same valves with stiction bands ``f_s``, ``f_d`` (and no backlash).

        Parameters
        ----------
        stiction_static, stiction_dynamic : float or array_like, shape (m,)
            The new bands ``f_s ≥ f_d ≥ 0``.

        Returns
        -------
        Valve
            New valves with the same limits and initial command.
        """
        return self._like(
            np.zeros(self.n_inputs), stiction_static=stiction_static, stiction_dynamic=stiction_dynamic
        )

    def _like(self, backlash: Any, **stiction: Any) -> Valve:
        """Valves with these limits and initial command, and the given backlash (or stiction)."""
        return Valve(
            backlash,
            self.command_min,
            self.command_max,
            position_min=self.position_min,
            position_max=self.position_max,
            initial=self._initial,
            **stiction,
        )

    def __repr__(self) -> str:
        d, f_s, f_d = self._bands0
        extra = f", stiction_static={f_s.tolist()}, stiction_dynamic={f_d.tolist()}" if f_s.any() else ""
        if self._changes:
            extra += f", changes=<{len(self._changes)}>"
        return (
            f"Valve(backlash={d.tolist()}, command_min={self.command_min.tolist()}, "
            f"command_max={self.command_max.tolist()}{extra})"
        )


def backlash_three_case(command: FloatArray, d: float, c0: float, v0: float) -> FloatArray:
    """The paper's three-case backlash model (§3), for one valve and slope 1.

    ``u_p(t) = u_I(t) − d`` if ``Δu_I(t) > d_p(t−1)``; ``u_I(t) + d`` if
    ``Δu_I(t) < d_n(t−1)``; else ``u_p(t−1)``, with ``d_p = u_p + d − u_I`` and
    ``d_n = u_p − d − u_I``. Kept as an executable reference for the play operator.

    Parameters
    ----------
    command : ndarray, shape (N,)
        The commands ``u_I`` of one valve.
    d : float
        The backlash half-width.
    c0, v0 : float
        The command and position before the first sample.

    Returns
    -------
    ndarray, shape (N,)
        The positions ``u_p``.

    Examples
    --------
    >>> import numpy as np
    >>> backlash_three_case(np.array([0.5, 0.45, 0.35, 0.2]), 0.1, 0.0, 0.0).round(3).tolist()
    [0.4, 0.4, 0.4, 0.3]
    """
    out = np.empty(len(command))
    prev_c, prev_v = c0, v0
    for k, c in enumerate(command):
        dp = prev_v + d - prev_c
        dn = prev_v - d - prev_c
        du = c - prev_c
        if du > dp:
            v = c - d
        elif du < dn:
            v = c + d
        else:
            v = prev_v
        out[k] = v
        prev_c, prev_v = c, v
    return out
