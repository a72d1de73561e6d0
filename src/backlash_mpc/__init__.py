"""backlash-mpc: model predictive control of plants whose valves have backlash and saturation."""

from . import metrics
from .compensators import BacklashInverse, CompensatedController
from .errors import BacklashMPCError, ModelError, SolverError, ValidationError, ValidationTypeError
from .miqp import MIQPMPC
from .models import LinearModel, TransferMatrix
from .mpc import MPC, MPCSettings, StepResult
from .results import SimulationResult
from .simulation import StepChange, simulate
from .solvers import SolverOptions, SolveStatus
from .strategies import STRATEGIES, Strategy, build_strategy, register_strategy
from .valves import Valve

__version__ = "0.1.0"

__all__ = [
    "BacklashInverse",
    "BacklashMPCError",
    "CompensatedController",
    "LinearModel",
    "MIQPMPC",
    "MPC",
    "MPCSettings",
    "ModelError",
    "STRATEGIES",
    "SimulationResult",
    "SolveStatus",
    "SolverError",
    "SolverOptions",
    "StepChange",
    "StepResult",
    "Strategy",
    "TransferMatrix",
    "ValidationError",
    "ValidationTypeError",
    "Valve",
    "build_strategy",
    "metrics",
    "register_strategy",
    "simulate",
]
