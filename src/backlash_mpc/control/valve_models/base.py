"""The interface of a valve model (:class:`ValveModel`) and the ideal valve (:class:`IdealValve`,
the standard MPC's: no blocks of its own).

A valve model is one component of :class:`~..mpc.MPC`; the controller calls it at fixed
points and never asks what kind it is:

building (once)
    :meth:`~ValveModel.configure` (checks and derived limits, the settings known),
    :meth:`~ValveModel.move_weight` (the weight on the moves), :meth:`~ValveModel.parameter_blocks`
    (its blocks of θ), :meth:`~ValveModel.variables` and :meth:`~ValveModel.rows` (its blocks
    of the QP's description), :meth:`~ValveModel.bound_maps` (its rows' bounds as maps of θ),
    :meth:`~ValveModel.ready` (after the solver is set up);
each step
    :meth:`~ValveModel.take_position` (a measured position, when :attr:`~ValveModel.uses_position`),
    :meth:`~ValveModel.parameters` (its part of θ), :meth:`~ValveModel.step_bounds` (bounds that
    are not affine in θ, when :attr:`~ValveModel.has_step_bounds`), :meth:`~ValveModel.solve`
    (another problem to solve instead, or None), :meth:`~ValveModel.apply` (the command and the
    position from the solution), :meth:`~ValveModel.regularisation` (what the reported
    objective leaves out), :meth:`~ValveModel.advanced`;
the compiled step
    :meth:`~ValveModel.kernel_part` (which kernel and its data; ``None``: the numpy path),
    :meth:`~ValveModel.prepared` and :meth:`~ValveModel.select_kernel`.

Every method has a default that adds nothing, so a new valve model writes only what it
changes. The controller ``mpc`` is passed in; a valve model reads its limits, horizons and
state (``mpc._u``, the last position; ``mpc._c``, the last command) and writes only its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._validation import FloatArray


@dataclass(frozen=True)
class KernelPart:
    """A valve model's part of the compiled step (:mod:`~...fast.layout`).

    ``kind`` names the kernel (:func:`~...fast.loader.step_kernel`); ``ints`` and ``floats`` are
    its block of integer and float data (their layout is the kernel's, :mod:`~...fast.abi`);
    ``eps`` the binaries' regularisation; ``variables`` the valve model's variable block
    (where its extras start; None: none); ``n_valves`` the valves it handles; ``out_tail``
    what the kernel's ``out`` holds after ``[z; c; u]``.

    Parameters
    ----------
    kind : str, default "mpc"
        The kernel's name.
    ints : tuple of int, default ()
        The valve model's block of integer data.
    floats : tuple of float, default ()
        Its block of float data.
    eps : float, default 0.0
        The binaries' regularisation.
    variables : str or None, default None
        The name of its variable block (None: no variables of its own).
    n_valves : int, default 0
        The number of valves it handles.
    out_tail : int, default 0
        The entries of the kernel's ``out`` after ``[z; c; u]``.

    Examples
    --------
    The ideal valve's part: the standard kernel, no data of its own.

    >>> IdealValve().kernel_part(None)
    KernelPart(kind='mpc', ints=(), floats=(), eps=0.0, variables=None, n_valves=0, out_tail=0)
    """

    kind: str = "mpc"
    ints: tuple[int, ...] = ()
    floats: tuple[float, ...] = ()
    eps: float = 0.0
    variables: str | None = None
    n_valves: int = 0
    out_tail: int = 0


class ValveModel:
    """A valve model's contribution to the MPC.

    The controller calls, once while it builds its problem: ``configure``, ``move_weight``,
    ``parameter_blocks``, ``variables``, ``rows``, ``bound_maps``, ``ready``; at each step:
    ``take_position`` (when ``uses_position``), ``parameters``, ``step_bounds`` (when
    ``has_step_bounds``), ``solve``, ``apply``, ``regularisation``, ``advanced``; for the
    compiled step: ``kernel_part``, ``prepared``, ``select_kernel``. This base adds nothing and
    has no compiled step: a new valve model runs on the numpy path until it gives its
    ``kernel_part``.

    The base takes no parameters.

    Examples
    --------
    The base as the valve model gives the standard MPC's commands (on the numpy path):

    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> settings = MPCSettings(prediction_horizon=10, control_horizon=2)
    >>> mpc = MPC(model, settings, valve_model=ValveModel())
    >>> mpc.reset()
    >>> mpc.step([0.0], [0.5]).command.round(4)
    array([0.9167])
    """

    #: the name of its blocks (variables and rows) in the description
    name = "valve"
    #: the controller passes the valves' measured positions to :meth:`take_position`
    uses_position = False
    #: :meth:`step_bounds` changes bounds per step (set by :meth:`bound_maps`)
    has_step_bounds = False

    # --- building ---------------------------------------------------------------------------

    def configure(self, mpc: Any) -> None:
        """Check the controller's limits and derive its own, before anything is described.

        Parameters
        ----------
        mpc : MPC
            The controller.
        """

    def move_weight(self, mpc: Any) -> FloatArray:
        """The weight ``R`` on the moves in the MPC's cost (default: the settings').

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray, shape (m,)
            The weight per input.
        """
        return np.asarray(mpc.R)

    def output_weight(self, mpc: Any) -> FloatArray:
        """The output weight per predicted sample in the MPC's cost (default: the settings'
        ``Q`` on every sample).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray, shape (P, p)
            The weight on ``(y(k+i) − r)²`` per sample ``i`` and output.
        """
        return np.tile(mpc.Q, (mpc.P, 1))

    def cost_blocks(self, mpc: Any, lay: Any, nth: int) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """Residual blocks it adds to the MPC's cost, ``Σ w (L z + Mθ θ)²`` (default: none);
        :meth:`plan_cost` gives the same terms of a plan by plain simulation.

        Parameters
        ----------
        mpc : MPC
            The controller (its prediction is built).
        lay : dict
            θ's blocks (name → slice).
        nth : int
            The size of θ.

        Returns
        -------
        list of (L, Mθ, w)
            ``L`` (k, moves), ``Mθ`` (k, nth), the weights ``w`` (k,).
        """
        return []

    def plan_cost(self, mpc: Any, y_pred: FloatArray, setpoint: FloatArray, measurement: FloatArray) -> float:
        """The terms of :meth:`cost_blocks` for a plan whose predicted outputs are ``y_pred``
        (with the DMC bias of ``measurement``), for ``MPC.cost`` (default 0).

        Parameters
        ----------
        mpc : MPC
            The controller.
        y_pred : ndarray, shape (P, p)
            The plan's predicted outputs.
        setpoint : ndarray, shape (p,)
            The setpoints.
        measurement : ndarray, shape (p,)
            The measured outputs.

        Returns
        -------
        float
        """
        return 0.0

    def irv_weight(self, mpc: Any) -> FloatArray:
        """The IRV weight per planned move and input in the MPC's cost (default: the
        settings' ``S`` on every move).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray, shape (M, m)
            The weight on ``‖u(k+i) − u_irv‖²`` per move ``i`` and input.
        """
        return np.tile(mpc.S, (mpc.M, 1))

    def parameter_blocks(self, mpc: Any) -> list[tuple[str, int]]:
        """Its named blocks of θ, in order (after the setpoint).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        list of (str, int)
            The blocks' names and sizes (default: none).
        """
        return []

    def variables(self, mpc: Any, qp: Any) -> None:
        """Add its variable blocks to the description (after the moves and slacks).

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        """

    def rows(self, mpc: Any, qp: Any) -> None:
        """Add its row blocks (after the MPC's own; ``qp.n_variables`` is final).

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        """

    def bound_maps(
        self, mpc: Any, qp: Any, Klo: FloatArray, clo: FloatArray, Khi: FloatArray, chi: FloatArray
    ) -> None:
        """Its rows' bounds as affine maps of θ, ``lower = clo + Klo θ``, ``upper = chi + Khi θ``
        (its rows start at ``qp.bound_start(name)``; rows it leaves alone keep their
        constant bounds).

        Parameters
        ----------
        mpc : MPC
            The controller.
        qp : QPDescription
            The controller's description.
        Klo, Khi : ndarray, shape (n_bounds, n_parameters)
            The bounds' maps of θ (written in place).
        clo, chi : ndarray, shape (n_bounds,)
            The bounds' constants (written in place).
        """

    def ready(self, mpc: Any) -> None:
        """After the controller's solver is set up.

        Parameters
        ----------
        mpc : MPC
            The controller.
        """

    # --- each step --------------------------------------------------------------------------

    def reset(self, mpc: Any) -> FloatArray:
        """Start again (the controller's own state is reset).

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray
            The valve state the compiled kernel holds between steps (empty: none).
        """
        return np.zeros(0)

    def take_position(self, mpc: Any, position: Any) -> None:
        """A measured valve position ``v(k−1)``.

        Parameters
        ----------
        mpc : MPC
            The controller.
        position : array_like, shape (m,)
            The measured positions.
        """

    def parameters(self, mpc: Any) -> FloatArray:
        """Its part of this step's θ.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        ndarray
            The blocks of :meth:`parameter_blocks`, in order (default: empty).
        """
        return np.zeros(0)

    def step_bounds(self, mpc: Any, lower: FloatArray, upper: FloatArray) -> None:
        """Bounds that are not affine in θ, on the step's bound vectors (in place).

        Parameters
        ----------
        mpc : MPC
            The controller.
        lower, upper : ndarray
            The step's bounds of ``[z; A z]``.
        """

    def solve(self, mpc: Any) -> Any:
        """Another problem to solve this step instead of the description's.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        tuple or None
            ``(outcome, Lc θ)`` whose point starts with the same moves, or None (the
            description's QP; the default).
        """
        return None

    def apply(self, mpc: Any, command: FloatArray, u_new: FloatArray, du: FloatArray, z: FloatArray) -> None:
        """The command and the position from solution ``z``, in place: ``command`` arrives
        equal to ``u_new = u + du`` (what the ideal valve sends); may change all three.

        Parameters
        ----------
        mpc : MPC
            The controller.
        command : ndarray, shape (m,)
            The command to send.
        u_new : ndarray, shape (m,)
            The new position.
        du : ndarray, shape (m,)
            The first move.
        z : ndarray
            The solution.
        """

    def regularisation(self, mpc: Any, z: FloatArray) -> float:
        """The part of the solver's objective at ``z`` that is not the MPC's cost.

        Parameters
        ----------
        mpc : MPC
            The controller.
        z : ndarray
            The solution.

        Returns
        -------
        float
            That part (default 0).
        """
        return 0.0

    def advanced(self, mpc: Any) -> None:
        """Called before the controller takes the step's command and position as its state.

        Parameters
        ----------
        mpc : MPC
            The controller.
        """

    # --- the compiled step -------------------------------------------------------------------

    def kernel_part(self, mpc: Any) -> KernelPart | None:
        """Its part of the compiled step.

        Parameters
        ----------
        mpc : MPC
            The controller.

        Returns
        -------
        KernelPart or None
            The part; None: the numpy path (the default).
        """
        return None

    def prepared(self, mpc: Any, fast: Any) -> None:
        """After the compiled step is set up.

        Parameters
        ----------
        mpc : MPC
            The controller.
        fast : object or None
            The compiled step (None: not compiled).
        """

    def select_kernel(self, mpc: Any, fast: Any, y: FloatArray) -> Any:
        """The compiled step to run this step.

        Parameters
        ----------
        mpc : MPC
            The controller.
        fast : object or None
            The controller's compiled step.
        y : ndarray, shape (p,)
            The step's measurement (as θ will carry it).

        Returns
        -------
        object or None
            ``fast`` (the default), another, or None: the numpy path.
        """
        return fast


class IdealValve(ValveModel):
    """The ideal valve: it goes where it is sent (the standard MPC). No blocks; the standard
    kernel.

    It takes no parameters.

    Examples
    --------
    >>> from backlash_mpc import MPC, MPCSettings, TransferMatrix
    >>> model = TransferMatrix([[2.0]], [[10.0]], [[1.0]]).discretize(1.0)
    >>> settings = MPCSettings(prediction_horizon=10, control_horizon=2)
    >>> mpc = MPC(model, settings, valve_model=IdealValve())  # (the default)
    >>> mpc.reset()
    >>> mpc.step([0.0], [0.5]).command.round(4)
    array([0.9167])
    >>> IdealValve().kernel_part(mpc).kind
    'mpc'
    """

    name = "ideal"

    def kernel_part(self, mpc: Any) -> KernelPart | None:
        """The standard kernel's part: no data of its own.

        Parameters
        ----------
        mpc : MPC
            The controller (not read).

        Returns
        -------
        KernelPart
            ``KernelPart()``.
        """
        return KernelPart()


__all__ = ["IdealValve", "KernelPart", "ValveModel"]
