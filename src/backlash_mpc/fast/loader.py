"""The controller step compiled with numba (when numba is installed).

``MPC.step`` in plain numpy spends about 15 µs per step in some thirty small array operations
and two calls into DAQP, around a DAQP solve of 2–3 µs (the paper's size). :func:`step_kernel`
does the same work in one compiled call:

* measurement and setpoint into θ (and whether they are finite), the one product
  ``v = K θ`` (linear term, bounds, constant), the first move's box ∩ the move limits;
* DAQP's update and solve, called straight through its C API (the function addresses come
  from :mod:`._daqp_c` at run time, so the compiled code can be cached on disk);
* the point copied out and checked, the first move's command (backlash compensation, the hold
  of a zero move), the objective, the clip to the limits, and the state update
  ``x̂⁺ = [A B] [x̂; u]`` in θ.

The same operations in the same order as the numpy path (the tests compare the two step by
step). The controller uses it where it applies (``MPC._compiled_step``) and otherwise, or
without numba, runs the numpy path. ``BACKLASH_MPC_COMPILED=0`` switches it off.
"""

from __future__ import annotations

import os
from typing import Any

from .abi import NOT_FINITE_INPUT, NOT_FINITE_POINT, UPDATE_FAILED  # noqa: F401  (re-exported)

_numba: Any = None
_reason: str | None = None
_kernels: dict[str, Any] = {}
_entries: dict[str, Any] = {}


def available() -> tuple[bool, str | None]:
    """Whether the compiled step can be used here, and why not.

    Returns
    -------
    ok : bool
        Whether numba imports and ``BACKLASH_MPC_COMPILED`` does not switch the step off.
    reason : str or None
        Why not (None when it can).

    Examples
    --------
    >>> ok, reason = available()
    >>> ok == (reason is None)
    True
    """
    global _numba, _reason
    if _numba is None and _reason is None:
        if os.environ.get("BACKLASH_MPC_COMPILED", "1").lower() in ("0", "no", "off", "false"):
            _reason = "switched off by BACKLASH_MPC_COMPILED"
        else:
            try:
                import numba

                _numba = numba
            except Exception as exc:  # noqa: BLE001 - any import failure means no kernel
                _reason = f"numba not importable: {exc}"
    return _numba is not None, _reason


def step_kernel(kind: str = "mpc") -> Any:
    """The compiled step of the standard and MIQP MPC (``kind = "mpc"``) or of the hybrid MPC
    (``"hybrid"``; ``"hybrid_convex"`` for its convex case), compiled on first use, cached on
    disk by numba.

    Parameters
    ----------
    kind : {"mpc", "hybrid", "hybrid_convex", "stiction"}, default "mpc"
        Which kernel.

    Returns
    -------
    numba dispatcher
        The compiled function (the same object on every call).

    Raises
    ------
    RuntimeError
        If the compiled step is unavailable (see :func:`available`).
    KeyError
        If ``kind`` is none of those.

    Examples
    --------
    >>> if available()[0]:
    ...     assert step_kernel("mpc") is step_kernel("mpc")
    """
    if kind not in _kernels:
        ok, reason = available()
        if not ok:
            raise RuntimeError(f"the compiled step is unavailable: {reason}")
        from . import kernel

        _kernels.update(
            mpc=kernel.kernel,
            hybrid=kernel.hybrid_kernel,
            hybrid_convex=kernel.hybrid_convex_kernel,
            stiction=kernel.stiction_kernel,
        )
        _entries.update(
            mpc=kernel.kernel_entry,
            hybrid=kernel.hybrid_entry,
            hybrid_convex=kernel.hybrid_convex_entry,
            stiction=kernel.stiction_entry,
        )
    return _kernels[kind]


def step_entry(kind: str = "mpc") -> Any:
    """The entry of :func:`step_kernel`'s kernel ``kind``: the same step, called with the
    measurement, the setpoint and one table of the other arguments' addresses
    (``fast.layout.address_table``), which costs a fraction of the kernel's own call from
    Python (numba unboxes three arrays instead of nineteen).

    What is returned is the compiled entry's own function (numba's wrapper of the one
    signature it is compiled for: y and r float64 vectors of any strides, read-only or not,
    aligned or not; the table int64), not the dispatcher: a call skips the dispatcher's
    typing of the arguments and its choice of a signature (about 1,200 instructions of a
    step's 60,000 at the paper's size). The wrapper checks only that each argument is an
    array of 8-byte items: the caller passes y and r as float64 vectors (any strides, read
    only or not) and the entry's table, nothing else.

    Parameters
    ----------
    kind : {"mpc", "hybrid", "hybrid_convex", "stiction"}, default "mpc"
        Which kernel.

    Returns
    -------
    callable
        The compiled entry, ``entry(y, r, table)``.

    Examples
    --------
    >>> if available()[0]:
    ...     assert step_entry("mpc") is step_entry("mpc")
    """
    step_kernel(kind)
    call = _calls.get(kind)
    if call is None:
        from numba import types

        vector = types.Array(types.float64, 1, "A", readonly=True, aligned=False)
        call = _calls[kind] = _entries[kind].compile((vector, vector, types.Array(types.int64, 1, "C")))
    return call


_calls: dict[str, Any] = {}  # the entries' compiled functions, by kind
