"""The exact hybrid MPC: the valve's play operator inside the prediction (``docs/design.md``).

The MPC's intended position ``u`` is the valve position ``v`` here: the moves are
``Δv(k+i)``, the input limits are position limits and the internal model is driven by ``v``.
For every backlash valve ``j`` (``d̂_j > 0``) and move ``i < M`` three extra variables: the
command ``c_i`` and two binaries, ``δ↑`` (engaged up) and ``δ↓`` (engaged down); neither
means held. With ``V_i = v(k−1) + Σ_{l≤i} Δv_l`` and the gaps ``γ↑ = γ↓ = d̂`` (see
*Valve state* for a measured position)::

    −γ↓ ≤ c_i − V_i ≤ γ↑                                   every mode
    c_i − V_i ≥ γ↑ − B (1 − δ↑)       c_i − V_i ≤ −γ↓ + B (1 − δ↓)     (B = γ↑ + γ↓ = 2d̂)
    Δv_i ≤ D δ↑                       Δv_i ≥ −D δ↓                    (D: largest move)
    c_i − c_{i−1} ≤ C δ↑              c_i − c_{i−1} ≥ −C δ↓             δ↑ + δ↓ ≤ 1

    δ↑_i + δ↓_i ≥ δ↑_{i−1} + δ↓_{i−1}    (≥ 1 at i = 0 when the valve is in contact now)

so that up: ``c_i = V_i + γ↑``, ``Δv_i ≥ 0``; down: ``c_i = V_i − γ↓``, ``Δv_i ≤ 0``; held:
``Δv_i = 0`` and ``c_i = c_{i−1}`` (``c_{−1} = c(k−1)``). Given the commands, ``V_i`` is then exactly the play
operator ``clip(V_{i−1}, c_i − γ↑, c_i + γ↓)`` (an up move raises the command, a down move
lowers it). ``C`` is the largest command move, ``D + B``, or the command rate limit where
that is smaller (so a move keeps ``|Δc| ≤ Δc_max``); ``c_min ≤ c_i ≤ c_max``.
After the control horizon the command, and so the position, is held. Valves without
backlash are ordinary continuous moves (``c = v``; a command rate limit is a move limit
for them).

**A hold is a hold.** A held mode keeps the previous command in the model too (the command
moves only when the valve does). So once the valve is in contact on one side it stays in
contact, and a hold there is that side's mode with a zero move: the held mode (both binaries
0) is left for a valve inside its dead band (at start-up), which the last row enforces. Without
it each hold from contact would be two identical plans, and branch and bound would explore
both (2^(valves × M) times the nodes). A first move below ``1e-9`` in magnitude is applied
as a hold: the command stays ``c(k−1)`` exactly. The modes' closure allows an engaged mode
with a zero move (the command crossing the dead band without moving the valve); the
tolerance applies it as a hold as well.

**Move penalty.** ``move_penalty = "position"`` (default): ``R`` on ``Δv`` (with ``d̂ = d``,
away from limits, the closed loop is the ideal loop). ``"command"``: ``R`` on the backlash
valves' command moves ``c_i − c_{i−1}`` instead (a reversal costs its ``2d̂`` of travel);
the first one's ``c(k−1)`` is a parameter of θ, giving a θ-dependent linear term and
constant (:class:`ExtraVariables` ``linear_theta``, ``constant_rows``). ``move_max``
limits ``Δv``; ``command_rate_max`` limits ``Δc``; the IRV term acts on ``v``.

**Regularisation.** DAQP needs a positive definite Hessian: each binary gets
``ε (x² − x)`` (zero at 0 and 1) and each move's change of the gap ``c − V``,
``ε (Δc_i − Δv_i)²``: zero for a hold and a move that keeps its side,
``ε (γ↑ + γ↓)²`` for a reversal, so it moves no optimum within a mode pattern, and it breaks
the tie between holding and crossing the dead band without moving the valve (a plan the
``Δv`` penalty alone does not tell from the hold) in favour of the hold. The reported
objective subtracts both.

**Valve state.** ``v(k−1)`` is tracked by the play operator with ``d̂`` on the commands sent
(default), or, with ``measured_position=True``, taken from the ``position`` argument of
:meth:`step` (a positioner's readback; the simulator passes it to controllers whose
``uses_position`` is true); the internal model's last state update is then corrected by
``B (v_measured − v_planned)``. With a measured position the controller also tracks on
which side the valve is engaged (it moved up or down in the last sample, and the command
has not reversed since): on that side the gap is the measured ``c(k−1) − v(k−1)`` (the true
half-width), so a move in the same direction is exact whatever ``d̂`` is. The other side uses
the gap measured when the valve was last engaged there, and ``d̂`` until it has been (never
less than the present gap): so ``d̂`` sets only the first move from a centred valve and the
first reversal to each side; after those, reversals are exact too (for a backlash that does
not change). A non-finite position is ignored (the tracked one kept).

**Convex case.** One move reaches every position in
``[min(v(k−1), c_min + γ↓), max(v(k−1), c_max − γ↑)]``, so with the ``Δv`` penalty, no command
rate limit, ``γ↑ = γ↓ = d̂`` and ``v(k−1)`` inside ``[c_min + d̂, c_max − d̂]`` the problem is the
standard MPC's QP with the position limits tightened to that box (an inverse whose QP
knows the tightened bounds). The controller then solves that QP (no binaries) and sends
``c = v ± d̂`` on the move's sign (hold within 1e-9); ``detect_convex=False`` always solves
the mixed-integer problem.

**Compiled step.** The mixed-integer problem's step runs in its own numba kernel
(:func:`~..fast.kernel.hybrid_kernel`: the tracked valve state, the product, DAQP's branch and
bound, the first move's command and hold, the objective without the regularisation, the
state update), with the numpy path as its reference; a measured position's gaps are worked out
here and handed to it in θ. A step in the convex case runs a second kernel
(:func:`~..fast.kernel.hybrid_convex_kernel`), which solves the convex case's QP (its own DAQP
workspace) from the hybrid's θ and applies its first move as the numpy path does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_scalar, as_vector
from ..errors import ValidationError, ValidationTypeError
from ..plant.models import LinearModel
from ..plant.valves import Valve
from . import hybrid_plan
from .base import ExtraRows, ExtraVariables, MPCSettings
from .hybrid_plan import HOLD_TOLERANCE
from .mpc import MPC
from .solvers import BINARY, INEQUALITY, SolveOutcome
from .tuning import backlash_estimate_from, refuse_backlash_keyword, require_command_limits

MOVE_PENALTIES = ("position", "command")
_C, _DOWN, _UP = 0, 1, 2  # positions within a (move, valve) block of extras


class HybridMPC(MPC):  # (the convex case's box: _box, _box_l, set by hybrid_plan.convex_qp)
    """MPC that plans the backlash valves' commands with the play operator in the model.

    Parameters
    ----------
    model : LinearModel
        Internal model, driven by the valve positions ``v``.
    settings : MPCSettings, optional
        Common tuning (keyword arguments override fields). Input limits are position limits
        (default: the command limits); the command limits must be finite on backlash valves.
    valve : Valve, optional
        The valves it drives: ``d̂`` (their backlash, or a stiction valve's
        backlash-equivalent) and their command limits, unless given here or in the settings.
    backlash_estimate : array_like, shape (m,), optional
        ``d̂ ≥ 0`` per valve (default: from ``valve``), below half its command range; 0: an
        ordinary input.
    move_penalty : {"position", "command"}
        What the move weight ``R`` penalises on backlash valves: ``Δv`` or ``Δc``.
    command_rate_max : array_like, shape (m,), optional
        ``|Δc| ≤ command_rate_max`` per sample (default: none).
    measured_position : bool
        Take ``v(k−1)`` from ``step(..., position=...)`` rather than tracking it.
    detect_convex : bool
        Solve the convex case as a QP (default True).
    regularisation : float
        Relative size of ``ε`` (scaled by the largest diagonal entry of the move Hessian).
    """

    def __init__(
        self,
        model: LinearModel,
        settings: MPCSettings | None = None,
        *,
        valve: Valve | None = None,
        backlash_estimate: Any = None,
        move_penalty: str = "position",
        command_rate_max: Any = None,
        measured_position: bool = False,
        detect_convex: bool = True,
        regularisation: float = 1e-7,
        **overrides: Any,
    ) -> None:
        if not isinstance(model, LinearModel):
            raise ValidationTypeError(
                "model", "a LinearModel (use TransferMatrix.discretize)", type(model).__name__
            )
        if move_penalty not in MOVE_PENALTIES:
            raise ValidationError("move_penalty", "'position' or 'command'", move_penalty)
        if not isinstance(measured_position, bool):
            raise ValidationTypeError("measured_position", "true or false", measured_position)
        refuse_backlash_keyword(overrides)
        self.move_penalty = move_penalty
        self.backlash_estimate = backlash_estimate_from(backlash_estimate, valve, model.n_inputs)
        self._bl = np.flatnonzero(self.backlash_estimate > 0)
        self._rate_setting = command_rate_max
        self.measured_position = measured_position
        self.uses_position = measured_position  # the simulator passes the valves' position
        self.detect_convex = bool(detect_convex)
        self._reg_rel = as_scalar("regularisation", regularisation, minimum=0.0, strict_minimum=True)
        super().__init__(model, settings, valve=valve, **overrides)
        self._convex = self._build_convex()

    def _build_problem(self) -> None:
        m, bl = self._m, self._bl
        rate = self._rate_setting
        self.command_rate_max = as_vector(
            "command_rate_max",
            np.inf if rate is None else rate,
            m,
            finite=False,
            minimum=0.0,
            strict_minimum=True,
        )
        # a valve without backlash sends its position: its command rate is its move
        self.move_max = np.where(
            self.backlash_estimate > 0, self.move_max, np.minimum(self.move_max, self.command_rate_max)
        )
        cmin, cmax = self.command_min, self.command_max
        require_command_limits(self.backlash_estimate, cmin, cmax)
        for j in (int(x) for x in bl):
            if not self.backlash_estimate[j] < (cmax[j] - cmin[j]) / 2:
                raise ValidationError(
                    f"backlash_estimate[{j}]",
                    f"a value < half the command range ({(cmax[j] - cmin[j]) / 2:g})",
                    float(self.backlash_estimate[j]),
                )
        dmax = np.minimum(self.move_max, self.input_max - self.input_min)
        for j in (int(x) for x in bl):
            if not np.isfinite(dmax[j]):
                raise ValidationError(
                    f"move_max[{j}]",
                    "a finite move limit or finite position (input) limits",
                    float(self.move_max[j]),
                )
        self._dmax = dmax
        crange = cmax - cmin
        # big-M of the engaged rows: the two gaps' sum (2d̂; with a measured position the gaps
        # vary, bounded by the command range)
        self._bigm = np.where(self.measured_position, crange, 2 * self.backlash_estimate)
        # the largest command move: the position's move and the gap's swing (or the rate limit)
        self._bigc = np.minimum(np.minimum(crange, dmax + self._bigm), self.command_rate_max)
        user_R = self.R
        self._R_command = (
            np.where(self.backlash_estimate > 0, user_R, 0.0)
            if self.move_penalty == "command"
            else np.zeros(m)
        )
        self.R = user_R - self._R_command  # what the base class puts on Δv
        try:
            super()._build_problem()
        finally:
            self._R_position = self.R
            self.R = user_R

    def _var(self, i: int, b: int, which: int) -> int:
        """Index in the full variable vector of move ``i``, backlash valve ``b``: its command
        (``_C``), down (``_DOWN``) or up (``_UP``) binary. Move-major; within a move the valves
        last-first and the down binary before the up one (as the MIQP)."""
        nb = len(self._bl)
        return self._x0 + (i * nb + nb - 1 - b) * 3 + which

    def _extra_variables(self) -> ExtraVariables:
        nb, M, m = len(self._bl), self.M, self._m
        self._x0 = M * m + len(self._soft_outputs)
        n = 3 * nb * M
        lay = self._lay
        nth = lay["one"].stop
        G, w = self._G, np.tile(self.Q, self.P)
        diag = 2 * np.einsum("ij,i,ij->j", G, w, G) + 2 * np.tile(self.R, M)
        scale = float(max(1e-12, np.max(diag))) if diag.size else 1.0
        self._eps = eps = self._reg_rel * scale
        self._eps_gap = eps  # (moves the choice between modes by ε (2γ)² at most)
        H = np.zeros((n, n))
        f = np.zeros(n)
        lower, upper = np.zeros(n), np.ones(n)
        kind = np.full(n, BINARY, dtype=np.int8)
        nv = x0 = self._x0
        nv += n
        self._c_idx = np.zeros((M, nb), dtype=int)
        # cost rows over all variables: the command moves (with the "command" penalty) and
        # the regularisation ε (c_i − V_i)², which is constant within a mode (±γ engaged, the
        # held gap otherwise), so it moves no optimum within a mode
        Lr, Mr, wr = [], [], []
        for b, j in enumerate(int(x) for x in self._bl):
            col = lay["extra"].start + b  # c(k−1) of valve b in θ
            for i in range(M):
                c = self._var(i, b, _C)
                self._c_idx[i, b] = c
                kind[c - x0] = INEQUALITY
                lower[c - x0], upper[c - x0] = self.command_min[j], self.command_max[j]
                if self._R_command[j] > 0:
                    L, Mt = np.zeros(nv), np.zeros(nth)
                    L[c] = 1.0
                    if i == 0:
                        Mt[col] = -1.0
                    else:
                        L[self._var(i - 1, b, _C)] = -1.0
                    Lr.append(L)
                    Mr.append(Mt)
                    wr.append(float(self._R_command[j]))
                L, Mt = np.zeros(nv), np.zeros(nth)  # the gap's change, Δc_i − Δv_i
                L[c] = 1.0
                L[i * m + j] = -1.0
                if i == 0:
                    Mt[col] = -1.0
                else:
                    L[self._var(i - 1, b, _C)] = -1.0
                Lr.append(L)
                Mr.append(Mt)
                wr.append(self._eps_gap)
                for which in (_DOWN, _UP):
                    k = self._var(i, b, which) - x0
                    H[k, k] = 2 * eps  # ε (x² − x)
                    f[k] = -eps
        self._bin_idx = np.array([k for k in range(x0, x0 + n) if kind[k - x0] == BINARY], dtype=int)
        # the same as plain lists, for the per-step hooks
        self._bin_list = self._bin_idx.tolist()
        self._c_list = [self._c_idx[:, b].tolist() for b in range(nb)]
        self._blj = [int(j) for j in self._bl]
        self._dl = [float(self.backlash_estimate[j]) for j in self._blj]
        self._d_bl = self.backlash_estimate[self._bl]  # d̂ of the backlash valves
        self._gap_max = self._bigm[self._bl] - self._d_bl  # measured mode: |c − v| clipped here
        self._cmin_l = [float(self.command_min[j]) for j in self._blj]
        self._cmax_l = [float(self.command_max[j]) for j in self._blj]
        self._up0 = [self._var(0, b, _UP) for b in range(nb)]
        self._dn0 = [self._var(0, b, _DOWN) for b in range(nb)]
        residuals = ((np.array(Lr), np.array(Mr), np.array(wr)),) if Lr else ()
        return ExtraVariables(H, f, lower, upper, kind, residuals=residuals)

    def _n_extra_params(self) -> int:
        return 4 * len(self._bl)  # c(k−1), γ↑, γ↓ and in contact (0/1) per backlash valve

    def _extra_rows(self, nv: int) -> ExtraRows:
        m, M, nb = self._m, self.M, len(self._bl)
        rows: list[np.ndarray] = []
        lo: list[float] = []
        hi: list[float] = []
        inf = np.inf
        # (row, kind, valve b): the rows whose bounds are affine in θ
        self._affine_rows: list[tuple[int, str, int]] = []

        def add(coefs: dict[int, float], low: float, high: float, affine: str = "", b: int = -1) -> None:
            row = np.zeros(nv)
            for idx, val in coefs.items():
                row[idx] += val
            rows.append(row)
            lo.append(low)
            hi.append(high)
            if affine:
                self._affine_rows.append((len(rows) - 1, affine, b))

        for i in range(M):
            for b, j in enumerate(int(x) for x in self._bl):
                c, dn, up = self._var(i, b, _C), self._var(i, b, _DOWN), self._var(i, b, _UP)
                S = {l_ * m + j: -1.0 for l_ in range(i + 1)}  # −(V_i − v(k−1))
                Bm, D, Bc = float(self._bigm[j]), float(self._dmax[j]), float(self._bigc[j])
                add({c: 1.0, **S}, -inf, inf, "gap", b)  # v − γ↓ ≤ c − ΣΔv ≤ v + γ↑
                add({c: 1.0, **S, up: -Bm}, -inf, inf, "up", b)  # ≥ v + γ↑ − B
                add({c: 1.0, **S, dn: Bm}, -inf, inf, "down", b)  # ≤ v − γ↓ + B
                add({i * m + j: 1.0, up: -D}, -inf, 0.0)  # Δv ≤ D δ↑
                add({i * m + j: 1.0, dn: D}, 0.0, inf)  # Δv ≥ −D δ↓
                prev = {self._var(i - 1, b, _C): -1.0} if i else {}
                # Δc ≤ C δ↑ and Δc ≥ −C δ↓: an up move raises the command, a down move lowers
                # it, a hold keeps it
                hi_kind, lo_kind = ("hold_hi", "hold_lo") if i == 0 else ("", "")
                add({c: 1.0, **prev, up: -Bc}, -inf, 0.0 if i else inf, hi_kind, b)
                add({c: 1.0, **prev, dn: Bc}, 0.0 if i else -inf, inf, lo_kind, b)
                add({up: 1.0, dn: 1.0}, -inf, 1.0)
                # once in contact the valve stays so (its command moves only with it), so a
                # hold from contact is that side's mode with a zero move, not a mode of its own
                if i == 0:
                    add({up: 1.0, dn: 1.0}, -inf, inf, "contact", b)  # ≥ in contact now
                else:
                    add(
                        {up: 1.0, dn: 1.0, self._var(i - 1, b, _UP): -1.0, self._var(i - 1, b, _DOWN): -1.0},
                        0.0,
                        inf,
                    )
        A = np.vstack(rows) if rows else np.zeros((0, nv))
        del nb
        return ExtraRows(A, np.array(lo), np.array(hi), np.full(len(rows), INEQUALITY, dtype=np.int8))

    def _extra_bounds_affine(
        self, Klo: FloatArray, clo: FloatArray, Khi: FloatArray, chi: FloatArray, offset: int
    ) -> None:
        base = offset + self._extra_row_slice.start
        lay = self._lay
        nb = len(self._bl)
        e0 = lay["extra"].start
        for row, kind, b in self._affine_rows:
            k = base + row
            j = int(self._bl[b])
            u, cp, gp, gm = lay["u"].start + j, e0 + b, e0 + nb + b, e0 + 2 * nb + b
            Bm = float(self._bigm[j])
            if kind == "gap":
                clo[k], Klo[k, u], Klo[k, gm] = 0.0, 1.0, -1.0
                chi[k], Khi[k, u], Khi[k, gp] = 0.0, 1.0, 1.0
            elif kind == "up":
                clo[k], Klo[k, u], Klo[k, gp] = -Bm, 1.0, 1.0
            elif kind == "down":
                chi[k], Khi[k, u], Khi[k, gm] = Bm, 1.0, -1.0
            elif kind == "hold_hi":  # c₀ − C δ↑ ≤ c(k−1)
                chi[k], Khi[k, cp] = 0.0, 1.0
            elif kind == "hold_lo":  # c₀ + C δ↓ ≥ c(k−1)
                clo[k], Klo[k, cp] = 0.0, 1.0
            else:  # contact: δ↑ + δ↓ ≥ 1 when in contact now
                clo[k], Klo[k, e0 + 3 * nb + b] = 0.0, 1.0

    def _build_convex(self) -> MPC | None:
        """The convex case's QP (:func:`.hybrid_plan.convex_qp`; ``None``: it cannot arise)."""
        return hybrid_plan.convex_qp(self)

    # --- state -----------------------------------------------------------------------------

    def reset(self, u0: Any = None, command0: Any = None) -> None:
        """Start again: valve positions ``u0`` (default 0, clipped), last command ``command0``
        (default ``u0``), internal model at the steady state of ``u0``."""
        super().reset(u0, command0)
        nb = len(self._bl)
        self._xtheta = np.zeros(4 * nb)
        self._engaged = np.zeros(nb)  # measured mode: +1 up, −1 down, 0 not engaged
        self._seen_up = self.backlash_estimate[self._bl].copy()  # measured mode: each side's gap when
        self._seen_down = self.backlash_estimate[self._bl].copy()  # last engaged there (d̂ before)
        self._v_seen = self._u.copy()  # measured mode: the last position read
        self._c_before = self._c.copy()  # the command before the last one
        self._last_numpy: tuple[Any, ...] | None = None  # (see _last)
        self._kernel_out = None
        self._gaps()

    def _gaps(self) -> None:
        """θ's extras for the step: the model's last command, γ↑ and γ↓ per backlash valve."""
        bl, nb = self._bl, len(self._bl)
        v, c = self._u[bl], self._c[bl]
        out = self._xtheta
        if self.measured_position:
            g = np.clip(c - v, -self._gap_max, self._gap_max)
            eng = self._engaged
            gp = np.where(eng > 0, np.maximum(g, 0.0), np.maximum(self._seen_up, g))
            gm = np.where(eng < 0, np.maximum(-g, 0.0), np.maximum(self._seen_down, -g))
            self._seen_up = np.where(eng > 0, gp, self._seen_up)  # the gap last seen engaged
            self._seen_down = np.where(eng < 0, gm, self._seen_down)
        else:  # (the hot path: plain floats for the few valves)
            ul, cl = self._u.tolist(), self._c.tolist()
            for b, j in enumerate(self._blj):
                dj, vj = self._dl[b], ul[j]
                cm = min(max(cl[j], vj - dj), vj + dj)
                out[b] = cm
                out[nb + b] = out[2 * nb + b] = dj
                tol = 1e-9 * max(1.0, 2 * dj)
                out[3 * nb + b] = 1.0 if (cm - vj >= dj - tol or cm - vj <= tol - dj) else 0.0
            return
        out[nb : 2 * nb], out[2 * nb : 3 * nb] = gp, gm
        out[:nb] = c = np.clip(c, v - gm, v + gp)  # (c(k−1) unless a readback disagrees)
        tol = 1e-9 * np.maximum(1.0, gp + gm)
        out[3 * nb :] = (c - v >= gp - tol) | (c - v <= -gm + tol)  # in contact on a side

    def _extra_theta(self) -> FloatArray:
        self._gaps()
        return self._xtheta

    def _take_position(self, position: Any) -> None:
        """A measured ``v(k−1)``: correct the model's last state update and the engagement."""
        m = self._m
        pos = np.asarray(position, dtype=float)
        if pos.shape != (m,):
            pos = as_vector("position", position, m, finite=False, allow_nan=True)
        if not np.all(np.isfinite(pos)):
            return
        pos = np.clip(pos, self.input_min, self.input_max)
        self._x += self._B @ (pos - self._u)  # x̂(k) was advanced with the planned v(k−1)
        tol = HOLD_TOLERANCE
        for b, j in enumerate(self._blj):
            moved = pos[j] - self._v_seen[j]
            if moved > tol:
                self._engaged[b] = 1.0
            elif moved < -tol:
                self._engaged[b] = -1.0
            elif (self._engaged[b] > 0 and self._c[j] < self._c_before[j] - tol) or (
                self._engaged[b] < 0 and self._c[j] > self._c_before[j] + tol
            ):
                self._engaged[b] = 0.0  # the command reversed and the valve did not follow
        self._v_seen = pos.copy()
        pos.flags.writeable = False
        self._u = pos
        self._theta[self._sl_u] = pos

    def _advance(self, u_new: FloatArray, command: FloatArray, z: FloatArray | None) -> None:
        self._c_before = self._c
        super()._advance(u_new, command, z)

    def _convex_now(self) -> bool:
        if self._convex is None:
            return False
        nb = len(self._bl)
        x = self._xtheta
        d = self._d_bl
        if np.any(x[nb : 2 * nb] != d) or np.any(x[2 * nb : 3 * nb] != d):
            return False
        v = self._u[self._bl]
        return bool(np.all(v >= self._box[0]) and np.all(v <= self._box[1]))

    def _solve_step(self) -> tuple[SolveOutcome, FloatArray]:
        if self._convex_now():
            inner = self._convex
            assert inner is not None
            k = self._sl_r.stop  # x̂, v(k−1), y, r: the same layout in both
            inner._theta[:k] = self._theta[:k]
            f, lower, upper, cres = inner._step_data()
            inner._solver.update(f=f, lower=lower, upper=upper)
            return inner._solver.solve(), cres
        return super()._solve_step()

    def _regularisation(self, z: FloatArray) -> float:
        if len(z) != self._nv:  # the convex case's QP: none
            return 0.0
        zl = z.tolist()
        reg = 0.0
        for k in self._bin_list:
            reg += zl[k] * zl[k] - zl[k]
        gap = 0.0  # Σ (Δc − Δv)²
        m = self._m
        for b, j in enumerate(self._blj):
            prev = float(self._xtheta[b])
            for i, c_at in enumerate(self._c_list[b]):
                c = zl[c_at]
                r = c - prev - zl[i * m + j]
                gap += r * r
                prev = c
        return self._eps * reg + self._eps_gap * gap

    def _command_from_solution(
        self, command: FloatArray, u_new: FloatArray, du: FloatArray, z: FloatArray
    ) -> None:
        nb = len(self._bl)
        x = self._xtheta.tolist()
        convex = len(z) != self._nv
        self._last_numpy = (self._u, self._xtheta.copy(), z, convex)
        self._kernel_out = None
        tol = HOLD_TOLERANCE
        ul = self._u.tolist()
        for b, j in enumerate(self._blj):
            dv = float(du[j])
            if convex:
                up, down = dv > tol, dv < -tol
            else:
                up = z[self._up0[b]] > 0.5 and dv > tol
                down = z[self._dn0[b]] > 0.5 and dv < -tol
            v_prev, gp, gm = ul[j], x[nb + b], x[2 * nb + b]
            if up or down:
                c = v_prev + dv + gp if up else v_prev + dv - gm
                c = min(max(c, self._cmin_l[b]), self._cmax_l[b])
                command[j] = c
                v = min(max(v_prev, c - gp), c + gm)  # the play operator on what is sent
                u_new[j] = v
                du[j] = v - v_prev
            else:  # a hold is a hold
                du[j] = 0.0
                u_new[j] = v_prev
                command[j] = self._c[j]

    _kernel_reproduces_hooks = True  # (by its own kernel)
    _kernel_kind = "hybrid"

    def _kernel_backlash(self) -> tuple[list[int], list[float], float, int, int]:
        """The hybrid kernel's block (:mod:`~..fast.abi`, ``HYB_*``) and floats."""
        ints = [0 if self.measured_position else 1, len(self._bin_list)]
        ints += self._blj + self._up0 + self._dn0
        for cs in self._c_list:
            ints += cs
        ints += self._bin_list
        floats = [self._eps_gap, *self._dl, *self._cmin_l, *self._cmax_l]
        return ints, floats, self._eps, self._x0, len(self._bl)

    def prepare(self) -> None:
        super().prepare()
        self._fast_convex = None  # the convex case's compiled step
        inner = self._convex
        if self._fast is not None and inner is not None:
            from ..fast.layout import pair

            q = inner._compiled_step()
            if q is not None:
                self._fast_convex = pair(self._fast, q, "hybrid_convex")

    def _step_compiled(self, fast: Any, y: FloatArray, r: FloatArray) -> Any:
        convex = False
        if self.measured_position:  # the gaps from the readback: here, into θ
            self._c_before = self._c
            self._gaps()
            self._theta[self._sl_extra] = self._xtheta
            convex = self._convex is not None and self._convex_now()
        elif self._convex is not None:  # tracked: the gaps are d̂, the box decides
            ul = self._u.tolist()
            convex = all(lo <= ul[j] <= hi for j, lo, hi in self._box_l)
        if convex:
            fast = self._fast_convex
            if fast is None:
                return None  # (the numpy path)
        return MPC._step_compiled(self, fast, y, r)

    @property
    def _last(self) -> tuple[Any, ...] | None:
        """The last applied plan: ``(v(k−1), θ's extras, point, convex case)``."""
        out = self._kernel_out
        if out is None:
            return self._last_numpy
        nz, m = self._nv, self._m
        if out[-1] > 0.5:  # the convex case: the QP's point
            assert self._convex is not None
            return (self._kernel_u_prev, out[nz + 2 * m : -1], out[: self._convex._nv], True)
        return (self._kernel_u_prev, out[nz + 2 * m : -1], out[:nz], False)

    @property
    def convex_case(self) -> bool:
        """Whether the next step is the convex case (solved as a QP)."""
        self._gaps()
        return self._convex_now()

    def last_plan(self) -> tuple[FloatArray, FloatArray]:
        """The last applied plan: positions and commands, (M, m) each (:func:`.hybrid_plan.last_plan`)."""
        return hybrid_plan.last_plan(self)

    def plan_cost(
        self, moves: Any, commands: Any, measurement: Any, setpoint: Any = None, slack: Any = None
    ) -> float:
        """The hybrid's cost ``J`` of a plan by plain simulation (:func:`.hybrid_plan.plan_cost`)."""
        return hybrid_plan.plan_cost(self, moves, commands, measurement, setpoint, slack)

    @property
    def n_binaries(self) -> int:
        """Binary variables in the mixed-integer problem."""
        return self._problem.n_binary


__all__ = ["HOLD_TOLERANCE", "MOVE_PENALTIES", "HybridMPC"]
