"""State estimators of the MPC: what turns a measurement into the controller's view of the
plant before each step.

Each estimator works on the controller's model state ``x̂`` (kept by the controller, in its
parameter vector θ) and returns the measurement the step map takes: the map forms the output
bias as that minus ``C x̂``.

:class:`OutputBias`
    The DMC estimator (the default): the model runs open loop on the controller's own inputs,
    the bias ``y − C x̂`` is held over the horizon. Offset-free for asymptotically constant
    disturbances; changes nothing per step.
:class:`OutputDisturbanceKalman`
    A steady-state Kalman filter on the model augmented with an integrating disturbance on
    each output (``x⁺ = A x + B u``, ``d⁺ = d``, ``y = C x + d``). Offset-free where the
    augmented model is detectable, which fails for a model with an integrator.
:class:`InputDisturbanceKalman`
    A steady-state Kalman filter on the model augmented with an integrating disturbance on
    each input (``x⁺ = A x + B (u + d)``, ``d⁺ = d``; ``estimator = "kalman_input"``). The
    usual disturbance model for integrating plants (levels): an output disturbance cannot be
    told apart from the integrator's own state (the augmented model is not detectable), an
    input disturbance can. Offset-free as long as there are as many disturbances as outputs
    (``m = p``) and ``[I − A, −B; C, 0]`` has full column rank (no plant zero at ``z = 1``).

The controller's internal model (:func:`internal_model`) may carry states the plant model
does not have, each held over the horizon (so the condensed prediction needs nothing new):
the input disturbances above, and one state per **measured disturbance** channel
(``w_m⁺ = w_m``, acting through the model's ``B_d``/``C_d`` columns), which the controller
overwrites with the measured values each step: the prediction holds the current
measurement over the horizon (feedforward) and the internal model runs on the values that
really entered the plant. The augmented state is ``[x; w_m; d]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import FloatArray, as_scalar, as_vector
from ..errors import ModelError, ValidationError
from ..plant.models import LinearModel

#: Estimator names an MPC takes.
ESTIMATORS = ("bias", "kalman", "kalman_input")


class OutputBias:
    """The DMC output bias: nothing to correct (the step map forms ``y − C x̂``).

    Examples
    --------
    >>> import numpy as np
    >>> OutputBias().correct(np.zeros(1), np.array([0.3])).tolist()
    [0.3]
    """

    name = "bias"
    corrects = False  # the step applies no measurement update
    compiled = True  # the compiled step reproduces it

    def __init__(self) -> None:
        # (each instance's own too: MPC.step reads it every step, and Python 3.11 specialises
        # the load of an instance's attribute, not of its class's; about 250 instructions)
        self.corrects = False

    def reset(self) -> None:
        """Nothing to forget."""

    def correct(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """No update: the measurement itself.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The controller's model state ``x̂`` before the update.
        y : ndarray, shape (p,)
            The measured outputs.

        Returns
        -------
        ndarray, shape (p,)
            ``y``.
        """
        return y

    def snapshot(self) -> Any:
        """The estimator's own state (not ``x̂``), to :meth:`restore` later.

        Returns
        -------
        object
        """
        return None

    def restore(self, snap: Any) -> None:
        """Nothing to restore.

        Parameters
        ----------
        snap : object
            What :meth:`snapshot` returned.
        """


class OutputDisturbanceKalman:
    """Steady-state Kalman filter on ``[x; d]`` with an integrating disturbance on each output.

    Parameters
    ----------
    A, C : ndarray
        The controller's model (the states it keeps).
    state_noise, disturbance_noise, measurement_noise : float
        The covariances, each this scalar times an identity: on the model's states, on the
        output disturbances' random walk, and on the measurements (defaults 1e-4, 1e-2,
        1e-2; the last two positive).

    Raises
    ------
    ModelError
        The augmented model is not detectable (the model has an integrator), or the
        Riccati equation has no solution.
    ValidationError
        A covariance out of its range.

    Examples
    --------
    >>> import numpy as np
    >>> kalman = OutputDisturbanceKalman(np.array([[0.9]]), np.array([[1.0]]))
    >>> x = np.zeros(1)
    >>> kalman.correct(x, np.array([0.5])).round(4).tolist(), kalman.disturbance.round(4).tolist()
    ([0.3099], [0.3083])
    >>> OutputDisturbanceKalman(np.array([[1.0]]), np.array([[1.0]]))  # an integrator
    Traceback (most recent call last):
    ...
    backlash_mpc.errors.ModelError: estimator = 'kalman' needs the model ... use estimator = 'bias'
    """

    name = "kalman"
    corrects = True
    compiled = False  # the compiled step has no measurement update: the numpy path runs

    def __init__(
        self,
        A: FloatArray,
        C: FloatArray,
        state_noise: float = 1e-4,
        disturbance_noise: float = 1e-2,
        measurement_noise: float = 1e-2,
    ) -> None:
        n, p = A.shape[0], C.shape[0]
        qx, qd, rv = _noise_covariances(state_noise, disturbance_noise, measurement_noise)
        # offset-free needs the augmented model detectable: rank [I − A, 0; C, I] = n + p
        test = np.block([[np.eye(n) - A, np.zeros((n, p))], [C, np.eye(p)]])
        if np.linalg.matrix_rank(test) < n + p:
            raise ModelError(
                "estimator = 'kalman' needs the model with an integrating disturbance on each "
                "output to be detectable (rank [I − A, 0; C, I] = n + p), but the model has an "
                "integrator (an eigenvalue of A at 1); use estimator = 'bias'"
            )
        Aa = np.block([[A, np.zeros((n, p))], [np.zeros((p, n)), np.eye(p)]])
        Ca = np.hstack([C, np.eye(p)])
        Q = np.diag(np.concatenate([np.full(n, qx), np.full(p, qd)]))
        try:
            P = scipy.linalg.solve_discrete_are(Aa.T, Ca.T, Q, rv * np.eye(p))
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ModelError(f"estimator = 'kalman': the Riccati equation has no solution ({exc})") from exc
        L = P @ Ca.T @ np.linalg.inv(Ca @ P @ Ca.T + rv * np.eye(p))  # the filter's gain
        self._C = C
        self._Lx, self._Ld = L[:n], L[n:]
        self.disturbance = np.zeros(p)

    def reset(self) -> None:
        """Forget the output disturbances."""
        self.disturbance = np.zeros(self._C.shape[0])

    def correct(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """The measurement update of ``x̂`` (in place) and of the output disturbances.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The controller's model state ``x̂`` before the update.
        y : ndarray, shape (p,)
            The measured outputs.

        Returns
        -------
        ndarray, shape (p,)
            ``C x̂ + d̂`` after the update.
        """
        e = y - self._C @ x - self.disturbance
        x += self._Lx @ e
        self.disturbance = self.disturbance + self._Ld @ e
        return self._C @ x + self.disturbance

    def snapshot(self) -> Any:
        """The estimator's own state (not ``x̂``), to :meth:`restore` later.

        Returns
        -------
        object
        """
        return self.disturbance

    def restore(self, snap: Any) -> None:
        """Put back the output disturbances of a :meth:`snapshot`.

        Parameters
        ----------
        snap : object
            What :meth:`snapshot` returned.
        """
        self.disturbance = snap


class InputDisturbanceKalman:
    """Steady-state Kalman filter with an integrating disturbance on each input.

    Parameters
    ----------
    A, C : ndarray
        The controller's (augmented, see :func:`internal_model`) model, the states it keeps.
    known : ndarray of int
        The measured-disturbance states (set from their measurements each step: no gain).
    disturbance : ndarray of int
        The input-disturbance states.
    state_noise, disturbance_noise, measurement_noise : float
        The covariances, each this scalar times an identity: on the plant states, on the
        input disturbances' random walk, and on the measurements.

    The realisation is not minimal (one state per element: two integrators can feed one
    level), so the filter runs on the observable part: its complement is invariant and never
    reaches an output, so ``z = Tᵀx`` obeys ``z⁺ = (TᵀAT) z + …``, ``y = (CT) z`` exactly.

    Raises
    ------
    ModelError
        The augmented model is not detectable (fewer outputs than inputs, or a plant zero
        at ``z = 1``), or the Riccati equation has no solution.
    ValidationError
        A covariance out of its range.

    Examples
    --------
    An integrating plant (a level), ``y⁺ = y + 0.1 u``, with a disturbance on its input:

    >>> import numpy as np
    >>> from backlash_mpc import LinearModel
    >>> model = LinearModel([[1.0]], [[0.1]], [[1.0]], 1.0, input_names=["u"], output_names=["y"])
    >>> aug = internal_model(model, "kalman_input")
    >>> kalman = InputDisturbanceKalman(aug.A, aug.C, aug.measured, aug.disturbance)
    >>> kalman.gain.round(3).tolist()
    [[0.369], [0.795]]
    """

    name = "kalman_input"
    corrects = True
    compiled = False  # the compiled step has no measurement update: the numpy path runs

    def __init__(
        self,
        A: FloatArray,
        C: FloatArray,
        known: np.ndarray,
        disturbance: np.ndarray,
        state_noise: float = 1e-4,
        disturbance_noise: float = 1e-2,
        measurement_noise: float = 1e-2,
    ) -> None:
        qx, qd, rv = _noise_covariances(state_noise, disturbance_noise, measurement_noise)
        n, p = A.shape[0], C.shape[0]
        est = np.setdiff1d(np.arange(n), known)
        Ar, Cr = A[np.ix_(est, est)], C[:, est]
        T = _observable_basis(Ar, Cr)
        Ao, Co = T.T @ Ar @ T, Cr @ T
        hautus = np.vstack([np.eye(Ao.shape[0]) - Ao, Co])
        if np.linalg.matrix_rank(hautus) < Ao.shape[0]:
            raise ModelError(
                "estimator = 'kalman_input' needs the model with an integrating disturbance on each "
                "input to be detectable (rank [I − A, −B; C, 0] = n + m): there must be at least as "
                "many outputs as inputs and no plant zero at z = 1 (a steady input pattern no output sees)"
            )
        Qo = T.T @ np.diag(np.where(np.isin(est, disturbance), qd, qx)) @ T
        R = rv * np.eye(p)
        try:
            P = scipy.linalg.solve_discrete_are(Ao.T, Co.T, (Qo + Qo.T) / 2, R)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ModelError(
                f"estimator = 'kalman_input': the Riccati equation has no solution ({exc})"
            ) from exc
        self._C = C
        self._L = np.zeros((n, p))
        self._L[est] = T @ (P @ Co.T @ np.linalg.inv(Co @ P @ Co.T + R))

    @property
    def gain(self) -> FloatArray:
        """The filter's gain ``L`` (shape ``(n, p)``): ``x̂ += L (y − C x̂)``."""
        return self._L

    def reset(self) -> None:
        """Nothing beyond ``x̂`` (the disturbances are states of it)."""

    def correct(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """The measurement update of ``x̂`` (in place).

        Parameters
        ----------
        x : ndarray, shape (n,)
            The controller's model state ``x̂`` before the update.
        y : ndarray, shape (p,)
            The measured outputs.

        Returns
        -------
        ndarray, shape (p,)
            ``C x̂`` after the update (no output bias).
        """
        x += self._L @ (y - self._C @ x)
        return self._C @ x

    def snapshot(self) -> Any:
        """The estimator's own state (not ``x̂``), to :meth:`restore` later.

        Returns
        -------
        object
        """
        return None

    def restore(self, snap: Any) -> None:
        """Nothing to restore (``x̂`` is the caller's).

        Parameters
        ----------
        snap : object
            What :meth:`snapshot` returned.
        """


def _noise_covariances(
    state_noise: float, disturbance_noise: float, measurement_noise: float
) -> tuple[float, float, float]:
    """The Kalman filters' three covariance scalars, checked (the disturbance's and the
    measurement's must be positive)."""
    return (
        as_scalar("kalman_state_noise", state_noise, minimum=0.0),
        as_scalar("kalman_disturbance_noise", disturbance_noise, minimum=0.0, strict_minimum=True),
        as_scalar("kalman_measurement_noise", measurement_noise, minimum=0.0, strict_minimum=True),
    )


def _observable_basis(A: FloatArray, C: FloatArray) -> FloatArray:
    """An orthonormal basis of the observable subspace of ``(A, C)`` (columns)."""
    n = A.shape[0]
    rows = [C]
    for _ in range(n - 1):
        rows.append(rows[-1] @ A)
    obs = np.vstack(rows)
    scale = np.max(np.abs(obs), axis=1, keepdims=True)
    obs = obs / np.where(scale > 0, scale, 1.0)
    return np.asarray(scipy.linalg.orth(obs.T, rcond=1e-10), dtype=float)


@dataclass(frozen=True)
class InternalModel:
    """The (augmented) model an MPC predicts with.

    ``drive`` has one column per input and one per added state: the states structurally
    reachable from it are the ones the controller keeps. ``measured`` and ``disturbance``
    index the added states in the augmented state.

    Parameters
    ----------
    A, B, C : ndarray
        The augmented model ``[x; w_m; d]``.
    drive : ndarray
        The inputs' and the added states' columns.
    measured : ndarray of int
        The measured-disturbance states.
    disturbance : ndarray of int
        The input-disturbance states.

    Examples
    --------
    >>> from backlash_mpc import LinearModel
    >>> model = LinearModel([[1.0]], [[0.1]], [[1.0]], 1.0, input_names=["u"], output_names=["y"])
    >>> aug = internal_model(model, "kalman_input")
    >>> aug.A.tolist(), aug.disturbance.tolist(), aug.augmented
    ([[1.0, 0.1], [0.0, 1.0]], [1], True)
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    drive: FloatArray
    measured: np.ndarray
    disturbance: np.ndarray

    @property
    def augmented(self) -> bool:
        return bool(self.measured.size or self.disturbance.size)

    def kept(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions among the kept states ``keep`` of the measured-disturbance states, the
        input-disturbance states and the plant model's own states.

        Parameters
        ----------
        keep : ndarray of int
            The kept states, increasing.

        Returns
        -------
        measured, disturbance, plant : ndarray of int
        """
        n_plant = self.A.shape[0] - len(self.measured) - len(self.disturbance)
        return (
            np.searchsorted(keep, self.measured),
            np.searchsorted(keep, self.disturbance),
            np.flatnonzero(keep < n_plant),
        )


def feed_measured(x: FloatArray, states: np.ndarray, measured: Any) -> bool:
    """Write the measured disturbances into their held states of ``x̂``; ``False`` (nothing
    written) when they are missing or not finite.

    Parameters
    ----------
    x : ndarray
        ``x̂``, written in place.
    states : ndarray of int
        The measured-disturbance states.
    measured : array_like or None
        The measured values, one per state.

    Returns
    -------
    bool
        Whether they were written.

    Raises
    ------
    ValidationError
        ``measured`` has not one value per state.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.zeros(3)
    >>> feed_measured(x, np.array([1, 2]), [0.3, 0.4]), x.tolist(), feed_measured(x, np.array([1, 2]), None)
    (True, [0.0, 0.3, 0.4], False)
    """
    w = as_vector(
        "measured_disturbance",
        np.nan if measured is None else measured,
        len(states),
        finite=False,
        allow_nan=True,
    )
    if not np.all(np.isfinite(w)):
        return False
    x[states] = w
    return True


def internal_model(model: LinearModel, estimator: str, terminal_weight: Any = 0.0) -> InternalModel:
    """The model with its measured-disturbance states and, for ``"kalman_input"``, an
    integrating disturbance on each input.

    Parameters
    ----------
    model : LinearModel
        The controller's model.
    estimator : {"bias", "kalman", "kalman_input"}
        The estimator.
    terminal_weight : float or ndarray, default 0.0
        The settings' terminal weight (a matrix is refused with added states).

    Returns
    -------
    InternalModel

    Raises
    ------
    ValidationError
        An unknown ``estimator``.
    ModelError
        ``"kalman"`` with measured disturbances, or a terminal weight matrix with added
        states.

    Examples
    --------
    >>> from backlash_mpc import LinearModel
    >>> model = LinearModel([[0.9]], [[0.1]], [[1.0]], 1.0, input_names=["u"], output_names=["y"])
    >>> internal_model(model, "bias").augmented, internal_model(model, "kalman_input").A.shape
    (False, (2, 2))
    """
    if estimator not in ESTIMATORS:
        raise ValidationError("estimator", "'bias', 'kalman' or 'kalman_input'", estimator)
    n, m, p = model.n_states, model.n_inputs, model.n_outputs
    idx = model.measured_index
    nm = len(idx)
    nd = m if estimator == "kalman_input" else 0
    if nm == 0 and nd == 0:
        return InternalModel(model.A, model.B, model.C, model.B, idx, np.zeros(0, dtype=np.int64))
    if nm and estimator == "kalman":
        raise ModelError(
            "estimator = 'kalman' (output disturbances) does not take measured disturbances; "
            "use estimator = 'kalman_input' or 'bias'"
        )
    if np.ndim(terminal_weight) != 0:
        raise ModelError(
            "a terminal weight matrix is over the plant model's states; with measured or input "
            "disturbances give a scalar"
        )
    na = n + nm + nd
    A = np.zeros((na, na))
    A[:n, :n] = model.A
    B = np.zeros((na, m))
    B[:n] = model.B
    C = np.zeros((p, na))
    C[:, :n] = model.C
    if nm:
        assert model.B_d is not None and model.C_d is not None  # (measured channels exist)
        A[:n, n : n + nm] = model.B_d[:, idx]
        C[:, n : n + nm] = model.C_d[:, idx]
    if nd:
        A[:n, n + nm :] = model.B
    A[n:, n:] = np.eye(nm + nd)
    drive = np.hstack([B, np.eye(na)[:, n:]])
    return InternalModel(
        A, B, C, drive, np.arange(n, n + nm, dtype=np.int64), np.arange(n + nm, na, dtype=np.int64)
    )


Estimator = OutputBias | OutputDisturbanceKalman | InputDisturbanceKalman


def make_estimator(
    name: str,
    A: FloatArray,
    C: FloatArray,
    settings: Any,
    known: np.ndarray | None = None,
    disturbance: np.ndarray | None = None,
) -> Estimator:
    """The estimator named by ``settings.estimator`` for the model ``(A, C)``; ``known`` and
    ``disturbance`` index its measured-disturbance and input-disturbance states.

    Parameters
    ----------
    name : {"bias", "kalman", "kalman_input"}
        The estimator.
    A, C : ndarray
        The controller's (internal) model, the states it keeps.
    settings : MPCSettings
        Its ``kalman_*`` covariances are used.
    known, disturbance : ndarray of int, optional
        The measured-disturbance and input-disturbance states (default none).

    Returns
    -------
    OutputBias or OutputDisturbanceKalman or InputDisturbanceKalman

    Raises
    ------
    ValidationError
        An unknown ``name``, or a covariance out of its range.
    ModelError
        As for the Kalman filters.

    Examples
    --------
    >>> import numpy as np
    >>> from backlash_mpc import MPCSettings
    >>> type(make_estimator("kalman", np.array([[0.9]]), np.array([[1.0]]), MPCSettings())).__name__
    'OutputDisturbanceKalman'
    """
    if name == "bias":
        return OutputBias()
    if name == "kalman":
        return OutputDisturbanceKalman(
            A,
            C,
            settings.kalman_state_noise,
            settings.kalman_disturbance_noise,
            settings.kalman_measurement_noise,
        )
    if name == "kalman_input":
        none = np.zeros(0, dtype=np.int64)
        return InputDisturbanceKalman(
            A,
            C,
            none if known is None else known,
            none if disturbance is None else disturbance,
            settings.kalman_state_noise,
            settings.kalman_disturbance_noise,
            settings.kalman_measurement_noise,
        )
    raise ValidationError("estimator", "'bias', 'kalman' or 'kalman_input'", name)


__all__ = [
    "ESTIMATORS",
    "Estimator",
    "InputDisturbanceKalman",
    "InternalModel",
    "OutputBias",
    "OutputDisturbanceKalman",
    "internal_model",
    "make_estimator",
]
