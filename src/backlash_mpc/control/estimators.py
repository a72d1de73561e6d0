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
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import FloatArray, as_scalar
from ..errors import ModelError, ValidationError


class OutputBias:
    """The DMC output bias: nothing to correct (the step map forms ``y − C x̂``)."""

    name = "bias"
    corrects = False  # the step applies no measurement update
    compiled = True  # the compiled step reproduces it

    def reset(self) -> None:
        """Nothing to forget."""

    def correct(self, x: FloatArray, y: FloatArray) -> FloatArray:
        return y

    def snapshot(self) -> Any:
        return None

    def restore(self, snap: Any) -> None:
        """Nothing to restore."""


class OutputDisturbanceKalman:
    """Steady-state Kalman filter on ``[x; d]`` with an integrating disturbance on each output.

    Parameters
    ----------
    A, C : ndarray
        The controller's model (the states it keeps).
    state_noise, disturbance_noise, measurement_noise : float
        The covariances, each this scalar times an identity: on the model's states, on the
        output disturbances' random walk, and on the measurements.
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
        qx = as_scalar("kalman_state_noise", state_noise, minimum=0.0)
        qd = as_scalar("kalman_disturbance_noise", disturbance_noise, minimum=0.0, strict_minimum=True)
        rv = as_scalar("kalman_measurement_noise", measurement_noise, minimum=0.0, strict_minimum=True)
        # offset-free needs the augmented model detectable: rank [I − A, 0; C, I] = n + p
        test = np.block([[np.eye(n) - A, np.zeros((n, p))], [C, np.eye(p)]])
        if np.linalg.matrix_rank(test) < n + p:
            raise ModelError(
                "estimator = 'kalman' needs the model with an integrating disturbance on each "
                "output to be detectable (rank [I − A, 0; C, I] = n + p), but the model has an "
                "integrator (an eigenvalue of A at 1); use estimator = 'bias'"
            )
        import scipy.linalg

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
        self.disturbance = np.zeros(self._C.shape[0])

    def correct(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """The measurement update of ``x̂`` (in place) and of the output disturbances;
        returns ``C x̂ + d̂``."""
        e = y - self._C @ x - self.disturbance
        x += self._Lx @ e
        self.disturbance = self.disturbance + self._Ld @ e
        return self._C @ x + self.disturbance

    def snapshot(self) -> Any:
        return self.disturbance

    def restore(self, snap: Any) -> None:
        self.disturbance = snap


Estimator = OutputBias | OutputDisturbanceKalman


def make_estimator(name: str, A: FloatArray, C: FloatArray, settings: Any) -> Estimator:
    """The estimator named by ``settings.estimator`` for the model ``(A, C)``."""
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
    raise ValidationError("estimator", "'bias' or 'kalman'", name)


__all__ = ["Estimator", "OutputBias", "OutputDisturbanceKalman", "make_estimator"]
